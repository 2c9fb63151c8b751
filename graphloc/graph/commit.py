"""Solver commit and recovery: hand an update to the backend, read back the newest keyframe,
and when GTSAM fails, rebuild and retry.

Recovery. GTSAM raises RuntimeError ("Indeterminate linear system") and the solver is
useless afterwards. The smoother keeps its own copy of the last ``lag`` seconds of
keyframes (factors and last good estimates and marginals); a new solver is built from them
with priors on the oldest one, and the update retried (Retry, in turn): with every factor,
then without the new keyframe's measurement factors, then with only a prior from the
prediction. A run never dies of it; ``summary()["recoveries"]`` counts them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from enum import Enum

import gtsam
import numpy as np

from graphloc.config import Config
from graphloc.graph import factors as F
from graphloc.graph.alignments import Alignments
from graphloc.graph.backends import Backend
from graphloc.graph.factors import A, B, L, P, V, X
from graphloc.graph.gnss import GnssReceivers, receiver_of
from graphloc.graph.history import History
from graphloc.graph.records import (
    ALIGNMENT_STATES,
    GNSS_STATES,
    MOTION,
    Keyframe,
    Kind,
    NewFactor,
    Update,
)


class Retry(Enum):
    """What a rebuilt solver is given of the failed update, one after the other."""

    EVERYTHING = "every factor"
    MOTION = "its motion factors, priors and GNSS receiver states"
    PREDICTION = "a prior from the prediction"


class Solver:
    """The backend and what goes in and comes out of it."""

    def __init__(self, config: Config, backend: Backend, history: History, gnss: GnssReceivers,
                 alignments: Alignments, accept: Callable[[Update, Keyframe], None],
                 rebuilt: Callable[[], None] = lambda: None):
        self.cfg = config.graph
        self.backend = backend
        self.history = history
        self.gnss = gnss
        self.alignments = alignments
        self._accept = accept  # the smoother's: the keyframe read back is the newest
        self._rebuilt = rebuilt  # the smoother's: the solver's factor indices are new
        self._index: dict[int, int] = {}  # id(NewFactor) -> solver index, for Update.watch
        self.with_imu = False  # keyframes carry V and B (set at start-up)
        self.recoveries = 0
        self.recovery_log: list[str] = []
        self.latencies: list[float] = []

    def commit(self, update: Update) -> None:
        """Hand one update to the backend; on failure rebuild and retry (see the module doc)."""
        self.history.record_leaving(self.backend, update.t, self.with_imu)
        start = time.perf_counter()
        try:
            remove = [self._index.pop(id(f)) for f in update.retire]
            indices = self.backend.update(_graph(update.new_factors), update.new_values,
                                          update.new_timestamps, remove)
            if update.watch:
                at = {id(f): k for k, f in enumerate(update.new_factors)}
                self._index.update((id(f), indices[at[id(f)]]) for f in update.watch)
            self._read(update)
        except (RuntimeError, IndexError) as exc:
            self._recover(update, f"{type(exc).__name__}: {exc}")
        self.latencies.append(time.perf_counter() - start)

    def _read(self, update: Update) -> None:
        """Read back only the newest keyframe (never every value: that grows with history)."""
        kf = update.keyframe if update.keyframe is not None else self.history.latest
        assert kf is not None  # an update without a keyframe comes after the first one
        i = kf.index
        kf.pose = self.backend.pose(X(i))
        if self.with_imu:
            kf.velocity = self.backend.velocity(V(i))
            kf.bias = self.backend.bias(B(i))
        pose_cov = self.gnss.read_back(kf, self.backend)  # (a fix's: with its bias's joint)
        if self.cfg.covariances and self.backend.has_marginals:
            kf.covariances["x"] = pose_cov if pose_cov is not None \
                else self.backend.covariance(X(i))
            if self.with_imu and self.cfg.velocity_bias_covariances:
                kf.covariances["v"] = self.backend.covariance(V(i))
                kf.covariances["b"] = self.backend.covariance(B(i))
        self.alignments.read_back(kf, self.backend)
        self._accept(update, kf)

    def failed(self, message: str) -> None:
        self.recoveries += 1
        self.recovery_log.append(" ".join(message.split())[:160] or "failure")

    # ------------------------------------------------------------------ recovery

    def _recover(self, update: Update, message: str) -> None:
        """Rebuild the solver from our copy of the window; retry with less and less. (The
        update's replacements stay out: the window keeps the factors they would replace.)"""
        self.failed(f"t={update.t:.2f}: {message}")
        self._index.clear()
        self._rebuilt()
        # Values only extra factors (no keyframe's: a test's fault) use go in the first try.
        extra = {k for f in update.new_factors if f.keyframe is None for k in f.factor.keys()}
        owner = update.keyframe if update.keyframe is not None else self.history.latest
        assert owner is not None  # as in _read
        # An update for the last keyframe may have held alignments there (Alignments.hold):
        # they are its values and factors, not the window's, while the window is rebuilt.
        own = [] if update.keyframe is not None else [
            j for j in owner.alignment if update.new_values.exists(A(j, owner.index))]
        replacing = {id(f) for f in update.replacements}
        for step in Retry:
            new = self.backend.restart()
            held = {j: owner.alignment.pop(j) for j in own}
            graph, values, stamps = self._window_graph()
            owner.alignment.update(held)
            sub = Update(update.t, update.keyframe)
            for key in update.new_values.keys():
                if key in extra and step is not Retry.EVERYTHING:
                    continue
                if values.exists(key):
                    continue  # a lever arm the rebuilt window holds already
                _copy_value(update.new_values, sub.new_values, key)
                if key in update.new_timestamps:  # (a lever arm has none: it never leaves)
                    sub.new_timestamps[key] = update.new_timestamps[key]
            sub.new_factors = [self.alignments.rebuildable(self.gnss.rebuildable(f, values),
                                                           values, owner)
                               for f in self._retried(update, step) if id(f) not in replacing]
            for f in sub.new_factors:
                graph.add(f.factor)
            values.insert(sub.new_values)
            stamps.update(sub.new_timestamps)
            try:
                new.update(graph, values, stamps)
                self.backend = new
                self._read(sub)
                return
            except (RuntimeError, IndexError) as exc:
                text = " ".join(str(exc).split())[:120]
                self.recovery_log.append(f"  retry failed: {type(exc).__name__}: {text}")
        self._start_over(update)

    def _retried(self, update: Update, step: Retry) -> list[NewFactor]:
        if step is Retry.EVERYTHING:
            return list(update.new_factors)
        if step is Retry.MOTION:
            return [f for f in update.new_factors if f.kind in MOTION or f.kind is Kind.PRIOR
                    or f.kind in GNSS_STATES or f.kind in ALIGNMENT_STATES]
        # A prior from the prediction (and on any bias the update made; an update for the
        # last keyframe keeps the walk of any alignment it held there, which the
        # prediction's priors, of a new keyframe only, would not cover).
        out = [f for f in update.new_factors if f.kind in GNSS_STATES]
        kf = update.keyframe
        if kf is not None:
            out += [NewFactor(Kind.PRIOR, f, kf.index) for f in self._priors(kf, loose=True)]
        else:
            out += [f for f in update.new_factors if f.kind in ALIGNMENT_STATES]
        return out

    def _start_over(self, update: Update) -> None:
        """Nothing worked: keep the prediction as the estimate and start over from it."""
        self.backend = self.backend.restart()
        kf = update.keyframe or self.history.latest
        assert kf is not None  # as in _read
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        stamps: dict[int, float] = {}
        for f in self._priors(kf, loose=False):
            graph.add(f)
        kf.insert_into(values, stamps, self.with_imu)
        kf.antenna.clear()  # the antennas (and their arms) start anew
        self.backend.update(graph, values, stamps)
        self.history.window.clear()
        self._accept(Update(update.t, update.keyframe), kf)

    def _priors(self, kf: Keyframe, loose: bool) -> list[gtsam.NonlinearFactor]:
        """Priors on a keyframe from its last good marginals (or loose defaults)."""
        scale = 10.0 if loose else 1.0
        cx = _marginal(kf, "x", np.diag([1e-2] * 3 + [1.0] * 3)) * scale
        out: list[gtsam.NonlinearFactor] = [
            gtsam.PriorFactorPose3(X(kf.index), kf.pose, F.gaussian(cx))]
        if self.with_imu:
            cv = _marginal(kf, "v", np.eye(3) * 0.25) * scale
            cb = _marginal(kf, "b", np.diag([self.cfg.init_accel_bias_sigma**2] * 3
                                            + [self.cfg.init_gyro_bias_sigma**2] * 3))
            out.append(gtsam.PriorFactorVector(V(kf.index), kf.velocity, F.gaussian(cv)))
            out.append(gtsam.PriorFactorConstantBias(B(kf.index), kf.bias, F.gaussian(cb)))
        for j in kf.alignment:
            out.append(self.alignments.prior(kf, j, scale=scale))
        for j in kf.gnss_bias:
            out.append(self.gnss.bias_prior(kf, j, scale))
        return out

    def _window_graph(self):
        """Our copy of the window: last good values, priors on its oldest keyframe, factors."""
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        window = list(self.history.window)
        if not window:
            return graph, values, stamps
        first = window[0]
        for f in self._priors(first, loose=False):
            graph.add(f)
        for kf in window:
            kf.insert_into(values, stamps, self.with_imu)
        arms = self.gnss.arms
        for kf in window[1:]:  # (the oldest one's antenna factors stay out, as its others)
            for j in kf.antenna:  # P = X * L: from the pose, not read back each update
                values.insert(L(j, kf.index), point3=arms[j])
                values.insert(P(j, kf.index), point3=kf.pose.transformFrom(arms[j]))
                stamps[L(j, kf.index)] = stamps[P(j, kf.index)] = kf.t
            for f in kf.factors:
                if f.kind is Kind.GNSS_BIAS and not values.exists(f.factor.keys()[0]):
                    # Its step from a bias before the window: a prior stands in.
                    graph.add(self.gnss.bias_prior(kf, receiver_of(f.factor.keys()[1])))
                    continue
                # (an alignment's walk step from one before the window: a prior instead)
                graph.add(self.alignments.rebuildable(f, values, kf).factor)
        return graph, values, stamps


def _marginal(kf: Keyframe, kind: str, default: np.ndarray) -> np.ndarray:
    """``kf``'s last marginal of X, V or B (``kind``), else ``default``. Those are only
    read from a backend that has marginals: never None (unlike a receiver's)."""
    cov = kf.covariances.get(kind, default)
    assert cov is not None
    return cov


def _graph(factors: list[NewFactor]) -> gtsam.NonlinearFactorGraph:
    g = gtsam.NonlinearFactorGraph()
    for f in factors:
        g.add(f.factor)
    return g


def _copy_value(src: gtsam.Values, dst: gtsam.Values, key: int) -> None:
    """dst[key] = src[key], by the key's type (keywords name the overload)."""
    c = chr(gtsam.Symbol(key).chr())
    if c == "v":
        dst.insert(key, vector=src.atVector(key))
    elif c == "b":
        dst.insert(key, constant_bias=src.atConstantBias(key))
    elif c in F.POINT_CHARS:
        dst.insert(key, point3=src.atPoint3(key))
    else:
        dst.insert(key, pose3=src.atPose3(key))
