"""The command line as a user meets it: outputs that other tools read, and bad input that
gets one clear line and exit code 2, never a traceback."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from rosbags.highlevel import AnyReader
from typer.testing import CliRunner

from graphloc.cli import app
from graphloc.trajectory import read_csv, read_tum

runner = CliRunner()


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
    result = runner.invoke(app, ["run", str(husky_bag), "-c", str(husky_rl_yaml), "-e", "ukf"])
    assert result.exit_code == 2 and "--estimator" in result.output
    result = runner.invoke(
        app, ["run", str(husky_bag), "-c", str(husky_rl_yaml), "--drop", "imu0:50"]
    )
    assert result.exit_code == 2 and "--drop" in result.output
