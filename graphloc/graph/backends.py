"""The four solvers behind one small interface.

Each takes new factors and values (and keyframe stamps, which the fixed-lag ones need),
and answers for ONE key at a time: reading every value after each update grows with the
whole history (notes: 138 s vs 17 s on KITTI).

- isam2: incremental smoothing of the whole history (ISAM2, QR).
- fixed_lag: ISAM2 with keys older than ``lag`` s marginalized (GTSAM's
  IncrementalFixedLagSmoother redone here, eliminating the window in time order).
- batch: collects everything; Levenberg-Marquardt once, in ``optimize()``, started from an
  iSAM2 run online over the same factors (which gives the online answers).
- batch_fixed_lag: BatchFixedLagSmoother (LM over the window at every update).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import gtsam
import numpy as np

from graphloc.config import GraphConfig
from graphloc.graph.factors import ALIGNMENT_CHARS, POINT_CHARS

# Every symbol a graph here may hold, by its value type: a threshold map must name each
# (GTSAM looks the key's character up without a check).
_POSE_CHARS = "x" + ALIGNMENT_CHARS + "z"  # poses, alignments, the fault hook's


def relinearize_thresholds(cfg: GraphConfig) -> float | gtsam.ISAM2ThresholdMap:
    """One threshold, or per key kind and dimension: a pose relinearizes when its rotation
    moves by ``relinearize_threshold`` rad or its translation by
    ``relinearize_translation_threshold`` m. Positions enter GNSS and odometry factors
    almost linearly: relinearizing every keyframe a fix moves by 0.1 m (SBAS fixes at
    2.5 Hz) spent 5 ms an update on husky_bag1 for nothing the answer needed. The GNSS
    receiver's points (bias, antenna, lever arm) enter their factors linearly: never."""
    if cfg.relinearize_translation_threshold is None:
        return cfg.relinearize_threshold
    r, t = cfg.relinearize_threshold, cfg.relinearize_translation_threshold
    m = gtsam.ISAM2ThresholdMap()
    for c in _POSE_CHARS:
        m.insert((c, np.array([r, r, r, t, t, t])))
    m.insert(("v", np.full(3, r)))
    m.insert(("b", np.full(6, r)))
    for c in POINT_CHARS:
        m.insert((c, np.full(3, NEVER)))
    return m


NEVER = 1e9  # a relinearization threshold no change reaches


def isam2_params(cfg: GraphConfig, wildfire: float | None = None) -> gtsam.ISAM2Params:
    """``wildfire``: the back-substitution threshold (None: cfg.wildfire_threshold)."""
    p = gtsam.ISAM2Params()
    p.setFactorization(cfg.factorization)
    p.setRelinearizeThreshold(relinearize_thresholds(cfg))
    p.relinearizeSkip = cfg.relinearize_skip
    p.enablePartialRelinearizationCheck = cfg.partial_relinearization_check
    gn = gtsam.ISAM2GaussNewtonParams()
    gn.setWildfireThreshold(cfg.wildfire_threshold if wildfire is None else wildfire)
    p.setOptimizationParams(gn)
    return p


