"""GNSS receivers in the graph: the gate, a fix's factor, and each receiver's states.

Time-correlated GNSS error (graphloc.gnss_error): receiver j's bias G(j, i) lives at the
keyframes with its fixes (and, in a fixed-lag window, at a keyframe between them when none
came for half the window: carry), chained by Gauss-Markov steps. Its model is resolved at the
receiver's first fix (the class "auto" reads the fix status). A biased fix measures the
antenna P(j, i), tied to X(i) by the receiver's lever arm L(j, i) (one per fix, each held
to the configured arm: factors.L).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import gtsam
import numpy as np

from graphloc.config import Config, Sensor
from graphloc.counts import SensorFusion
from graphloc.diagnostics import NisStats
from graphloc.gnss_error import GnssErrorModel, error_model
from graphloc.graph import factors as F
from graphloc.graph.backends import Backend, chain_held, chains_to_carry
from graphloc.graph.conversions import pose_covariance_to_ros
from graphloc.graph.factors import G, L, P, X
from graphloc.graph.inputs import GnssFix
from graphloc.graph.records import Keyframe, Kind, NewFactor, Update


class GnssReceivers:
    def __init__(self, config: Config, backend: Callable[[], Backend],
                 sensor_counts: Mapping[str, SensorFusion]):
        self.cfg = config.graph
        self._backend = backend  # the solver's current one (recovery replaces it)
        self.sensor_counts = sensor_counts  # the smoother's, by sensor name
        self.receivers = {s.name: j for j, s in enumerate(
            s for s in config.sensors if s.kind == "gnss")}
        self.gnss_error: dict[int, GnssErrorModel | None] = {}
        self.bias_cov: dict[int, np.ndarray] = {}  # stationary bias covariance, per receiver
        self.last_bias: dict[int, Keyframe] = {}  # the newest keyframe holding each bias
        self.bias_history: dict[int, list[tuple[float, list[float], list[float]]]] = {
            j: [] for j in self.receivers.values()}
        self.arms: dict[int, np.ndarray] = {}  # receiver -> its lever arm, from its first fix
        self._gate_rejecting_since: dict[str, float] = {}  # sensor -> first rejected stamp
        self.innovations: dict[str, NisStats] = {}  # GNSS fixes' NIS, per sensor

    def receiver(self, sensor: Sensor, status: int) -> int:
        """Receiver ``sensor``'s index; its error model is resolved at its first fix."""
        j = self.receivers[sensor.name]
        if j not in self.gnss_error:
            self.gnss_error[j] = error_model(sensor.gnss_error, status, sensor.gnss_bias_fraction,
                                             sensor.gnss_bias_time_constant)
        return j

    def _split(self, j: int, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """A fix's covariance as (white, stationary bias) for receiver j; an axis the fix
        leaves free (BIG_VARIANCE: height in two_d_mode) stays free and bias-less."""
        model = self.gnss_error[j]
        if model is None:
            return cov, None
        white, bias = model.split(cov)
        free = np.diag(cov) >= F.BIG_VARIANCE
        for k in np.flatnonzero(free):
            white[k, :] = white[:, k] = bias[k, :] = bias[:, k] = 0.0
            white[k, k], bias[k, k] = F.BIG_VARIANCE, 1.0
        return white, bias

    # ------------------------------------------------------------------ the fix's factor

    def fix_factor(self, sensor: Sensor, j: int, kf: Keyframe, antenna: np.ndarray,
                   cov: np.ndarray, arm: np.ndarray, update: Update
                   ) -> tuple[Kind, gtsam.NonlinearFactor]:
        """A fix's factor on X(i) of keyframe ``kf``: plain, or with receiver j's bias
        G(j, i) (made here, with its Gauss-Markov step from the last one, when keyframe i
        has none yet)."""
        white, bias_cov = self._split(j, cov)
        if bias_cov is None:
            return Kind.GNSS, F.gnss_factor(X(kf.index), antenna, cov, arm, sensor.robust_kernel,
                                            sensor.robust_kernel_width)
        self.bias_cov[j] = bias_cov
        offset_key = self._bias_key(j, kf, update)
        antenna_key = self._antenna_key(j, kf, arm, update)
        return Kind.GNSS, F.biased_fix_factor(offset_key, antenna_key, antenna, white,
                                              sensor.robust_kernel, sensor.robust_kernel_width)

    def _antenna_key(self, j: int, kf: Keyframe, arm: np.ndarray, update: Update) -> int:
        """P(j, i), tied to X(i) by the lever arm L(j, i), held to the receiver's arm."""
        index = kf.index
        key = P(j, index)
        if j in kf.antenna:
            return key
        self.arms.setdefault(j, np.asarray(arm, dtype=float))
        kf.antenna.add(j)
        update.new_values.insert(L(j, index), point3=self.arms[j])
        update.new_timestamps[L(j, index)] = kf.t
        update.add(Kind.GNSS_ARM_PRIOR, self.arm_prior(j, index), index)
        update.new_values.insert(key, point3=kf.pose.transformFrom(self.arms[j]))
        update.new_timestamps[key] = kf.t
        update.add(Kind.GNSS_ANTENNA, F.antenna_factor(L(j, index), X(index), key), index)
        return key

    def arm_prior(self, j: int, index: int) -> gtsam.NonlinearFactor:
        return gtsam.PriorFactorPoint3(L(j, index), self.arms[j],
                                       gtsam.noiseModel.Isotropic.Sigma(3, 1e-4))

    def _bias_key(self, j: int, kf: Keyframe, update: Update) -> int:
        index = kf.index
        key = G(j, index)
        if j in kf.gnss_bias:
            return key
        model, cov = self.gnss_error[j], self.bias_cov[j]
        assert model is not None  # fix_factor comes here only for a receiver with a bias
        last = self._held_bias(j, kf.t)
        # Chained to the last bias while the solver holds it, else the stationary prior
        # stands in, as the chain over a long outage would nearly be.
        if last is not None:
            phi = model.phi(kf.t - last.t)
            value = phi * last.gnss_bias[j]
            update.add(Kind.GNSS_BIAS, F.gauss_markov_factor(
                G(j, last.index), key, phi, (1.0 - phi * phi) * cov + np.eye(3) * 1e-12), index)
        else:
            value = np.zeros(3)
            update.add(Kind.GNSS_BIAS_PRIOR, gtsam.PriorFactorPoint3(
                key, -value, F.gaussian(cov)), index)
        kf.gnss_bias[j] = value
        update.new_values.insert(key, point3=-value)
        update.new_timestamps[key] = kf.t
        return key

    def carry(self, kf: Keyframe, update: Update) -> None:
        """In a fixed-lag window, each receiver's bias chain goes on at keyframe ``kf`` when
        no fix has extended it for half the window (an outage, or a gate rejecting a
        multipath jump): a bias made there, a Gauss-Markov step from the last. Left to
        break, the chain would start again from the stationary prior, independent of the
        position that the earlier fixes, biased alike, put where it is: every break would
        count the bias as news (multipath, seed 2: NEES 7.4 against isam2's 2.3)."""
        for j in chains_to_carry(self._backend(), self.cfg,
                                 {j: last.t for j, last in self.last_bias.items()}, kf.t):
            self._bias_key(j, kf, update)

    def _held_bias(self, j: int, t: float) -> Keyframe | None:
        """The keyframe with receiver j's last bias, if the solver still holds it at ``t``
        (backends.chain_held)."""
        last = self.last_bias.get(j)
        if last is None or not chain_held(self._backend(), self.cfg, G(j, last.index),
                                          last.t, t):
            return None
        return last

    # ------------------------------------------------------------------ the gate

    def _predicted_bias(self, j: int, t: float, kf: Keyframe
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Receiver j's bias predicted to ``t``: (mean, covariance, its cross-covariance
        with the newest keyframe's position, both ENU), from the solver's joint marginal."""
        model, cov = self.gnss_error[j], self.bias_cov.get(j)
        if cov is None:
            return np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3))
        last = self._held_bias(j, kf.t)
        if last is None:
            return np.zeros(3), cov, np.zeros((3, 3))
        assert model is not None  # bias_cov[j] is set only for a receiver with a bias model
        phi = model.phi(t - last.t)
        joint = last.covariances.get(f"xg{j}")
        if joint is not None:
            # Read with the bias (read_back): carried to the newest keyframe through the
            # motion since, which says nothing of the bias. Positions t = t_l + R_l d, and
            # X_l perturbed by (w, v) (GTSAM's tangent) moves t by R_l (v - [d]x w).
            r = last.pose.rotation().matrix()
            d = r.T @ (np.asarray(kf.pose.translation()) - np.asarray(last.pose.translation()))
            c = joint[3:6, 6:9] - gtsam.Rot3.Hat(d) @ joint[0:3, 6:9]
        else:  # (batch: no covariances online) the solver's joint with the newest keyframe
            joint = self._backend().joint_covariance([X(kf.index), G(j, last.index)])
            if joint is None:
                return phi * last.gnss_bias[j], cov, np.zeros((3, 3))
            r, c = kf.pose.rotation().matrix(), joint[3:6, 6:9]
        p_b = joint[6:9, 6:9]  # GTSAM order: pose (rot, trans), bias
        # G = -b: cov(position, b) = -cov(position, G)
        return (phi * last.gnss_bias[j], phi * phi * p_b + (1.0 - phi * phi) * cov,
                -phi * (r @ c))

    def gate(self, fix: GnssFix, sensor: Sensor, j: int, kf: Keyframe,
             predict: Callable[[float], tuple[gtsam.Pose3, Keyframe]]) -> bool:
        """The EKF's Mahalanobis gate: the fix against the antenna position (plus the
        receiver's bias) predicted at its stamp, with the last keyframe's position
        covariance plus the bias's and the fix's. After rejecting everything for
        ``gnss_gate_reacquire`` s it lets fixes in again. Every fix's normalized
        innovation (NIS) joins the sensor's statistics, gated or not. ``predict(t)``: the
        pose at t and the newest keyframe then (advancing to t can make one)."""
        t, pos, arm, cov = fix.t, fix.position, fix.arm, fix.cov
        threshold = sensor.pose_rejection_threshold
        state = kf.state
        if state is None:
            return True
        pose_cov = state.pose_covariance
        if pose_cov is None and not math.isfinite(threshold):
            return True  # (no statistics without a running covariance and no gate)
        if pose_cov is None:
            # No running covariance (batch keeps none online): the newest keyframe's
            # marginal from the online solver, one call a fix it gates.
            try:
                c = self._backend().covariance(X(kf.index))
            except (RuntimeError, IndexError):
                c = None
            if c is None:
                if math.isfinite(threshold):
                    self.sensor_counts[sensor.name].note("not_gated_no_covariance")
                return True
            pose_cov = pose_covariance_to_ros(kf.pose, c)
        pred, kf = predict(t)
        white, _ = self._split(j, cov)
        bias, bias_cov, cross = self._predicted_bias(j, t, kf)
        innovation = pos - (pred.translation() + pred.rotation().matrix() @ arm + bias)
        s = pose_cov[:3, :3] + bias_cov + cross + cross.T + white
        nis = float(innovation @ np.linalg.solve(s, innovation))
        self.innovations.setdefault(sensor.name, NisStats(int(np.sum(
            np.diag(cov) < F.BIG_VARIANCE)))).add(nis)
        if not math.isfinite(threshold):
            return True
        passed = nis <= threshold**2
        since = self._gate_rejecting_since.get(sensor.name)
        if passed:
            self._gate_rejecting_since.pop(sensor.name, None)
        elif since is None:
            self._gate_rejecting_since[sensor.name] = t
        elif t - since >= self.cfg.gnss_gate_reacquire:
            self.sensor_counts[sensor.name].let_in_after_gate_rejected_all += 1
            self._gate_rejecting_since.pop(sensor.name, None)
            return True
        return passed

    # ------------------------------------------------------------------ read back, rebuild

    def read_back(self, kf: Keyframe, backend: Backend) -> np.ndarray | None:
        """The newest keyframe's biases from the solver, and once a period their marginal.
        Returns the keyframe pose's marginal where it came with a bias's joint (None: no
        joint read; the caller asks the solver for it)."""
        i = kf.index
        pose_cov = None
        for j in kf.gnss_bias:
            kf.gnss_bias[j] = -backend.point(G(j, i))
            joint = None
            if self.cfg.covariances and backend.has_marginals:
                # The bias with its keyframe's pose, for the next fix's gate: both sit at the
                # root of the tree now (0.2 ms; asked at the gate, the bias is deeper: 1.5 ms).
                joint = backend.joint_covariance([X(i), G(j, i)])
                kf.covariances[f"xg{j}"] = joint
                if joint is not None:
                    pose_cov = joint[:6, :6].copy()
            hist = self.bias_history[j]
            if not hist or kf.t - hist[-1][0] >= self.cfg.alignment_record_period:
                cov = None if not self.cfg.covariances else (
                    joint[6:9, 6:9] if joint is not None else backend.covariance(G(j, i)))
                kf.covariances[f"g{j}"] = cov
                sigma = [math.nan] * 3 if cov is None else np.sqrt(np.diag(cov)).tolist()
                hist.append((kf.t, kf.gnss_bias[j].tolist(), sigma))
            elif f"g{j}" not in kf.covariances and j in self.last_bias:
                # Between reads, the last one read: a rebuild's prior on this bias is then
                # near its marginal, not the loose stationary covariance.
                kf.covariances[f"g{j}"] = self.last_bias[j].covariances.get(f"g{j}")
        return pose_cov

    def accept(self, kf: Keyframe) -> None:
        for j in kf.gnss_bias:
            last = self.last_bias.get(j)
            if last is not None and last is not kf:
                last.covariances.pop(f"xg{j}", None)  # only the newest bias's gates a fix
            self.last_bias[j] = kf

    def bias_prior(self, kf: Keyframe, j: int, scale: float = 1.0) -> gtsam.NonlinearFactor:
        """A prior on G(j, i) from its last marginal, else the stationary covariance."""
        cg = kf.covariances.get(f"g{j}")
        if cg is None:
            cg = self.bias_cov[j]
        return gtsam.PriorFactorPoint3(G(j, kf.index), -kf.gnss_bias[j], F.gaussian(cg * scale))

    def rebuildable(self, f: NewFactor, values: gtsam.Values) -> NewFactor:
        """A new bias's step from a bias the rebuilt window lacks becomes its prior."""
        if f.kind is not Kind.GNSS_BIAS or values.exists(f.factor.keys()[0]):
            return f
        key = f.factor.keys()[1]
        bias = np.zeros(3)
        return NewFactor(Kind.GNSS_BIAS_PRIOR, gtsam.PriorFactorPoint3(
            key, bias, F.gaussian(self.bias_cov[receiver_of(key)])), f.keyframe)

    def summary(self) -> dict[str, Any]:
        """Each receiver's error model and its bias: the newest estimate and sigma (ENU m),
        and their history as estimated online."""
        out = {}
        for name, j in self.receivers.items():
            model = self.gnss_error.get(j)
            entry: dict[str, Any] = {"model": "white" if model is None else model.name}
            if model is not None:
                entry.update(bias_fraction=model.bias_fraction,
                             time_constant_s=model.time_constant)
                hist = self.bias_history[j]
                if hist:
                    entry.update(bias_m=hist[-1][1], sigma_m=hist[-1][2],
                                 history=[[t, *b, *sg] for t, b, sg in hist])
            out[name] = entry
        return out


def receiver_of(key: int) -> int:
    """The receiver of a GNSS bias key G(j, i)."""
    return F.GNSS_BIAS_CHARS.index(chr(gtsam.Symbol(key).chr()))
