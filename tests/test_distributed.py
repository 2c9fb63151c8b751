"""graphloc.distributed: many logs x parameter sets on a local Dask cluster; the override syntax.

The logs are simulated here (a few seconds of the basic-motion scenario each); one copy is
cut in half, as a log copied off a vehicle that lost power would be.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from graphloc.config import load_config
from graphloc.distributed import (
    apply_overrides,
    expand_grid,
    make_tasks,
    parse_grid_option,
    run_batch,
)
from graphloc.errors import ConfigError
from graphloc.sim import simulate
from graphloc.terminal import print_batch

SECONDS = 4.0


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    folder = tmp_path_factory.mktemp("fleet")
    out = [simulate("01_basic_motion", folder / f"drive{i}.mcap", seed=i,
                    duration=SECONDS).log for i in range(2)]
    # A copy of drive1 cut in half, with its configuration beside it.
    corrupt = folder / "drive2.mcap"
    data = out[1].read_bytes()
    corrupt.write_bytes(data[: len(data) // 2])
    (folder / "drive2.yaml").write_text((folder / "drive1.yaml").read_text())
    return [*out, corrupt]


def test_batch_on_a_two_worker_cluster(logs: list[Path], tmp_path: Path) -> None:
    finished = []
    result = run_batch(
        logs, None, ["ekf"], grid={"ekf.frequency": [20, 50]}, out_dir=tmp_path,
        workers=2, reference="/ground_truth",
        progress=lambda task, res: finished.append((task.log, task.params_id, res.ok)),
    )
    assert result.scheduler.startswith("tcp://127.0.0.1:")
    assert len(finished) == 6  # every task reported as it finished
    ok = [r for r in result.results if r.ok]
    assert {Path(r.task.log).name for r in ok} == {"drive0.mcap", "drive1.mcap"}
    assert len(ok) == 4
    # The corrupt log: one clear error per parameter set, naming the file.
    assert len(result.failures) == 2
    for failure in result.failures:
        assert "drive2.mcap" in failure.error
        assert "truncated or damaged" in failure.error
    # The override reached the worker: ekf_node publishes once per timer tick.
    for r in ok:
        (row,) = r.rows
        frequency = r.task.params["ekf.frequency"]
        assert row["states"] == pytest.approx(frequency * SECONDS, rel=0.05)
        # The run's timing, as graphloc.timing.Timing.to_row() names it.
        assert row["real_time_factor"] > 0 and row["latency_count"] == row["states"]
        assert 0 < row["latency_p50_ms"] <= row["latency_p99_ms"]
        # Against the simulator's ground truth, odometry-only dead reckoning over a few
        # metres stays within centimetres to decimetres.
        assert 0 < row["ate_rmse_m"] < 0.5
        # Consistency beside accuracy: the NEES and the fraction in its 95% bound; the
        # simulator's configuration is two_d_mode, so the x-y figures come without asking.
        assert row["nees_mean"] > 0 and 0 <= row["nees_in_95"] <= 1
        assert row["nees_xy_mean"] > 0
        assert 0 < row["ate_xy_rmse_m"] <= row["ate_rmse_m"]
        folder = tmp_path / Path(r.task.log).stem / r.task.params_id
        assert (folder / "ekf.online.tum").is_file()
        assert (folder / "ekf.summary.json").is_file()
        assert json.loads((folder / "params.json").read_text())["params"] == r.task.params
    # One table and one report for the whole batch.
    with open(result.files["csv"], newline="") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 6
    assert sorted(r["status"] for r in table) == ["error", "error", "ok", "ok", "ok", "ok"]
    assert {r["param:ekf.frequency"] for r in table} == {"20", "50"}
    report = Path(result.files["report"]).read_text()
    assert "## Failures" in report and "drive2.mcap" in report
    header = next(line for line in report.splitlines() if line.startswith("| log |"))
    assert "| nees_mean | nees_in_95 |" in header
    # The terminal table has the x-y ATE beside the 3-D one, each run's own.
    console = Console(record=True, width=200)
    print_batch(result, console)
    text = console.export_text()
    assert "ATE xy (m)" in text
    for r in ok:
        assert f"{r.rows[0]['ate_xy_rmse_m']:.3f}" in text


def test_override_syntax(logs: list[Path]) -> None:
    config = load_config(logs[0].with_suffix(".yaml"))
    changed = apply_overrides(config, {
        "ekf.frequency": 50,
        "sensors.chassis.speed_stddev": 0.2,  # sensors by name
        "graph.lag": 2.5,
    })
    assert changed.ekf.frequency == 50.0
    assert changed.sensor("chassis").speed_stddev == 0.2
    assert changed.graph.lag == 2.5
    assert config.ekf.frequency == 30.0  # the original is left as it was
    assert apply_overrides(config, {}) is config


@pytest.mark.parametrize(("key", "value", "named"), [
    ("ekf.frequncy", 30, "ekf.frequncy"),  # a typo
    ("sensors.gps.covariance", [1, 1, 4], "sensors.gps.covariance"),  # no sensor 'gps'
    ("ekf.frequency", -1.0, "ekf.frequency"),  # the configuration's own validation
    ("sensors.chassis.covariance", [1.0, 2.0], "sensors.chassis.covariance"),  # wrong size
])
def test_bad_override_names_the_key(logs: list[Path], key: str, value: object,
                                    named: str) -> None:
    config = load_config(logs[0].with_suffix(".yaml"))
    with pytest.raises(ConfigError) as info:
        apply_overrides(config, {key: value})
    assert info.value.key == named
    assert named in str(info.value)


def test_bad_grid_key_fails_before_any_work(logs: list[Path], tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        make_tasks(logs[:1], None, ["ekf"], {"ekf.nope": [1, 2]}, tmp_path)
    assert info.value.key == "ekf.nope"
    assert not any(tmp_path.iterdir())


def test_grid_option_and_expansion() -> None:
    assert parse_grid_option("ekf.frequency=30,50") == ("ekf.frequency", [30, 50])
    # Commas inside brackets belong to the value.
    assert parse_grid_option("sensors.gnss.covariance=[1,1,4],[4, 4, 16]") == (
        "sensors.gnss.covariance", [[1, 1, 4], [4, 4, 16]])
    for bad in ("ekf.frequency", "=1,2", "ekf.frequency=1,,2", "a=[1,2"):
        with pytest.raises(ConfigError):
            parse_grid_option(bad)
    grid = expand_grid({"a": [1, 2], "b": ["x", "y", "z"]})
    assert len(grid) == 6
    assert grid[0] == {"a": 1, "b": "x"} and grid[-1] == {"a": 2, "b": "z"}
    assert expand_grid(None) == [{}]


def test_batch_on_an_existing_scheduler(logs: list[Path], tmp_path: Path) -> None:
    """scheduler="tcp://HOST:PORT" sends the same work to a cluster someone else started."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        result = run_batch(logs[:1], None, ["ekf"], out_dir=tmp_path, scheduler=address)
        assert result.scheduler == address
        assert [r.ok for r in result.results] == [True]
        assert (tmp_path / "drive0" / "default" / "ekf.online.tum").is_file()
        assert len(cluster.scheduler.workers) == 1  # the cluster outlives the batch


