"""The command line as a user meets it: outputs that other tools read, and bad input that
gets one clear line and exit code 2, never a traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from typer.testing import CliRunner

from graphloc.cli import app
from graphloc.config import load_config
from graphloc.trajectory import read_csv, read_tum

runner = CliRunner()
HUSKY_YAML = Path(__file__).resolve().parents[1] / "config" / "husky.yaml"
KITTI_YAML = HUSKY_YAML.with_name("kitti.yaml")


def _graphloc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "graphloc.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_inspect_reports_the_husky_topics(husky_bag):
    result = runner.invoke(app, ["inspect", str(husky_bag), "--json"])
    assert result.exit_code == 0, result.output
    info = json.loads(result.output)
    assert set(info["topics"]) == {"/imu/data", "/husky_velocity_controller/odom", "/fix"}
    assert info["topics"]["/imu/data"]["count"] == 11865


def test_run_writes_files_other_tools_read(tmp_path):
    out = tmp_path / "out"
    result = runner.invoke(
        app, ["run", "kitti", "--estimator", "ekf", "-o", str(out), "--drop", "gps:100-130"]
    )
    assert result.exit_code == 0, result.output
    tum = read_tum(out / "ekf.online.tum")
    csv = read_csv(out / "ekf.online.csv")
    assert len(tum) > 1000 and len(tum) == len(csv)
    np.testing.assert_allclose(tum.position, csv.position, atol=1e-5)
    # The odometry bag holds the same states, on /odometry/filtered, as nav_msgs/Odometry.
    with AnyReader([out / "ekf.mcap"]) as reader:
        (conn,) = reader.connections
        assert (conn.topic, conn.msgtype) == ("/odometry/filtered", "nav_msgs/msg/Odometry")
        last = None
        for c, _, raw in reader.messages():
            last = reader.deserialize(raw, c.msgtype)
        assert conn.msgcount == len(tum)
    p = last.pose.pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], tum.position[-1], atol=1e-5)
    summary = json.loads((out / "ekf.summary.json").read_text())
    # 30 s of 1 Hz fixes withheld, counted as such in the run summary.
    assert summary["stream"]["gps"]["dropped"]["withheld"] == 30
    assert summary["online_states"] == len(tum)
    # The IMU file's interpolated rows: counted in the summary and warned about, in one line
    # per damage (the console wraps it).
    assert summary["stream"]["imu"]["dropped"]["interpolated"] == 1257
    assert "warning: KittiEquivBiasedImu.txt: 1257 samples in 8 stretches" in result.output


def test_run_against_gnss_fixes_measures_the_plane_without_asking(tmp_path):
    # A receiver's height is its worst axis, so against fixes the x-y figures come too.
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", "kitti", "-e", "ekf", "-o", str(out), "--no-bags",
                                 "--drop", "gps:100-130", "--reference", "withheld"])
    assert result.exit_code == 0, result.output
    m = json.loads((out / "metrics.json").read_text())["trajectories"]["ekf"]["metrics"]
    assert m["horizontal"] and "ATE xy" in result.output
    # By hand: the online estimate, interpolated at the 30 withheld fixes, against them in x-y.
    est, ref = read_tum(out / "ekf.online.tum"), read_tum(out / "reference.tum")
    assert len(ref) == 30
    xy = np.stack([np.interp(ref.t, est.t, est.position[:, k]) for k in range(2)], axis=1)
    rmse = np.sqrt(np.mean(np.sum((xy - ref.position[:, :2]) ** 2, axis=1)))
    assert m["ate_xy"]["rmse"] == pytest.approx(rmse, rel=1e-3)
    assert m["ate_xy"]["rmse"] < m["ate"]["rmse"]


def test_missing_log_is_one_line_and_exit_2(tmp_path, husky_rl_yaml):
    proc = _graphloc("run", str(tmp_path / "nope.bag"), "--config", str(husky_rl_yaml))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr + proc.stdout
    assert "nope.bag" in proc.stderr


def test_config_typo_names_the_file_and_key(tmp_path, husky_bag):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "sensors:\n  - name: imu\n    kind: imu\n    topik: /imu/data\n", encoding="utf-8"
    )
    result = runner.invoke(app, ["run", str(husky_bag), "--config", str(bad)])
    assert result.exit_code == 2
    assert "bad.yaml" in result.output and "topik" in result.output


def test_unknown_estimator_and_bad_drop_are_usage_errors(husky_bag, husky_rl_yaml):
    result = runner.invoke(app, ["run", str(husky_bag), "-c", str(husky_rl_yaml), "-e", "kalman"])
    assert result.exit_code == 2 and "--estimator" in result.output
    result = runner.invoke(
        app, ["run", str(husky_bag), "-c", str(husky_rl_yaml), "--drop", "imu0:50"]
    )
    assert result.exit_code == 2 and "--drop" in result.output


@pytest.mark.parametrize("args,key", [
    (["animate", ".", "--speed", "nan"], "--speed"),
    (["simulate", "01_basic_motion", "--duration", "-5"], "--duration"),
    (["compare", "kitti", "--estimators", ","], "--estimators"),
    (["batch", "kitti", "--workers", "-1"], "--workers"),
    (["batch", "kitti", "-c", str(KITTI_YAML), "--workers", "0", "--reference", "{nope}/x.tum"],
     "--reference"),
])
def test_an_option_that_means_nothing_is_one_line_and_exit_2(tmp_path, args, key):
    # Each had been a traceback, a hang (--workers -1) or an empty run.
    out = [] if args[0] == "animate" else ["-o", str(tmp_path / "out")]
    result = runner.invoke(app, [*args, *out])
    assert result.exit_code == 2, result.output
    assert result.output.startswith(f"error: {key}: ") and len(result.output.splitlines()) == 1


def test_an_output_folder_that_is_a_file_and_a_scenario_written_over(tmp_path):
    (tmp_path / "afile").write_text("mine")
    result = runner.invoke(app, ["run", "kitti", "-e", "ekf", "-o", str(tmp_path / "afile")])
    assert result.exit_code == 2 and result.output == (
        f"error: {tmp_path / 'afile'}: exists and is not a folder\n")
    # The log's configuration goes beside it as <log>.yaml: over the user's scenario file.
    scenario = tmp_path / "mine.yaml"
    scenario.write_text((Path(__file__).resolve().parents[1] / "config" / "scenarios"
                         / "01_basic_motion.yaml").read_text())
    before = scenario.read_text()
    result = runner.invoke(app, ["simulate", str(scenario), "-o", str(tmp_path / "mine.mcap"),
                                 "--overwrite", "--duration", "2"])
    assert result.exit_code == 2 and "would write over the scenario" in result.output
    assert scenario.read_text() == before


def test_ros2_options_on_a_ros1_node_and_a_log_as_its_configuration(husky_bag):
    # A ROS 1 node had run on without them (the user's parameters unread), before any ROS
    # import: no ROS needed here.
    result = runner.invoke(app, ["node", "-c", str(HUSKY_YAML), "--params-file", "p.yaml",
                                 "--ros-args", "-p", "frequency:=50"])
    assert result.exit_code == 2
    assert result.output == "error: --params-file: ROS 2 only; add --ros2 (also --ros-args)\n"
    result = runner.invoke(app, ["run", str(husky_bag), "-c", str(husky_bag)])
    assert result.exit_code == 2 and result.output.startswith(
        f"error: {husky_bag}: not a YAML text file (a log?")


def test_an_unexpected_error_is_one_line_and_exit_1(monkeypatch, tmp_path):
    # A bug of ours (here: a run that raises ValueError) is named in one line, not a
    # traceback; GRAPHLOC_TRACEBACK=1 lets it through for the one who debugs it.
    import graphloc.cli as cli

    def broken(*args, **kwargs):
        raise ValueError("something inside")

    monkeypatch.setattr(cli, "_experiment", broken)
    result = runner.invoke(app, ["run", "kitti", "-o", str(tmp_path)])
    assert result.exit_code == 1 and result.output.startswith(
        "error: graphloc failed unexpectedly (ValueError: something inside): a bug")
    assert len(result.output.splitlines()) == 1
    monkeypatch.setenv("GRAPHLOC_TRACEBACK", "1")
    result = runner.invoke(app, ["run", "kitti", "-o", str(tmp_path)])
    assert isinstance(result.exception, ValueError)


def test_version_is_the_installed_distributions():
    from importlib.metadata import version

    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.output.strip() == f"graphloc {version('graphloc')}"


def _simulated(tmp_path, duration: str = "20"):
    """A short simulated log (chassis, /ground_truth), its configuration beside it."""
    log = tmp_path / "basic.mcap"
    result = runner.invoke(app, ["simulate", "01_basic_motion", "--duration", duration,
                                 "-o", str(log)])
    assert result.exit_code == 0, result.output
    return log, tmp_path / "basic.yaml"


def test_compare_without_reference_takes_the_ground_truth_and_leaves_out_the_bags(tmp_path):
    log, config = _simulated(tmp_path)
    out = tmp_path / "cmp"
    result = runner.invoke(app, ["compare", str(log), "-c", str(config), "--estimators", "ekf",
                                 "-o", str(out), "--animate", "--speed", "20"])
    assert result.exit_code == 0, result.output
    assert "reference: the log's ground-truth topic /ground_truth" in result.output
    # Measured against it: the table has numbers, not dashes, equal to metrics.json's.
    metrics = json.loads((out / "metrics.json").read_text())
    rmse = metrics["trajectories"]["ekf"]["metrics"]["ate"]["rmse"]
    assert 0 < rmse < 5 and f"{rmse:.3f}" in result.output
    # The reference written beside the report is the simulator's own truth file.
    truth, ref = read_tum(tmp_path / "basic.truth.tum"), read_tum(out / "reference.tum")
    assert len(ref) == len(truth)
    np.testing.assert_allclose(ref.position, truth.position, atol=1e-5)
    # No heavy outputs unless asked; the TUM, the summary and the replay's data are there.
    assert not list(out.glob("*.mcap")) and not list(out.glob("*.online.csv"))
    assert (out / "ekf.online.tum").is_file() and (out / "replay.npz").is_file()
    # --animate, no dropouts: the whole run at 20x and 25 fps, a frame every 0.8 s of log.
    t = read_tum(out / "ekf.online.tum").t
    frames = int(np.floor((t[-1] - t[0]) / 0.8)) + 1
    assert f"replay: {out / 'replay.mp4'} ({frames} frames" in " ".join(result.output.split())
    assert (out / "replay.mp4").stat().st_size > 0 and (out / "replay.gif").is_file()
    # --bags writes them, as `run` does by default.
    result = runner.invoke(app, ["compare", str(log), "-c", str(config), "--estimators", "ekf",
                                 "-o", str(out), "--bags"])
    assert result.exit_code == 0, result.output
    assert read_csv(out / "ekf.online.csv").position.shape == read_tum(
        out / "ekf.online.tum").position.shape
    with AnyReader([out / "ekf.mcap"]) as reader:
        assert reader.connections[0].msgcount == len(read_tum(out / "ekf.online.tum"))


def test_default_reference_order_withheld_then_every_fix(husky_bag):
    from graphloc.evaluation.reference import default_reference
    from graphloc.measurements import FixStatus, Gnss

    def fix(t):
        return Gnss(t, "gps", "gps", np.nan, np.nan, np.nan, np.eye(3), FixStatus.FIX,
                    np.array([t, 0.0, 0.0]))

    no_fix = Gnss(9.0, "gps", "gps", np.nan, np.nan, np.nan, np.eye(3), FixStatus.NO_FIX,
                  np.zeros(3))
    fused, withheld = [fix(1.0), fix(2.0), no_fix], [fix(5.0), fix(6.0), fix(7.0)]
    # The husky bag has no ground-truth topic (only /imu/data, /odom, /fix).
    spec, why = default_reference(husky_bag, withheld, fused)
    assert spec == "withheld" and "3 GNSS fixes the drops withheld" in why
    spec, why = default_reference("kitti", [], fused)
    assert spec == "gnss" and "every GNSS fix, 2" in why  # the NO_FIX one is not counted


def test_compare_with_nothing_to_measure_against_is_one_line_and_exit_2(
        tmp_path, husky_bag, husky_rl_yaml):
    # robot_localization's own file fuses the IMU and the wheel odometry only: no GNSS, and
    # the bag has no ground truth.
    proc = _graphloc("compare", str(husky_bag), "-c", str(husky_rl_yaml), "--estimators", "ekf",
                     "-o", str(tmp_path / "cmp"))
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert proc.stderr.startswith("error: --reference: nothing to measure against")
    assert not (tmp_path / "cmp").exists()  # said before any estimator ran


@pytest.mark.parametrize(("command", "reference", "drop", "said"), [
    ("run", "withheld:imu0", "gps:10-20",
     "'withheld:imu0': 'imu0' is not a GNSS receiver of the configuration (its receivers: "
     "gps)"),
    ("compare", "gnss:fix", None, "'gnss:fix': 'fix' is not a GNSS receiver"),
    ("run", "withheld", None, "'withheld': no drop withholds gps's fixes; add --drop gps:"),
    ("compare", "withheld", "odom0:10-20", "'withheld': no drop withholds gps's fixes"),
])
def test_a_gnss_reference_that_can_hold_no_fix_fails_before_the_run(
        tmp_path, husky_bag, command, reference, drop, said):
    # husky.yaml's one receiver is 'gps': a reference naming another sensor, or withheld
    # fixes with none withheld, is one line before any estimator reads the bag (it had run
    # the whole log, written its files, then said there was no fix to measure against).
    out = tmp_path / "out"
    proc = _graphloc(command, str(husky_bag), "-c", str(HUSKY_YAML),
                     "--reference", reference, *(["--drop", drop] if drop else []),
                     "-o", str(out))
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert proc.stderr.startswith(f"error: --reference: {said}"), proc.stderr
    assert not out.exists()


@pytest.mark.parametrize(("reference", "said"), [
    ("empty.tum", "empty.tum: --reference: reference trajectory file holds no pose"),
    ("/ground_truth", "--reference: no topic /ground_truth: the KITTI drive is files, not a bag"),
])
def test_a_reference_that_holds_nothing_fails_before_the_run(tmp_path, reference, said):
    # An empty TUM file had given a table of '-' without a word; a topic of the KITTI drive
    # had said "kitti: log not found".
    (tmp_path / "empty.tum").write_text("# timestamp tx ty tz qx qy qz qw\n")
    spec = str(tmp_path / reference) if reference.endswith(".tum") else reference
    out = tmp_path / "out"
    proc = _graphloc("run", "kitti", "--reference", spec, "-o", str(out))
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert said in proc.stderr.replace("\n", ""), proc.stderr
    assert not out.exists()


def test_run_warns_of_what_the_stream_repaired(tmp_path, odometry_log):
    # Wheel odometry whose driver reports no covariance (all zeros): the stream floors the
    # fused variances at 1e-9, as robot_localization does, and the terminal says so.
    log = tmp_path / "odom.mcap"
    config = odometry_log(log, 50)
    result = runner.invoke(app, ["run", str(log), "-c", str(config), "-o",
                                 str(tmp_path / "run"), "--no-bags"])
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "run" / "ekf.summary.json").read_text())
    assert summary["stream"]["odom0"]["issues"] == {"covariance_floored": 50}
    line = " ".join(result.output.split())  # (rich wraps at the terminal's width)
    assert ("warning: odom0: of 50 messages, 50 covariance_floored: variances below 1e-9 "
            "raised to it, as robot_localization does") in line


def test_run_no_bags_writes_the_tum_and_summary_only(tmp_path):
    log, config = _simulated(tmp_path, "10")
    out = tmp_path / "run"
    result = runner.invoke(app, ["run", str(log), "-c", str(config), "-o", str(out),
                                 "--no-bags"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == [
        "config.used.yaml", "ekf.online.tum", "ekf.summary.json"]
    # The configuration saved beside the outputs is the one used: it loads back to it.
    used = load_config(out / "config.used.yaml").model_dump(exclude={"source"})
    assert used == load_config(config).model_dump(exclude={"source"})
    summary = json.loads((out / "ekf.summary.json").read_text())
    tum = read_tum(out / "ekf.online.tum")
    assert summary["online_states"] == len(tum) > 100
    np.testing.assert_allclose(summary["final_position"], tum.position[-1], atol=1e-5)
    # The timing record (graphloc.timing.Timing.to_dict()): one latency per state returned.
    timing = summary["timing"]
    assert set(timing) == {"real_time_factor", "wall_time_s", "log_duration_s", "finish_s",
                           "latency"}
    assert timing["real_time_factor"] > 0 and timing["latency"]["count"] == len(tum)
    assert timing["log_duration_s"] == summary["log_duration_s"]
    assert "real-time factor" in result.output


def test_animate_on_a_folder_without_a_comparison_is_one_line_and_exit_2(tmp_path):
    proc = _graphloc("animate", str(tmp_path))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr + proc.stdout
    assert "replay.npz" in proc.stderr and len(proc.stderr.strip().splitlines()) <= 2


def test_progress_bar_on_a_terminal_and_none_in_a_pipe(tmp_path):
    import os
    import pty

    args = [sys.executable, "-m", "graphloc.cli", "simulate", "01_basic_motion",
            "--duration", "5", "--overwrite"]
    # Without the variables that tell rich to draw as on a terminal whatever the output is.
    env = {k: v for k, v in os.environ.items()
           if k not in ("FORCE_COLOR", "TTY_COMPATIBLE", "TTY_INTERACTIVE")}
    piped = subprocess.run([*args, "-o", str(tmp_path / "a.mcap")], capture_output=True,
                           text=True, timeout=120, env=env)
    assert piped.returncode == 0, piped.stderr
    assert "simulate 01_basic_motion" not in piped.stderr + piped.stdout
    assert "━" not in piped.stderr + piped.stdout and "%" not in piped.stderr
    # The same with stderr on a pseudo-terminal: the bar is drawn there, to 100 %.
    leader, follower = pty.openpty()
    proc = subprocess.Popen([*args, "-o", str(tmp_path / "b.mcap")], stdout=subprocess.PIPE,
                            stderr=follower, env={**env, "COLUMNS": "120"})
    os.close(follower)
    seen = b""
    while True:
        try:
            chunk = os.read(leader, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        seen += chunk
    proc.wait(timeout=120)
    os.close(leader)
    assert proc.returncode == 0
    text = seen.decode("utf-8", "replace")
    assert "simulate 01_basic_motion" in text and "100.0%" in text


def test_run_against_a_reference_in_3d_and_on_request_in_the_plane(tmp_path):
    log, config = _simulated(tmp_path, "10")
    text = config.read_text()
    assert "two_d_mode: true" in text
    flat3d = tmp_path / "three_d.yaml"
    flat3d.write_text(text.replace("two_d_mode: true", "two_d_mode: false"))
    for cfg, flag, horizontal in ((flat3d, [], False), (flat3d, ["--horizontal"], True),
                                  (config, [], True)):  # two_d_mode: x-y without asking
        out = tmp_path / f"run-{cfg.stem}-{bool(flag)}"
        result = runner.invoke(app, ["run", str(log), "-c", str(cfg), "-o", str(out),
                                     "--no-bags", "--reference", "/ground_truth", *flag])
        assert result.exit_code == 0, result.output
        m = json.loads((out / "metrics.json").read_text())["trajectories"]["ekf"]["metrics"]
        assert m["horizontal"] is horizontal
        assert ("ATE xy" in result.output) is horizontal
        assert ("In the horizontal plane" in (out / "report.md").read_text()) is horizontal
        assert 0 < m["ate"]["rmse"] < 5 and f"{m['ate']['rmse']:.3f}" in result.output
        if horizontal:  # the horizontal part of an error is no larger than the error
            assert 0 < m["ate_xy"]["rmse"] <= m["ate"]["rmse"]
        assert (out / "consistency_ekf.png").is_file()


def test_tune_hints_print_beside_the_warnings():
    from rich.console import Console

    from graphloc.diagnostics import NisStats
    from graphloc.terminal import print_estimator_notes

    console = Console(record=True, width=200)
    summary = {"estimator_summary": {
        "sensors": {"gps": {"innovations": NisStats(2, 50, 50 * 0.5).to_dict()}},
        "warnings": ["gps: innovations average NIS 0.50 against 2 expected: ..."]}}
    print_estimator_notes("isam2", summary, console)
    lines = console.export_text().splitlines()
    assert lines == [
        "warning: isam2: gps: innovations average NIS 0.50 against 2 expected: ...",
        "tune: isam2: gps: NIS mean 0.5 vs 2 expected — its covariance looks ~4.0x too large "
        "(multiply it by ~0.25)"]
