"""Messages in and out of the node.

In: the node subscribes with ``rospy.AnyMsg`` and hands the serialized bytes to rosbags'
ROS 1 deserializer, so live messages go through exactly the converters the offline reader
uses (graphloc.sources.rosbag.CONVERTERS) and ackermann_msgs, which Debian does not
package, needs no generated Python module. It costs ~8 us per Imu (genpy: ~4 us).

Out: nav_msgs/Odometry and the world -> base_link TransformStamped, built from a State.
The rospy message classes are passed in, so this module itself never imports ROS.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from graphloc.config import Frames, Sensor
from graphloc.frames import Transform, matrix_to_quat, quat_to_matrix
from graphloc.measurements import Ackermann, Measurement, Odometry, Pose
from graphloc.sources.decode import CONVERTERS, MSGTYPES
from graphloc.sources.msgtypes import typestore
from graphloc.trajectory import State


def ros1_type(kind: str) -> str:
    """'sensor_msgs/Imu': the ROS 1 spelling of the type a sensor kind reads."""
    return MSGTYPES[kind].replace("/msg/", "/")


def measurement_from_bytes(raw: bytes, sensor: Sensor) -> Measurement:
    """One serialized ROS 1 message of ``sensor``'s kind as a graphloc measurement."""
    msg = typestore(1).deserialize_ros1(raw, MSGTYPES[sensor.kind])
    return CONVERTERS[sensor.kind](msg, sensor)


def sensor_frames(m: Measurement) -> tuple[str, ...]:
    """The frames a measurement's values need a transform to base_link for."""
    if isinstance(m, Odometry):
        return (m.child_frame_id,)  # its pose is in the world frame, its twist in the child
    if isinstance(m, Pose | Ackermann):
        return ()  # a pose is in a world frame; an Ackermann report is of the chassis
    return (m.frame_id,)


def _covariance(cov: np.ndarray | None) -> list[float]:
    return [0.0] * 36 if cov is None else [float(v) for v in np.asarray(cov).reshape(36)]


def stamp(time_cls: Any, t: float) -> Any:
    """rospy.Time from float seconds, without float rounding in the nanoseconds."""
    secs = int(np.floor(t))
    nsecs = int(round((t - secs) * 1e9))
    if nsecs >= 1_000_000_000:
        secs, nsecs = secs + 1, nsecs - 1_000_000_000
    return time_cls(secs, nsecs)


def odometry_msg(odometry_cls: Any, time_cls: Any, state: State, world_frame: str,
                 base_link_frame: str) -> Any:
    """nav_msgs/Odometry as robot_localization publishes it on odometry/filtered."""
    msg = odometry_cls()
    msg.header.stamp = stamp(time_cls, state.t)
    msg.header.frame_id = world_frame
    msg.child_frame_id = base_link_frame
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = (float(v) for v in state.position)
    q.x, q.y, q.z, q.w = (float(v) for v in state.orientation)
    msg.pose.covariance = _covariance(state.pose_covariance)
    v, w = msg.twist.twist.linear, msg.twist.twist.angular
    v.x, v.y, v.z = (float(x) for x in state.linear_velocity)
    w.x, w.y, w.z = (float(x) for x in state.angular_velocity)
    msg.twist.covariance = _covariance(state.twist_covariance)
    return msg


def state_transform(state: State) -> Transform:
    """world <- base_link of a state."""
    return Transform(quat_to_matrix(np.asarray(state.orientation, dtype=float)),
                     np.asarray(state.position, dtype=float))


def world_transform(
    state: State, frames: Frames, odom_base: Callable[[], Transform | None]
) -> tuple[str, str, Transform] | None:
    """(parent, child, parent <- child) of the transform robot_localization broadcasts.

    world_frame == odom_frame: odom -> base_link, the state itself. world_frame ==
    map_frame: map -> odom = (map <- base_link) (odom <- base_link)^-1, with odom <- base_link
    from tf (``odom_base``; None if it is not there: nothing to publish).
    """
    world_base = state_transform(state)
    if frames.world_frame == frames.map_frame and frames.map_frame != frames.odom_frame:
        ob = odom_base()
        if ob is None:
            return None
        return frames.map_frame, frames.odom_frame, world_base @ ob.inverse()
    return frames.world_frame, frames.base_link_frame, world_base


def transform_from_msg(tf: Any) -> Transform:
    """A geometry_msgs/Transform (parent <- child) as a graphloc Transform."""
    r, t = tf.rotation, tf.translation
    return Transform(quat_to_matrix(np.array([r.x, r.y, r.z, r.w])), np.array([t.x, t.y, t.z]))


def transform_msg(stamped_cls: Any, time_cls: Any, t: float, parent: str, child: str,
                  transform: Transform) -> Any:
    """geometry_msgs/TransformStamped parent <- child."""
    msg = stamped_cls()
    msg.header.stamp = stamp(time_cls, t)
    msg.header.frame_id = parent
    msg.child_frame_id = child
    tr, rot = msg.transform.translation, msg.transform.rotation
    tr.x, tr.y, tr.z = (float(v) for v in transform.translation)
    rot.x, rot.y, rot.z, rot.w = (float(v) for v in matrix_to_quat(transform.rotation))
    return msg