def test_unreachable_scheduler_is_a_config_error(logs: list[Path], tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        run_batch(logs[:1], None, ["ekf"], out_dir=tmp_path, scheduler="localhost:1")
    assert info.value.key == "--scheduler"


def test_an_override_leaves_what_was_not_set_unset(husky_config, husky_stream) -> None:
    """husky.yaml's IMU sets no imu_noise, so the smoother reads it from the messages. An
    override of something else must not set it to the defaults on the way round (it did:
    every grid run and the gate sweep had the default noise, the gate's isam2 rejecting
    169 fixes of 989 at the chi-square 95 % point instead of 62)."""
    from graphloc.graph import GraphSmoother

    stream, measurements = husky_stream
    start = measurements[0].t

    def noise(config) -> dict:
        smoother = GraphSmoother(config, stream.frames)
        for m in measurements:
            smoother.process(m)
            if smoother.kf is not None:  # started: the preintegration's noise is chosen
                break
        assert m.t - start < 30.0
        return smoother.summary()["imu_noise"]

    changed = apply_overrides(husky_config, {"graph.lag": 2.5})
    assert changed.graph.lag == 2.5
    assert changed.sensor("imu0") == husky_config.sensor("imu0")
    read = noise(husky_config)
    assert read is not None  # read from the messages: none is configured
    assert noise(changed) == read
    # An override inside a section the file leaves at its defaults makes the section.
    deep = apply_overrides(husky_config, {"sensors.imu0.imu_noise.accel_noise_density": 0.1})
    assert deep.sensor("imu0").imu_noise.accel_noise_density == 0.1
    assert noise(deep) is None  # configured now: nothing is read from the messages


def test_batch_says_which_log_had_its_input_repaired(tmp_path: Path, odometry_log) -> None:
    # One log whose odometry driver reports no covariance (zeros, floored at 1e-9 by the
    # stream), one whose driver reports it, and one cut off halfway (its index lost): the
    # first and the last are named, in the table's 'input' column, the report and on the
    # terminal, the second nowhere.
    logs = [tmp_path / "silent.mcap", tmp_path / "honest.mcap", tmp_path / "cut.mcap"]
    config = odometry_log(logs[0], 30)
    odometry_log(logs[1], 30, np.eye(6) * 0.01)
    odometry_log(logs[2], 3000, np.eye(6) * 0.01)
    data = logs[2].read_bytes()
    logs[2].write_bytes(data[: len(data) // 2])
    result = run_batch(logs, config, ["ekf"], out_dir=tmp_path / "out", workers=0)
    assert not result.failures
    by_log = {Path(r["log"]).name: r.get("input") for r in result.rows}
    cut = by_log["cut.mcap"]
    read = int(cut.split("record by record, ")[1].split()[0])
    assert cut == (f"the log's index is lost (a truncated recording?): read record by "
                   f"record, {read} messages up to where its data breaks off")
    assert 0.3 * 3000 < read < 0.6 * 3000
    assert by_log["silent.mcap"] == ("odom0: of 30 messages, 30 covariance_floored: variances "
                                    "below 1e-9 raised to it, as robot_localization does (a "
                                    "driver that reports none, e.g. a NavSatFix of covariance "
                                    "type 0): set the sensor's covariance")
    assert by_log["honest.mcap"] is None
    report = Path(result.files["report"]).read_text()
    assert "## Input dropped or repaired\n\n- silent.mcap (default): odom0: of 30" in report
    assert "honest.mcap (" not in report
    assert f"- cut.mcap (default): {cut}" in report
    console = Console(record=True, width=400)
    print_batch(result, console)
    shown = console.export_text()
    assert "warning: silent.mcap (default): odom0: of 30 messages" in shown
    assert "warning: cut.mcap (default): the log's index is lost" in shown
