"""The measurement stream every estimator sees: ordered by stamp, validated, in sensor frames.

Logs store messages in arrival order (the husky IMU arrives ~26 ms after its stamps), so the
stream holds a reorder buffer of ``config.stream.reorder_window`` seconds of stamps and
releases a measurement once a message stamped a window later has arrived. What cannot be put
in order is dropped and counted, never silently reordered:

- ``duplicate``: the same stamp as the sensor's previous message;
- ``backwards``: the sensor's stamps jumped back by more than the window (a clock reset);
- ``late``: older than a measurement already released (arrived more than a window late);
- ``nan_stamp``: a non-finite stamp;
- ``future_stamp``: a stamp more than 60 s after every stamp before it that the next
  messages do not confirm (a corrupt stamp, not a log that jumped).

Each released measurement is then checked once, for every estimator (checks.py: field
groups validated, covariances repaired as robot_localization repairs them, a sensor's
covariance override, the fix status, GNSS positions in local ENU about the datum).

Finally the configured drop windows withhold measurements (``withheld``), which are kept in
``stream.withheld`` for evaluation; a window that withheld nothing (past the log's end, say)
is described in the report under the pseudo-sensor ``(drops)``.

A damaged log does not end the run: what the source could read is delivered, the messages it
lost are counted per sensor and reason (a source that knows says, from ``skipped()``:
``RosbagSource`` counts them ``unreadable``, ``KittiSource`` its ``interpolated`` IMU rows),
and the damage is described in ``stream.errors`` and, in the report, under the pseudo-sensor
``(log)``.
"""

from __future__ import annotations

import heapq
import math
import re
from collections.abc import Iterable, Iterator
from typing import Protocol

from graphloc.config import Config, Datum, StaticTransform
from graphloc.config.models import Drop
from graphloc.counts import Reason
from graphloc.errors import ConfigError, LogError
from graphloc.frames import FrameTree, Transform
from graphloc.measurements import (
    Measurement,
)
from graphloc.sources.checks import MessageChecks, StreamReport

# A stamp this far (s) after every stamp before it is held back until confirmed (see
# Stream._confirmed): longer than any sensor silence the stream should pass as is.
FORWARD_JUMP = 60.0
CONFIRM = 10  # messages in a row after such a jump that confirm it
class Source(Protocol):
    """What the Stream reads: measurements in the log's storage order, plus its index facts."""

    name: str
    count_hint: int  # messages of the configured topics
    start_time: float  # receive time of the log's first message (s), NaN if unknown
    end_time: float
    static_transforms: list[StaticTransform]

    def messages(self) -> Iterator[Measurement]: ...


_DROP = re.compile(r"^\s*([^:\s]+)\s*:\s*(\d+(?:\.\d*)?|\.\d+)\s*-\s*(\d+(?:\.\d*)?|\.\d+)\s*$")


def parse_drop(text: str) -> Drop:
    """``SENSOR:START-END`` (seconds after the log's first message; SENSOR may be '*')."""
    m = _DROP.match(text)
    if not m:
        raise ConfigError(f"'{text}' is not SENSOR:START-END (e.g. gps:200-260, seconds after "
                          "the log starts; '*' withholds every sensor)", key="--drop")
    start, end = float(m.group(2)), float(m.group(3))
    if not end > start:
        raise ConfigError(f"'{text}': the end must come after the start", key="--drop")
    return Drop(sensor=m.group(1), start=start, end=end)


def check_drops(drops: Iterable[Drop], config: Config, given: bool = False
                ) -> tuple[Drop, ...]:
    """``drops`` that name configured sensors, each ending after it starts; an error names
    the configuration's stream.drops, or ``--drop`` for drops ``given`` on the command line
    (or by the caller)."""
    names = {s.name for s in config.sensors}
    path, key = (None, "--drop") if given else (config.source, "stream.drops")
    out = tuple(drops)
    for d in out:
        if d.sensor != "*" and d.sensor not in names:
            raise ConfigError(f"drop names sensor '{d.sensor}', which is not configured "
                              f"(sensors: {', '.join(sorted(names))})", path, key)
        if not d.end > d.start:
            raise ConfigError(f"drop of '{d.sensor}': end {d.end} must be after start "
                              f"{d.start}", path, key)
    return out


