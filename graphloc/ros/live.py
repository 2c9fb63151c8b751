"""The node's core without ROS: a queue of measurements, fused on a timer, with counts.

robot_localization's ekf_node runs a timer at ``frequency``; each tick it fuses the
measurements queued since the last tick in stamp order, then publishes. ``LiveFilter`` is
that loop with the ROS parts passed in (a transform lookup, the clocks), so it is tested
without a ROS installation and the node (graphloc.ros.node) is only wiring.

Ordering. The estimators take measurements in non-decreasing stamp order. A message stamped
before one already fused (the husky IMU arrives 21-36 ms after its stamp, the wheel odometry
and the fixes within a millisecond) is ``late``: with ``late="fuse"`` (the EKF and UKF) it
is given to the estimator all the same (graphloc's Ekf then corrects without predicting, as
ekf_node does; counted as the issue ``late_fused``), and a tick fuses everything queued,
the way robot_localization does. With ``late="drop"`` (the smoothers, which need stamp
order) a late message is dropped and counted, so a tick fuses only what is in order: the
queue up to the stamp no sensor can still deliver an older message for (``in_order_to``:
per sensor heard and not timed out, its newest stamp, or its longest recent transport delay
before now, if that is later), and everything older than ``reorder_window`` s of stamps
before the newest (the longest a message is held for a sensor slower than its record).
Those nodes also tick at each arrival (``tick_on_arrival``), not only on the timer: an IMU
sample is fused as it lands, and the odometry waits only for the IMU samples stamped
before it. That wait is the floor of the smoothers' latency: the slowest sensor's delay.
``no_wait_for`` names sensors the order does not wait for (``graphloc node --no-wait-for
imu0``): the others are fused as soon as they are in order among themselves, and a message
of such a sensor that lands after a later-stamped one was fused is dropped as ``late``,
counted in the node's diagnostics, unless the estimator takes it still: a smoother's IMU
completes the keyframes made before its samples landed (GraphSmoother.complete_late; the
issue ``late_completed``), so the graph is the stamp-ordered one and only the estimates
published before the samples landed differ (benchmarks/bench_live.py measures the latency,
what is dropped and completed, and how far both estimates lie from the stamp-ordered run's).

Publishing. A tick's estimate is published when its stamp is newer than the last one
published. With ``predict_to_current_time`` (ekf_node's parameter, config.ekf), it is first
carried to the tick's ROS time at its own twist (trajectory.extrapolated), as ekf_node
predicts its filter to the current time at every timer tick; the estimator itself is not
moved, so no message stamped before that time becomes late by it (ekf_node's filter is, and
fuses an older message without predicting). Every tick then publishes while a sensor is
live (heard within its timeout), and a late IMU sample a smoother takes (``no_wait_for``)
reaches a publication in its own tick, not with the next message. Under sim time the tick's
time is the newest /clock (rosbag play: 100 Hz), so two ticks within one step publish once.

Validation is the offline Stream's own (graphloc.sources.checks.validate and the sensor's
covariance override), with the Stream's drop reasons; GNSS fixes get their ENU position about
the configured datum or the first valid fix, as offline.

Frames. Sensor mounts come from the configuration and, live, from tf (/tf_static, /tf).
Nothing is fused until every configured sensor has been heard with its mount known, or
``tf_wait`` seconds after the first message; the estimator is then built on that FrameTree.
A sensor frame first seen later is looked up then; one tf cannot resolve is dropped
(``no_transform``).

Latency: the wall time from a message's arrival in its callback to the publication of the
first estimate stamped at or after it. Messages fused before the first publication (the
start-up, until the heading is known) are not counted: ``first_estimate_s`` says how long
that took, from the first arrival.
"""

from __future__ import annotations

import dataclasses
import heapq
import json
import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from graphloc.config import Config
from graphloc.counts import Reason
from graphloc.errors import ConfigError
from graphloc.estimator import Estimator, make_estimator
from graphloc.frames import FrameTree, Transform
from graphloc.measurements import Measurement
from graphloc.ros.convert import sensor_frames
from graphloc.sources.checks import MessageChecks, StreamReport
from graphloc.timing import Latency
from graphloc.trajectory import State, extrapolated

EstimatorFactory = Callable[[Config, FrameTree], Estimator]
TransformLookup = Callable[[str, str], Transform | None]  # (target, source) -> target<-source

