"""Between keyframes: the held inputs, the prediction from the last keyframe, the policy
that makes keyframes, and the factors that chain a new keyframe to the last.

Inputs are held from their stamp to the next sample (zero-order hold), so the motion
between keyframes can be cut at any time (graph.preintegration).

Keyframes. A keyframe is made when a measurement arrives ``keyframe_period`` or more after
the last one, and at every GNSS fix (absolute pose likewise) unless the last keyframe is
closer than ``min_keyframe_gap``: then the fix is attached to that keyframe, moved back by
the motion preintegrated since it (a sub-centimetre-uncertain shift over < 0.05 s), because
a 0.01 s keyframe gap makes a near-degenerate IMU factor (notes).

IMU. Samples are moved into base_link by the preintegrator (lever arm with the angular
acceleration term, which GTSAM's body_P_sensor leaves out). A sample is measured for
``imu_max_hold_samples`` periods. An IMU that falls silent for longer (a dropout) gets a
keyframe where it fell silent; its last sample is then held through the outage with the
loose ``imu_outage_*_sigma`` noise densities (the vehicle goes on as it went, as far as the
other sensors agree), and its first sample after the outage starts a keyframe.
``nonholonomic_sigma``: a factor between consecutive measured keyframes that keeps base_link
on the chord of its path, not across it (a car does not slide sideways or jump;
factors.nonholonomic_factor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import gtsam
import numpy as np

from graphloc import kinematics
from graphloc.config import Config, Sensor
from graphloc.graph import factors as F
from graphloc.graph.factors import B, V, X
from graphloc.graph.inputs import AckermannSample, BodyTwist, Orientation
from graphloc.graph.preintegration import AckermannIntegrator, ImuPreintegrator, TwistIntegrator
from graphloc.graph.records import Keyframe, Kind, NewFactor, Update


class KeyframePolicy:
    """When a measurement makes a keyframe: ``keyframe_period`` after the last one; an
    absolute one (GNSS, pose) at its stamp unless the last keyframe is closer than
    ``min_keyframe_gap`` (a 0.01 s keyframe gap makes a near-degenerate IMU factor)."""

    def __init__(self, config: Config):
        self.cfg = config.graph

    def due(self, t: float, last: Keyframe) -> bool:
        return t - last.t >= self.cfg.keyframe_period

    def at_absolute(self, t: float, last: Keyframe) -> bool:
        return self.cfg.gnss_keyframes and t - last.t >= self.cfg.min_keyframe_gap

    def where_silent(self, silent: float | None, last: Keyframe) -> bool:
        """The IMU fell silent at ``silent``: its measured samples end at a keyframe there."""
        return silent is not None and silent - last.t >= self.cfg.min_keyframe_gap


@dataclass
class OpenInterval:
    """From ``prev`` to ``kf``, made before the IMU samples stamped up to ``kf`` had all
    landed (Motion.late_imu): its IMU factors are provisional, the last sample held to kf.
    ``imu`` holds the interval's samples as they came, ``late`` those that landed after."""

    prev: Keyframe
    kf: Keyframe
    imu: ImuPreintegrator
    provisional: list[NewFactor]
    late: list[tuple[float, np.ndarray, np.ndarray]] = field(default_factory=list)


