"""Input conditioning: a measurement's fused fields, in base_link, as a typed observation.

Measurements come prepared by the stream (``sources.checks.MessageChecks``: the fix status,
the configuration's covariance overrides, field validation, GNSS in local ENU), and are
trusted here. What is applied here, once, is the graph's own model: frames (``Mounts``),
masks (a sensor's ``fuse`` fields) and noise floors; what comes out is what the factors use.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from graphloc.config import STATE_FIELDS, Config, Sensor
from graphloc.counts import Reason
from graphloc.frames import FrameTree, Mounts, quat_to_matrix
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


def _rot3(orientation) -> gtsam.Rot3:
    """A quaternion (x, y, z, w) as a Rot3."""
    return gtsam.Rot3(quat_to_matrix(np.asarray(orientation, float)))


_FIELD_INDEX = {f: k for k, f in enumerate(STATE_FIELDS)}


def fuses_any(sensor: Sensor, fields: tuple[str, ...]) -> bool:
    # (Asked at every message: the mask itself, not Sensor.fused's names built anew.)
    return any(sensor.fuse[_FIELD_INDEX[f]] for f in fields)


class Inputs:
    """Prepared measurements to observations."""

    def __init__(self, config: Config, frames: FrameTree):
        self.config = config
        self.cfg = config.graph
        self.mounts = Mounts(frames, config.frames.base_link_frame)
        # differential: per sensor, the previous pose (t, Pose3, ROS-order 6x6 covariance)
        self._previous: dict[str, tuple[float, gtsam.Pose3, np.ndarray]] = {}
        self._first: dict[str, gtsam.Pose3] = {}  # relative: per sensor, its first pose

    def orientation(self, m: Imu, sensor: Sensor) -> Orientation | None:
        """The IMU's reported orientation as base_link's: R_wb = R_wi R_bi^T."""
        if m.orientation is None or not fuses_any(sensor, ("roll", "pitch", "yaw")):
            return None
        tf = self.mounts.of(sensor, m.frame_id)
        r_wb = quat_to_matrix(m.orientation) @ tf.rotation.T
        cov = m.orientation_covariance if m.orientation_covariance is not None else np.eye(3) * 1e-2
        cov = tf.rotation @ cov @ tf.rotation.T
        mask = tuple(sensor.fuse[3:6])
        return Orientation(m.t, gtsam.Rot3(r_wb), cov, mask)

    def gnss_fix(self, m: Gnss, sensor: Sensor) -> GnssFix:
        position = m.local_position()
        arm = self.mounts.lever_arm(sensor, m.frame_id)
        return GnssFix(m.t, np.asarray(position, float), self._gnss_cov(m, sensor), arm,
                       int(m.status))

    def _gnss_cov(self, m: Gnss, sensor: Sensor) -> np.ndarray:
        if self.cfg.gnss_sigma is not None:  # the graph's own setting (config.graph)
            cov = np.eye(3) * self.cfg.gnss_sigma**2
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
        lin = np.zeros(3) if lin is None else np.array(lin, float)
        ang = np.zeros(3) if ang is None else np.array(ang, float)
        cov = np.eye(6) * 1e-2 if cov is None else np.array(cov, dtype=float)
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
        tf = self.mounts.of(sensor, m.child_frame_id if isinstance(m, Odometry)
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
        return AckermannSample(m.t, m.speed, m.steering_angle, m.speed_variance,
                               m.steering_variance)

    def pose(self, sensor: Sensor, position, orientation, cov) -> PoseParts:
        """Partial pose: translation and rotation, masked by the sensor's fuse fields; with
        ``relative`` (robot_localization's), relative to the source's first pose."""
        cov = np.eye(6) * 1e-2 if cov is None else np.asarray(cov, float)
        pmask, rmask = tuple(sensor.fuse[0:3]), tuple(sensor.fuse[3:6])
        rotation: gtsam.Rot3 | None
        if sensor.relative and position is not None and orientation is not None:
            position, rotation = self._relative(sensor, position, orientation)
        else:
            rotation = None if orientation is None else _rot3(orientation)
        p = c_p = r = c_r = None
        if position is not None and any(pmask):
            p = np.asarray(position, float)
            c_p = cov[:3, :3].copy()
        if rotation is not None and any(rmask):
            r = rotation
            c_r = cov[3:, 3:].copy()
        return PoseParts(p, c_p, pmask, r, c_r, rmask)

    def _relative(self, sensor: Sensor, position, orientation) -> tuple[np.ndarray, gtsam.Rot3]:
        """The pose in the frame of the source's first one (as the EKF's: sensor_pose)."""
        pose = gtsam.Pose3(_rot3(orientation), np.asarray(position, float))
        first = self._first.setdefault(sensor.name, pose)
        rel = first.between(pose)
        return np.asarray(rel.translation()), rel.rotation()

    def differential(self, sensor: Sensor, t: float, position, orientation, cov
                     ) -> BodyTwist | Reason:
        """A ``differential`` pose (robot_localization's): the change from the source's
        previous pose, in that pose's frame, over the interval, as a body twist held from
        ``t`` (the EKF's model, ekf.sensor_pose: the two covariances summed, times dt). No
        frame is assumed: the change is the same in any world-from-source alignment. Else
        why not, as the EKF counts it: no pose, the source's first, a repeated stamp."""
        if position is None or orientation is None:
            return Reason.POSE_MISSING
        cov = np.eye(6) * 1e-2 if cov is None else np.asarray(cov, float)
        pose = gtsam.Pose3(_rot3(orientation), np.asarray(position, float))
        prev = self._previous.get(sensor.name)
        self._previous[sensor.name] = (t, pose, cov)
        fuse = sensor.fuse[0:6]  # x y z roll pitch yaw -> vx vy vz vroll vpitch vyaw
        if not any(fuse):
            return Reason.NOTHING_FUSED
        if prev is None:
            return Reason.DIFFERENTIAL_FIRST
        if not t > prev[0]:
            return Reason.DIFFERENTIAL_ZERO_DT
        dt = t - prev[0]
        xi = gtsam.Pose3.Logmap(prev[1].between(pose)) / dt  # (angular, linear)
        both = (cov + prev[2]) * dt
        perm = [3, 4, 5, 0, 1, 2]  # ROS order (linear, angular) -> GTSAM's
        xi_cov = both[np.ix_(perm, perm)] + np.eye(6) * self.cfg.twist_min_sigma**2
        for k, on in enumerate(fuse):
            if not on:
                g = perm.index(k)  # this ROS field's place in GTSAM order
                xi[g] = 0.0
                xi_cov[g, :] = 0.0
                xi_cov[:, g] = 0.0
                xi_cov[g, g] = self.cfg.unfused_twist_sigma**2
        return BodyTwist(t, xi, xi_cov)
