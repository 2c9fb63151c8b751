"""The simulated sensors' specifications, as a scenario file writes them: rates, noise, biases,
mounts (lever arms), dropout windows and multipath. ``sim.sensors`` samples them."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from graphloc.config import StaticTransform
from graphloc.config.base import Model
from graphloc.frames import rpy_to_matrix

Vec3 = tuple[float, float, float]


class Window(Model):
    """[start, end) in seconds from the start of the simulation."""

    start: float = Field(ge=0)
    end: float

    @model_validator(mode="after")
    def _ordered(self) -> Window:
        if not self.end > self.start:
            raise ValueError("end must be after start")
        return self


class Mount(Model):
    """Where a sensor sits on base_link: its frame, lever arm (m) and rotation (deg)."""

    frame: str
    translation: Vec3 = (0.0, 0.0, 0.0)
    rpy_deg: Vec3 = (0.0, 0.0, 0.0)

    @property
    def rotation(self) -> np.ndarray:
        """base_link <- sensor."""
        return rpy_to_matrix(*np.radians(self.rpy_deg))

    def static_transform(self, base_link: str = "base_link") -> StaticTransform:
        roll, pitch, yaw = np.radians(self.rpy_deg)
        return StaticTransform(
            parent=base_link,
            child=self.frame,
            translation=self.translation,
            rpy=(float(roll), float(pitch), float(yaw)),
        )


class SensorSpec(Model):
    name: str
    rate: float = Field(gt=0)  # Hz
    dropouts: tuple[Window, ...] = ()  # no messages in these windows


class Multipath(Model):
    """Reflections: jumps of ``jump`` (min, max) m, horizontal in a random direction, each
    lasting ``duration`` (min, max) s, starting at random ``per_minute`` times a minute."""

    per_minute: float = Field(1.0, gt=0)
    jump: tuple[float, float] = (10.0, 50.0)
    duration: tuple[float, float] = (2.0, 10.0)


class GnssSpec(SensorSpec):
    name: str = "gnss"
    topic: str = "/gps/fix"
    rate: float = Field(5.0, gt=0)
    mount: Mount = Mount(frame="gps_link", translation=(0.0, 0.0, 1.5))
    horizontal_stddev: float = Field(0.3, ge=0)  # m, white
    vertical_stddev: float = Field(0.6, ge=0)
    bias_horizontal_stddev: float = Field(0.5, ge=0)  # m, Gauss-Markov, stationary
    bias_vertical_stddev: float = Field(1.0, ge=0)
    bias_time_constant: float = Field(60.0, gt=0)  # s
    status: int = 0  # NavSatStatus of every fix (0 FIX, 2 GBAS_FIX for RTK)
    multipath: Multipath | None = None
    # In dropout windows the receiver publishes nothing, or NO_FIX messages without position.
    dropout_reports: Literal["nothing", "no_fix"] = "nothing"
    # Asked of the estimators, as a user facing this receiver would configure them: the
    # graph's robust kernel on its fix factors (and the filters' reweighting), and
    # robot_localization's Mahalanobis gate on each fix (None: no gate, its default).
    robust_kernel: Literal["none", "huber", "cauchy"] = "none"
    pose_rejection_threshold: float | None = Field(None, gt=0)

    @property
    def variance(self) -> np.ndarray:
        """Stationary ENU error variances (white + bias)."""
        h = self.horizontal_stddev**2 + self.bias_horizontal_stddev**2
        v = self.vertical_stddev**2 + self.bias_vertical_stddev**2
        return np.array([h, h, v])


class ImuSpec(SensorSpec):
    name: str = "imu"
    topic: str = "/imu/data"
    rate: float = Field(100.0, gt=0)
    mount: Mount = Mount(frame="imu_link")
    accel_noise_density: float = Field(0.02, ge=0)  # m/s^2/sqrt(Hz)
    gyro_noise_density: float = Field(3e-4, ge=0)  # rad/s/sqrt(Hz)
    accel_bias_random_walk: float = Field(1e-4, ge=0)  # m/s^3/sqrt(Hz)
    gyro_bias_random_walk: float = Field(1e-5, ge=0)  # rad/s^2/sqrt(Hz)
    accel_bias: Vec3 = (0.0, 0.0, 0.0)  # initial bias, m/s^2
    gyro_bias: Vec3 = (0.0, 0.0, 0.0)  # rad/s
    orientation: bool = False  # also report the IMU's orientation (an AHRS)
    orientation_stddev_deg: Vec3 = (0.5, 0.5, 2.0)  # roll, pitch, yaw noise
    # The AHRS's heading reference is not ENU (a magnetometer's, its own start-up's): it
    # reports the true yaw minus this, so ENU yaw = reported yaw + offset.
    orientation_yaw_offset_deg: float = 0.0
    gravity: float = 9.80665


class ChassisSpec(SensorSpec):
    name: str = "chassis"
    odom_topic: str | None = "/chassis/odom"  # nav_msgs/Odometry
    ackermann_topic: str | None = "/chassis/ackermann"  # ackermann_msgs/AckermannDriveStamped
    rate: float = Field(50.0, gt=0)
    odom_frame: str = "odom"
    speed_scale_error: float = 0.0  # reported = (1 + error) * wheel speed
    steering_offset_deg: float = 0.0
    speed_stddev: float = Field(0.05, ge=0)  # m/s, white
    steering_stddev_deg: float = Field(0.3, ge=0)
    noise_at_rest: bool = False  # False: a standing vehicle reports exactly 0 m/s
    speed_quantum: float = Field(0.0, ge=0)  # m/s, 0: none
    steering_quantum_deg: float = Field(0.0, ge=0)
    lateral_stddev: float = Field(0.05, gt=0)  # m/s, the vy variance the twist reports
    # Constant pose covariance diagonal (x y z roll pitch yaw), as chassis controllers report.
    pose_variance: tuple[float, float, float, float, float, float] = (
        0.01, 0.01, 1e-6, 1e-6, 1e-6, 0.01
    )
    fuse_as: Literal["odometry", "ackermann"] = "odometry"  # what the configuration fuses

    @model_validator(mode="after")
    def _topics(self) -> ChassisSpec:
        if self.odom_topic is None and self.ackermann_topic is None:
            raise ValueError("give odom_topic, ackermann_topic or both")
        if getattr(self, f"{'odom' if self.fuse_as == 'odometry' else 'ackermann'}_topic") is None:
            raise ValueError(f"fuse_as '{self.fuse_as}' needs its topic")
        return self

    @property
    def steering_stddev(self) -> float:
        return math.radians(self.steering_stddev_deg)

    @property
    def speed_variance(self) -> float:
        return self.speed_stddev**2 + self.speed_quantum**2 / 12.0

    @property
    def steering_variance(self) -> float:
        return self.steering_stddev**2 + math.radians(self.steering_quantum_deg) ** 2 / 12.0
