"""robot_localization's UKF (ukf.cpp): the EKF's state, motion model and partial updates,
with the unscented transform in place of the Jacobians.

Sigma points of the mean x and covariance P (n = 15 states, 2n + 1 = 31 points):

    lambda = alpha^2 (n + kappa) - n,      L L^T = (n + lambda) P        (Cholesky)
    X_0 = x,   X_i = x + L_i,   X_(n+i) = x - L_i                         (L_i: columns of L)
    Wm_0 = lambda / (n + lambda),   Wc_0 = Wm_0 + 1 - alpha^2 + beta
    Wm_i = Wc_i = 1 / (2 (n + lambda))

Prediction over dt: all 31 points through the motion model at once (filter.transition_points,
each at its own angles); x and P become their weighted mean and covariance, plus dt Q.

Correction of the fields ``idx``: the points' predicted measurements Z_i = h(X_i) (a
selection of fields, or the GNSS antenna at p + R(rpy) arm), their mean z^, covariance P_zz
and cross-covariance P_xz with the state; S = P_zz + R, K = P_xz S^-1, gate on
y^T S^-1 y >= threshold^2 (y = z - z^), then x <- x + K y, P <- P - K S K^T.

Angles: the differences of roll, pitch and yaw between points, and to the mean, are
wrapped, and so is the innovation, as in ukf.cpp; their mean is taken on the wrapped offsets
to the central point (moments(): ukf.cpp's circular mean agrees to third order in the
points' spread and can leave P indefinite).

Numerics: with alpha = 1e-3 the weights are huge and of both signs (Wm_0 = -1e6, Wm_i =
3.3e4); summed as written, P would be the small difference of large terms and could lose
its positive definiteness. moments() sums the same quantities from the points' offsets to
X_0, where only positive weights remain (the identity is in its docstring). Should a
Cholesky still fail, P is repaired (symmetrized, eigenvalues floored) and the repair counted.

Two things ukf.cpp does are a choice here (``ekf.ukf_letter``):

- it fuses the first measurement after a prediction with the predicted points, whose spread
  does not hold the process noise dt Q just added to P (only later measurements regenerate
  the points from P), and
- it shrinks P by K P_zz K^T, leaving the measurement noise out of S = P_zz + R.

With ``ukf_letter`` (the default, robot_localization's answers) both are kept; without it the
points are regenerated from (x, P) at every correction and P shrinks by K S K^T, the
textbook UKF, which on a linear model is the Kalman filter (tests/ekf/test_ukf.py). Bugs not
kept either way: ukf.cpp wraps the state differences of P_xz at the measurement's positions
instead of the angles' (a no-op unless a point straddles +-pi), and after initialization it
fuses the other parts of the first message with all-zero points (a no-op update).

graphloc's heading alignment (heading.py, not ukf_node's) makes the yaw up until GNSS aligns
it; meanwhile the node predicts linearized, as the EKF (Ukf._predict in node.py says why).

Augmented states (filter.py) widen the state beyond 15 (n, and 2n + 1 points): GNSS bias
states (gnss_bias.py), which the model scales by phi, a biased fix's rows transformed as
the antenna's are, p + R(rpy) arm + b; and yaw offsets (yaw_offset.py), a random walk, a
yaw through one being yaw - d, linear, appended to the moments (_through_offset). A
sensor's robust kernel inflates R as in the EKF (filter.reweighted).
"""

from __future__ import annotations

import math

import numpy as np

from graphloc.ekf.filter import (
    ANGLES,
    FLOOR,
    ROLL,
    VX,
    Filter,
    N,
    corrected,
    floored,
    gated,
    inverse,
    reweighted,
    rotated,
    transition_points,
    wrap,
)
from graphloc.ekf.gnss_bias import BiasObservation, GnssBiases
from graphloc.ekf.yaw_offset import OffsetObservation, YawOffsets

_PI = math.pi
_TAU = 2.0 * math.pi
_ANGLE_SLICE = slice(ROLL, VX)  # roll, pitch, yaw: contiguous in the state
# A repaired P's eigenvalues are at least this fraction of its largest (and FLOOR): far from
# what a Cholesky needs, far below any variance that matters.
_REPAIR_RELATIVE = 1e-12


