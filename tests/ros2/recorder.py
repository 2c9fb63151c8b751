"""The test's listener (shares no code with graphloc), as robot_localization's test has one.

    python tests/ros2/recorder.py OUT.json ODOMETRY_TOPIC [ODOMETRY_TOPIC ...]

Records, with the test's own ROS 2 types, the count and last message of each
nav_msgs/Odometry topic, the last odom -> base_link on /tf, and the newest /diagnostics
status of each name; writes OUT.json on SIGINT/SIGTERM. Prints ``recorder: ready`` once
its readers exist.
"""

import json
import signal
import sys
import threading
import time
from pathlib import Path

from cyclonedds._clayer import ddspy_take
from cyclonedds.core import InstanceState, Listener, SampleState, ViewState

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rmw import Participant  # noqa: E402

ANY = SampleState.Any | ViewState.Any | InstanceState.Any
from ros2_msgs import DiagnosticArray, Odometry, TFMessage  # noqa: E402


def newest(reader, counts: dict) -> bytes | None:  # noqa: ANN001
    """Take every sample, count them, return the newest one's CDR: decoding all of them in
    the binding's pure Python would take CPU from the nodes under test."""
    taken = [] if reader is None else ddspy_take(reader._ref, ANY, 256)
    raw = [] if isinstance(taken, int) else [d for d, info in taken if info.valid_data]
    counts["count"] = counts.get("count", 0) + len(raw)
    return raw[-1] if raw else None


def main() -> int:
    out, topics = sys.argv[1], sys.argv[2:]
    record: dict = {t: {"count": 0, "last": None, "first_wall": None} for t in topics}
    record["/diagnostics"], record["tf_odom_base_link"] = {}, None
    lock = threading.Lock()

    def on_odometry(topic: str, reader) -> None:  # noqa: ANN001
        samples = newest(reader, record[topic])
        if samples:
            m = Odometry.deserialize(samples)
            p, q = m.pose.pose.position, m.pose.pose.orientation
            with lock:
                r = record[topic]
                r["first_wall"] = r["first_wall"] or time.time()
                r["last"] = {"t": m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                             "frame_id": m.header.frame_id,
                             "child_frame_id": m.child_frame_id,
                             "position": [p.x, p.y, p.z], "orientation": [q.x, q.y, q.z, q.w]}

    def on_tf(reader) -> None:  # noqa: ANN001
        samples = newest(reader, {})
        if samples:
            for ts in TFMessage.deserialize(samples).transforms:
                if (ts.header.frame_id, ts.child_frame_id) == ("odom", "base_link"):
                    t = ts.transform.translation
                    record["tf_odom_base_link"] = [t.x, t.y, t.z]

    def on_diagnostics(reader) -> None:  # noqa: ANN001
        for m in reader.take(N=100):
            for s in m.status:
                record["/diagnostics"][s.name] = {
                    "level": int(s.level), "message": s.message, "hardware_id": s.hardware_id,
                    "values": {kv.key: kv.value for kv in s.values}}

    dds = Participant()
    keep = []
    for topic in topics:
        listener = Listener(on_data_available=lambda r, t=topic: on_odometry(t, r))
        keep.append(dds.reader(topic, Odometry, listener=listener))
    keep.append(dds.reader("/tf", TFMessage, listener=Listener(on_data_available=on_tf)))
    keep.append(dds.reader("/diagnostics", DiagnosticArray,
                           listener=Listener(on_data_available=on_diagnostics)))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print("recorder: ready", flush=True)
    while not stop.wait(0.1):
        pass
    with lock:
        Path(out).write_text(json.dumps(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