DEFAULT_SENSOR_TIMEOUT = 1.0  # s without a message before a sensor is reported timed out

# What the live nodes (ROS 1 and ROS 2 alike) run; the ROS 2 node takes these from here.
NODE_ESTIMATORS = ("ekf", "ukf", "isam2", "fixed_lag")
# Estimators that take a measurement older than one already fused the way ekf_node does
# (a correction without prediction); the smoothers need stamp order, late ones are dropped.
FUSES_LATE = ("ekf", "ukf")
# Stamp order the smoothers need: hold a measurement at most this long (s of stamps) for a
# sensor whose delay exceeds its recent record (in_order_to holds it as long as needed).
SMOOTHER_REORDER_WINDOW = 0.3
# A sensor's transport delay (arrival minus stamp): the longest of its last messages, and
# a margin for jitter beyond it, plus the longest recent tick: a callback cannot run (and
# stamp its arrival) while a tick holds the interpreter, so a tick delays what lands in it.
DELAY_HISTORY = 60.0  # s of ROS time
DELAY_MARGIN = 0.002  # s
TICK_HISTORY = 50
# A stamp further than this from ROS time at its arrival is on another clock (s).
CLOCK_TOLERANCE = 3600.0


class LongestDelay:
    """The longest of a sensor's delays over the last ``window`` s (a sliding maximum:
    each delay is kept only while no longer one came after it)."""

    def __init__(self, window: float):
        self.window = window
        self._kept: deque[tuple[float, float]] = deque()  # (arrival, delay), delays falling

    def add(self, arrival: float, delay: float) -> None:
        while self._kept and self._kept[-1][1] <= delay:
            self._kept.pop()
        self._kept.append((arrival, delay))
        while self._kept[0][0] < arrival - self.window:
            self._kept.popleft()

    @property
    def longest(self) -> float:
        return self._kept[0][1]


@dataclasses.dataclass(order=True)
class _Queued:
    t: float
    seq: int
    m: Measurement = dataclasses.field(compare=False)
    arrival: float = dataclasses.field(compare=False)  # wall clock (perf_counter), s
    arrival_ros: float = dataclasses.field(compare=False)  # ROS (maybe sim) time, s


