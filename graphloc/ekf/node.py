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

Per measurement (filter_base's processMeasurement): the first one initializes the fields
it measures; later ones predict to their stamp when it is ahead of the filter (dt > 0),
and one older than the filter is corrected without prediction (time does not move back).

One speed-up departs from ekf_node's letter, not its answers: the parts of one message
(an IMU's orientation, rates and acceleration) that no gate can reject are fused in one
stacked update. With a selection H and independent noise that equals fusing them in turn
(tests/ekf/test_filter.py checks it); with a finite threshold they go one by one. The
commonest message, an IMU's ungated rates and accelerations, comes stacked from the sensor
models (SensorModels.stacked_imu) once the filter is initialized. The UKF on
robot_localization's letter does not stack: there the first update after a prediction uses
the predicted sigma points and the next ones regenerate them, so the order of the parts
matters (ukf.py).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graphloc.config import Config
from graphloc.diagnostics import NisStats
from graphloc.ekf.filter import ROLL, VX, YAW, Filter
from graphloc.ekf.heading import HeadingAligner
from graphloc.ekf.rts import RtsHistory
from graphloc.ekf.sensors import TWO_D_FIELDS, Part, SensorModels, stack
from graphloc.ekf.ukf import UnscentedFilter
from graphloc.frames import FrameTree
from graphloc.measurements import Gnss, Imu, Measurement
from graphloc.trajectory import State, Trajectory

_MAX_DELTA = 100000.0  # filter_base::validateDelta: an absurd dt becomes 0.01 s


# One update (a part, or parts of a message stacked), and the parts it is made of: fused one
# by one if the filter is not initialized or some value is NaN/Inf. None: known to be clean.
_Update = tuple[Part, list[Part] | None]


def rpy_quaternion(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll), as tf2's setRPY."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = [sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy]
    if q[3] < 0:  # (the sign on floats: one array, not two)
        q = [-q[0], -q[1], -q[2], -q[3]]
    return np.array(q)


@dataclass(slots=True)
class SensorStats:
    timeout: float
    messages: int = 0
    fused: int = 0
    rejected: int = 0
    nan_fields_dropped: int = 0
    older_than_filter: int = 0
    timeout_ticks: int = 0
    longest_silence: float = 0.0
    last_stamp: float | None = None
    by_part: dict[str, int] = field(default_factory=dict)
    innovations: NisStats | None = None  # GNSS fixes' NIS (diagnostics)
    rejecting_since: float | None = None  # the gate's first rejection of a run of them
    reacquired: int = 0  # fixes let in after the gate rejected all for too long


class FilterNode:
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
        self.models = SensorModels(config, frames)
        self.heading = HeadingAligner(config, config.graph.heading_baseline)
        for name in self.heading.filters:
            self.models.yaw_offsets[name] = None
        self.withheld_before_heading = 0  # published states held back: heading unknown
        self.period = 1.0 / ekf.frequency
        self.sensor_timeout = ekf.timeout
        self._queue: list[tuple[float, int, list[_Update]]] = []  # (stamp, seq, updates)
        self._seq = 0
        self._messages = 0
        self._joint_cache: dict[tuple[int, ...], tuple[list[np.ndarray], Part]] = {}
        self._t0: float | None = None
        self._k = 0  # next tick: t0 + k * period
        self._last_published = -math.inf
        self._states: list[State] = []
        self._published = 0
        self._history = RtsHistory(ekf.Q, compact=True) if rts else None
        self._nodes: list[int] = []  # RTS node of each published state
        self._finished: Trajectory | None = None
        self.ticks = 0
        self.timeout_predictions = 0
        self.stats = {s.name: SensorStats(s.timeout if s.timeout is not None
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
        st = self.stats.get(m.sensor)
        if st is None:
            st = self.stats[m.sensor] = SensorStats(self.sensor_timeout)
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
            updates: list[_Update] = [(stacked, None)]
        else:
            parts = self.models.parts(m, self.filter.x)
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

    def summary(self) -> dict[str, Any]:
        sensors = {}
        for name, st in self.stats.items():
            sensors[name] = {
                "messages": st.messages,
                "fused": st.fused,
                "rejected_by_gate": st.rejected,
                "nan_fields_dropped": st.nan_fields_dropped,
                "older_than_filter": st.older_than_filter,
                "timeout_ticks": st.timeout_ticks,
                "timeout": st.timeout,
                "longest_silence": st.longest_silence,
                "fused_by_part": dict(st.by_part),
                "skipped": dict(self.models.skipped.get(name, {})),
            }
            if st.innovations is not None:
                sensors[name]["innovations"] = st.innovations.to_dict()
                sensors[name]["let_in_after_gate_rejected_all"] = st.reacquired
        return {
            "estimator": self.name,
            "ticks": self.ticks,
            "published": self._published,
            "timeout_predictions": self.timeout_predictions,
            "smoother_nodes": 0 if self._history is None else len(self._history),
            "alignment": self.heading.summary(),
            "warnings": [w for name, st in self.stats.items() if st.innovations is not None
                         and (w := st.innovations.warning(name))],
            "withheld_before_heading": self.withheld_before_heading,
            "sensors": sensors,
            **self.filter.summary(),
        }

    def _align(self, m: Measurement) -> None:
        """Heading alignment (ekf.heading): an aligned IMU's yaw goes in offset by the
        current estimate; a fix feeds the track, which sets the yaw the first time."""
        h = self.heading
        if type(m) is Imu and m.sensor in h.filters:
            self.models.yaw_offsets[m.sensor] = h.offset(m.sensor, m.t)
        elif type(m) is Gnss and m.position is not None:
            f = self.filter
            if f.initialized and not self._passes_gate(m):
                return  # the gate will reject it: no track through a jump
            arm = self._antenna_arm(m)
            w, c, s = f.x[VX + 5], math.cos(f.x[YAW]), math.sin(f.x[YAW])
            lever = (-w * arm[1], w * arm[0])  # w x arm (yaw rate only), base_link
            track = h.on_fix(m.t, m.position, m.covariance, bool(f.x[VX] < 0.0),
                             self.models.source_yaw, np.array([c * lever[0] - s * lever[1],
                                                               s * lever[0] + c * lever[1]]))
            if track is not None and not h.heading_known and f.initialized:
                # The heading is known at last: yaw, and the horizontal position the filter
                # reached with a made-up one, start again from the track (its newest fix,
                # smoothed; base_link a lever arm behind the antenna).
                f.reset_state(YAW, track.yaw, max(track.yaw_sigma, 0.05) ** 2)
                arm = self._antenna_arm(m)
                c, s = math.cos(track.yaw), math.sin(track.yaw)
                base = track.position[:2] - np.array([c * arm[0] - s * arm[1],
                                                      s * arm[0] + c * arm[1]])
                for i in (0, 1):
                    f.reset_state(i, float(base[i]), float(m.covariance[i, i]))
                h.heading_known = True

    def _antenna_arm(self, m: Gnss) -> np.ndarray:
        frame = (self.config.sensor(m.sensor).frame or m.frame_id).lstrip("/")
        return self.models.mount(self.models.base, frame or self.models.base).translation

    def _reacquire(self, update: Part, st: SensorStats) -> bool:
        """After the gate rejected every fix for gnss_gate_reacquire s, the next goes in."""
        wait = self.config.ekf.gnss_gate_reacquire
        if wait is None:
            return False
        if st.rejecting_since is None:
            st.rejecting_since = update.t
            return False
        if update.t - st.rejecting_since < wait:
            return False
        self.filter.correct(update.idx, update.z, update.R, math.inf, update.angle_pos,
                            update.lever)
        st.reacquired += 1
        st.rejecting_since = None
        return True

    def _passes_gate(self, m: Gnss) -> bool:
        """The fix's horizontal position against the filter's, moved on to its stamp, as the
        sensor's gate will judge it at the tick (lever arm left out: a heading aid)."""
        threshold = self.config.sensor(m.sensor).pose_rejection_threshold
        if not math.isfinite(threshold):
            return True
        x, p = self.filter.x, self.filter.P
        dt = max(m.t - self.filter.time, 0.0)
        c, s = math.cos(x[YAW]), math.sin(x[YAW])
        vx, vy = x[VX], x[VX + 1]
        d = m.position[:2] - (x[:2] + dt * np.array([c * vx - s * vy, s * vx + c * vy]))
        cov = p[:2, :2] + m.covariance[:2, :2]
        return float(d @ np.linalg.solve(cov, d)) <= threshold * threshold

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

    # -- filter_base::processMeasurement -----------------------------------------------------
    def _updates(self, parts: list[Part]) -> list[_Update]:
        """The updates a message's parts make, in order. The consecutive parts that no gate
        can reject are fused in one update: with a linear H and independent noise that equals
        fusing them one after another (the gates are what makes the order matter), at a third
        of the cost. A gated part (or one with a lever arm) goes alone. Formed when the
        message is queued: the parts do not change while they wait."""
        if len(parts) == 1:
            return [(parts[0], parts)]
        if not self._stack:
            return [(part, [part]) for part in parts]
        out: list[_Update] = []
        group: list[Part] = []
        for part in parts:
            if part.threshold == math.inf and part.lever is None:
                group.append(part)
                continue
            if group:
                out.append((self._stacked(group), group))
                group = []
            out.append((part, [part]))
        if group:
            out.append((self._stacked(group), group))
        return out

    def _stacked(self, parts: list[Part]) -> Part:
        """Ungated, lever-free parts as one update (sensors.stack), its fields and R cached by
        the identities of the parts' R, which the sensor models cache per layout. An entry
        holds its R arrays: while it exists no other array can take their ids."""
        if len(parts) == 1:
            return parts[0]
        key = tuple([id(p.R) for p in parts])
        hit = self._joint_cache.get(key)
        if hit is None:
            if len(self._joint_cache) > 1024:
                self._joint_cache.clear()
            stacked = stack(parts)
            self._joint_cache[key] = ([p.R for p in parts], stacked)
            return stacked
        values: tuple[float, ...] = ()
        for p in parts:
            values += p.values
        return hit[1].again(parts[0].t, values)

    def _process(self, update: Part, parts: list[Part] | None) -> None:
        """One update (a part, or parts of one message stacked): predict to its stamp if it
        is ahead, then correct. ``parts``: what it is made of, for _process_unclean when the
        filter is not initialized or a value is NaN/Inf (None: known not to be the case)."""
        f = self.filter
        if parts is not None and not (f.initialized and math.isfinite(sum(update.values))):
            self._process_unclean(parts)
            return
        t = update.t
        dt = t - f.time
        if dt > 0:
            self._predict(dt)
        elif dt < 0:
            self.stats[update.sensor].older_than_filter += len(update.groups)
        gnss = update.groups == ("gnss",)  # its innovations are kept (diagnostics)
        fused = f.correct(update.idx, update.z, update.R, update.threshold, update.angle_pos,
                          update.lever, gnss)
        if gnss:
            st = self.stats[update.sensor]
            if st.innovations is None:
                # two_d_mode's pseudo-measurements (z, roll, pitch... held at 0) are not the
                # fix's: their innovations stay ~0, and counting them would make the mean
                # look 4x too small (9 dof where a fix has 2).
                two_d = TWO_D_FIELDS if self.config.two_d_mode else ()
                st.innovations = NisStats(sum(1 for i in update.idx if i not in two_d))
            st.innovations.add(f.last_nis)
            if fused:
                st.rejecting_since = None
            else:
                fused = self._reacquire(update, st)
        if fused:
            self._count(update)
        else:
            self.stats[update.sensor].rejected += len(update.groups)
        if dt >= 0:
            f.time = t

    def _process_unclean(self, parts: list[Part]) -> None:
        """_process before the filter is initialized or with NaN/Inf fields in z: those
        fields are dropped, and the first part left initializes the filter."""
        f = self.filter
        clean = []
        for part in parts:
            if not math.isfinite(sum(part.values)):  # NaN or Inf somewhere: drop those fields
                finite = np.isfinite(part.z)
                self.stats[part.sensor].nan_fields_dropped += int((~finite).sum())
                part = _subset(part, finite)
            if part is not None:
                clean.append(part)
        if not clean:
            return
        if not f.initialized:
            first = clean.pop(0)
            f.initialize(first.idx, first.z, first.R, first.lever)
            f.time = first.t
            if self._history is not None:
                self._history.open()
            self._count(first)
            if not clean:
                return
        if not self._stack:
            for part in clean:
                self._process(part, None)
            return
        self._process(self._stacked(clean), None)

    def _predict(self, dt: float) -> None:
        if dt > _MAX_DELTA:
            dt = 0.01
        h = self._history
        if h is not None:
            h.close(self.filter.x, self.filter.P)
        jac, scale = self.filter.predict(dt)
        if h is not None:
            h.open(jac, dt, scale, self.filter.x)

    def _count(self, update: Part) -> None:
        """The update was fused: each part stacked in it counts."""
        st = self.stats[update.sensor]
        st.fused += len(update.groups)
        for group in update.groups:
            st.by_part[group] = st.by_part.get(group, 0) + 1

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
            orientation=rpy_quaternion(roll, pitch, yaw),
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
        core = Filter(ekf.Q, ekf.P0, initial, ekf.dynamic_process_noise_covariance)
        super().__init__(config, frames, core, "ekf_rts" if rts else "ekf", rts=rts,
                         keep_history=keep_history)


class Ukf(FilterNode):
    """robot_localization's UKF (ukf_node): the EKF's node and sensor models, the unscented
    core (ukf.py) with ``alpha``, ``kappa``, ``beta`` from the configuration."""

    def __init__(self, config: Config, frames: FrameTree, keep_history: bool = True):
        ekf = config.ekf
        initial = None if ekf.initial_state is None else np.array(ekf.initial_state)
        core = UnscentedFilter(ekf.Q, ekf.P0, initial, ekf.dynamic_process_noise_covariance,
                               ekf.alpha, ekf.kappa, ekf.beta, letter=ekf.ukf_letter)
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


def _subset(part: Part, keep: np.ndarray) -> Part | None:
    """The part without the fields whose values are NaN/Inf (None when nothing is left)."""
    pos = np.flatnonzero(keep)
    if len(pos) == 0:
        return None
    remap = {int(old): new for new, old in enumerate(pos)}
    angle_pos = None
    if part.angle_pos is not None:
        angle_pos = tuple(remap[k] for k in part.angle_pos if k in remap) or None
    lever = None
    if part.lever is not None:
        rows = [remap[int(k)] for k in part.lever[1] if int(k) in remap]
        lever = (part.lever[0], np.array(rows, dtype=np.intp)) if rows else None
    return Part(part.t, part.sensor, part.groups, part.idx[pos], tuple(part.z[pos].tolist()),
                part.R[np.ix_(pos, pos)], part.threshold, angle_pos, lever)
