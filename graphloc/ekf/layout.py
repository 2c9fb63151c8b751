"""What a sensor's preparation is planned with, per sensor and frame: the mount (base_link
or the world <- the sensor's frame, precomputed), the layout of the fields a part measures,
and the field groups a sensor's mask asks for.

robot_localization rotates each sensor's mask with the data: a rotated mask row with any
non-zero entry (length >= MASK_EPS) counts as fused.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from graphloc.ekf.state import ANGLES
from graphloc.frames import Rows, Transform, matrix_to_rpy, rpy_to_matrix

MASK_EPS = 1e-6  # robot_localization: a rotated mask row counts when its length >= 1e-6


@dataclass(frozen=True, slots=True)
class Layout:
    idx: np.ndarray
    angle_pos: tuple[int, ...] | None
    fields: tuple[int, ...] = ()  # idx as Python ints
    # z15 (a list of the 15 fields) -> the tuple of the measured ones; itemgetter is the
    # cheapest way there (once per part)
    pick: Callable[[list[float]], tuple[float, ...]] = tuple

    @classmethod
    def of(cls, mask: tuple[bool, ...]) -> Layout:
        idx = np.flatnonzero(np.array(mask, dtype=bool)).astype(np.intp)
        fields = tuple(idx.tolist())
        pos = tuple(k for k, i in enumerate(fields) if i in ANGLES)
        # (itemgetter of one field returns the value, not a 1-tuple)
        pick = operator.itemgetter(*fields) if len(fields) > 1 else (
            lambda z15: tuple(z15[i] for i in fields))
        return cls(idx, pos or None, fields, pick)


@dataclass(frozen=True, slots=True)
class Groups:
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
    def of(cls, f: tuple[bool, ...]) -> Groups:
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
        # (to mypy tuple() of a generator has any length: rpy, rows and t are not 3-tuples)
        return cls(r, tf.translation, _block2(r), _block2(ry), rpy,  # type: ignore[arg-type]
                   tuple(tuple(float(v) for v in row) for row in r),  # type: ignore[misc]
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