class Weights:
    """The sigma points' weights for n states and robot_localization's alpha, kappa, beta."""

    def __init__(self, n: int, alpha: float, kappa: float, beta: float):
        self.n = n
        self.lam = alpha * alpha * (n + kappa) - n
        self.scale = n + self.lam  # L L^T = scale P
        self.mean0 = self.lam / self.scale  # Wm_0
        self.cov0 = self.mean0 + (1.0 - alpha * alpha + beta)  # Wc_0
        self.other = 1.0 / (2.0 * self.scale)  # Wm_i = Wc_i, i >= 1
        self.cov_sum = self.cov0 + 2 * n * self.other  # sum of Wc (2 - alpha^2 + beta)

    def mean(self) -> np.ndarray:
        """Wm as an array (the tests'; the filter uses the scalars)."""
        return np.array([self.mean0] + [self.other] * (2 * self.n))

    def covariance(self) -> np.ndarray:
        """Wc as an array."""
        return np.array([self.cov0] + [self.other] * (2 * self.n))


def wrap_array(a: np.ndarray) -> np.ndarray:
    """Angles in [-pi, pi) (the values already inside are returned as they are)."""
    return np.where(np.abs(a) <= _PI, a, np.remainder(a + _PI, _TAU) - _PI)


def cholesky(a: np.ndarray) -> np.ndarray:
    """The lower Cholesky factor of a; NaN everywhere when a is not positive definite."""
    try:
        return np.linalg.cholesky(a)
    except np.linalg.LinAlgError:
        return np.full_like(a, np.nan)


def repaired(p: np.ndarray, relative: float = _REPAIR_RELATIVE) -> np.ndarray:
    """The symmetric positive definite matrix nearest p in the eigenvalues: p symmetrized,
    its eigenvalues floored at FLOOR and at ``relative`` times the largest."""
    p = 0.5 * (p + p.T)
    w, v = np.linalg.eigh(p)
    w = np.maximum(w, max(FLOOR, relative * float(np.abs(w).max())))
    p = (v * w).dot(v.T)
    return 0.5 * (p + p.T)


def sigma_points(x: np.ndarray, root: np.ndarray) -> np.ndarray:
    """The 2n + 1 points (rows) x, x + L_i, x - L_i of the factor ``root`` = L."""
    lt = root.T
    return np.concatenate((x[None, :], x + lt, x - lt))


def moments(points: np.ndarray, w: Weights) -> tuple[np.ndarray, np.ndarray]:
    """The weighted mean and covariance of the points (rows; 15 state fields, then any
    further linear ones), roll, pitch and yaw as angles: their differences wrapped.

    Computed from the offsets E_i = X_i - X_0 (angles wrapped; E_0 = 0): with
    u = W sum_(i>=1) E_i the mean is X_0 + u (sum Wm = 1), and
    sum_i Wc_i (E_i - u)(E_i - u)^T = W E^T E + (sum Wc - 2) u u^T
    (sum Wc - 2 = beta - alpha^2): no weight of -1e6 left in it, and positive semi-definite
    by construction whenever beta >= alpha^2. The angles' mean is the weighted mean of their
    wrapped offsets to X_0; ukf.cpp takes the circular mean (atan2 of the weighted sines and
    cosines), which agrees to third order in the points' spread (0.4 % of a standard
    deviation at alpha = 1e-3) but, used in the same sums, can leave P indefinite."""
    x0 = points[0]
    e = points[1:] - x0
    ang = e[:, _ANGLE_SLICE]
    if float(np.abs(ang).max()) > _PI:  # (points spread over +-pi: never with sane P)
        e[:, _ANGLE_SLICE] = wrap_array(ang)
    wi = w.other
    u = wi * e.sum(axis=0)
    mean = x0 + u
    for a in ANGLES:
        v = mean.item(a)
        if not -_PI <= v <= _PI:
            mean[a] = wrap(v)
    cov = e.T.dot(e)
    cov *= wi
    cov += (w.cov_sum - 2.0) * u[:, None] * u
    return mean, cov


