"""A held odometry sample cut at other sensors' stamps is still one sample: the same
increment and the same covariance as uncut (a hand value for a straight drive)."""

from __future__ import annotations

import numpy as np
import pytest

from graphloc.graph.preintegration import AckermannIntegrator, TwistIntegrator, imu_scatter


def _twist(cuts: list[float]) -> TwistIntegrator:
    integ = TwistIntegrator()
    xi = np.array([0.0, 0.0, 0.2, 1.0, 0.0, 0.0])
    integ.hold(0.0, xi, np.diag([1e-4] * 3 + [1e-3] * 3))
    for t in cuts:
        integ.integrate_to(t)
    integ.integrate_to(0.1)
    return integ


def test_twist_sample_cut_in_three_keeps_its_variance():
    whole, cut = _twist([]), _twist([0.033, 0.066])
    assert np.allclose(whole.increment.matrix(), cut.increment.matrix(), atol=1e-12)
    assert np.allclose(whole.cov, cut.cov, atol=1e-15)
    # One sample held 0.1 s: the forward position variance is 1e-3 * 0.1^2 (hand value).
    assert whole.cov[3, 3] == pytest.approx(1e-5, rel=1e-6)


def test_ackermann_sample_cut_stays_one_sample():
    integ = AckermannIntegrator(2.7)
    integ.hold(0.0, 5.0, 0.1, 0.01, 1e-4)
    for t in (0.01, 0.02, 0.05):
        integ.integrate_to(t)
    integ.hold(0.05, 5.0, 0.0, 0.01, 1e-4)
    integ.integrate_to(0.08)
    assert [round(s[2], 9) for s in integ.samples] == [0.05, 0.03]


def test_imu_scatter_sees_white_noise_through_smooth_motion():
    rng = np.random.default_rng(3)
    t = np.arange(300) / 30.0
    motion = np.stack([np.sin(0.5 * t), np.cos(0.3 * t), 0.2 * t], 1)
    gyro = motion + rng.normal(0.0, 0.01, (300, 3))
    accel = 3 * motion + rng.normal(0.0, 0.4, (300, 3))
    g, a = imu_scatter(gyro, accel)
    assert g == pytest.approx(0.01, rel=0.2) and a == pytest.approx(0.4, rel=0.2)
    assert imu_scatter(gyro[:10], accel[:10]) is None
