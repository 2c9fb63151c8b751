"""robot_localization's 15-state motion model written plainly, from ekf.cpp's formulas: the
reference the EKF's fast prediction (graphloc.ekf.fastpath.transition) is tested against.

Nothing here is fast or clever: R is the product of the three elementary rotations, the
prediction is the transfer matrix A(x) times x (ekf.cpp's transferFunction_), and the
Jacobian is A plus the derivatives of A(x) x with respect to the three angles (ekf.cpp's
transferFunctionJacobian_), each from the derivative of one elementary rotation or of the
Euler-rate matrix.
"""

from __future__ import annotations

import math

import numpy as np

POS, ANG, VEL, RATE, ACC = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def d_rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[0.0, 0.0, 0.0], [0.0, -s, -c], [0.0, c, -s]])


def d_rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[-s, 0.0, c], [0.0, 0.0, 0.0], [-c, 0.0, -s]])


def d_rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])


def euler_rates(roll: float, pitch: float) -> np.ndarray:
    """E with (roll, pitch, yaw)' = E (vroll, vpitch, vyaw) for body rates."""
    sr, cr, tp, cpi = math.sin(roll), math.cos(roll), math.tan(pitch), 1.0 / math.cos(pitch)
    return np.array([[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr * cpi, cr * cpi]])


def d_euler_rates(roll: float, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """dE/droll and dE/dpitch (E does not depend on yaw)."""
    sr, cr, tp, cpi = math.sin(roll), math.cos(roll), math.tan(pitch), 1.0 / math.cos(pitch)
    d_roll = np.array([[0.0, cr * tp, -sr * tp], [0.0, -sr, -cr], [0.0, cr * cpi, -sr * cpi]])
    # d tan/dp = 1/cos^2, d (1/cos)/dp = tan/cos
    d_pitch = np.array([[0.0, sr * cpi**2, cr * cpi**2], [0.0, 0.0, 0.0],
                        [0.0, sr * tp * cpi, cr * tp * cpi]])
    return d_roll, d_pitch


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def transition(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The predicted state after dt (angles wrapped) and the Jacobian of the prediction."""
    roll, pitch, yaw = x[ANG]
    r = rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)
    a = np.eye(15)  # x' = A(x) x
    a[POS, VEL] = r * dt
    a[POS, ACC] = r * (0.5 * dt * dt)
    a[ANG, RATE] = euler_rates(roll, pitch) * dt
    a[VEL, ACC] = np.eye(3) * dt
    new = a @ x
    new[ANG] = [wrap(v) for v in new[ANG]]

    jac = a.copy()
    displacement = x[VEL] * dt + x[ACC] * (0.5 * dt * dt)  # in the body frame
    d_r = (rot_z(yaw) @ rot_y(pitch) @ d_rot_x(roll),
           rot_z(yaw) @ d_rot_y(pitch) @ rot_x(roll),
           d_rot_z(yaw) @ rot_y(pitch) @ rot_x(roll))
    d_e = (*d_euler_rates(roll, pitch), np.zeros((3, 3)))
    for j in range(3):  # d/droll, d/dpitch, d/dyaw
        jac[POS, 3 + j] += d_r[j] @ displacement
        jac[ANG, 3 + j] += d_e[j] @ x[RATE] * dt
    return new, jac
