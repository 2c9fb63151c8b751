"""robot_localization's bag test over ROS 2 / DDS, with graphloc's node in ekf_node's place.

    python tests/ros2/scenario.py OUT_DIR --bag BAG --params RL_YAML --transforms YAML
        [--rate 8] [--smoother fixed_lag] [--netns]

Run by tests/ros2/test_node_husky_ros2.py, inside a fresh network + PID namespace when the
machine allows it (``--netns``: bring up its lo). Cyclone DDS is configured, for every
process, to the loopback interface with multicast off and 127.0.0.1 as the only peer
(CYCLONEDDS_URI), so no DDS traffic leaves the machine either way.

Domain A, the bag: the recorder, the EKF node (``--params-file``, named after the file's
block, as robot_localization's launch file names ekf_node; use_sim_time from the file), the
smoother node (``-c`` the same file, remapped output, no tf), then the player at RATE;
while it plays, ``cyclonedds typeof`` and ``cyclonedds subscribe`` read the EKF's output.
Domain B, bad input: an EKF node on the wall clock and tests/ros2/badpub.py.
Everything is stopped in a ``finally``; OUT_DIR/result.json holds what happened.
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

HERE = Path(__file__).resolve().parent
BIN = Path(sys.executable).parent
EKF_NODE = "test_ekf_localization_node_bag1_ekf"  # the params file's block
SMOOTHER_NODE = "graphloc_smoother"
EKF_TOPIC, SMOOTHER_TOPIC = "/odometry/filtered", f"/{SMOOTHER_NODE}/odometry/filtered"
ODOM_TOPIC, IMU_TOPIC = "/husky_velocity_controller/odom", "/imu/data"
LOOPBACK_XML = """<CycloneDDS><Domain Id="any">
  <General><Interfaces><NetworkInterface name="lo"/></Interfaces>
    <AllowMulticast>false</AllowMulticast></General>
  <Discovery><ParticipantIndex>auto</ParticipantIndex>
    <MaxAutoParticipantIndex>40</MaxAutoParticipantIndex>
    <Peers><Peer address="127.0.0.1"/></Peers></Discovery>
