"""Ukf (ukf_node replayed offline): its unscented core against hand values and the Kalman
filter, and the node behaviour it shares with the EKF."""

import math

import numpy as np
import pytest
from test_ekf import make, pose, twist

from graphloc.config import EkfConfig, Sensor, load_config
from graphloc.ekf import Ekf, Ukf
from graphloc.ekf.filter import (
    ROLL,
    VX,
    YAW,
    Filter,
    rotated,
    transition,
    transition_points,
)
from graphloc.ekf.ukf import UnscentedFilter, Weights, cholesky, moments, sigma_points
from graphloc.estimator import make_estimator
from graphloc.frames import rpy_to_matrix
from graphloc.measurements import FixStatus, Gnss


def _spd(rng, n=15, scale=0.1):
    a = rng.normal(size=(n, n))
    return a @ a.T * scale / n + np.eye(n) * 1e-3


def test_weights_are_robot_localizations_for_its_defaults():
    w = Weights(15, alpha=0.001, kappa=0.0, beta=2.0)
    # lambda = 1e-6 * 15 - 15; n + lambda = 1.5e-5
    assert w.lam == pytest.approx(-14.999985, abs=1e-12)
    assert w.scale == pytest.approx(1.5e-5, rel=1e-9)
    assert w.mean0 == pytest.approx(-999999.0, rel=1e-9)
    assert w.cov0 == pytest.approx(-999996.000001, rel=1e-9)
    assert w.other == pytest.approx(1.0 / 3e-5, rel=1e-9)
    assert w.mean().sum() == pytest.approx(1.0, abs=1e-6)
    assert w.covariance().sum() == pytest.approx(4.0 - 1e-6, abs=1e-6)
    # alpha 1, kappa 0: lambda 0, Wm_0 0, Wc_0 = 1 - 1 + 2, the others 1 / 30
    w1 = Weights(15, alpha=1.0, kappa=0.0, beta=2.0)
    assert (w1.lam, w1.mean0, w1.cov0) == (0.0, 0.0, 2.0)
    assert w1.other == pytest.approx(1 / 30)


def test_sigma_points_of_a_known_mean_and_covariance_match_hand_values():
    # alpha 1, kappa 0: L L^T = 15 P. P's first block [[4, 2], [2, 3]] has the Cholesky
    # factor [[2, 0], [1, sqrt 2]]; the rest is diag(0.25).
    w = Weights(15, alpha=1.0, kappa=0.0, beta=2.0)
    x = np.arange(15, dtype=float) * 0.1
    p = np.eye(15) * 0.25
    p[:2, :2] = [[4.0, 2.0], [2.0, 3.0]]
    pts = sigma_points(x, cholesky(w.scale * p))
    assert pts.shape == (31, 15)
    r15 = math.sqrt(15)
    np.testing.assert_allclose(pts[0], x)
    np.testing.assert_allclose(pts[1] - x, [2 * r15, r15] + [0.0] * 13, atol=1e-12)
    np.testing.assert_allclose(pts[2] - x, [0.0, math.sqrt(2) * r15] + [0.0] * 13, atol=1e-12)
    np.testing.assert_allclose(pts[3] - x, [0.0, 0.0, 0.5 * r15] + [0.0] * 12, atol=1e-12)
    np.testing.assert_allclose(pts[16] - x, -(pts[1] - x), atol=1e-12)
    # and the points' weighted mean and covariance give x and P back
    mean, cov = moments(pts, w)
    np.testing.assert_allclose(mean, x, atol=1e-12)
    np.testing.assert_allclose(cov, p, atol=1e-12)


