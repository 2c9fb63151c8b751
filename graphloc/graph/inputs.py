"""Input conditioning: a measurement's fused fields, in base_link, as a typed observation.

Frames, masks (a sensor's ``fuse`` fields), the configuration's covariance overrides and
noise floors are applied here, once; what comes out is what the factors use.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np

from graphloc.config import Config, Sensor
from graphloc.frames import FrameTree, Transform, quat_to_matrix
from graphloc.graph import factors as F
from graphloc.graph.preintegration import cross
from graphloc.measurements import Ackermann, Gnss, Imu, Odometry, Twist


@dataclass(frozen=True)
class Orientation:
    """base_link's orientation as a sensor reports it (roll, pitch, yaw fused: ``mask``)."""

    t: float
    rotation: gtsam.Rot3
    cov: np.ndarray  # roll, pitch, yaw (rad^2), in base_link
    mask: tuple


@dataclass(frozen=True)
class GnssFix:
    t: float
    position: np.ndarray  # the antenna's, local ENU
    cov: np.ndarray
    arm: np.ndarray  # the antenna in base_link
    status: int


@dataclass(frozen=True)
class BodyTwist:
    """base_link's twist in GTSAM order (angular, linear) and its covariance."""

    t: float
    xi: np.ndarray
    xi_cov: np.ndarray


@dataclass(frozen=True)
class AckermannSample:
    t: float
    speed: float
    steering: float
    speed_variance: float
    steering_variance: float


@dataclass(frozen=True)
class PoseParts:
    """An absolute pose's fused parts: position and rotation (None: not fused)."""

    position: np.ndarray | None
    position_cov: np.ndarray | None
    position_mask: tuple
    rotation: gtsam.Rot3 | None
    rotation_cov: np.ndarray | None
    rotation_mask: tuple


def fuses_any(sensor: Sensor, fields: tuple[str, ...]) -> bool:
    return any(f in sensor.fused for f in fields)


