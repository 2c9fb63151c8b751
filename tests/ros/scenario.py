"""robot_localization's bag test, with graphloc's node in ekf_node's place (a subprocess).

    python tests/ros/scenario.py OUT_DIR --bag BAG --params RL_YAML --transforms YAML
        [--rate 8] [--smoother fixed_lag] [--smoother-window 0.3]

Starts roscore on a free port of 127.0.0.1, loads the EKF's parameters into
/graphloc_ekf as a launch file's <rosparam> would, starts the harness (static transform,
recorder), the EKF node (parameters from the server, mount from /tf_static) and the
smoother node (the same file via --config, its own odometry topic, no tf), plays the bag
with ``rosbag play --clock``, stops everything and writes OUT_DIR/result.json.

Every process is stopped in a ``finally``. The test runs this script inside a fresh network
and PID namespace when it can (``unshare``): roscpp's XML-RPC servers (rosout, rosbag play)
listen on 0.0.0.0 whatever ROS_IP says, and there 0.0.0.0 is the namespace's loopback
only; and no process outlives the namespace's first process.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import yaml

from graphloc.ros import ensure_ros

HERE = Path(__file__).resolve().parent
EKF_NODE, SMOOTHER_NODE = "graphloc_ekf", "graphloc_smoother"
EKF_TOPIC = "/odometry/filtered"
SMOOTHER_TOPIC = f"/{SMOOTHER_NODE}/odometry/filtered"


def loopback_up() -> None:
    """``ip link set lo up``, for a fresh network namespace (no iproute2 needed)."""
    siocgifflags, siocsifflags, iff_up = 0x8913, 0x8914, 0x1
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        ifr = fcntl.ioctl(s, siocgifflags, struct.pack("16sH14x", b"lo", 0))
        flags = struct.unpack("16sH14x", ifr)[1]
        if not flags & iff_up:
            fcntl.ioctl(s, siocsifflags, struct.pack("16sH14x", b"lo", flags | iff_up))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Processes:
    """Children started in their own process groups, all stopped by ``stop_all``."""

    def __init__(self, out: Path, env: dict[str, str]):
        self.out, self.env = out, env
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        log = open(self.out / f"{name}.log", "w")
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                             start_new_session=True)
        self.procs[name] = p
        return p

    def stop(self, name: str, timeout: float = 20.0) -> int | None:
        p = self.procs.get(name)
        if p is None or p.poll() is not None:
            return None if p is None else p.returncode
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGKILL, 5.0)):
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                break
            try:
                return p.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        return p.poll()

    def stop_all(self) -> None:
        for name in reversed(list(self.procs)):
            self.stop(name, timeout=5.0)


def node_summary(log: Path) -> dict | None:
    for line in log.read_text().splitlines():
        if line.startswith("GRAPHLOC_NODE_SUMMARY "):
            return json.loads(line.split(" ", 1)[1])
    return None


def wait_for(what: str, ok, timeout: float, alive=lambda: None) -> None:  # noqa: ANN001
    """Poll ``ok()`` (errors: the master is not up yet); ``alive()`` raises if a process
    we wait on has died, so a crash is reported as such and at once."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        alive()
        try:
            if ok():
                return
        except Exception:  # noqa: BLE001 - the master may not answer yet
            pass
        time.sleep(0.1)
    raise TimeoutError(f"timed out waiting for {what}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("--bag", required=True)
    ap.add_argument("--params", required=True)
    ap.add_argument("--transforms", required=True)
    ap.add_argument("--rate", type=float, default=8.0)
    ap.add_argument("--smoother", default="fixed_lag")
    ap.add_argument("--smoother-window", type=float, default=0.3)
    ap.add_argument("--netns", action="store_true", help="bring up lo (fresh namespace)")
    args = ap.parse_args()
    if args.netns:
        loopback_up()
    ensure_ros()
    import rosgraph

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    port = free_port()
    env = {**os.environ, "ROS_MASTER_URI": f"http://127.0.0.1:{port}", "ROS_IP": "127.0.0.1",
           "ROS_HOSTNAME": "127.0.0.1", "ROS_HOME": str(out / "ros_home"),
           "ROS_LOG_DIR": str(out / "ros_log"), "PYTHONUNBUFFERED": "1"}
    os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOSTNAME")})
    py = sys.executable
    result: dict = {"port": port, "rate": args.rate, "netns": args.netns}
    procs = Processes(out, env)
    t0 = time.monotonic()
    try:
        procs.start("roscore", ["roscore", "-p", str(port)])
        master = rosgraph.Master("/graphloc_scenario")
        wait_for("roscore", lambda: master.getPid() > 0, 30.0)
        # What robot_localization's launch file does: sim time, and the node's parameters.
        data = yaml.safe_load(Path(args.params).read_text())
        block = next(v["ros__parameters"] for v in data.values()
                     if isinstance(v, dict) and "odom0" in v.get("ros__parameters", {}))
        master.setParam("/use_sim_time", True)
        master.setParam(f"/{EKF_NODE}", block)

        procs.start("harness", [py, str(HERE / "harness.py"), str(out / "harness.json"),
                                args.transforms, EKF_TOPIC, SMOOTHER_TOPIC])
        node = [py, "-m", "graphloc.ros.node"]
        procs.start("ekf", node + ["--node-name", EKF_NODE, "--estimator", "ekf"])
        procs.start("smoother", node + [
            "--config", args.params, "--static-transforms", args.transforms,
            "--estimator", args.smoother, "--no-publish-tf",
            "--reorder-window", str(args.smoother_window),
            f"__name:={SMOOTHER_NODE}", f"odometry/filtered:={SMOOTHER_TOPIC}"])

        sensors = [v for k, v in block.items() if k in ("odom0", "imu0")]

        def alive() -> None:
            for p in ("roscore", "ekf", "smoother", "harness"):
                if procs.procs[p].poll() is not None:
                    log = (out / f"{p}.log").read_text()[-2000:]
                    raise RuntimeError(f"{p} exited early ({procs.procs[p].returncode}):\n{log}")

        def everyone_listening() -> bool:
            _, subs, _ = master.getSystemState()
            subs = dict(subs)
            nodes = {f"/{EKF_NODE}", f"/{SMOOTHER_NODE}"}
            return (all(nodes <= set(subs.get(t, [])) for t in sensors)
                    and "/graphloc_test_harness" in subs.get(SMOOTHER_TOPIC, [])
                    and "/graphloc_test_harness" in subs.get(EKF_TOPIC, []))

        wait_for("nodes to subscribe", everyone_listening, 60.0, alive)
        result["startup_s"] = time.monotonic() - t0
        t_play = time.monotonic()
        # -d: after advertising each topic, wait for the subscribers to connect. The master
        # lists a subscriber before its TCP link to the player is up; without the wait, the
        # first messages of a topic can go to nobody (under load, 35 of odom0's 3952 did).
        play = procs.start("play", ["rosbag", "play", "--clock", "-q", "-d", "0.5",
                                    "-r", str(args.rate),
                                    args.bag])
        play.wait(timeout=3600)
        result["play_s"] = time.monotonic() - t_play
        result["play_rc"] = play.returncode
        time.sleep(1.0)  # the last ticks' publications reach the harness
        for p in ("ekf", "smoother"):
            result[f"{p}_rc"] = procs.stop(p)
        result["harness_rc"] = procs.stop("harness")
    finally:
        procs.stop_all()
    result["ekf"] = node_summary(out / "ekf.log")
    result["smoother"] = node_summary(out / "smoother.log")
    harness = out / "harness.json"
    result["harness"] = json.loads(harness.read_text()) if harness.exists() else None
    result["wall_s"] = time.monotonic() - t0
    (out / "result.json").write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
