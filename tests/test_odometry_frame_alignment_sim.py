"""World-from-odom alignment against the simulator's truth, for both families.

A chassis starts its odometry frame where it is switched on: here at (40, -25) m in ENU,
heading 60 deg, so the odometry's pose (x, y, yaw) is nowhere near ENU. Fused as the world's
(what both families did before), the estimate lay 126-129 m (ATE) from the truth. Aligned
(graphloc.alignment: the graph estimates world-from-odom, the EKF the yaw offset with the
position as its change), fusing the odometry's pose must cost little against fusing its
twist alone, and the estimated yaw offset must follow the true one: the truth's yaw minus
the odometry's, which drifts by 2 deg over the minute with the steering noise.
``differential: true`` (robot_localization's advice for a second absolute source) needs no
alignment, in both families.

Scenario 03 (chassis odometry, an IMU without orientation, GNSS at 5 Hz), 60 s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from graphloc.alignment import wrap
from graphloc.config import load_config
from graphloc.config.models import STATE_FIELDS
from graphloc.estimator import make_estimator
from graphloc.evaluation import evaluate, reference_from_topic
from graphloc.frames import quat_to_matrix
from graphloc.measurements import Odometry
from graphloc.sim import simulate
from graphloc.sim.scenarios import load_scenario
from graphloc.sources import open_stream

START = {"x": 40.0, "y": -25.0, "yaw_deg": 60.0}


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    sc = load_scenario("03_imu_dropout")
    sc = sc.model_copy(update={
        "imus": tuple(i.model_copy(update={"orientation": False, "dropouts": []})
                      for i in sc.imus),
        "initial": sc.initial.model_copy(update=START)})
    sim = simulate(sc, tmp_path_factory.mktemp("odom") / "log", seed=4, duration=60.0)
    return sim, load_config(sim.config), reference_from_topic(sim.log, "/ground_truth")


@pytest.fixture(scope="module")
def twist_only_ate(simulated):
    """Per estimator: the online ATE fusing the odometry's twist alone, the reference."""
    sim, config, truth = simulated
    cache: dict[str, float] = {}

    def ate(name: str) -> float:
        if name not in cache:
            est, _ = _run(name, _with_odometry(config, ("vx", "vy", "vyaw")), sim.log)
            cache[name] = evaluate(est.trajectory(), truth).ate["rmse"]
        return cache[name]
    return ate


def _with_odometry(config, fields, differential=False):
    return config.model_copy(update={"sensors": tuple(
        s.model_copy(update={"fuse": tuple(f in fields for f in STATE_FIELDS),
                             "differential": differential})
        if s.kind == "odometry" else s for s in config.sensors)})


def _run(name, config, log):
    stream = open_stream(log, config)
    ms = list(stream)
    est = make_estimator(name, config, stream.frames)
    for m in ms:
        est.process(m)
    return est, ms


def _yaw(q) -> float:
    r = quat_to_matrix(np.asarray(q, float))
    return math.atan2(r[1, 0], r[0, 0])


def _true_offset_deg(truth, odometry: Odometry) -> float:
    """ENU yaw minus the odometry's, at the odometry message's stamp."""
    i = int(np.argmin(np.abs(truth.t - odometry.t)))
    return math.degrees(wrap(_yaw(truth.orientation[i]) - _yaw(odometry.orientation)))


@pytest.mark.parametrize("name", ["isam2", "ekf"])
def test_odometry_pose_in_its_own_frame_is_aligned_to_enu(simulated, twist_only_ate, name):
    sim, config, truth = simulated
    aligned, ms = _run(name, _with_odometry(config, ("x", "y", "yaw", "vx", "vy", "vyaw")),
                       sim.log)
    ate_twist = twist_only_ate(name)
    ate_pose = evaluate(aligned.trajectory(), truth).ate["rmse"]
    entry = aligned.summary()["alignment"]["chassis"]
    last_odometry = [m for m in ms if isinstance(m, Odometry)][-1]
    true_offset = _true_offset_deg(truth, last_odometry)
    print(f"\n{name}: online ATE twist only {ate_twist:.3f} m, with the odometry's pose "
          f"{ate_pose:.3f} m; world-from-odom yaw {entry['yaw_offset_deg']:.2f} +/- "
          f"{entry['yaw_offset_sigma_deg']:.2f} deg, true {true_offset:.2f} deg "
          f"(60 at the start); position offset {entry.get('position_offset_m')} +/- "
          f"{entry.get('position_offset_sigma_m')} m")
    assert entry["estimated"]
    assert ate_pose <= 1.25 * ate_twist
    if name == "isam2":
        # The position offset is only meaningful with its yaw (it moves by the odometry's
        # distance from its origin times the yaw error): the ATE above judges the pair.
        assert abs(entry["yaw_offset_deg"] - true_offset) < 1.5
        assert len(entry["position_offset_m"]) == 3
        assert all(0.0 < sig < 5.0 for sig in entry["position_offset_sigma_m"][:2])
    else:
        # The EKF's offset (a state the fixes correct through the yaw) within 2 sigmas: its
        # sigma is wider than the graph's (2.7 deg against 0.1 here: it has no window of
        # fixes to re-solve).
        assert abs(entry["yaw_offset_deg"] - true_offset) < 2.0 * entry["yaw_offset_sigma_deg"]


@pytest.mark.parametrize("name", ["isam2", "ekf"])
def test_differential_pose_needs_no_alignment(simulated, twist_only_ate, name):
    sim, config, truth = simulated
    est, _ = _run(name, _with_odometry(config, ("x", "y", "yaw"), differential=True), sim.log)
    ate = evaluate(est.trajectory(), truth).ate["rmse"]
    ate_twist = twist_only_ate(name)
    print(f"\n{name}: differential odometry pose, online ATE {ate:.3f} m (twist only "
          f"{ate_twist:.3f} m)")
    assert "chassis" not in est.summary()["alignment"]
    assert ate <= 1.5 * ate_twist
