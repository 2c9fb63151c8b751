"""The 15-state EKF of robot_localization: omnidirectional kinematic model, partial updates.

State (robot_localization's order): x y z roll pitch yaw in the world frame; vx vy vz
vroll vpitch vyaw ax ay az in base_link. Euler angles are ZYX: R = Rz(yaw) Ry(pitch) Rx(roll).

Prediction over dt (no gravity, no omega x v term, rates and accelerations constant):

    p   <- p + R (v dt + a dt^2 / 2)
    rpy <- rpy + E(roll, pitch) w dt          E: the Euler-rate matrix (tan, 1/cos pitch)
    v   <- v + a dt
    P   <- F P F^T + dt Q                     F: the full analytic Jacobian, angles included

Correction of the fields ``idx`` with measurement z and covariance Rm:

    S = H P H^T + Rm,  K = P H^T S^-1,  gate on  y^T S^-1 y >= threshold^2
    x <- x + K y,      P <- (I - K H) P (I - K H)^T + K Rm K^T   (Joseph form, not symmetrized)

with covariance entries below NEGLIGIBLE flushed to zero now and then (slow subnormals).

Augmented states after the 15: three GNSS bias states per receiver whose errors are not
white (gnss_bias.py; F holds their Gauss-Markov phi, a fix's H their columns), then one yaw
offset per source aligned to ENU (yaw_offset.py; a random walk, -1 in its yaw's H). Their
noise is their own, not dt Q. Without either the filter is the 15 states alone, as
robot_localization's.

The prediction's arithmetic and the small inverse are the fast paths of fastpath.py (Python
floats for the scalar trigonometry, a handful of small numpy ops); that module lists every
speed trick of the EKF and what checks it.
"""

from __future__ import annotations

import math

import numpy as np

from graphloc.config import Config
from graphloc.ekf.fastpath import EYE, f_flat, inverse, transition
from graphloc.ekf.gnss_bias import BiasObservation, GnssBiases
from graphloc.ekf.state import (
    ANGLES,
    AX,
    AY,
    AZ,
    PITCH,
    ROLL,
    VPITCH,
    VROLL,
    VX,
    VY,
    VYAW,
    VZ,
    YAW,
    N,
    X,
    Y,
    Z,
    wrap,
)
from graphloc.ekf.yaw_offset import OffsetObservation, YawOffsets
from graphloc.frames import apply_rows, rpy_rotate_many, rpy_rows_and_derivatives

__all__ = [  # (the state layout and the fast paths, as the tests and the UKF read them here)
    "ANGLES", "AX", "AY", "AZ", "FLOOR", "PITCH", "ROLL", "VPITCH", "VROLL", "VX", "VY", "VYAW",
    "VZ", "YAW", "N", "X", "Y", "Z", "Filter", "augmented_states", "corrected", "floored",
    "gated", "inverse", "reweighted", "robust_inflation", "rotated", "transition",
    "transition_points", "wrap",
]
_PI = math.pi
FLOOR = 1e-9  # robot_localization's floor for measurement variances
# Covariance entries below NEGLIGIBLE (in any unit: 40 orders under any variance or
# correlation that matters) are set to zero at every FLUSH_EVERY-th correction. Couplings
# the measurements keep draining (on the KITTI drive the IMU's rates with the velocities
# between two fixes: by up to 4 orders an update) otherwise decay towards 1e-308, and
# products of such entries underflow into subnormal numbers, which x86 multiplies ~100x
# slower than normal ones: most KITTI updates met them (~2 us a message). Between flushes an
# entry falls to 1e-76 at worst, so products of three stay normal; flushing at every
# correction would cost ~1 us.
NEGLIGIBLE = 1e-60
FLUSH_EVERY = 4