class Inputs:
    """Measurements to observations; fixes that cannot be used are counted here."""

    def __init__(self, config: Config, frames: FrameTree, count: Callable[[str, str], None]):
        self.config = config
        self.cfg = config.graph
        self.frames = frames
        self.base = config.frames.base_link_frame
        self.count = count
        self.skipped_fixes = 0
        self._transforms: dict[str, Transform] = {}

    def transform(self, frame: str) -> Transform:
        """base_link <- frame; a frame nobody defined is taken as base_link itself."""
        frame = frame.lstrip("/")
        if frame not in self._transforms:
            if frame == self.base or not self.frames.has(frame):
                self._transforms[frame] = Transform.identity()
            else:
                self._transforms[frame] = self.frames.lookup(self.base, frame)
        return self._transforms[frame]

    def sensor_transform(self, sensor: Sensor, frame_id: str) -> Transform:
        return self.transform(sensor.frame or frame_id)

    def orientation(self, m: Imu, sensor: Sensor) -> Orientation | None:
        """The IMU's reported orientation as base_link's: R_wb = R_wi R_bi^T."""
        if m.orientation is None or not fuses_any(sensor, ("roll", "pitch", "yaw")):
            return None
        tf = self.sensor_transform(sensor, m.frame_id)
        r_wb = quat_to_matrix(m.orientation) @ tf.rotation.T
        cov = m.orientation_covariance if m.orientation_covariance is not None else np.eye(3) * 1e-2
        cov = tf.rotation @ cov @ tf.rotation.T
        mask = tuple(sensor.fuse[3:6])
        return Orientation(m.t, gtsam.Rot3(r_wb), cov, mask)

    def gnss_fix(self, m: Gnss, sensor: Sensor) -> GnssFix | None:
        if m.position is None or not np.all(np.isfinite(m.position)):
            self.skipped_fixes += 1
            self.count(sensor.name, "no position")
            return None
        if int(m.status) < sensor.min_fix_status:
            self.skipped_fixes += 1
            self.count(sensor.name, "fix status below min_fix_status")
            return None
        arm = self.sensor_transform(sensor, m.frame_id).translation
        return GnssFix(m.t, np.asarray(m.position, float), self._gnss_cov(m, sensor), arm,
                       int(m.status))

    def _gnss_cov(self, m: Gnss, sensor: Sensor) -> np.ndarray:
        if self.cfg.gnss_sigma is not None:
            cov = np.eye(3) * self.cfg.gnss_sigma**2
        elif sensor.covariance is not None:
            cov = np.diag(sensor.covariance).astype(float)
        else:
            cov = np.array(m.covariance, dtype=float)
        if self.config.two_d_mode or not sensor.fuse[2]:
            # robot_localization's two_d_mode: the vehicle lives on z = 0; a fix's height
            # (the least accurate GNSS axis) would only fight the planar prior. Likewise a
            # receiver whose z is not fused (navsat_transform's zero_altitude).
            cov[2, :] = 0.0
            cov[:, 2] = 0.0
            cov[2, 2] = F.BIG_VARIANCE
        return cov

    def twist(self, m: Odometry | Twist, sensor: Sensor) -> BodyTwist | None:
        """Body twist (masked fields) into base_link; None: nothing of it is fused."""
        lin, ang = m.linear_velocity, m.angular_velocity
        cov = m.twist_covariance if isinstance(m, Odometry) else m.covariance
        fuse = sensor.fuse[6:12]
        if lin is None and ang is None or not any(fuse):
            return None
        lin = np.zeros(3) if lin is None else np.asarray(lin, float)
        ang = np.zeros(3) if ang is None else np.asarray(ang, float)
        cov = np.eye(6) * 1e-2 if cov is None else np.array(cov, dtype=float)
        if sensor.covariance is not None:  # the configuration overrides the message
            cov = np.diag(sensor.covariance[-6:]).astype(float)
        free = self.cfg.unfused_twist_sigma**2
        floor = self.cfg.twist_min_sigma**2
        for i, on in enumerate(fuse):
            if not on or (i < 3 and m.linear_velocity is None) or (i >= 3 and m.angular_velocity
                                                                   is None):
                cov[i, :] = 0.0
                cov[:, i] = 0.0
                cov[i, i] = free
                (lin if i < 3 else ang)[i % 3] = 0.0
        cov += np.eye(6) * floor
        slip = self.cfg.odometry_slip_fraction
        if slip > 0.0 and isinstance(m, Odometry):
            # Wheel odometry errs in proportion to the speed (slip, tyre radius), which a
            # message's covariance rarely says: each fused linear axis gets that much more.
            speed2 = float(lin @ lin)
            for i in range(3):
                if fuse[i]:
                    cov[i, i] += slip * slip * speed2
        tf = self.sensor_transform(sensor, m.child_frame_id if isinstance(m, Odometry)
                                   else m.frame_id)
        if not tf.is_identity:
            ang_b = tf.rotation @ ang
            lin = tf.rotation @ lin + cross(tf.translation, ang_b)
            ang = ang_b
            cov = tf.rotate_covariance(cov)
        # GTSAM order: (angular, linear)
        xi = np.concatenate([ang, lin])
        perm = [3, 4, 5, 0, 1, 2]
        return BodyTwist(m.t, xi, cov[np.ix_(perm, perm)])

    def ackermann(self, m: Ackermann, sensor: Sensor) -> AckermannSample:
        sv = m.speed_variance if m.speed_variance > 0 else sensor.speed_stddev**2
        st = m.steering_variance if m.steering_variance > 0 else sensor.steering_stddev**2
        return AckermannSample(m.t, m.speed, m.steering_angle, sv, st)

    def pose(self, sensor: Sensor, position, orientation, cov) -> PoseParts:
        """Partial pose: translation and rotation, masked by the sensor's fuse fields."""
        cov = np.eye(6) * 1e-2 if cov is None else np.asarray(cov, float)
        if sensor.covariance is not None:  # pose sensors list 6, odometry 12 (pose first)
            cov = np.diag(sensor.covariance[:6]).astype(float)
        pmask, rmask = tuple(sensor.fuse[0:3]), tuple(sensor.fuse[3:6])
        p = c_p = r = c_r = None
        if position is not None and any(pmask):
            p = np.asarray(position, float)
            c_p = cov[:3, :3].copy()
        if orientation is not None and any(rmask):
            r = gtsam.Rot3(quat_to_matrix(np.asarray(orientation, float)))
            c_r = cov[3:, 3:].copy()
        return PoseParts(p, c_p, pmask, r, c_r, rmask)
