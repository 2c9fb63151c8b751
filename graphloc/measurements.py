"""Measurements: frozen, typed records in SI units, one per message.

Every record carries ``t`` (header stamp, float seconds), ``sensor`` (the name the
configuration gives the sensor) and ``frame_id`` (the frame its values are expressed in).
Vectors are numpy float arrays; quaternions are (x, y, z, w) as ROS has them. Covariances
follow the ROS message layouts: 3x3 for vectors, 6x6 over (x, y, z, rot x, rot y, rot z)
for poses and twists.

A field group the stream found unusable (NaN/Inf values, an invalid covariance, or a
"not provided" marker) is ``None``: estimators fuse what is present and never see a NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

Vector = np.ndarray  # shape (3,)
Quaternion = np.ndarray  # shape (4,), (x, y, z, w)
Matrix = np.ndarray  # shape (3, 3) or (6, 6)


class FixStatus(IntEnum):
    """sensor_msgs/NavSatStatus.status."""

    NO_FIX = -1
    FIX = 0
    SBAS_FIX = 1
    GBAS_FIX = 2


@dataclass(frozen=True, slots=True)
class Imu:
    """sensor_msgs/Imu: orientation of the IMU frame in the world, body rates, specific force."""

    t: float
    sensor: str
    frame_id: str
    orientation: Quaternion | None
    orientation_covariance: Matrix | None
    angular_velocity: Vector | None  # rad/s, IMU frame
    angular_velocity_covariance: Matrix | None
    linear_acceleration: Vector | None  # m/s^2, IMU frame, gravity included
    linear_acceleration_covariance: Matrix | None


@dataclass(frozen=True, slots=True)
class Gnss:
    """sensor_msgs/NavSatFix, with its position in the local world frame once a datum is known.

    ``position`` is the antenna position in local ENU (m) about the stream's datum; sources
    whose data is already metric (the KITTI files) fill it directly and leave the geodetic
    fields NaN. ``covariance`` is the 3x3 ENU position covariance (m^2).
    """

    t: float
    sensor: str
    frame_id: str
    latitude: float  # degrees
    longitude: float  # degrees
    altitude: float  # metres above the WGS84 ellipsoid
    covariance: Matrix
    status: FixStatus | int  # an int: a status NavSatStatus does not define
    position: Vector | None = None

    def local_position(self) -> Vector:
        """The position in local ENU, as the stream prepares every fix it passes (the
        estimators trust that preparation: ``sources.checks.MessageChecks``). A fix that
        did not go through it has none yet: that is a caller's error, said plainly."""
        if self.position is None:
            raise ValueError(
                f"{self.sensor}: a Gnss fix without a local position reached an estimator; "
                "prepare measurements with graphloc.sources.MessageChecks (the Stream and "
                "the live nodes do) before process()")
        return self.position


@dataclass(frozen=True, slots=True)
class Odometry:
    """nav_msgs/Odometry: pose of ``child_frame_id`` in ``frame_id``, twist in the child frame."""

    t: float
    sensor: str
    frame_id: str
    child_frame_id: str
    position: Vector | None
    orientation: Quaternion | None
    pose_covariance: Matrix | None  # 6x6
    linear_velocity: Vector | None
    angular_velocity: Vector | None
    twist_covariance: Matrix | None  # 6x6


@dataclass(frozen=True, slots=True)
class Pose:
    """geometry_msgs/PoseWithCovarianceStamped."""

    t: float
    sensor: str
    frame_id: str
    position: Vector | None
    orientation: Quaternion | None
    covariance: Matrix | None  # 6x6


@dataclass(frozen=True, slots=True)
class Twist:
    """geometry_msgs/TwistWithCovarianceStamped, in ``frame_id`` (a body-fixed frame)."""

    t: float
    sensor: str
    frame_id: str
    linear_velocity: Vector | None
    angular_velocity: Vector | None
    covariance: Matrix | None  # 6x6


@dataclass(frozen=True, slots=True)
class Accel:
    """geometry_msgs/AccelWithCovarianceStamped, in ``frame_id`` (a body-fixed frame)."""

    t: float
    sensor: str
    frame_id: str
    linear_acceleration: Vector | None
    angular_acceleration: Vector | None
    covariance: Matrix | None  # 6x6


@dataclass(frozen=True, slots=True)
class Ackermann:
    """ackermann_msgs/AckermannDriveStamped as reported by the chassis.

    ``speed`` is the rear-axle speed (m/s, negative when reversing) and ``steering_angle``
    the bicycle-model front steering angle (rad, positive to the left). The message has no
    covariance: the variances come from the sensor's configuration.
    """

    t: float
    sensor: str
    frame_id: str
    speed: float
    steering_angle: float
    speed_variance: float
    steering_variance: float


Measurement = Imu | Gnss | Odometry | Pose | Twist | Accel | Ackermann

KINDS: dict[str, type] = {
    "imu": Imu,
    "gnss": Gnss,
    "odometry": Odometry,
    "pose": Pose,
    "twist": Twist,
    "accel": Accel,
    "ackermann": Ackermann,
}
