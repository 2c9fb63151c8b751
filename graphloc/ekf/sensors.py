"""Measurements -> (z, R, fields) in base_link / the world frame, the way ekf_node prepares them.

Every message splits into parts, each fused on its own and gated by its own threshold,
as robot_localization's callbacks do: odometry -> pose + twist; IMU -> orientation +
angular velocity + linear acceleration (ungated parts may fuse stacked: stack(), and
stacked_imu(), the direct path of the commonest message). A part carries the 15-field
layout it measures: the sensor's mask is given in the sensor's frame and rotated with the
data (a rotated mask row with any non-zero entry counts).

robot_localization's quirks kept on purpose (they decide its answers):

- IMU orientation: the mount's roll, pitch, yaw are subtracted from the measured angles
  (each wrapped), then the angle vector is turned by the mount's yaw only.
- IMU gravity is removed in the IMU frame first, with the IMU's own orientation, and
  only then rotated into base_link (the other order misses the Husky answer by 62 m).
- Twist lever arm: v_base = R v + t x w, with w the filter's angular rates.
- two_d_mode: every part also carries z roll pitch vz vroll vpitch az = 0, variance 1e-6.

Inputs robot_localization lacks: Ackermann (speed, steering) becomes a body twist through
graphloc.kinematics; a GNSS fix measures the antenna at p + R(rpy) t_lever.

graphloc extension (not ekf_node ROS 1 behaviour): gravity removal for an IMU that reports
no orientation (KITTI's) uses the filter's own roll and pitch composed with the mount.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from graphloc import kinematics
from graphloc.config import Config, Sensor
from graphloc.ekf.filter import ANGLES, AX, PITCH, ROLL, VX, VYAW, N, X, Z, wrap
from graphloc.frames import FrameTree, Transform, matrix_to_rpy, rpy_to_matrix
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

TWO_D_FIELDS = (Z, ROLL, PITCH, 8, 9, 10, 14)  # z roll pitch vz vroll vpitch az
TWO_D_VARIANCE = 1e-6
MASK_EPS = 1e-6  # robot_localization: a rotated mask row counts when its length >= 1e-6
Rows = tuple[tuple[float, float, float], ...]  # a rotation matrix as Python floats


@dataclass(slots=True)
class Part:
    """One update: fields ``idx`` of the state measured as z with covariance R."""

    t: float
    sensor: str
    # pose | twist | angular_velocity | linear_acceleration | gnss: one, or those of the
    # parts of a message stacked into one update (stack())
    groups: tuple[str, ...]
    idx: np.ndarray
    # z as Python floats: the parts of a message that fuse together (an IMU's rates and
    # accelerations) become one array in all, not one each and then a concatenation
    values: tuple[float, ...]
    R: np.ndarray
    threshold: float
    angle_pos: tuple[int, ...] | None  # positions in idx holding angles (wrapped innovations)
    lever: tuple[np.ndarray, np.ndarray] | None = None  # (antenna lever arm, rows using it)

    @property
    def z(self) -> np.ndarray:
        """The measurement as an array (a new one at every call)."""
        return np.array(self.values)

    def again(self, t: float, values: tuple[float, ...]) -> Part:
        """This update (fields, R, gate) measured anew: for the cached stacks."""
        return Part(t, self.sensor, self.groups, self.idx, values, self.R, self.threshold,
                    self.angle_pos, self.lever)


def stack(parts: list[Part]) -> Part:
    """Ungated, lever-free parts of one message as one update: fields and z end to end, R
    block-diagonal (the parts' noises are independent)."""
    idx = np.concatenate([p.idx for p in parts])
    r = np.zeros((len(idx), len(idx)))
    values: tuple[float, ...] = ()
    groups: tuple[str, ...] = ()
    angle_pos: list[int] = []
    k = 0
    for p in parts:
        n = len(p.idx)
        r[k:k + n, k:k + n] = p.R
        values += p.values
        groups += p.groups
        angle_pos += [k + a for a in (p.angle_pos or ())]
        k += n
    return Part(parts[0].t, parts[0].sensor, groups, idx, values, r, math.inf,
                tuple(angle_pos) or None)


@dataclass(frozen=True, slots=True)
class _Layout:
    idx: np.ndarray
    angle_pos: tuple[int, ...] | None
    fields: tuple[int, ...] = ()  # idx as Python ints
    # z15 (a list of the 15 fields) -> the tuple of the measured ones; itemgetter is the
    # cheapest way there (once per part)
    pick: Callable[[list[float]], tuple[float, ...]] = tuple

    @classmethod
    def of(cls, mask: tuple[bool, ...]) -> _Layout:
        idx = np.flatnonzero(np.array(mask, dtype=bool)).astype(np.intp)
        fields = tuple(idx.tolist())
        pos = tuple(k for k, i in enumerate(fields) if i in ANGLES)
        # (itemgetter of one field returns the value, not a 1-tuple)
        pick = operator.itemgetter(*fields) if len(fields) > 1 else (
            lambda z15: tuple(z15[i] for i in fields))
        return cls(idx, pos or None, fields, pick)


@dataclass(frozen=True, slots=True)
class _Groups:
    """Which field groups a sensor's mask asks for."""

    position: bool
    orientation: bool
    pose: bool
    twist: bool
    angular: bool
    accel: bool
    # An IMU's 6-field pose and twist masks: it measures no position and no linear velocity
    imu_orientation: tuple[bool, ...] = ()
    imu_angular: tuple[bool, ...] = ()

    @classmethod
    def of(cls, f: tuple[bool, ...]) -> _Groups:
        return cls(any(f[0:3]), any(f[3:6]), any(f[0:6]), any(f[6:12]), any(f[9:12]),
                   any(f[12:15]), (False, False, False, *f[3:6]), (False, False, False, *f[9:12]))


@dataclass(frozen=True, slots=True)
class Mount:
    """base_link <- sensor frame, with what the preparations need precomputed."""

    rotation: np.ndarray
    translation: np.ndarray
    rot6: np.ndarray  # blockdiag(R, R) for 6x6 covariances
    yaw_rot6: np.ndarray  # blockdiag(Rz(yaw), Rz(yaw)): robot_localization's IMU orientation
    rpy: tuple[float, float, float]
    rows: Rows = field(default=())  # rotation as Python floats
    t: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # Shortcuts (exact: rotating by I or adding a zero lever arm changes no number)
    identity: bool = False  # the rotation is exactly the identity
    at_origin: bool = True  # the translation is exactly zero

    @classmethod
    def of(cls, tf: Transform) -> Mount:
        r = tf.rotation
        rpy = tuple(float(a) for a in matrix_to_rpy(r))
        ry = rpy_to_matrix(0.0, 0.0, rpy[2])
        t = tuple(float(v) for v in tf.translation)
        return cls(r, tf.translation, _block2(r), _block2(ry), rpy,  # type: ignore[arg-type]
                   tuple(tuple(float(v) for v in row) for row in r),
                   t, bool(np.array_equal(r, np.eye(3))),  # type: ignore[arg-type]
                   t == (0.0, 0.0, 0.0))


def _block2(r: np.ndarray) -> np.ndarray:
    out = np.zeros((6, 6))
    out[:3, :3] = r
    out[3:, 3:] = r
    return out


def rotate_mask(r: np.ndarray, mask: tuple[bool, ...]) -> tuple[bool, ...]:
    """robot_localization's mask rotation: rows of R diag(mask) with a non-zero length."""
    m = r @ np.diag(np.array(mask, dtype=float))
    return tuple(bool(v >= MASK_EPS) for v in np.linalg.norm(m, axis=1))


def _cross(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _apply(rows: tuple[tuple[float, ...], ...], v: tuple[float, ...]) -> tuple[float, ...]:
    a, b, c = rows
    return (a[0] * v[0] + a[1] * v[1] + a[2] * v[2], b[0] * v[0] + b[1] * v[1] + b[2] * v[2],
            c[0] * v[0] + c[1] * v[1] + c[2] * v[2])


def quat_rpy(q: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw of a quaternion (x, y, z, w); all zeros reads as the identity."""
    x, y, z, w = q.tolist()
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n == 0.0:
        return 0.0, 0.0, 0.0
    x, y, z, w = x / n, y / n, z / n, w / n
    r20 = 2 * (x * z - y * w)
    pitch = -math.asin(max(-1.0, min(1.0, r20)))
    roll = math.atan2(2 * (y * z + x * w), 1 - 2 * (x * x + y * y))
    yaw = math.atan2(2 * (x * y + z * w), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_rows(q: np.ndarray) -> Rows:
    """Rotation matrix (row tuples) of a quaternion (x, y, z, w); all zeros is the identity."""
    x, y, z, w = q.tolist()
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n == 0.0:
        return ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    x, y, z, w = x / n, y / n, z / n, w / n
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
            (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
            (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)))


def rpy_rows(roll: float, pitch: float, yaw: float) -> Rows:
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr))


def rows_rpy(r: Rows) -> tuple[float, float, float]:
    """tf2's getRPY (solution 1)."""
    pitch = -math.asin(max(-1.0, min(1.0, r[2][0])))
    return math.atan2(r[2][1], r[2][2]), pitch, math.atan2(r[1][0], r[0][0])


def _mul(a: Rows, b: Rows) -> Rows:
    return tuple(tuple(a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j]
                       for j in range(3)) for i in range(3))  # type: ignore[return-value]


def _transpose(a: Rows) -> Rows:
    return tuple(zip(*a, strict=True))  # type: ignore[return-value]


_GROUP_THRESHOLD = {
    "pose": "pose_rejection_threshold",
    "twist": "twist_rejection_threshold",
    "angular_velocity": "angular_velocity_rejection_threshold",
    "linear_acceleration": "linear_acceleration_rejection_threshold",
}


class SensorModels:
    """Turns each measurement into its parts, given the filter's current state."""

    def __init__(self, config: Config, frames: FrameTree):
        self.config = config
        self.frames = frames
        self.base = config.frames.base_link_frame
        self.world = config.frames.world_frame
        self.two_d = config.two_d_mode
        self.sensors = {s.name: s for s in config.sensors}
        self._mounts: dict[tuple[str, str], Mount] = {}
        self._layouts: dict[tuple, _Layout] = {}
        # per sensor, part and frame: the mount, the layout and the rejection threshold
        self._plans: dict[tuple, tuple[Mount, _Layout, float]] = {}
        self._thresholds: dict[tuple[str, str], float] = {}
        self._cov_cache: dict[tuple, np.ndarray] = {}
        self._last_stamp: dict[tuple[str, str], float] = {}  # per sensor and part
        self._previous: dict[str, tuple] = {}  # differential: last pose, covariance, stamp
        self._initial: dict[str, tuple] = {}  # relative: the first pose
        self.skipped: dict[str, dict[str, int]] = {s.name: {} for s in config.sensors}
        self._groups = {s.name: _Groups.of(s.fuse) for s in config.sensors}
        # stacked_imu(): the IMUs whose rates and accelerations fuse, ungated, without an
        # orientation; and their stacks (the update without z) by frame and covariances
        self._stackable = {
            s.name for s in config.sensors
            if self._groups[s.name].angular and self._groups[s.name].accel
            and not self._groups[s.name].orientation
            and s.angular_velocity_rejection_threshold == math.inf
            and s.linear_acceleration_rejection_threshold == math.inf}
        self._stacks: dict[tuple, tuple[Part, tuple, tuple]] = {}
        # Heading alignment (ekf.heading): the IMUs whose yaw reference is aligned to ENU,
        # each with its offset (mean, variance; None: unknown, its yaw is not fused yet),
        # and the base_link yaw each reported, before the offset, for the aligner.
        self.yaw_offsets: dict[str, tuple[float, float] | None] = {}
        self.source_yaw: dict[str, tuple[float, float]] = {}

    # -- helpers -------------------------------------------------------------------------
    def mount(self, target: str, frame: str) -> Mount:
        key = (target, frame)
        m = self._mounts.get(key)
        if m is None:
            m = self._mounts[key] = Mount.of(self.frames.lookup(target, frame))
        return m

    def _skip(self, sensor: str, reason: str) -> None:
        d = self.skipped.setdefault(sensor, {})
        d[reason] = d.get(reason, 0) + 1

    def _older(self, key: tuple[str, str], t: float) -> bool:
        """Stamped before the previous message of the (sensor, part)?"""
        last = self._last_stamp.get(key)
        return last is not None and t < last

    def _newer(self, sensor: str, part: str, t: float) -> bool:
        """robot_localization ignores a message stamped before its topic's previous one."""
        key = (sensor, part)
        if self._older(key, t):
            self._skip(sensor, "older_than_previous")
            return False
        self._last_stamp[key] = t
        return True

    def layout(self, key: tuple, mask15: tuple[bool, ...]) -> _Layout:
        lay = self._layouts.get(key)
        if lay is None:
            mask = list(mask15)
            if self.two_d:
                for f in TWO_D_FIELDS:
                    mask[f] = True
            lay = self._layouts[key] = _Layout.of(tuple(mask))
        return lay

    def _covariance(self, lay: _Layout, start: int, cov: np.ndarray,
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
                if len(self._cov_cache) > 4096:
                    self._cov_cache.clear()
                self._cov_cache[key] = r
        return r

    def _threshold(self, s: Sensor, group: str) -> float:
        """The sensor's rejection threshold of a part group (pose, twist, ...)."""
        key = (s.name, group)
        thr = self._thresholds.get(key)
        if thr is None:
            thr = self._thresholds[key] = getattr(s, _GROUP_THRESHOLD[group])
        return thr

    def _measured(self, lay: _Layout, z15: np.ndarray | list[float]) -> tuple[float, ...]:
        """z15: the 15 state fields (array or list), of which the layout's are measured."""
        if self.two_d:
            for f in TWO_D_FIELDS:
                z15[f] = 0.0
        return lay.pick(z15 if type(z15) is list else z15.tolist())

    def _part(self, s: Sensor, t: float, group: str, lay: _Layout,
              z15: np.ndarray | list[float], r: np.ndarray, threshold: float,
              lever: tuple[np.ndarray, np.ndarray] | None = None) -> Part:
        return Part(t, s.name, (group,), lay.idx, self._measured(lay, z15), r, threshold,
                    lay.angle_pos, lever)

    # -- dispatch ------------------------------------------------------------------------
    def parts(self, m: Measurement, x: np.ndarray) -> list[Part]:
        s = self.sensors.get(m.sensor)
        if s is None:
            self._skip(m.sensor, "unknown_sensor")
            return []
        frame = (s.frame or m.frame_id).lstrip("/")
        fuse = s.fuse
        g = self._groups[s.name]
        out: list[Part] = []
        if isinstance(m, Imu):
            self._imu(s, g, m, frame, x, out)
        elif isinstance(m, Odometry):
            if g.pose:
                if m.position is None or m.orientation is None or m.pose_covariance is None:
                    self._skip(s.name, "pose_missing")
                elif self._newer(s.name, "pose", m.t):
                    self._pose(s, m.t, frame or self.world, m.position, m.orientation,
                               m.pose_covariance, fuse[0:6], False, x, out)
            if g.twist:
                if (m.linear_velocity is None or m.angular_velocity is None
                        or m.twist_covariance is None):
                    self._skip(s.name, "twist_missing")
                elif self._newer(s.name, "twist", m.t):
                    child = (m.child_frame_id or self.base).lstrip("/")
                    self._twist(s, m.t, child, tuple(m.linear_velocity.tolist()),
                                tuple(m.angular_velocity.tolist()), m.twist_covariance,
                                fuse[6:12], "twist", x, out)
        elif isinstance(m, Pose):
            if m.position is None or m.orientation is None or m.covariance is None:
                self._skip(s.name, "pose_missing")
            elif g.pose and self._newer(s.name, "pose", m.t):
                self._pose(s, m.t, frame or self.world, m.position, m.orientation,
                           m.covariance, fuse[0:6], False, x, out)
        elif isinstance(m, Twist):
            if m.linear_velocity is None or m.angular_velocity is None or m.covariance is None:
                self._skip(s.name, "twist_missing")
            elif g.twist and self._newer(s.name, "twist", m.t):
                self._twist(s, m.t, frame or self.base, tuple(m.linear_velocity.tolist()),
                            tuple(m.angular_velocity.tolist()), m.covariance, fuse[6:12],
                            "twist", x, out)
        elif isinstance(m, Accel):
            if m.linear_acceleration is None or m.covariance is None:
                self._skip(s.name, "acceleration_missing")
            elif g.accel and self._newer(s.name, "acceleration", m.t):
                self._accel(s, m.t, frame or self.base, m.linear_acceleration,
                            m.covariance[:3, :3], None, x, out)
        elif isinstance(m, Ackermann):
            if self._newer(s.name, "twist", m.t):
                self._ackermann(s, m, x, out)
        elif isinstance(m, Gnss):
            self._gnss(s, m, frame or self.base, out)
        else:  # pragma: no cover - the Measurement union is closed
            self._skip(s.name, "unsupported_kind")
        return out

    # -- IMU ------------------------------------------------------------------------------
    def _imu(self, s: Sensor, g: _Groups, m: Imu, frame: str, x: np.ndarray,
             out: list[Part]) -> None:
        frame = frame or self.base
        # sensor_msgs/Imu has no position and no linear velocity: those fields never fuse.
        if g.orientation:
            if m.orientation is None or m.orientation_covariance is None:
                self._skip(s.name, "orientation_missing")
            elif self._newer(s.name, "pose", m.t):
                mask6, offset = g.imu_orientation, None
                if s.name in self.yaw_offsets:
                    offset = self.yaw_offsets[s.name]
                    if offset is None:  # the reference is not aligned yet: no yaw
                        mask6 = (*mask6[:5], False)
                        self._skip(s.name, "yaw_before_alignment")
                self._pose(s, m.t, frame, None, m.orientation, m.orientation_covariance,
                           mask6, True, x, out, offset)
        if g.angular:
            if m.angular_velocity is None or m.angular_velocity_covariance is None:
                self._skip(s.name, "angular_velocity_missing")
            elif self._newer(s.name, "twist", m.t):
                self._twist(s, m.t, frame, (0.0, 0.0, 0.0),
                            tuple(m.angular_velocity.tolist()), m.angular_velocity_covariance,
                            g.imu_angular, "angular_velocity", x, out)
        if g.accel:
            if m.linear_acceleration is None or m.linear_acceleration_covariance is None:
                self._skip(s.name, "linear_acceleration_missing")
            elif self._newer(s.name, "acceleration", m.t):
                self._accel(s, m.t, frame, m.linear_acceleration,
                            m.linear_acceleration_covariance, m.orientation, x, out)

    def stacked_imu(self, m: Measurement, x: np.ndarray) -> Part | None:
        """The commonest message (the KITTI drive's 100 Hz IMU: rates and accelerations, no
        gate) as the one update the node would stack from its parts(), prepared directly:
        one cache lookup for the stacked fields and R and the two parts' plans (~3 us a
        message less than parts() and stacking). A miss builds the stack from the parts
        themselves; a hit computes z with the same helpers. None when it does not apply
        (another kind of message, a missing field, one stamped before the previous or with
        NaN/Inf values): use parts()."""
        if type(m) is not Imu or m.sensor not in self._stackable:
            return None
        w, wc = m.angular_velocity, m.angular_velocity_covariance
        acc, ac = m.linear_acceleration, m.linear_acceleration_covariance
        if w is None or wc is None or acc is None or ac is None:
            return None
        s = self.sensors[m.sensor]
        t = m.t
        twist_key, accel_key = (s.name, "twist"), (s.name, "acceleration")  # as _imu's
        if self._older(twist_key, t) or self._older(accel_key, t):
            return None
        frame = (s.frame or m.frame_id).lstrip("/") or self.base
        key = (s.name, frame, wc.tobytes(), ac.tobytes())
        hit = self._stacks.get(key)
        ang = tuple(w.tolist())
        if hit is None:
            mask6 = self._groups[s.name].imu_angular
            parts: list[Part] = []
            self._twist(s, t, frame, (0.0, 0.0, 0.0), ang, wc, mask6, "angular_velocity", x,
                        parts)
            self._accel(s, t, frame, acc, ac, m.orientation, x, parts)
            stacked = stack(parts)
            if len(self._stacks) > 1024:
                self._stacks.clear()
            self._stacks[key] = (stacked, self._twist_plan(s, "angular_velocity", frame, mask6),
                                 self._accel_plan(s, frame))
        else:
            stacked, (twist_mount, twist_lay, _), (accel_mount, accel_lay, _) = hit
            z15 = self._twist_fields(twist_mount, (0.0, 0.0, 0.0), ang, x)
            z15[AX:] = self._accel_base(s, accel_mount, acc, m.orientation, x)
            stacked = stacked.again(t, self._measured(twist_lay, z15)
                                    + self._measured(accel_lay, z15))
        if not math.isfinite(sum(stacked.values)):
            return None
        self._last_stamp[twist_key] = self._last_stamp[accel_key] = t
        return stacked

    # -- pose (odometry pose, PoseWithCovariance, IMU orientation) --------------------------
    def _pose(self, s: Sensor, t: float, frame: str, position: np.ndarray | None,
              orientation: np.ndarray, cov: np.ndarray, mask6: tuple[bool, ...], imu: bool,
              x: np.ndarray, out: list[Part],
              yaw_offset: tuple[float, float] | None = None) -> None:
        differential = s.differential
        relative = s.relative and not differential  # differential wins
        # cov: 6x6 over the pose, or (an IMU's) 3x3 over the orientation alone
        start = 0 if cov.shape[0] == 6 else ROLL
        key = (s.name, "pose", frame)
        lay_key = key + (differential, mask6)
        lay = self._layouts.get(lay_key)
        if imu:
            mount = self.mount(self.base, frame)
            cov_rot: np.ndarray | None = mount.yaw_rot6 if start == 0 else mount.yaw_rot6[:3, :3]
        elif differential:
            # ekf_node takes a differential pose "in the target frame": no transform at all.
            mount = None
            cov_rot = None
        else:
            mount = self.mount(self.world, frame)
            cov_rot = mount.rot6 if start == 0 else mount.rotation
        if lay is None:
            rot_mask = np.eye(3) if mount is None else (
                rpy_to_matrix(0.0, 0.0, mount.rpy[2]) if imu else mount.rotation)
            m6 = rotate_mask(rot_mask, mask6[:3]) + rotate_mask(rot_mask, mask6[3:])
            mask15 = (m6 + (False,) * 9) if not differential else (
                (False,) * 6 + m6 + (False,) * 3)
            lay = self.layout(lay_key, mask15)

        if imu:
            # Subtract the mount's angles, then turn the angle vector by the mount's yaw.
            r, p, y = quat_rpy(orientation)
            ro, po, yo = mount.rpy  # type: ignore[union-attr]
            a = (wrap(r - ro), wrap(p - po), wrap(y - yo))
            cy, sy = math.cos(yo), math.sin(yo)
            if s.name in self.yaw_offsets:
                self.source_yaw[s.name] = (t, a[2])
            yaw = a[2]
            if yaw_offset is not None:
                # ENU yaw = the reference's + the offset; its uncertainty joins the yaw's
                # (the mount's yaw turn leaves the yaw-yaw entry as it is).
                yaw = wrap(yaw + yaw_offset[0])
                cov = cov.copy()
                cov[2, 2] += yaw_offset[1]
            rot = rpy_rows(cy * a[0] - sy * a[1], sy * a[0] + cy * a[1], yaw)
            pos: tuple[float, ...] = (0.0, 0.0, 0.0)
        else:
            rot = quat_rows(orientation)
            pos = tuple(np.asarray(position, dtype=float).tolist())

        if differential:
            prev = self._previous.get(s.name)
            self._previous[s.name] = (pos, rot, cov, t)
            if prev is None:
                self._skip(s.name, "differential_first")
                return
            p0, r0, c0, t0 = prev
            dt = t - t0
            if not dt > 0:
                self._skip(s.name, "differential_zero_dt")
                return
            # The pose change in the previous pose's frame, as a body velocity.
            r0t = _transpose(r0)
            dp = _apply(r0t, (pos[0] - p0[0], pos[1] - p0[1], pos[2] - p0[2]))
            dr = rows_rpy(_mul(r0t, rot))
            z15 = [0.0] * N
            z15[VX:AX] = [v / dt for v in (*dp, *dr)]
            both = cov + c0 if cov_rot is None else cov_rot.dot(cov + c0).dot(cov_rot.T)
            r = self._covariance(lay, VX + start, both * dt, cache=False)
            out.append(self._part(s, t, "pose", lay, z15, r, self._threshold(s, "pose")))
            return

        if relative:
            p0, r0 = self._initial.setdefault(s.name, (pos, rot))
            r0t = _transpose(r0)
            pos = _apply(r0t, (pos[0] - p0[0], pos[1] - p0[1], pos[2] - p0[2]))
            rot = _mul(r0t, rot)
        if not imu:
            pos = tuple(a + b for a, b in zip(_apply(mount.rows, pos),  # type: ignore[union-attr]
                                              mount.t, strict=True))  # type: ignore[union-attr]
            rot = _mul(mount.rows, rot)  # type: ignore[union-attr]
        z15 = [0.0] * N
        z15[:6] = (*pos, *rows_rpy(rot))
        out.append(self._part(s, t, "pose", lay, z15, self._covariance(lay, start, cov, cov_rot),
                              self._threshold(s, "pose")))

    # -- twist (odometry twist, TwistWithCovariance, IMU angular velocity, Ackermann) ----------
    def _twist(self, s: Sensor, t: float, frame: str, lin: tuple[float, ...],
               ang: tuple[float, ...], cov6: np.ndarray, mask6: tuple[bool, ...], group: str,
               x: np.ndarray, out: list[Part]) -> None:
        mount, lay, threshold = self._twist_plan(s, group, frame, mask6)
        z15 = self._twist_fields(mount, lin, ang, x)
        # cov6: 6x6 over the twist, or (an IMU's) 3x3 over the angular velocity alone
        if cov6.shape[0] == 6:
            r = self._covariance(lay, VX, cov6, mount.rot6)
        else:
            r = self._covariance(lay, VX + 3, cov6, mount.rotation)
        out.append(self._part(s, t, group, lay, z15, r, threshold))

    def _twist_plan(self, s: Sensor, group: str, frame: str, mask6: tuple[bool, ...]
                    ) -> tuple[Mount, _Layout, float]:
        key = (s.name, group, frame)
        plan = self._plans.get(key)
        if plan is None:
            mount = self.mount(self.base, frame)
            m6 = rotate_mask(mount.rotation, mask6[:3]) + rotate_mask(mount.rotation, mask6[3:])
            plan = self._plans[key] = (mount, self.layout(key, (False,) * 6 + m6 + (False,) * 3),
                                       self._threshold(s, group))
        return plan

    @staticmethod
    def _twist_fields(mount: Mount, lin: tuple[float, ...], ang: tuple[float, ...],
                      x: np.ndarray) -> list[float]:
        """The 15 fields with the twist in base_link: v_base = R v + t x w (w: the filter's
        rates in base_link), w_base = R w."""
        z15 = [0.0] * N
        if mount.identity:
            z15[VX:AX] = (*lin, *ang)
        else:
            z15[VX:AX] = (*_apply(mount.rows, lin), *_apply(mount.rows, ang))
        if not mount.at_origin:
            lever = _cross(mount.t, tuple(x[VX + 3:AX].tolist()))
            z15[VX], z15[VX + 1], z15[VX + 2] = (z15[VX] + lever[0], z15[VX + 1] + lever[1],
                                                 z15[VX + 2] + lever[2])
        return z15

    def _ackermann(self, s: Sensor, m: Ackermann, x: np.ndarray, out: list[Part]) -> None:
        """The chassis report as a base_link twist (vx, vy = 0, vyaw): base_link is the rear
        axle, where the bicycle model has no side slip. The message's frame is not used."""
        wheelbase = self.config.vehicle.wheelbase
        twist, _ = kinematics.body_twist(m.speed, m.steering_angle, wheelbase)
        cov3 = kinematics.body_twist_covariance(
            m.speed, m.steering_angle, wheelbase, m.speed_variance, m.steering_variance,
            s.lateral_stddev ** 2)
        key = (s.name, "ackermann")
        lay = self._layouts.get(key)
        if lay is None:
            measured = (VX, VX + 1, VYAW)
            lay = self.layout(key, tuple(s.fuse[i] and i in measured for i in range(N)))
        z15 = np.zeros(N)
        z15[[VX, VX + 1, VYAW]] = twist
        cov6 = np.zeros((6, 6))
        cov6[np.ix_([0, 1, 5], [0, 1, 5])] = cov3
        out.append(self._part(s, m.t, "twist", lay, z15,
                              self._covariance(lay, VX, cov6, cache=False),
                              self._threshold(s, "twist")))

    # -- linear acceleration -----------------------------------------------------------------
    def _accel(self, s: Sensor, t: float, frame: str, acc: np.ndarray, cov3: np.ndarray,
               orientation: np.ndarray | None, x: np.ndarray, out: list[Part]) -> None:
        mount, lay, threshold = self._accel_plan(s, frame)
        z15 = [0.0] * N
        z15[AX:] = self._accel_base(s, mount, acc, orientation, x)
        out.append(self._part(s, t, "linear_acceleration", lay, z15,
                              self._covariance(lay, AX, cov3, mount.rotation), threshold))

    def _accel_plan(self, s: Sensor, frame: str) -> tuple[Mount, _Layout, float]:
        key = (s.name, "linear_acceleration", frame)
        plan = self._plans.get(key)
        if plan is None:
            mount = self.mount(self.base, frame)
            lay = self.layout(key, (False,) * 12 + rotate_mask(mount.rotation, s.fuse[12:15]))
            plan = self._plans[key] = (mount, lay, self._threshold(s, "linear_acceleration"))
        return plan

    def _accel_base(self, s: Sensor, mount: Mount, acc: np.ndarray,
                    orientation: np.ndarray | None, x: np.ndarray) -> tuple[float, ...]:
        """The linear acceleration in base_link (gravity removed if asked)."""
        a = tuple(acc.tolist())
        if s.remove_gravitational_acceleration:
            # Gravity is removed in the IMU frame, with the IMU's own orientation, BEFORE the
            # rotation into base_link (robot_localization's ROS 1 order).
            if orientation is not None:
                qx, qy, qz, qw = orientation.tolist()
                n2 = qx * qx + qy * qy + qz * qz + qw * qw
                if n2 == 0.0:
                    qx, qy, qz, qw, n2 = 0.0, 0.0, 0.0, 1.0, 1.0
                # third row of R(q): R^T e_z, the world's up in the IMU frame
                up = (2 * (qx * qz - qy * qw) / n2, 2 * (qy * qz + qx * qw) / n2,
                      1 - 2 * (qx * qx + qy * qy) / n2)
            else:
                up = self._up_from_state(mount, x)
            g = s.gravity
            a = (a[0] - g * up[0], a[1] - g * up[1], a[2] - g * up[2])
        ab = a if mount.identity else _apply(mount.rows, a)
        if mount.at_origin:
            return ab
        # The IMU sits a lever arm t from base_link: remove the centripetal w x (w x t)
        # with the filter's rates (angular acceleration is not in the state: left out).
        w = tuple(x[VX + 3:AX].tolist())
        cen = _cross(w, _cross(w, mount.t))
        return (ab[0] - cen[0], ab[1] - cen[1], ab[2] - cen[2])

    @staticmethod
    def _up_from_state(mount: Mount, x: np.ndarray) -> tuple[float, float, float]:
        """The world's up in the IMU frame from the filter's attitude, for an IMU that reports
        no orientation (KITTI's). graphloc's extension, not ekf_node ROS 1's letter (which
        feeds the filter's angle vector, turned by the mount, to setRPY): the IMU's attitude
        is the filter's composed with the mount, R_world_imu = R(roll, pitch, yaw) R_base_imu,
        and up = R_world_imu^T e_z = R_base_imu^T (third row of R(roll, pitch, yaw)), which
        yaw does not enter. (robot_localization's ROS 2 prepareAcceleration composes the
        same way.) For a mount without rotation both readings agree."""
        r, p = x.item(ROLL), x.item(PITCH)
        cp = math.cos(p)
        up_base = (-math.sin(p), cp * math.sin(r), cp * math.cos(r))
        return up_base if mount.identity else _apply(_transpose(mount.rows), up_base)

    # -- GNSS ----------------------------------------------------------------------------------
    def _gnss(self, s: Sensor, m: Gnss, frame: str, out: list[Part]) -> None:
        if m.position is None:
            self._skip(s.name, "no_position")
            return
        if int(m.status) < s.min_fix_status:
            self._skip(s.name, "below_min_fix_status")
            return
        if not self._groups[s.name].position or not self._newer(s.name, "pose", m.t):
            return
        mount = self.mount(self.base, frame)
        key = (s.name, "gnss")
        lay = self._layouts.get(key)
        if lay is None:
            lay = self.layout(key, tuple(s.fuse[0:3]) + (False,) * 12)
        z15 = np.zeros(N)
        z15[X:X + 3] = m.position
        forced = TWO_D_FIELDS if self.two_d else ()
        rows = np.array([k for k, i in enumerate(lay.idx) if i <= Z and i not in forced],
                        dtype=np.intp)
        lever = None
        if len(rows) and np.any(mount.translation != 0.0):
            lever = (mount.translation, rows)
        out.append(self._part(s, m.t, "gnss", lay, z15, self._covariance(lay, X, m.covariance),
                              self._threshold(s, "pose"), lever))