class Motion:
    """The inputs held since the last keyframe (IMU, twists, Ackermann, orientations),
    what they predict, and the factors they make at the next keyframe.

    Late IMU samples (``late_imu``: a live node that fuses the other sensors without waiting
    for the IMU, whose samples land tens of milliseconds after their stamps). A keyframe made
    by another sensor, stamped after the newest IMU sample, gets a provisional IMU factor,
    the last sample held to its stamp, and stays ``open`` until a sample stamped after it
    lands. The interval is then replayed with every sample in stamp order, the interval
    after it restarted from the sample it should have started holding, and the complete
    factor replaces the provisional one in the next update (``flush``): the graph stamp
    order would have given, without waiting for it. (Deferring the factor instead leaves
    the keyframe's rotation to the other sensors until then: husky_bag1's odometry fuses no
    rate, and its online estimate strayed metres.) A sample that lands after its interval
    was closed, or after a rebuild (``abandon``), is too late.
    """

    def __init__(self, config: Config, sensors: dict[str, Sensor]):
        self.config = config
        self.cfg = config.graph
        self.sensors = sensors
        self.imu: ImuPreintegrator | None = None  # made at start-up, when its rate is known
        self.twists: dict[str, TwistIntegrator] = {}
        self.ackermanns: dict[str, AckermannIntegrator] = {}
        self.orientations: dict[str, Orientation] = {}  # the newest, per sensor
        self.late_imu = False
        self.open: list[OpenInterval] = []  # oldest first
        self._closed: list[tuple[OpenInterval, ImuPreintegrator]] = []  # to flush
        # Every IMU-rate prediction until the next keyframe starts from the last one's
        # navigation state and gyro bias: made once, when it is accepted.
        self._nav: gtsam.NavState | None = None
        self._gyro_bias: np.ndarray | None = None
        walk = self.cfg.odometry_random_walk
        if walk == "process_noise":
            walk = tuple(np.diag(config.ekf.Q)[:3])
        # Per second of odometry, GTSAM order (rotation, translation): see GraphConfig.
        self._odometry_walk = np.diag([0.0, 0.0, 0.0, *walk])

    # ------------------------------------------------------------------ holding

    def twist(self, name: str) -> TwistIntegrator:
        return self.twists.setdefault(name, TwistIntegrator())

    def ackermann(self, name: str) -> AckermannIntegrator:
        return self.ackermanns.setdefault(name, AckermannIntegrator(self.config.vehicle.wheelbase))

    @staticmethod
    def start_twist(integ: TwistIntegrator, obs: BodyTwist) -> None:
        """Before start-up: only the newest sample counts (no interval yet)."""
        integ.t, integ.xi, integ.xi_cov = obs.t, obs.xi, obs.xi_cov

    @staticmethod
    def start_ackermann(integ: AckermannIntegrator, s: AckermannSample) -> None:
        integ.t, integ.sample = s.t, (s.speed, s.steering, s.speed_variance,
                                      s.steering_variance)

    def integrate_to(self, t: float) -> None:
        """Integrate every held input up to ``t`` (the IMU's silence is the caller's)."""
        if self.imu is not None:
            self.imu.integrate_to(t)
        for integ in self.twists.values():
            integ.integrate_to(t)
        for ack in self.ackermanns.values():
            ack.integrate_to(t)

    def start_from(self, kf: Keyframe) -> None:
        """``kf`` is the newest keyframe: predictions start from it."""
        self._nav = gtsam.NavState(kf.pose, kf.velocity)
        self._gyro_bias = kf.bias.gyroscope()

    def reset(self, bias: gtsam.imuBias.ConstantBias) -> None:
        """A keyframe was made: every interval starts anew."""
        if self.imu is not None:
            self.imu.reset(bias)
        for integ in self.twists.values():
            integ.reset()
        for ack in self.ackermanns.values():
            ack.reset()

    def reversing(self) -> bool:
        """Does the held odometry say the vehicle backs up (its track points behind it)?"""
        for integ in self.twists.values():
            if integ.xi is not None:
                return bool(integ.xi[3] < 0.0)
        for ack in self.ackermanns.values():
            if ack.sample is not None:
                return bool(ack.sample[0] < 0.0)
        return False

    # ------------------------------------------------------------------ prediction

    def predict(self, kf: Keyframe) -> tuple[gtsam.Pose3, np.ndarray]:
        """The pose and world velocity at the time integrated to, from keyframe ``kf``."""
        if self.imu is not None and self.imu.dt > 0:
            assert self._nav is not None  # start_from() ran at the first keyframe
            nav = self.imu.current.predict(self._nav, kf.bias)
            return nav.pose(), np.asarray(nav.velocity())
        inc, dur = self._odometry_increment()
        if inc is None or dur <= 0:
            return kf.pose, kf.velocity
        pose = kf.pose.compose(inc)
        return pose, kf.pose.rotation().matrix() @ (np.asarray(inc.translation()) / dur)

    def _odometry_increment(self) -> tuple[gtsam.Pose3 | None, float]:
        for integ in self.twists.values():
            if integ.duration > 0:
                return integ.increment, integ.duration
        for ack in self.ackermanns.values():
            if ack.duration > 0:
                pose, _ = ack.increment(0.0, 0.0)
                return pose, ack.duration
        return None, 0.0

    def omega(self) -> np.ndarray:
        if self.imu is not None and self.imu.gyro is not None:
            return self.imu.gyro - self._gyro_bias  # base_link already
        for integ in self.twists.values():
            if integ.xi is not None:
                return integ.xi[:3]
        for ack in self.ackermanns.values():
            if ack.sample is not None:
                return np.array([0, 0, kinematics.yaw_rate(ack.sample[0], ack.sample[1],
                                                self.config.vehicle.wheelbase)])
        return np.zeros(3)

    # ------------------------------------------------------------------ factors

    def add_factors(self, prev: Keyframe, kf: Keyframe, update: Update) -> None:
        """The factors from ``prev`` to the new keyframe ``kf``: IMU, odometry, Ackermann,
        or, with none of them, a loose link."""
        i, t = kf.index, kf.t
        motion = False
        imu = self.imu
        if imu is not None and imu.dt > 0:
            motion = True
            if imu.held and self.pending:
                # The IMU fell silent: what has landed of the open intervals is all there is.
                self.close_all(update)
                imu = self.imu
                assert imu is not None  # (close_through restarts it, never removes it)
            first = len(update.new_factors)
            self._imu_factors(prev, kf, imu, update)
            assert imu.t_sample is not None  # dt > 0: a sample was held
            if self.late_imu and not imu.held and imu.t_sample < t:
                # Samples stamped up to kf may still land: these factors are provisional.
                # (Not through a silence: an IMU later than its hold is taken as silent.)
                self.open.append(OpenInterval(prev, kf, imu, update.new_factors[first:]))
                update.watch.extend(update.new_factors[first:])
                self.imu = imu.split()
        for integ in self.twists.values():
            if integ.duration > 0:
                cov = integ.cov + self._odometry_walk * integ.duration + np.eye(6) * 1e-9
                update.add(Kind.ODOMETRY, F.between_factor(
                    X(prev.index), X(i), integ.increment, cov), i)
                motion = True
        for sensor_name, ack in self.ackermanns.items():
            if ack.duration > 0:
                s = self.sensors[sensor_name]
                inc, cov = ack.increment(s.lateral_stddev**2,
                                         self.cfg.ackermann_out_of_plane_sigma)
                cov = cov + self._odometry_walk * ack.duration
                update.add(Kind.ACKERMANN, F.between_factor(X(prev.index), X(i), inc, cov), i)
                motion = True
        if not motion:
            # Nothing moved us since the last keyframe: a loose "stay" link keeps the graph
            # connected (never an unconstrained variable in the solver).
            sig = np.array([0.5] * 3 + [5.0] * 3) * max(t - prev.t, 0.01)
            update.add(Kind.LINK, gtsam.BetweenFactorPose3(
                X(prev.index), X(i), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(sig)), i)

    def _imu_factors(self, prev: Keyframe, kf: Keyframe, imu: ImuPreintegrator,
                     update: Update) -> None:
        """The IMU factor from ``prev`` to ``kf`` (and the nonholonomic one)."""
        i = kf.index
        pim = imu.current  # measured, or the last sample held through an outage
        update.add(Kind.IMU if pim is imu.pim else Kind.IMU_OUTAGE,
                   gtsam.CombinedImuFactor(X(prev.index), V(prev.index), X(i), V(i),
                                           B(prev.index), B(i), pim), i)
        if self.cfg.nonholonomic_sigma is not None and pim is imu.pim:
            # The gyro's rotation over the interval, bias-corrected at its start. Not
            # through an outage: the chord lies at half the rotation only while the turn
            # rate holds, and a held interval is as long as the silence (no keyframe
            # inside without messages) and its rotation a guess.
            moved = prev.pose.transformTo(kf.pose.translation())
            update.add(Kind.NONHOLONOMIC, F.nonholonomic_factor(
                X(prev.index), X(i), pim.deltaRij(), float(moved[0]), kf.t - prev.t,
                self.cfg.nonholonomic_sigma, self.cfg.nonholonomic_vertical_sigma), i)

    # ------------------------------------------------------------------ late IMU samples

    def take_late(self, t: float, acc: np.ndarray, gyro: np.ndarray) -> bool:
        """An IMU sample into the open interval it falls in, or into the current one
        already covered past it (another sensor's message integrated the held sample
        beyond it: replayed with it). False: it is in order (every open interval that ends
        before it is closed)."""
        self.close_through(t)
        for interval in self.open:
            if interval.prev.t < t <= interval.kf.t:
                interval.late.append((t, acc, gyro))
                return True
        imu = self.imu
        if imu is not None and imu.t is not None and t < imu.t:
            self.imu = imu.replayed([(t, acc, gyro)], imu.t)
            return True
        return False

    def close_through(self, t: float) -> None:
        """Every open interval that ends before ``t`` is complete: replayed in stamp order,
        its factor kept for the next update, the interval after it restarted from the
        sample it ends holding."""
        while self.open and self.open[0].kf.t < t:
            interval = self.open.pop(0)
            done = interval.imu.replayed(interval.late, interval.kf.t)
            self._closed.append((interval, done))
            held = done.held_sample()
            if self.open:
                nxt = self.open[0]
                nxt.imu = nxt.imu.replayed([], nxt.kf.t, held)
            else:
                assert self.imu is not None and self.imu.t is not None  # split() made it
                self.imu = self.imu.replayed([], self.imu.t, held)

    @property
    def pending(self) -> bool:
        """Open intervals, or closed ones whose factors are not in yet."""
        return bool(self.open or self._closed)

    def flush(self, update: Update) -> None:
        """The closed intervals' complete IMU factors into ``update``, their provisional
        ones retired (not one for one: the replay may find the interval measured where the
        provisional one was held, with a nonholonomic factor beside it)."""
        for interval, done in self._closed:
            first = len(update.new_factors)
            self._imu_factors(interval.prev, interval.kf, done, update)
            update.replacements.extend(update.new_factors[first:])
            update.retire.extend(interval.provisional)
        self._closed = []

    def close_all(self, update: Update) -> None:
        """No later IMU sample is coming (the IMU fell silent, or the run ends): every open
        interval as what has landed of it, and every closed one's factors into ``update``."""
        self.close_through(math.inf)
        self.flush(update)

    def abandon(self) -> None:
        """The solver was rebuilt (its factor indices are new): the provisional factors stay
        as they are, and the samples still to land for them are too late."""
        self.open, self._closed = [], []
