"""robot_localization's bag test over ROS 2 / DDS, with graphloc's node where ekf_node runs.

tests/ros2/scenario.py (in a fresh network + PID namespace when the machine allows it, and
Cyclone DDS bound to loopback without multicast either way) plays husky_bag1.bag at 8x with
/clock and the static transform on /tf_static, through the test's own player (Cyclone DDS
and rosbags, no graphloc code), to graphloc's EKF node (configured by robot_localization's
parameter file as it is) and a smoother node. The EKF's last /odometry/filtered must lie
within robot_localization's tolerance of robot_localization's answer (both from
husky_bag1_expected.yaml); the smoother's distance is printed. The binding's own command-line
tool reads the node's output; bad input gets one diagnostic each and the node lives on.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

HERE = Path(__file__).resolve().parent
RATE = 8.0  # x real time: 395 s of bag in ~50 s
SMOOTHER = "fixed_lag"  # iSAM2 is too slow for 8x on one core (as in tests/ros)
NODE = "/test_ekf_localization_node_bag1_ekf"


def _namespace_prefix() -> list[str]:
    """``unshare`` into fresh network + PID namespaces when this machine allows it."""
    exe = shutil.which("unshare")
    if exe is None:
        return []
    for extra in ([], ["--map-root-user"]):
        cmd = [exe, "--net", "--pid", "--fork", "--kill-child", *extra]
        if subprocess.run([*cmd, "true"], capture_output=True).returncode == 0:
            return cmd
    return []


@pytest.fixture(scope="module")
def scenario(tmp_path_factory, husky_bag, husky_rl_yaml, husky_expected_yaml) -> dict:
    out = tmp_path_factory.mktemp("ros2_husky")
    prefix = _namespace_prefix()
    cmd = [*prefix, sys.executable, str(HERE / "scenario.py"), str(out), "--bag",
           str(husky_bag), "--params", str(husky_rl_yaml), "--transforms",
           str(husky_expected_yaml), "--rate", str(RATE), "--smoother", SMOOTHER]
    cmd += ["--netns"] if prefix else []
    print(f"\nscenario: {' '.join(cmd)}")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        output, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    result_file = out / "result.json"
    logs = {p.name: p.read_text()[-3000:] for p in out.glob("*.log")}
    assert proc.returncode == 0 and result_file.exists(), (
        f"scenario failed ({proc.returncode}):\n{output}\n" + json.dumps(logs, indent=1))
    result = json.loads(result_file.read_text())
    result["logs"] = {p.name: p.read_text() for p in out.glob("*.log")}
    result["cli"] = {p.stem: p.read_text() for p in out.glob("*.txt")}
    return result


@pytest.fixture(scope="module")
def expected(husky_expected_yaml) -> dict:
    return yaml.safe_load(husky_expected_yaml.read_text())


@pytest.fixture(scope="module")
def bag_counts(husky_bag) -> tuple[dict[str, int], float]:
    with AnyReader([husky_bag]) as reader:  # the bag's own index
        return {t: i.msgcount for t, i in reader.topics.items()}, reader.end_time * 1e-9


def _distance(position: list[float], expected: dict) -> float:
    return float(np.linalg.norm(np.array(position) - expected["ekf"]["final_position"]))


def test_ekf_node_reaches_robot_localizations_answer(scenario, expected, bag_counts):
    assert scenario["play_rc"] == 0, scenario["logs"].get("play.log")
    last = scenario["recorder"]["/odometry/filtered"]["last"]
    assert last is not None, scenario["logs"].get("ekf.log")
    assert (last["frame_id"], last["child_frame_id"]) == ("odom", "base_link")
    _, end_time = bag_counts
    assert last["t"] > end_time - 1.0  # it ran to the end of the bag
    summary = scenario["ekf"]
    assert summary["sim_time"] and abs(summary["ros_time"] - end_time) < 5.0  # on /clock
    d = _distance(last["position"], expected)
    lat = summary["latency"]
    print(f"\nekf node (ROS 2 / DDS): final {np.round(last['position'], 4).tolist()}, distance "
          f"{d:.4f} m (tolerance {expected['ekf']['tolerance']} m), latency p50 "
          f"{lat['p50_ms']:.2f} ms p99 {lat['p99_ms']:.2f} ms at {scenario['rate']:g}x, play "
          f"{scenario['play_s']:.1f} s, scenario {scenario['wall_s']:.1f} s "
          f"(netns {scenario['netns']})")
    assert d < expected["ekf"]["tolerance"]


def test_ekf_node_outputs(scenario, husky_rl_yaml, bag_counts):
    """/tf carries the pose of odometry/filtered; every message of the bag arrived and was
    fused (nothing dropped); /diagnostics names each sensor; the latency was measured."""
    from graphloc.config import load_config

    rec, summary = scenario["recorder"], scenario["ekf"]
    np.testing.assert_allclose(rec["tf_odom_base_link"],
                               rec["/odometry/filtered"]["last"]["position"], atol=1e-6)
    per_topic, _ = bag_counts
    config = load_config(husky_rl_yaml)
    unfused = 0
    for s in config.sensors:
        counts = summary["sensors"][s.name]
        assert counts["read"] == per_topic[s.topic], (s.name, counts)
        assert counts["dropped"] == {}
        unfused += counts["read"] - counts["passed"]
    assert unfused == summary["queued"] <= 10
    assert {f"{NODE}: {s.name}" for s in config.sensors} | {f"{NODE}: filter"} \
        <= set(rec["/diagnostics"])
    n = sum(per_topic[s.topic] for s in config.sensors)
    assert summary["latency"]["count"] > 0.99 * n
    assert 0 < summary["latency"]["p50_ms"] <= summary["latency"]["p99_ms"]
    assert summary["alerts"] == {}


def test_smoother_node_runs_on_the_same_playback(scenario, expected):
    last = scenario["recorder"]["/graphloc_smoother/odometry/filtered"]["last"]
    assert last is not None, scenario["logs"].get("smoother.log")
    summary = scenario["smoother"]
    d = _distance(last["position"], expected)
    lat = summary["latency"]
    print(f"\n{summary['estimator']} node (ROS 2 / DDS): final "
          f"{np.round(last['position'], 4).tolist()}, distance {d:.4f} m from "
          f"robot_localization's EKF answer; latency p50 {lat['p50_ms']:.2f} ms p99 "
          f"{lat['p99_ms']:.2f} ms; tick {summary.get('tick_ms_mean', 0):.1f} ms mean")
    assert np.isfinite(d)
    assert summary["estimator"] == SMOOTHER


def test_cyclonedds_typeof_shows_ros2_odometry_layout(scenario):
    """The binding's own tool, over XTypes type lookup: ROS 2's Odometry, field by field."""
    text = re.sub(r"\s+", " ", scenario["cli"]["typeof"])
    print("\n" + scenario["cli"]["typeof"][:200])
    for decl in ("module nav_msgs { module msg { module dds_ { @final struct Odometry_ { "
                 "std_msgs::msg::dds_::Header_ header; string child_frame_id; "
                 "geometry_msgs::msg::dds_::PoseWithCovariance_ pose; "
                 "geometry_msgs::msg::dds_::TwistWithCovariance_ twist; };",
                 "struct Header_ { builtin_interfaces::msg::dds_::Time_ stamp; "
                 "string frame_id; };",
                 "struct Time_ { long sec; unsigned long nanosec; };",
                 "struct PoseWithCovariance_ { geometry_msgs::msg::dds_::Pose_ pose; "
                 "double covariance[36]; };"):
        assert decl in text, scenario["cli"]["typeof"]


def test_cyclonedds_subscribe_decodes_the_nodes_odometry(scenario):
    text = scenario["cli"]["subscribe"]
    assert "Odometry_(" in text, text[-2000:]
    assert "frame_id='odom'" in text and "child_frame_id='base_link'" in text, text[-2000:]
    stamps = [int(s) for s in re.findall(r"stamp=Time_\(sec=(\d+)", text)]
    assert stamps and all(1432235497 <= s <= 1432235894 for s in stamps)  # the bag's times


def test_bad_input_one_diagnostic_each_and_the_node_keeps_running(scenario):
    summary = scenario["bad_ekf"]
    log = "\n".join(line for line in scenario["logs"]["bad_ekf.log"].splitlines()
                     if not line.startswith("GRAPHLOC_NODE_SUMMARY"))  # which repeats alerts
    causes = {
        "wrong type": r"/husky_velocity_controller/odom has a publisher of "
                      r"sensor_msgs/msg/Imu, but 'odom0' reads nav_msgs/msg/Odometry",
        "incompatible QoS": r"/tf_static has a publisher with incompatible QoS "
                            r"\(RELIABILITY",
        "missing /tf_static": r"sensor 'imu0': no transform from 'imu_link' to 'base_link'",
    }
    for what, pattern in causes.items():
        assert len(re.findall(pattern, log)) == 1, (what, log)
    assert len(re.findall(r"^\[(ERROR|WARNING)\]", log, re.M)) == 3, log
    assert "Traceback" not in log
    diag = scenario["bad_recorder"]["/diagnostics"]
    assert diag[f"{NODE}: odom0"]["level"] == 2 and "sensor_msgs/msg/Imu" in \
        diag[f"{NODE}: odom0"]["message"]
    assert diag[f"{NODE}: tf"]["level"] == 2 and "RELIABILITY" in diag[f"{NODE}: tf"]["message"]
    assert diag[f"{NODE}: imu0"]["level"] == 2
    assert int(diag[f"{NODE}: imu0"]["values"]["dropped_no_transform"]) > 0
    # Still running, and fusing the valid odometry published after the bad input.
    assert scenario["bad_ekf_alive"]
    assert summary["sensors"]["odom0"]["passed"] > 10
    odom = scenario["bad_recorder"]["/odometry/filtered"]
    assert odom["count"] > 10 and odom["last"]["position"][0] > 0.5  # 0.5 m/s forward