def test_moments_give_mean_and_covariance_back_with_robot_localizations_weights():
    """alpha = 1e-3 weighs the points by -1e6 and 3.3e4: the transform must still return
    (x, P) of a full covariance, and positive definite."""
    rng = np.random.default_rng(1)
    w = Weights(15, 0.001, 0.0, 2.0)
    x = rng.normal(size=15) * 100.0
    x[ROLL:VX] = [0.1, -0.2, 3.1]  # yaw near pi: the points straddle it
    p = _spd(rng)
    mean, cov = moments(sigma_points(x, cholesky(w.scale * p)), w)
    np.testing.assert_allclose(mean, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cov, p, rtol=0, atol=1e-9)
    assert np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() > 0


def test_moments_average_yaw_across_pi_circularly():
    w = Weights(15, 1.0, 0.0, 2.0)
    x = np.zeros(15)
    x[YAW] = math.pi - 0.01
    p = np.eye(15) * 1e-4
    p[YAW, YAW] = 0.01  # the points reach past +pi: their yaw wraps to near -pi
    pts = sigma_points(x, cholesky(w.scale * p))
    pts[:, YAW] = (pts[:, YAW] + math.pi) % (2 * math.pi) - math.pi
    assert pts[:, YAW].min() < 0 < pts[:, YAW].max()
    mean, cov = moments(pts, w)
    assert mean[YAW] == pytest.approx(math.pi - 0.01, abs=1e-12)
    assert cov[YAW, YAW] == pytest.approx(0.01, rel=1e-9)


def test_sigma_point_propagation_is_the_ekf_motion_model_row_by_row():
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(31, 15))
    moved = transition_points(pts, 0.05)
    for row, new in zip(pts, moved, strict=True):
        expected, _ = transition(row, 0.05)
        d = new - expected
        d[ROLL:VX] = (d[ROLL:VX] + math.pi) % (2 * math.pi) - math.pi  # EKF wraps, UKF not
        np.testing.assert_allclose(d, 0.0, atol=1e-12)
    arm = np.array([1.0, -0.5, 2.0])  # and the rotation the antenna's lever arm takes
    for row, r in zip(pts, rotated(pts, arm), strict=True):
        np.testing.assert_allclose(r, rpy_to_matrix(*row[ROLL:VX]) @ arm,
                                   atol=1e-12)


def _kalman(x, p, f, q, steps):
    """The Kalman filter by the book: x, P after the steps ("predict", dt) / ("correct",
    idx, z, R), with the innovations of the angle fields wrapped."""
    for step in steps:
        if step[0] == "predict":
            x, p = f @ x, f @ p @ f.T + step[1] * q
            continue
        _, idx, z, r = step
        h = np.eye(15)[idx]
        s = h @ p @ h.T + r
        k = p @ h.T @ np.linalg.inv(s)
        y = z - x[idx]
        for j, i in enumerate(idx):
            if i in (3, 4, 5):
                y[j] = (y[j] + math.pi) % (2 * math.pi) - math.pi
        x, p = x + k @ y, p - k @ s @ k.T
    return x, p


def _linear_run(letter: bool):
    rng = np.random.default_rng(3)
    f = np.eye(15) + rng.normal(size=(15, 15)) * 0.05
    q = np.diag(rng.uniform(0.01, 0.1, 15))
    x0 = rng.normal(size=15) * 0.1
    p0 = _spd(rng)
    steps = [("predict", 0.1), ("correct", [0, 1, 5], np.array([0.3, -0.2, 0.1]),
                                np.diag([0.04, 0.04, 0.01])),
             ("correct", [6, 11], np.array([1.0, 0.05]), np.diag([0.01, 0.001])),
             ("predict", 0.05), ("correct", [3, 4, 5, 12], np.array([0.02, -0.01, 0.2, 0.1]),
                                 np.eye(4) * 0.02),
             ("predict", 0.02), ("predict", 0.03),
             ("correct", list(range(15)), rng.normal(size=15) * 0.1, np.eye(15) * 0.1)]
    ukf = UnscentedFilter(q, p0, x0, alpha=0.001, kappa=0.0, beta=2.0, letter=letter,
                          model=lambda pts, dt: pts @ f.T)
    ukf.initialized = True
    for step in steps:
        if step[0] == "predict":
            ukf.predict(step[1])
        else:
            assert ukf.correct(np.array(step[1]), step[2], step[3], math.inf,
                               tuple(k for k, i in enumerate(step[1]) if i in (3, 4, 5)))
    return ukf, (x0, p0, f, q, steps)


