"""The smoother against the simulator's ground truth, and against the EKF on the same log.

Two short scenarios with GNSS (5 Hz, white 0.3 m plus a 0.5 m Gauss-Markov bias an axis):
- 03_imu_dropout: chassis odometry, GNSS and an IMU 1.2 m ahead of base_link (lever arm
  with angular acceleration), silent 20-30 s in a curve;
- 04_gnss_odometry_long: GNSS and chassis odometry only.
The smoothed trajectory must lie closer to the truth than the fixes themselves do (the
receiver's stationary horizontal error, sqrt(2 (0.3^2 + 0.5^2)) = 0.82 m: the bias cannot
be averaged away in a minute), and closer than the EKF's.
"""

from __future__ import annotations

import math

import pytest

from graphloc.config import load_config
from graphloc.estimator import make_estimator
from graphloc.evaluation import evaluate, reference_from_topic
from graphloc.sim import simulate
from graphloc.sources import open_stream
from graphloc.trajectory import Trajectory

DURATION = 60.0  # s simulated


@pytest.fixture(scope="module", params=["03_imu_dropout", "04_gnss_odometry_long"])
def scenario(request, tmp_path_factory):
    name = request.param
    sim = simulate(name, tmp_path_factory.mktemp(name) / name, seed=1, duration=DURATION)
    config = load_config(sim.config)
    stream = open_stream(sim.log, config)
    measurements = list(stream)
    truth = reference_from_topic(sim.log, "/ground_truth")
    spec = sim.scenario.gnss
    gnss_error = math.sqrt(2 * (spec.horizontal_stddev**2 + spec.bias_horizontal_stddev**2))
    ate, nees = {}, {}
    for name_ in ("ekf", "ekf_rts", "ukf", "isam2"):
        est = make_estimator(name_, config, stream.frames)
        online = [s for m in measurements if (s := est.process(m)) is not None]
        smoothed = est.finish()
        metrics = evaluate(smoothed, truth)
        ate[name_] = metrics.ate["rmse"]
        if name_ in ("ekf", "ukf"):  # (finish() gives the filtered states)
            nees[name_] = metrics.nees_xy
        elif name_ == "ekf_rts":
            nees["ekf_rts smoothed"] = metrics.nees_xy
        else:
            nees["isam2 smoothed"] = metrics.nees_xy
            online_metrics = evaluate(Trajectory.from_states(online), truth)
            ate["isam2 online"] = online_metrics.ate["rmse"]
            nees["isam2 online"] = online_metrics.nees_xy
            ate["recoveries"] = est.summary()["recoveries"]
    return name, ate, gnss_error, nees


def test_smoother_beats_gnss_noise_and_ekf(scenario):
    name, ate, gnss_error, _ = scenario
    print(f"\n{name} ({DURATION:.0f} s): ATE RMSE ekf {ate['ekf']:.3f} m, isam2 online "
          f"{ate['isam2 online']:.3f} m, isam2 smoothed {ate['isam2']:.3f} m "
          f"(GNSS error {gnss_error:.2f} m)")
    assert ate["recoveries"] == 0
    assert ate["isam2"] < gnss_error
    assert ate["isam2"] < ate["ekf"]


def test_covariance_matches_its_errors(scenario):
    """With the receiver's class default (graphloc.gnss_error: code, not the simulator's
    bias parameters) no estimator is overconfident: 85 % of the stamps or more inside the
    one-stamp 95 % bound of the horizontal NEES against the truth, for the smoother online
    and smoothed and for the filters (the EKF, its RTS pass and the UKF, which carry the
    bias as augmented states: ekf/gnss_bias.py). With white GNSS errors (before the bias
    model) isam2 had 0.13-0.17 on 04_gnss_odometry_long, NEES 44, and the EKF 0.67-0.75
    on its full length. The mean is not held to 2: a 60 s run sees about one realization
    of a bias correlated over 60 s, and full-length runs of these scenarios over seeds 1-3
    gave means of 0.3-6.6; a mean far below that would be a covariance ten times too
    large."""
    name, _, _, nees = scenario
    for kind, n in nees.items():
        print(f"\n{name}: {kind} NEES x-y mean {n['mean']:.2f} (ideal 2), "
              f"{n['in_95']:.1%} inside the 95 % bound")
        assert n["in_95"] >= 0.85, kind
        assert 0.1 <= n["mean"] <= 6.0, kind
