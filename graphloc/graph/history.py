"""The keyframes' history: the window recovery rebuilds from, each state's smoothed estimate
(fixed-lag: as it leaves the window; the others: at finish()), and the online history."""

from __future__ import annotations

import math
from array import array
from collections import deque
from collections.abc import Callable, Sequence

import gtsam
import numpy as np

from graphloc.config import Config
from graphloc.graph.backends import Backend
from graphloc.graph.conversions import make_state, pose_covariance_to_ros
from graphloc.graph.factors import V, X
from graphloc.graph.records import Keyframe
from graphloc.trajectory import State, Trajectory


class History:
    def __init__(self, config: Config, keep_history: bool):
        self.cfg = config.graph
        # The online estimate of every keyframe, for trajectory(); a long run can do without.
        self.keep_history = keep_history
        self.keyframes: list[Keyframe | None] = []  # None: retired, its estimate smoothed
        self.window: deque[Keyframe] = deque()
        self.latest: Keyframe | None = None  # the newest accepted keyframe
        self.smoothed = SmoothedHistory()  # fixed-lag: each state as it left the window
        self._leaving_covariances: dict[int, np.ndarray | None] = {}  # fixed-lag, ahead

    def add(self, kf: Keyframe) -> None:
        """A new keyframe joins the history and the window; the ones older than the lag
        leave the window."""
        self.keyframes.append(kf)
        self.window.append(kf)
        while self.window and self.window[0].t < kf.t - self.cfg.lag:
            self._retire(self.window.popleft())

    def _retire(self, kf: Keyframe) -> None:
        """``kf`` has left the window: drop what only the window needed, its factors
        (recovery rebuilds from the window; the solver holds its own copy). Fixed-lag has
        recorded its final estimate: the keyframe goes altogether (a None slot)."""
        kf.factors = []
        if kf.index in self.smoothed:
            # Fixed-lag: its final estimate is recorded, nothing else needs the keyframe.
            self.keyframes[kf.index] = None
        elif not self.keep_history:
            kf.state = None

    # ------------------------------------------------------------------ smoothed states

    def record_leaving(self, backend: Backend, t: float, with_imu: bool) -> None:
        """Record the states the fixed-lag smoother is about to marginalize (update at t)."""
        for key in backend.leaving(t):
            if gtsam.Symbol(key).chr() == ord("x"):
                self._record_smoothed(backend, gtsam.Symbol(key).index(), with_imu)

    def _record_smoothed(self, backend: Backend, index: int, with_imu: bool) -> None:
        if index in self.smoothed or index >= len(self.keyframes):
            return
        kf = self.keyframes[index]
        assert kf is not None  # a retired (None) slot's state is in self.smoothed already
        try:
            pose = backend.pose(X(index))
            vel = backend.velocity(V(index)) if with_imu else kf.velocity
            cov = self._leaving_covariance(backend, kf) if self.cfg.covariances else None
        except (RuntimeError, IndexError):
            pose, vel, cov = kf.pose, kf.velocity, kf.covariances.get("x")
        self.smoothed[index] = make_state(kf.t, pose, vel, kf.omega,
                                          None if cov is None else pose_covariance_to_ros(pose,
                                                                                         cov))

    def _leaving_covariance(self, backend: Backend, kf: Keyframe) -> np.ndarray | None:
        """Fixed-lag: a state's marginal as it leaves the window. The oldest state is the
        deepest clique of the Bayes tree, and one marginal walks its path to the root
        (~11 ms on KITTI's 5 s window; the update itself ~2 ms). GTSAM caches that walk
        until the next update, so the states leaving in the next
        ``smoothed_covariance_batch`` seconds get theirs now, together: smoothed over
        the lag less at most that much."""
        if not (self.cfg.covariances and self.cfg.smoothed_covariances):
            return kf.covariances.get("x")
        cached = self._leaving_covariances.pop(kf.index, None)
        if cached is not None:
            return cached
        for other in self.window:
            if other.t > kf.t + self.cfg.smoothed_covariance_batch:
                break
            if other.index >= kf.index:
                self._leaving_covariances[other.index] = backend.covariance(X(other.index))
        cov = self._leaving_covariances.pop(kf.index, None)
        return cov if cov is not None else self.smoothed_covariance(backend, kf)

    def smoothed_covariance(self, backend: Backend, kf: Keyframe) -> np.ndarray | None:
        """The keyframe's marginal given every measurement (``smoothed_covariances``), not
        the online one it had when it was newest: through a GNSS outage a smoother's sigma
        peaks mid-gap and shrinks towards both ends, where a filter's only grows."""
        if not (self.cfg.covariances and self.cfg.smoothed_covariances):
            return kf.covariances.get("x")
        try:
            return backend.covariance(X(kf.index))
        except (RuntimeError, IndexError):  # a key a rebuild left behind: the online one
            return kf.covariances.get("x")

    def final(self, values: gtsam.Values | None, backend: Backend) -> Trajectory:
        """Every keyframe's final estimate: the window's join those that left it (the run
        is over), from ``values`` (None: each keyframe's last online one)."""
        history = self.smoothed
        for index, kf in enumerate(self.keyframes):
            if kf is None or index in history:
                continue
            pose, vel = kf.pose, kf.velocity
            if values is not None and values.exists(X(kf.index)):
                pose = values.atPose3(X(kf.index))
                if values.exists(V(kf.index)):
                    vel = np.asarray(values.atVector(V(kf.index)))
            cov = self.smoothed_covariance(backend, kf) if values is not None \
                else kf.covariances.get("x")
            history[index] = make_state(kf.t, pose, vel, kf.omega,
                                        None if cov is None else pose_covariance_to_ros(pose, cov))
        return history.trajectory(range(len(self.keyframes)))

    def online(self) -> Trajectory:
        """The online history: each keyframe's estimate as it was returned."""
        states = [kf.state for kf in self.keyframes if kf is not None and kf.state is not None]
        if any(s.pose_covariance is None for s in states):
            states = [_without_cov(s) for s in states]
        return Trajectory.from_states(states)