def test_on_a_linear_model_the_textbook_ukf_is_the_kalman_filter():
    ukf, (x0, p0, f, q, steps) = _linear_run(letter=False)
    x, p = _kalman(x0, p0, f, q, steps)
    np.testing.assert_allclose(ukf.x, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ukf.P, p, rtol=0, atol=1e-9)
    assert ukf.repairs == 0


def test_on_a_linear_model_the_letter_ukf_fuses_as_ukf_cpp():
    """ukf.cpp: the first update after a prediction uses the predicted points (spread
    F P F^T, no Q), later ones regenerate them from P; P shrinks by K P_zz K^T."""
    ukf, (x, p, f, q, steps) = _linear_run(letter=True)
    spread = None
    for step in steps:
        if step[0] == "predict":
            spread = f @ p @ f.T
            x, p = f @ x, spread + step[1] * q
            continue
        _, idx, z, r = step
        c = p if spread is None else spread
        pzz = c[np.ix_(idx, idx)]
        k = c[:, idx] @ np.linalg.inv(pzz + r)
        x, p = x + k @ (z - x[idx]), p - k @ pzz @ k.T
        spread = None
    np.testing.assert_allclose(ukf.x, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ukf.P, p, rtol=0, atol=1e-9)
    # which differs from the Kalman filter: the letter is not the book
    xk, _ = _kalman(*_linear_run(letter=False)[1][:4], steps)
    assert np.abs(ukf.x - xk).max() > 1e-4


def test_unscented_mean_keeps_the_second_order_term_the_ekf_drops():
    """1 m/s for 1 s with a yaw variance of 0.04 rad^2: the points' mean of x is
    E[cos yaw] = 1 - 0.04 / 2 to second order; the EKF moves the mean 1 m."""
    p0 = np.eye(15) * 1e-9
    p0[YAW, YAW] = 0.04
    x0 = np.zeros(15)
    x0[VX] = 1.0
    ukf, ekf = UnscentedFilter(np.zeros((15, 15)), p0, x0), Filter(np.zeros((15, 15)), p0, x0)
    ukf.predict(1.0)
    ekf.predict(1.0)
    assert ekf.x[0] == pytest.approx(1.0, abs=1e-12)
    assert ukf.x[0] == pytest.approx(0.98, abs=1e-6)
    assert ukf.P[1, 1] == pytest.approx(ekf.P[1, 1], rel=1e-3)  # the sideways spread: 0.04


def test_gnss_lever_arm_goes_through_the_sigma_points_as_the_ekf_linearizes():
    """With alpha = 1e-3 the points hug the mean: the antenna's p + R(rpy) arm transformed
    by them is the EKF's linearization but for the second-order terms."""
    rng = np.random.default_rng(4)
    p0 = _spd(rng, scale=0.01)
    x0 = rng.normal(size=15) * 0.2
    lever = (np.array([1.0, 0.5, 1.5]), np.array([0, 1, 2]))
    z = x0[:3] + np.array([0.3, -0.2, 0.1]) + 1.5
    r = np.eye(3) * 0.5
    ekf, ukf = Filter(np.eye(15), p0, x0), UnscentedFilter(np.eye(15), p0, x0, letter=False)
    for filt in (ekf, ukf):
        assert filt.correct(np.array([0, 1, 2]), z, r, math.inf, None, lever)
    moved = np.abs(ekf.x - x0).max()
    assert moved > 0.02
    # the same update but for the transform's second-order term in the antenna's mean
    # (~arm * P_angles / 2: a few per cent of the step here)
    assert np.abs(ukf.x - ekf.x).max() < 0.03 * moved
    assert np.abs(ukf.P - ekf.P).max() < 1e-3 * np.abs(ekf.P - p0).max()


