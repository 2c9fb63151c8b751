"""robot_localization's own bag test, with graphloc's node where ekf_node runs.

roscore on 127.0.0.1, the test's static transform from tf2_ros's StaticTransformBroadcaster,
``rosbag play --clock`` of husky_bag1.bag, graphloc's EKF node configured from the
parameter server the way robot_localization's launch file configures ekf_node; its last
/odometry/filtered position must be within robot_localization's tolerance of
robot_localization's answer (both read from husky_bag1_expected.yaml). A smoother node
runs on the same playback and prints its final distance.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from graphloc.config import load_config
from graphloc.sources.rosbag import RosbagSource

pytestmark = pytest.mark.ros
HERE = Path(__file__).resolve().parent
# x real time: 395 s of bag in ~100 s. The EKF node's answer held from 1x to 10x on the
# machine this was first measured on; on one 4x slower (2026-12-16: the EKF benchmark at
# 109x against 428x) 8x put it 0.47-1.95 m from robot_localization's answer, run to run.
RATE = 4.0
SMOOTHER = "fixed_lag"  # iSAM2 runs at ~5x real time on one core, too slow for RATE
# A node that kept up with the playback publishes within a few timer periods (p99 18.5 ms
# at 4x here). Starved by a loaded machine (a CI run, 2026-12-16: p99 248 ms at 4x), its
# ticks fuse other batches of messages and its answer moves by metres (2.38 m): that run
# is not robot_localization's test, which plays in real time. It is played again at half
# the rate, once.
STARVED_P99_MS = 100.0


def _namespace_prefix() -> list[str]:
    """``unshare`` into fresh network + PID namespaces if this machine allows it (root, or
    unprivileged user namespaces): roscpp's XML-RPC servers then bind the namespace's
    loopback only, and nothing the scenario starts can outlive it."""
    exe = shutil.which("unshare")
    if exe is None:
        return []
    for extra in ([], ["--map-root-user"]):
        cmd = [exe, "--net", "--pid", "--fork", "--kill-child", *extra]
        if subprocess.run([*cmd, "true"], capture_output=True).returncode == 0:
            return cmd
    return []


@pytest.fixture(scope="module")
def scenario(ros, tmp_path_factory, husky_bag, husky_rl_yaml, husky_expected_yaml) -> dict:
    result = _play(tmp_path_factory, husky_bag, husky_rl_yaml, husky_expected_yaml, RATE)
    p99 = result["ekf"]["latency"]["p99_ms"]
    if p99 > STARVED_P99_MS:
        print(f"\nekf node starved at {RATE:g}x (latency p99 {p99:.0f} ms > "
              f"{STARVED_P99_MS:g} ms): played again at {RATE / 2:g}x")
        result = _play(tmp_path_factory, husky_bag, husky_rl_yaml, husky_expected_yaml,
                       RATE / 2)
    return result


def _play(tmp_path_factory, husky_bag, husky_rl_yaml, husky_expected_yaml,  # noqa: ANN001
          rate: float) -> dict:
    out = tmp_path_factory.mktemp("ros_husky")
    prefix = _namespace_prefix()
    cmd = [*prefix, sys.executable, str(HERE / "scenario.py"), str(out),
           "--bag", str(husky_bag), "--params", str(husky_rl_yaml),
           "--transforms", str(husky_expected_yaml), "--rate", str(rate),
           "--smoother", SMOOTHER] + (["--netns"] if prefix else [])
    print(f"\nscenario: {' '.join(cmd)}")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True, text=True)
    try:
        output, _ = proc.communicate(timeout=140 + 400 / rate)  # 4x: 240 s
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    result_file = out / "result.json"
    logs = {p.name: p.read_text()[-3000:] for p in out.glob("*.log")}
    assert proc.returncode == 0 and result_file.exists(), (
        f"scenario failed ({proc.returncode}):\n{output}\n" + json.dumps(logs, indent=1))
    result = json.loads(result_file.read_text())
    result["logs"] = logs
    return result


@pytest.fixture(scope="module")
def expected(husky_expected_yaml) -> dict:
    return yaml.safe_load(husky_expected_yaml.read_text())


def _distance(position: list[float], expected: dict) -> float:
    return float(np.linalg.norm(np.array(position) - expected["ekf"]["final_position"]))


def test_ekf_node_reaches_robot_localizations_answer(scenario, expected, husky_bag,
                                                      husky_rl_yaml):
    assert scenario["play_rc"] == 0
    last = scenario["harness"]["/odometry/filtered"]["last"]
    assert last is not None, scenario["logs"].get("ekf.log")
    assert (last["frame_id"], last["child_frame_id"]) == ("odom", "base_link")
    # It ran to the end of the bag: the last estimate is stamped within a second of it.
    source = RosbagSource(husky_bag, load_config(husky_rl_yaml))
    assert last["t"] > source.end_time - 1.0
    # On the bag's /clock (use_sim_time), not the wall clock, when it stopped.
    assert scenario["ekf"]["sim_time"]
    assert abs(scenario["ekf"]["ros_time"] - source.end_time) < 5.0
    d = _distance(last["position"], expected)
    lat = scenario["ekf"]["latency"]
    print(f"\nekf node: final {np.round(last['position'], 4).tolist()}, distance {d:.4f} m "
          f"(tolerance {expected['ekf']['tolerance']} m), latency p50 {lat['p50_ms']:.2f} ms "
          f"p99 {lat['p99_ms']:.2f} ms at {scenario['rate']:g}x, play {scenario['play_s']:.1f} s,"
          f" scenario {scenario['wall_s']:.1f} s (netns {scenario['netns']})")
    assert d < expected["ekf"]["tolerance"]


def test_ekf_node_outputs(scenario, husky_bag, husky_rl_yaml):
    """tf carries the same pose as odometry/filtered; every message of the bag arrived and
    was counted; the diagnostics name each sensor; the node measured its latency."""
    harness, summary = scenario["harness"], scenario["ekf"]
    last = harness["/odometry/filtered"]["last"]
    np.testing.assert_allclose(harness["tf_odom_base_link"], last["position"], atol=1e-6)
    config = load_config(husky_rl_yaml)
    with AnyReader([husky_bag]) as reader:  # the bag's own index: messages per topic
        per_topic = {t: i.msgcount for t, i in reader.topics.items()}
    unfused = 0
    for s in config.sensors:
        counts = summary["sensors"][s.name]
        assert counts["read"] == per_topic[s.topic], (s.name, counts)
        # The EKF fuses a late message as ekf_node does: nothing is dropped.
        assert counts["dropped"] == {}
        unfused += counts["read"] - counts["passed"]
    # Every message is accounted for: fused, or still queued when /clock stopped (the bag's
    # last ~1/30 s, which no timer tick reached).
    assert unfused == summary["queued"] <= 10
    names = set(harness["/diagnostics"])
    assert {f"/graphloc_ekf: {s.name}" for s in config.sensors} | {"/graphloc_ekf: filter"} \
        <= names
    n = sum(per_topic[s.topic] for s in config.sensors)
    assert summary["latency"]["count"] > 0.99 * n
    assert 0 < summary["latency"]["p50_ms"] <= summary["latency"]["p99_ms"]


def test_smoother_node_runs_on_the_same_playback(scenario, expected):
    last = scenario["harness"]["/graphloc_smoother/odometry/filtered"]["last"]
    assert last is not None, scenario["logs"].get("smoother.log")
    summary = scenario["smoother"]
    d = _distance(last["position"], expected)
    lat = summary["latency"]
    dropped = {k: v["dropped"] for k, v in summary["sensors"].items()}
    print(f"\n{summary['estimator']} node: final {np.round(last['position'], 4).tolist()}, "
          f"distance {d:.4f} m from robot_localization's EKF answer; latency p50 "
          f"{lat['p50_ms']:.2f} ms p99 {lat['p99_ms']:.2f} ms; dropped {dropped}")
    assert np.isfinite(d)
    assert summary["estimator"] == SMOOTHER
