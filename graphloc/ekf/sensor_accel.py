"""Linear acceleration parts (an IMU's, an AccelWithCovariance).

robot_localization's ROS 1 order, which decides its Husky answer (the other order misses
it by 62 m): gravity is removed in the IMU's own frame first, with the IMU's reported
orientation (a' = a - R_imu^T [0, 0, g]), and only then is the result rotated into
base_link, less the centripetal term of the lever arm (from the filter's rates).

graphloc's extension (not ekf_node ROS 1 behaviour): for an IMU that reports no orientation
(KITTI's) gravity is removed with the filter's own roll and pitch composed with the mount.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from graphloc.config import Sensor
from graphloc.ekf.layout import Layout, Mount, rotate_mask
from graphloc.ekf.parts import Part
from graphloc.ekf.state import AX, PITCH, ROLL, VX, N
from graphloc.frames import apply_rows, cross, transpose_rows

if TYPE_CHECKING:
    from graphloc.ekf.sensors import CovarianceOf, PartOf


class AccelModels:
    """SensorModels' acceleration preparation (a part of that class: sensors.py)."""

    # The host's (SensorModels, sensors.py): what this part of it uses
    base: str
    _plans: dict[tuple, tuple[Mount, Layout, float]]
    mount: Callable[[str, str], Mount]
    layout: Callable[[tuple, tuple[bool, ...]], Layout]
    _threshold: Callable[[Sensor, str], float]
    _covariance: CovarianceOf
    _part: PartOf

    def _accel(self, s: Sensor, t: float, frame: str, acc: np.ndarray, cov3: np.ndarray,
               orientation: np.ndarray | None, x: np.ndarray, out: list[Part]) -> None:
        mount, lay, threshold = self._accel_plan(s, frame)
        z15 = [0.0] * N
        z15[AX:] = self._accel_base(s, mount, acc, orientation, x)
        out.append(self._part(s, t, "linear_acceleration", lay, z15,
                              self._covariance(lay, AX, cov3, mount.rotation), threshold))

    def _accel_plan(self, s: Sensor, frame: str) -> tuple[Mount, Layout, float]:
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
        ab = a if mount.identity else apply_rows(mount.rows, a)
        if mount.at_origin:
            return ab
        # The IMU sits a lever arm t from base_link: remove the centripetal w x (w x t)
        # with the filter's rates (angular acceleration is not in the state: left out).
        w = tuple(x[VX + 3:AX].tolist())
        cen = cross(w, cross(w, mount.t))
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
        return up_base if mount.identity else apply_rows(transpose_rows(mount.rows), up_base)
