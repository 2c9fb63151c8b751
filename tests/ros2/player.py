"""``ros2 bag play --clock`` for the test, over Cyclone DDS (shares no code with graphloc).

    python tests/ros2/player.py BAG TRANSFORMS.yaml --rate 8 --subscribers 2

Publishes the static transforms of TRANSFORMS.yaml (graphloc's static_transforms list) on
/tf_static, reliable and transient local as tf2's StaticTransformBroadcaster does, waits
until every sensor topic has ``--subscribers`` matched readers, then replays the bag's
sensor topics at ``--rate`` with /clock every 10 ms of bag time (as ``rosbag play
--clock`` publishes it) and once before each message. Messages keep the bag's bytes:
rosbags turns each ROS 1 message into ROS 2 CDR, written as it is by writers of the test's
own types.
"""

from __future__ import annotations

import argparse
import math
import struct
import sys
import time
from pathlib import Path

import yaml
from cyclonedds._clayer import ddspy_write
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rmw import CLOCK_PUB, TF_STATIC_PUB, Participant  # noqa: E402
from ros2_msgs import (  # noqa: E402
    Clock,
    Imu,
    Odometry,
    Quaternion,
    TFMessage,
    Transform,
    TransformStamped,
    Vector3,
)

TYPES = {"sensor_msgs/msg/Imu": Imu, "nav_msgs/msg/Odometry": Odometry}
CLOCK_STEP = 0.01  # s of bag time
CDR_LE = b"\x00\x01\x00\x00"  # encapsulation header: plain CDR, little-endian


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> Quaternion:
    """R = Rz(yaw) Ry(pitch) Rx(roll), as tf2's setRPY."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return Quaternion(x=sr * cp * cy - cr * sp * sy, y=cr * sp * cy + sr * cp * sy,
                      z=cr * cp * sy - sr * sp * cy, w=cr * cp * cy + sr * sp * sy)


def static_transforms(path: str) -> TFMessage:
    out = TFMessage()
    for st in yaml.safe_load(open(path))["static_transforms"]:
        ts = TransformStamped(child_frame_id=st["child"])
        ts.header.frame_id = st["parent"]
        ts.transform = Transform(translation=Vector3(*st.get("translation", (0, 0, 0))),
                                 rotation=quaternion_from_rpy(*st.get("rpy", (0, 0, 0))))
        out.transforms.append(ts)
    return out


def write_raw(writer, cdr: bytes) -> None:  # noqa: ANN001
    """Write serialized CDR (with its encapsulation header), padded as the binding pads."""
    ret = ddspy_write(writer._ref, cdr.ljust((len(cdr) + 3) & ~3, b"\0"))
    if ret < 0:
        raise RuntimeError(f"dds_write failed: {ret}")


def wait_for_subscribers(writers: list, n: int, timeout: float = 60.0) -> None:  # noqa: ANN001
    end = time.monotonic() + timeout
    while any(len(w.get_matched_subscriptions()) < n for w in writers):
        if time.monotonic() > end:
            raise SystemExit(f"player: not every topic has {n} subscribers after {timeout} s")
        time.sleep(0.05)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("bag")
    ap.add_argument("transforms")
    ap.add_argument("--rate", type=float, default=1.0)
    ap.add_argument("--subscribers", type=int, default=1)
    args = ap.parse_args()
    store = get_typestore(Stores.ROS2_HUMBLE)
    dds = Participant()
    tf_static = dds.writer("/tf_static", TFMessage, TF_STATIC_PUB)
    tf_static.write(static_transforms(args.transforms))
    clock = dds.writer("/clock", Clock, CLOCK_PUB)
    with AnyReader([Path(args.bag)]) as reader:
        conns = [c for c in reader.connections if c.msgtype in TYPES]
        writers = {c.topic: dds.writer(c.topic, TYPES[c.msgtype]) for c in conns}
        wait_for_subscribers([*writers.values(), clock], args.subscribers)
        print(f"player: {len(writers)} topics matched, playing at {args.rate:g}x", flush=True)
        t0, wall0 = reader.start_time * 1e-9, time.monotonic() + 0.2
        next_clock, n = t0, 0

        def publish_clock(t: float) -> None:
            delay = wall0 + (t - t0) / args.rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            sec = int(t // 1)
            write_raw(clock, CDR_LE + struct.pack("<iI", sec, min(int(round((t - sec) * 1e9)),
                                                                  999_999_999)))

        for conn, t_ns, raw in reader.messages(connections=conns):
            t = t_ns * 1e-9
            while next_clock < t:
                publish_clock(next_clock)
                next_clock += CLOCK_STEP
            publish_clock(t)
            # The CDR bytes as they are (the binding's pure-Python encoder would cost the
            # nodes under test a tenth of a core at 8x); the writer's type still carries
            # the hand-written layout that DDS matches against the node's.
            write_raw(writers[conn.topic], bytes(store.ros1_to_cdr(raw, conn.msgtype)))
            n += 1
        publish_clock(reader.end_time * 1e-9)
    for w in writers.values():
        w.wait_for_acks(2 * 10**9)
    print(f"player: {n} messages, {time.monotonic() - wall0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
