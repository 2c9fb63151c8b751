"""The graphloc configuration: sensors, frames, datum, vehicle, and the estimator sections."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from graphloc.config.base import Model, NonNegative, Positive, Threshold
from graphloc.config.ekf import EkfConfig
from graphloc.config.graph import GraphConfig

# The 15 state fields robot_localization's _config vectors address, in its order.
STATE_FIELDS = (
    "x", "y", "z", "roll", "pitch", "yaw",
    "vx", "vy", "vz", "vroll", "vpitch", "vyaw",
    "ax", "ay", "az",
)

SensorKind = Literal["imu", "gnss", "odometry", "pose", "twist", "accel", "ackermann"]

DEFAULT_FUSE: dict[str, tuple[str, ...]] = {
    "imu": ("roll", "pitch", "yaw", "vroll", "vpitch", "vyaw", "ax", "ay", "az"),
    "gnss": ("x", "y", "z"),
    "odometry": ("vx", "vy", "vz", "vroll", "vpitch", "vyaw"),
    "pose": ("x", "y", "z", "roll", "pitch", "yaw"),
    "twist": ("vx", "vy", "vz", "vroll", "vpitch", "vyaw"),
    "accel": ("ax", "ay", "az"),
    "ackermann": ("vx", "vy", "vyaw"),
}

# robot_localization's floor for a covariance diagonal: smaller variances are raised to it
# (sources.checks), and a covariance override below it is refused.
COVARIANCE_FLOOR = 1e-9

# How many variances a covariance override lists, per kind (the message's diagonal).
COVARIANCE_SIZES = {
    "imu": 9,  # orientation (3), angular velocity (3), linear acceleration (3)
    "gnss": 3,  # east, north, up
    "odometry": 12,  # pose (6), twist (6)
    "pose": 6,
    "twist": 6,
    "accel": 6,
    "ackermann": 2,  # speed, steering angle
}


class ImuNoise(Model):
    """Continuous-time IMU noise for preintegration (defaults: the KITTI metadata file)."""

    accel_noise_density: Positive = 0.01  # m/s^2/sqrt(Hz)
    gyro_noise_density: Positive = 0.000175  # rad/s/sqrt(Hz)
    accel_bias_random_walk: Positive = 0.000167  # m/s^3/sqrt(Hz)
    gyro_bias_random_walk: Positive = 2.91e-6  # rad/s^2/sqrt(Hz)


class Sensor(Model):
    """One input: a topic of one kind, which state fields it fuses, and how."""

    name: str
    kind: SensorKind
    topic: str = Field(pattern=r"^\S+$")  # a topic, or a file of the KITTI drive
    fuse: tuple[bool, ...] = Field(default=None, validate_default=True)
    covariance: tuple[float, ...] | None = None  # variances overriding the message's
    frame: str | None = None  # overrides the messages' frame_id
    timeout: Positive | None = None  # s of silence before the sensor counts as timed out
    differential: bool = False
    relative: bool = False
    pose_rejection_threshold: Threshold = math.inf  # Mahalanobis distance, not squared
    twist_rejection_threshold: Threshold = math.inf
    angular_velocity_rejection_threshold: Threshold = math.inf
    linear_acceleration_rejection_threshold: Threshold = math.inf
    remove_gravitational_acceleration: bool = False
    gravity: Positive = 9.80665
    imu_noise: ImuNoise = ImuNoise()
    # Ackermann chassis report: the message has no covariance.
    speed_stddev: Positive = 0.1  # m/s
    steering_stddev: Positive = 0.02  # rad
    lateral_stddev: Positive = 0.05  # m/s, side slip the no-slip constraint admits
    # GNSS
    min_fix_status: int = 0  # NavSatStatus: fixes below this are not fused
    robust_kernel: Literal["none", "huber", "cauchy"] = "none"
    robust_kernel_width: Positive = 1.345
    # The receiver's error: white plus a Gauss-Markov bias, a share of the reported
    # variance, by receiver class (graphloc.gnss_error: auto, white, code, rtk); the two
    # numbers override the class's.
    gnss_error: Literal["auto", "white", "code", "rtk"] = "auto"
    gnss_bias_fraction: float | None = Field(None, ge=0.0, lt=1.0)
    gnss_bias_time_constant: float | None = Field(None, gt=0.0)  # s
    # Heading reference of an absolute yaw (an IMU's orientation, a pose's or an odometry
    # pose's yaw). When a GNSS receiver makes the world ENU, the source's reference is
    # aligned to it by an estimated offset, ENU yaw = source yaw + offset (graphloc.alignment).
    # navsat_transform's magnetic_declination_radians + yaw_offset give its prior mean;
    # without one it is found from the direction of travel the fixes trace.
    yaw_offset: float | None = None  # rad; None: unknown
    yaw_offset_sigma: Positive = 0.05  # rad, the prior's sigma when yaw_offset is given
    # How far the offset wanders (rad/sqrt(s); 0: constant). A magnetometer's reference
    # moves by tens of degrees near steel and motors (husky_bag1's IMU: ~25 deg within
    # 50 s); an odometry frame's heading drifts with wheel slip.
    yaw_offset_random_walk: NonNegative = 0.02
    # The same for an odometry or pose source's position: its frame's origin drifts from
    # the world (m/sqrt(s)); the offset starts where the first measurement puts it.
    position_offset_random_walk: NonNegative = 0.05

    @field_validator("fuse", mode="before")
    @classmethod
    def _fuse(cls, v: Any, info) -> tuple[bool, ...]:  # noqa: ANN001
        if v is None:
            names = DEFAULT_FUSE[info.data.get("kind", "odometry")]
            return tuple(f in names for f in STATE_FIELDS)
        v = [v] if isinstance(v, str) else list(v)  # (a single field name, not its letters)
        if all(isinstance(x, str) for x in v):
            unknown = [x for x in v if x not in STATE_FIELDS]
            if unknown:
                raise ValueError(f"unknown state fields {unknown}; known: {list(STATE_FIELDS)}")
            return tuple(f in v for f in STATE_FIELDS)
        if len(v) != 15 or not all(isinstance(x, bool) for x in v):
            raise ValueError("needs 15 booleans (x y z roll pitch yaw vx vy vz vroll vpitch "
                             "vyaw ax ay az) or a list of those field names")
        return tuple(v)

    @model_validator(mode="after")
    def _covariance_size(self) -> Sensor:
        n = COVARIANCE_SIZES[self.kind]
        if self.covariance is not None:
            if len(self.covariance) != n:
                raise ValueError(f"covariance of a {self.kind} sensor lists {n} variances")
            if not all(c >= COVARIANCE_FLOOR for c in self.covariance):  # (and finite)
                raise ValueError(f"covariance variances must be finite and >= "
                                 f"{COVARIANCE_FLOOR:g} (robot_localization's floor)")
        return self

    @property
    def fused(self) -> tuple[str, ...]:
        return tuple(f for f, on in zip(STATE_FIELDS, self.fuse, strict=True) if on)


class StaticTransform(Model):
    """parent <- child: the child frame's pose in the parent (translation m, rpy rad)."""

    parent: str
    child: str
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] | None = None
    quaternion: tuple[float, float, float, float] | None = None  # x, y, z, w

    @model_validator(mode="after")
    def _one_rotation(self) -> StaticTransform:
        if self.rpy is not None and self.quaternion is not None:
            raise ValueError("give rpy or quaternion, not both")
        if self.quaternion is not None and math.hypot(*self.quaternion) < 1e-6:
            raise ValueError("quaternion [x, y, z, w] of zero length: no rotation")
        return self


