"""Pose parts: an odometry pose, a PoseWithCovariance, an IMU's orientation.

robot_localization's preparation, kept to the letter:

- a pose is turned from its frame into the world frame (p_w = R p + t, R_w = R R_pose), its
  covariance with blockdiag(R, R);
- an IMU's orientation has the mount's roll, pitch, yaw subtracted (each wrapped), then the
  angle vector is turned by the mount's yaw only (and its covariance likewise);
- ``_differential``: consecutive poses become a body velocity (the change in the previous
  pose's frame over dt), with the two covariances summed; it wins over ``_relative``, which
  takes each pose relative to the first one.

With heading alignment (ekf.heading) an aligned IMU's yaw goes in as the source's, measuring
yaw - d through its reference's offset state d (yaw_offset.py); so does an aligned pose's (an
odometry frame is not ENU: alignment.aligned_sources), whose position goes in as its change
since the previous pose (differential), which no world-from-source shift or turn changes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from graphloc.config import Sensor
from graphloc.counts import Reason
from graphloc.ekf.layout import Layout, Mount, rotate_mask
from graphloc.ekf.parts import Part
from graphloc.ekf.state import AX, ROLL, VX, YAW, N, wrap
from graphloc.ekf.yaw_offset import OffsetObservation, YawOffsets
from graphloc.frames import (
    apply_rows,
    mul_rows,
    quat_rows,
    quat_rpy,
    rows_rpy,
    rpy_rows,
    rpy_to_matrix,
    transpose_rows,
)

if TYPE_CHECKING:
    from graphloc.ekf.sensors import CovarianceOf, PartOf


class PoseModels:
    """SensorModels' pose preparation (a part of that class: sensors.py)."""

    # The host's (SensorModels, sensors.py): what this part of it uses
    base: str
    world: str
    yaw_offsets: YawOffsets
    source_yaw: dict[str, tuple[float, float, float]]
    aligned_poses: set[str]
    _layouts: dict[tuple, Layout]
    _previous: dict[str, tuple]
    _initial: dict[str, tuple]
    mount: Callable[[str, str], Mount]
    layout: Callable[[tuple, tuple[bool, ...]], Layout]
    _skip: Callable[[str, Reason], None]
    _threshold: Callable[[Sensor, str], float]
    _covariance: CovarianceOf
    _part: PartOf

    def _pose(self, s: Sensor, t: float, frame: str, position: np.ndarray | None,
              orientation: np.ndarray, cov: np.ndarray, mask6: tuple[bool, ...], imu: bool,
              x: np.ndarray, out: list[Part],
              yaw_offset: int | None = None,
              differential: bool | None = None) -> None:
        """A pose (or an IMU's orientation) as its parts (module doc). ``yaw_offset``: the
        state column of the source's yaw offset, once started (its yaw measures yaw - d)."""
        differential = s.differential if differential is None else differential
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
            ro, po, yo = mount.rpy  # type: ignore[union-attr]  # (an IMU's mount is set)
            a = (wrap(r - ro), wrap(p - po), wrap(y - yo))
            cy, sy = math.cos(yo), math.sin(yo)
            rot = rpy_rows(cy * a[0] - sy * a[1], sy * a[0] + cy * a[1], a[2])
            pos: tuple[float, ...] = (0.0, 0.0, 0.0)
        else:
            rot = quat_rows(orientation)
            pos = tuple(np.asarray(position, dtype=float).tolist())

        if differential:
            prev = self._previous.get(s.name)
            self._previous[s.name] = (pos, rot, cov, t)
            if prev is None:
                self._skip(s.name, Reason.DIFFERENTIAL_FIRST)
                return
            p0, r0, c0, t0 = prev
            dt = t - t0
            if not dt > 0:
                self._skip(s.name, Reason.DIFFERENTIAL_ZERO_DT)
                return
            # The pose change in the previous pose's frame, as a body velocity.
            r0t = transpose_rows(r0)
            dp = apply_rows(r0t, (pos[0] - p0[0], pos[1] - p0[1], pos[2] - p0[2]))
            dr = rows_rpy(mul_rows(r0t, rot))
            z15 = [0.0] * N
            z15[VX:AX] = [v / dt for v in (*dp, *dr)]
            both = cov + c0 if cov_rot is None else cov_rot.dot(cov + c0).dot(cov_rot.T)
            rm = self._covariance(lay, VX + start, both * dt, cache=False)
            out.append(self._part(s, t, "pose", lay, z15, rm, self._threshold(s, "pose")))
            return

        if relative:
            p0, r0 = self._initial.setdefault(s.name, (pos, rot))
            r0t = transpose_rows(r0)
            pos = apply_rows(r0t, (pos[0] - p0[0], pos[1] - p0[1], pos[2] - p0[2]))
            rot = mul_rows(r0t, rot)
        if not imu:  # (mount is None only for a differential pose, which has returned)
            pos = tuple(a + b for a, b in zip(apply_rows(mount.rows, pos),  # type: ignore[union-attr]
                                              mount.t, strict=True))  # type: ignore[union-attr]
            rot = mul_rows(mount.rows, rot)  # type: ignore[union-attr]
        z15 = [0.0] * N
        z15[:6] = (*pos, *rows_rpy(rot))
        if imu and s.name in self.yaw_offsets.sources:
            # the yaw it measures (after _relative's turn, if any), for its offset's start
            # (the mount's yaw turn leaves the yaw and its variance as they are)
            self.source_yaw[s.name] = (t, z15[5], float(cov[-1, -1]))
        if not any(mask6):  # an IMU fusing its yaw alone, held back until its offset starts
            return
        part = self._part(s, t, "pose", lay, z15, self._covariance(lay, start, cov, cov_rot),
                          self._threshold(s, "pose"))
        out.append(_through_offset(part, yaw_offset))

    def _aligned_pose(self, s: Sensor, t: float, position: np.ndarray, orientation: np.ndarray,
                      cov: np.ndarray, mask6: tuple[bool, ...], x: np.ndarray,
                      out: list[Part]) -> None:
        """A pose or odometry source aligned to ENU (ekf.heading): its position as the change
        since its previous pose (differential), its roll and pitch as they are, its yaw
        through its offset state (yaw_offset.py; not fused until that has started)."""
        position_mask = (*mask6[:3], False, False, False)
        if any(position_mask):
            self._pose(s, t, "", position, orientation, cov, position_mask, False, x, out,
                       differential=True)
        r, p, y = quat_rpy(orientation)
        self.source_yaw[s.name] = (t, y, float(cov[5, 5]))
        rotation_mask = [False, False, False, *mask6[3:]]
        offset = self.yaw_offsets.column(s.name)
        if rotation_mask[5] and offset is None:
            rotation_mask[5] = False
            self._skip(s.name, Reason.YAW_BEFORE_ALIGNMENT)
        if not any(rotation_mask):
            return
        lay = self.layout((s.name, "aligned pose", tuple(rotation_mask)),
                          (*rotation_mask, *(False,) * 9))
        z15 = [0.0] * N
        z15[ROLL:ROLL + 3] = (r, p, y)  # (the yaw measures yaw - d: _through_offset)
        c = np.array(cov[3:, 3:], dtype=float)
        part = self._part(s, t, "pose", lay, z15, self._covariance(lay, ROLL, c),
                          self._threshold(s, "pose"))
        out.append(_through_offset(part, offset))


def _through_offset(part: Part, col: int | None) -> Part:
    """The part, its yaw row (if it has one) measuring yaw - d of offset column ``col``."""
    if col is not None:
        rows = np.flatnonzero(part.idx == YAW)
        if len(rows):
            part.offset = OffsetObservation(part.sensor, int(rows[0]), col)
    return part
