"""Orientation priors, and heading sources' offsets to ENU: the alignment variables A(j, i).

Where a GNSS receiver makes the world ENU, every IMU whose yaw is fused, and every pose or
odometry source whose absolute pose is fused (graphloc.alignment.aligned_sources), is
aligned to it by an estimated world-from-reference pose A(j, i): a random walk in yaw (an
IMU's reference is a magnetometer's or its own start-up's), and in position for a source
that measures one (an odometry frame starts where the vehicle was switched on and drifts
with wheel slip). Created at the source's first factor, from the estimate then, so an
unknown offset needs no guess. Its measurement is A^-1 X (factors.aligned_pose_factor).

A(j, i) lives at the keyframes with source j's factors, chained by the walk (and, in a
fixed-lag window, carried to a keyframe without one before the window loses it), as a
GNSS receiver's bias does (graph.gnss). An IMU's orientation is fused at one keyframe an
``orientation_period``: an AHRS's outputs are one filter's estimate, correlated over
seconds, and fused at every keyframe they would both count as independent and tie every
keyframe to the alignment (every clique of the Bayes tree).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Mapping
from typing import Any

import gtsam
import numpy as np

from graphloc.alignment import aligned_sources
from graphloc.config import Config, Sensor
from graphloc.counts import SensorFusion
from graphloc.graph import factors as F
from graphloc.graph.backends import Backend, chain_held, chains_to_carry
from graphloc.graph.factors import ALIGNMENT_CHARS, A, X
from graphloc.graph.inputs import Orientation, fuses_any
from graphloc.graph.records import Keyframe, Kind, NewFactor, Update


class Alignments:
    def __init__(self, config: Config, sensors: dict[str, Sensor],
                 backend: Callable[[], Backend]):
        self.cfg = config.graph
        self._backend = backend  # the solver's current one (recovery replaces it)
        # sensor name -> source index j
        self.aligned = {s.name: j for j, s in enumerate(aligned_sources(config))}
        self.sources = {j: sensors[n] for n, j in self.aligned.items()}
        self.history: dict[int, list[tuple[float, float, float]]] = {j: [] for j in self.sources}
        self.smoothed: dict[int, list[tuple[float, float]]] = {}
        # A(j)'s marginals as read (t, covariance), the newest last
        self._reads: dict[int, list[tuple[float, np.ndarray]]] = {j: [] for j in self.sources}
        self.last: dict[int, Keyframe] = {}  # the newest keyframe holding A(j), accepted
        self._orientation_fused: dict[str, float] = {}  # sensor -> t of its last keyframe

    def add_orientations(self, kf: Keyframe, update: Update,
                         orientations: dict[str, Orientation],
                         sensor_counts: Mapping[str, SensorFusion]) -> None:
        """The orientations held (fresh ones, once an ``orientation_period``) as priors on
        the new keyframe ``kf``: plain, or through the source's alignment to ENU."""
        for name, o in orientations.items():
            if kf.t - o.t > max(self.cfg.keyframe_period, 0.2) or \
                    kf.t - self._orientation_fused.get(name, -math.inf) \
                    < self.cfg.orientation_period:
                continue
            self._orientation_fused[name] = kf.t
            j = self.aligned.get(name)
            if j is None:
                update.add(Kind.ORIENTATION, F.rotation_prior(
                    X(kf.index), o.rotation, o.cov, o.mask, kf.pose.rotation()), kf.index)
            else:
                self.start(j, kf, update, gtsam.Pose3(o.rotation, np.zeros(3)))
                update.add(Kind.ALIGNED_ORIENTATION, self.factor(
                    j, kf, update, gtsam.Pose3(o.rotation, np.zeros(3)), o.cov, o.mask),
                    kf.index)
            sensor_counts[name].fuse("orientation")

    def start(self, j: int, kf: Keyframe, update: Update, measured: gtsam.Pose3) -> None:
        """Source j's first measurement: its alignment A(j, i) starts here, where the
        estimate puts it (A = X measured^-1, yaw and position only), with its prior. (A
        source that measures no yaw gives ``measured`` the estimate's rotation: offset 0.)"""
        if j in kf.alignment or j in self.last:
            return
        src = self.sources[j]
        a = kf.pose.compose(measured.inverse())
        offset = a.rotation().yaw() if src.yaw_offset is None else src.yaw_offset
        yaw_sigma = self.cfg.init_alignment_yaw_sigma if src.yaw_offset is None \
            else src.yaw_offset_sigma
        moves = fuses_any(src, ("x", "y"))
        value = gtsam.Pose3(gtsam.Rot3.Rz(offset), np.asarray(a.translation()) * [1, 1, 0]
                            if moves else np.zeros(3))
        self._insert(j, kf, update, value)
        tight = self.cfg.alignment_fixed_sigma
        free = self.cfg.init_alignment_position_sigma if moves else tight
        sig = np.array([tight, tight, yaw_sigma, free, free, tight])
        update.add(Kind.ALIGNMENT_PRIOR, gtsam.PriorFactorPose3(
            A(j, kf.index), value, gtsam.noiseModel.Diagonal.Sigmas(sig)), kf.index)

    def _insert(self, j: int, kf: Keyframe, update: Update, value: gtsam.Pose3) -> None:
        kf.alignment[j] = value
        update.new_values.insert(A(j, kf.index), pose3=value)
        update.new_timestamps[A(j, kf.index)] = kf.t

    def hold(self, j: int, kf: Keyframe, update: Update) -> None:
        """A(j) at keyframe ``kf``: a step of the random walk from the last keyframe holding
        it (in yaw, and in position for a source that measures one), nothing else; where
        the solver no longer holds that one, its last marginal, grown by the walk, stands in."""
        if j in kf.alignment:
            return
        last = self.last[j]
        self._insert(j, kf, update, last.alignment[j])
        if chain_held(self._backend(), self.cfg, A(j, last.index), last.t, kf.t):
            update.add(Kind.ALIGNMENT, gtsam.BetweenFactorPose3(
                A(j, last.index), A(j, kf.index), gtsam.Pose3(), gtsam.noiseModel.Diagonal
                .Variances(self._walk(j, max(kf.t - last.t, 1e-3)))), kf.index)
        else:
            update.add(Kind.ALIGNMENT_PRIOR, self.prior(kf, j), kf.index)

    def _walk(self, j: int, dt: float) -> np.ndarray:
        """The random walk's variances over ``dt`` s (GTSAM's Pose3 order: rotation, then
        translation), held to alignment_fixed_sigma where it cannot move."""
        src, tight = self.sources[j], self.cfg.alignment_fixed_sigma
        yaw = max(src.yaw_offset_random_walk * math.sqrt(dt), tight)
        pos = max(src.position_offset_random_walk * math.sqrt(dt), tight) \
            if fuses_any(src, ("x", "y")) else tight
        return np.array([tight, tight, yaw, pos, pos, tight]) ** 2

    def carry(self, kf: Keyframe, update: Update) -> None:
        """In a fixed-lag window, each alignment goes on at keyframe ``kf`` when no factor
        of its source has held it for half the window (an IMU's orientation lost, a pose
        source silent): left to leave the window, it would start again from its marginal."""
        for j in chains_to_carry(self._backend(), self.cfg,
                                 {j: last.t for j, last in self.last.items()}, kf.t):
            self.hold(j, kf, update)

    def factor(self, j: int, kf: Keyframe, update: Update, measured: gtsam.Pose3,
               cov_rpy: np.ndarray, rot_mask: tuple, cov_xyz: np.ndarray | None = None,
               pos_mask: tuple = (False, False, False)) -> gtsam.NonlinearFactor:
        """Source j's measurement at ``kf``, A(j, i)^-1 X(i) = measured (A held there)."""
        self.hold(j, kf, update)
        guess = kf.alignment[j].inverse().compose(kf.pose)
        return F.aligned_pose_factor(A(j, kf.index), X(kf.index), measured, cov_rpy, rot_mask,
                                     cov_xyz, pos_mask, guess)

    def accept(self, kf: Keyframe) -> None:
        for j in kf.alignment:
            self.last[j] = kf

    def read_back(self, kf: Keyframe, backend: Backend) -> None:
        i = kf.index
        for j in kf.alignment:
            hist = self.history[j]
            # Read once a period: the next keyframe to hold it starts from the last one read
            # (a first guess; the solver keeps its own), and each read walks the tree.
            if not hist or kf.t - hist[-1][0] >= self.cfg.alignment_record_period:
                kf.alignment[j] = backend.pose(A(j, i))
                # Its marginal once a period (one more call; the history is for people).
                cov = backend.covariance(A(j, i)) if self.cfg.covariances else None
                kf.covariances[f"a{j}"] = cov
                if cov is not None:
                    self._reads[j].append((kf.t, cov))
                sigma = math.degrees(math.sqrt(cov[2, 2])) if cov is not None else math.nan
                hist.append((kf.t, math.degrees(kf.alignment[j].rotation().yaw()), sigma))

    def prior_covariance(self, kf: Keyframe, j: int) -> np.ndarray:
        """A(j) at ``kf`` for a rebuild's prior: its marginal if read there, else the last
        one read before it grown by the walk since (a later read would already hold what
        the rebuilt window adds back), else its start-up sigmas."""
        ca = kf.covariances.get(f"a{j}")
        if ca is not None:
            return ca
        reads = self._reads[j]
        k = bisect.bisect_right(reads, kf.t, key=lambda r: r[0])
        if k:
            t, cov = reads[k - 1]
            return cov + np.diag(self._walk(j, kf.t - t))
        return np.diag([self.cfg.alignment_fixed_sigma**2] * 2
                       + [self.cfg.init_alignment_yaw_sigma**2]
                       + [self.cfg.init_alignment_position_sigma**2] * 3)

    def prior(self, kf: Keyframe, j: int, scale: float = 1.0) -> gtsam.NonlinearFactor:
        """A prior on A(j) at ``kf``: its value there, and prior_covariance times ``scale``."""
        return gtsam.PriorFactorPose3(A(j, kf.index), kf.alignment[j],
                                      F.gaussian(self.prior_covariance(kf, j) * scale))

    def rebuildable(self, f: NewFactor, values: gtsam.Values, kf: Keyframe) -> NewFactor:
        """A step of the walk to ``kf``'s A(j) from one the rebuilt window lacks becomes a
        prior on it (prior_covariance: the walk since the last marginal read included)."""
        if f.kind is not Kind.ALIGNMENT or values.exists(f.factor.keys()[0]):
            return f
        return NewFactor(Kind.ALIGNMENT_PRIOR, self.prior(kf, source_of(f.factor.keys()[1])),
                         f.keyframe)

    def record_smoothed(self, values: gtsam.Values | None, keyframes) -> None:
        """The smoothed offsets (isam2, batch), one per ``alignment_record_period``."""
        if values is None or not self.aligned:
            return
        for j in self.sources:
            rows: list[tuple[float, float]] = []
            for kf in keyframes:
                if kf is None or not values.exists(A(j, kf.index)):
                    continue
                if not rows or kf.t - rows[-1][0] >= self.cfg.alignment_record_period:
                    rows.append((kf.t, math.degrees(values.atPose3(A(j, kf.index))
                                                    .rotation().yaw())))
            self.smoothed[j] = rows

    def summary(self, sensors: dict[str, Sensor]) -> dict[str, Any]:
        """Each aligned source's offset to ENU: the newest estimate and its sigma (deg, m),
        and its history (t, yaw offset deg, sigma deg) as estimated online."""
        out = {}
        for name, j in self.aligned.items():
            hist = self.history[j]
            entry: dict[str, Any] = {"sensor": name, "estimated": bool(hist)}
            if hist:
                entry.update(yaw_offset_deg=hist[-1][1], yaw_offset_sigma_deg=hist[-1][2],
                             history=[list(h) for h in hist])
                if self.smoothed.get(j):
                    entry["smoothed"] = [list(h) for h in self.smoothed[j]]
                last = self.last.get(j)
                if last is not None and fuses_any(sensors[name], ("x", "y")):
                    a = last.alignment[j]
                    entry["position_offset_m"] = np.asarray(a.translation()).tolist()
                    if self._reads[j]:  # the newest marginal's translation block, in ENU
                        cov = self._reads[j][-1][1]
                        r = a.rotation().matrix()
                        entry["position_offset_sigma_m"] = np.sqrt(np.diag(
                            r @ cov[3:, 3:] @ r.T)).tolist()
            out[name] = entry
        return out


def source_of(key: int) -> int:
    """The heading source j of an alignment key A(j, i)."""
    return ALIGNMENT_CHARS.index(chr(gtsam.Symbol(key).chr()))