class LiveFilter:
    """Queue -> (tick) validate, fuse in stamp order -> the estimate to publish."""

    def __init__(
        self,
        config: Config,
        factory: EstimatorFactory,
        lookup: TransformLookup | None = None,
        reorder_window: float = 0.0,
        late: str = "drop",
        tf_wait: float = 1.0,
        clock: Callable[[], float] = time.perf_counter,
        no_wait_for: Iterable[str] = (),
    ):
        self.config = config
        names = {s.name for s in config.sensors}
        self.no_wait_for = frozenset(no_wait_for)
        unknown = sorted(self.no_wait_for - names)
        if unknown:
            raise ConfigError(f"no sensor named {', '.join(unknown)} (the configuration has "
                              f"{', '.join(sorted(names))})", key="--no-wait-for")
        self.factory = factory
        self.lookup = lookup
        self.window = float(reorder_window)
        if late not in ("drop", "fuse"):
            raise ValueError(f"late must be 'drop' or 'fuse', not {late!r}")
        self.late = late
        self.tf_wait = float(tf_wait)
        self.clock = clock
        self.base_link = config.frames.base_link_frame
        self.report = StreamReport()
        for s in config.sensors:
            self.report[s.name]  # every configured sensor appears, also with no messages
        self.checks = MessageChecks(config, self.report)
        self.frames = FrameTree(config.static_transforms)
        self.estimator: Estimator | None = None
        self._lock = threading.Lock()
        self._queue: list[_Queued] = []
        self._seq = 0
        self._newest = -math.inf
        self._fused = -math.inf  # stamp of the last measurement given to the estimator
        self._last_stamp: dict[str, float] = {}
        self._first_arrival_ros: float | None = None
        self._first_arrival: float | None = None
        self.first_estimate_s: float | None = None  # first arrival -> first publication
        self.last_arrival_ros: dict[str, float] = {}
        self._newest_by_sensor: dict[str, float] = {}
        self._delays: dict[str, LongestDelay] = {}  # s, arrival (ROS) - stamp
        self._clock_pairs: deque[tuple[float, float]] = deque(maxlen=10)  # (wall, ROS)
        self.tick_on_arrival = late == "drop"
        # Publish the estimate carried to the tick's ROS time (the module doc).
        self.predict_to_current_time = config.ekf.predict_to_current_time
        self._tick_lock = threading.Lock()  # one tick at a time (callbacks and timer)
        self._timeouts = {s.name: s.timeout if s.timeout is not None
                          else DEFAULT_SENSOR_TIMEOUT for s in config.sensors}
        # (stamp, arrival, sensor) fused, not yet published
        self._unpublished: deque[tuple[float, float, str]] = deque()
        self.latencies: list[float] = []  # s, arrival -> publication
        self.sensor_latencies: dict[str, list[float]] = {}  # the same, per sensor
        self.published: State | None = None
        self._included_to = math.inf  # the stamp of the estimate the last tick returned
        self.tick_times: list[float] = []  # s of wall time per tick that fused something
        self.errors: list[str] = []  # estimator exceptions, newest last (the node logs them)

    # -- callback side -------------------------------------------------------------------

    def push(self, m: Measurement, arrival: float | None = None,
             arrival_ros: float = math.nan) -> None:
        """Queue one converted message (any thread). ``arrival_ros`` 0: ROS time has not
        started (sim time before the first /clock), taken as unknown."""
        arrival = self.clock() if arrival is None else arrival
        if not arrival_ros > 0.0:
            # (else its delay, arrival minus stamp, would be the stamp's -1.4e9 s, and the
            # sensor never waited for: the husky IMU's first samples then came late)
            arrival_ros = math.nan
        with self._lock:
            self.report[m.sensor].read += 1
            self.last_arrival_ros[m.sensor] = arrival_ros
            if self._first_arrival_ros is None and math.isfinite(arrival_ros):
                self._first_arrival_ros = arrival_ros
            if not math.isfinite(m.t):
                self.report.drop(m.sensor, Reason.NAN_STAMP)
                return
            if abs(arrival_ros - m.t) > CLOCK_TOLERANCE:  # (NaN: ROS time unknown, passes)
                # The estimator would predict across the gap: an EKF's covariance overflows.
                if not self.report[m.sensor].dropped.get(Reason.OFF_CLOCK):
                    self.errors.append(
                        f"{m.sensor}: stamped {arrival_ros - m.t:.0f} s from ROS time, "
                        "dropped: a bag played without --clock and use_sim_time, or a "
                        "sensor's clock not synchronised?")
                self.report.drop(m.sensor, Reason.OFF_CLOCK)
                return
            if self._last_stamp.get(m.sensor) == m.t:
                self.report.drop(m.sensor, Reason.DUPLICATE)
                return
            self._last_stamp[m.sensor] = m.t
            self._newest = max(self._newest, m.t)
            self._newest_by_sensor[m.sensor] = max(self._newest_by_sensor.get(m.sensor,
                                                                            -math.inf), m.t)
            if self._first_arrival is None:
                self._first_arrival = arrival
            if math.isfinite(arrival_ros):
                self._delays.setdefault(m.sensor, LongestDelay(DELAY_HISTORY)).add(
                    arrival_ros, arrival_ros - m.t)
                if not self._clock_pairs or arrival - self._clock_pairs[-1][0] >= 0.5:
                    self._clock_pairs.append((arrival, arrival_ros))
            heapq.heappush(self._queue, _Queued(m.t, self._seq, m, arrival, arrival_ros))
            self._seq += 1

    def drop(self, sensor: str, reason: Reason) -> None:
        """Count a message the callback could not convert (any thread)."""
        with self._lock:
            self.report[sensor].read += 1
            self.report.drop(sensor, reason)

    # -- timer side ----------------------------------------------------------------------

    def _resolve(self, frame: str) -> bool:
        """Is ``frame`` connected to base_link (configuration first, then tf)?"""
        frame = frame.lstrip("/")
        if frame in ("", self.base_link):
            return True
        if self.frames.has(frame):
            try:
                self.frames.lookup(self.base_link, frame)
                return True
            except ConfigError:
                pass
        if self.lookup is None:
            return False
        tf = self.lookup(self.base_link, frame)
        if tf is None:
            return False
        self.frames.add(self.base_link, frame, tf)
        return True

    def _ready(self, now_ros: float) -> bool:
        """Build the estimator now? Every sensor heard with its mount known, or tf_wait."""
        heard = {q.m.sensor for q in self._queue}
        resolved = all(self._resolve(f) for q in self._queue for f in sensor_frames(q.m))
        if resolved and heard >= set(self.checks.sensors):
            return True
        first = self._first_arrival_ros
        return first is not None and now_ros - first >= self.tf_wait

    def next_due(self) -> float | None:
        """The ROS time at which the oldest queued message will be in stamp order with no
        further arrival; None: nothing held for order, or only an arrival can release it.
        A node ticks then, not only on its timer. The rule is in_order_to's, in time: a
        sensor not yet past the message's stamp stops holding it when its longest delay
        (and the margin) has passed since that stamp, or when it times out."""
        with self._lock:
            if self.late != "drop" or not self._queue or self.estimator is None:
                return None
            head, margin = self._queue[0].t, self._margin()
            due = -math.inf
            for name, newest in self._waited_for():
                if newest >= head:
                    continue
                candidates = [self.last_arrival_ros.get(name, math.nan) + self._timeouts.get(
                    name, DEFAULT_SENSOR_TIMEOUT)]  # (nan: no arrival with a ROS time)
                delays = self._delays.get(name)
                if delays is not None:
                    candidates.append(head + delays.longest + margin)
                finite = [c for c in candidates if math.isfinite(c)]
                if not finite:
                    return None  # only its next message can release the head
                due = max(due, min(finite))
            # (1 us late: at exactly that time rounding could keep it held one spin more)
            return due + 1e-6 if math.isfinite(due) else None

    def _waited_for(self) -> Iterator[tuple[str, float]]:
        """(sensor, its newest stamp) of each sensor heard that stamp order waits for: not
        those of ``no_wait_for``, whose late messages are dropped instead."""
        return ((name, newest) for name, newest in self._newest_by_sensor.items()
                if name not in self.no_wait_for)

    def _margin(self) -> float:
        """s of ROS time added to each sensor's longest delay: jitter, and the longest of
        the recent ticks (wall time, turned into ROS time at the rate it runs: a bag played
        at 4x runs it 4x as fast)."""
        ticks = self.tick_times[-TICK_HISTORY:]
        return DELAY_MARGIN + (max(ticks) * self._ros_rate() if ticks else 0.0)

    def _ros_rate(self) -> float:
        """ROS seconds per wall second, from the arrivals (1 until two are 0.5 s apart)."""
        if len(self._clock_pairs) < 2:
            return 1.0
        (w0, r0), (w1, r1) = self._clock_pairs[0], self._clock_pairs[-1]
        return (r1 - r0) / (w1 - w0) if w1 - w0 > 0.5 and r1 > r0 else 1.0

    def in_order_to(self, now_ros: float) -> float:
        """The stamp up to which no sensor can still deliver an older message: per sensor
        heard and not timed out, its newest stamp or, if later, ``now_ros`` minus its
        longest recent delay (and a margin). Call with the queue's lock held."""
        mark, margin = math.inf, self._margin()
        for name, newest in self._waited_for():
            last = self.last_arrival_ros.get(name, math.nan)
            if now_ros - last > self._timeouts.get(name, DEFAULT_SENSOR_TIMEOUT):
                continue  # silent: nothing to wait for (math.nan compares False: waited)
            delays = self._delays.get(name)
            if delays is not None and math.isfinite(now_ros):
                newest = max(newest, now_ros - delays.longest - margin)
            mark = min(mark, newest)
        return mark

    def tick(self, now_ros: float = math.inf) -> State | None:
        """Fuse what is due; the estimate to publish, if there is a new one."""
        with self._tick_lock:
            return self._tick(now_ros)

    def _tick(self, now_ros: float) -> State | None:
        with self._lock:
            if self.estimator is None:
                if not self._queue or not self._ready(now_ros):
                    return None
                self.estimator = self.factory(self.config, self.frames)
                complete = getattr(self.estimator, "complete_late", None)
                if complete is not None and self.no_wait_for:
                    complete(self.no_wait_for)  # late IMU samples complete their keyframe
            due: list[_Queued] = []
            # Everything (the EKF's way, window 0), or what is in stamp order (module doc).
            upto = self._newest - self.window
            if self.late == "drop":
                upto = max(upto, min(self.in_order_to(now_ros), self._newest))
            while self._queue and self._queue[0].t <= upto:
                due.append(heapq.heappop(self._queue))
            # Carried to now while a sensor is live (not past its timeout), as ekf_node
            # predicts at every timer tick; not on and on at the last twist after they stop.
            predicting = self.predict_to_current_time and math.isfinite(now_ros) and any(
                now_ros - last <= self._timeouts.get(name, DEFAULT_SENSOR_TIMEOUT)
                for name, last in self.last_arrival_ros.items())
        # An estimator with its own timer (graphloc's Ekf replays ekf_node's on the stamps)
        # may offer advance(t): run its ticks due by now rather than wait for the next stamp.
        advance = getattr(self.estimator, "advance", None)
        if due or advance is not None:
            start = self.clock()
            for q in due:
                try:
                    self._fuse(q)
                except Exception as exc:  # noqa: BLE001 - one bad measurement must not stop it
                    self.report.drop(q.m.sensor, Reason.ESTIMATOR_ERROR)
                    self.errors.append(
                        f"{q.m.sensor} t={q.t:.3f}: {type(exc).__name__}: {exc}")
            if advance is not None and math.isfinite(now_ros):
                advance(now_ros)
            self.tick_times.append(self.clock() - start)
        elif not predicting:
            return None
        estimate = self.estimator.estimate()
        state = extrapolated(estimate, now_ros) if estimate is not None and predicting \
            else estimate
        if state is None or (self.published is not None and state.t <= self.published.t):
            return None
        assert estimate is not None
        self._included_to = estimate.t
        return state

    def _fuse(self, q: _Queued) -> None:
        m = q.m
        late = m.t < self._fused
        dropping = late and self.late == "drop"
        completes = dropping and m.sensor in self.no_wait_for and self._takes_late(m)
        if dropping and not completes:
            self.report.drop(m.sensor, Reason.LATE)
            return
        if not all(self._resolve(f) for f in sensor_frames(m)):
            self.report.drop(m.sensor, Reason.NO_TRANSFORM)
            return
        out = self.checks(m)
        if out is None:
            return
        assert self.estimator is not None
        self.estimator.process(out)
        self.report[m.sensor].passed += 1
        if completes:  # into the interval it belongs to, as in stamp order
            self.report.issue(m.sensor, "late_completed")
        elif late:
            self.report.issue(m.sensor, "late_fused")
        self._fused = max(self._fused, m.t)
        self._unpublished.append((m.t, q.arrival, m.sensor))

    def _takes_late(self, m: Measurement) -> bool:
        """Does the estimator complete an earlier keyframe with late ``m`` (the smoothers,
        an IMU not waited for: GraphSmoother.takes_late)?"""
        takes = getattr(self.estimator, "takes_late", None)
        return takes is not None and bool(takes(m))

    def mark_published(self, state: State, wall: float | None = None) -> None:
        """The node published ``state``: the latency of every measurement it includes."""
        wall = self.clock() if wall is None else wall
        start_up = self.published is None  # (not latency: its own figure)
        if start_up and self._first_arrival is not None:
            self.first_estimate_s = wall - self._first_arrival
        self.published = state
        # What the estimate includes: the messages fused up to its own stamp, not the time
        # it was carried to (an EKF holds what its timer has not reached yet).
        included = min(state.t, self._included_to)
        while self._unpublished and self._unpublished[0][0] <= included:
            _, arrival, sensor = self._unpublished.popleft()
            if not start_up:
                self.latencies.append(wall - arrival)
                self.sensor_latencies.setdefault(sensor, []).append(wall - arrival)

    # -- reporting -----------------------------------------------------------------------

    def latency(self) -> Latency:
        """Arrival to publish, per measurement published."""
        return Latency.of(self.latencies)

    def summary(self, now_ros: float) -> dict[str, Any]:
        """What a node's summary says of its filter: status(), the last published state
        and the mean tick time."""
        st = self.published
        out = {**self.status(now_ros), "final": None if st is None else {
            "t": st.t, "position": [float(v) for v in st.position],
            "orientation": [float(v) for v in st.orientation]}}
        if self.tick_times:
            out["tick_ms_mean"] = 1e3 * sum(self.tick_times) / len(self.tick_times)
        return out

    def status(self, now_ros: float) -> dict[str, Any]:
        """What the diagnostics topic shows: per sensor counts, timeouts, and latency."""
        sensors = {}
        with self._lock:
            counts = self.report.to_dict()
            arrivals = dict(self.last_arrival_ros)
            queued = len(self._queue)
        for s in self.config.sensors:
            timeout = self._timeouts[s.name]
            last = arrivals.get(s.name)
            age = None if last is None or not math.isfinite(last) else now_ros - last
            sensors[s.name] = {
                "topic": s.topic,
                **counts.get(s.name, {}),
                "latency": Latency.of(self.sensor_latencies.get(s.name, [])).to_dict(),
                "age_s": age,
                "timeout_s": timeout,
                "timed_out": age is None or age > timeout,
            }
        return {
            "initialized": self.estimator is not None,
            "queued": queued,
            "sensors": sensors,
            "latency": self.latency().to_dict(),
            "first_estimate_s": self.first_estimate_s,
            "datum": None if self.checks.datum is None else self.checks.datum.model_dump(),
        }