</Domain></CycloneDDS>
"""


def loopback_up() -> None:
    """``ip link set lo up`` in a fresh network namespace (no iproute2 needed)."""
    siocgifflags, siocsifflags, iff_up = 0x8913, 0x8914, 0x1
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        ifr = fcntl.ioctl(s, siocgifflags, struct.pack("16sH14x", b"lo", 0))
        flags = struct.unpack("16sH14x", ifr)[1]
        if not flags & iff_up:
            fcntl.ioctl(s, siocsifflags, struct.pack("16sH14x", b"lo", flags | iff_up))


class Processes:
    """Children in their own process groups, logs in OUT_DIR, all stopped by stop_all."""

    def __init__(self, out: Path, env: dict[str, str]):
        self.out, self.env, self.procs = out, env, {}

    def start(self, name: str, cmd: list[str], domain: int) -> subprocess.Popen:
        log = open(self.out / f"{name}.log", "w")
        env = {**self.env, "ROS_DOMAIN_ID": str(domain)}
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                             start_new_session=True)
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        return (self.out / f"{name}.log").read_text()

    def wait_log(self, name: str, text: str, timeout: float) -> None:
        end = time.monotonic() + timeout
        while text not in self.log(name):
            if self.procs[name].poll() is not None:
                raise RuntimeError(f"{name} exited ({self.procs[name].returncode}):\n"
                                   f"{self.log(name)[-2000:]}")
            if time.monotonic() > end:
                raise TimeoutError(f"{name}: no '{text}' after {timeout} s")
            time.sleep(0.1)

    def stop(self, name: str, timeout: float = 20.0) -> int | None:
        p = self.procs.get(name)
        if p is None or p.poll() is not None:
            return None if p is None else p.returncode
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGKILL, 5.0)):
            try:
                os.killpg(p.pid, sig)
                return p.wait(wait)
            except ProcessLookupError:
                break
            except subprocess.TimeoutExpired:
                continue
        return p.poll()

    def stop_all(self) -> None:
        for name in reversed(list(self.procs)):
            self.stop(name, timeout=5.0)


def node_summary(log: str) -> dict | None:
    for line in log.splitlines():
        if line.startswith("GRAPHLOC_NODE_SUMMARY "):
            return json.loads(line.split(" ", 1)[1])
    return None


def cli_check(out: Path, env: dict, domain: int, args: list[str], name: str,
              listen: float = 0.0) -> None:
    """``cyclonedds ARGS`` (the binding's own tool) on ``domain``, output to NAME.txt.
    ``subscribe`` prints until Ctrl-C: it gets SIGINT ``listen`` s after it subscribed."""
    cmd = [str(BIN / "cyclonedds"), *args, "-i", str(domain), "--suppress-progress-bar",
           "--color", "none"]
    path = out / f"{name}.txt"
    with open(path, "w") as f:
        f.write(f"$ {' '.join(cmd)}\n")
        f.flush()
        p = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, text=True,
                             stdin=subprocess.DEVNULL, env={**env, "COLUMNS": "200"})
        end = time.monotonic() + 60.0
        while p.poll() is None and time.monotonic() < end:
            if listen and "Subscribing" in path.read_text():
                time.sleep(listen)
                p.send_signal(signal.SIGINT)
                break
            time.sleep(0.2)
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def play_bag(procs: Processes, args: argparse.Namespace, result: dict, domain_a: int) -> None:
    """Domain A: the bag played to the EKF and the smoother, the CLI tool reading along."""
    py, out, env = sys.executable, procs.out, procs.env
    # The node as a launch file would start it; tests/ros2/test_ros2_units.py runs the same
    # through ``graphloc node --ros2``.
    node = [py, "-m", "graphloc.ros.ros2"]
    t0 = time.monotonic()
    procs.start("recorder", [py, str(HERE / "recorder.py"), str(out / "recorder.json"),
                             EKF_TOPIC, SMOOTHER_TOPIC], domain_a)
    procs.start("ekf", node + ["--params-file", args.params, "--node-name", EKF_NODE,
                               "-e", "ekf"], domain_a)
    procs.start("smoother", node + [
        "-c", args.params, "-e", args.smoother, "--no-publish-tf", "--reorder-window",
        "0.3", "--node-name", SMOOTHER_NODE, "--ros-args", "-p", "use_sim_time:=true",
        "-r", f"odometry/filtered:={SMOOTHER_TOPIC}"], domain_a)
    procs.wait_log("recorder", "recorder: ready", 60.0)
    play = procs.start("play", [py, str(HERE / "player.py"), args.bag, args.transforms,
                                "--rate", str(args.rate), "--subscribers", "2"], domain_a)
    procs.wait_log("play", "playing at", 90.0)
    result["startup_s"] = time.monotonic() - t0
    t_play = time.monotonic()
    time.sleep(8.0)  # the EKF is publishing by now
    cli_check(out, env, domain_a, ["typeof", "rt/odometry/filtered", "-r", "3s"], "typeof")
    cli_check(out, env, domain_a, ["subscribe", "rt/odometry/filtered", "-r", "2s",
                                   "--qos", "scan-random", "--type", "scan-random"],
              "subscribe", listen=3.0)
    play.wait(timeout=600)
    result["play_s"], result["play_rc"] = time.monotonic() - t_play, play.returncode
    time.sleep(1.0)  # the last ticks' publications reach the recorder
    for p in ("ekf", "smoother", "recorder"):
        result[f"{p}_rc"] = procs.stop(p)


def bad_input(procs: Processes, args: argparse.Namespace, result: dict, domain_b: int) -> None:
    """Domain B: an EKF node on the wall clock and tests/ros2/badpub.py's bad publishers."""
    py, out = sys.executable, procs.out
    node = [py, "-m", "graphloc.ros.ros2"]
    procs.start("bad_recorder", [py, str(HERE / "recorder.py"),
                                 str(out / "bad_recorder.json"), EKF_TOPIC], domain_b)
    procs.start("bad_ekf", node + ["--params-file", args.params, "--node-name", EKF_NODE,
                                   "--ros-args", "-p", "use_sim_time:=false"], domain_b)
    procs.wait_log("bad_recorder", "recorder: ready", 60.0)
    procs.wait_log("bad_ekf", "sensors (", 60.0)
    time.sleep(1.0)  # discovery
    bad = procs.start("badpub", [py, str(HERE / "badpub.py"), ODOM_TOPIC, IMU_TOPIC,
                                 "--seconds", "8", "--good-after", "4"], domain_b)
    bad.wait(timeout=60)
    time.sleep(1.5)  # one more /diagnostics period
    result["bad_ekf_alive"] = procs.procs["bad_ekf"].poll() is None
    result["bad_ekf_rc"] = procs.stop("bad_ekf")
    result["bad_recorder_rc"] = procs.stop("bad_recorder")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("--bag", required=True)
    ap.add_argument("--params", required=True)
    ap.add_argument("--transforms", required=True)
    ap.add_argument("--rate", type=float, default=8.0)
    ap.add_argument("--smoother", default="fixed_lag")
    ap.add_argument("--netns", action="store_true")
    ap.add_argument("--no-bag", action="store_true", help="only the bad-input part")
    args = ap.parse_args()
    if args.netns:
        loopback_up()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "cyclonedds.xml").write_text(LOOPBACK_XML)
    env = {**os.environ, "CYCLONEDDS_URI": f"file://{out / 'cyclonedds.xml'}",
           "PYTHONUNBUFFERED": "1"}
    # Domains of our own: outside a namespace other DDS users of this machine keep theirs.
    domain_a = 100 + os.getpid() % 60
    domain_b = domain_a + 60
    result: dict = {"rate": args.rate, "netns": args.netns, "domains": [domain_a, domain_b]}
    procs = Processes(out, env)
    t0 = time.monotonic()
    try:
        if not args.no_bag:
            play_bag(procs, args, result, domain_a)
        bad_input(procs, args, result, domain_b)
    finally:
        procs.stop_all()
    for name in ("ekf", "smoother", "bad_ekf"):
        if (out / f"{name}.log").exists():
            result[name] = node_summary(procs.log(name))
    for name in ("recorder", "bad_recorder"):
        f = out / f"{name}.json"
        result[name] = json.loads(f.read_text()) if f.exists() else None
    result["wall_s"] = time.monotonic() - t0
    (out / "result.json").write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
