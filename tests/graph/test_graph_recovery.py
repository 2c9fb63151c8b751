"""Recovery: a degenerate factor makes GTSAM raise; the smoother rebuilds and carries on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from graph_helpers import rmse_against, run

from graphloc.config import load_config
from graphloc.graph import GraphSmoother
from graphloc.sources import open_stream

SPAN = 80.0  # s of the KITTI drive


@pytest.fixture(scope="module")
def kitti_start():
    config = load_config(Path(__file__).resolve().parents[2] / "config" / "kitti.yaml")
    stream = open_stream("kitti", config)
    ms = []
    for m in stream:
        if m.t > stream.start_time + SPAN:
            break
        ms.append(m)
    return config, stream.frames, ms


@pytest.mark.parametrize("backend", ["isam2", "fixed_lag"])
def test_injected_fault_is_recovered(kitti_start, backend, faulty_at_fixes):
    config, frames, ms = kitti_start
    # Fix 5 is at start-up time (buffered); faults at fixes 20 and 40, mid-run.
    smoother = GraphSmoother(config, frames, backend)
    r = run(faulty_at_fixes(smoother, {20, 40}), ms)
    s = smoother.summary()
    assert s["recoveries"] == 2
    assert all("Indeterminate" in line or "retry" in line for line in s["recovery_log"])
    assert any("Indeterminate" in line for line in s["recovery_log"])
    # The run went on to the end, keyframe after keyframe, and still follows GPS.
    assert r.online.t[-1] > ms[-1].t - 0.2
    used = [f for f in r.fixes if f.t > r.online.t[0]]
    online, n = rmse_against(r.online, used)
    smoothed, _ = rmse_against(r.smoothed, used)
    assert n > 60
    assert online < 0.5 and smoothed < 0.5
    assert np.all(np.diff(r.smoothed.t) > 0)


def test_without_fault_no_recovery(kitti_start):
    config, frames, ms = kitti_start
    smoother = GraphSmoother(config, frames, "isam2")
    run(smoother, ms)
    assert smoother.summary()["recoveries"] == 0


class _FailingBackend:
    """A backend whose updates raise while ``retries[0]`` lasts, a count shared with the
    solvers it restarts: the update in hand's, then the recovery's tries in Retry's order."""

    def __init__(self, inner, retries: list[int]):
        self.inner, self.retries = inner, retries

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def update(self, *args, **kwargs):
        if self.retries[0] > 0:
            self.retries[0] -= 1
            raise RuntimeError("injected")
        return self.inner.update(*args, **kwargs)

    def restart(self):
        return _FailingBackend(self.inner.restart(), self.retries)


@pytest.mark.parametrize("backend", ["isam2", "fixed_lag"])
def test_last_retry_of_an_update_for_the_last_keyframe_keeps_the_alignment(tmp_path, backend):
    """Wheel odometry's pose fused as absolute, its frame 60 deg and (40, -25) m off ENU
    (an aligned source: graphloc.alignment), with fixes attached to the last keyframe
    (min_keyframe_gap 0.2 s at 5 Hz). The first such update after 10 s that holds the
    alignment there (Alignments.hold) fails, and so do the retries with every factor and
    with the motion's: the last retry (a prior from the prediction, none for an update
    without a keyframe) keeps the alignment's walk, so the offset stays the simulator's.
    (Left without a factor, the variable was taken unconstrained: 39 deg at the end.)"""
    from graphloc.config.models import STATE_FIELDS
    from graphloc.graph.records import Kind
    from graphloc.sim import simulate
    from graphloc.sim.scenarios import load_scenario

    sc = load_scenario("03_imu_dropout")
    sc = sc.model_copy(update={
        "imus": tuple(i.model_copy(update={"orientation": False, "dropouts": []})
                      for i in sc.imus),
        "initial": sc.initial.model_copy(update={"x": 40.0, "y": -25.0, "yaw_deg": 60.0})})
    sim = simulate(sc, tmp_path / "log", seed=4, duration=20.0)
    config = load_config(sim.config)
    pose = tuple(f in ("x", "y", "yaw", "vx", "vy", "vyaw") for f in STATE_FIELDS)
    config = config.model_copy(update={
        "sensors": tuple(s.model_copy(update={"fuse": pose}) if s.kind == "odometry" else s
                         for s in config.sensors),
        "graph": config.graph.model_copy(update={"min_keyframe_gap": 0.2})})
    stream = open_stream(sim.log, config)
    ms = list(stream)
    smoother = GraphSmoother(config, stream.frames, backend)
    solver, commit, failed = smoother.solver, smoother.solver.commit, []

    def failing_commit(update):
        if not failed and update.t > ms[0].t + 10.0 and update.keyframe is None and any(
                f.kind is Kind.ALIGNMENT for f in update.new_factors):
            failed.append(update.t)
            inner, solver.backend = solver.backend, _FailingBackend(solver.backend, [3])
            commit(update)
            solver.backend = solver.backend.inner  # (the rebuilt one, unwrapped)
            assert solver.backend is not inner
            return
        commit(update)

    solver.commit = failing_commit
    for m in ms:
        smoother.process(m)
    summary = smoother.summary()
    assert failed and summary["recoveries"] == 1
    assert sum("retry failed" in line for line in summary["recovery_log"]) == 2
    offset = next(iter(summary["alignment"].values()))
    print(f"\n{backend}: odometry frame's offset {offset['yaw_offset_deg']:.2f} +/- "
          f"{offset['yaw_offset_sigma_deg']:.2f} deg after the recovery (simulated 60)")
    assert abs(offset["yaw_offset_deg"] - 60.0) < 0.5
