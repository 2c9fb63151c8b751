"""What one update of the filter is: a ``Part`` (fields of the state measured as z with
covariance R), and the two ways of reshaping parts: stacking the ungated ones of a message
into one update, and dropping the fields whose values are NaN/Inf.

two_d_mode: every part also carries z roll pitch vz vroll vpitch az = 0, variance 1e-6.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from graphloc.ekf.gnss_bias import BiasObservation
from graphloc.ekf.state import PITCH, ROLL, Z
from graphloc.ekf.yaw_offset import OffsetObservation

TWO_D_FIELDS = (Z, ROLL, PITCH, 8, 9, 10, 14)  # z roll pitch vz vroll vpitch az
TWO_D_VARIANCE = 1e-6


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
    bias: BiasObservation | None = None  # a fix of a receiver with bias states (gnss_bias)
    offset: OffsetObservation | None = None  # a yaw through its reference's offset (yaw_offset)
    robust: tuple[str, float] | None = None  # (kernel, width): the sensor's robust_kernel

    @property
    def stackable(self) -> bool:
        """Fusable in one update with the message's other stackable parts (stack()): no gate
        to reject it alone, and a measurement linear in the state without an offset, a
        bias or a kernel that reweighs it by its own innovation."""
        return self.threshold == math.inf and self.lever is None and self.bias is None \
            and self.offset is None and self.robust is None

    @property
    def z(self) -> np.ndarray:
        """The measurement as an array (a new one at every call)."""
        return np.array(self.values)

    def again(self, t: float, values: tuple[float, ...]) -> Part:
        """This update (fields, R, gate) measured anew: for the cached stacks."""
        return Part(t, self.sensor, self.groups, self.idx, values, self.R, self.threshold,
                    self.angle_pos, self.lever, self.bias, self.offset, self.robust)


def stack(parts: list[Part]) -> Part:
    """Stackable parts of one message (Part.stackable) as one update: fields and z end to
    end, R block-diagonal (the parts' noises are independent)."""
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


def subset(part: Part, keep: np.ndarray) -> Part | None:
    """The part without the fields whose values are NaN/Inf (None when nothing is left)."""
    pos = np.flatnonzero(keep)
    if len(pos) == 0:
        return None
    remap = {int(old): new for new, old in enumerate(pos)}
    angle_pos = None
    if part.angle_pos is not None:
        angle_pos = tuple(remap[k] for k in part.angle_pos if k in remap) or None
    lever = None
    if part.lever is not None:
        rows = [remap[int(k)] for k in part.lever[1] if int(k) in remap]
        lever = (part.lever[0], np.array(rows, dtype=np.intp)) if rows else None
    bias = None
    if part.bias is not None:
        kept = [(remap[int(k)], c) for k, c in zip(part.bias.rows, part.bias.cols, strict=True)
                if int(k) in remap]
        if kept:
            bias = replace(part.bias, rows=np.array([k for k, _ in kept], dtype=np.intp),
                           cols=np.array([c for _, c in kept], dtype=np.intp))
    offset = None
    if part.offset is not None and part.offset.row in remap:
        offset = replace(part.offset, row=remap[part.offset.row])
    return Part(part.t, part.sensor, part.groups, part.idx[pos], tuple(part.z[pos].tolist()),
                part.R[np.ix_(pos, pos)], part.threshold, angle_pos, lever, bias, offset,
                part.robust)