class Backend:
    name = "base"
    has_marginals = True
    swaps = False  # can remove a factor it holds (update's ``remove``)
    marginalizes = False  # fixed-lag: states leave the solver, each final as it leaves
    # The GTSAM solver each subclass makes (ISAM2 or a fixed-lag smoother; Batch has none of
    # its own). Declared only, for the shared readers below.
    solver: Any

    def __init__(self, cfg: GraphConfig):
        self.cfg = cfg

    def restart(self) -> Backend:
        """An empty solver to rebuild into: after a failed update GTSAM's is unusable."""
        return type(self)(self.cfg)

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
               stamps: dict[int, float], remove: list[int] | tuple = ()) -> list[int]:
        """The new factors in, those of the solver's indices ``remove`` out (a backend
        that ``swaps`` only); the new factors' indices, in order."""
        raise NotImplementedError

    # The incremental solvers (ISAM2 and both fixed-lag smoothers) answer these for one
    # key without computing every value; Batch overrides them.
    def pose(self, key: int) -> gtsam.Pose3:
        return self.solver.calculateEstimatePose3(key)

    def velocity(self, key: int) -> np.ndarray:
        return np.asarray(self.solver.calculateEstimateVector(key))

    def bias(self, key: int) -> gtsam.imuBias.ConstantBias:
        return self.solver.calculateEstimateConstantBias(key)

    def point(self, key: int) -> np.ndarray:
        return np.asarray(self.solver.calculateEstimatePoint3(key))

    def holds(self, key: int) -> bool:
        """Whether the solver holds ``key`` now (a fixed-lag window, or a solver rebuilt
        from the smoother's window, holds only so much of the past)."""
        return bool(self.solver.valueExists(key))

    def covariance(self, key: int) -> np.ndarray | None:
        return None

    def joint_covariance(self, keys: list[int]) -> np.ndarray | None:
        """The joint marginal of ``keys``, blocks in the order given (None: not offered)."""
        return None

    def leaving(self, t_new: float) -> list[int]:
        """Keys the next update at ``t_new`` will marginalize (fixed-lag only)."""
        return []

    def estimate(self) -> gtsam.Values:
        """Every value the solver holds (call once, at the end)."""
        raise NotImplementedError


# A chain's last state (a GNSS receiver's bias, a heading source's alignment) counts as held
# by a fixed-lag window until it is this share of the window old (a margin against the
# window's own horizon); the window carries the chain on to a keyframe without a
# measurement once the last is CARRY_FRACTION old, or would be HOLD_FRACTION old at the
# next keyframe.
HOLD_FRACTION = 0.8
CARRY_FRACTION = 0.5


def chain_held(backend: Backend, cfg: GraphConfig, key: int, stamp: float, t: float) -> bool:
    """Whether the solver still holds a chain's last state ``key`` (stamped ``stamp``) at
    ``t``: a fixed-lag window loses it after its lag (HOLD_FRACTION's margin), and a solver
    rebuilt from the smoother's window holds none before it."""
    if backend.marginalizes and t - stamp >= HOLD_FRACTION * cfg.lag:
        return False
    return backend.holds(key)


def chains_to_carry(backend: Backend, cfg: GraphConfig, stamps: Mapping[int, float],
                    t: float) -> list[int]:
    """The chains (index -> its last state's stamp) a fixed-lag window carries on to the
    keyframe at ``t`` before it would lose them; none where the solver keeps every state."""
    if not backend.marginalizes:
        return []
    lag, period = cfg.lag, cfg.keyframe_period
    return [j for j, s in stamps.items()
            if t - s >= CARRY_FRACTION * lag or t - s + period >= HOLD_FRACTION * lag]


class Isam2(Backend):
    """Incremental smoothing of the whole history.

    Its update cost grows with the history whatever the parameters: GTSAM 4.3.0's
    ISAM2::update ends with ``result.treeNnz = treeNnz()``, a walk over every clique
    (~0.3 ms at 2,800 keyframes on this machine, against ~0.1 ms for the rest).
    """

    name = "isam2"
    swaps = True

    def __init__(self, cfg: GraphConfig):
        super().__init__(cfg)
        self.refine = cfg.final_relinearization_iterations
        # (Stale deltas deep in the tree reach no output when finish() re-solves it all.)
        self.solver = gtsam.ISAM2(isam2_params(
            cfg, cfg.isam2_wildfire_threshold if self.refine else None))
        # After rebuilds: the failed solvers' estimates of the keys the new one does not
        # hold (those before the rebuilt window), final as they were then.
        self.earlier = gtsam.Values()

    def restart(self):
        new = Isam2(self.cfg)
        try:  # a failed iSAM2 still answers for what it held
            new.earlier = self.current()
        except RuntimeError:
            new.earlier = gtsam.Values(self.earlier)
        return new

    def update(self, graph, values, stamps, remove=()):
        return list(self.solver.update(graph, values, list(remove)).getNewFactorsIndices())

    def covariance(self, key):
        return self.solver.marginalCovariance(key)

    def joint_covariance(self, keys):
        return _joint(self.solver, keys)

    def current(self) -> gtsam.Values:
        """Every key's estimate now: the solver's, and the failed solvers' for the keys it
        no longer holds."""
        return self._with_earlier(self.solver.calculateEstimate())

    def estimate(self):
        return self._with_earlier(self._refined(self.solver.calculateEstimate()))

    def _with_earlier(self, values: gtsam.Values) -> gtsam.Values:
        if self.earlier.size() == 0:
            return values
        out = gtsam.Values(self.earlier)
        out.insert_or_assign(values)
        return out

    def _refined(self, values: gtsam.Values) -> gtsam.Values:
        if not self.refine:
            return values
        # iSAM2 relinearizes only near the new factors (partial check): after a long GNSS
        # gap the states inside it keep a stale linearization. One full relinearization
        # pass (LM from iSAM2's estimate, a few iterations) settles them.
        p = gtsam.LevenbergMarquardtParams()
        p.setMaxIterations(self.refine)
        return gtsam.LevenbergMarquardtOptimizer(self.solver.getFactorsUnsafe(), values,
                                                 p).optimize()


