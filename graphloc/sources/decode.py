"""ROS messages decoded into graphloc.measurements records, one converter per sensor kind.

Values are taken as the message gives them (frames, stamps, covariances); validation is
the Stream's job. The bag reader (rosbag.py) and both live nodes (graphloc.ros) use these.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from graphloc.config import Sensor
from graphloc.frames import sensor_frame
from graphloc.measurements import (
    Accel,
    Ackermann,
    FixStatus,
    Gnss,
    Imu,
    Measurement,
    Odometry,
    Pose,
    Twist,
)

# The message type each sensor kind reads (rosbags spells ROS 1 types the ROS 2 way too).
MSGTYPES = {
    "imu": "sensor_msgs/msg/Imu",
    "gnss": "sensor_msgs/msg/NavSatFix",
    "odometry": "nav_msgs/msg/Odometry",
    "pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "twist": "geometry_msgs/msg/TwistWithCovarianceStamped",
    "accel": "geometry_msgs/msg/AccelWithCovarianceStamped",
    "ackermann": "ackermann_msgs/msg/AckermannDriveStamped",
}

def _stamp(header: Any) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _vec(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


def _quat(q: Any) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w], dtype=float)


def _frame(header: Any, sensor: Sensor) -> str:
    return sensor_frame(sensor, header.frame_id, "")


def _imu(msg: Any, sensor: Sensor) -> Imu:
    def group(cov: np.ndarray) -> np.ndarray | None:
        # REP-145 / sensor_msgs/Imu: covariance[0] == -1 means "this field is not provided".
        return None if cov[0] == -1 else np.asarray(cov, dtype=float).reshape(3, 3)

    ocov = group(msg.orientation_covariance)
    gcov = group(msg.angular_velocity_covariance)
    acov = group(msg.linear_acceleration_covariance)
    return Imu(
        t=_stamp(msg.header), sensor=sensor.name, frame_id=_frame(msg.header, sensor),
        orientation=None if ocov is None else _quat(msg.orientation),
        orientation_covariance=ocov,
        angular_velocity=None if gcov is None else _vec(msg.angular_velocity),
        angular_velocity_covariance=gcov,
        linear_acceleration=None if acov is None else _vec(msg.linear_acceleration),
        linear_acceleration_covariance=acov,
    )


def _gnss(msg: Any, sensor: Sensor) -> Gnss:
    status = int(msg.status.status)
    return Gnss(
        t=_stamp(msg.header), sensor=sensor.name, frame_id=_frame(msg.header, sensor),
        latitude=float(msg.latitude), longitude=float(msg.longitude),
        altitude=float(msg.altitude),
        covariance=np.asarray(msg.position_covariance, dtype=float).reshape(3, 3),
        status=FixStatus(status) if status in FixStatus._value2member_map_ else status,
    )


def _odometry(msg: Any, sensor: Sensor) -> Odometry:
    pose, twist = msg.pose, msg.twist
    return Odometry(
        t=_stamp(msg.header), sensor=sensor.name, frame_id=_frame(msg.header, sensor),
        child_frame_id=msg.child_frame_id.lstrip("/"),
        position=_vec(pose.pose.position), orientation=_quat(pose.pose.orientation),
        pose_covariance=np.asarray(pose.covariance, dtype=float).reshape(6, 6),
        linear_velocity=_vec(twist.twist.linear), angular_velocity=_vec(twist.twist.angular),
        twist_covariance=np.asarray(twist.covariance, dtype=float).reshape(6, 6),
    )


def _pose(msg: Any, sensor: Sensor) -> Pose:
    return Pose(
        t=_stamp(msg.header), sensor=sensor.name, frame_id=_frame(msg.header, sensor),
        position=_vec(msg.pose.pose.position), orientation=_quat(msg.pose.pose.orientation),
        covariance=np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6),
    )


def _twist(msg: Any, sensor: Sensor) -> Twist:
    return Twist(
        t=_stamp(msg.header), sensor=sensor.name, frame_id=_frame(msg.header, sensor),
        linear_velocity=_vec(msg.twist.twist.linear),
        angular_velocity=_vec(msg.twist.twist.angular),
        covariance=np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6),
    )


def _accel(msg: Any, sensor: Sensor) -> Accel:
    return Accel(
        t=_stamp(msg.header), sensor=sensor.name, frame_id=_frame(msg.header, sensor),
        linear_acceleration=_vec(msg.accel.accel.linear),
        angular_acceleration=_vec(msg.accel.accel.angular),
        covariance=np.asarray(msg.accel.covariance, dtype=float).reshape(6, 6),
    )


def _ackermann(msg: Any, sensor: Sensor) -> Ackermann:
    return Ackermann(
        t=_stamp(msg.header), sensor=sensor.name, frame_id=_frame(msg.header, sensor),
        speed=float(msg.drive.speed), steering_angle=float(msg.drive.steering_angle),
        speed_variance=sensor.speed_stddev**2, steering_variance=sensor.steering_stddev**2,
    )


CONVERTERS: dict[str, Callable[[Any, Sensor], Measurement]] = {
    "imu": _imu, "gnss": _gnss, "odometry": _odometry, "pose": _pose, "twist": _twist,
    "accel": _accel, "ackermann": _ackermann,
}
