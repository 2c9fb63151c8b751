"""graphloc.timing, the one timing record, against hand-computed figures; and a run's
summary.json, report and terminal tables reading it (a real-time factor of None included)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rich.console import Console

from graphloc.measurements import FixStatus, Gnss
from graphloc.pipeline import RunResult, run_estimator
from graphloc.terminal import print_run
from graphloc.timing import Latency, Timing
from graphloc.trajectory import State, Trajectory

KEYS = {"real_time_factor", "wall_time_s", "log_duration_s", "finish_s", "latency"}


def test_latency_percentiles_by_hand():
    # numpy's linear percentile over 1, 2, 3, 4 ms: p50 at index 1.5 -> 2.5 ms; p99 at
    # index 0.99 * 3 = 2.97 -> 3 + 0.97 * (4 - 3) = 3.97 ms.
    lat = Latency.of([4e-3, 1e-3, 3e-3, 2e-3])
    assert lat.count == 4
    assert lat.p50_ms == pytest.approx(2.5)
    assert lat.p99_ms == pytest.approx(3.97)
    assert Latency.of([7e-3]).to_dict() == {"count": 1, "p50_ms": pytest.approx(7.0),
                                           "p99_ms": pytest.approx(7.0)}
    assert Latency.of([]).to_dict() == {"count": 0, "p50_ms": None, "p99_ms": None}


def test_real_time_factor_and_none_without_wall_time():
    t = Timing.of([1e-3, 3e-3], wall_time=2.0, log_duration=50.0, finish=0.5)
    assert t.real_time_factor == pytest.approx(25.0)  # 50 s of log in 2 s
    d = t.to_dict()
    assert set(d) == KEYS
    assert (d["wall_time_s"], d["log_duration_s"], d["finish_s"]) == (2.0, 50.0, 0.5)
    assert d["latency"] == {"count": 2, "p50_ms": pytest.approx(2.0),
                            "p99_ms": pytest.approx(2.98)}  # 1 + 0.99 * (3 - 1)
    none = Timing.of([], wall_time=0.0, log_duration=0.0)
    assert none.real_time_factor is None  # never inf: JSON has none
    assert json.loads(json.dumps(none.to_dict(), allow_nan=False))["real_time_factor"] is None
    assert Timing.of([], 0.0, 10.0).real_time_factor is None


def test_to_row_is_to_dict_flat():
    row = Timing.of([1e-3, 3e-3], 2.0, 50.0).to_row()
    assert row == {"real_time_factor": pytest.approx(25.0), "wall_time_s": 2.0,
                   "log_duration_s": 50.0, "finish_s": 0.0, "latency_count": 2,
                   "latency_p50_ms": pytest.approx(2.0), "latency_p99_ms": pytest.approx(2.98)}


class Every2nd:
    """A stand-in estimator: a state for every second fix."""

    name = "ekf"

    def __init__(self) -> None:
        self.n = 0

    def process(self, m):
        self.n += 1
        if self.n % 2:
            return None
        return State(m.t, m.position, np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3),
                     np.zeros(3))

    def finish(self):
        return Trajectory.from_states([])

    def summary(self):
        return {}


def test_the_pipeline_writes_the_record_it_returns(tmp_path):
    fixes = [Gnss(float(t), "gps", "gps_link", np.nan, np.nan, np.nan, np.eye(3),
                  FixStatus.FIX, np.array([t, 0.0, 0.0])) for t in range(11)]
    r = run_estimator(fixes, Every2nd(), tmp_path, bags=False)
    summary = json.loads((tmp_path / "ekf.summary.json").read_text())
    assert summary["timing"] == json.loads(json.dumps(r.timing.to_dict()))
    assert set(summary["timing"]) == KEYS
    assert r.timing.log_duration_s == summary["log_duration_s"] == 10.0
    assert r.timing.latency.count == summary["online_states"] == 5  # one per state returned
    assert r.timing.wall_time_s >= r.timing.finish_s >= 0
    assert r.real_time_factor == r.timing.real_time_factor


def test_terminal_shows_a_missing_real_time_factor_as_a_dash():
    run = RunResult("ekf", Trajectory.from_states([]), None,
                    {"online_states": 0, "smoothed_states": None, "final_position": None},
                    Timing.of([], 0.0, 0.0))
    assert run.real_time_factor is None
    console = Console(record=True, width=100)
    print_run(run, console)
    text = console.export_text()
    assert "real-time factor" in text and "-" in text.split("real-time factor")[1]
    assert "p50 / p99" not in text  # no state, no latency


def test_a_batch_row_without_a_real_time_factor_prints_and_reports():
    from types import SimpleNamespace

    from graphloc.distributed.results import BatchResult, report_markdown
    from graphloc.distributed.tasks import Task, TaskResult, _run_columns
    from graphloc.terminal import print_batch

    run = RunResult("ekf", Trajectory.from_states([]), None, {}, Timing.of([], 0.0, 0.0))
    row = {"log": "a.mcap", "params_id": "default", "estimator": "ekf",
           **_run_columns(run, "online")}
    assert row["real_time_factor"] is None and row["latency_p99_ms"] is None
    task = Task("a.mcap", "a.yaml", "ekf", "default", {}, "out")
    batch = BatchResult([TaskResult(task, [row])], out_dir=SimpleNamespace())  # type: ignore[arg-type]
    console = Console(record=True, width=160)
    print_batch(batch, console)
    assert "a.mcap" in console.export_text()
    assert "| a.mcap |" in report_markdown(batch)
