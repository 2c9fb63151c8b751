"""Rotations and static transforms: sensor frame -> base_link.

Quaternions are (x, y, z, w). Euler angles are robot_localization's: R = Rz(yaw) Ry(pitch)
Rx(roll). A ``Transform`` maps points of its child frame into its parent frame:
p_parent = R p_child + t.

The package's one set of rotation helpers, in two forms with the same arithmetic: ``Rows``
(a matrix as three tuples of Python floats, for the per-message paths of the EKF, where a
3x3 numpy array costs more than the maths) and numpy arrays (``*_to_matrix``, ``*_to_rpy``,
the rest of the package). Each array function is its rows function's numbers put into an
array, so the two forms agree to the last bit (tests/test_rotations.py checks it).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from graphloc.config import Sensor, StaticTransform
from graphloc.errors import ConfigError

Rows = tuple[tuple[float, float, float], ...]  # a rotation matrix as Python floats
Vec3 = tuple[float, float, float]
_IDENTITY_ROWS: Rows = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


# -- rows: matrices as Python floats ---------------------------------------------------------
def quat_rows(q: np.ndarray) -> Rows:
    """Rotation matrix (row tuples) of a quaternion (x, y, z, w), normalized first; all zeros
    reads as the identity."""
    x, y, z, w = q.tolist()
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n == 0.0:
        return _IDENTITY_ROWS
    x, y, z, w = x / n, y / n, z / n, w / n
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
            (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
            (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)))


def quat_rpy(q: np.ndarray) -> Vec3:
    """Roll, pitch, yaw of a quaternion (x, y, z, w): rows_rpy(quat_rows(q)) with only the
    five entries it reads formed (the same expressions); all zeros reads as the identity."""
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


def _rpy_entries(cr: float, sr: float, cp: float, sp: float, cy: float, sy: float) -> Rows:
    return ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr))


def rpy_rows(roll: float, pitch: float, yaw: float) -> Rows:
    """R = Rz(yaw) Ry(pitch) Rx(roll) as row tuples."""
    return _rpy_entries(math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                        math.cos(yaw), math.sin(yaw))


def rpy_rows_and_derivatives(roll: float, pitch: float, yaw: float
                             ) -> tuple[Rows, Rows, Rows, Rows]:
    """rpy_rows(roll, pitch, yaw) and its derivatives with respect to roll, pitch and yaw."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    d_roll = ((0.0, cy * sp * cr + sy * sr, -cy * sp * sr + sy * cr),
              (0.0, sy * sp * cr - cy * sr, -sy * sp * sr - cy * cr),
              (0.0, cp * cr, -cp * sr))
    d_pitch = ((-cy * sp, cy * cp * sr, cy * cp * cr),
               (-sy * sp, sy * cp * sr, sy * cp * cr),
               (-cp, -sp * sr, -sp * cr))
    d_yaw = ((-sy * cp, -sy * sp * sr - cy * cr, -sy * sp * cr + cy * sr),
             (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
             (0.0, 0.0, 0.0))
    return _rpy_entries(cr, sr, cp, sp, cy, sy), d_roll, d_pitch, d_yaw


def rows_rpy(r: Rows | np.ndarray) -> Vec3:
    """Roll, pitch, yaw of a rotation matrix: tf2's getRPY (solution 1)."""
    pitch = -math.asin(max(-1.0, min(1.0, r[2][0])))
    return math.atan2(r[2][1], r[2][2]), pitch, math.atan2(r[1][0], r[0][0])


def mul_rows(a: Rows, b: Rows) -> Rows:
    """The product a b."""
    # (to mypy tuple() of a generator has any length: the rows are not 3-tuples)
    return tuple(tuple(a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j]  # type: ignore[misc]
                       for j in range(3)) for i in range(3))


def transpose_rows(a: Rows) -> Rows:
    return tuple(zip(*a, strict=True))


def apply_rows(a: Rows, v: tuple[float, ...]) -> Vec3:
    """The vector a v."""
    r0, r1, r2 = a
    return (r0[0] * v[0] + r0[1] * v[1] + r0[2] * v[2], r1[0] * v[0] + r1[1] * v[1] + r1[2] * v[2],
            r2[0] * v[0] + r2[1] * v[1] + r2[2] * v[2])


def cross(a: tuple[float, ...], b: tuple[float, ...]) -> Vec3:
    """The cross product a x b of two 3-vectors."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def rpy_rotate_many(c: np.ndarray, s: np.ndarray, v0, v1, v2) -> tuple:  # noqa: ANN001
    """R(roll, pitch, yaw) v for many angle triples at once: c, s the cosines and sines
    (rows roll, pitch, yaw), v0..v2 the components (arrays or scalars). R = Rz Ry Rx, applied
    as its three plane rotations (fewer array operations than its nine entries; so not the
    same last bits as rpy_rows, and the UKF's answers were made with this one)."""
    cr, cp, cy = c
    sr, sp, sy = s
    a1, a2 = cr * v1 - sr * v2, sr * v1 + cr * v2  # Rx
    b0, b2 = cp * v0 + sp * a2, cp * a2 - sp * v0  # Ry
    return cy * b0 - sy * a1, sy * b0 + cy * a1, b2  # Rz


# -- arrays ----------------------------------------------------------------------------------
def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """quat_rows(q) as an array (all zeros reads as the identity)."""
    return np.array(quat_rows(np.asarray(q, dtype=float)))


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """(x, y, z, w) with w >= 0, by Shepperd's method (stable for every rotation)."""
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s]
    out = np.array(q)
    out /= np.linalg.norm(out)
    return -out if out[3] < 0 else out


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """rpy_rows(roll, pitch, yaw) as an array."""
    return np.array(rpy_rows(roll, pitch, yaw))