class _FixedLag(Backend):
    marginalizes = True

    def __init__(self, cfg: GraphConfig):
        super().__init__(cfg)
        self.lag = cfg.lag
        self._stamps: dict[int, float] = {}

    def update(self, graph, values, stamps, remove=()):
        assert not remove  # (swaps is False)
        ts = gtsam.FixedLagSmootherKeyTimestampMap()
        for k, t in stamps.items():
            ts.insert((k, t))
        self.solver.update(graph, values, ts)
        self._stamps.update(stamps)
        if stamps:
            # The smoother marginalizes keys older than (newest stamp - lag) inside update.
            horizon = max(stamps.values()) - self.lag
            self._stamps = {k: t for k, t in self._stamps.items() if t >= horizon}
        return []  # (no index is asked of a backend that does not swap)

    def leaving(self, t_new):
        horizon = t_new - self.lag
        return [k for k, t in self._stamps.items() if t < horizon]

    def estimate(self):
        return self.solver.calculateEstimate()


BATCH_FRACTION = 0.65  # ISAM2::recalculate's kBatchThreshold


class FixedLag(_FixedLag):
    """GTSAM's IncrementalFixedLagSmoother on a plain ISAM2, but eliminating in time order.

    The GTSAM smoother orders each re-elimination in two groups (keys leaving the window
    first, the rest of the window after, COLAMD inside each), so the newest state can land
    deep in the Bayes tree: its marginal covariance, read after every update, then walks a
    long path of cliques (~0.7 ms against ~0.08 ms at the root in plain ISAM2). Here each
    stamp is its own group, oldest first. That puts the newest keyframe at the root, and
    keeps an invariant marginalization needs: a clique's subtree holds only keys no newer
    than its own (an orphaned subtree keeps it: it hangs below the first-eliminated key of
    its separator), so the keys older than the horizon always form leaf subtrees. GTSAM
    instead walks the Bayes tree for keys to re-eliminate (gatherAdditionalKeysToReEliminate,
    not in the Python wrapper); without that, marginalizeLeaves of a non-leaf silently
    corrupts a release build. Time order costs a keyframe chain nothing: it is the order of
    a Kalman smoother.
    """

    name = "fixed_lag"
    swaps = True

    def __init__(self, cfg: GraphConfig):
        super().__init__(cfg)
        params = isam2_params(cfg)
        # Marginalizing removes factors every update: reuse their slots, or the solver's
        # factor lists grow with the log (an hour at 0.1 s keyframes: ~10 MB of empty slots).
        params.findUnusedFactorSlots = True
        # Adaptive reordering forces full re-eliminations that predictUpdateInfo does not
        # foresee (see _groups). Off by default; kept off.
        params.enableAdaptiveReorder = False
        self.solver = gtsam.ISAM2(params)
        # Keys handed over without a stamp stay for good, eliminated last (with the newest).
        self._unstamped: set[int] = set()
        self._newest = float("-inf")

    def _groups(self, graph, values, new: list[int]) -> gtsam.KeyGroupMap:
        """Elimination groups: the rank of each key's stamp among the keys this update
        re-eliminates. Ranks among those, not stamps nor window ranks: ccolamd takes group
        numbers only below the number of variables it orders (else a garbage ordering and
        ValueError). ISAM2 re-eliminates everything when the old keys it touches are at
        least 65 % of all it holds (``recalculate``); predictUpdateInfo's own flag for that
        counts before the new keys are added, so it is redone here."""
        affected, _ = self.solver.predictUpdateInfo(graph, values, gtsam.ISAM2UpdateParams())
        window, inf = self._stamps, float("inf")
        stamp = {k: window.get(k, inf) for k in affected}  # one pass over a C++ set
        old = len(stamp) - sum(k in stamp for k in new)
        if old >= BATCH_FRACTION * (len(window) + len(self._unstamped)):
            stamp = {k: window.get(k, inf) for k in window.keys() | self._unstamped}
        rank = {t: i for i, t in enumerate(sorted(set(stamp.values())))}
        groups = gtsam.KeyGroupMap()
        for k, t in stamp.items():
            groups.insert2(k, rank[t])
        return groups

    def update(self, graph, values, stamps, remove=()):
        new = values.keys()
        self._unstamped.update(k for k in new if k not in stamps)
        # In place: after a failure the smoother drops this backend and builds a new one.
        window = self._stamps
        window.update(stamps)
        # As GTSAM: the newest stamp sets the horizon; keys strictly older than it leave.
        if stamps:
            self._newest = max(self._newest, *stamps.values())
        horizon = self._newest - self.lag
        leaving = [k for k, t in window.items() if t < horizon]
        params = gtsam.ISAM2UpdateParams()
        params.constrainedKeys = self._groups(graph, values, new)
        if remove:
            params.removeFactorIndices = list(remove)
        # A RuntimeError from any of these calls leaves the solver unusable: the smoother
        # drops it and rebuilds from its own copy of the window.
        indices = list(self.solver.update(graph, values, params).getNewFactorsIndices())
        if leaving:
            keys = gtsam.KeyList()
            for k in leaving:
                keys.push_back(k)
                del window[k]
            # (The factors it removes free their slots: the others keep their indices.)
            self.solver.marginalizeLeaves(keys)
        return indices

    def covariance(self, key):
        return self.solver.marginalCovariance(key)

    def joint_covariance(self, keys):
        return _joint(self.solver, keys)