def test_correction_shortcut_is_the_transform_of_regenerated_points():
    """A selection needs no points (ukf.py _spread): for points made from (x, P) their
    transform is (x, P) itself; checked here against the points."""
    rng = np.random.default_rng(5)
    ukf = UnscentedFilter(np.eye(15) * 0.01, _spd(rng), rng.normal(size=15), letter=False)
    pts, mean, cov = ukf._spread(lever=False)
    assert pts is None
    m2, c2 = moments(ukf.points(), ukf.weights)
    np.testing.assert_allclose(m2, mean, atol=1e-9)
    np.testing.assert_allclose(c2, cov, atol=1e-9)


@pytest.mark.filterwarnings("ignore:invalid value encountered in cholesky_lo")
def test_a_covariance_without_cholesky_factor_is_repaired_and_counted():
    ukf = UnscentedFilter(np.eye(15) * 0.01, np.eye(15), np.zeros(15))
    bad = np.eye(15)
    bad[0, 1] = bad[1, 0] = 2.0  # indefinite
    ukf.P = bad
    ukf.predict(0.1)
    assert ukf.repairs == 1
    assert np.all(np.isfinite(ukf.P)) and np.linalg.eigvalsh(ukf.P).min() > 0
    np.testing.assert_allclose(ukf.P, ukf.P.T, atol=1e-12)


def test_alpha_kappa_beta_are_read_from_robot_localizations_ukf_file(husky_expected_yaml):
    config = load_config(husky_expected_yaml.parent / "husky_bag1_ukf.yaml",
                         static_transforms=husky_expected_yaml)
    assert (config.ekf.alpha, config.ekf.kappa, config.ekf.beta) == (0.001, 0.0, 2.0)
    with pytest.raises(ValueError, match="alpha"):
        EkfConfig(alpha=0.0)


def test_make_estimator_builds_the_ukf_by_name():
    s = Sensor(name="twist0", kind="twist", topic="/t", fuse=["vx"])
    est = make_estimator("ukf", *make(s))
    assert isinstance(est, Ukf) and est.name == "ukf"
    est.process(twist(0.0, vx=1.0))
    est.finish()
    summary = est.summary()
    assert summary["estimator"] == "ukf" and summary["unscented"]["covariance_repairs"] == 0


# -- the node behaviour both filters share (FilterNode, SensorModels) -------------------------

@pytest.mark.parametrize("node", [Ekf, Ukf])
def test_gate_rejects_the_outlier_in_both_filters(node):
    s = Sensor(name="pose0", kind="pose", topic="/p", fuse=["x", "y"],
               pose_rejection_threshold=3.0)
    est = node(*make(s))
    for m in (pose(0.0), pose(0.1, x=0.05), pose(0.2, x=5.0), pose(0.3, x=0.02)):
        est.process(m)
    est.finish()
    st = est.summary()["sensors"]["pose0"]
    assert (st["fused"], st["rejected_by_gate"]) == (3, 1)
    assert abs(est.estimate().position[0]) < 0.1


@pytest.mark.parametrize("node", [Ekf, Ukf])
def test_timeout_predictions_and_late_measurements_in_both_filters(node):
    a = Sensor(name="twist0", kind="twist", topic="/a", fuse=["vx"])
    b = Sensor(name="twist1", kind="twist", topic="/b", fuse=["vx"])
    # (a small process noise: the UKF's mean keeps the second-order term of an uncertain
    # heading, test_unscented_mean_keeps_the_second_order_term_the_ekf_drops)
    est = node(*make(a, b, frequency=10.0, sensor_timeout=0.25,
                     process_noise_covariance=[1e-9] * 15))
    est.process(twist(0.0, vx=1.0))
    est.process(twist(0.05, vx=1.0))
    est.process(twist(2.0, vx=1.0))
    est.process(twist(1.0, vx=1.0, sensor="twist1"))  # older than the filter by then
    traj = est.finish()
    summary = est.summary()
    assert summary["timeout_predictions"] == 6
    assert summary["sensors"]["twist1"]["older_than_filter"] == 1
    np.testing.assert_allclose(traj.position[:, 0], traj.t, atol=1e-6)  # at 1 m/s
    assert np.all(np.diff(traj.t) > 0)


