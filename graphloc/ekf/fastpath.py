"""The EKF's fast paths, in one place: what departs from the plain reading of the maths
for speed, why, and what checks that it changes no number.

The filter runs once per message (tens of microseconds a message), so Python's
per-call overheads are most of its cost: a 3x3 numpy array, or a numpy.linalg wrapper
around a LAPACK call, costs more than the arithmetic in it. Every path here gives the same
bits as the plain one it replaces.

In this module:

- ``transition``: robot_localization's 15-state prediction and its Jacobian F written out
  on Python floats (the rotation, its derivatives and the Euler-rate matrix shared term by
  term), F refilled in place at the 42 entries that are not the identity's (``F_FLAT``,
  packed as bytes: numpy reads those faster than a list of floats). Checked against a
  plain implementation from the formulas (tests/ekf/reference.py) to 1e-12, and against
  finite differences (tests/ekf/test_fastpath.py, test_filter.py).
- ``inverse``: S^-1 in closed form up to 3x3, np.linalg.inv above (tests/ekf/test_fastpath.py).
  numpy's wrappers (argument checks, an errstate context) cost ~8 us a call on top of the
  LAPACK kernel they call; graphloc no longer calls numpy's private kernels directly, so an
  update of more than 3 fields pays that (the KITTI drive's IMU, 6 fields, every message).
  The RTS smoother's solves depend on the forward run only and go in batches (rts.py).
- ``Memo``: the bounded caches of what a sensor repeats: the sensor models' R per layout
  and covariance bytes (SensorModels._covariance), the stacked updates' fields and R.
- ``StackedParts``: the ungated parts of one message as one update (parts.stack), cached by
  the identities of the parts' R (tests/ekf/test_filter.py: a stack equals fusing in turn).
- ``DirectImu``: the commonest message, an IMU's ungated rates and accelerations, prepared
  as its stacked update directly (tests/ekf/test_filter.py: the same as parts() + stack,
  and a whole run the same with and without it).

Elsewhere, each where its maths is written (they make no sense apart from it):

- Filter.correct: H as a selection (P H^T and H P are columns and rows of P: ``take``), the
  Joseph form multiplied out, the floors of an R checked once per cached R (``_rm_ok``),
  covariances below NEGLIGIBLE flushed every FLUSH_EVERY corrections (subnormals).
- The node fuses a message's ungated parts as one update (node.py's docstring).
- ukf.moments: the weighted sums from the offsets to the central point.
- rts.RtsHistory: only F's 42 non-identity entries are kept (``compact``).
- node._trajectory: the published states copied in one pass per field.
"""

from __future__ import annotations

import math
import struct
from math import cos as _cos  # (module globals: a cheaper lookup in transition())
from math import sin as _sin
from math import tan as _tan
from typing import TYPE_CHECKING

import numpy as np

from graphloc.ekf.parts import Part, stack
from graphloc.ekf.state import (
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
    wrap,
)
from graphloc.frames import sensor_frame
from graphloc.measurements import Imu, Measurement

if TYPE_CHECKING:
    from graphloc.ekf.sensors import SensorModels

_PI = math.pi


# -- the prediction --------------------------------------------------------------------------
# Flat positions in F of the entries the prediction fills (the rest is the identity).
F_ENTRIES = (
    [(i, j) for i in range(3) for j in (ROLL, PITCH, YAW)]
    + [(i, VX + j) for i in range(3) for j in range(3)]
    + [(i, AX + j) for i in range(3) for j in range(3)]
    + [(ROLL, ROLL), (ROLL, PITCH), (ROLL, VROLL), (ROLL, VPITCH), (ROLL, VYAW),
       (PITCH, ROLL), (PITCH, VPITCH), (PITCH, VYAW),
       (YAW, ROLL), (YAW, PITCH), (YAW, VPITCH), (YAW, VYAW),
       (VX, AX), (VY, AY), (VZ, AZ)]
)
def f_flat(n: int) -> np.ndarray:
    """The flat positions of F_ENTRIES in an n x n F (n >= 15)."""
    return np.array([i * n + j for i, j in F_ENTRIES], dtype=np.intp)


F_FLAT = f_flat(N)
# The entries as packed doubles: numpy reads them ~0.2 us faster from those bytes than it
# converts a list of Python floats (the same bits either way).
_F_PACK = struct.Struct(f"{len(F_ENTRIES)}d").pack
EYE = np.eye(N)


def transition(x: np.ndarray, dt: float, out: np.ndarray | None = None,
               flat: np.ndarray = F_FLAT) -> tuple[np.ndarray, np.ndarray]:
    """The predicted state after dt (angles wrapped) and the Jacobian F of the prediction.

    ``out``: an F from an earlier call to fill in place (only its non-constant entries are
    written; the rest stays the identity). Without it F is a new array. ``flat``: the
    entries' flat positions in ``out`` (f_flat(n) for a wider state whose first 15 fields
    these are: the GNSS bias states')."""
    px, py, pz, r, p, y, vx, vy, vz, wr, wp, wy, ax, ay, az = x.tolist()
    # graphloc.frames.rpy_rows_and_derivatives and apply_rows written out: this runs once per
    # message. Products are formed left to right as there, so the numbers are the same to
    # the last bit.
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
    f = EYE.copy() if out is None else out
    f.put(flat, np.frombuffer(_F_PACK(*values)))
    return new, f

