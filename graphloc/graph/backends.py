"""The four solvers behind one small interface.

Each takes new factors and values (and keyframe stamps, which the fixed-lag ones need),
and answers for ONE key at a time: reading every value after each update grows with the
whole history (notes: 138 s vs 17 s on KITTI).

- isam2: incremental smoothing of the whole history (ISAM2, QR).
- fixed_lag: IncrementalFixedLagSmoother, keys older than ``lag`` s are marginalized.
- batch: collects everything; Levenberg-Marquardt once, in ``optimize()``; until then it
  answers with the initial values it was given.
- batch_fixed_lag: BatchFixedLagSmoother (LM over the window at every update).
"""

from __future__ import annotations

import gtsam
import numpy as np

from graphloc.config import GraphConfig


def isam2_params(cfg: GraphConfig) -> gtsam.ISAM2Params:
    p = gtsam.ISAM2Params()
    p.setFactorization(cfg.factorization)
    p.setRelinearizeThreshold(cfg.relinearize_threshold)
    p.relinearizeSkip = cfg.relinearize_skip
    p.enablePartialRelinearizationCheck = cfg.partial_relinearization_check
    gn = gtsam.ISAM2GaussNewtonParams()
    gn.setWildfireThreshold(cfg.wildfire_threshold)
    p.setOptimizationParams(gn)
    return p


class Backend:
    name = "base"
    has_marginals = True

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
               stamps: dict[int, float]) -> None:
        raise NotImplementedError

    # The incremental solvers (ISAM2 and both fixed-lag smoothers) answer these for one
    # key without computing every value; Batch overrides them.
    def pose(self, key: int) -> gtsam.Pose3:
        return self.solver.calculateEstimatePose3(key)

    def velocity(self, key: int) -> np.ndarray:
        return np.asarray(self.solver.calculateEstimateVector(key))

    def bias(self, key: int) -> gtsam.imuBias.ConstantBias:
        return self.solver.calculateEstimateConstantBias(key)

    def covariance(self, key: int) -> np.ndarray | None:
        return None

    def leaving(self, t_new: float) -> list[int]:
        """Keys the next update at ``t_new`` will marginalize (fixed-lag only)."""
        return []

    def estimate(self) -> gtsam.Values:
        """Every value the solver holds (call once, at the end)."""
        raise NotImplementedError


class Isam2(Backend):
    name = "isam2"

    def __init__(self, cfg: GraphConfig):
        self.solver = gtsam.ISAM2(isam2_params(cfg))
        self.refine = cfg.final_relinearization_iterations

    def update(self, graph, values, stamps):
        self.solver.update(graph, values)

    def covariance(self, key):
        return self.solver.marginalCovariance(key)

    def estimate(self):
        values = self.solver.calculateEstimate()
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
    def __init__(self, cfg: GraphConfig):
        self.lag = cfg.lag
        self._stamps: dict[int, float] = {}

    def update(self, graph, values, stamps):
        ts = gtsam.FixedLagSmootherKeyTimestampMap()
        for k, t in stamps.items():
            ts.insert((k, t))
        self.solver.update(graph, values, ts)
        self._stamps.update(stamps)
        if stamps:
            # The smoother marginalizes keys older than (newest stamp - lag) inside update.
            horizon = max(stamps.values()) - self.lag
            self._stamps = {k: t for k, t in self._stamps.items() if t >= horizon}

    def leaving(self, t_new):
        horizon = t_new - self.lag
        return [k for k, t in self._stamps.items() if t < horizon]

    def estimate(self):
        return self.solver.calculateEstimate()


class FixedLag(_FixedLag):
    name = "fixed_lag"

    def __init__(self, cfg: GraphConfig):
        super().__init__(cfg)
        params = isam2_params(cfg)
        # Marginalizing removes factors every update: reuse their slots, or the solver's
        # factor lists grow with the log (an hour at 0.1 s keyframes: ~10 MB of empty slots).
        params.findUnusedFactorSlots = True
        self.solver = gtsam.IncrementalFixedLagSmoother(cfg.lag, params)

    def covariance(self, key):
        return self.solver.marginalCovariance(key)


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
        self._marginals: dict[int, np.ndarray] | None = None

    def update(self, graph, values, stamps):
        super().update(graph, values, stamps)
        self._marginals = None

    def covariance(self, key):
        # gtsam.Marginals factors the window by Cholesky, which fails where QR does not:
        # the marginal from the window's dense Jacobian instead (a few hundred columns).
        if self._marginals is None:
            values = self.solver.calculateEstimate()
            ordering = gtsam.Ordering()
            dims = []
            for k in values.keys():
                ordering.push_back(k)
                # Pose3 X and bias B: 6 columns; velocity V: 3.
                dims.append((k, 3 if gtsam.Symbol(k).chr() == ord("v") else 6))
            a, _ = self.solver.getFactors().linearize(values).jacobian(ordering)
            # Inverse information by eigen-decomposition: symmetric positive definite by
            # construction; a direction the window does not observe gets a huge variance
            # (1 / floor), not the zero a pseudo-inverse would claim.
            w, v = np.linalg.eigh(a.T @ a)
            cov = (v / np.maximum(w, INFORMATION_FLOOR)) @ v.T
            self._marginals, start = {}, 0
            for k, n in dims:
                self._marginals[k] = cov[start:start + n, start:start + n]
                start += n
        return self._marginals[key]


class Batch(Backend):
    """Collects the whole graph; until ``optimize`` it answers with the initial values."""

    name = "batch"
    has_marginals = False

    def __init__(self, cfg: GraphConfig):
        self.cfg = cfg
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.result: gtsam.Values | None = None

    def update(self, graph, values, stamps):
        self.graph.push_back(graph)
        self.values.insert(values)

    def _current(self) -> gtsam.Values:
        return self.values if self.result is None else self.result

    def pose(self, key):
        return self._current().atPose3(key)

    def velocity(self, key):
        return np.asarray(self._current().atVector(key))

    def bias(self, key):
        return self._current().atConstantBias(key)

    def set_initial(self, key: int, value) -> None:
        """Correct an initial value already handed over (the dead-reckoned online guess)."""
        self.values.update(key, value)

    def optimize(self) -> gtsam.Values:
        p = gtsam.LevenbergMarquardtParams()
        p.setMaxIterations(self.cfg.batch_max_iterations)
        self.result = gtsam.LevenbergMarquardtOptimizer(self.graph, self.values, p).optimize()
        return self.result

    def estimate(self):
        return self._current()


BACKENDS = {"isam2": Isam2, "fixed_lag": FixedLag, "batch": Batch,
            "batch_fixed_lag": BatchFixedLag}


def make_backend(name: str, cfg: GraphConfig) -> Backend:
    try:
        return BACKENDS[name](cfg)
    except KeyError:
        raise ValueError(f"unknown graph backend '{name}'; choose from {', '.join(BACKENDS)}") \
            from None
