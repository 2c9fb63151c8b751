"""Rotations and static transforms: sensor frame -> base_link.

Quaternions are (x, y, z, w). Euler angles are robot_localization's: R = Rz(yaw) Ry(pitch)
Rx(roll). A ``Transform`` maps points of its child frame into its parent frame:
p_parent = R p_child + t.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from graphloc.config import StaticTransform
from graphloc.errors import ConfigError


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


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
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(r: np.ndarray) -> np.ndarray:
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    roll = math.atan2(r[2, 1], r[2, 2])
    yaw = math.atan2(r[1, 0], r[0, 0])
    return np.array([roll, pitch, yaw])


def quat_to_rpy(q: np.ndarray) -> np.ndarray:
    return matrix_to_rpy(quat_to_matrix(q))


def rpy_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return matrix_to_quat(rpy_to_matrix(roll, pitch, yaw))


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi if isinstance(
        a, np.ndarray
    ) else (a + math.pi) % (2 * math.pi) - math.pi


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
        return bool(np.allclose(self.rotation, np.eye(3)) and np.allclose(self.translation, 0))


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
