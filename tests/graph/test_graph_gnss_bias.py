"""The GNSS bias: its two linear factors against closed forms, the error model's split, and
the fixed-lag window's bias chain against the full smoother's.

A Gauss-Markov chain b_k = phi b_(k-1) + w observed through fixes z_k = p + b_k + v_k of one
fixed point p: with a prior on p alone, the smoother's estimate of p and its variance are
those of generalized least squares with the chain's covariance, computed here by hand.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from graphloc.config import load_config
from graphloc.estimator import make_estimator
from graphloc.evaluation import reference_from_topic
from graphloc.gnss_error import CLASSES, error_model
from graphloc.graph import factors as F
from graphloc.graph.factors import G, L, P, X
from graphloc.sim import simulate
from graphloc.sources import open_stream


def test_antenna_and_fix_factors_are_the_model():
    """P = X * L and z = P + b = P - G, each zero exactly at the model's values."""
    pose = gtsam.Pose3(gtsam.Rot3.Ypr(0.4, 0.05, -0.03), np.array([5.0, -2.0, 1.0]))
    arm, bias = np.array([0.8, 0.1, 1.6]), np.array([0.3, -0.2, 0.5])
    # By hand: R arm for yaw 0.4 alone would be (0.8 cos - 0.1 sin, 0.8 sin + 0.1 cos, 1.6).
    antenna = pose.transformFrom(arm)
    z = antenna + bias
    v = gtsam.Values()
    v.insert(X(0), pose3=pose)
    v.insert(L(0, 0), point3=arm)
    v.insert(P(0, 0), point3=antenna)
    v.insert(G(0, 0), point3=-bias)
    link = F.antenna_factor(L(0, 0), X(0), P(0, 0))
    fix = F.biased_fix_factor(G(0, 0), P(0, 0), z, np.eye(3) * 0.04)
    assert link.error(v) == pytest.approx(0.0, abs=1e-12)
    assert fix.error(v) == pytest.approx(0.0, abs=1e-12)
    # A bias 0.2 m off in x costs 0.5 (0.2 / 0.2)^2.
    v.erase(G(0, 0))
    v.insert(G(0, 0), point3=-(bias + np.array([0.2, 0.0, 0.0])))
    assert fix.error(v) == pytest.approx(0.5)


