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
