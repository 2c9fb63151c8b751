"""GNSS parts: a fix measures the antenna, at p + R(rpy) t_lever (the lever arm of the
receiver's frame in base_link), plus the receiver's bias where it has one (gnss_bias.py:
then R is the fix's white share), with the sensor's robust kernel if it has one (Huber or
Cauchy: filter.robust_inflation); robot_localization takes GNSS through navsat_transform's
odometry instead. Fixes come prepared by the stream (status, covariance override, ENU).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from graphloc.config import Sensor
from graphloc.counts import Reason
from graphloc.ekf.gnss_bias import GnssBiases
from graphloc.ekf.layout import Groups, Layout, Mount
from graphloc.ekf.parts import TWO_D_FIELDS, Part
from graphloc.ekf.state import N, X, Z
from graphloc.measurements import Gnss

if TYPE_CHECKING:
    from graphloc.ekf.sensors import CovarianceOf, PartOf


class GnssModel:
    """SensorModels' GNSS preparation (a part of that class: sensors.py)."""

    # The host's (SensorModels, sensors.py): what this part of it uses
    base: str
    two_d: bool
    _layouts: dict[tuple, Layout]
    _groups: dict[str, Groups]
    mount: Callable[[str, str], Mount]
    layout: Callable[[tuple, tuple[bool, ...]], Layout]
    _skip: Callable[[str, Reason], None]
    _newer: Callable[[str, str, float], bool]
    _threshold: Callable[[Sensor, str], float]
    _covariance: CovarianceOf
    _part: PartOf
    gnss_biases: GnssBiases

    def _gnss(self, s: Sensor, m: Gnss, frame: str, out: list[Part]) -> None:
        position = m.local_position()
        if not self._groups[s.name].position or not self._newer(s.name, "pose", m.t):
            return
        mount = self.mount(self.base, frame)
        key = (s.name, "gnss")
        lay = self._layouts.get(key)
        if lay is None:
            lay = self.layout(key, tuple(s.fuse[0:3]) + (False,) * 12)
        z15 = np.zeros(N)
        z15[X:X + 3] = position
        forced = TWO_D_FIELDS if self.two_d else ()
        rows = np.array([k for k, i in enumerate(lay.idx) if i <= Z and i not in forced],
                        dtype=np.intp)
        lever = None
        if len(rows) and np.any(mount.translation != 0.0):
            lever = (mount.translation, rows)
        r, bias = self.gnss_biases.split(s, int(m.status), self._covariance(lay, X, m.covariance),
                                         rows, lay.idx, m.covariance)
        part = self._part(s, m.t, "gnss", lay, z15, r, self._threshold(s, "pose"), lever)
        part.bias = bias
        if s.robust_kernel != "none":  # (the graph's fix factors take the same kernel)
            part.robust = (s.robust_kernel, s.robust_kernel_width)
        out.append(part)
