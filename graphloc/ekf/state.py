"""The 15-state layout of robot_localization's filters, and its angle wrap.

x y z roll pitch yaw in the world frame; vx vy vz vroll vpitch vyaw ax ay az in base_link.
Euler angles are ZYX: R = Rz(yaw) Ry(pitch) Rx(roll) (graphloc.frames).
"""

from __future__ import annotations

import math

N = 15
X, Y, Z, ROLL, PITCH, YAW, VX, VY, VZ, VROLL, VPITCH, VYAW, AX, AY, AZ = range(N)
ANGLES = (ROLL, PITCH, YAW)
_PI = math.pi
_TAU = 2.0 * math.pi


def wrap(a: float) -> float:
    """An angle in [-pi, pi] (robot_localization's clampRotation)."""
    if -_PI <= a <= _PI:
        return a
    return (a + _PI) % _TAU - _PI
