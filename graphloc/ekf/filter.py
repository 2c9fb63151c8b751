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

Hot loops use Python floats for the scalar trigonometry and a handful of small numpy ops:
the filter runs hundreds of times faster than real time on one core.
"""

from __future__ import annotations

import math
import struct
import warnings
from math import cos as _cos  # (module globals: a cheaper lookup in transition())
from math import sin as _sin
from math import tan as _tan

import numpy as np

# A singular S makes the raw kernel warn before inverse() hands it to np.linalg.inv, which
# raises LinAlgError: the warning says nothing the exception does not.
warnings.filterwarnings("ignore", "invalid value encountered in inv", RuntimeWarning,
                        module=__name__)

try:  # numpy's own inverse kernel, without np.linalg.inv's ~8 us of argument checks
    from numpy.linalg._umath_linalg import inv as _lapack_inv
except ImportError:  # pragma: no cover - another numpy layout: the public function
    _lapack_inv = None

N = 15
X, Y, Z, ROLL, PITCH, YAW, VX, VY, VZ, VROLL, VPITCH, VYAW, AX, AY, AZ = range(N)
ANGLES = (ROLL, PITCH, YAW)
_PI = math.pi
_TAU = 2.0 * math.pi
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


def wrap(a: float) -> float:
    """An angle in [-pi, pi] (robot_localization's clampRotation)."""
    if -_PI <= a <= _PI:
        return a
    return (a + _PI) % _TAU - _PI


def rotation_and_derivatives(
    roll: float, pitch: float, yaw: float
) -> tuple[list[list[float]], list[list[float]], list[list[float]], list[list[float]]]:
    """R = Rz Ry Rx and its derivatives with respect to roll, pitch and yaw (row lists)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    r = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    d_roll = [
        [0.0, cy * sp * cr + sy * sr, -cy * sp * sr + sy * cr],
        [0.0, sy * sp * cr - cy * sr, -sy * sp * sr - cy * cr],
        [0.0, cp * cr, -cp * sr],
    ]
    d_pitch = [
        [-cy * sp, cy * cp * sr, cy * cp * cr],
        [-sy * sp, sy * cp * sr, sy * cp * cr],
        [-cp, -sp * sr, -sp * cr],
    ]
    d_yaw = [
        [-sy * cp, -sy * sp * sr - cy * cr, -sy * sp * cr + cy * sr],
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [0.0, 0.0, 0.0],
    ]
    return r, d_roll, d_pitch, d_yaw


def _mv(m: list[list[float]], v: tuple[float, float, float]) -> list[float]:
    return [m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
            m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
            m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2]]


# Flat positions in F of the entries the prediction fills (the rest is the identity).
_F_ENTRIES = (
    [(i, j) for i in range(3) for j in (ROLL, PITCH, YAW)]
    + [(i, VX + j) for i in range(3) for j in range(3)]
    + [(i, AX + j) for i in range(3) for j in range(3)]
    + [(ROLL, ROLL), (ROLL, PITCH), (ROLL, VROLL), (ROLL, VPITCH), (ROLL, VYAW),
       (PITCH, ROLL), (PITCH, VPITCH), (PITCH, VYAW),
       (YAW, ROLL), (YAW, PITCH), (YAW, VPITCH), (YAW, VYAW),
       (VX, AX), (VY, AY), (VZ, AZ)]
)
_F_FLAT = np.array([i * N + j for i, j in _F_ENTRIES], dtype=np.intp)
# The entries as packed doubles: numpy reads them ~0.2 us faster from those bytes than it
# converts a list of Python floats (the same bits either way).
_F_PACK = struct.Struct(f"{len(_F_ENTRIES)}d").pack
_EYE = np.eye(N)


def inverse(s: np.ndarray) -> np.ndarray:
    """S^-1; closed form up to 3x3 (numpy's inv costs more than the maths at this size)."""
    m = s.shape[0]
    if m == 1:
        return 1.0 / s
    if m == 2:
        (a, b), (c, d) = s.tolist()
        det = a * d - b * c
        if det != 0.0:
            return np.array([[d, -b], [-c, a]]) / det
    if m == 3:
        (a, b, c), (d, e, f), (g, h, i) = s.tolist()
        ca, cb, cc = e * i - f * h, f * g - d * i, d * h - e * g
        det = a * ca + b * cb + c * cc
        if det != 0.0:
            return np.array([[ca, c * h - b * i, b * f - c * e],
                             [cb, a * i - c * g, c * d - a * f],
                             [cc, b * g - a * h, a * e - b * d]]) / det
    if _lapack_inv is not None:
        # the kernel np.linalg.inv calls (same bits); S is float64, as P and R are, so no
        # signature= is needed to pick the double one (~0.2 us)
        out = _lapack_inv(s)
        if out.item(0) == out.item(0):  # a singular S comes back as NaN: let numpy raise
            return out
    return np.linalg.inv(s)


def transition(x: np.ndarray, dt: float, out: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """The predicted state after dt (angles wrapped) and the Jacobian F of the prediction.

    ``out``: an F from an earlier call to fill in place (only its non-constant entries are
    written; the rest stays the identity). Without it F is a new array."""
    px, py, pz, r, p, y, vx, vy, vz, wr, wp, wy, ax, ay, az = x.tolist()
    # rotation_and_derivatives and _mv written out: this runs once per message. Products
    # are formed left to right as there, so the numbers are the same to the last bit.
    cr, sr = _cos(r), _sin(r)
    cp, sp = _cos(p), _sin(p)
    cy, sy = _cos(y), _sin(y)
    cysp, sysp, cycp, sycp = cy * sp, sy * sp, cy * cp, sy * cp
    r00, r01, r02 = cycp, cysp * sr - sy * cr, cysp * cr + sy * sr
    r10, r11, r12 = sycp, sysp * sr + cy * cr, sysp * cr - cy * sr
    r20, r21, r22 = -sp, cp * sr, cp * cr
    h = 0.5 * dt * dt
    d0, d1, d2 = vx * dt + ax * h, vy * dt + ay * h, vz * dt + az * h  # body displacement
    m0 = r00 * d0 + r01 * d1 + r02 * d2  # R d
    m1 = r10 * d0 + r11 * d1 + r12 * d2
    tp = _tan(p)
    cpi = 1.0 / cp
    srtp, crtp = sr * tp, cr * tp
    srwp_crwy = sr * wp + cr * wy
    crwp_srwy = cr * wp - sr * wy
    r1 = r + dt * (wr + srtp * wp + crtp * wy)
    p1 = p + dt * crwp_srwy
    y1 = y + dt * (sr * cpi * wp + cr * cpi * wy)
    new = np.array([
        px + m0, py + m1, pz + (r20 * d0 + r21 * d1 + r22 * d2),
        r1 if -_PI <= r1 <= _PI else wrap(r1),
        p1 if -_PI <= p1 <= _PI else wrap(p1),
        y1 if -_PI <= y1 <= _PI else wrap(y1),
        vx + ax * dt, vy + ay * dt, vz + az * dt,
        wr, wp, wy, ax, ay, az,
    ])
    # d(R d)/d(roll, pitch, yaw): dR/droll = R [e_x]x (columns R2, -R1), dR/dyaw = [e_z]x R
    values = [
        r02 * d1 + -r01 * d2, -cysp * d0 + cycp * sr * d1 + cycp * cr * d2, -m1,
        r12 * d1 + -r11 * d2, -sysp * d0 + sycp * sr * d1 + sycp * cr * d2, m0,
        r22 * d1 + -r21 * d2, -cp * d0 + -sp * sr * d1 + -sp * cr * d2, 0.0,
        r00 * dt, r01 * dt, r02 * dt, r10 * dt, r11 * dt, r12 * dt,
        r20 * dt, r21 * dt, r22 * dt,
        r00 * h, r01 * h, r02 * h, r10 * h, r11 * h, r12 * h,
        r20 * h, r21 * h, r22 * h,
        # roll' = roll + dt (wr + sr tp wp + cr tp wy)
        1.0 + dt * (crtp * wp - srtp * wy), dt * srwp_crwy * cpi * cpi,
        dt, dt * sr * tp, dt * cr * tp,
        # pitch' = pitch + dt (cr wp - sr wy)
        dt * (-sr * wp - cr * wy), dt * cr, -dt * sr,
        # yaw' = yaw + dt (sr wp + cr wy) / cp
        dt * crwp_srwy * cpi, dt * srwp_crwy * tp * cpi,
        dt * sr * cpi, dt * cr * cpi,
        dt, dt, dt,
    ]
    f = _EYE.copy() if out is None else out
    f.put(_F_FLAT, np.frombuffer(_F_PACK(*values)))
    return new, f


def _rotate(c: np.ndarray, s: np.ndarray, v0, v1, v2) -> tuple:  # noqa: ANN001
    """R(roll, pitch, yaw) v for many angle triples at once: c, s the cosines and sines
    (rows roll, pitch, yaw), v0..v2 the components (arrays or scalars). R = Rz Ry Rx, applied
    as its three plane rotations (fewer array operations than its nine entries)."""
    cr, cp, cy = c
    sr, sp, sy = s
    a1, a2 = cr * v1 - sr * v2, sr * v1 + cr * v2  # Rx
    b0, b2 = cp * v0 + sp * a2, cp * a2 - sp * v0  # Ry
    return cy * b0 - sy * a1, sy * b0 + cy * a1, b2  # Rz


def rotated(xs: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(roll, pitch, yaw) v for every row of ``xs`` (states) and one 3-vector v: the
    rotation of rotation_and_derivatives(), vectorized over the rows."""
    ang = xs[:, ROLL:VX].T
    return np.array(_rotate(np.cos(ang), np.sin(ang), v[0], v[1], v[2])).T


def transition_points(xs: np.ndarray, dt: float) -> np.ndarray:
    """transition()'s prediction of many states at once: ``xs`` holds one state per row (the
    UKF's 31 sigma points, each through the model at its own angles, as ukf.cpp's
    projectSigmaPoint). The same model, term for term, vectorized over the rows; the angles
    are not wrapped (the UKF wraps their differences). tests/ekf/test_ukf.py checks it
    against transition() row by row."""
    f = xs.T.copy()  # one row per field: each a contiguous run over the points
    c, s = np.cos(f[ROLL:VX]), np.sin(f[ROLL:VX])
    d = f[VX:VZ + 1] * dt + f[AX:] * (0.5 * dt * dt)  # body displacement v dt + a dt^2 / 2
    m0, m1, m2 = _rotate(c, s, d[0], d[1], d[2])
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
    f[VX:VZ + 1] += f[AX:] * dt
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


class Filter:
    """State, covariance and time of the filter; predict and correct as the equations read."""

    def __init__(self, process_noise: np.ndarray, initial_covariance: np.ndarray,
                 initial_state: np.ndarray | None = None, dynamic_process_noise: bool = False):
        self.Q = np.array(process_noise, dtype=float)
        self.x = np.zeros(N) if initial_state is None else np.array(initial_state, dtype=float)
        self.P = np.array(initial_covariance, dtype=float)
        self.time = math.nan  # robot_localization's lastMeasurementTime
        self.initialized = False
        self.dynamic_process_noise = dynamic_process_noise
        self._F = _EYE.copy()  # the Jacobian, refilled in place by every prediction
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

    def predict(self, dt: float) -> tuple[np.ndarray, float]:
        """Advance by dt; returns F (valid until the next prediction, which refills it) and
        the pose-block noise scale (for a smoother)."""
        self.x, f = transition(self.x, dt, self._F)
        if self.dynamic_process_noise:
            q, scale = self.process_noise()
        else:
            q, scale = self.Q, 1.0
        p = f.dot(self.P).dot(self._Ft)
        p += dt * q  # in place: p is new (the P it replaces may be held by a published state)
        self.P = p
        return f, scale

    def innovation(self, idx: np.ndarray, z: np.ndarray, angle_pos: tuple[int, ...] | None,
                   lever: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray | None]:
        """y = z - h(x) (angle components wrapped), and the dense H when h is not a selection.

        ``lever`` = (lever arm in base_link, rows of z that carry it): those rows measure a
        point at p + R(rpy) lever (a GNSS antenna), not base_link itself.
        """
        y = z - self.x.take(idx)
        if angle_pos is not None:
            for k in angle_pos:
                v = y.item(k)
                if not -_PI <= v <= _PI:
                    y[k] = wrap(v)
        if lever is None:
            return y, None
        arm, rows = lever
        rot, d_r, d_p, d_y = rotation_and_derivatives(*self.x[ROLL:VX].tolist())
        t = tuple(arm.tolist())
        ra, ga, gb, gc = _mv(rot, t), _mv(d_r, t), _mv(d_p, t), _mv(d_y, t)
        h = np.zeros((len(idx), N))
        h[np.arange(len(idx)), idx] = 1.0
        for k in rows:
            c = int(idx[k])  # X, Y or Z
            y[k] -= ra[c]
            h[k, ROLL], h[k, PITCH], h[k, YAW] = ga[c], gb[c], gc[c]
        return y, h

    def correct(self, idx: np.ndarray, z: np.ndarray, rm: np.ndarray, threshold: float,
                angle_pos: tuple[int, ...] | None = None,
                lever: tuple[np.ndarray, np.ndarray] | None = None,
                nis: bool = False) -> bool:
        """Fuse z (fields ``idx``) unless its squared Mahalanobis distance reaches
        threshold^2. Returns whether it was fused. ``nis``: keep that distance in
        ``last_nis`` (the normalized innovation squared), gated or not."""
        if rm is not self._rm_ok:
            ok = floored(rm)
            if ok is rm:
                self._rm_ok = rm
            rm = ok
        y, h = self.innovation(idx, z, angle_pos, lever)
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

    def initialize(self, idx: np.ndarray, z: np.ndarray, rm: np.ndarray,
                   lever: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """robot_localization's start: the measured entries of x and P take the measurement's
        values (its covariance as given, no floors); everything else keeps its initial value."""
        x = self.x.copy()
        x[idx] = z
        if lever is not None:  # the antenna was measured: base_link sits a lever arm away
            arm, rows = lever
            rot, *_ = rotation_and_derivatives(*self.x[ROLL:VX].tolist())
            ra = _mv(rot, tuple(arm.tolist()))
            for k in rows:
                x[idx[k]] -= ra[int(idx[k])]
        self.x = x
        p = self.P.copy()
        p[np.ix_(idx, idx)] = rm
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
