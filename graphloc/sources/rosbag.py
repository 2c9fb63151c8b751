"""ROS logs through rosbags' AnyReader: ROS 1 ``.bag``, ROS 2 sqlite3 and MCAP.

``RosbagSource`` turns the configured topics into graphloc.measurements records, one per
message (the converters in decode.py), in the order the log stores them (arrival order; the
Stream sorts by stamp). It never loads the log into memory: each ``messages()`` call opens
the log and streams it. The values are taken as the message gives them; validation is the
Stream's job.

A damaged log is read as far as it goes: a read error inside the log (a corrupt chunk)
skips ahead in receive time past the damage, the messages the index promised but that could
not be read are counted per sensor (``skipped()``, the Stream reports them as ``unreadable``)
and each damage is described in ``errors``. A log rosbags cannot open (its index lost to
truncation) is read record by record (salvage.py); one with nothing readable is a LogError.
A log with no messages at all is an empty source.

Static transforms come from ``/tf_static`` (all of it) and from ``/tf`` pairs that never
change over the log (a robot's URDF published on /tf by an old robot_state_publisher);
pairs that do change (odom -> base_link) are dynamic and left out. Both topics are read up
front, alone, before any measurement (AnyReader iterates chosen connections only).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Reader1Error
from rosbags.rosbag2 import ReaderError as Reader2Error
from rosbags.serde import SerdeError

from graphloc.config import Config, Sensor, StaticTransform
from graphloc.counts import Reason
from graphloc.errors import LogError
from graphloc.measurements import Measurement
from graphloc.sources.decode import CONVERTERS, MSGTYPES
from graphloc.sources.msgtypes import typestore
from graphloc.sources.salvage import scan_log

TF_TOPICS = ("/tf_static", "/tf")
TF_MSGTYPE = "tf2_msgs/msg/TFMessage"

# Everything rosbags raises on a missing, truncated or corrupt log.
# (A corrupt length field shows as OverflowError or struct.error deep in the readers.)
_READ_ERRORS = (AnyReaderError, Reader1Error, Reader2Error, SerdeError, OSError, EOFError,
                ValueError, KeyError, IndexError, AssertionError, OverflowError, struct.error)


def _norm_topic(topic: str) -> str:
    return "/" + topic.lstrip("/")


@contextmanager
def open_reader(path: Path) -> Iterator[AnyReader]:
    """AnyReader on a ROS 1 bag, a ROS 2 bag directory, or a bare .db3 / .mcap file; a
    failure to open becomes a LogError naming the file (``read`` wraps the messages)."""
    if not path.exists():
        raise LogError("log not found", path)
    ros1 = path.suffix == ".bag"
    try:
        reader = AnyReader([path], default_typestore=typestore(1 if ros1 else 2))
        reader.open()
    except _READ_ERRORS as exc:
        raise LogError(_describe(exc, ros1), path) from None
    try:
        yield reader
    finally:
        try:
            reader.close()
        except _READ_ERRORS:
            pass


def read(
    reader: AnyReader, path: Path, conns: Sequence[Any], deserialize: bool = True,
    start: int | None = None,
) -> Iterator[tuple[Any, int, Any]]:
    """(connection, receive time ns, message or raw bytes) from receive time ``start`` (ns)
    on; a read failure is a LogError.

    Only the reading is guarded: errors in the caller's own code are not disguised."""
    it = reader.messages(connections=conns, start=start)
    while True:
        try:
            conn, ts, raw = next(it)
            msg = reader.deserialize(raw, conn.msgtype) if deserialize else raw
        except StopIteration:
            return
        except _READ_ERRORS as exc:
            raise LogError(_describe(exc, path.suffix == ".bag"), path) from None
        yield conn, ts, msg


def _describe(exc: BaseException, ros1: bool) -> str:
    text = " ".join(str(a) for a in exc.args) or type(exc).__name__
    if ros1 and "index" in text.lower():
        return (f"cannot read the bag, it looks truncated or damaged ({text}); "
                "`rosbag reindex` may repair it")
    return f"cannot read the log, it looks truncated or damaged or is not a ROS bag ({text})"


# Skipping past damage: first 0.1 s of receive time after the last good message, doubling
# up to this many tries (0.1 s * 2^40: past the end of any log).
_SKIP_FIRST_NS = 100_000_000
_SKIP_TRIES = 40


def read_salvaging(
    reader: AnyReader, path: Path, conns: Sequence[Any], errors: list[str],
    deserialize: bool = True,
) -> Iterator[tuple[Any, int, Any]]:
    """``read``, but a read error skips ahead in receive time past the damaged part (and
    is described in ``errors``) instead of ending the log."""
    start: int | None = None
    last: int | None = None
    skip = _SKIP_FIRST_NS
    for _ in range(_SKIP_TRIES):
        try:
            for item in read(reader, path, conns, deserialize, start):
                last, skip = item[1], _SKIP_FIRST_NS
                yield item
            return
        except LogError as exc:
            if skip == _SKIP_FIRST_NS:  # one description per damaged part
                where = (reader.start_time if last is None else last) * 1e-9
                errors.append(f"{exc.message} after receive time {where:.3f} s")
            base = reader.start_time if last is None else last
            start = base + skip
            if start > reader.end_time:
                return
            skip *= 2
    errors.append("gave up skipping past damage")


