"""File-level faults, read by the real readers: truncated and corrupted copies of the husky
bag and of the simulated MCAP, empty logs, and topics of a message type nobody knows.

A truncated log (its index or footer lost) is read record by record up to where it breaks
off; a corrupted part is skipped and its messages counted ``unreadable`` per sensor; an
empty log is an empty run. Every estimator then runs on what was read, and its outputs are
complete.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fault_helpers import WINDOW, Log, check_files, check_finite, run_all
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import get_types_from_msg

from graphloc.bagwriter import BagWriter
from graphloc.errors import LogError
from graphloc.sources import open_stream
from graphloc.sources.checks import StreamReport
from graphloc.sources.msgtypes import typestore
from graphloc.trajectory import read_csv, read_tum


@pytest.fixture(scope="module")
def intact(log) -> list:
    """The whole intact log's stream (read once per log)."""
    return list(open_stream(log.path, log.config))


def _copy(log: Log, tmp_path: Path, name: str) -> tuple[Path, bytes]:
    data = log.path.read_bytes()
    return tmp_path / f"{name}{log.path.suffix}", data


def _window(stream, ms):
    t0 = ms[0].t
    return [m for m in ms if m.t < t0 + WINDOW]


def _run_and_check(stream, ms, tmp_path) -> list[str]:
    problems = []
    for name, o in run_all(stream, tmp_path, ms=ms).items():
        if o.error is not None:
            problems.append(f"{name}: raised {type(o.error).__name__}: {o.error}")
            continue
        problems += [f"{name}: {p}" for p in check_finite(o.result) + check_files(o.result)]
        if ms and len(o.result.final) == 0:
            problems.append(f"{name}: no estimate")
    return problems


def _balanced(report: dict) -> list[str]:
    return [f"{k}: {v}" for k, v in report.items()
            if v["read"] != v["passed"] + sum(v["dropped"].values())]


@pytest.mark.parametrize("fraction", [0.3])
def test_truncated_log_is_read_up_to_the_cut(log, intact, tmp_path, fraction):
    path, data = _copy(log, tmp_path, "truncated")
    path.write_bytes(data[: int(len(data) * fraction)])
    stream = open_stream(path, log.config)
    ms = list(stream)
    report = stream.report.to_dict()
    assert any("index is lost" in k for k in report[StreamReport.LOG]["issues"]), report
    assert not _balanced(report)
    # What was read is the intact log's beginning, message for message.
    head = [m.t for m in intact[: len(ms)]]
    n = len(ms) - 50  # the last messages may differ by the reorder window at the cut
    assert n > 1000 and [m.t for m in ms[:n]] == head[:n]
    window = _window(stream, ms)
    assert not _run_and_check(stream, window, tmp_path)


def test_corrupted_log_skips_the_damage_and_counts_it(log, intact, tmp_path):
    path, data = _copy(log, tmp_path, "corrupted")
    rng = np.random.default_rng(7)
    b = bytearray(data)
    for where in (0.15, 0.6):
        i = int(len(b) * where)
        b[i:i + 4000] = rng.integers(0, 256, 4000, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(b))
    stream = open_stream(path, log.config)
    ms = list(stream)
    report = stream.report.to_dict()
    # The damage is said: messages the index promised but could not be read, per sensor,
    # and (when the reader noticed) what broke. Bytes that land in a payload pass the
    # readers as strange values, for the stream's checks.
    unreadable = sum(v["dropped"].get("unreadable", 0) for v in report.values())
    assert unreadable > 0 or stream.errors, report
    assert len(ms) < len(intact)
    assert not _balanced(report)
    # What was read is the intact log's, but for the spoiled payloads, in stamp order.
    known = {(m.sensor, m.t) for m in intact}
    assert sum((m.sensor, m.t) in known for m in ms) > 0.99 * len(ms)
    assert all(np.diff([m.t for m in ms]) >= 0)
    assert not _run_and_check(stream, _window(stream, ms), tmp_path)


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_empty_log_is_an_empty_run(log, tmp_path, fmt):
    path = tmp_path / ("empty.bag" if fmt == "ros1" else "empty.mcap")
    with BagWriter(path, fmt):
        pass
    stream = open_stream(path, log.config)
    ms = list(stream)
    assert ms == []
    report = stream.report.to_dict()
    assert "the log holds no messages" in report[StreamReport.LOG]["issues"]
    assert all(v["read"] == 0 for k, v in report.items() if k != StreamReport.LOG)
    outcomes = run_all(stream, tmp_path, ms=ms)
    for name, o in outcomes.items():
        assert o.error is None, f"{name}: {o.error!r}"
        assert len(o.result.final) == 0 and not check_files(o.result)
        assert len(read_tum(o.result.files["online_tum"])) == 0
        assert len(read_csv(o.result.files["online_csv"])) == 0


