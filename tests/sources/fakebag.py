"""Tiny ROS 1 bags written with rosbags, for the cases real logs do not have."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag1 import Writer

from graphloc.sources.msgtypes import typestore

STORE = typestore(1)
T = STORE.types


def stamp(t: float) -> Any:
    sec = int(np.floor(t))
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))


def header(t: float, frame: str) -> Any:
    return T["std_msgs/msg/Header"](seq=0, stamp=stamp(t), frame_id=frame)


def vec(v: Sequence[float]) -> Any:
    return T["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2])


def quat(q: Sequence[float]) -> Any:
    return T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])


def cov(diag: Sequence[float]) -> np.ndarray:
    return np.diag(np.asarray(diag, dtype=float)).ravel()


def imu(t: float, frame: str = "imu_link", q=(0, 0, 0, 1), w=(0.1, 0.2, 0.3),
        a=(0.0, 0.0, 9.8), ocov=(0.01,) * 3, wcov=(0.001,) * 3, acov=(0.1,) * 3) -> Any:
    def c(d):  # None: "not provided" (covariance[0] = -1)
        return np.array([-1.0] + [0.0] * 8) if d is None else cov(d)

    return T["sensor_msgs/msg/Imu"](
        header=header(t, frame), orientation=quat(q), orientation_covariance=c(ocov),
        angular_velocity=vec(w), angular_velocity_covariance=c(wcov),
        linear_acceleration=vec(a), linear_acceleration_covariance=c(acov))


def navsatfix(t: float, lat: float, lon: float, alt: float, status: int = 0,
              frame: str = "/gps", pcov=(1.0, 1.0, 4.0)) -> Any:
    return T["sensor_msgs/msg/NavSatFix"](
        header=header(t, frame), status=T["sensor_msgs/msg/NavSatStatus"](status=status,
                                                                          service=1),
        latitude=lat, longitude=lon, altitude=alt, position_covariance=cov(pcov),
        position_covariance_type=2)


def pose_cov(p=(1.0, 2.0, 3.0), q=(0, 0, 0, 1), c=(0.1,) * 6) -> Any:
    return T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](
            x=p[0], y=p[1], z=p[2]), orientation=quat(q)), covariance=cov(c))


def twist_cov(v=(1.0, 0.0, 0.0), w=(0.0, 0.0, 0.5), c=(0.01,) * 6) -> Any:
    return T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=vec(v), angular=vec(w)), covariance=cov(c))


def odometry(t: float, frame: str = "odom", child: str = "base_link", **kw) -> Any:
    return T["nav_msgs/msg/Odometry"](header=header(t, frame), child_frame_id=child,
                                      pose=pose_cov(), twist=twist_cov(**kw))


def pose(t: float, frame: str = "map", **kw) -> Any:
    return T["geometry_msgs/msg/PoseWithCovarianceStamped"](header=header(t, frame),
                                                            pose=pose_cov(**kw))


def twist(t: float, frame: str = "base_link", **kw) -> Any:
    return T["geometry_msgs/msg/TwistWithCovarianceStamped"](header=header(t, frame),
                                                             twist=twist_cov(**kw))


def accel(t: float, frame: str = "base_link", a=(0.5, 0.0, 0.0), c=(0.2,) * 6) -> Any:
    return T["geometry_msgs/msg/AccelWithCovarianceStamped"](
        header=header(t, frame), accel=T["geometry_msgs/msg/AccelWithCovariance"](
            accel=T["geometry_msgs/msg/Accel"](linear=vec(a), angular=vec((0, 0, 0))),
            covariance=cov(c)))


def ackermann(t: float, speed: float, steering: float, frame: str = "base_link") -> Any:
    return T["ackermann_msgs/msg/AckermannDriveStamped"](
        header=header(t, frame), drive=T["ackermann_msgs/msg/AckermannDrive"](
            steering_angle=steering, steering_angle_velocity=0.0, speed=speed,
            acceleration=0.0, jerk=0.0))


def tf(t: float, *transforms: tuple[str, str, Sequence[float], Sequence[float]]) -> Any:
    """A TFMessage of (parent, child, translation, quaternion xyzw)."""
    return T["tf2_msgs/msg/TFMessage"](transforms=[
        T["geometry_msgs/msg/TransformStamped"](
            header=header(t, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=vec(p), rotation=quat(q)))
        for parent, child, p, q in transforms])


def write_bag(path: Path, messages: Sequence[tuple[str, Any, float]]) -> Path:
    """(topic, message, receive time s) in the order given, as a ROS 1 bag."""
    conns: dict[str, Any] = {}
    with Writer(path) as writer:
        for topic, msg, t in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=STORE)
            writer.write(conns[topic], int(round(t * 1e9)),
                         STORE.serialize_ros1(msg, msg.__msgtype__))
    return path
