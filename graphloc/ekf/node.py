"""``Ekf`` and ``Ukf``: robot_localization's ekf_node and ukf_node, replayed on an offline
measurement stream. Both are one ``FilterNode`` (robot_localization's RosFilter: the timer,
the queue, the sensor preparation) around a different core: filter.Filter or
ukf.UnscentedFilter.

ekf_node queues incoming measurements and works through them on a timer (``frequency``):
at each tick it processes, in stamp order, every queued measurement stamped up to the tick
time, then publishes the state stamped with the filter's last measurement time. A tick
with an empty queue predicts up to the tick time once the filter has been silent for
``sensor_timeout``. Offline, a measurement "arrives" at its stamp: it is prepared (frames,
lever arms from the filter's current rates) when the stream delivers it and fused at the
first tick at or after its stamp.

Per measurement (filter_base's processMeasurement, processing.py): the first one initializes
the fields it measures; later ones predict to their stamp when it is ahead of the filter
(dt > 0), and one older than the filter is corrected without prediction (time does not move
back). With GNSS the heading is aligned first (heading.py). This module is the node's timer,
queue and publication; FilterNode is made of those and the two parts named.

One speed-up departs from ekf_node's letter, not its answers: the parts of one message
(an IMU's orientation, rates and acceleration) that no gate can reject are fused in one
stacked update. With a selection H and independent noise that equals fusing them in turn
(tests/ekf/test_filter.py checks it); with a finite threshold they go one by one. The
commonest message, an IMU's ungated rates and accelerations, comes stacked from the sensor
models (fastpath.DirectImu) once the filter is initialized. The UKF on
robot_localization's letter does not stack: there the first update after a prediction uses
the predicted sigma points and the next ones regenerate them, so the order of the parts
matters (ukf.py).
"""

from __future__ import annotations

import heapq
import math
from typing import Any

import numpy as np

from graphloc.config import Config
from graphloc.counts import Reason
from graphloc.ekf.fastpath import StackedParts
from graphloc.ekf.filter import ROLL, VX, Filter, N, augmented_states
from graphloc.ekf.heading import HeadingAligner, HeadingSteps
from graphloc.ekf.processing import MeasurementSteps, SensorStats, Update
from graphloc.ekf.rts import RtsHistory
from graphloc.ekf.sensors import SensorModels
from graphloc.ekf.ukf import UnscentedFilter
from graphloc.frames import FrameTree, rpy_to_quat
from graphloc.measurements import Measurement
from graphloc.trajectory import State, Trajectory


