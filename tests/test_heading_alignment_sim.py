"""Heading alignment against the simulator's truth, for both families: an AHRS whose yaw
reference is 20 or 90 deg off ENU, and a first fix 20 m off.

The offset is recovered within 1 deg after 30 s of driving, and a first fix 20 m off leaves
the online error from 20 s on within 1.5x of the clean run's (scenario 03: chassis odometry,
an IMU with orientation, GNSS at 5 Hz)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graphloc.config import load_config
from graphloc.estimator import make_estimator
from graphloc.evaluation import evaluate, reference_from_topic
from graphloc.measurements import Gnss
from graphloc.sim import simulate
from graphloc.sim.scenarios import load_scenario
from graphloc.sources import open_stream

DURATION = 60.0


def _simulated(tmp_path, offset_deg: float):
    sc = load_scenario("03_imu_dropout")
    imus = [imu.model_copy(update={"orientation_yaw_offset_deg": offset_deg, "dropouts": []})
            for imu in sc.imus]
    sc = sc.model_copy(update={"imus": imus})
    sim = simulate(sc, tmp_path / f"offset{offset_deg:g}", seed=4, duration=DURATION)
    # The simulated AHRS's reference does not wander: the configuration the simulator writes
    # says so (a nearly constant offset, as a user with such a sensor sets it).
    config = load_config(sim.config)
    assert all(s.yaw_offset_random_walk == 1e-3 for s in config.sensors if s.kind == "imu")
    stream = open_stream(sim.log, config)
    return sim, config, stream, list(stream)


def _run(name, config, frames, ms):
    est = make_estimator(name, config, frames)
    for m in ms:
        est.process(m)
    return est, est.trajectory()


@pytest.fixture(scope="module")
def offset20(tmp_path_factory):
    return _simulated(tmp_path_factory.mktemp("heading"), 20.0)


@pytest.mark.parametrize("name", ["isam2", "ekf"])
@pytest.mark.parametrize("offset_deg", [20.0, 90.0])
def test_yaw_offset_recovered_within_a_degree(offset20, tmp_path, name, offset_deg):
    sim, config, stream, ms = offset20 if offset_deg == 20.0 else _simulated(tmp_path,
                                                                             offset_deg)
    est, _ = _run(name, config, stream.frames, ms)
    alignment = est.summary()["alignment"]
    imu = next(s.name for s in config.sensors if s.kind == "imu")
    history = np.array(alignment[imu]["history"])
    t0 = ms[0].t
    late = history[history[:, 0] - t0 >= 30.0]  # (t, offset deg, sigma deg)
    error = float(np.max(np.abs(late[:, 1] - offset_deg)))
    print(f"\n{name}: AHRS yaw reference {offset_deg:g} deg off ENU, estimated "
          f"{late[-1, 1]:.2f} +/- {late[-1, 2]:.2f} deg at the end; worst after 30 s "
          f"{error:.2f} deg")
    # Both within the degree, and within 3 of their own sigmas at the end. (The
    # EKF's offset is a state the fixes correct through the yaw: ekf/yaw_offset.py. As a
    # scalar filter fed one GNSS track every 5 m it was within 1.5 deg, its sigma 1.5 deg.)
    assert len(late) > 0
    assert error < 1.0
    assert abs(late[-1, 1] - offset_deg) < 3.0 * late[-1, 2]


@pytest.mark.parametrize("name", ["isam2", "ekf"])
def test_first_fix_20_m_off_does_not_poison_the_online_estimate(offset20, name):
    sim, config, stream, clean = offset20
    first = next(i for i, m in enumerate(clean) if isinstance(m, Gnss))
    jumped = list(clean)
    jumped[first] = dataclasses.replace(clean[first], position=clean[first].position
                                        + np.array([20.0, 0.0, 0.0]))
    truth = reference_from_topic(sim.log, "/ground_truth")
    t0 = clean[0].t
    after = truth.slice(truth.t >= t0 + 20.0)
    errors = {}
    for label, ms in (("clean", clean), ("jumped", jumped)):
        _, online = _run(name, config, stream.frames, ms)
        errors[label] = evaluate(online, after).ate["rmse"]
    print(f"\n{name}: online RMSE from 20 s on, clean {errors['clean']:.3f} m, first fix "
          f"20 m off {errors['jumped']:.3f} m")
    assert errors["jumped"] <= 1.5 * errors["clean"]


@pytest.mark.parametrize("name", ["isam2", "fixed_lag"])
def test_alignment_outlives_an_imu_dropout_longer_than_the_window(tmp_path, name):
    """Scenario 03's IMU, its AHRS 20 deg off ENU, falls silent for 10 s (20-30 s), twice
    the fixed-lag window. The alignment goes on unbroken: its one prior is its start's
    (fixed_lag carries it to keyframes without an orientation before the window would lose
    it), the solver never rebuilds, and the offset is within a degree from 10 s after the
    dropout. Its orientation is fused once an orientation_period, at the keyframes the IMU
    is there for."""
    sc = load_scenario("03_imu_dropout")
    assert [(d.start, d.end) for imu in sc.imus for d in imu.dropouts] == [(20.0, 30.0)]
    sc = sc.model_copy(update={"imus": [
        imu.model_copy(update={"orientation_yaw_offset_deg": 20.0}) for imu in sc.imus]})
    sim = simulate(sc, tmp_path / "dropout", seed=4, duration=DURATION)
    config = load_config(sim.config)
    assert 2 * config.graph.lag <= 10.0
    stream = open_stream(sim.log, config)
    ms = list(stream)
    est, _ = _run(name, config, stream.frames, ms)
    summary = est.summary()
    factors = summary["factors"]
    assert summary["recoveries"] == 0
    assert factors["alignment prior"] == 1
    # 50 s with the IMU there, one orientation a period (at the first keyframe a period on)
    expected = (DURATION - 10.0) / config.graph.orientation_period
    assert 0.9 * expected <= factors["aligned orientation"] <= expected + 1
    history = np.array(next(iter(summary["alignment"].values()))["history"])
    late = history[history[:, 0] - ms[0].t >= 40.0]
    assert len(late) > 0
    assert float(np.max(np.abs(late[:, 1] - 20.0))) < 1.0