class Stream:
    """Measurements of one log in non-decreasing stamp order, validated (see module doc).

    Iterating reads the log from the start each time and resets ``report``, ``withheld`` and
    (unless configured) ``datum``; do not interleave two iterations of one Stream.
    """

    def __init__(self, source: Source, config: Config, drops: Iterable[Drop | str] = ()):
        self.source = source
        self.config = config
        self.window = float(config.stream.reorder_window)
        self.drops = check_drops(config.stream.drops, config) + check_drops(
            (parse_drop(d) if isinstance(d, str) else d for d in drops), config, given=True)
        self._sensors = {s.name: s for s in config.sensors}
        # Log transforms first, then the configuration's: the user's word wins.
        self.frames = FrameTree()
        for st in list(source.static_transforms) + list(config.static_transforms):
            self.frames.add(st.parent, st.child, Transform.from_config(st))
        self.report = StreamReport()
        self.withheld: list[Measurement] = []
        self.datum: Datum | None = config.datum
        self.errors: list[str] = []  # damage of the log, described (see the module doc)
        self._start: float | None = None

    @property
    def name(self) -> str:
        return self.source.name

    @property
    def count_hint(self) -> int:
        """Messages of the configured topics in the log (for progress bars)."""
        return self.source.count_hint

    @property
    def end_time(self) -> float:
        """Receive time of the log's last message (from its index), s."""
        return self.source.end_time

    @property
    def start_time(self) -> float:
        """Stamp of the stream's first measurement: the origin of the drop windows.

        Known before iterating: it reads the log's first reorder window to find it."""
        if self._start is None:
            self._start = self._first_stamp()
        return self._start

    def _first_stamp(self) -> float:
        # The first measurement the reorder buffer releases: the smallest stamp seen before
        # a stamp one window later arrives.
        first, newest = math.inf, -math.inf
        try:
            for m in self.source.messages():
                if not math.isfinite(m.t):
                    continue
                first, newest = min(first, m.t), max(newest, m.t)
                if newest - self.window >= first:
                    break
        except LogError:
            pass  # reported by the iteration proper
        return first if math.isfinite(first) else math.nan

    def _confirmed(self) -> Iterator[Measurement]:
        """The source's messages; those stamped more than FORWARD_JUMP after every stamp
        before them are held back until the log says whether it jumped (CONFIRM of them in
        a row: all go on) or the stamps are corrupt (a message stamped as before arrives:
        the held ones are dropped, ``future_stamp``). Without this a single corrupt stamp
        would make every later message 'late', or an estimator's timer tick through years."""
        newest = -math.inf
        held: list[Measurement] = []
        for m in self._messages():
            t = m.t
            if math.isfinite(t) and newest > -math.inf and t > newest + FORWARD_JUMP:
                held.append(m)
                if len(held) < CONFIRM:
                    continue
                yield from held  # confirmed: the log jumped
                newest = max(x.t for x in held)
                held = []
                continue
            for h in held:
                self.report[h.sensor].read += 1
                self.report.drop(h.sensor, Reason.FUTURE_STAMP)
            held = []
            if math.isfinite(t):
                newest = max(newest, t)
            yield m
        yield from held  # the log ends after a jump: nothing contradicts it

    def _messages(self) -> Iterator[Measurement]:
        """The source's messages; a LogError mid-log ends them (what was read stands)."""
        self.errors = []
        try:
            yield from self.source.messages()
        except LogError as exc:
            self.errors.append(exc.message)
        self.errors = list(getattr(self.source, "errors", [])) + self.errors
        skipped = getattr(self.source, "skipped", None)
        for sensor, reasons in (skipped() if skipped is not None else {}).items():
            for reason, n in reasons.items():
                self.report[sensor].read += n
                self.report[sensor].dropped[reason] = n
        for e in self.errors:
            self.report.issue(StreamReport.LOG, e)

    def __iter__(self) -> Iterator[Measurement]:
        start = self.start_time
        self.report = StreamReport()
        for name in self._sensors:
            self.report[name]  # every configured sensor appears, also with no messages
        self.withheld = []
        self.datum = self.config.datum

        heap: list[tuple[float, int, Measurement]] = []
        last_stamp: dict[str, float] = {}
        released = -math.inf
        newest = -math.inf
        seq = 0

        checks = MessageChecks(self.config, self.report)
        spans = _Spans()
        withheld_by = [0] * len(self.drops)

        def release(m: Measurement) -> Measurement | None:
            out = checks(m)
            self.datum = checks.datum
            if out is None:
                return None
            rel = out.t - start
            spans.add(out.sensor, rel)
            hits = [i for i, d in enumerate(self.drops)
                    if d.start <= rel < d.end and d.sensor in ("*", out.sensor)]
            if hits:
                for i in hits:
                    withheld_by[i] += 1
                self.withheld.append(out)
                self.report.drop(out.sensor, Reason.WITHHELD)
                return None
            self.report[out.sensor].passed += 1
            return out

        for m in self._confirmed():
            counts = self.report[m.sensor]
            counts.read += 1
            t = m.t
            if not math.isfinite(t):
                self.report.drop(m.sensor, Reason.NAN_STAMP)
                continue
            prev = last_stamp.get(m.sensor)
            if prev is not None and t == prev:
                self.report.drop(m.sensor, Reason.DUPLICATE)
                continue
            if prev is not None and t < prev - self.window:
                self.report.drop(m.sensor, Reason.BACKWARDS)
                continue
            if t < released:
                self.report.drop(m.sensor, Reason.LATE)
                continue
            last_stamp[m.sensor] = t
            heapq.heappush(heap, (t, seq, m))
            seq += 1
            newest = max(newest, t)
            while heap and heap[0][0] <= newest - self.window:
                t0, _, m0 = heapq.heappop(heap)
                released = t0
                out = release(m0)
                if out is not None:
                    yield out
        while heap:
            t0, _, m0 = heapq.heappop(heap)
            out = release(m0)
            if out is not None:
                yield out
        for d, n in zip(self.drops, withheld_by, strict=True):
            if n == 0:  # it simulated no outage: say so
                self.report.issue(StreamReport.DROPS, spans.describe(d))


class _Spans:
    """Per sensor, the first and last time (s after the stream's start) of a measurement
    that passed the checks: where a drop window could have withheld some."""

    def __init__(self) -> None:
        self.times: dict[str, tuple[float, float]] = {}

    def add(self, sensor: str, rel: float) -> None:
        first, _ = self.times.get(sensor, (rel, rel))
        self.times[sensor] = (first, rel)

    def _of(self, sensor: str) -> list[tuple[float, float]]:
        return list(self.times.values()) if sensor == "*" else (
            [self.times[sensor]] if sensor in self.times else [])

    def describe(self, d: Drop) -> str:
        window = f"drop window {d.sensor}:{d.start:g}-{d.end:g}"
        spans = self._of(d.sensor)
        who = "the log's measurements" if d.sensor == "*" else f"{d.sensor}'s measurements"
        if not spans:
            return f"{window} withheld nothing: the log has no {d.sensor} measurement" \
                if d.sensor != "*" else f"{window} withheld nothing: the log has none"
        a, b = min(a for a, _ in spans), max(b for _, b in spans)
        return f"{window} withheld nothing: {who} span {a:.1f}-{b:.1f} s after the log's start"