def _through_offset(mean: np.ndarray, cov: np.ndarray, cols: np.ndarray,
                    offset: OffsetObservation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The moments with one more column, yaw - d (a source's yaw through its offset d:
    yaw_offset.py), and ``cols`` pointing the offset's row at it. It is linear in the
    state: its transform is exact from the moments, no points needed."""
    a, c = int(cols[offset.row]), offset.col
    m = len(mean)
    d = cov[:, a] - cov[:, c]
    ext = np.empty((m + 1, m + 1))
    ext[:m, :m] = cov
    ext[m, :m] = ext[:m, m] = d
    ext[m, m] = d[a] - d[c]
    cols = cols.copy()
    cols[offset.row] = m
    return np.append(mean, mean[a] - mean[c]), ext, cols


class UnscentedFilter(Filter):
    """The EKF's Filter (state, covariance, time, start-up and resets) with ukf.cpp's
    predict and correct. ``letter``: robot_localization's two choices (module docstring)."""

    def __init__(self, process_noise: np.ndarray, initial_covariance: np.ndarray,
                 initial_state: np.ndarray | None = None, dynamic_process_noise: bool = False,
                 alpha: float = 0.001, kappa: float = 0.0, beta: float = 2.0,
                 letter: bool = True, model=transition_points,
                 gnss_biases: GnssBiases | None = None, yaw_offsets: YawOffsets | None = None):
        super().__init__(process_noise, initial_covariance, initial_state,
                         dynamic_process_noise, gnss_biases, yaw_offsets)
        self.weights = Weights(self.n, alpha, kappa, beta)
        self.letter = letter
        self.model = model  # (points, dt) -> points: the tests pass a linear one
        # (P, points, their covariance) of the last prediction: with ``letter`` a correction
        # uses them while P is still that array (every step makes a new P, never writes one)
        self._predicted: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.repairs = 0  # Cholesky failures repaired
        # Set by the node while the heading is made up (heading.py): predict linearized,
        # as the EKF does (see Ukf in node.py); and how often that was done.
        self.linearized = False
        self.linearized_predictions = 0
        self.alpha, self.kappa, self.beta = alpha, kappa, beta

    # -- sigma points -----------------------------------------------------------------------
    def _root(self) -> np.ndarray:
        """L with L L^T = (n + lambda) P; P repaired first if it has no Cholesky factor."""
        scale = self.weights.scale
        root = cholesky(scale * self.P)
        if math.isfinite(root.item(-1)):  # (a failed factorization is all NaN)
            return root
        self.repairs += 1
        p = self.P
        if not np.all(np.isfinite(p)):  # nothing to repair from: start the covariance over
            p = np.eye(self.n)
        for relative in (_REPAIR_RELATIVE, 1e-9, 1e-6):  # firmer floors, should one not do
            self.P = repaired(p, relative)
            root = cholesky(scale * self.P)
            if math.isfinite(root.item(-1)):
                break
        return root

    def points(self) -> np.ndarray:
        """The sigma points of the current (x, P)."""
        return sigma_points(self.x, self._root())

    # -- ukf.cpp's predict and correct ------------------------------------------------------------
    def predict(self, dt: float) -> tuple[None, float]:
        """Advance by dt. Returns (None, pose-block noise scale): no Jacobian to smooth with."""
        if self.linearized:
            _, scale = Filter.predict(self, dt)
            self.linearized_predictions += 1
            return None, scale
        moved = self.model(self.points(), dt)
        q, scale = self.process_noise()
        if self.n == N:
            self.x, spread = moments(moved, self.weights)
            p = spread + dt * q
        else:  # (the model leaves the augmented columns as they are)
            phi, noise = self.augmented_step(dt)
            moved[:, N:] *= phi
            self.x, spread = moments(moved, self.weights)
            p = spread.copy()
            p[:N, :N] += dt * q
            p[N:, N:] += noise
        self.P = p
        # what ukf.cpp's next correction uses (ukf_letter): the points and their covariance,
        # the process noise not in it
        self._predicted = (p, moved, spread)
        return None, scale

    def _spread(self, lever: bool) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
        """(points, their mean, their covariance) that the correction transforms. A selection
        of fields needs no points: the unscented transform of a selection is that selection
        of the points' mean and covariance, and for points made from (x, P) those are x and
        P exactly (they lie symmetric about x: sum W E_i = 0, W E^T E = P); the points
        (None here) are formed only for the antenna's nonlinear h. tests/ekf/test_ukf.py
        checks this against the transform of the points themselves."""
        predicted = self._predicted
        if self.letter and predicted is not None and predicted[0] is self.P:
            return predicted[1], self.x, predicted[2]  # ukf.cpp: the predicted points
        return (self.points() if lever else None), self.x, self.P

    def correct(self, idx: np.ndarray, z: np.ndarray, rm: np.ndarray, threshold: float,
                angle_pos: tuple[int, ...] | None = None,
                lever: tuple[np.ndarray, np.ndarray] | None = None,
                nis: bool = False, bias: BiasObservation | None = None,
                offset: OffsetObservation | None = None,
                robust: tuple[str, float] | None = None) -> bool:
        """Fuse z (fields ``idx``) unless its squared Mahalanobis distance reaches
        threshold^2 (Filter.correct's contract). Returns whether it was fused."""
        rm = floored(rm)
        if bias is not None:
            self.observe_bias(bias)
            if lever is None:  # the antenna at the origin of base_link, plus the bias
                lever = (np.zeros(3), bias.rows)
        pts, mean, cov = self._spread(lever is not None)
        cols = idx
        n = self.n
        if lever is not None:
            # The antenna rows measure p + R(rpy) arm (+ b): extra columns of the points, one
            # per such row, transformed with the state's.
            arm, rows = lever
            # (pts is not None: _spread forms the points when there is a lever arm)
            tip = pts[:, :3] + rotated(pts, arm)  # type: ignore[index, operator, arg-type]
            tip = tip[:, idx[rows]]
            if bias is not None:
                at = {int(r): c for r, c in zip(bias.rows, bias.cols, strict=True)}
                for k, r in enumerate(rows):
                    if int(r) in at:
                        tip[:, k] += pts[:, at[int(r)]]  # type: ignore[index]
            cols = idx.copy()
            cols[rows] = n + np.arange(len(rows))
            mean, cov = moments(np.concatenate((pts, tip), axis=1),  # type: ignore[arg-type]
                                self.weights)
        if offset is not None:
            mean, cov, cols = _through_offset(mean, cov, cols, offset)
        pxz = cov[:n].take(cols, 1)  # P_xz
        pzz = pxz.take(cols, 0) if lever is None and offset is None else \
            cov.take(cols, 0).take(cols, 1)  # P_zz
        s = pzz + rm
        y = z - mean.take(cols)
        if angle_pos is not None:
            for k in angle_pos:
                v = y.item(k)
                if not -_PI <= v <= _PI:
                    y[k] = wrap(v)
        s_inv = inverse(s)
        if not gated(y, s_inv, threshold, self, nis):
            return False
        if robust is not None:
            s, s_inv, _ = reweighted(robust, y, s, s_inv, rm)
        k = pxz.dot(s_inv)
        self.x = corrected(self.x, k, y)
        # P - K S K^T = P - K P_xz^T (K S = P_xz); ukf.cpp's letter: P - K P_zz K^T.
        p = self.P - (k.dot(pzz).dot(k.T) if self.letter else k.dot(pxz.T))
        p += p.T
        p *= 0.5  # symmetric: the next Cholesky reads one triangle only
        self.P = p
        return True

    def summary(self) -> dict:
        return {"unscented": {"alpha": self.alpha, "kappa": self.kappa, "beta": self.beta,
                              "robot_localization_letter": self.letter,
                              "covariance_repairs": self.repairs,
                              "linearized_predictions": self.linearized_predictions}}
