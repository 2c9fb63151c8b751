"""Twist parts: an odometry twist, a TwistWithCovariance, an IMU's angular velocity, and
Ackermann chassis reports.

A twist is turned from its frame into base_link as robot_localization does: v_base = R v +
t x w (w: the filter's angular rates, in base_link), w_base = R w; its covariance with
blockdiag(R, R). An Ackermann report (speed, steering) becomes the body twist of the
bicycle model at the rear axle (graphloc.kinematics), which robot_localization lacks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from graphloc import kinematics
from graphloc.config import Config, Sensor
from graphloc.ekf.layout import Layout, Mount, rotate_mask
from graphloc.ekf.parts import Part
from graphloc.ekf.state import AX, VX, VYAW, N
from graphloc.frames import apply_rows, cross
from graphloc.measurements import Ackermann

if TYPE_CHECKING:
    from graphloc.ekf.sensors import CovarianceOf, PartOf


class TwistModels:
    """SensorModels' twist preparation (a part of that class: sensors.py)."""

    # The host's (SensorModels, sensors.py): what this part of it uses
    config: Config
    base: str
    _layouts: dict[tuple, Layout]
    _plans: dict[tuple, tuple[Mount, Layout, float]]
    mount: Callable[[str, str], Mount]
    layout: Callable[[tuple, tuple[bool, ...]], Layout]
    _threshold: Callable[[Sensor, str], float]
    _covariance: CovarianceOf
    _part: PartOf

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
                    ) -> tuple[Mount, Layout, float]:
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
            z15[VX:AX] = (*apply_rows(mount.rows, lin), *apply_rows(mount.rows, ang))
        if not mount.at_origin:
            lever = cross(mount.t, tuple(x[VX + 3:AX].tolist()))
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
