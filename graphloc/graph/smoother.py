"""The factor-graph smoother: one measurement at a time, to keyframes, factors and the solver.

States per keyframe i: X(i) the Pose3 of base_link in the world, and, when an IMU is
preintegrated, V(i) its world-frame velocity and B(i) the IMU bias.

The parts, each in its own module: inputs (a measurement as a typed observation in
base_link), startup (the first keyframe and its priors), keyframes (the held inputs, the
prediction, the keyframe policy and the motion factors), gnss (the gate, fix factors, the
receivers' bias, antenna and lever-arm states), alignments (heading sources' offsets to
ENU), commit (the backend, read-back and recovery), history (the window and the smoothed
states).

The core step is ``_keyframe``; the module docs of keyframes (when keyframes are made, the
IMU through an outage), startup, gnss and commit (recovery) say what each part does.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Callable
from typing import Any

import gtsam
import numpy as np

from graphloc.config import Config, ImuNoise, Sensor
from graphloc.counts import Reason, SensorFusion
from graphloc.frames import FrameTree
from graphloc.graph import factors as F
from graphloc.graph.alignments import Alignments
from graphloc.graph.backends import Backend, Batch, make_backend
from graphloc.graph.commit import Solver
from graphloc.graph.conversions import make_state, pose_covariance_to_ros
from graphloc.graph.factors import X
from graphloc.graph.gnss import GnssReceivers
from graphloc.graph.history import History, SmoothedHistory
from graphloc.graph.inputs import Inputs, PoseParts, fuses_any
from graphloc.graph.keyframes import KeyframePolicy, Motion
from graphloc.graph.records import Build, Keyframe, Kind, Update
from graphloc.graph.startup import Initializer
from graphloc.measurements import Ackermann, Gnss, Imu, Measurement, Odometry, Pose, Twist
from graphloc.timing import Latency
from graphloc.trajectory import State, Trajectory

_IMU_MOTION = ("vroll", "vpitch", "vyaw", "ax", "ay", "az")
_POSE_FIELDS = ("x", "y", "z", "roll", "pitch", "yaw")


class GraphSmoother:
    """GNSS, IMU, odometry, Ackermann, pose: one factor graph, four backends."""

    def __init__(self, config: Config, frames: FrameTree, backend: str = "isam2",
                 keep_history: bool = True):
        self.config = config
        self.cfg = config.graph
        self.frames = frames
        self.name = backend
        self.sensors: dict[str, Sensor] = {s.name: s for s in config.sensors}
        imus = [s for s in config.sensors if s.kind == "imu" and fuses_any(s, _IMU_MOTION)]
        imu_sensor = imus[0] if imus else None
        heading_sensor = next((s for s in config.sensors if s.kind in
                               ("imu", "pose", "odometry") and fuses_any(s, ("yaw",))), None)
        # The summary's "sensors"; a sensor's counts start at its first mention.
        self.sensor_counts: defaultdict[str, SensorFusion] = defaultdict(SensorFusion)
        self.factor_counts: Counter = Counter()
        self.imu_noise: ImuNoise | None = None  # what the preintegration uses, once known
        self._z0 = 0.0
        self._finished: Trajectory | None = None
        self.inputs = Inputs(config, frames)
        self.motion = Motion(config, self.sensors)
        self.policy = KeyframePolicy(config)
        self.history = History(config, keep_history)
        self.gnss = GnssReceivers(config, lambda: self.solver.backend, self.sensor_counts)
        self.alignments = Alignments(config, self.sensors, lambda: self.solver.backend)
        self.solver = Solver(config, make_backend(backend, self.cfg), self.history, self.gnss,
                             self.alignments, self._accept, self.motion.abandon)
        self.startup = Initializer(config, self.sensors, imu_sensor, heading_sensor,
                                   self.alignments.aligned, self.inputs, self.motion, self.gnss)

    @property
    def backend(self) -> Backend:
        return self.solver.backend

    @property
    def kf(self) -> Keyframe | None:
        """The newest keyframe."""
        return self.history.latest

    @property
    def _last_kf(self) -> Keyframe:
        """The newest keyframe, past start-up: every step but process()'s first check and
        start-up's buffering runs after the first keyframe was made."""
        kf = self.history.latest
        assert kf is not None
        return kf

    @property
    def latencies(self) -> list[float]:
        return self.solver.latencies

    # ------------------------------------------------------------------ public API

    def process(self, m: Measurement) -> State | None:
        counts = self.sensor_counts[m.sensor]
        counts.messages += 1
        sensor = self.sensors.get(m.sensor)
        if sensor is None:
            counts.skip(Reason.UNKNOWN_SENSOR)
            return None
        if self.kf is None:
            return self._startup(m, sensor)
        if m.t < self.kf.t and not self.takes_late(m):
            counts.skip(Reason.OLDER_THAN_KEYFRAME)
            return None
        if isinstance(m, Imu):
            return self._imu(m, sensor)
        if isinstance(m, Gnss):
            return self._gnss(m, sensor)
        if isinstance(m, (Odometry, Twist)):
            return self._twist_or_odometry(m, sensor)
        if isinstance(m, Ackermann):
            return self._ackermann(m, sensor)
        if isinstance(m, Pose):
            return self._pose(m, sensor)
        counts.skip(Reason.UNSUPPORTED_KIND)  # an Accel: the graph has no model for it
        return None

    def complete_late(self, sensors: frozenset[str] | set[str]) -> bool:
        """Live, with the stamp order not waiting for ``sensors``: if the preintegrated IMU
        is one of them, its samples that land after a later-stamped message was fused
        complete the IMU factors of the keyframes made before them (Motion.late_imu), where
        they would have been dropped. Call before the first measurement. True: it applies
        (an incremental backend, which can swap a factor: not batch)."""
        imu = self.startup.imu_sensor
        applies = imu is not None and imu.name in sensors and self.kf is None \
            and self.backend.swaps
        self.motion.late_imu = applies
        return applies

    def takes_late(self, m: Measurement) -> bool:
        """Would ``m``, stamped before a message already fused, still be fused exactly: an
        IMU sample (complete_late) inside an interval whose factor is not in yet?"""
        imu, kf = self.startup.imu_sensor, self.kf
        if not self.motion.late_imu or imu is None or m.sensor != imu.name \
                or not isinstance(m, Imu):
            return False
        if kf is None:
            return True  # held for start-up, in the IMU's own order (its noise is read there)
        return m.t > (self.motion.open[0].prev.t if self.motion.open else kf.t)

    def estimate(self) -> State | None:
        if self.kf is None:
            return None
        imu = self.motion.imu
        return self._predicted(imu.t if imu is not None and imu.t else self.kf.t)

    def finish(self) -> Trajectory:
        """Every keyframe's final estimate (fixed-lag: as each state left the window)."""
        if self._finished is not None:
            return self._finished
        if not self.history.keyframes:
            self._finished = Trajectory.empty()
            return self._finished
        if self.motion.pending:  # no later IMU sample came: what has landed is all there is
            update = Update(self._last_kf.t, None)
            self.motion.close_all(update)
            self.solver.commit(update)
        values = None
        if isinstance(self.backend, Batch):
            try:
                values = self.backend.optimize()
            except RuntimeError as exc:  # keep the online estimate rather than die
                self.solver.failed(f"batch optimize failed: {exc}")
                values = self.backend.estimate()
        else:
            try:
                values = self.backend.estimate()
            except RuntimeError as exc:
                self.solver.failed(f"final estimate failed: {exc}")
        self.alignments.record_smoothed(values, self.history.keyframes)
        self._finished = self.history.final(values, self.backend)
        return self._finished

    def stream_smoothed(self, sink: Callable[[State], None]) -> bool:
        """Fixed-lag: hand each smoothed state to ``sink`` as it leaves the window (and the
        window's at finish()), in keyframe order, instead of keeping them; finish() then
        returns an empty Trajectory. False, and nothing changes, for isam2 and batch, whose
        smoothed states all come at the end. Call before the first measurement."""
        if not self.backend.marginalizes or self.history.keyframes:
            return False
        self.history.smoothed = SmoothedHistory(sink)
        return True

    def trajectory(self) -> Trajectory:
        """The online history: each keyframe's estimate as it was returned."""
        return self.history.online()

    def summary(self) -> dict[str, Any]:
        """The shared shape (graphloc.counts), then the graph's own: keyframes, factors by
        kind, solver recoveries, GNSS biases, the IMU noise used, keyframe update latency."""
        innovations = self.gnss.innovations
        return {
            "estimator": self.name,
            "sensors": self._sensor_summaries(),
            "alignment": self.alignment_summary(),
            "warnings": [w for k, v in innovations.items() if (w := v.warning(k))],
            "keyframes": len(self.history.keyframes),
            "factors": dict(self.factor_counts),
            "recoveries": self.solver.recoveries,
            "recovery_log": list(self.solver.recovery_log),
            "gnss_bias": self.gnss_bias_summary(),
            "imu_noise": None if self.imu_noise is None else self.imu_noise.model_dump(),
            "keyframe_update": Latency.of(self.latencies).to_dict(),
        }

    def gnss_bias_summary(self) -> dict[str, Any]:
        return self.gnss.summary()

    def alignment_summary(self) -> dict[str, Any]:
        out = self.alignments.summary(self.sensors)
        track = self.startup.track
        if track is not None:
            out["start-up heading"] = {"from": "GNSS track", "yaw_deg": math.degrees(
                track.yaw), "sigma_deg": math.degrees(track.yaw_sigma),
                "fixes_used": track.inliers, "fixes_left_out": track.outliers}
        return out

    # ------------------------------------------------------------------ measurements

    def _sensor_summaries(self) -> dict[str, Any]:
        out = {name: c.to_dict() for name, c in self.sensor_counts.items()}
        for name, nis in self.gnss.innovations.items():
            out[name]["innovations"] = nis.to_dict()  # (its fixes were counted: process)
        return out

    def _startup(self, m: Measurement, sensor: Sensor) -> State | None:
        """Buffer until every variable of the first keyframe is determined, then make it."""
        self.sensor_counts[sensor.name].note("buffered_before_startup")
        if isinstance(m, Imu):
            o = self.inputs.orientation(m, sensor)
            if o is not None:
                self.motion.orientations[sensor.name] = o
            self.startup.hold_imu(m, sensor)
        elif isinstance(m, (Odometry, Twist)):
            self._hold_twist(m, sensor, startup=True)
        elif isinstance(m, Ackermann):
            self._hold_ackermann(m, sensor, startup=True)
        elif isinstance(m, Gnss):
            self.startup.hold_fix(self.inputs.gnss_fix(m, sensor), sensor)
        start = self.startup.start(m)
        if start is None:
            return None
        self.motion.imu = start.imu
        if start.imu is not None:
            start.imu.record = self.motion.late_imu  # (samples kept to replay: Motion)
        self.solver.with_imu = start.imu is not None
        self.imu_noise = start.imu_noise
        self._z0 = start.z0
        self.solver.commit(start.update)
        return self._last_kf.state

    def _imu(self, m: Imu, sensor: Sensor) -> State | None:
        o = self.inputs.orientation(m, sensor)
        if o is not None:
            self.motion.orientations[sensor.name] = o
        imu = self.motion.imu
        if sensor is self.startup.imu_sensor and m.linear_acceleration is not None \
                and m.angular_velocity is not None:
            assert imu is not None  # made at start-up for the IMU sensor
            if self.motion.late_imu and self.motion.take_late(
                    m.t, m.linear_acceleration, m.angular_velocity):
                self.sensor_counts[sensor.name].fuse("imu")  # (its interval was replayed)
                return self._predicted(max(m.t, self._last_kf.t))
            imu = self.motion.imu  # (restarted if an open interval closed)
            assert imu is not None
            if imu.returns(m.t) and m.t > self._last_kf.t:
                # Back after an outage: the first factor starts at this sample.
                self._keyframe(m.t, [])
            self._advance(m.t)
            imu.hold(m.t, m.linear_acceleration, m.angular_velocity)
            self.sensor_counts[sensor.name].fuse("imu")
        elif o is None:
            self.sensor_counts[sensor.name].skip(Reason.NOTHING_FUSED)
        # (a held orientation counts as fused once a keyframe takes it: Alignments)
        return self._keyframe_or_prediction(m.t)

    def _hold_twist(self, m: Odometry | Twist, sensor: Sensor, startup: bool = False) -> bool:
        """Body twist (masked fields) into base_link, held until the next sample."""
        obs = self.inputs.twist(m, sensor)
        if obs is None:
            return False
        integ = self.motion.twist(sensor.name)
        if startup:
            self.motion.start_twist(integ, obs)
        else:
            self._advance(obs.t)
            integ.hold(obs.t, obs.xi, obs.xi_cov)
        return True

    def _twist_or_odometry(self, m: Odometry | Twist, sensor: Sensor) -> State | None:
        used = self._hold_twist(m, sensor)
        extra = []
        if isinstance(m, Odometry) and fuses_any(sensor, _POSE_FIELDS):
            if sensor.differential:
                used = self._hold_differential(m.t, m.position, m.orientation,
                                               m.pose_covariance, sensor) or used
            else:
                extra = self._pose_builders(sensor, self.inputs.pose(
                    sensor, m.position, m.orientation, m.pose_covariance))
        counts = self.sensor_counts[sensor.name]
        if not used and not extra:
            counts.skip(Reason.NOTHING_FUSED)
            return None
        if used:
            counts.fuse("twist")
        if extra:
            counts.fuse("pose")
            return self._absolute(m.t, extra)
        return self._keyframe_or_prediction(m.t)

    def _hold_ackermann(self, m: Ackermann, sensor: Sensor, startup: bool = False) -> None:
        integ = self.motion.ackermann(sensor.name)
        s = self.inputs.ackermann(m, sensor)
        if startup:
            self.motion.start_ackermann(integ, s)
        else:
            self._advance(m.t)
            integ.hold(s.t, s.speed, s.steering, s.speed_variance, s.steering_variance)

    def _ackermann(self, m: Ackermann, sensor: Sensor) -> State | None:
        self._hold_ackermann(m, sensor)
        self.sensor_counts[sensor.name].fuse("ackermann")
        return self._keyframe_or_prediction(m.t)

    def _gnss(self, m: Gnss, sensor: Sensor) -> State | None:
        fix = self.inputs.gnss_fix(m, sensor)
        j = self.gnss.receiver(sensor, fix.status)
        if not self.gnss.gate(fix, sensor, j, self._last_kf, self._advanced_pose):
            self.sensor_counts[sensor.name].rejected_by_gate += 1
            return self._predicted(m.t)
        self.sensor_counts[sensor.name].fuse("gnss")

        def build(kf: Keyframe, shift: np.ndarray, update: Update):
            return self.gnss.fix_factor(sensor, j, kf, fix.position - shift, fix.cov, fix.arm,
                                        update)

        return self._absolute(m.t, [build], fix.arm)

    def _hold_differential(self, t: float, position, orientation, cov, sensor: Sensor
                           ) -> bool:
        """A differential pose's change since the previous one, held as a body twist (its
        own integrator: an odometry's twist may be fused beside it); else why not, counted."""
        obs = self.inputs.differential(sensor, t, position, orientation, cov)
        if isinstance(obs, Reason):
            self.sensor_counts[sensor.name].skip(obs)
            return False
        self._advance(t)
        self.motion.twist(f"{sensor.name} (differential)").hold(obs.t, obs.xi, obs.xi_cov)
        return True

    def _pose(self, m: Pose, sensor: Sensor) -> State | None:
        if sensor.differential:
            if not self._hold_differential(m.t, m.position, m.orientation, m.covariance,
                                           sensor):
                return None
            self.sensor_counts[sensor.name].fuse("differential pose")
            return self._keyframe_or_prediction(m.t)
        extra = self._pose_builders(sensor, self.inputs.pose(sensor, m.position,
                                                             m.orientation, m.covariance))
        if not extra:
            self.sensor_counts[sensor.name].skip(Reason.NOTHING_FUSED)
            return None
        self.sensor_counts[sensor.name].fuse("pose")
        return self._absolute(m.t, extra)

    def _pose_builders(self, sensor: Sensor, parts: PoseParts) -> list[Build]:
        """Partial pose priors: translation and rotation, as the sensor fuses them; through
        the source's alignment A(j) when it has one (alignments)."""
        j = self.alignments.aligned.get(sensor.name)
        if j is not None:
            return [self._aligned_pose_builder(j, parts)]
        out: list[Build] = []
        if parts.position is not None:
            p, pmask = parts.position, parts.position_mask
            # Its own block: before the split, the translation prior took the rotation's
            # when both were fused (two lambdas shared one late-bound ``c``).
            c = parts.position_cov
            assert c is not None  # PoseParts gives each fused part its covariance
            out.append(lambda kf, shift, _update: (Kind.POSE, F.translation_prior(
                X(kf.index), p - shift, c, pmask)))
        if parts.rotation is not None:
            r, c_r, rmask = parts.rotation, parts.rotation_cov, parts.rotation_mask
            assert c_r is not None  # as c
            # (imu.t is a float from start-up on: the ignore is for its None before that.)
            out.append(lambda kf, shift, _update: (Kind.ORIENTATION, F.rotation_prior(
                X(kf.index), r, c_r, rmask, self._predict(
                    self.motion.imu.t  # type: ignore[arg-type]
                    if self.motion.imu else self._last_kf.t)[0].rotation())))
        return out

    def _aligned_pose_builder(self, j: int, parts: PoseParts) -> Build:
        """The pose in the source's own frame, A(j)^-1 X: its fused parts, the rest free."""
        def build(kf: Keyframe, shift: np.ndarray, update: Update):
            # Unfused: the estimate's rotation (A's yaw then starts at 0), the origin.
            rot = parts.rotation if parts.rotation is not None else kf.pose.rotation()
            pos = parts.position if parts.position is not None else np.zeros(3)
            self.alignments.start(j, kf, update, gtsam.Pose3(rot, pos))
            self.alignments.hold(j, kf, update)
            # ``shift`` is the world's motion since kf: into the source's frame.
            pos = pos - np.asarray(kf.alignment[j].rotation().unrotate(shift))
            zero = np.zeros((3, 3))
            return Kind.ALIGNED_POSE, self.alignments.factor(
                j, kf, update, gtsam.Pose3(rot, pos),
                parts.rotation_cov if parts.rotation_cov is not None else zero,
                parts.rotation_mask if parts.rotation is not None else (False,) * 3,
                parts.position_cov, parts.position_mask if parts.position is not None
                else (False,) * 3)
        return build

    # ------------------------------------------------------------------ keyframes

    def _keyframe_or_prediction(self, t: float) -> State:
        if self.policy.due(t, self._last_kf):
            return self._keyframe(t, [])
        return self._predicted(t)

    def _absolute(self, t: float, builders: list[Build], arm: np.ndarray | None = None
                  ) -> State | None:
        """An absolute measurement: a keyframe at its stamp, or attached to the last one.
        ``arm``: the lever arm of the point it measures (a GNSS antenna), if any."""
        self._advance(t)
        if self.policy.at_absolute(t, self._last_kf):
            return self._keyframe(t, builders)
        # Attach to the last keyframe, moved back by the motion since it (position only).
        kf = self._last_kf
        pred = self._predict(t)[0]
        shift = pred.translation() - kf.pose.translation()
        if arm is not None:
            shift = shift + pred.rotation().matrix() @ arm - kf.pose.rotation().matrix() @ arm
        update = Update(t, None)
        self.motion.flush(update)  # (late IMU samples' completed factors)
        for build in builders:
            update.add(*build(kf, shift, update), kf.index)
        self.solver.commit(update)
        return self._predicted(t)

    def _advance(self, t: float) -> None:
        """Integrate every held input up to ``t``."""
        imu = self.motion.imu
        if imu is not None:
            silent = imu.falls_silent(t)
            if self.policy.where_silent(silent, self._last_kf):
                # The IMU fell silent: its measured samples end at this keyframe.
                assert silent is not None  # (where_silent is False without one)
                self._keyframe(silent, [])
        self.motion.integrate_to(t)

    def _advanced_pose(self, t: float) -> tuple[gtsam.Pose3, Keyframe]:
        """Advanced to ``t``: the predicted pose, and the keyframe it is predicted from."""
        self._advance(t)
        return self._predict(t)[0], self._last_kf

    def _predict(self, t: float) -> tuple[gtsam.Pose3, np.ndarray]:
        """The pose and world velocity at the time integrated to, from the last keyframe."""
        return self.motion.predict(self._last_kf)

    def _predicted(self, t: float) -> State:
        """IMU-rate (or odometry-rate) prediction; covariance: the last keyframe's."""
        pose, vel = self._predict(t)
        kf = self._last_kf
        return make_state(t, pose, vel, self.motion.omega(), kf.state.pose_covariance
                          if kf.state is not None else None)

    def _keyframe(self, t: float, builders: list[Build]) -> State:
        """The core step: a new keyframe at ``t``, predicted from the last one, with the
        factors of the motion since, the orientations held, and the measurement's."""
        self._advance(t)
        prev = self._last_kf
        pose, vel = self._predict(t)
        kf = Keyframe(prev.index + 1, t, pose, vel, prev.bias, self.motion.omega())
        update = Update(t, kf)
        kf.insert_into(update.new_values, update.new_timestamps, self.solver.with_imu)
        self.motion.flush(update)  # (late IMU samples' completed factors)
        self.motion.add_factors(prev, kf, update)
        self.alignments.carry(kf, update)
        self.gnss.carry(kf, update)
        self.alignments.add_orientations(kf, update, self.motion.orientations,
                                         self.sensor_counts)
        if self.config.two_d_mode:
            update.add(Kind.PLANAR, F.planar_prior(
                X(kf.index), pose, self._z0, self.cfg.planar_z_sigma,
                self.cfg.planar_roll_pitch_sigma), kf.index)
        for build in builders:
            update.add(*build(kf, np.zeros(3), update), kf.index)
        self.solver.commit(update)
        # The keyframe read back is the newest now, and _accept() gave it its state.
        self.motion.reset(self._last_kf.bias)
        state = self._last_kf.state
        assert state is not None
        return state

    def _accept(self, update: Update, kf: Keyframe) -> None:
        """The solver read ``kf`` back: its update's factors are counted and kept with their
        keyframes (for rebuilds), and ``kf`` is the newest keyframe."""
        for f in update.new_factors:
            self.factor_counts[f.kind.value] += 1
            if f.keyframe is not None:
                owner = kf if f.keyframe == kf.index else self.history.keyframes[f.keyframe]
                assert owner is not None  # the update's own keyframe: never a retired slot
                owner.factors.append(f)
        for f in update.retire:  # provisional IMU factors, replaced among new_factors
            self.factor_counts[f.kind.value] -= 1
            owner = self.history.keyframes[f.keyframe] if f.keyframe is not None else None
            if owner is not None:  # rebuilds take the complete one
                owner.factors = [g for g in owner.factors if g is not f]
        self.gnss.accept(kf)
        self.alignments.accept(kf)
        if update.keyframe is not None:
            self.history.add(kf)
        self.history.latest = kf
        self.motion.start_from(kf)
        cov = kf.covariances.get("x")
        kf.state = make_state(kf.t, kf.pose, kf.velocity, kf.omega,
                              None if cov is None else pose_covariance_to_ros(kf.pose, cov),
                              kf.covariances.get("v"))