# -- the correction --------------------------------------------------------------------------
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
    return np.linalg.inv(s)  # (a singular S raises LinAlgError)


# -- caches ----------------------------------------------------------------------------------
class Memo(dict):
    """A dict that forgets everything once it holds more than ``limit`` entries: a sensor
    repeats a few covariances, but a stream need not (the reset bounds the memory)."""

    __slots__ = ("limit",)

    def __init__(self, limit: int):
        super().__init__()
        self.limit = limit

    def remember(self, key, value):  # noqa: ANN001, ANN201
        if len(self) > self.limit:
            self.clear()
        self[key] = value
        return value


class StackedParts:
    """Ungated, lever-free parts of one message as one update (parts.stack), its fields and
    R cached by the identities of the parts' R, which the sensor models cache per layout.
    An entry holds its R arrays: while it exists no other array can take their ids."""

    def __init__(self, limit: int = 1024):
        self._cache = Memo(limit)

    def __call__(self, parts: list[Part]) -> Part:
        if len(parts) == 1:
            return parts[0]
        key = tuple([id(p.R) for p in parts])
        hit = self._cache.get(key)
        if hit is None:
            stacked = stack(parts)
            self._cache.remember(key, ([p.R for p in parts], stacked))
            return stacked
        values: tuple[float, ...] = ()
        for p in parts:
            values += p.values
        return hit[1].again(parts[0].t, values)


# -- the direct IMU path ---------------------------------------------------------------------
class DirectImu:
    """The commonest message (the KITTI drive's 100 Hz IMU: rates and accelerations, no
    gate) as the one update the node would stack from its parts(), prepared directly:
    one cache lookup for the stacked fields and R and the two parts' plans (~3 us a
    message less than parts() and stacking). A miss builds the stack from the parts
    themselves; a hit computes z with the same helpers. None when it does not apply
    (another kind of message, a missing field, one stamped before the previous or with
    NaN/Inf values): use parts()."""

    def __init__(self, models: SensorModels, limit: int = 1024):
        self.models = models
        groups = models._groups
        # the IMUs whose rates and accelerations fuse, ungated, without an orientation
        self.sensors = {
            s.name for s in models.config.sensors
            if groups[s.name].angular and groups[s.name].accel
            and not groups[s.name].orientation
            and s.angular_velocity_rejection_threshold == math.inf
            and s.linear_acceleration_rejection_threshold == math.inf}
        # their stacks (the update without z) by frame and covariances, with the two parts'
        # plans (mount, layout, threshold)
        self._stacks: Memo = Memo(limit)

    def __call__(self, m: Measurement, x: np.ndarray) -> Part | None:
        if type(m) is not Imu or m.sensor not in self.sensors:
            return None
        w, wc = m.angular_velocity, m.angular_velocity_covariance
        acc, ac = m.linear_acceleration, m.linear_acceleration_covariance
        if w is None or wc is None or acc is None or ac is None:
            return None
        models = self.models
        s = models.sensors[m.sensor]
        t = m.t
        twist_key, accel_key = (s.name, "twist"), (s.name, "acceleration")  # as _imu's
        if models._older(twist_key, t) or models._older(accel_key, t):
            return None
        frame = sensor_frame(s, m.frame_id, models.base)
        key = (s.name, frame, wc.tobytes(), ac.tobytes())
        hit = self._stacks.get(key)
        ang = tuple(w.tolist())
        if hit is None:
            mask6 = models._groups[s.name].imu_angular
            parts: list[Part] = []
            models._twist(s, t, frame, (0.0, 0.0, 0.0), ang, wc, mask6, "angular_velocity", x,
                          parts)
            models._accel(s, t, frame, acc, ac, m.orientation, x, parts)
            stacked = stack(parts)
            self._stacks.remember(key, (stacked,
                                        models._twist_plan(s, "angular_velocity", frame, mask6),
                                        models._accel_plan(s, frame)))
        else:
            stacked, (twist_mount, twist_lay, _), (accel_mount, accel_lay, _) = hit
            z15 = models._twist_fields(twist_mount, (0.0, 0.0, 0.0), ang, x)
            z15[AX:] = models._accel_base(s, accel_mount, acc, m.orientation, x)
            stacked = stacked.again(t, models._measured(twist_lay, z15)
                                    + models._measured(accel_lay, z15))
        if not math.isfinite(sum(stacked.values)):
            return None
        models._last_stamp[twist_key] = models._last_stamp[accel_key] = t
        return stacked