def test_gauss_markov_chain_matches_generalized_least_squares():
    phi, sigma_b, sigma_w, n = 0.8, 0.5, 0.2, 6
    rng = np.random.default_rng(7)
    z = rng.normal(size=(n, 3)) + np.array([10.0, 20.0, 0.0])
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    pose = gtsam.Pose3()
    values.insert(X(0), pose3=pose)
    # The pose's rotation pinned; its position free.
    graph.add(gtsam.PriorFactorPose3(X(0), pose, gtsam.noiseModel.Diagonal.Sigmas(
        np.array([1e-6] * 3 + [1e3] * 3))))
    values.insert(L(0, 0), point3=np.zeros(3))
    graph.add(gtsam.PriorFactorPoint3(L(0, 0), np.zeros(3),
                                      gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    for k in range(n):
        values.insert(G(0, k), point3=np.zeros(3))
        values.insert(P(0, k), point3=np.zeros(3))
        if k == 0:
            graph.add(gtsam.PriorFactorPoint3(G(0, 0), np.zeros(3),
                                              gtsam.noiseModel.Isotropic.Sigma(3, sigma_b)))
        else:
            graph.add(F.gauss_markov_factor(G(0, k - 1), G(0, k), phi,
                                            np.eye(3) * sigma_b**2 * (1 - phi**2)))
        graph.add(F.antenna_factor(L(0, 0), X(0), P(0, k)))
        graph.add(F.biased_fix_factor(G(0, k), P(0, k), z[k], np.eye(3) * sigma_w**2))
    result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    # By hand: z_k = p + e_k with cov(e) = sigma_b^2 phi^|i-j| + sigma_w^2 I, a weak prior on p.
    idx = np.arange(n)
    c = sigma_b**2 * phi ** np.abs(idx[:, None] - idx[None, :]) + sigma_w**2 * np.eye(n)
    ones = np.ones(n)
    w = np.linalg.solve(c, ones)
    info = ones @ w + 1e-6  # the prior's 1/1e3^2
    p_hat = (w @ z) / info
    np.testing.assert_allclose(result.atPose3(X(0)).translation(), p_hat, atol=1e-5)
    cov = gtsam.Marginals(graph, result).marginalCovariance(X(0))[3:, 3:]
    np.testing.assert_allclose(np.diag(cov), [1.0 / info] * 3, rtol=1e-4)
    # ...and it is larger than the white model's sigma_w^2 / n + sigma_b^2 / n would say.
    assert 1.0 / info > (sigma_w**2 + sigma_b**2) / n


def test_error_model_split_and_classes():
    reported = np.diag([0.64, 0.64, 2.0])
    code = error_model("auto", status=1)  # SBAS_FIX
    assert code.name == "code"
    white, bias = code.split(reported)
    np.testing.assert_allclose(white + bias, reported)
    np.testing.assert_allclose(bias, reported * CLASSES["code"].bias_fraction)
    assert code.phi(code.time_constant) == pytest.approx(math.exp(-1.0))
    assert error_model("auto", status=2).name == "rtk"  # GBAS_FIX
    assert error_model("white", status=0) is None
    custom = error_model("code", 0, bias_fraction=0.5, time_constant=10.0)
    assert (custom.bias_fraction, custom.time_constant) == (0.5, 10.0)


# batch_fixed_lag shares the carry and agrees as well (0.9997-1.0003), but its window's
# Levenberg-Marquardt and dense marginals take 23 s here: not in the suite.
@pytest.mark.parametrize("backend", ["fixed_lag"])
def test_fixed_lag_carries_the_bias_through_an_outage_longer_than_its_window(tmp_path,
                                                                            backend):
    """A fixed-lag window's newest state has the marginal of the full smoother on the same
    factors: marginalizing is exact for the linear Gauss-Markov chain. Through two 10 s
    GNSS outages, twice the 5 s window, the receiver's bias chain must therefore go on (a
    bias at keyframes without fixes) rather than start again from its stationary prior,
    which takes the next fixes' bias as independent of the position the earlier ones set:
    that made the fixed-lag position sigma 15 % smaller than isam2's after each outage."""
    sim = simulate("04_gnss_odometry_long", tmp_path / "s", seed=1, duration=60.0)
    config = load_config(sim.config)
    assert config.graph.lag == 5.0
    stream = open_stream(sim.log, config, drops=["gnss:15-25", "gnss:35-45"])
    measurements = list(stream)
    t0 = measurements[0].t
    sigma = {}
    for name in ("isam2", backend):
        est = make_estimator(name, config, stream.frames)
        states = [s for m in measurements if (s := est.process(m)) is not None]
        sigma[name] = {round(s.t - t0, 2): math.sqrt(s.pose_covariance[0, 0]
                                                    + s.pose_covariance[1, 1]) for s in states}
        assert est.summary()["recoveries"] == 0
    after = [t for t in sigma["isam2"] if t >= 25.0 and t in sigma[backend]]
    ratio = np.array([sigma[backend][t] / sigma["isam2"][t] for t in after])
    print(f"\n{backend} / isam2 horizontal position sigma after the first outage: "
          f"{ratio.min():.4f}-{ratio.max():.4f} over {len(after)} stamps")
    assert len(after) > 300
    assert np.all(np.abs(ratio - 1.0) < 2e-3)


@pytest.mark.parametrize("backend", ["isam2", "fixed_lag", "batch", "batch_fixed_lag"])
def test_a_solver_rebuilt_in_an_outage_does_not_reach_for_a_bias_it_lost(tmp_path, backend,
                                                                         solver_fault):
    """A solver rebuilt (recovery) during a GNSS outage longer than the window holds the
    window only, not the receiver's last bias from before the outage. The next fix's gate
    and bias must not reach for it: isam2 raised IndexError from jointMarginalCovariance,
    uncaught. The bias starts again from its stationary prior, and the run goes on along
    the truth."""
    sim = simulate("04_gnss_odometry_long", tmp_path / "s", seed=1, duration=40.0)
    config = load_config(sim.config)
    stream = open_stream(sim.log, config, drops=["gnss:15-25"])
    measurements = list(stream)
    t0 = measurements[0].t
    smoother = make_estimator(backend, config, stream.frames)
    inject, injected, states = solver_fault(smoother), False, []
    for m in measurements:
        if not injected and m.t - t0 > 22.0:  # mid-outage, 7 s after the last fix
            inject()
            injected = True
        if (s := smoother.process(m)) is not None and s.t - t0 > 30.0:
            states.append(s)
    summary = smoother.summary()
    assert summary["recoveries"] == 1, summary["recovery_log"]
    truth = reference_from_topic(sim.log, "/ground_truth")
    t = np.array([s.t for s in states])
    est = np.array([s.position[:2] for s in states])
    ref = np.stack([np.interp(t, truth.t, truth.position[:, k]) for k in range(2)], 1)
    rmse = float(np.sqrt(np.mean(np.sum((est - ref) ** 2, axis=1))))
    print(f"\n{backend}: rebuilt at 22 s in a 15-25 s outage; online after 30 s "
          f"{rmse:.2f} m from the truth over {len(t)} states")
    # The receiver's stationary horizontal error is sqrt(2 (0.3^2 + 0.5^2)) = 0.82 m.
    assert len(t) > 400 and rmse < 0.82