WEIRD = "acme_msgs/msg/Weird"
WEIRD_DEF = "std_msgs/Header header\nfloat64[] blob\nstring note\n"


def _with_unknown_topic(log: Log, path: Path, seconds: float) -> Path:
    """The first ``seconds`` of ``log`` rewritten with an extra /weird topic of a message
    type no type store has (its definition travels in the log, as ROS bags carry them)."""
    ros1 = log.path.suffix == ".bag"
    store = typestore(1 if ros1 else 2)
    weird_store = typestore.__wrapped__(1 if ros1 else 2)  # a private copy to extend
    weird_store.register(get_types_from_msg(WEIRD_DEF, WEIRD))
    writer = Ros1Writer(path) if ros1 else Ros2Writer(path, version=9,
                                                      storage_plugin=StoragePlugin.MCAP)
    with AnyReader([log.path], default_typestore=store) as reader, writer:
        conns, start = {}, reader.start_time
        weird = writer.add_connection("/weird", WEIRD, typestore=weird_store)
        T = weird_store.types
        for k, (conn, ts, raw) in enumerate(reader.messages()):
            if ts > start + seconds * 1e9:
                break
            if conn.topic not in conns:
                kw = {} if ros1 else {"serialization_format": "cdr"}
                conns[conn.topic] = writer.add_connection(conn.topic, conn.msgtype,
                                                          typestore=store, **kw)
            writer.write(conns[conn.topic], ts, raw)
            if k % 10 == 0:
                msg = T[WEIRD](header=T["std_msgs/msg/Header"](
                    **({"seq": 0} if ros1 else {}),
                    stamp=T["builtin_interfaces/msg/Time"](sec=int(ts // 10**9),
                                                           nanosec=int(ts % 10**9)),
                    frame_id="x"), blob=np.arange(5.0), note="?")
                data = (weird_store.serialize_ros1(msg, WEIRD) if ros1
                        else weird_store.serialize_cdr(msg, WEIRD))
                writer.write(weird, ts, data)
    return path if ros1 else path / f"{path.name}.mcap"


def test_unknown_message_type_is_ignored_and_named_if_configured(log, intact, tmp_path):
    src = _with_unknown_topic(log, tmp_path / ("weird.bag" if log.path.suffix == ".bag"
                                               else "weird"), 15.0)
    stream = open_stream(src, log.config)
    ms = list(stream)
    assert len(ms) > 100
    # The same measurements as the log without the strange topic.
    plain = [m.t for m in intact[: len(ms)]]
    assert [m.t for m in ms[:-50]] == plain[:len(ms) - 50]
    assert not _run_and_check(stream, ms, tmp_path)
    # A sensor configured on that topic: a LogError naming it, before anything is read.
    bad = log.config.model_copy(update={"sensors": log.config.sensors[:1] + (
        log.config.sensors[1].model_copy(update={"topic": "/weird"}),) +
        log.config.sensors[2:]})
    with pytest.raises(LogError) as err:
        open_stream(src, bad)
    assert "/weird" in str(err.value) and WEIRD in str(err.value)