def _tf_transforms(
    reader: AnyReader, path: Path, errors: list[str] | None = None
) -> tuple[list[StaticTransform], list[str]]:
    """Static transforms from /tf_static (all) and constant /tf pairs; also the dynamic pairs.

    With ``errors`` a damaged part of the log is skipped (and described there)."""
    conns = [c for c in reader.connections
             if _norm_topic(c.topic) in TF_TOPICS and c.msgtype == TF_MSGTYPE]
    if not conns:
        return [], []
    messages = read(reader, path, conns) if errors is None else read_salvaging(
        reader, path, conns, errors)
    return collect_tf((conn.topic, msg) for conn, _, msg in messages)


def collect_tf(messages: Iterable[tuple[str, Any]]) -> tuple[list[StaticTransform], list[str]]:
    """(topic, TFMessage) pairs -> static transforms and the dynamic pairs' names."""
    static: dict[tuple[str, str], StaticTransform] = {}
    first_tf: dict[tuple[str, str], StaticTransform] = {}
    dynamic: set[tuple[str, str]] = set()
    for topic, msg in messages:
        is_static = _norm_topic(topic) == "/tf_static"
        for ts in msg.transforms:
            key = (ts.header.frame_id.lstrip("/"), ts.child_frame_id.lstrip("/"))
            tr, q = ts.transform.translation, ts.transform.rotation
            st = StaticTransform(parent=key[0], child=key[1],
                                 translation=(tr.x, tr.y, tr.z), quaternion=(q.x, q.y, q.z, q.w))
            if is_static:
                static[key] = st  # latched: the latest publication wins
            elif key not in first_tf:
                first_tf[key] = st
            elif not _same(first_tf[key], st):
                dynamic.add(key)
    for key, st in first_tf.items():
        if key not in dynamic and key not in static:
            static[key] = st
    return list(static.values()), sorted(f"{p}->{c}" for p, c in dynamic)


def _same(a: StaticTransform, b: StaticTransform) -> bool:
    qa, qb = np.array(a.quaternion), np.array(b.quaternion)
    return bool(np.allclose(a.translation, b.translation, atol=1e-6)
                and min(np.abs(qa - qb).max(), np.abs(qa + qb).max()) < 1e-6)


@dataclass
class _TopicInfo:
    msgtype: str
    msgcount: int


