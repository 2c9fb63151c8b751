"""Ackermann (kinematic bicycle) model: the one place it lives.

The simulator, the EKF and the factor graph all call these functions. ``base_link`` sits
at the middle of the rear axle (x forward, y left, z up), where an Ackermann vehicle has no
lateral velocity: the body twist of a vehicle driving at rear-axle speed ``v`` with front
steering angle ``delta`` on a wheelbase ``L`` is

    vx = v,   vy = 0,   yaw_rate = v * tan(delta) / L.

Planar motion over ``dt`` at a constant twist is an exact circular arc (the SE(2)
exponential); ``arc_increment`` gives it in the frame of the starting pose, with Jacobians
so covariances can be propagated alongside.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

_SMALL_ANGLE = 1e-3  # below this turn angle over one step, use series expansions


def yaw_rate(speed: float, steering_angle: float, wheelbase: float) -> float:
    """Yaw rate (rad/s) of the bicycle model: v * tan(delta) / L."""
    return speed * math.tan(steering_angle) / wheelbase


def steering_for_radius(radius: float, wheelbase: float) -> float:
    """Steering angle (rad) that drives the rear axle on a circle of ``radius`` (m, + left)."""
    return math.atan2(wheelbase, radius) if radius >= 0 else -math.atan2(wheelbase, -radius)


def body_twist(
    speed: float, steering_angle: float, wheelbase: float
) -> tuple[np.ndarray, np.ndarray]:
    """Rear-axle body twist (vx, vy, yaw_rate) and its 3x2 Jacobian w.r.t. (speed, steering)."""
    tan_d = math.tan(steering_angle)
    twist = np.array([speed, 0.0, speed * tan_d / wheelbase])
    jac = np.array(
        [
            [1.0, 0.0],
            [0.0, 0.0],
            [tan_d / wheelbase, speed / (wheelbase * math.cos(steering_angle) ** 2)],
        ]
    )
    return twist, jac


def body_twist_covariance(
    speed: float,
    steering_angle: float,
    wheelbase: float,
    speed_variance: float,
    steering_variance: float,
    lateral_variance: float = 0.0,
) -> np.ndarray:
    """Covariance of (vx, vy, yaw_rate), first-order propagated from speed and steering noise.

    ``lateral_variance`` loosens the no-side-slip constraint (vy = 0), which would otherwise
    have zero variance.
    """
    _, jac = body_twist(speed, steering_angle, wheelbase)
    cov = jac @ np.diag([speed_variance, steering_variance]) @ jac.T
    cov[1, 1] += lateral_variance
    return cov


def _sinc_terms(theta: float) -> tuple[float, float, float, float]:
    """a = sin(t)/t, b = (1 - cos(t))/t and their derivatives da/dt, db/dt."""
    if abs(theta) < _SMALL_ANGLE:
        t2 = theta * theta
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = theta / 2.0 - theta * t2 / 24.0
        da = -theta / 3.0 + theta * t2 / 30.0
        db = 0.5 - t2 / 8.0 + t2 * t2 / 144.0
        return a, b, da, db
    s, c = math.sin(theta), math.cos(theta)
    a = s / theta
    b = (1.0 - c) / theta
    da = (theta * c - s) / (theta * theta)
    db = (theta * s - (1.0 - c)) / (theta * theta)
    return a, b, da, db


def arc_increment(speed: float, yaw_rate_: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Planar pose increment (dx, dy, dyaw) over ``dt`` at constant (speed, yaw rate).

    Expressed in the frame of the starting pose. Returns it and its 3x2 Jacobian with
    respect to (speed, yaw_rate).
    """
    theta = yaw_rate_ * dt
    a, b, da, db = _sinc_terms(theta)
    inc = np.array([speed * dt * a, speed * dt * b, theta])
    jac = np.array(
        [
            [dt * a, speed * dt * dt * da],
            [dt * b, speed * dt * dt * db],
            [0.0, dt],
        ]
    )
    return inc, jac


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """SE(2) composition a * b of (x, y, yaw) poses; yaw is not wrapped."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def compose_jacobians(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of ``compose(a, b)`` with respect to a and to b."""
    c, s = math.cos(a[2]), math.sin(a[2])
    ja = np.array(
        [
            [1.0, 0.0, -s * b[0] - c * b[1]],
            [0.0, 1.0, c * b[0] - s * b[1]],
            [0.0, 0.0, 1.0],
        ]
    )
    jb = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return ja, jb


def integrate(
    pose: np.ndarray, speed: float, steering_angle: float, wheelbase: float, dt: float
) -> np.ndarray:
    """Pose (x, y, yaw) after driving ``dt`` at constant speed and steering angle."""
    inc, _ = arc_increment(speed, yaw_rate(speed, steering_angle, wheelbase), dt)
    return compose(pose, inc)


def preintegrate(
    samples: Iterable[tuple[float, float, float]],
    wheelbase: float,
    speed_variance: float,
    steering_variance: float,
    lateral_variance: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate (speed, steering_angle, dt) samples into one relative pose and its covariance.

    Each sample is held constant over its dt and its speed and steering errors are taken
    as independent from sample to sample. ``lateral_variance`` (m^2/s^2) admits side slip
    at the rear axle. Returns (dx, dy, dyaw) in the frame of the first pose and its 3x3
    covariance.
    """
    total = np.zeros(3)
    cov = np.zeros((3, 3))
    for speed, steering, dt in samples:
        twist, twist_jac = body_twist(speed, steering, wheelbase)
        inc, arc_jac = arc_increment(twist[0], twist[2], dt)
        # (speed, steering) -> (speed, yaw rate) -> increment; side slip moves y directly.
        jac_u = arc_jac @ twist_jac[[0, 2], :]
        step_cov = jac_u @ np.diag([speed_variance, steering_variance]) @ jac_u.T
        step_cov[1, 1] += lateral_variance * dt * dt
        ja, jb = compose_jacobians(total, inc)
        cov = ja @ cov @ ja.T + jb @ step_cov @ jb.T
        total = compose(total, inc)
    return total, cov
