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

import gtsam
import numpy as np

from graphloc import kinematics
from graphloc.config import Config, Sensor
from graphloc.graph import factors as F
from graphloc.graph.factors import B, V, X
from graphloc.graph.inputs import AckermannSample, BodyTwist, Orientation
from graphloc.graph.preintegration import AckermannIntegrator, ImuPreintegrator, TwistIntegrator
from graphloc.graph.records import Keyframe, Kind, Update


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


class Motion:
    """The inputs held since the last keyframe (IMU, twists, Ackermann, orientations),
    what they predict, and the factors they make at the next keyframe."""

    def __init__(self, config: Config, sensors: dict[str, Sensor]):
        self.config = config
        self.cfg = config.graph
        self.sensors = sensors
        self.imu: ImuPreintegrator | None = None  # made at start-up, when its rate is known
        self.twists: dict[str, TwistIntegrator] = {}
        self.ackermanns: dict[str, AckermannIntegrator] = {}
        self.orientations: dict[str, Orientation] = {}  # the newest, per sensor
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
        i, t, pose = kf.index, kf.t, kf.pose
        motion = False
        if self.imu is not None and self.imu.dt > 0:
            pim = self.imu.current  # measured, or the last sample held through an outage
            update.add(Kind.IMU if pim is self.imu.pim else Kind.IMU_OUTAGE,
                       gtsam.CombinedImuFactor(X(prev.index), V(prev.index), X(i), V(i),
                                               B(prev.index), B(i), pim), i)
            motion = True
            if self.cfg.nonholonomic_sigma is not None and pim is self.imu.pim:
                # The gyro's rotation over the interval, bias-corrected at its start. Not
                # through an outage: the chord lies at half the rotation only while the turn
                # rate holds, and a held interval is as long as the silence (no keyframe
                # inside without messages) and its rotation a guess.
                moved = prev.pose.transformTo(pose.translation())
                update.add(Kind.NONHOLONOMIC, F.nonholonomic_factor(
                    X(prev.index), X(i), pim.deltaRij(), float(moved[0]), t - prev.t,
                    self.cfg.nonholonomic_sigma, self.cfg.nonholonomic_vertical_sigma), i)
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