class RosbagSource:
    """The configured topics of one ROS log, converted message by message.

    Opening checks, from the log's index alone, that every configured topic is there with
    the message type its sensor kind reads (LogError otherwise), counts the messages, and
    reads the static transforms.
    """

    def __init__(self, path: str | Path, config: Config):
        self.path = Path(path)
        self.name = str(self.path)
        self.config = config
        self.errors: list[str] = []  # damage found while reading, described
        self.expected: dict[str, int] = {}  # sensor -> messages the index lists
        self._delivered: dict[str, int] = {}
        self.salvaged = False  # read record by record: the index was lost
        try:
            self._open_indexed()
        except LogError as exc:
            if not self._open_salvaged():
                raise exc from None
        self._open_errors = len(self.errors)

    def _check_topics(self, topics: dict[str, Any], empty: bool) -> None:
        """Every configured topic in the log with its kind's message type (or LogError)."""
        self.count_hint = 0
        for sensor in self.config.sensors:
            info = topics.get(_norm_topic(sensor.topic))
            if info is None and empty:
                self.expected[sensor.name] = 0
                continue
            if info is None:
                have = ", ".join(sorted(topics)) or "none"
                raise LogError(f"topic '{sensor.topic}' of sensor '{sensor.name}' is not "
                               f"in the log (topics: {have})", self.path, sensor.topic)
            want = MSGTYPES[sensor.kind]
            if info.msgtype != want:
                raise LogError(f"topic '{sensor.topic}' holds {info.msgtype}, but sensor "
                               f"'{sensor.name}' is of kind {sensor.kind} which reads "
                               f"{want}", self.path, sensor.topic)
            self.count_hint += info.msgcount
            self.expected[sensor.name] = info.msgcount

    def _open_salvaged(self) -> bool:
        """A log rosbags cannot open (truncated: no index or footer), scanned front to
        back. False if the scan finds no message either: then it is not a log at all."""
        topics: dict[str, _TopicInfo] = {}
        first = last = None
        end = 0
        for topic, msgtype, t, _ in scan_log(self.path):
            info = topics.setdefault(_norm_topic(topic), _TopicInfo(msgtype, 0))
            info.msgcount += 1
            first = t if first is None else min(first, t)
            last = t if last is None else max(last, t)
            end += 1
        if not topics or first is None or last is None:
            return False
        self.salvaged = True
        self.errors.append(f"the log's index is lost (a truncated recording?): read record "
                           f"by record, {end} messages up to where its data breaks off")
        self._check_topics(topics, False)
        self._store = typestore(1 if self.path.suffix == ".bag" else 2)
        self.static_transforms, self.dynamic_tf = collect_tf(
            (topic, msg) for topic, msg in self._salvaged_messages(set(TF_TOPICS),
                                                                   TF_MSGTYPE))
        self.start_time, self.end_time = first * 1e-9, last * 1e-9
        return True

    def _salvaged_messages(self, topics: set[str], msgtype: str | None = None
                           ) -> Iterator[tuple[str, Any]]:
        """(topic, message) of the given topics from a salvaged log; a message that does
        not deserialize is damage (described), not the end."""
        deserialize = (self._store.deserialize_ros1 if self.path.suffix == ".bag"
                       else self._store.deserialize_cdr)
        for topic, mtype, _, raw in scan_log(self.path):
            if _norm_topic(topic) not in topics or (msgtype is not None and mtype != msgtype):
                continue
            try:
                msg = deserialize(raw, mtype)
            except _READ_ERRORS as exc:
                self.errors.append(f"a damaged {mtype} message on {topic}: "
                                   f"{type(exc).__name__}")
                continue
            yield topic, msg

    def _open_indexed(self) -> None:
        with open_reader(self.path) as reader:
            topics = {_norm_topic(t): info for t, info in reader.topics.items()}
            # A log with no messages at all (a recorder that never got any): an empty run,
            # not a configuration error.
            empty = sum(info.msgcount for info in topics.values()) == 0
            if empty:
                self.errors.append("the log holds no messages")
            self._check_topics(topics, empty)
            self.static_transforms, self.dynamic_tf = _tf_transforms(reader, self.path,
                                                                     self.errors)
            # Receive times of the log (ns); header stamps may differ (the Stream's start).
            self.start_time = reader.start_time * 1e-9
            self.end_time = reader.end_time * 1e-9

    def messages(self) -> Iterator[Measurement]:
        """The configured topics' messages as measurements, in the log's storage order;
        damaged parts are skipped (see the module doc)."""
        by_topic: dict[str, list[Sensor]] = {}
        for sensor in self.config.sensors:
            by_topic.setdefault(_norm_topic(sensor.topic), []).append(sensor)
        self._delivered = {s.name: 0 for s in self.config.sensors}
        del self.errors[self._open_errors:]  # each reading describes its own damage
        if self.salvaged:
            for topic, msg in self._salvaged_messages(set(by_topic)):
                for sensor in by_topic[_norm_topic(topic)]:
                    self._delivered[sensor.name] += 1
                    yield CONVERTERS[sensor.kind](msg, sensor)
            return
        with open_reader(self.path) as reader:
            conns = [c for c in reader.connections if _norm_topic(c.topic) in by_topic]
            if not conns:  # AnyReader reads every topic when given no connections
                return
            for conn, _, msg in read_salvaging(reader, self.path, conns, self.errors):
                # One topic may feed several sensors (e.g. two configurations of one IMU).
                for sensor in by_topic[_norm_topic(conn.topic)]:
                    self._delivered[sensor.name] += 1
                    yield CONVERTERS[sensor.kind](msg, sensor)

    def skipped(self) -> dict[str, dict[Reason, int]]:
        """Per sensor: messages the index lists that the last ``messages()`` did not deliver
        (lost to damage, ``unreadable``). Meaningful once ``messages()`` has been read to
        the end."""
        return {name: {Reason.UNREADABLE: n - self._delivered.get(name, 0)}
                for name, n in self.expected.items() if n > self._delivered.get(name, 0)}


def header_stamp_reader(reader: AnyReader, msgtype: str) -> Callable[[bytes], float] | None:
    """A fast header-stamp decoder for ``msgtype`` (None if it has no leading std_msgs/Header).

    Both ROS 1 and CDR put the Header first: ROS 1 as (uint32 seq, uint32 sec, uint32 nsec),
    CDR after its 4-byte encapsulation header as (int32 sec, uint32 nanosec). Reading 8 bytes
    spares deserializing whole images or point clouds just to learn their stamps.
    """
    try:
        fields = reader.typestore.fielddefs[msgtype][1]
    except KeyError:
        return None
    if not fields or fields[0][0] != "header":
        return None
    if "std_msgs/msg/Header" not in str(fields[0][1]):
        return None

    def decode(raw: bytes) -> float:
        if not reader.is2:
            sec, nsec = struct.unpack_from("<II", raw, 4)
        else:  # CDR: byte 1 of the encapsulation header is 1 for little endian
            sec, nsec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
        return sec + nsec * 1e-9

    return decode


def stamps_of(
    reader: AnyReader, path: Path, conns: Sequence[Any]
) -> Iterator[tuple[Any, int, float]]:
    """(connection, receive time ns, header stamp s or NaN) for every message of ``conns``."""
    decoders = {c.msgtype: header_stamp_reader(reader, c.msgtype) for c in conns}
    for conn, ts, raw in read(reader, path, conns, deserialize=False):
        dec = decoders[conn.msgtype]
        yield conn, ts, dec(raw) if dec is not None else math.nan