def matrix_to_rpy(r: np.ndarray) -> np.ndarray:
    """rows_rpy(r) as an array."""
    return np.array(rows_rpy(r))


def quat_to_rpy(q: np.ndarray) -> np.ndarray:
    """quat_rpy(q) as an array (= matrix_to_rpy(quat_to_matrix(q)))."""
    return np.array(quat_rpy(np.asarray(q, dtype=float)))


def rpy_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll) with w >= 0, as tf2's setRPY (the
    half angles; the EKF publishes its orientation with it)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = [sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy]
    if q[3] < 0:  # (the sign on floats: one array, not two)
        q = [-q[0], -q[1], -q[2], -q[3]]
    return np.array(q)


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi if isinstance(
        a, np.ndarray
    ) else (a + math.pi) % (2 * math.pi) - math.pi


_EYE3 = np.eye(3)


@dataclass(frozen=True, slots=True)
class Transform:
    """parent <- child: p_parent = rotation @ p_child + translation."""

    rotation: np.ndarray
    translation: np.ndarray

    @classmethod
    def identity(cls) -> Transform:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_config(cls, st: StaticTransform) -> Transform:
        if st.quaternion is not None:
            rot = quat_to_matrix(np.array(st.quaternion, dtype=float))
        else:
            rot = rpy_to_matrix(*(st.rpy or (0.0, 0.0, 0.0)))
        return cls(rot, np.array(st.translation, dtype=float))

    def inverse(self) -> Transform:
        rt = self.rotation.T
        return Transform(rt, -rt @ self.translation)

    def __matmul__(self, other: Transform) -> Transform:
        return Transform(
            self.rotation @ other.rotation, self.rotation @ other.translation + self.translation
        )

    def apply(self, point: np.ndarray) -> np.ndarray:
        return self.rotation @ point + self.translation

    def rotate_covariance(self, cov: np.ndarray) -> np.ndarray:
        """A 3x3 covariance, or a 6x6 over (linear, angular), turned into the parent frame."""
        if cov.shape == (3, 3):
            return self.rotation @ cov @ self.rotation.T
        r6 = np.zeros((6, 6))
        r6[:3, :3] = self.rotation
        r6[3:, 3:] = self.rotation
        return r6 @ cov @ r6.T

    @property
    def is_identity(self) -> bool:
        # (max-abs, not np.allclose: this runs for every odometry message, 12x faster)
        return float(np.abs(self.rotation - _EYE3).max()) <= 1e-8 and \
            float(np.abs(self.translation).max()) <= 1e-8


class FrameTree:
    """Static transforms between named frames; any two connected frames can be looked up."""

    def __init__(self, transforms: list[StaticTransform] | tuple[StaticTransform, ...] = ()):
        self._edges: dict[str, dict[str, Transform]] = {}
        for st in transforms:
            self.add(st.parent, st.child, Transform.from_config(st))

    def add(self, parent: str, child: str, transform: Transform) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        self._edges.setdefault(parent, {})[child] = transform
        self._edges.setdefault(child, {})[parent] = transform.inverse()

    def has(self, frame: str) -> bool:
        return frame.lstrip("/") in self._edges

    @property
    def frames(self) -> list[str]:
        return sorted(self._edges)

    def lookup(self, target: str, source: str) -> Transform:
        """target <- source (maps points in ``source`` into ``target``)."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return Transform.identity()
        # Breadth-first search from target; the trees here have a handful of frames.
        chain: dict[str, Transform] = {target: Transform.identity()}
        queue = deque([target])
        while queue:
            frame = queue.popleft()
            for child, t in self._edges.get(frame, {}).items():
                if child not in chain:
                    chain[child] = chain[frame] @ t
                    if child == source:
                        return chain[child]
                    queue.append(child)
        raise ConfigError(
            f"no static transform connects '{source}' to '{target}' (known frames: "
            f"{', '.join(self.frames) or 'none'}); add it with --static-transforms",
            key="static_transforms",
        )


def sensor_frame(sensor: Sensor, frame_id: str, default: str) -> str:
    """The frame a sensor's message is in: the sensor's configured ``frame`` wins over the
    message's frame_id (a driver's wrong or empty frame_id is common); empty: ``default``."""
    return (sensor.frame or frame_id).lstrip("/") or default


class Mounts:
    """Where each sensor sits: ``target <- frame`` from the static transforms, looked up
    once. The one place the EKF, the smoother and the evaluation get a sensor's transform
    and lever arm from, so that all three agree on them.

    A frame no static transform connects is one clear error (``ConfigError`` naming
    ``static_transforms``), never taken silently as base_link: a lever arm or a rotation
    left out would bias every estimate without a word.
    """

    def __init__(self, frames: FrameTree, base_link: str):
        self.frames = frames
        self.base_link = base_link.lstrip("/")
        self._cache: dict[tuple[str, str], Transform] = {}

    def lookup(self, target: str, frame: str) -> Transform:
        """target <- frame (cached; ``frame`` empty: base_link)."""
        key = (target, frame)
        tf = self._cache.get(key)
        if tf is None:
            tf = self._cache[key] = self.frames.lookup(target, frame or self.base_link)
        return tf

    def of(self, sensor: Sensor, frame_id: str) -> Transform:
        """base_link <- the frame of ``sensor``'s message (``sensor_frame``)."""
        return self.lookup(self.base_link, sensor_frame(sensor, frame_id, self.base_link))

    def lever_arm(self, sensor: Sensor, frame_id: str) -> np.ndarray:
        """The sensor's origin in base_link (a GNSS antenna's lever arm)."""
        return self.of(sensor, frame_id).translation
