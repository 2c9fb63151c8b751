"""Measurements -> (z, R, fields) in base_link / the world frame, the way ekf_node prepares them.

Every message splits into parts, each fused on its own and gated by its own threshold,
as robot_localization's callbacks do: odometry -> pose + twist; IMU -> orientation +
angular velocity + linear acceleration (ungated parts may fuse stacked: parts.stack(); the
commonest message has a direct path, fastpath.DirectImu). A part carries the 15-field
layout it measures: the sensor's mask is given in the sensor's frame and rotated with the
data (layout.rotate_mask).

This module is the shared machinery (mounts, layouts, covariances, stamps, thresholds) and
the dispatch by kind; each kind's preparation has its own module:

- sensor_pose.py: poses and an IMU's orientation (the mount's angles subtracted, then the
  angle vector turned by the mount's yaw only; differential and relative poses);
- sensor_twist.py: twists, an IMU's angular velocity (v_base = R v + t x w, w the filter's
  rates) and Ackermann reports (graphloc.kinematics; robot_localization has none);
- sensor_accel.py: linear accelerations, gravity removed in the IMU frame first, with the
  IMU's own orientation, and only then rotated into base_link (the other order misses the
  Husky answer by 62 m);
- sensor_gnss.py: a fix measures the antenna at p + R(rpy) t_lever.

two_d_mode: every part also carries z roll pitch vz vroll vpitch az = 0, variance 1e-6.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from typing import Protocol

import numpy as np

from graphloc.alignment import aligned_sources
from graphloc.config import Config, Sensor
from graphloc.counts import Reason, SensorFusion
from graphloc.ekf.fastpath import DirectImu, Memo
from graphloc.ekf.filter import augmented_states
from graphloc.ekf.gnss_bias import GnssBiases
from graphloc.ekf.layout import Groups, Layout, Mount
from graphloc.ekf.parts import TWO_D_FIELDS, TWO_D_VARIANCE, Part
from graphloc.ekf.sensor_accel import AccelModels
from graphloc.ekf.sensor_gnss import GnssModel
from graphloc.ekf.sensor_pose import PoseModels
from graphloc.ekf.sensor_twist import TwistModels
from graphloc.ekf.state import N
from graphloc.ekf.yaw_offset import YawOffsets
from graphloc.frames import FrameTree, Mounts, sensor_frame
from graphloc.measurements import (
    Accel,
    Ackermann,
    Gnss,
    Imu,
    Measurement,
    Odometry,
    Pose,
    Twist,
)

_GROUP_THRESHOLD = {
    "pose": "pose_rejection_threshold",
    "twist": "twist_rejection_threshold",
    "angular_velocity": "angular_velocity_rejection_threshold",
    "linear_acceleration": "linear_acceleration_rejection_threshold",
}


class CovarianceOf(Protocol):
    """The signature of SensorModels._covariance, for the classes it is made of."""

    def __call__(self, lay: Layout, start: int, cov: np.ndarray,
                 rot: np.ndarray | None = None, cache: bool = True) -> np.ndarray: ...


class PartOf(Protocol):
    """The signature of SensorModels._part, for the classes it is made of."""

    def __call__(self, s: Sensor, t: float, group: str, lay: Layout,
                 z15: np.ndarray | list[float], r: np.ndarray, threshold: float,
                 lever: tuple[np.ndarray, np.ndarray] | None = None) -> Part: ...


class SensorModels(PoseModels, TwistModels, AccelModels, GnssModel):
    """Turns each measurement into its parts, given the filter's current state: the shared
    machinery and the dispatch here, the models per kind in the classes it is made of."""

    def __init__(self, config: Config, frames: FrameTree,
                 skip: Callable[[str, Reason], None] | None = None,
                 gnss_biases: GnssBiases | None = None,
                 yaw_offsets: YawOffsets | None = None):
        self.config = config
        # the receivers with bias states and the sources with yaw offsets: the filter's
        # (None: a filter without any, or the models alone, a test's: every such receiver
        # or source of the configuration, none of them if it has none)
        if gnss_biases is None or yaw_offsets is None:
            biases, offsets = augmented_states(config)
            gnss_biases = biases if gnss_biases is None else gnss_biases
            yaw_offsets = offsets if yaw_offsets is None else yaw_offsets
        self.gnss_biases, self.yaw_offsets = gnss_biases, yaw_offsets
        self.frames = frames
        self.mounts = Mounts(frames, config.frames.base_link_frame)
        self.base = config.frames.base_link_frame
        self.world = config.frames.world_frame
        self.two_d = config.two_d_mode
        self.sensors = {s.name: s for s in config.sensors}
        self._mounts: dict[tuple[str, str], Mount] = {}
        self._layouts: dict[tuple, Layout] = {}
        # per sensor, part and frame: the mount, the layout and the rejection threshold
        self._plans: dict[tuple, tuple[Mount, Layout, float]] = {}
        self._thresholds: dict[tuple[str, str], float] = {}
        self._cov_cache = Memo(4096)  # R by layout, start and covariance (fastpath)
        self._last_stamp: dict[tuple[str, str], float] = {}  # per sensor and part
        self._previous: dict[str, tuple] = {}  # differential: last pose, covariance, stamp
        self._initial: dict[str, tuple] = {}  # relative: the first pose
        # (sensor, why a message or a part of it is not used): the node's counts; alone
        # (a test of the models), they are kept here.
        self.skipped: defaultdict[str, SensorFusion] = defaultdict(SensorFusion)
        self._skip = skip or (lambda sensor, reason: self.skipped[sensor].skip(reason))
        self._groups = {s.name: Groups.of(s.fuse) for s in config.sensors}
        # The direct path of the commonest message (fastpath.DirectImu)
        self.stacked_imu = DirectImu(self)
        # Heading alignment (ekf.heading): the base_link yaw (t, yaw, variance) each source
        # aligned to ENU reported last, before its offset: for the aligner, and the start of
        # the offset.
        self.source_yaw: dict[str, tuple[float, float, float]] = {}
        # The pose and odometry sources among them (an odometry frame is not ENU).
        self.aligned_poses = {a.name for a in aligned_sources(config) if a.kind != "imu"}

    # -- helpers -------------------------------------------------------------------------
    def mount(self, target: str, frame: str) -> Mount:
        key = (target, frame)
        m = self._mounts.get(key)
        if m is None:
            m = self._mounts[key] = Mount.of(self.mounts.lookup(target, frame))
        return m

    def _older(self, key: tuple[str, str], t: float) -> bool:
        """Stamped before the previous message of the (sensor, part)?"""
        last = self._last_stamp.get(key)
        return last is not None and t < last

    def _newer(self, sensor: str, part: str, t: float) -> bool:
        """robot_localization ignores a message stamped before its topic's previous one."""
        key = (sensor, part)
        if self._older(key, t):
            self._skip(sensor, Reason.OLDER_THAN_PREVIOUS)
            return False
        self._last_stamp[key] = t
        return True

    def layout(self, key: tuple, mask15: tuple[bool, ...]) -> Layout:
        lay = self._layouts.get(key)
        if lay is None:
            mask = list(mask15)
            if self.two_d:
                for f in TWO_D_FIELDS:
                    mask[f] = True
            lay = self._layouts[key] = Layout.of(tuple(mask))
        return lay

    def _covariance(self, lay: Layout, start: int, cov: np.ndarray,
                    rot: np.ndarray | None = None, cache: bool = True) -> np.ndarray:
        """R over the layout's fields: rot cov rot^T placed at state field ``start``, plus the
        two_d_mode pseudo-variances. Cached, as a sensor mostly repeats its covariance."""
        key = (id(lay), start, cov.tobytes()) if cache else None
        r = self._cov_cache.get(key) if cache else None
        if r is None:
            c = cov if rot is None else rot.dot(cov).dot(rot.T)
            n = c.shape[0]
            c15 = np.zeros((N, N))
            c15[start:start + n, start:start + n] = c
            if self.two_d:
                # The pseudo-measurements are independent of the measured fields: clear the
                # rows and columns too, or a measured correlation (an IMU's roll-yaw) leaves
                # R indefinite. ekf_node overwrites the diagonal only; this is the safe reading.
                for f in TWO_D_FIELDS:
                    c15[f, :] = 0.0
                    c15[:, f] = 0.0
                    c15[f, f] = TWO_D_VARIANCE
            r = c15.take(lay.idx, 0).take(lay.idx, 1)
            if cache:
                self._cov_cache.remember(key, r)
        return r

    def _threshold(self, s: Sensor, group: str) -> float:
        """The sensor's rejection threshold of a part group (pose, twist, ...)."""
        key = (s.name, group)
        thr = self._thresholds.get(key)
        if thr is None:
            thr = self._thresholds[key] = getattr(s, _GROUP_THRESHOLD[group])
        return thr

    def _measured(self, lay: Layout, z15: np.ndarray | list[float]) -> tuple[float, ...]:
        """z15: the 15 state fields (array or list), of which the layout's are measured."""
        if self.two_d:
            for f in TWO_D_FIELDS:
                z15[f] = 0.0
        # (mypy cannot narrow by ``type(z15) is list``: the else branch holds the array)
        return lay.pick(z15 if type(z15) is list else z15.tolist())  # type: ignore[union-attr]

    def _part(self, s: Sensor, t: float, group: str, lay: Layout,
              z15: np.ndarray | list[float], r: np.ndarray, threshold: float,
              lever: tuple[np.ndarray, np.ndarray] | None = None) -> Part:
        return Part(t, s.name, (group,), lay.idx, self._measured(lay, z15), r, threshold,
                    lay.angle_pos, lever)

    # -- dispatch ------------------------------------------------------------------------
    def parts(self, m: Measurement, x: np.ndarray) -> list[Part]:
        s = self.sensors.get(m.sensor)
        if s is None:
            self._skip(m.sensor, Reason.UNKNOWN_SENSOR)
            return []
        frame = sensor_frame(s, m.frame_id, "")  # empty: each kind's default, below
        fuse = s.fuse
        g = self._groups[s.name]
        out: list[Part] = []
        if isinstance(m, Imu):
            self._imu(s, g, m, frame, x, out)
        elif isinstance(m, Odometry):
            if g.pose:
                if m.position is None or m.orientation is None or m.pose_covariance is None:
                    self._skip(s.name, Reason.POSE_MISSING)
                elif self._newer(s.name, "pose", m.t):
                    self._pose_or_aligned(s, m.t, frame, m.position, m.orientation,
                                          m.pose_covariance, x, out)
            if g.twist:
                if (m.linear_velocity is None or m.angular_velocity is None
                        or m.twist_covariance is None):
                    self._skip(s.name, Reason.TWIST_MISSING)
                elif self._newer(s.name, "twist", m.t):
                    child = (m.child_frame_id or self.base).lstrip("/")
                    self._twist(s, m.t, child, tuple(m.linear_velocity.tolist()),
                                tuple(m.angular_velocity.tolist()), m.twist_covariance,
                                fuse[6:12], "twist", x, out)
        elif isinstance(m, Pose):
            if m.position is None or m.orientation is None or m.covariance is None:
                self._skip(s.name, Reason.POSE_MISSING)
            elif g.pose and self._newer(s.name, "pose", m.t):
                self._pose_or_aligned(s, m.t, frame, m.position, m.orientation, m.covariance,
                                      x, out)
        elif isinstance(m, Twist):
            if m.linear_velocity is None or m.angular_velocity is None or m.covariance is None:
                self._skip(s.name, Reason.TWIST_MISSING)
            elif g.twist and self._newer(s.name, "twist", m.t):
                self._twist(s, m.t, frame or self.base, tuple(m.linear_velocity.tolist()),
                            tuple(m.angular_velocity.tolist()), m.covariance, fuse[6:12],
                            "twist", x, out)
        elif isinstance(m, Accel):
            if m.linear_acceleration is None or m.covariance is None:
                self._skip(s.name, Reason.ACCELERATION_MISSING)
            elif g.accel and self._newer(s.name, "acceleration", m.t):
                self._accel(s, m.t, frame or self.base, m.linear_acceleration,
                            m.covariance[:3, :3], None, x, out)
        elif isinstance(m, Ackermann):
            if self._newer(s.name, "twist", m.t):
                self._ackermann(s, m, x, out)
        elif isinstance(m, Gnss):
            self._gnss(s, m, frame or self.base, out)
        else:  # pragma: no cover - the Measurement union is closed
            self._skip(s.name, Reason.UNSUPPORTED_KIND)
        return out

    def _pose_or_aligned(self, s: Sensor, t: float, frame: str, position: np.ndarray,
                         orientation: np.ndarray, cov: np.ndarray, x: np.ndarray,
                         out: list[Part]) -> None:
        """A pose in its frame (ekf_node's), or, aligned to ENU, through its offset."""
        if s.name in self.aligned_poses:
            self._aligned_pose(s, t, position, orientation, cov, s.fuse[0:6], x, out)
        else:
            self._pose(s, t, frame or self.world, position, orientation, cov, s.fuse[0:6],
                       False, x, out)

    # -- IMU ------------------------------------------------------------------------------
    def _imu(self, s: Sensor, g: Groups, m: Imu, frame: str, x: np.ndarray,
             out: list[Part]) -> None:
        frame = frame or self.base
        # sensor_msgs/Imu has no position and no linear velocity: those fields never fuse.
        if g.orientation:
            if m.orientation is None or m.orientation_covariance is None:
                self._skip(s.name, Reason.ORIENTATION_MISSING)
            elif self._newer(s.name, "pose", m.t):
                mask6, offset = g.imu_orientation, None
                if s.name in self.yaw_offsets.sources:
                    offset = self.yaw_offsets.column(s.name)
                    if offset is None:  # the reference is not aligned yet: no yaw
                        mask6 = (*mask6[:5], False)
                        self._skip(s.name, Reason.YAW_BEFORE_ALIGNMENT)
                self._pose(s, m.t, frame, None, m.orientation, m.orientation_covariance,
                           mask6, True, x, out, offset)
        if g.angular:
            if m.angular_velocity is None or m.angular_velocity_covariance is None:
                self._skip(s.name, Reason.ANGULAR_VELOCITY_MISSING)
            elif self._newer(s.name, "twist", m.t):
                self._twist(s, m.t, frame, (0.0, 0.0, 0.0),
                            tuple(m.angular_velocity.tolist()), m.angular_velocity_covariance,
                            g.imu_angular, "angular_velocity", x, out)
        if g.accel:
            if m.linear_acceleration is None or m.linear_acceleration_covariance is None:
                self._skip(s.name, Reason.LINEAR_ACCELERATION_MISSING)
            elif self._newer(s.name, "acceleration", m.t):
                self._accel(s, m.t, frame, m.linear_acceleration,
                            m.linear_acceleration_covariance, m.orientation, x, out)
