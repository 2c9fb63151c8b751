"""The Ackermann model against hand computations, fine numerical integration and Monte Carlo."""

import math

import numpy as np
import pytest

from graphloc import kinematics as k


def test_yaw_rate_is_v_tan_delta_over_wheelbase():
    # v = 2 m/s, delta = 0.1 rad, L = 2.5 m: 2 * tan(0.1) / 2.5 = 2 * 0.10033467 / 2.5
    assert k.yaw_rate(2.0, 0.1, 2.5) == pytest.approx(0.08026773, rel=1e-6)
    twist, _ = k.body_twist(2.0, 0.1, 2.5)
    np.testing.assert_allclose(twist, [2.0, 0.0, 0.08026773], rtol=1e-6)


def test_steering_for_radius_drives_that_circle():
    wheelbase = 2.7
    for radius in (5.0, -12.0, 100.0):
        delta = k.steering_for_radius(radius, wheelbase)
        assert 1.0 / radius == pytest.approx(math.tan(delta) / wheelbase)


def _euler_integrate(speed, omega, dt, steps=200_000):
    x = y = yaw = 0.0
    h = dt / steps
    for _ in range(steps):
        x += speed * math.cos(yaw) * h
        y += speed * math.sin(yaw) * h
        yaw += omega * h
    return np.array([x, y, yaw])


@pytest.mark.parametrize("omega", [0.0, 1e-5, 0.3, -1.2])
def test_arc_increment_matches_fine_integration(omega):
    inc, _ = k.arc_increment(3.0, omega, 1.5)
    np.testing.assert_allclose(inc, _euler_integrate(3.0, omega, 1.5), atol=1e-4)


def test_quarter_circle_by_hand():
    # A quarter circle of radius 10 m to the left ends at (10, 10) facing +y.
    radius, speed = 10.0, 2.0
    dt = (math.pi / 2) * radius / speed
    inc, _ = k.arc_increment(speed, speed / radius, dt)
    np.testing.assert_allclose(inc, [10.0, 10.0, math.pi / 2], atol=1e-12)


@pytest.mark.parametrize("omega", [0.0, 2e-4, 0.7])
def test_arc_jacobian_matches_finite_differences(omega):
    speed, dt, eps = 1.7, 0.4, 1e-6
    _, jac = k.arc_increment(speed, omega, dt)
    def inc(v, w):
        return k.arc_increment(v, w, dt)[0]

    num = np.column_stack(
        [
            (inc(speed + eps, omega) - inc(speed - eps, omega)) / (2 * eps),
            (inc(speed, omega + eps) - inc(speed, omega - eps)) / (2 * eps),
        ]
    )
    np.testing.assert_allclose(jac, num, atol=1e-7)


def test_compose_jacobians_match_finite_differences():
    a, b = np.array([1.0, -2.0, 0.6]), np.array([0.5, 0.2, -0.3])
    ja, jb = k.compose_jacobians(a, b)
    eps = 1e-6
    for jac, which in ((ja, 0), (jb, 1)):
        num = np.zeros((3, 3))
        for i in range(3):
            d = np.zeros(3)
            d[i] = eps
            args_p = (a + d, b) if which == 0 else (a, b + d)
            args_m = (a - d, b) if which == 0 else (a, b - d)
            num[:, i] = (k.compose(*args_p) - k.compose(*args_m)) / (2 * eps)
        np.testing.assert_allclose(jac, num, atol=1e-8)


def test_preintegrated_covariance_matches_monte_carlo():
    rng = np.random.default_rng(7)
    wheelbase, sv, sd = 2.5, 0.2, 0.03
    samples = [(3.0 + 0.1 * i, 0.15 - 0.01 * i, 0.05) for i in range(20)]
    mean, cov = k.preintegrate(samples, wheelbase, sv**2, sd**2)
    draws = []
    for _ in range(4000):
        noisy = [(v + rng.normal(0, sv), d + rng.normal(0, sd), dt) for v, d, dt in samples]
        draws.append(k.preintegrate(noisy, wheelbase, 0.0, 0.0)[0])
    draws = np.array(draws)
    np.testing.assert_allclose(draws.mean(axis=0), mean, atol=3e-3)
    mc = np.cov(draws.T)
    # Variances within 10 %; every entry within 0.07 in correlation units (4000 draws give a
    # standard error of about 0.016 there).
    np.testing.assert_allclose(np.diag(mc), np.diag(cov), rtol=0.1)
    scale = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    assert np.max(np.abs(mc - cov) / scale) < 0.07


def test_preintegrate_equals_integrating_sample_by_sample():
    samples = [(2.0, 0.2, 0.1)] * 30
    total, _ = k.preintegrate(samples, 2.7, 0.0, 0.0)
    pose = np.zeros(3)
    for v, d, dt in samples:
        pose = k.integrate(pose, v, d, 2.7, dt)
    np.testing.assert_allclose(total, pose, atol=1e-12)
