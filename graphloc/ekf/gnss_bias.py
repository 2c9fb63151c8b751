"""The filters' GNSS biases: the graph's Gauss-Markov chain (graph/gnss.py) as augmented
states of the EKF and the UKF.

Each receiver whose errors are not white (graphloc.gnss_error: ``gnss_error`` other than
``white``, and a bias share other than 0) gets three states b (ENU, m) after the 15, and
a fix measures p + R(rpy) arm + b with the white share of its covariance. Between two
stamps dt apart

    b <- phi b,   P_bb <- phi^2 P_bb + (1 - phi^2) B,   phi = exp(-dt / tau)

(F has phi on the bias diagonal; the cross-covariances follow F P F^T.) B, the stationary
bias covariance, is the model's share of the newest fix's reported covariance, as in the
graph. A run of small steps composes into one step over their sum (the phis multiply, the
noise accumulates to (1 - phi_total^2) B), so predicting at the IMU's rate is the same
process as stepping from fix to fix.

A receiver's model is resolved at its first fix (``auto`` reads the fix status). Until then
its states sit at 0 with unit variance, uncorrelated and unchanging; the first fix starts
them at B (and when it initializes the filter, its position at the fix's whole covariance,
-B to the bias: that position's error is the fix's white noise minus its bias). When the
heading becomes known (heading.py: the filter's yaw and position start
again from the GNSS track) the horizontal biases start again too (``restart``): fixes fused
against a made-up heading pour the start-up's error into them, where it would stay for a time
constant (the KITTI drive: 6.8 m from its fixes over the first 20 s, against 1.5 m).
robot_localization has no such states: ``gnss_error: white`` is its filter, and with no
GNSS receiver (its own bag tests) the state stays its 15.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graphloc.config import Config, Sensor
from graphloc.ekf.state import N
from graphloc.gnss_error import GnssErrorModel, error_model


@dataclass(slots=True)
class BiasObservation:
    """What a fix's part says of its receiver's bias: the rows of z that carry it, the state
    columns those rows see (the receiver's, by axis), and the stationary B of this fix."""

    receiver: str
    rows: np.ndarray
    cols: np.ndarray
    stationary: np.ndarray  # B, 3x3 ENU

    def whole(self, idx: np.ndarray, r: np.ndarray) -> np.ndarray:
        """The fix's R (over fields ``idx``) with the bias share added back: its reported
        covariance (what a first fix initializes the position with)."""
        r = r.copy()
        axes = idx[self.rows]
        r[np.ix_(self.rows, self.rows)] += self.stationary[np.ix_(axes, axes)]
        return r


@dataclass
class Receiver:
    sensor: Sensor
    cols: np.ndarray  # its three state columns (east, north, up)
    model: GnssErrorModel | None = None  # resolved at its first fix
    stationary: np.ndarray | None = None  # B of the newest fix
    # (t, bias, sigma) at most every record_period, for the summary
    history: list[tuple[float, list[float], list[float]]] = field(default_factory=list)

    def resolved(self, status: int) -> GnssErrorModel | None:
        """The receiver's model (resolved now if this is its first fix)."""
        if self.model is None:
            s = self.sensor
            self.model = error_model(s.gnss_error, status, s.gnss_bias_fraction,
                                     s.gnss_bias_time_constant)
        return self.model


class GnssBiases:
    """The receivers with bias states and their columns (after the 15)."""

    def __init__(self, config: Config):
        self.receivers: dict[str, Receiver] = {}
        col = N
        for s in config.sensors:
            if s.kind == "gnss" and s.gnss_error != "white" and s.gnss_bias_fraction != 0.0:
                self.receivers[s.name] = Receiver(s, np.arange(col, col + 3))
                col += 3
        self.extra = col - N
        self.record_period = config.graph.alignment_record_period
        # the commonest case, one receiver, without the general loop (every prediction)
        self._one = next(iter(self.receivers.values())) if len(self.receivers) == 1 else None
        self._still = (np.ones(self.extra), np.zeros((self.extra, self.extra)))

    def split(self, s: Sensor, status: int, r: np.ndarray, rows: np.ndarray,
              idx: np.ndarray, reported: np.ndarray) -> tuple[np.ndarray, BiasObservation | None]:
        """A fix's R over its fields ``idx`` and its bias observation: R with only the white
        share left on ``rows`` (the position fields it measures), and the bias those rows
        see; R itself and None for a receiver without a bias."""
        receiver = self.receivers.get(s.name)
        if receiver is None or not len(rows):
            return r, None
        model = receiver.resolved(status)
        if model is None:
            return r, None
        white = r.copy()
        block = np.ix_(rows, rows)
        white[block] = (1.0 - model.bias_fraction) * r[block]
        axes = idx[rows]  # X, Y, Z are 0, 1, 2: the bias's axes
        return white, BiasObservation(s.name, rows, receiver.cols[axes],
                                      model.bias_fraction * np.asarray(reported, dtype=float))

    def step(self, dt: float) -> tuple[np.ndarray | float, np.ndarray]:
        """(phi per bias state, or one for all, and the bias block's noise) over dt."""
        one = self._one
        if one is not None:
            if one.model is None or one.stationary is None:
                return self._still
            ph = math.exp(-dt / one.model.time_constant) if dt > 0.0 else 1.0
            return ph, (1.0 - ph * ph) * one.stationary
        phi = np.ones(self.extra)
        noise = np.zeros((self.extra, self.extra))
        for rc in self.receivers.values():
            if rc.model is None or rc.stationary is None:
                continue
            ph = math.exp(-max(dt, 0.0) / rc.model.time_constant)
            k = rc.cols - N
            phi[k] = ph
            noise[np.ix_(k, k)] = (1.0 - ph * ph) * rc.stationary
        return phi, noise

    def observe(self, obs: BiasObservation, x: np.ndarray, p: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
        """Before a fix is fused: its B becomes the receiver's; at the receiver's first fix
        its states start at 0 with covariance B, uncorrelated. Returns (x, P), new arrays
        when they changed."""
        rc = self.receivers[obs.receiver]
        first = rc.stationary is None
        rc.stationary = obs.stationary
        return self._start(rc, x, p) if first else (x, p)

    def restart(self, x: np.ndarray, p: np.ndarray, tied: str, reported: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
        """Every started receiver's horizontal (east, north) bias afresh: the horizontal
        position has just been set from a fix of receiver ``tied`` (heading.py, once the
        heading is known; its covariance ``reported``), and what the biases took in from
        fixes against a made-up heading must not stay. The vertical bias keeps what it has
        (no heading made it up). A fix carries its receiver's bias, so that position's
        error is the white share minus the bias: the tied receiver's bias starts with
        covariance -B to the position (``tie``), the others' uncorrelated."""
        for name, rc in self.receivers.items():
            if rc.stationary is None:
                continue
            x, p = self._start(rc, x, p, slice(0, 2))
            if name == tied:
                p[:2, :2] = reported[:2, :2]
                self.tie(p, np.arange(2), rc.cols[:2], rc.stationary[:2, :2])
        return x, p

    @staticmethod
    def tie(p: np.ndarray, fields: np.ndarray, cols: np.ndarray, b: np.ndarray) -> None:
        """In place: the position ``fields`` set from a fix whose bias states are ``cols``
        (their covariance b): cov(position, bias) = -b."""
        p[np.ix_(fields, cols)] = -b
        p[np.ix_(cols, fields)] = -b.T

    @staticmethod
    def _start(rc: Receiver, x: np.ndarray, p: np.ndarray, axes: slice = slice(0, 3)
               ) -> tuple[np.ndarray, np.ndarray]:
        """Receiver rc's bias on ``axes`` at 0 with covariance B, uncorrelated."""
        assert rc.stationary is not None
        c = rc.cols[axes]
        x = x.copy()
        x[c] = 0.0
        p = p.copy()
        p[c, :] = 0.0
        p[:, c] = 0.0
        p[np.ix_(c, c)] = rc.stationary[axes, axes]
        return x, p

    def record(self, t: float, x: np.ndarray, p: np.ndarray) -> None:
        """Each started receiver's bias and sigma, at most once per record_period."""
        for rc in self.receivers.values():
            if rc.stationary is None:
                continue
            if rc.history and t - rc.history[-1][0] < self.record_period:
                continue
            c = rc.cols
            rc.history.append((t, x[c].tolist(), np.sqrt(np.maximum(
                p[c, c], 0.0)).tolist()))

    def summary(self) -> dict[str, Any]:
        """As the graph's (graph/gnss.py): each receiver's model and its bias estimate."""
        out: dict[str, Any] = {}
        for name, rc in self.receivers.items():
            model = rc.model
            entry: dict[str, Any] = {"model": "white" if model is None else model.name}
            if model is not None:
                entry.update(bias_fraction=model.bias_fraction,
                             time_constant_s=model.time_constant)
                if rc.history:
                    entry.update(bias_m=rc.history[-1][1], sigma_m=rc.history[-1][2],
                                 history=[[t, *b, *sg] for t, b, sg in rc.history])
            out[name] = entry
        return out