class FilterNode(HeadingSteps, MeasurementSteps):
    """robot_localization's node around a 15-state filter core (``rts=True``: plus an RTS
    smoother, which needs the core's Jacobians: the EKF's). ``stack``: fuse the ungated
    parts of a message in one update (see the module docstring)."""

    def __init__(self, config: Config, frames: FrameTree, core: Filter, name: str,
                 rts: bool = False, keep_history: bool = True, stack: bool = True):
        self.name = name
        # The published states, for trajectory() and finish(): ~2 kB each at the timer rate
        # (views of x and P). ekf_rts needs them (its backward pass); a plain one need not.
        self.keep_history = keep_history or rts
        self.config = config
        ekf = config.ekf
        self.filter = core
        self._stack = stack
        self.models = SensorModels(config, frames, self._skip, core.biases, core.offsets)
        self.heading = HeadingAligner(config, config.graph.heading_baseline)
        self.withheld_before_heading = 0  # published states held back: heading unknown
        self.period = 1.0 / ekf.frequency
        self.sensor_timeout = ekf.timeout
        self._queue: list[tuple[float, int, list[Update]]] = []  # (stamp, seq, updates)
        self._seq = 0
        self._messages = 0
        self._stacked = StackedParts()  # a message's ungated parts as one update (fastpath)
        self._t0: float | None = None
        self._k = 0  # next tick: t0 + k * period
        self._last_published = -math.inf
        self._states: list[State] = []
        self._published = 0
        # (compact: only F's non-identity entries of the 15; with augmented states, F whole)
        self._history = RtsHistory(ekf.Q, compact=core.n == N) if rts else None
        self._nodes: list[int] = []  # RTS node of each published state
        self._finished: Trajectory | None = None
        self.ticks = 0
        self.timeout_predictions = 0
        self.stats = {s.name: SensorStats(timeout=s.timeout if s.timeout is not None
                                          else self.sensor_timeout)
                      for s in config.sensors}

    # -- the Estimator interface ---------------------------------------------------------------
    def process(self, m: Measurement) -> State | None:
        """Queue m; run the timer ticks that fall before its stamp. The newest published
        state, if a tick published one."""
        if self._t0 is None:
            self._t0 = m.t
        out = None
        if not self.filter.initialized and not self._queue:
            # Nothing to do before the first measurement: skip idle ticks in one go.
            self._k = max(self._k, math.ceil((m.t - self._t0) / self.period - 1e-9))
        t = m.t
        while self._t0 + self._k * self.period < t:  # the next tick comes before m
            out = self._tick() or out
        st = self._stats(m.sensor)
        st.messages += 1
        last = st.last_stamp
        if last is None:
            st.last_stamp = t
        else:
            if t - last > st.longest_silence:
                st.longest_silence = t - last
            if t > last:
                st.last_stamp = t
        self._messages += 1
        if self.heading.active:
            self._align(m)
        # all parts of a message carry its stamp: one queue entry for them all
        stacked = (self.models.stacked_imu(m, self.filter.x)
                   if self.filter.initialized and self._stack else None)
        if stacked is not None:
            updates: list[Update] = [(stacked, None)]
        else:
            parts = self.models.parts(m, self.filter.x)
            if self.heading.active:
                self._start_offset(m)
            if not parts:
                return out
            updates = self._updates(parts)
        heapq.heappush(self._queue, (t, self._seq, updates))
        self._seq += 1
        return out

    def advance(self, t: float) -> State | None:
        """Run the timer ticks due by ``t`` (a live node's clock) without waiting for the
        next message, as ekf_node's timer fires on wall or sim time. The newest published
        state, if a tick published one. Offline streams never need it."""
        if self._t0 is None:
            return None
        out = None
        while self._tick_time() <= t:
            out = self._tick() or out
        return out

    def estimate(self) -> State | None:
        return self._state() if self.filter.initialized else None

    def finish(self) -> Trajectory:
        """Run the ticks that fuse what is still queued; the filtered trajectory, or the
        RTS-smoothed one at the same stamps."""
        if self._finished is not None:
            return self._finished
        while self._queue:
            self._tick()
        if self._history is None or not self._states:
            self._finished = _trajectory(self._states)
            return self._finished
        self._history.close(self.filter.x, self.filter.P)
        xs, ps = self._history.smooth()
        self._finished = _trajectory(
            [self._make_state(s.t, xs[k], ps[k]) for s, k in zip(self._states, self._nodes,
                                                                  strict=True)])
        return self._finished

    def trajectory(self) -> Trajectory:
        """The filtered (published) history so far."""
        return _trajectory(self._states)

    def _stats(self, sensor: str) -> SensorStats:
        st = self.stats.get(sensor)
        if st is None:  # a sensor the configuration does not have
            st = self.stats[sensor] = SensorStats(timeout=self.sensor_timeout)
        return st

    def _skip(self, sensor: str, reason: Reason) -> None:
        self._stats(sensor).skip(reason)

    def summary(self) -> dict[str, Any]:
        sensors = {}
        for name, st in self.stats.items():
            sensors[name] = {
                **st.to_dict(),
                "nan_fields_dropped": st.nan_fields_dropped,
                "older_than_filter": st.older_than_filter,
                "timeout_ticks": st.timeout_ticks,
                "timeout": st.timeout,
                "longest_silence": st.longest_silence,
            }
            if st.innovations is not None:
                sensors[name]["innovations"] = st.innovations.to_dict()
        return {
            "estimator": self.name,
            "ticks": self.ticks,
            "published": self._published,
            "timeout_predictions": self.timeout_predictions,
            "smoother_nodes": 0 if self._history is None else len(self._history),
            "alignment": self._alignment_summary(),
            "warnings": [w for name, st in self.stats.items() if st.innovations is not None
                         and (w := st.innovations.warning(name))],
            "withheld_before_heading": self.withheld_before_heading,
            "sensors": sensors,
            "gnss_bias": {} if self.filter.biases is None else self.filter.biases.summary(),
            **self.filter.summary(),
        }

    def _alignment_summary(self) -> dict:
        f = self.filter
        if f.offsets is None:
            return {}
        if f.initialized:
            f.offsets.record(f.time, f.x, f.P, last=True)
        return f.offsets.summary()

    # -- ekf_node's timer -------------------------------------------------------------------------
    def _tick_time(self) -> float:
        return self._t0 + self._k * self.period  # type: ignore[operator]

    def _tick(self) -> State | None:
        now = self._tick_time()
        self._k += 1
        self.ticks += 1
        f = self.filter
        q = self._queue
        if q:
            process = self._process
            while q and q[0][0] <= now:
                for update, parts in heapq.heappop(q)[2]:
                    process(update, parts)
        elif f.initialized and now - f.time >= self.sensor_timeout:
            self._predict(now - f.time)
            f.time = now
            self.timeout_predictions += 1
        for st in self.stats.values():
            last = st.last_stamp if st.last_stamp is not None else self._t0
            if now - last > st.timeout:  # type: ignore[operator]
                st.timeout_ticks += 1
                st.longest_silence = max(st.longest_silence, now - last)  # type: ignore[operator]
        # ekf_node does not republish a stamp it has already published.
        if f.initialized and f.time > self._last_published and not self.heading.heading_known:
            self.withheld_before_heading += 1  # no made-up heading goes out
            self._last_published = f.time
        elif f.initialized and f.time > self._last_published:
            state = self._state()
            self._last_published = f.time
            self._published += 1
            if self.keep_history:
                self._states.append(state)
            if self._history is not None:
                self._nodes.append(self._history.current)
            return state
        return None

    # -- output -----------------------------------------------------------------------------------
    def _state(self) -> State:
        return self._make_state(self.filter.time, self.filter.x, self.filter.P)

    @staticmethod
    def _make_state(t: float, x: np.ndarray, p: np.ndarray) -> State:
        roll, pitch, yaw = x[ROLL:VX].tolist()
        return State(
            t=float(t),
            # Views: the filter replaces x and P at every step, never writes into them.
            position=x[:3],
            orientation=rpy_to_quat(roll, pitch, yaw),
            linear_velocity=x[VX:VX + 3],
            angular_velocity=x[VX + 3:VX + 6],
            pose_covariance=p[:6, :6],
            twist_covariance=p[VX:VX + 6, VX:VX + 6],
        )