def test_two_d_mode_nan_fields_and_masks_reach_the_ukf_as_the_ekf():
    """The same parts (sensors.py) go into both filters: on a short 2-D run with a NaN field
    the two count the same, end millimetres apart and on the plane."""
    s = Sensor(name="pose0", kind="pose", topic="/p", fuse=["x", "y", "yaw"])
    t = Sensor(name="twist0", kind="twist", topic="/t", fuse=["vx", "vyaw"])
    results = []
    for node in (Ekf, Ukf):
        est = node(*make(s, t, two_d_mode=True))
        for k in range(40):
            tk = 0.05 * k
            est.process(twist(tk, vx=1.0, vyaw=0.1))
            if k % 5 == 0:
                m = pose(tk + 0.01, x=tk, yaw=0.1 * tk)
                if k == 10:
                    m.position[1] = math.nan
                est.process(m)
        results.append((est.finish(), est.summary()["sensors"]["pose0"]))
    (ekf, ekf_pose), (ukf, ukf_pose) = results
    assert ukf_pose == ekf_pose and ukf_pose["nan_fields_dropped"] >= 1
    # (apart by the UKF's second-order term of the yaw's uncertainty: ~2 mm here)
    np.testing.assert_allclose(ukf.position[-1], ekf.position[-1], atol=5e-3)
    assert abs(ukf.position[-1][2]) < 1e-6
    assert np.abs(ukf.orientation[-1][:2]).max() < 1e-6  # roll and pitch held at 0
    assert np.abs(ukf.position[-1] - ekf.position[-1]).max() > 0  # two filters, not one


def test_gnss_gate_and_antenna_in_the_ukf_node():
    g = Sensor(name="gps", kind="gnss", topic="/fix", fuse=["x", "y", "z"],
               pose_rejection_threshold=5.0)
    t = Sensor(name="twist0", kind="twist", topic="/t", fuse=["vx"])
    est = Ukf(*make(g, t))
    for k in range(20):
        est.process(twist(0.1 * k, vx=1.0))
        if k % 4 == 0:
            jump = 50.0 if k == 12 else 0.0
            est.process(Gnss(0.1 * k + 0.01, "gps", "base_link", math.nan, math.nan, math.nan,
                             np.eye(3) * 0.01, FixStatus.FIX, np.array([0.1 * k + jump, 0.0, 0.0])))
    est.finish()
    st = est.summary()["sensors"]["gps"]
    assert st["rejected_by_gate"] == 1 and st["fused"] == 4


def test_ukf_predicts_linearized_only_while_the_heading_is_made_up():
    """With GNSS and no heading source the yaw is made up until a track aligns it
    (heading.py): the UKF predicts as the EKF then, unscented once the heading is known."""
    g = Sensor(name="gps", kind="gnss", topic="/fix", fuse=["x", "y"])
    t = Sensor(name="twist0", kind="twist", topic="/t", fuse=["vx", "vyaw"])
    est = Ukf(*make(g, t))
    assert not est.heading.heading_known
    for k in range(30):
        est.process(twist(0.1 * k, vx=1.0))
    est.finish()
    made_up = est.summary()["unscented"]["linearized_predictions"]
    assert made_up > 0 and est.summary()["published"] == 0
    known = Ukf(*make(t))  # no GNSS: the world is the odometry frame, the heading known
    for k in range(30):
        known.process(twist(0.1 * k, vx=1.0))
    known.finish()
    assert known.summary()["unscented"]["linearized_predictions"] == 0
