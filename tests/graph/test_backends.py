"""FixedLag (our fixed-lag smoother on ISAM2) against GTSAM's IncrementalFixedLagSmoother;
BatchFixedLag's marginals against gtsam.Marginals of its window."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from graphloc.config.graph import GraphConfig
from graphloc.graph.backends import BatchFixedLag, FixedLag, isam2_params

PERIOD = 0.1  # s between keyframes
NOISE = gtsam.noiseModel.Isotropic.Sigma(6, 0.05)
FIX = gtsam.noiseModel.Isotropic.Sigma(3, 0.5)


def _steps(n: int, skip_links: bool, landmark: bool):
    """A noisy chain of poses, one update a keyframe: odometry to the previous pose, a
    position fix every fifth, optionally links five keyframes back (a tree that is not a
    chain) and one landmark without a stamp seen by every pose (kept for good)."""
    rng = np.random.default_rng(4)
    step = gtsam.Pose3(gtsam.Rot3.Yaw(0.05), np.array([1.0, 0.0, 0.0]))
    truth = [gtsam.Pose3()]
    for _ in range(1, n):
        truth.append(truth[-1].compose(step))
    spot = np.array([3.0, 4.0, 1.0])
    for i in range(n):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        values.insert(X(i), truth[i].retract(rng.normal(0, 0.05, 6)))
        if i == 0:
            graph.add(gtsam.PriorFactorPose3(X(0), truth[0], NOISE))
        else:
            between = truth[i - 1].between(truth[i]).retract(rng.normal(0, 0.02, 6))
            graph.add(gtsam.BetweenFactorPose3(X(i - 1), X(i), between, NOISE))
        if i % 5 == 0:
            graph.add(gtsam.GPSFactor(X(i), truth[i].translation() + rng.normal(0, 0.3, 3),
                                      FIX))
        if skip_links and i >= 5:
            graph.add(gtsam.BetweenFactorPose3(X(i - 5), X(i), truth[i - 5].between(truth[i]),
                                               NOISE))
        if landmark:
            if i == 0:
                values.insert(L(0), spot + 0.5)
            graph.add(gtsam.BearingRangeFactor3D(
                X(i), L(0), truth[i].bearing(spot), truth[i].range(spot),
                gtsam.noiseModel.Isotropic.Sigma(3, 0.05)))
        yield i, graph, values, {X(i): i * PERIOD}


@pytest.mark.parametrize("skip_links,landmark", [(False, False), (True, False), (True, True)])
def test_fixed_lag_matches_gtsam_smoother(skip_links, landmark):
    # (Its landmarks are no key of graphloc's: one relinearization threshold for all.)
    cfg = GraphConfig(lag=1.0, relinearize_translation_threshold=None)
    ours = FixedLag(cfg)
    params = isam2_params(cfg)
    params.findUnusedFactorSlots = True
    theirs = gtsam.IncrementalFixedLagSmoother(cfg.lag, params)
    for i, graph, values, stamps in _steps(60, skip_links, landmark):
        expected_leaving = set(ours.leaving(i * PERIOD))
        ours.update(graph, values, stamps)
        ts = gtsam.FixedLagSmootherKeyTimestampMap()
        for k, t in stamps.items():
            ts.insert((k, t))
        theirs.update(graph, values, ts)
        # The same estimate and marginal of the newest pose after every update.
        assert ours.pose(X(i)).equals(theirs.calculateEstimatePose3(X(i)), 1e-6)
        np.testing.assert_allclose(ours.covariance(X(i)), theirs.marginalCovariance(X(i)),
                                   rtol=1e-6, atol=1e-12)
        # What leaving() announced is gone; the window (and the landmark) stays.
        held = set(ours.estimate().keys())
        assert not held & expected_leaving
        assert held == set(theirs.calculateEstimate().keys())
    assert len(held) == 11 + landmark  # 1 s lag at 0.1 s keyframes: poses 49..59
    window = ours.estimate()
    for k in held:
        if k == L(0):
            np.testing.assert_allclose(window.atPoint3(k),
                                       theirs.calculateEstimatePoint3(k), atol=1e-6)
        else:
            assert window.atPose3(k).equals(theirs.calculateEstimatePose3(k), 1e-6)


def test_factor_on_a_marginalized_key_raises_runtime_error():
    """The smoother recovers from RuntimeError (and IndexError) only."""
    ours = FixedLag(GraphConfig(lag=1.0))
    for _i, graph, values, stamps in _steps(30, False, False):
        ours.update(graph, values, stamps)
    late = gtsam.NonlinearFactorGraph()
    late.add(gtsam.PriorFactorPose3(X(2), gtsam.Pose3(), NOISE))
    with pytest.raises(RuntimeError):
        ours.update(late, gtsam.Values(), {})


def test_batch_fixed_lag_marginals_are_gtsams_of_its_window():
    # graphloc inverts the window's information itself (gtsam.Marginals' Cholesky fails on
    # some IMU windows); on this well-posed one GTSAM's own marginals are the answer. The
    # landmark is a Point3 (3 columns) among Pose3s (6): each key's block must be its own.
    ours = BatchFixedLag(GraphConfig(lag=1.0))
    for i, graph, values, stamps in _steps(40, True, True):
        ours.update(graph, values, stamps)
        theirs = gtsam.Marginals(ours.solver.getFactors(), ours.solver.calculateEstimate())
        for k in (X(i), L(0), X(max(i - 3, 0))):
            np.testing.assert_allclose(ours.covariance(k), theirs.marginalCovariance(k),
                                       rtol=1e-6, atol=1e-12)