def _without_cov(s: State) -> State:
    return State(s.t, s.position, s.orientation, s.linear_velocity, s.angular_velocity, None, None)


class SmoothedHistory:
    """Keyframe index -> State, kept as rows of two float64 arrays (t, position, quaternion,
    velocity, angular velocity | the 6x6 pose covariance): ~410 bytes a keyframe, where a
    State of six arrays with its keyframe kept for it is ~2 kB. A fixed-lag run's one part
    that grows with the log."""

    _N = 1 + 3 + 4 + 3 + 3

    def __init__(self, sink: Callable[[State], None] | None = None) -> None:
        self._rows = array("d")
        self._covs = array("d")  # NaN: no covariance
        self._where = array("q")  # keyframe index -> row, -1: none
        self._count = 0
        # With a sink, states are handed to it in keyframe order instead of kept: memory
        # stays flat however long the log (graphloc run with keep_states=False).
        self._sink = sink
        self._next = 0  # the next keyframe index the sink is owed
        self._pending: dict[int, State] = {}

    def __len__(self) -> int:
        return self._count

    def __contains__(self, index: int) -> bool:
        if self._sink is not None:
            return 0 <= index < self._next or index in self._pending
        return 0 <= index < len(self._where) and self._where[index] >= 0

    def __setitem__(self, index: int, s: State) -> None:
        if index in self:
            raise KeyError(f"keyframe {index} is recorded already")
        if self._sink is not None:
            self._count += 1
            self._pending[index] = s
            while self._next in self._pending:
                self._sink(self._pending.pop(self._next))
                self._next += 1
            return
        if index >= len(self._where):
            self._where.extend([-1] * (index + 1 - len(self._where)))
        self._where[index] = self._count
        self._count += 1
        # As bytes: extending an array("d") from numpy arrays goes element by element.
        self._rows.frombytes(np.concatenate(([s.t], s.position, s.orientation,
                                             s.linear_velocity, s.angular_velocity)).tobytes())
        cov = s.pose_covariance
        if cov is None:
            self._covs.extend([math.nan] * 36)
        else:
            self._covs.frombytes(np.asarray(cov, dtype=float).tobytes())  # C order

    def __getitem__(self, index: int) -> State:
        if index not in self:
            raise KeyError(index)
        k = self._where[index]
        r = np.array(self._rows[k * self._N:(k + 1) * self._N])
        cov = np.array(self._covs[k * 36:(k + 1) * 36]).reshape(6, 6)
        return State(float(r[0]), r[1:4], r[4:8], r[8:11], r[11:14],
                     None if np.isnan(cov[0, 0]) else cov)

    def trajectory(self, order: Sequence[int]) -> Trajectory:
        """The states of the keyframes ``order`` names, in that order, as one Trajectory
        (pose covariances only if every one has them). Recorded in that order (the usual
        case), its arrays are views of the history's: call this last, after every state.
        With a sink: empty (the states went to the sink)."""
        if self._sink is not None:
            return Trajectory.empty()
        rows = np.frombuffer(self._rows, dtype=float).reshape(-1, self._N)
        covs = np.frombuffer(self._covs, dtype=float).reshape(-1, 6, 6)
        where = np.frombuffer(self._where, dtype=np.int64)[np.asarray(order, dtype=np.int64)]
        if not np.array_equal(where, np.arange(self._count)):
            rows, covs = rows[where], covs[where]
        return Trajectory(rows[:, 0], rows[:, 1:4], rows[:, 4:8], rows[:, 8:11], rows[:, 11:14],
                          None if np.isnan(covs[:, 0, 0]).any() else covs)