def rotated(xs: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(roll, pitch, yaw) v for every row of ``xs`` (states) and one 3-vector v: the
    rotation of graphloc.frames.rpy_rows(), vectorized over the rows (as plane rotations:
    frames.rpy_rotate_many)."""
    ang = xs[:, ROLL:VX].T
    return np.array(rpy_rotate_many(np.cos(ang), np.sin(ang), v[0], v[1], v[2])).T


def transition_points(xs: np.ndarray, dt: float) -> np.ndarray:
    """transition()'s prediction of many states at once: ``xs`` holds one state per row (the
    UKF's 31 sigma points, each through the model at its own angles, as ukf.cpp's
    projectSigmaPoint). The same model, term for term, vectorized over the rows; the angles
    are not wrapped (the UKF wraps their differences). tests/ekf/test_ukf.py checks it
    against transition() row by row."""
    f = xs.T.copy()  # one row per field: each a contiguous run over the points
    c, s = np.cos(f[ROLL:VX]), np.sin(f[ROLL:VX])
    acc = f[AX:AZ + 1]  # (any GNSS bias rows after it are the caller's)
    d = f[VX:VZ + 1] * dt + acc * (0.5 * dt * dt)  # body displacement v dt + a dt^2 / 2
    m0, m1, m2 = rpy_rotate_many(c, s, d[0], d[1], d[2])
    f[X] += m0
    f[Y] += m1
    f[Z] += m2
    cr, cp = c[0], c[1]
    sr, sp = s[0], s[1]
    wr, wp, wy = f[VROLL], f[VPITCH], f[VYAW]
    cpi = 1.0 / cp
    q = sr * wp + cr * wy  # the Euler-rate matrix's rows share it
    f[ROLL] += dt * (wr + sp * cpi * q)
    f[PITCH] += dt * (cr * wp - sr * wy)
    f[YAW] += dt * cpi * q
    f[VX:VZ + 1] += acc * dt
    return f.T


def gated(y: np.ndarray, s_inv: np.ndarray, threshold: float, owner, nis: bool) -> bool:
    """robot_localization's Mahalanobis gate on innovation ``y`` (``s_inv`` = S^-1): False
    when y^T S^-1 y >= threshold^2. ``nis``: record it as ``owner.last_nis``, gated or not.
    An infinite threshold passes everything (NaN distances included) without computing it."""
    if not nis and threshold == math.inf:
        return True
    d2 = float(y.dot(s_inv.dot(y)))  # the squared Mahalanobis distance
    if nis:
        owner.last_nis = d2
    return threshold == math.inf or not d2 >= threshold * threshold  # (NaN passes, as in rl)


def robust_inflation(kernel: str, width: float, y: np.ndarray, s_inv: np.ndarray) -> float:
    """1 / w, the factor by which an M-estimator (a sensor's ``robust_kernel``, as the
    graph's factors have it: gtsam's Huber and Cauchy) inflates R for innovation y at
    Mahalanobis distance d = sqrt(y^T S^-1 y): Huber w = k / d beyond k, Cauchy
    w = 1 / (1 + (d / k)^2). One reweighting at the predicted state: the filter's form of
    the smoother's robust fix factor (a multipath jump pulls with a bounded influence
    instead of in full)."""
    d = math.sqrt(max(float(y.dot(s_inv.dot(y))), 0.0))
    if kernel == "huber":
        return d / width if d > width else 1.0
    if kernel == "cauchy":
        return 1.0 + (d / width) ** 2
    return 1.0


def reweighted(robust: tuple[str, float], y: np.ndarray, s: np.ndarray, s_inv: np.ndarray,
               rm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(S, S^-1, R) with R inflated by robust_inflation() for ``robust`` = (kernel, width):
    the correction's, both filters' (as they are within the kernel's width)."""
    inflation = robust_inflation(*robust, y, s_inv)
    if inflation <= 1.0:
        return s, s_inv, rm
    s = s + (inflation - 1.0) * rm
    return s, inverse(s), inflation * rm