class Frames(Model):
    """REP-105 frame names, as robot_localization names them."""

    map_frame: str = Field("map", min_length=1)
    odom_frame: str = Field("odom", min_length=1)
    base_link_frame: str = Field("base_link", min_length=1)
    world_frame: str = Field("odom", min_length=1)


class Datum(Model):
    """Origin of the local ENU world frame (WGS84 degrees, ellipsoidal metres)."""

    latitude: float = Field(ge=-90, le=90)
    longitude: float = Field(ge=-180, le=180)
    altitude: float = 0.0


class Vehicle(Model):
    wheelbase: Positive = 2.7  # m, rear axle to front axle


class Drop(Model):
    """Withhold one sensor (or '*' for all) from ``start`` to ``end`` s after the log starts."""

    sensor: str
    start: float
    end: float


class StreamConfig(Model):
    reorder_window: NonNegative = 0.5  # s: messages up to this late are put back in stamp order
    drops: tuple[Drop, ...] = ()


class Config(Model):
    sensors: tuple[Sensor, ...]
    frames: Frames = Frames()
    static_transforms: tuple[StaticTransform, ...] = ()
    datum: Datum | None = None  # None: the first valid GNSS fix
    two_d_mode: bool = False
    vehicle: Vehicle = Vehicle()
    stream: StreamConfig = StreamConfig()
    ekf: EkfConfig = EkfConfig()
    graph: GraphConfig = GraphConfig()
    source: Path | None = None  # the file this was loaded from (set by load_config)

    @model_validator(mode="after")
    def _unique_names(self) -> Config:
        if not self.sensors:
            raise ValueError("no sensors configured: nothing to fuse")
        names = [s.name for s in self.sensors]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"sensor names must be unique, repeated: {dupes}")
        return self

    def sensor(self, name: str) -> Sensor:
        for s in self.sensors:
            if s.name == name:
                return s
        raise KeyError(name)