class Ekf(FilterNode):
    """The robot_localization-style 15-state EKF (``rts=True``: plus an RTS smoother)."""

    def __init__(self, config: Config, frames: FrameTree, rts: bool = False,
                 keep_history: bool = True):
        ekf = config.ekf
        initial = None if ekf.initial_state is None else np.array(ekf.initial_state)
        core = Filter(ekf.Q, ekf.P0, initial, ekf.dynamic_process_noise_covariance,
                      *augmented_states(config))
        super().__init__(config, frames, core, "ekf_rts" if rts else "ekf", rts=rts,
                         keep_history=keep_history)


class Ukf(FilterNode):
    """robot_localization's UKF (ukf_node): the EKF's node and sensor models, the unscented
    core (ukf.py) with ``alpha``, ``kappa``, ``beta`` from the configuration."""

    filter: UnscentedFilter  # (the core it makes: FilterNode's is any Filter)

    def __init__(self, config: Config, frames: FrameTree, keep_history: bool = True):
        ekf = config.ekf
        initial = None if ekf.initial_state is None else np.array(ekf.initial_state)
        biases, offsets = augmented_states(config)
        core = UnscentedFilter(ekf.Q, ekf.P0, initial, ekf.dynamic_process_noise_covariance,
                               ekf.alpha, ekf.kappa, ekf.beta, letter=ekf.ukf_letter,
                               gnss_biases=biases, yaw_offsets=offsets)
        super().__init__(config, frames, core, "ukf", keep_history=keep_history,
                         stack=not ekf.ukf_letter)

    def _predict(self, dt: float) -> None:
        """While the heading is made up (heading.py: GNSS aligns it, nothing is published
        until then) its variance grows without bound, and through the sigma points it would
        bend the mean (E[cos yaw] ~ 1 - var/2: past 1 rad^2 the position runs backwards and
        the gate then locks the fixes out that would align it). Until then the prediction
        is the EKF's linearized one; the alignment resets yaw and position anyway."""
        self.filter.linearized = not self.heading.heading_known
        super()._predict(dt)


def _trajectory(states: list[State]) -> Trajectory:
    """Trajectory.from_states(states) for the EKF's states, which all carry a pose covariance:
    np.array over a list of equal-shape arrays copies them in one pass, ~3x faster than the
    np.stack there (~1 us per state on the KITTI drive). The same arrays, bit for bit
    (tests/ekf/test_ekf.py compares them)."""
    if not states:
        return Trajectory.empty()
    return Trajectory(
        t=np.array([s.t for s in states], dtype=float),
        position=np.array([s.position for s in states], dtype=float),
        orientation=np.array([s.orientation for s in states], dtype=float),
        linear_velocity=np.array([s.linear_velocity for s in states], dtype=float),
        angular_velocity=np.array([s.angular_velocity for s in states], dtype=float),
        pose_covariance=np.array([s.pose_covariance for s in states], dtype=float),
    )