def sensor_names(option: str) -> tuple[str, ...]:
    """A comma-separated option's sensor names (``--no-wait-for imu0,imu1``)."""
    return tuple(n.strip() for n in option.split(",") if n.strip())


def check_live_estimator(name: str) -> None:
    """A node runs one of NODE_ESTIMATORS (checked before it joins ROS), or a ConfigError."""
    if name not in NODE_ESTIMATORS:
        raise ConfigError(f"unknown live estimator '{name}'; choose from "
                          f"{', '.join(NODE_ESTIMATORS)}", key="--estimator")


_ROS_NAME = re.compile(r"^(~/|[~/])?[A-Za-z_][A-Za-z0-9_/]*$")  # ROS 1 and 2 names alike


def live_filter_for(config: Config, estimator: str, reorder_window: float | None = None,
                    tf_wait: float = 1.0, factory: EstimatorFactory | None = None,
                    no_wait_for: Iterable[str] = ()) -> LiveFilter:
    """The LiveFilter a node runs for ``estimator``: late measurements fused (EKF) or held
    ``SMOOTHER_REORDER_WINDOW`` and dropped when still late (smoothers); ``no_wait_for``:
    sensors the smoothers' stamp order does not wait for (the module docstring)."""
    if factory is None:
        check_live_estimator(estimator)
    if reorder_window is not None and not 0 <= reorder_window < math.inf:
        # (NaN held every message for good: nothing was ever fused, without a word)
        raise ConfigError(f"must be a number of seconds >= 0, not {reorder_window}",
                          key="--reorder-window")
    for i, sensor in enumerate(config.sensors):
        if not _ROS_NAME.match(sensor.topic) or "//" in sensor.topic:
            # (rospy logged FATAL and ran on without the sensor; Cyclone raised)
            raise ConfigError(f"'{sensor.topic}' is no ROS topic name (letters, digits, _ "
                              "and /, not starting with a digit)", config.source,
                              f"sensors.{i}.topic")
    late = "fuse" if estimator in FUSES_LATE else "drop"
    if factory is None:
        def factory(cfg: Config, frames: FrameTree) -> Estimator:
            if late == "drop":
                cfg = live_smoother_config(cfg)
            return make_estimator(estimator, cfg, frames)
    if no_wait_for and late == "fuse":
        raise ConfigError(f"{estimator} fuses a late message as ekf_node does and waits for no "
                          "sensor: the option is for the smoothers", key="--no-wait-for")
    if reorder_window is None:
        reorder_window = 0.0 if late == "fuse" else SMOOTHER_REORDER_WINDOW
    return LiveFilter(config, factory, reorder_window=reorder_window, late=late,
                      tf_wait=tf_wait, no_wait_for=no_wait_for)


def live_smoother_config(config: Config) -> Config:
    """A node publishes online estimates only: no smoothed covariances, whose marginal of
    each state leaving fixed_lag's window walks the Bayes tree on the update's path (its
    tick p99 on husky_bag1: 10-13 ms with them, 3-5 ms without; the estimates published
    are the same)."""
    return config.model_copy(update={"graph": config.graph.model_copy(
        update={"smoothed_covariances": False})})


def print_node_summary(estimator: str, summary: dict[str, Any]) -> dict[str, Any]:
    """A node's last words on stdout (the tests read them): its latency and its summary
    as one JSON line. Returns the summary."""
    lat = summary["latency"]
    if lat["count"]:
        print(f"graphloc node {estimator}: latency p50 {lat['p50_ms']:.2f} ms, p99 "
              f"{lat['p99_ms']:.2f} ms over {lat['count']} measurements", flush=True)
    print("GRAPHLOC_NODE_SUMMARY " + json.dumps(summary, default=str), flush=True)
    return summary