INFORMATION_FLOOR = 1e-9  # smallest eigenvalue of a window's information matrix


class BatchFixedLag(_FixedLag):
    """BatchFixedLagSmoother has no marginalCovariance in this wheel: Marginals of its window."""

    name = "batch_fixed_lag"

    def __init__(self, cfg: GraphConfig):
        super().__init__(cfg)
        p = gtsam.LevenbergMarquardtParams()
        p.setMaxIterations(cfg.batch_max_iterations)
        # QR, as isam2_params: multifrontal Cholesky finds IMU windows indeterminate.
        p.setLinearSolverType("MULTIFRONTAL_QR")
        self.solver = gtsam.BatchFixedLagSmoother(cfg.lag, p)
        # The window's information matrix at its estimate, and each key's columns in it.
        self._information: tuple[np.ndarray, dict[int, tuple[int, int]]] | None = None

    def update(self, graph, values, stamps, remove=()):
        self._information = None
        return super().update(graph, values, stamps, remove)

    def holds(self, key):
        return bool(self.solver.getLinearizationPoint().exists(key))

    def covariance(self, key):
        # gtsam.Marginals factors the window by Cholesky, which fails where QR does not:
        # the marginal from the window's dense information matrix H instead (a few hundred
        # columns), one key's block of H^-1 at a time: a solve for its columns, where
        # inverting all of H (an eigen-decomposition) had cost 5x as much.
        if self._information is None:
            values = self.solver.calculateEstimate()
            ordering, tangent = gtsam.Ordering(), values.zeroVectors()
            columns, start = {}, 0
            for k in values.keys():
                ordering.push_back(k)
                n = len(tangent.at(k))  # its tangent space: 6 for a Pose3, 3 for a Point3
                columns[k] = (start, n)
                start += n
            h, _ = self.solver.getFactors().linearize(values).hessian(ordering)
            # A direction the window does not observe gets a huge variance (1 / floor), not
            # the zero a pseudo-inverse would claim.
            h[np.diag_indices_from(h)] += INFORMATION_FLOOR
            self._information = (h, columns)
        h, columns = self._information
        start, n = columns[key]
        unit = np.zeros((h.shape[0], n))
        unit[start:start + n] = np.eye(n)
        block = np.linalg.solve(h, unit)[start:start + n]
        return 0.5 * (block + block.T)