def corrected(x: np.ndarray, gain: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x + K y, its angles wrapped to [-pi, pi]."""
    x = x + gain.dot(y)
    for a in ANGLES:
        v = x.item(a)
        if not -_PI <= v <= _PI:
            x[a] = wrap(v)
    return x


def floored(rm: np.ndarray) -> np.ndarray:
    """R with robot_localization's floors: negative variances flip, tiny ones become FLOOR."""
    if min(rm.diagonal().tolist()) >= FLOOR:
        return rm
    rm = rm.copy()
    np.fill_diagonal(rm, np.maximum(np.abs(rm.diagonal()), FLOOR))
    return rm


def augmented_states(config: Config) -> tuple[GnssBiases, YawOffsets]:
    """The states a filter core carries beyond the 15, in the order they follow them: GNSS
    biases, then yaw offsets."""
    biases = GnssBiases(config)
    return biases, YawOffsets(config, N + biases.extra)


class Filter:
    """State, covariance and time of the filter; predict and correct as the equations read."""

    def __init__(self, process_noise: np.ndarray, initial_covariance: np.ndarray,
                 initial_state: np.ndarray | None = None, dynamic_process_noise: bool = False,
                 gnss_biases: GnssBiases | None = None, yaw_offsets: YawOffsets | None = None):
        self.Q = np.array(process_noise, dtype=float)
        self.biases = gnss_biases if gnss_biases is not None and gnss_biases.extra else None
        self.offsets = yaw_offsets if yaw_offsets is not None and yaw_offsets.extra else None
        self._n_bias = 0 if self.biases is None else self.biases.extra
        extra = self._n_bias + (0 if self.offsets is None else self.offsets.extra)
        assert self.offsets is None or self.offsets.first_col == N + self._n_bias
        self.n = N + extra  # the 15, then any GNSS bias states, then any yaw offsets
        self.x = np.zeros(self.n)
        if initial_state is not None:
            self.x[:N] = initial_state
        # augmented states: unit variance until they start (a receiver's first fix, an
        # offset's prior or its start from the yaw)
        self.P = np.eye(self.n)
        self.P[:N, :N] = initial_covariance
        if self.offsets is not None:
            self.offsets.with_priors(self.x, self.P)
        self.augmented_noise: np.ndarray | None = None  # the last prediction's (the RTS's Q)
        self._F_full = np.eye(self.n) if extra else None  # F with the augmented states' phi
        self._F_full_flat = f_flat(self.n)  # where transition() fills it
        self._aug_diag = (N + np.arange(extra)) * (self.n + 1)  # flat: their phi
        self.time = math.nan  # robot_localization's lastMeasurementTime
        self.initialized = False
        self.dynamic_process_noise = dynamic_process_noise
        self._F = EYE.copy()  # the Jacobian, refilled in place by every prediction
        self._Ft = self._F.T  # a view: follows the refills
        # The last R that correct() found floored already (sensors hand out the same cached
        # R for a repeated covariance, and nothing writes into an R): saves re-checking it.
        self._rm_ok: np.ndarray | None = None
        self._corrections = 0  # for the flush of negligible covariances (NEGLIGIBLE)
        self.last_nis = math.nan  # of the last correct(nis=True)

    def process_noise(self) -> tuple[np.ndarray, float]:
        """Q, and the factor its pose block was scaled by (dynamic_process_noise_covariance:
        the squared norm of the body twist, so a robot at rest does not drift)."""
        if not self.dynamic_process_noise:
            return self.Q, 1.0
        scale = float(np.dot(self.x[VX:AX], self.x[VX:AX]))
        q = self.Q.copy()
        q[:6, :6] *= scale
        return q, scale

    def predict(self, dt: float) -> tuple[np.ndarray | None, float]:
        """Advance by dt; returns F (valid until the next prediction, which refills it) and
        the pose-block noise scale (for a smoother). (None for F: a core without one, the
        UKF's.)"""
        if self._F_full is not None:
            return self._predict_augmented(dt)
        self.x, f = transition(self.x, dt, self._F)
        if self.dynamic_process_noise:
            q, scale = self.process_noise()
        else:
            q, scale = self.Q, 1.0
        p = f.dot(self.P).dot(self._Ft)
        p += dt * q  # in place: p is new (the P it replaces may be held by a published state)
        self.P = p
        return f, scale

    def augmented_step(self, dt: float) -> tuple[np.ndarray | float, np.ndarray]:
        """(phi per augmented state, or one for all, and their block's noise) over dt: the
        biases a Gauss-Markov step (gnss_bias.py), the offsets a random walk (yaw_offset.py)."""
        b, o = self.biases, self.offsets
        if o is None:
            return b.step(dt)  # type: ignore[union-attr]  # (there are augmented states)
        walk = o.noise(dt)
        nb = self._n_bias
        if b is None:
            return 1.0, np.diag(walk)
        phi_b, noise_b = b.step(dt)
        phi = np.ones(self.n - N)
        phi[:nb] = phi_b
        noise = np.zeros((self.n - N, self.n - N))
        noise[:nb, :nb] = noise_b
        noise[nb:, nb:] = np.diag(walk)
        return phi, noise

    def _predict_augmented(self, dt: float) -> tuple[np.ndarray, float]:
        """predict() with augmented states: the 15 as there, the others their own step."""
        assert self._F_full is not None
        x15, f = transition(self.x[:N], dt, self._F_full, self._F_full_flat)
        q, scale = self.process_noise()
        phi, noise = self.augmented_step(dt)
        f.put(self._aug_diag, phi)
        self.x = np.concatenate((x15, phi * self.x[N:]))
        p = f.dot(self.P).dot(f.T)
        p[:N, :N] += dt * q
        p[N:, N:] += noise
        self.P = p
        self.augmented_noise = noise
        return f, scale

    def innovation(self, idx: np.ndarray, z: np.ndarray, angle_pos: tuple[int, ...] | None,
                   lever: tuple[np.ndarray, np.ndarray] | None = None,
                   bias: BiasObservation | None = None,
                   offset: OffsetObservation | None = None
                   ) -> tuple[np.ndarray, np.ndarray | None]:
        """y = z - h(x) (angle components wrapped), and the dense H when h is not a selection.

        ``lever`` = (lever arm in base_link, rows of z that carry it): those rows measure a
        point at p + R(rpy) lever (a GNSS antenna), not base_link itself. ``bias``: rows
        that also measure a receiver's bias states. ``offset``: a yaw row that measures
        yaw - d, a source's yaw reference offset.
        """
        y = z - self.x.take(idx)
        if offset is not None:
            y[offset.row] += self.x.item(offset.col)
        if angle_pos is not None:
            for k in angle_pos:
                v = y.item(k)
                if not -_PI <= v <= _PI:
                    y[k] = wrap(v)
        if lever is None and bias is None and offset is None:
            return y, None
        h = np.zeros((len(idx), self.n))
        h[np.arange(len(idx)), idx] = 1.0
        if offset is not None:
            h[offset.row, offset.col] = -1.0
        if bias is not None:
            y[bias.rows] -= self.x.take(bias.cols)
            h[bias.rows, bias.cols] = 1.0
        if lever is None:
            return y, h
        arm, rows = lever
        rot, d_r, d_p, d_y = rpy_rows_and_derivatives(*self.x[ROLL:VX].tolist())
        t = tuple(arm.tolist())
        ra, ga = apply_rows(rot, t), apply_rows(d_r, t)
        gb, gc = apply_rows(d_p, t), apply_rows(d_y, t)
        for k in rows:
            c = int(idx[k])  # X, Y or Z
            y[k] -= ra[c]
            h[k, ROLL], h[k, PITCH], h[k, YAW] = ga[c], gb[c], gc[c]
        return y, h

    def correct(self, idx: np.ndarray, z: np.ndarray, rm: np.ndarray, threshold: float,
                angle_pos: tuple[int, ...] | None = None,
                lever: tuple[np.ndarray, np.ndarray] | None = None,
                nis: bool = False, bias: BiasObservation | None = None,
                offset: OffsetObservation | None = None,
                robust: tuple[str, float] | None = None) -> bool:
        """Fuse z (fields ``idx``) unless its squared Mahalanobis distance reaches
        threshold^2. Returns whether it was fused. ``nis``: keep that distance in
        ``last_nis`` (the normalized innovation squared), gated or not. ``bias``: the fix's
        receiver bias (its rows measure it too). ``offset``: its yaw is a source's, which
        measures yaw - d. ``robust``: (kernel, width), R inflated by robust_inflation()."""
        if rm is not self._rm_ok:
            ok = floored(rm)
            if ok is rm:
                self._rm_ok = rm
            rm = ok
        if bias is not None:
            self.observe_bias(bias)
        y, h = self.innovation(idx, z, angle_pos, lever, bias, offset)
        p = self.P
        if h is None:  # H selects fields: P H^T and H P are columns and rows of P
            pht = p.take(idx, 1)
            s = pht.take(idx, 0) + rm
        else:
            pht = p.dot(h.T)
            s = h.dot(pht) + rm
        s_inv = inverse(s)
        if not gated(y, s_inv, threshold, self, nis):
            return False
        if robust is not None:
            s, s_inv, rm = reweighted(robust, y, s, s_inv, rm)
        k = pht.dot(s_inv)
        self.x = corrected(self.x, k, y)
        # Joseph form (I - KH) P (I - KH)^T + K R K^T multiplied out (exact for any gain K,
        # no symmetry assumed): with A = I - KH, A P = P - K (H P) and
        # (A P) A^T + K R K^T = A P - (P H^T - K S) K^T   (S = H P H^T + R).
        # (Written into the fresh products: P itself may be held by a published state.)
        ap = k.dot(p.take(idx, 0) if h is None else h.dot(p))
        np.subtract(p, ap, out=ap)
        c = k.dot(s)
        np.subtract(pht, c, out=c)
        p = c.dot(k.T)
        np.subtract(ap, p, out=p)
        self._corrections += 1
        if self._corrections % FLUSH_EVERY == 0:
            p[np.abs(p) < NEGLIGIBLE] = 0.0
        self.P = p
        return True

    def restart_biases(self, tied: str, reported: np.ndarray) -> None:
        """The GNSS bias states afresh (GnssBiases.restart), if there are any."""
        if self.biases is not None:
            self.x, self.P = self.biases.restart(self.x, self.P, tied, reported)

    def observe_bias(self, bias: BiasObservation) -> None:
        """A fix is about to be fused: its receiver's bias states take its B (and start at
        its first fix)."""
        assert self.biases is not None  # (a part has a bias only where the filter has one)
        self.x, self.P = self.biases.observe(bias, self.x, self.P)

    def initialize(self, idx: np.ndarray, z: np.ndarray, rm: np.ndarray,
                   lever: tuple[np.ndarray, np.ndarray] | None = None,
                   bias: BiasObservation | None = None,
                   offset: OffsetObservation | None = None) -> None:
        """robot_localization's start: the measured entries of x and P take the measurement's
        values (its covariance as given, no floors); everything else keeps its initial value.
        A biased fix starts its receiver's bias at 0 (covariance B) and gives the position the
        fix's whole covariance (white share plus B), -B to the bias: the position's error is
        the fix's white noise minus its bias. A source's yaw through its offset d (a prior)
        gives the yaw z + d, with d's variance added and d's covariance to d."""
        if bias is not None:
            self.observe_bias(bias)
            rm = bias.whole(idx, rm)
        x = self.x.copy()
        x[idx] = z
        if lever is not None:  # the antenna was measured: base_link sits a lever arm away
            arm, rows = lever
            rot, *_ = rpy_rows_and_derivatives(*self.x[ROLL:VX].tolist())
            ra = apply_rows(rot, tuple(arm.tolist()))
            for k in rows:
                x[idx[k]] -= ra[int(idx[k])]
        p = self.P.copy()
        p[np.ix_(idx, idx)] = rm
        if offset is not None:
            a, c = int(idx[offset.row]), offset.col
            x[a] = wrap(x[a] + x[c])
            p[a, c] = p[c, a] = p[c, c]
            p[a, a] += p[c, c]
        self.x = x
        if bias is not None:
            axes = idx[bias.rows]
            GnssBiases.tie(p, axes, bias.cols, bias.stationary[np.ix_(axes, axes)])
        self.P = p
        self.initialized = True

    def summary(self) -> dict:
        """What the run summary should say about this filter beyond the node's counts."""
        return {}

    def reset_state(self, i: int, value: float, variance: float) -> None:
        """One state entry set from outside: its value, its variance, its correlations
        cleared (an initialization no measurement model gives, such as the heading from
        GNSS motion: ekf.heading)."""
        x = self.x.copy()
        x[i] = wrap(value) if i in ANGLES else value
        p = self.P.copy()
        p[i, :] = 0.0
        p[:, i] = 0.0
        p[i, i] = variance
        self.x, self.P = x, p