class Batch(Backend):
    """Levenberg-Marquardt over the whole log, once, in ``optimize()``.

    Online, an iSAM2 runs over the same factors: it gives the online answers, and its
    estimate is where Levenberg-Marquardt starts. Dead-reckoned first guesses, hundreds of
    metres off after a GNSS outage, led LM to worse local minima (KITTI, GPS withheld
    350-410 s: 5.6 m against isam2's 0.95 m).
    """

    name = "batch"
    has_marginals = False  # offline: the online covariances are not worth their cost

    def __init__(self, cfg: GraphConfig):
        super().__init__(cfg)
        self.graph = gtsam.NonlinearFactorGraph()  # every factor of the log
        self.values = gtsam.Values()  # every key's first guess
        self.online = Isam2(cfg)
        self.result: gtsam.Values | None = None
        self._collect = True

    def update(self, graph, values, stamps, remove=()):
        assert not remove  # (swaps is False: its graph keeps every factor it was given)
        if self._collect:
            self.graph.push_back(graph)
            self.values.insert(values)
        self._collect = True
        return self.online.update(graph, values, stamps)

    def restart(self):
        """A fresh iSAM2 (which keeps the failed one's estimate of the keys it loses: LM
        starts them there, not at their first guesses); the log's factors stay, those of the
        failed update too (Levenberg-Marquardt's damping copes with what made iSAM2 fail; no
        measurement is lost). The next update is the smoother's rebuild of its window
        (factors collected already, priors standing in for the marginals): for iSAM2 only."""
        new = copy.copy(self)
        new.online = self.online.restart()
        new._collect = False
        return new

    def pose(self, key):
        return self.online.pose(key) if self.result is None else self.result.atPose3(key)

    def holds(self, key):
        return self.online.holds(key)

    def covariance(self, key):
        """The online iSAM2's marginal (for the gate: batch keeps no running covariance)."""
        return self.online.covariance(key)

    def joint_covariance(self, keys):
        return self.online.joint_covariance(keys)

    def point(self, key):
        return self.online.point(key) if self.result is None else self.result.atPoint3(key)

    def velocity(self, key):
        return (self.online.velocity(key) if self.result is None
                else np.asarray(self.result.atVector(key)))

    def bias(self, key):
        return (self.online.bias(key) if self.result is None
                else self.result.atConstantBias(key))

    def optimize(self) -> gtsam.Values:
        start = gtsam.Values(self.values)
        start.update(self.online.current())
        p = gtsam.LevenbergMarquardtParams()
        p.setMaxIterations(self.cfg.batch_max_iterations)
        self.result = gtsam.LevenbergMarquardtOptimizer(self.graph, start, p).optimize()
        return self.result

    def estimate(self):
        return self.online.current() if self.result is None else self.result


BACKENDS = {"isam2": Isam2, "fixed_lag": FixedLag, "batch": Batch,
            "batch_fixed_lag": BatchFixedLag}


def make_backend(name: str, cfg: GraphConfig) -> Backend:
    try:
        return BACKENDS[name](cfg)
    except KeyError:
        raise ValueError(f"unknown graph backend '{name}'; choose from {', '.join(BACKENDS)}") \
            from None


def _joint(solver: gtsam.ISAM2, keys: list[int]) -> np.ndarray:
    vector = gtsam.KeyVector()
    for k in keys:
        vector.append(k)
    joint = solver.jointMarginalCovariance(vector)
    return np.block([[joint.at(a, b) for b in keys] for a in keys])
