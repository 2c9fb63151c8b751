"""The factor-graph smoother: keyframes, start-up, factors, and recovery from solver failures.

States per keyframe i: X(i) the Pose3 of base_link in the world, and, when an IMU is
preintegrated, V(i) its world-frame velocity and B(i) the IMU bias.

Keyframes. Inputs are held from their stamp to the next sample (zero-order hold), so the
motion between keyframes can be cut at any time. A keyframe is made when a measurement
arrives ``keyframe_period`` or more after the last one, and at every GNSS fix (absolute
pose likewise) unless the last keyframe is closer than ``min_keyframe_gap``: then the fix
is attached to that keyframe, moved back by the motion preintegrated since it (a
sub-centimetre-uncertain shift over < 0.05 s), because a 0.01 s keyframe gap makes a
near-degenerate IMU factor (notes).

Start-up. Nothing reaches the solver until every variable of the first keyframe is
determined: the first IMU sample (gravity gives roll and pitch), a GNSS fix when GNSS is
configured, and the heading: the IMU's orientation when it is fused, else two GNSS fixes
``heading_baseline`` apart (the direction of travel, driving forwards). Until then
measurements are buffered; the first keyframe is made at the fix (or measurement) that
completes them, with priors from what was buffered.

IMU. Samples are moved into base_link by the preintegrator (lever arm with the angular
acceleration term, which GTSAM's body_P_sensor leaves out). A sample is measured for
``imu_max_hold_samples`` periods. An IMU that falls silent for longer (a dropout) gets a
keyframe where it fell silent; its last sample is then held through the outage with the
loose ``imu_outage_*_sigma`` noise densities (the vehicle goes on as it went, as far as the
other sensors agree), and its first sample after the outage starts a keyframe.
``nonholonomic_sigma``: a factor between consecutive measured keyframes that keeps base_link
on the chord of its path, not across it (a car does not slide sideways or jump;
factors.nonholonomic_factor).

Recovery. GTSAM raises RuntimeError ("Indeterminate linear system") and the solver is
useless afterwards. The smoother keeps its own copy of the last ``lag`` seconds of
keyframes (factors and last good estimates and marginals), builds a new solver from them
with priors on the oldest one, and retries the update; if that fails again it drops the new
keyframe's measurement factors, then keeps only a prior from the prediction. A run never
dies of it; ``summary()["recoveries"]`` counts them.
"""

from __future__ import annotations

import math
import statistics
import time
from array import array
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np

from graphloc import kinematics
from graphloc.alignment import track_heading, wrap
from graphloc.config import Config, Sensor
from graphloc.diagnostics import NisStats
from graphloc.frames import FrameTree, Transform, quat_to_matrix
from graphloc.gnss_error import GnssErrorModel, error_model
from graphloc.graph import factors as F
from graphloc.graph.backends import Backend, Batch, make_backend
from graphloc.graph.conversions import make_state, pose_covariance_to_ros
from graphloc.graph.factors import A, B, G, L, P, V, X
from graphloc.graph.preintegration import (
    AckermannIntegrator,
    ImuPreintegrator,
    TwistIntegrator,
    cross,
    imu_params,
    imu_scatter,
    noise_from_messages,
    outage_params,
    roll_pitch_from_gravity,
)
from graphloc.measurements import Accel, Ackermann, Gnss, Imu, Measurement, Odometry, Pose, Twist
from graphloc.trajectory import State, Trajectory

_MOTION = {"imu", "imu_outage", "odometry", "ackermann", "link"}  # factors that chain keyframes
# The factors that define a GNSS receiver's states (bias, antenna, lever arm), not a fix.
_GNSS_STATES = {"gnss bias", "gnss bias prior", "gnss antenna", "gnss arm prior"}


@dataclass
class Keyframe:
    index: int
    t: float
    pose: gtsam.Pose3
    velocity: np.ndarray  # world frame (zeros without IMU)
    bias: gtsam.imuBias.ConstantBias
    omega: np.ndarray  # body angular velocity at the keyframe
    # source index -> world-from-source alignment at this keyframe (graphloc.alignment)
    alignment: dict[int, gtsam.Pose3] = field(default_factory=dict)
    # receiver index -> its GNSS bias (ENU m; the solver's G(j, i) holds minus it), and the
    # receivers with an antenna P(j, i) here, at keyframes with that receiver's fixes
    gnss_bias: dict[int, np.ndarray] = field(default_factory=dict)
    antenna: set[int] = field(default_factory=set)
    covariances: dict[str, np.ndarray] = field(default_factory=dict)  # GTSAM order, per key kind
    factors: list[tuple[str, gtsam.NonlinearFactor]] = field(default_factory=list)
    state: State | None = None  # the online estimate, as returned


@dataclass
class _Batch:
    """One update: the new keyframe (or None) and factors for existing keyframes."""

    t: float
    keyframe: Keyframe | None
    factors: list[tuple[str, gtsam.NonlinearFactor, int]]  # (kind, factor, keyframe index)
    values: gtsam.Values
    stamps: dict[int, float]


class GraphSmoother:
    """GNSS, IMU, odometry, Ackermann, pose: one factor graph, four backends."""

    def __init__(self, config: Config, frames: FrameTree, backend: str = "isam2",
                 keep_history: bool = True):
        self.config = config
        # The online estimate of every keyframe, for trajectory(); a long run can do without.
        self.keep_history = keep_history
        self.cfg = config.graph
        self.frames = frames
        self.name = backend
        self.backend: Backend = make_backend(backend, self.cfg)
        self.base = config.frames.base_link_frame
        self.sensors: dict[str, Sensor] = {s.name: s for s in config.sensors}
        imus = [s for s in config.sensors if s.kind == "imu" and _fuses_any(s, _IMU_MOTION)]
        self.imu_sensor: Sensor | None = imus[0] if imus else None
        self.gnss_configured = any(s.kind == "gnss" for s in config.sensors)
        self._gate_rejecting_since: dict[str, float] = {}  # sensor -> first rejected stamp
        self.innovations: dict[str, NisStats] = {}  # GNSS fixes' NIS, per sensor
        self.position_configured = self.gnss_configured or any(
            s.kind in ("pose", "odometry") and _fuses_any(s, ("x", "y")) for s in config.sensors)
        self.heading_sensor = next((s for s in config.sensors if s.kind in
                                    ("imu", "pose", "odometry") and _fuses_any(s, ("yaw",))),
                                   None)
        # Where a GNSS receiver makes the world ENU, every IMU whose yaw is fused is aligned
        # to it by an estimated world-from-reference pose A(j, i) per keyframe, a random
        # walk in yaw: its reference is not ENU (a magnetometer's, its own start-up's).
        # Created at the source's first factor, from the estimate then, so an unknown
        # offset needs no guess. (Pose and odometry sources: not yet, their frames are
        # taken as the world's.)
        self.aligned: dict[str, int] = {}
        if self.gnss_configured:
            for s in config.sensors:
                if s.kind == "imu" and _fuses_any(s, ("yaw",)):
                    self.aligned[s.name] = len(self.aligned)
        self._aligned_sensors = {j: self.sensors[n] for n, j in self.aligned.items()}
        self.alignment_history: dict[int, list[tuple[float, float, float]]] = {
            j: [] for j in self._aligned_sensors}
        self.alignment_smoothed: dict[int, list[tuple[float, float]]] = {}
        self.track = None  # the GNSS track heading the start-up used (alignment.Track)
        # Time-correlated GNSS error (graphloc.gnss_error): receiver j's bias G(j, i) lives
        # at the keyframes with its fixes, chained by Gauss-Markov steps. Its model is
        # resolved at the receiver's first fix (the class "auto" reads the fix status).
        self.receivers = {s.name: j for j, s in enumerate(
            s for s in config.sensors if s.kind == "gnss")}
        self.gnss_error: dict[int, GnssErrorModel | None] = {}
        self._bias_cov: dict[int, np.ndarray] = {}  # stationary bias covariance, per receiver
        self._last_bias: dict[int, Keyframe] = {}  # the newest keyframe holding each bias
        self.bias_history: dict[int, list[tuple[float, list[float], list[float]]]] = {
            j: [] for j in self.receivers.values()}
        self._startup_receiver: tuple[Sensor, int] | None = None
        self._arms: dict[int, np.ndarray] = {}  # receiver -> its lever arm L(j), once made
        self._transforms: dict[str, Transform] = {}
        # Integrators between keyframes.
        self.imu: ImuPreintegrator | None = None
        self.imu_noise = None  # the ImuNoise the preintegration uses, once known
        self.twists: dict[str, TwistIntegrator] = {}
        self.ackermanns: dict[str, AckermannIntegrator] = {}
        self._orientation: dict[str, tuple[float, gtsam.Rot3, np.ndarray, tuple]] = {}
        # Start-up buffer.
        self._gravity: deque[tuple[float, np.ndarray]] = deque()
        # The last IMU samples (base_link rates, accelerations): their scatter.
        self._samples: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=300)
        self._imu_dts: list[float] = []
        self._fixes: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._last_imu: Imu | None = None
        # Keyframes.
        self.kf: Keyframe | None = None
        # Every IMU-rate prediction until the next keyframe starts from the last one's
        # navigation state and gyro bias: made once, when it is accepted.
        self._kf_nav: gtsam.NavState | None = None
        self._kf_gyro_bias: np.ndarray | None = None
        self.keyframes: list[Keyframe | None] = []  # None: retired, its estimate smoothed
        self.window: deque[Keyframe] = deque()
        self._smoothed = SmoothedHistory()  # fixed-lag: each state as it left the window
        self._leaving_covariances: dict[int, np.ndarray] = {}  # fixed-lag, computed ahead
        self._z0 = 0.0
        self._fault = 0
        # Counts.
        self.counts: dict[str, Counter] = {}
        self.factor_counts: Counter = Counter()
        self.skipped_fixes = 0
        self.recoveries = 0
        self.recovery_log: list[str] = []
        self.latencies: list[float] = []
        self._finished: Trajectory | None = None

    # ------------------------------------------------------------------ public API

    def process(self, m: Measurement) -> State | None:
        sensor = self.sensors.get(m.sensor)
        if sensor is None:
            self._count(m.sensor, "unknown sensor")
            return None
        if self.kf is None:
            return self._startup(m, sensor)
        if m.t < self.kf.t:
            self._count(sensor.name, "older than the last keyframe")
            return None
        if isinstance(m, Imu):
            return self._imu_measurement(m, sensor)
        if isinstance(m, Gnss):
            return self._gnss(m, sensor)
        if isinstance(m, (Odometry, Twist)):
            return self._twist_or_odometry(m, sensor)
        if isinstance(m, Ackermann):
            return self._ackermann(m, sensor)
        if isinstance(m, Pose):
            return self._pose(m, sensor)
        if isinstance(m, Accel):
            self._count(sensor.name, "accel not used by the graph")
            return None
        self._count(sensor.name, "unsupported")
        return None

    def estimate(self) -> State | None:
        if self.kf is None:
            return None
        return self._predicted(self.imu.t if self.imu is not None and self.imu.t else self.kf.t)

    def finish(self) -> Trajectory:
        """Every keyframe's final estimate (fixed-lag: as each state left the window)."""
        if self._finished is not None:
            return self._finished
        if not self.keyframes:
            self._finished = Trajectory.empty()
            return self._finished
        values = None
        if isinstance(self.backend, Batch):
            try:
                values = self.backend.optimize()
            except RuntimeError as exc:  # keep the online estimate rather than die
                self._recovered(f"batch optimize failed: {exc}")
                values = self.backend.estimate()
        else:
            try:
                values = self.backend.estimate()
            except RuntimeError as exc:
                self._recovered(f"final estimate failed: {exc}")
        history = self._smoothed  # the window's final estimates join it: the run is over
        self._smoothed_alignment(values)
        for index, kf in enumerate(self.keyframes):
            if kf is None or index in history:
                continue
            pose, vel = kf.pose, kf.velocity
            if values is not None and values.exists(X(kf.index)):
                pose = values.atPose3(X(kf.index))
                if values.exists(V(kf.index)):
                    vel = np.asarray(values.atVector(V(kf.index)))
            cov = self._smoothed_covariance(kf) if values is not None else kf.covariances.get("x")
            history[index] = make_state(kf.t, pose, vel, kf.omega,
                                        None if cov is None else pose_covariance_to_ros(pose, cov))
        self._finished = history.trajectory(range(len(self.keyframes)))
        return self._finished

    def _smoothed_covariance(self, kf: Keyframe) -> np.ndarray | None:
        """The keyframe's marginal given every measurement (``smoothed_covariances``), not
        the online one it had when it was newest: through a GNSS outage a smoother's sigma
        peaks mid-gap and shrinks towards both ends, where a filter's only grows."""
        if not (self.cfg.covariances and self.cfg.smoothed_covariances):
            return kf.covariances.get("x")
        try:
            return self.backend.covariance(X(kf.index))
        except (RuntimeError, IndexError):  # a key a rebuild left behind: the online one
            return kf.covariances.get("x")

    def stream_smoothed(self, sink: Callable[[State], None]) -> bool:
        """Fixed-lag: hand each smoothed state to ``sink`` as it leaves the window (and the
        window's at finish()), in keyframe order, instead of keeping them; finish() then
        returns an empty Trajectory. False, and nothing changes, for isam2 and batch, whose
        smoothed states all come at the end. Call before the first measurement."""
        if not self.backend.marginalizes or self.keyframes:
            return False
        self._smoothed = SmoothedHistory(sink)
        return True

    def trajectory(self) -> Trajectory:
        """The online history: each keyframe's estimate as it was returned."""
        states = [kf.state for kf in self.keyframes if kf is not None and kf.state is not None]
        if any(s.pose_covariance is None for s in states):
            states = [_without_cov(s) for s in states]
        return Trajectory.from_states(states)

    def summary(self) -> dict[str, Any]:
        lat = np.array(self.latencies) if self.latencies else np.zeros(1)
        return {
            "backend": self.name,
            "keyframes": len(self.keyframes),
            "sensors": {k: dict(v) for k, v in self.counts.items()},
            "factors": dict(self.factor_counts),
            "skipped_fixes": self.skipped_fixes,
            "recoveries": self.recoveries,
            "recovery_log": list(self.recovery_log),
            "alignment": self.alignment_summary(),
            "gnss_bias": self.gnss_bias_summary(),
            "innovations": {k: v.to_dict() for k, v in self.innovations.items()},
            "warnings": [w for k, v in self.innovations.items() if (w := v.warning(k))],
            "imu_noise": None if self.imu_noise is None else self.imu_noise.model_dump(),
            "update_ms_p50": float(np.percentile(lat, 50) * 1e3),
            "update_ms_p99": float(np.percentile(lat, 99) * 1e3),
        }

    def inject_fault(self) -> None:
        """Test hook: the next update carries a degenerate factor (a pose with no rotation
        constraint), which makes GTSAM raise 'Indeterminate linear system'."""
        self._fault += 1

    # ------------------------------------------------------------------ helpers

    def _count(self, sensor: str, what: str) -> None:
        counts = self.counts.get(sensor)  # (setdefault would build a Counter every call)
        if counts is None:
            counts = self.counts[sensor] = Counter()
        counts[what] += 1

    def _transform(self, frame: str) -> Transform:
        """base_link <- frame; a frame nobody defined is taken as base_link itself."""
        frame = frame.lstrip("/")
        if frame not in self._transforms:
            if frame == self.base or not self.frames.has(frame):
                self._transforms[frame] = Transform.identity()
            else:
                self._transforms[frame] = self.frames.lookup(self.base, frame)
        return self._transforms[frame]

    def _frame(self, sensor: Sensor, frame_id: str) -> str:
        return sensor.frame or frame_id

    def _imu_orientation(self, m: Imu, sensor: Sensor):
        """The IMU's reported orientation as base_link's: R_wb = R_wi R_bi^T."""
        if m.orientation is None or not _fuses_any(sensor, ("roll", "pitch", "yaw")):
            return None
        tf = self._transform(self._frame(sensor, m.frame_id))
        r_wb = quat_to_matrix(m.orientation) @ tf.rotation.T
        cov = m.orientation_covariance if m.orientation_covariance is not None else np.eye(3) * 1e-2
        cov = tf.rotation @ cov @ tf.rotation.T
        mask = tuple(sensor.fuse[3:6])
        return gtsam.Rot3(r_wb), cov, mask

    def _gnss_usable(self, m: Gnss, sensor: Sensor) -> bool:
        if m.position is None or not np.all(np.isfinite(m.position)):
            self.skipped_fixes += 1
            self._count(sensor.name, "no position")
            return False
        if int(m.status) < sensor.min_fix_status:
            self.skipped_fixes += 1
            self._count(sensor.name, "fix status below min_fix_status")
            return False
        return True

    def _gnss_cov(self, m: Gnss, sensor: Sensor) -> np.ndarray:
        if self.cfg.gnss_sigma is not None:
            cov = np.eye(3) * self.cfg.gnss_sigma**2
        elif sensor.covariance is not None:
            cov = np.diag(sensor.covariance).astype(float)
        else:
            cov = np.array(m.covariance, dtype=float)
        if self.config.two_d_mode or not sensor.fuse[2]:
            # robot_localization's two_d_mode: the vehicle lives on z = 0; a fix's height
            # (the least accurate GNSS axis) would only fight the planar prior. Likewise a
            # receiver whose z is not fused (navsat_transform's zero_altitude).
            cov[2, :] = 0.0
            cov[:, 2] = 0.0
            cov[2, 2] = F.BIG_VARIANCE
        return cov

    # ------------------------------------------------------------------ start-up

    def _startup(self, m: Measurement, sensor: Sensor) -> State | None:
        """Buffer until every variable of the first keyframe is determined, then make it."""
        self._count(sensor.name, "buffered before start-up")
        if isinstance(m, Imu):
            self._hold_imu_startup(m, sensor)
        elif isinstance(m, (Odometry, Twist)):
            self._hold_twist(m, sensor, startup=True)
        elif isinstance(m, Ackermann):
            self._hold_ackermann(m, sensor, startup=True)
        elif isinstance(m, Gnss) and self._gnss_usable(m, sensor):
            tf = self._transform(self._frame(sensor, m.frame_id))
            self._fixes.append((m.t, np.asarray(m.position, float), self._gnss_cov(m, sensor)))
            self._fixes = self._fixes[-50:]
            self._arm = tf.translation
            self._startup_receiver = (sensor, int(m.status))
        if self.imu_sensor is not None and not self._imu_dts:
            return None  # two IMU samples: a held sample and the IMU's rate
        if self.gnss_configured and not (isinstance(m, Gnss) and self._fixes
                                         and self._fixes[-1][0] == m.t):
            return None  # the first keyframe sits on a fix
        # Heading.
        yaw, yaw_sigma, rot_from_sensor = 0.0, self.cfg.init_yaw_sigma, None
        velocity, velocity_sigma = np.zeros(3), self.cfg.init_velocity_sigma
        name, orient = next(iter(self._orientation.items()), (None, None))
        known = orient is not None and (name not in self.aligned
                                        or self.sensors[name].yaw_offset is not None)
        if orient is not None and orient[3][2] and known:
            rot_from_sensor = orient
            if name in self.aligned:  # a heading source with a known offset to ENU
                src = self.sensors[name]
                rot = gtsam.Rot3.Rz(src.yaw_offset).compose(orient[1])
                cov = orient[2].copy()
                cov[2, 2] += src.yaw_offset_sigma**2
                rot_from_sensor = (orient[0], rot, cov, orient[3])
        elif self.gnss_configured:
            # Heading from the direction of travel of the fixes that fit one smooth path
            # (a first fix far off, or a jump, is left out: alignment.track_heading).
            track = track_heading([(t, p, math.sqrt(0.5 * (c[0, 0] + c[1, 1])))
                                   for t, p, c in self._fixes], self.cfg.heading_baseline)
            if track is None:
                return None
            self.track = track
            yaw, yaw_sigma = track.yaw, max(track.yaw_sigma, self.cfg.init_gnss_yaw_sigma)
            velocity = track.velocity
            # The velocity is as good as its direction: a straight fit through a turn's
            # first fixes points off by as much as its (scaled-up) heading sigma says.
            velocity_sigma = max(self.cfg.init_velocity_sigma,
                                 float(np.linalg.norm(velocity)) * min(yaw_sigma, 1.0))
            if self._reversing():
                yaw = wrap(yaw + math.pi)
        elif self.heading_sensor is not None and orient is None:
            return None  # wait for the orientation
        self._initialize(m.t, yaw, yaw_sigma, rot_from_sensor, velocity, velocity_sigma)
        self._count(sensor.name, "start-up")
        return self.kf.state

    def _reversing(self) -> bool:
        """Does the held odometry say the vehicle backs up (its track points behind it)?"""
        for integ in self.twists.values():
            if integ.xi is not None:
                return bool(integ.xi[3] < 0.0)
        for integ in self.ackermanns.values():
            if integ.sample is not None:
                return bool(integ.sample[0] < 0.0)
        return False

    def _hold_imu_startup(self, m: Imu, sensor: Sensor) -> None:
        o = self._imu_orientation(m, sensor)
        if o is not None:
            self._orientation[sensor.name] = (m.t, *o)
        if sensor is not self.imu_sensor or m.linear_acceleration is None \
                or m.angular_velocity is None:
            return
        if self._last_imu is not None and m.t > self._last_imu.t:
            self._imu_dts.append(m.t - self._last_imu.t)
            self._imu_dts = self._imu_dts[-200:]
        self._last_imu = m
        tf = self._transform(self._frame(sensor, m.frame_id))
        self._gravity.append((m.t, tf.rotation @ m.linear_acceleration))
        self._samples.append((tf.rotation @ m.angular_velocity,
                              tf.rotation @ m.linear_acceleration))
        while self._gravity and self._gravity[0][0] < m.t - self.cfg.gravity_window:
            self._gravity.popleft()

    def _initialize(self, t: float, yaw: float, yaw_sigma: float, rot_from_sensor,
                    velocity: np.ndarray, velocity_sigma: float) -> None:
        cfg = self.cfg
        # Orientation: the IMU's when fused, else gravity for roll/pitch and the given yaw.
        if rot_from_sensor is not None:
            _, rot, cov_rpy, mask = rot_from_sensor
            rp = np.array([rot.roll(), rot.pitch()])
            yaw = rot.yaw()
            rp_sigma = math.sqrt(max(cov_rpy[0, 0], 1e-6)) if mask[0] else cfg.init_roll_pitch_sigma
            yaw_sigma = math.sqrt(max(cov_rpy[2, 2], 1e-6))
            if not (mask[0] and mask[1]) and self._gravity:
                rp = np.array(roll_pitch_from_gravity(np.mean([g for _, g in self._gravity], 0)))
        elif self._gravity:
            rp = np.array(roll_pitch_from_gravity(np.mean([g for _, g in self._gravity], 0)))
            rp_sigma = cfg.init_roll_pitch_sigma
        else:
            rp, rp_sigma = np.zeros(2), cfg.init_yaw_sigma
        rot = gtsam.Rot3.Ypr(yaw, rp[1], rp[0])
        first_fix = None
        if self.gnss_configured:
            _, antenna, fix_cov = self._fixes[-1]
            position = antenna - rot.matrix() @ self._arm
            # The fix itself goes in as a GNSS factor (with its lever arm, so a yaw error at
            # start-up is not frozen into the position); the prior only keeps it bounded.
            sensor, status = self._startup_receiver
            first_fix = (sensor, self._error_model(sensor, status), antenna, fix_cov)
            pos_cov = fix_cov + np.eye(3) * (1.0 + float(np.dot(self._arm, self._arm)))
        else:
            position, pos_cov = np.zeros(3), np.eye(3) * cfg.init_position_sigma**2
        if self.config.two_d_mode:  # z = 0, as robot_localization's two_d_mode
            position = np.array([position[0], position[1], 0.0])
            pos_cov = np.array(pos_cov, dtype=float)
            pos_cov[2, :] = 0.0
            pos_cov[:, 2] = 0.0
            pos_cov[2, 2] = cfg.planar_z_sigma**2
        pose = gtsam.Pose3(rot, position)
        self._z0 = float(position[2])
        # Prior covariance in GTSAM's body tangent (rotation, translation).
        cov = np.zeros((6, 6))
        cov[:3, :3] = np.diag([rp_sigma**2, rp_sigma**2, yaw_sigma**2])
        cov[3:, 3:] = rot.matrix().T @ pos_cov @ rot.matrix()
        kf = Keyframe(0, t, pose, velocity, gtsam.imuBias.ConstantBias(), np.zeros(3))
        batch = _Batch(t, kf, [], gtsam.Values(), {X(0): t})
        batch.values.insert(X(0), pose)
        batch.factors.append(("prior", gtsam.PriorFactorPose3(X(0), pose, F.gaussian(cov)), 0))
        if first_fix is not None:
            sensor, j, antenna, fix_cov = first_fix
            batch.factors.append((*self._fix_factor(sensor, j, X(0), antenna, fix_cov,
                                                    self._arm, batch), 0))
        if self.imu_sensor is not None:
            last = self._last_imu
            noise = self.imu_sensor.imu_noise
            if "imu_noise" not in self.imu_sensor.model_fields_set and self._imu_dts:
                # The configuration says nothing: the message's per-sample variances.
                rate = 1.0 / statistics.median(self._imu_dts)
                scatter = imu_scatter(np.array([w for w, _ in self._samples]),
                                      np.array([a for _, a in self._samples]))
                noise = noise_from_messages(noise, last.angular_velocity_covariance,
                                            last.linear_acceleration_covariance, rate,
                                            self.cfg.message_imu_noise_scale, scatter,
                                            self.cfg.measured_imu_noise_scale)
                self.imu_noise = noise
            tf = self._transform(self._frame(self.imu_sensor, last.frame_id))
            lat = self.cfg.earth_rotation_latitude
            if lat is None and self.config.datum is not None:
                lat = self.config.datum.latitude
            # Samples are moved into base_link by the preintegrator (lever arm with the
            # angular-acceleration term), so GTSAM sees a body-frame IMU.
            params = imu_params(noise, self.imu_sensor.gravity, None, lat)
            held = outage_params(noise, self.imu_sensor.gravity, lat,
                                 self.cfg.imu_outage_accel_sigma, self.cfg.imu_outage_gyro_sigma)
            dt = statistics.median(self._imu_dts) if self._imu_dts else 0.01
            self.imu = ImuPreintegrator(params, held, tf.rotation, tf.translation,
                                        max(self.cfg.imu_max_hold_samples * dt, 1e-3), dt)
            self.imu.hold(last.t, last.linear_acceleration, last.angular_velocity)
            self.imu.t = t
            self.imu.reset(gtsam.imuBias.ConstantBias())
            if not np.any(velocity) and self.twists:
                tw = next(iter(self.twists.values()))
                if tw.xi is not None:
                    velocity = rot.matrix() @ tw.xi[3:]
            kf.velocity = velocity
            batch.values.insert(V(0), velocity)
            batch.values.insert(B(0), gtsam.imuBias.ConstantBias())
            batch.stamps.update({V(0): t, B(0): t})
            batch.factors.append(("prior", gtsam.PriorFactorVector(
                V(0), velocity, gtsam.noiseModel.Isotropic.Sigma(3, velocity_sigma)), 0))
            bias_sigmas = np.array([cfg.init_accel_bias_sigma] * 3 + [cfg.init_gyro_bias_sigma] * 3)
            batch.factors.append(("prior", gtsam.PriorFactorConstantBias(
                B(0), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(bias_sigmas)),
                0))
        for integ in (*self.twists.values(), *self.ackermanns.values()):
            integ.t = t
            integ.reset()
        self._commit(batch)

    # ------------------------------------------------------------------ measurements

    def _imu_measurement(self, m: Imu, sensor: Sensor) -> State | None:
        o = self._imu_orientation(m, sensor)
        if o is not None:
            self._orientation[sensor.name] = (m.t, *o)
        if sensor is self.imu_sensor and m.linear_acceleration is not None \
                and m.angular_velocity is not None:
            if self.imu.returns(m.t) and m.t > self.kf.t:
                # Back after an outage: the first factor starts at this sample.
                self._keyframe(m.t, [])
            self._advance(m.t)
            self.imu.hold(m.t, m.linear_acceleration, m.angular_velocity)
            self._count(sensor.name, "preintegrated")
        elif o is not None:
            self._count(sensor.name, "orientation")
        else:
            self._count(sensor.name, "unused")
        if m.t - self.kf.t >= self.cfg.keyframe_period:
            return self._keyframe(m.t, [])
        return self._predicted(m.t)

    def _hold_twist(self, m: Odometry | Twist, sensor: Sensor, startup: bool = False) -> bool:
        """Body twist (masked fields) into base_link, held until the next sample."""
        lin, ang = m.linear_velocity, m.angular_velocity
        cov = m.twist_covariance if isinstance(m, Odometry) else m.covariance
        fuse = sensor.fuse[6:12]
        if lin is None and ang is None or not any(fuse):
            return False
        lin = np.zeros(3) if lin is None else np.asarray(lin, float)
        ang = np.zeros(3) if ang is None else np.asarray(ang, float)
        cov = np.eye(6) * 1e-2 if cov is None else np.array(cov, dtype=float)
        if sensor.covariance is not None:  # the configuration overrides the message
            cov = np.diag(sensor.covariance[-6:]).astype(float)
        free = self.cfg.unfused_twist_sigma**2
        floor = self.cfg.twist_min_sigma**2
        for i, on in enumerate(fuse):
            if not on or (i < 3 and m.linear_velocity is None) or (i >= 3 and m.angular_velocity
                                                                   is None):
                cov[i, :] = 0.0
                cov[:, i] = 0.0
                cov[i, i] = free
                (lin if i < 3 else ang)[i % 3] = 0.0
        cov += np.eye(6) * floor
        slip = self.cfg.odometry_slip_fraction
        if slip > 0.0 and isinstance(m, Odometry):
            # Wheel odometry errs in proportion to the speed (slip, tyre radius), which a
            # message's covariance rarely says: each fused linear axis gets that much more.
            speed2 = float(lin @ lin)
            for i in range(3):
                if fuse[i]:
                    cov[i, i] += slip * slip * speed2
        frame = self._frame(sensor, m.child_frame_id if isinstance(m, Odometry) else m.frame_id)
        tf = self._transform(frame)
        if not tf.is_identity:
            ang_b = tf.rotation @ ang
            lin = tf.rotation @ lin + cross(tf.translation, ang_b)
            ang = ang_b
            cov = tf.rotate_covariance(cov)
        # GTSAM order: (angular, linear)
        xi = np.concatenate([ang, lin])
        perm = [3, 4, 5, 0, 1, 2]
        xi_cov = cov[np.ix_(perm, perm)]
        integ = self.twists.setdefault(sensor.name, TwistIntegrator())
        if startup:
            integ.t, integ.xi, integ.xi_cov = m.t, xi, xi_cov
        else:
            self._advance(m.t)
            integ.hold(m.t, xi, xi_cov)
        return True

    def _twist_or_odometry(self, m: Odometry | Twist, sensor: Sensor) -> State | None:
        used = self._hold_twist(m, sensor)
        extra = []
        if isinstance(m, Odometry) and _fuses_any(sensor, ("x", "y", "z", "roll", "pitch", "yaw")):
            extra = self._pose_factors(sensor, m.position, m.orientation, m.pose_covariance)
        if not used and not extra:
            self._count(sensor.name, "nothing fused")
            return None
        self._count(sensor.name, "fused")
        if extra:
            return self._absolute(m.t, extra)
        if m.t - self.kf.t >= self.cfg.keyframe_period:
            return self._keyframe(m.t, [])
        return self._predicted(m.t)

    def _hold_ackermann(self, m: Ackermann, sensor: Sensor, startup: bool = False) -> None:
        integ = self.ackermanns.setdefault(
            sensor.name, AckermannIntegrator(self.config.vehicle.wheelbase))
        sv = m.speed_variance if m.speed_variance > 0 else sensor.speed_stddev**2
        st = m.steering_variance if m.steering_variance > 0 else sensor.steering_stddev**2
        if startup:
            integ.t, integ.sample = m.t, (m.speed, m.steering_angle, sv, st)
        else:
            self._advance(m.t)
            integ.hold(m.t, m.speed, m.steering_angle, sv, st)

    def _ackermann(self, m: Ackermann, sensor: Sensor) -> State | None:
        self._hold_ackermann(m, sensor)
        self._count(sensor.name, "fused")
        if m.t - self.kf.t >= self.cfg.keyframe_period:
            return self._keyframe(m.t, [])
        return self._predicted(m.t)

    def _gnss(self, m: Gnss, sensor: Sensor) -> State | None:
        if not self._gnss_usable(m, sensor):
            return None
        arm = self._transform(self._frame(sensor, m.frame_id)).translation
        cov = self._gnss_cov(m, sensor)
        pos = np.asarray(m.position, float)
        j = self._error_model(sensor, int(m.status))
        if not self._gnss_gate(m.t, pos, arm, cov, sensor, j):
            self._count(sensor.name, "rejected by gate")
            return self._predicted(m.t)
        self._count(sensor.name, "fused")

        def build(key: int, shift: np.ndarray, batch: _Batch) -> tuple[str, gtsam.NonlinearFactor]:
            return self._fix_factor(sensor, j, key, pos - shift, cov, arm, batch)

        return self._absolute(m.t, [build], arm)

    # ------------------------------------------------------------------ GNSS bias

    def _error_model(self, sensor: Sensor, status: int) -> int:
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

    def _fix_factor(self, sensor: Sensor, j: int, key: int, antenna: np.ndarray,
                    cov: np.ndarray, arm: np.ndarray, batch: _Batch
                    ) -> tuple[str, gtsam.NonlinearFactor]:
        """A fix's factor on X(i): plain, or with receiver j's bias G(j, i) (made here,
        with its Gauss-Markov step from the last one, when keyframe i has none yet)."""
        white, bias_cov = self._split(j, cov)
        if bias_cov is None:
            return "gnss", F.gnss_factor(key, antenna, cov, arm, sensor.robust_kernel,
                                         sensor.robust_kernel_width)
        self._bias_cov[j] = bias_cov
        index = gtsam.Symbol(key).index()
        offset_key = self._bias_key(j, index, batch)
        antenna_key = self._antenna_key(j, index, arm, batch)
        return "gnss", F.biased_fix_factor(offset_key, antenna_key, antenna, white,
                                           sensor.robust_kernel, sensor.robust_kernel_width)

    def _antenna_key(self, j: int, index: int, arm: np.ndarray, batch: _Batch) -> int:
        """P(j, i), tied to X(i) by the lever arm L(j) (made at the receiver's first fix)."""
        kf = self._keyframe_of(index, batch)
        key = P(j, index)
        if j in kf.antenna:
            return key
        if j not in self._arms:
            self._arms[j] = np.asarray(arm, dtype=float)
            batch.values.insert(L(j), point3=self._arms[j])  # no stamp: never leaves
            batch.factors.append(("gnss arm prior", self._arm_prior(j), index))
        kf.antenna.add(j)
        batch.values.insert(key, point3=kf.pose.transformFrom(self._arms[j]))
        batch.stamps[key] = kf.t
        batch.factors.append(("gnss antenna", F.antenna_factor(L(j), X(index), key), index))
        return key

    def _arm_prior(self, j: int) -> gtsam.NonlinearFactor:
        return gtsam.PriorFactorPoint3(L(j), self._arms[j], gtsam.noiseModel.Isotropic.Sigma(
            3, 1e-4))

    def _keyframe_of(self, index: int, batch: _Batch) -> Keyframe:
        """The keyframe ``index`` of an update: its new one, or the last accepted."""
        if batch.keyframe is not None and batch.keyframe.index == index:
            return batch.keyframe
        return self.kf

    def _bias_key(self, j: int, index: int, batch: _Batch) -> int:
        kf = self._keyframe_of(index, batch)
        key = G(j, index)
        if j in kf.gnss_bias:
            return key
        model, cov = self.gnss_error[j], self._bias_cov[j]
        last = self._held_bias(j, kf.t)
        # Chained to the last bias while the solver holds it, else the stationary prior
        # stands in, as the chain over a long outage would nearly be.
        if last is not None:
            phi = model.phi(kf.t - last.t)
            value = phi * last.gnss_bias[j]
            batch.factors.append(("gnss bias", F.gauss_markov_factor(
                G(j, last.index), key, phi, (1.0 - phi * phi) * cov + np.eye(3) * 1e-12), index))
        else:
            value = np.zeros(3)
            batch.factors.append(("gnss bias prior", gtsam.PriorFactorPoint3(
                key, -value, F.gaussian(cov)), index))
        kf.gnss_bias[j] = value
        batch.values.insert(key, point3=-value)
        batch.stamps[key] = kf.t
        return key

    def _held_bias(self, j: int, t: float) -> Keyframe | None:
        """The keyframe with receiver j's last bias, if the solver still holds it at ``t``:
        a fixed-lag window loses it after ``lag`` s (a margin against its own horizon)."""
        last = self._last_bias.get(j)
        if last is None or (self.backend.marginalizes and t - last.t >= 0.8 * self.cfg.lag):
            return None
        return last

    def _predicted_bias(self, j: int, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Receiver j's bias predicted to ``t``: (mean, covariance, its cross-covariance
        with the newest keyframe's position, both ENU), from the solver's joint marginal."""
        model, cov = self.gnss_error[j], self._bias_cov.get(j)
        if cov is None:
            return np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3))
        last = self._held_bias(j, self.kf.t)
        if last is None:
            return np.zeros(3), cov, np.zeros((3, 3))
        phi = model.phi(t - last.t)
        joint = self.backend.joint_covariance([X(self.kf.index), G(j, last.index)])
        if joint is None:
            return phi * last.gnss_bias[j], cov, np.zeros((3, 3))
        p_b, c = joint[6:9, 6:9], joint[3:6, 6:9]  # GTSAM order: pose (rot, trans), bias
        r = self.kf.pose.rotation().matrix()
        # G = -b: cov(position, b) = -cov(position, G)
        return (phi * last.gnss_bias[j], phi * phi * p_b + (1.0 - phi * phi) * cov,
                -phi * (r @ c))

    def _gnss_gate(self, t: float, pos: np.ndarray, arm: np.ndarray, cov: np.ndarray,
                   sensor: Sensor, j: int) -> bool:
        """The EKF's Mahalanobis gate: the fix against the antenna position (plus the
        receiver's bias) predicted at its stamp, with the last keyframe's position
        covariance plus the bias's and the fix's. After rejecting everything for
        ``gnss_gate_reacquire`` s it lets fixes in again. Every fix's normalized
        innovation (NIS) joins the sensor's statistics, gated or not."""
        threshold = sensor.pose_rejection_threshold
        state = self.kf.state
        if state is None:
            return True
        pose_cov = state.pose_covariance
        if pose_cov is None and not math.isfinite(threshold):
            return True  # (no statistics without a running covariance and no gate)
        if pose_cov is None:
            # No running covariance (batch keeps none online): the newest keyframe's
            # marginal from the online solver, one call a fix it gates.
            try:
                c = self.backend.covariance(X(self.kf.index))
            except (RuntimeError, IndexError):
                c = None
            if c is None:
                if math.isfinite(threshold):
                    self._count(sensor.name, "not gated: no covariance")
                return True
            pose_cov = pose_covariance_to_ros(self.kf.pose, c)
        self._advance(t)
        pred = self._predict_pose(t)
        white, _ = self._split(j, cov)
        bias, bias_cov, cross = self._predicted_bias(j, t)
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
            self._count(sensor.name, "let in after the gate rejected all for too long")
            self._gate_rejecting_since.pop(sensor.name, None)
            return True
        return passed

    def _pose(self, m: Pose, sensor: Sensor) -> State | None:
        extra = self._pose_factors(sensor, m.position, m.orientation, m.covariance)
        if not extra:
            self._count(sensor.name, "nothing fused")
            return None
        self._count(sensor.name, "fused")
        return self._absolute(m.t, extra)

    def _pose_factors(self, sensor: Sensor, position, orientation, cov) -> list:
        """Partial pose priors: translation and rotation, masked by the sensor's fuse fields."""
        out = []
        cov = np.eye(6) * 1e-2 if cov is None else np.asarray(cov, float)
        if sensor.covariance is not None:  # pose sensors list 6, odometry 12 (pose first)
            cov = np.diag(sensor.covariance[:6]).astype(float)
        pmask, rmask = tuple(sensor.fuse[0:3]), tuple(sensor.fuse[3:6])
        if position is not None and any(pmask):
            p = np.asarray(position, float)
            c = cov[:3, :3].copy()
            out.append(lambda key, shift, _batch: ("pose", F.translation_prior(key, p - shift, c,
                                                                                pmask)))
        if orientation is not None and any(rmask):
            r = gtsam.Rot3(quat_to_matrix(np.asarray(orientation, float)))
            c = cov[3:, 3:].copy()
            out.append(lambda key, shift, _batch: ("orientation", F.rotation_prior(
                key, r, c, rmask, self._predict_pose(self.imu.t if self.imu else self.kf.t)
                .rotation())))
        return out

    def _absolute(self, t: float, builders: list, arm: np.ndarray | None = None
                  ) -> State | None:
        """An absolute measurement: a keyframe at its stamp, or attached to the last one.
        ``arm``: the lever arm of the point it measures (a GNSS antenna), if any."""
        self._advance(t)
        if self.cfg.gnss_keyframes and t - self.kf.t >= self.cfg.min_keyframe_gap:
            return self._keyframe(t, builders)
        # Attach to the last keyframe, moved back by the motion since it (position only).
        pred = self._predict_pose(t)
        shift = pred.translation() - self.kf.pose.translation()
        if arm is not None:
            shift = shift + pred.rotation().matrix() @ arm - self.kf.pose.rotation().matrix() @ arm
        batch = _Batch(t, None, [], gtsam.Values(), {})
        for b in builders:
            kind, f = b(X(self.kf.index), shift, batch)
            batch.factors.append((kind, f, self.kf.index))
        self._commit(batch)
        return self._predicted(t)

    # ------------------------------------------------------------------ keyframes

    def _advance(self, t: float) -> None:
        """Integrate every held input up to ``t``."""
        if self.imu is not None:
            silent = self.imu.falls_silent(t)
            if silent is not None and silent - self.kf.t >= self.cfg.min_keyframe_gap:
                # The IMU fell silent: its measured samples end at this keyframe.
                self._keyframe(silent, [])
            self.imu.integrate_to(t)
        for integ in self.twists.values():
            integ.integrate_to(t)
        for integ in self.ackermanns.values():
            integ.integrate_to(t)

    def _predict_pose(self, t: float) -> gtsam.Pose3:
        return self._predict(t)[0]

    def _predict(self, t: float) -> tuple[gtsam.Pose3, np.ndarray]:
        """The pose and world velocity at the time integrated to, from the last keyframe."""
        kf = self.kf
        if self.imu is not None and self.imu.dt > 0:
            nav = self.imu.current.predict(self._kf_nav, kf.bias)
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
        for integ in self.ackermanns.values():
            if integ.duration > 0:
                pose, _ = integ.increment(0.0, 0.0)
                return pose, integ.duration
        return None, 0.0

    def _omega(self) -> np.ndarray:
        if self.imu is not None and self.imu.gyro is not None:
            return self.imu.gyro - self._kf_gyro_bias  # base_link already
        for integ in self.twists.values():
            if integ.xi is not None:
                return integ.xi[:3]
        for integ in self.ackermanns.values():
            if integ.sample is not None:
                return np.array([0, 0, kinematics.yaw_rate(integ.sample[0], integ.sample[1],
                                                self.config.vehicle.wheelbase)])
        return np.zeros(3)

    def _predicted(self, t: float) -> State:
        """IMU-rate (or odometry-rate) prediction; covariance: the last keyframe's."""
        pose, vel = self._predict(t)
        return make_state(t, pose, vel, self._omega(), self.kf.state.pose_covariance
                          if self.kf.state is not None else None)

    def _keyframe(self, t: float, builders: list) -> State:
        self._advance(t)
        prev = self.kf
        i = prev.index + 1
        pose, vel = self._predict(t)
        kf = Keyframe(i, t, pose, vel, prev.bias, self._omega())
        batch = _Batch(t, kf, [], gtsam.Values(), {})
        self._insert_state(kf, batch.values, batch.stamps)
        motion = False
        if self.imu is not None and self.imu.dt > 0:
            pim = self.imu.current  # measured, or the last sample held through an outage
            batch.factors.append(("imu" if pim is self.imu.pim else "imu_outage",
                                  gtsam.CombinedImuFactor(X(prev.index), V(prev.index), X(i),
                                                          V(i), B(prev.index), B(i), pim), i))
            motion = True
            if self.cfg.nonholonomic_sigma is not None and pim is self.imu.pim:
                # The gyro's rotation over the interval, bias-corrected at its start. Not
                # through an outage: the chord lies at half the rotation only while the turn
                # rate holds, and a held interval is as long as the silence (no keyframe
                # inside without messages) and its rotation a guess.
                moved = prev.pose.transformTo(pose.translation())
                batch.factors.append(("nonholonomic", F.nonholonomic_factor(
                    X(prev.index), X(i), pim.deltaRij(), float(moved[0]), t - prev.t,
                    self.cfg.nonholonomic_sigma, self.cfg.nonholonomic_vertical_sigma), i))
        for integ in self.twists.values():
            if integ.duration > 0:
                batch.factors.append(("odometry", F.between_factor(
                    X(prev.index), X(i), integ.increment, integ.cov + np.eye(6) * 1e-9), i))
                motion = True
        for sensor_name, integ in self.ackermanns.items():
            if integ.duration > 0:
                s = self.sensors[sensor_name]
                inc, cov = integ.increment(s.lateral_stddev**2,
                                           self.cfg.ackermann_out_of_plane_sigma)
                batch.factors.append(("ackermann", F.between_factor(X(prev.index), X(i), inc, cov),
                                      i))
                motion = True
        if not motion:
            # Nothing moved us since the last keyframe: a loose "stay" link keeps the graph
            # connected (never an unconstrained variable in the solver).
            sig = np.array([0.5] * 3 + [5.0] * 3) * max(t - prev.t, 0.01)
            batch.factors.append(("link", gtsam.BetweenFactorPose3(
                X(prev.index), X(i), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(sig)), i))
        self._extend_alignments(prev, kf, batch)
        for name, (ot, rot, cov, mask) in self._orientation.items():
            if t - ot <= max(self.cfg.keyframe_period, 0.2):
                j = self.aligned.get(name)
                if j is None:
                    batch.factors.append(("orientation", F.rotation_prior(
                        X(i), rot, cov, mask, pose.rotation()), i))
                else:
                    self._start_alignment(j, kf, batch, gtsam.Pose3(rot, np.zeros(3)))
                    batch.factors.append(("aligned orientation", self._aligned_factor(
                        j, kf, gtsam.Pose3(rot, np.zeros(3)), cov, mask), i))
                self._count(name, "orientation prior")
        if self.config.two_d_mode:
            batch.factors.append(("planar", F.planar_prior(
                X(i), pose, self._z0, self.cfg.planar_z_sigma, self.cfg.planar_roll_pitch_sigma),
                i))
        for b in builders:
            kind, f = b(X(i), np.zeros(3), batch)
            batch.factors.append((kind, f, i))
        self._commit(batch)
        if self.imu is not None:
            self.imu.reset(self.kf.bias)
        for integ in self.twists.values():
            integ.reset()
        for integ in self.ackermanns.values():
            integ.reset()
        return self.kf.state

    # ------------------------------------------------------------------ alignment

    def _start_alignment(self, j: int, kf: Keyframe, batch: _Batch,
                         measured: gtsam.Pose3) -> None:
        """Source j's first measurement: its alignment A(j, i) starts here, where the
        estimate puts it (A = X measured^-1, yaw and position only), with its prior."""
        if j in kf.alignment:
            return
        src = self._aligned_sensors[j]
        a = kf.pose.compose(measured.inverse())
        offset = a.rotation().yaw() if src.yaw_offset is None else src.yaw_offset
        yaw_sigma = self.cfg.init_alignment_yaw_sigma if src.yaw_offset is None \
            else src.yaw_offset_sigma
        moves = _fuses_any(src, ("x", "y"))
        value = gtsam.Pose3(gtsam.Rot3.Rz(offset), np.asarray(a.translation()) * [1, 1, 0]
                            if moves else np.zeros(3))
        kf.alignment[j] = value
        batch.values.insert(A(j, kf.index), pose3=value)
        batch.stamps[A(j, kf.index)] = kf.t
        tight = self.cfg.alignment_fixed_sigma
        free = self.cfg.init_alignment_position_sigma if moves else tight
        sig = np.array([tight, tight, yaw_sigma, free, free, tight])
        batch.factors.append(("alignment prior", gtsam.PriorFactorPose3(
            A(j, kf.index), value, gtsam.noiseModel.Diagonal.Sigmas(sig)), kf.index))

    def _extend_alignments(self, prev: Keyframe, kf: Keyframe, batch: _Batch) -> None:
        """Every started alignment goes on to the new keyframe: a random walk in yaw (and in
        position for a source that measures one), nothing else."""
        dt = max(kf.t - prev.t, 1e-3)
        tight = self.cfg.alignment_fixed_sigma
        for j, a in prev.alignment.items():
            src = self._aligned_sensors[j]
            kf.alignment[j] = a
            batch.values.insert(A(j, kf.index), pose3=a)
            batch.stamps[A(j, kf.index)] = kf.t
            yaw = max(src.yaw_offset_random_walk * math.sqrt(dt), tight)
            pos = max(src.position_offset_random_walk * math.sqrt(dt), tight) \
                if _fuses_any(src, ("x", "y")) else tight
            sig = np.array([tight, tight, yaw, pos, pos, tight])
            batch.factors.append(("alignment", gtsam.BetweenFactorPose3(
                A(j, prev.index), A(j, kf.index), gtsam.Pose3(),
                gtsam.noiseModel.Diagonal.Sigmas(sig)), kf.index))

    def _aligned_factor(self, j: int, kf: Keyframe, measured: gtsam.Pose3, cov_rpy: np.ndarray,
                        rot_mask: tuple, cov_xyz: np.ndarray | None = None,
                        pos_mask: tuple = (False, False, False)) -> gtsam.NonlinearFactor:
        guess = kf.alignment[j].inverse().compose(kf.pose)
        return F.aligned_pose_factor(A(j, kf.index), X(kf.index), measured, cov_rpy, rot_mask,
                                     cov_xyz, pos_mask, guess)

    def _smoothed_alignment(self, values: gtsam.Values | None) -> None:
        """The smoothed offsets (isam2, batch), one per ``alignment_record_period``."""
        if values is None or not self.aligned:
            return
        for j in self._aligned_sensors:
            rows: list[tuple[float, float]] = []
            for kf in self.keyframes:
                if kf is None or not values.exists(A(j, kf.index)):
                    continue
                if not rows or kf.t - rows[-1][0] >= self.cfg.alignment_record_period:
                    rows.append((kf.t, math.degrees(values.atPose3(A(j, kf.index))
                                                    .rotation().yaw())))
            self.alignment_smoothed[j] = rows

    def gnss_bias_summary(self) -> dict[str, Any]:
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

    def alignment_summary(self) -> dict[str, Any]:
        """Each aligned source's offset to ENU: the newest estimate and its sigma (deg, m),
        and its history (t, yaw offset deg, sigma deg) as estimated online."""
        out = {}
        for name, j in self.aligned.items():
            hist = self.alignment_history[j]
            entry: dict[str, Any] = {"sensor": name, "estimated": bool(hist)}
            if hist:
                entry.update(yaw_offset_deg=hist[-1][1], yaw_offset_sigma_deg=hist[-1][2],
                             history=[list(h) for h in hist])
                if self.alignment_smoothed.get(j):
                    entry["smoothed"] = [list(h) for h in self.alignment_smoothed[j]]
                if self.kf is not None and j in self.kf.alignment and _fuses_any(
                        self.sensors[name], ("x", "y")):
                    entry["position_offset_m"] = list(np.asarray(
                        self.kf.alignment[j].translation()))
            out[name] = entry
        if self.track is not None:
            out["start-up heading"] = {"from": "GNSS track", "yaw_deg": math.degrees(
                self.track.yaw), "sigma_deg": math.degrees(self.track.yaw_sigma),
                "fixes_used": self.track.inliers, "fixes_left_out": self.track.outliers}
        return out

    # ------------------------------------------------------------------ solver

    def _graph(self, items) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        for _kind, f, *_ in items:
            g.add(f)
        return g

    def _commit(self, batch: _Batch) -> None:
        """Hand one update to the backend; on failure rebuild and retry (see the module doc)."""
        # Record the states the fixed-lag smoother is about to marginalize.
        for key in self.backend.leaving(batch.t):
            if gtsam.Symbol(key).chr() == ord("x"):
                self._record_smoothed(gtsam.Symbol(key).index())
        if self._fault:
            self._fault -= 1
            z = gtsam.symbol("z", len(self.keyframes) + self.recoveries)
            batch.values.insert(z, gtsam.Pose3())
            batch.stamps[z] = batch.t
            batch.factors.append(("fault", gtsam.PoseTranslationPrior3D(
                z, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)), -1))
        start = time.perf_counter()
        try:
            self.backend.update(self._graph(batch.factors), batch.values, batch.stamps)
            self._read(batch)
        except (RuntimeError, IndexError) as exc:
            self._recover(batch, f"{type(exc).__name__}: {exc}")
        self.latencies.append(time.perf_counter() - start)

    def _record_smoothed(self, index: int) -> None:
        if index in self._smoothed or index >= len(self.keyframes):
            return
        kf = self.keyframes[index]
        try:
            pose = self.backend.pose(X(index))
            vel = self.backend.velocity(V(index)) if self.imu is not None else kf.velocity
            cov = self._leaving_covariance(kf) if self.cfg.covariances else None
        except (RuntimeError, IndexError):
            pose, vel, cov = kf.pose, kf.velocity, kf.covariances.get("x")
        self._smoothed[index] = make_state(kf.t, pose, vel, kf.omega,
                                           None if cov is None else pose_covariance_to_ros(pose,
                                                                                          cov))

    def _leaving_covariance(self, kf: Keyframe) -> np.ndarray | None:
        """Fixed-lag: a state's marginal as it leaves the window. The oldest state is the
        deepest clique of the Bayes tree, and one marginal walks its path to the root
        (~11 ms on KITTI's 5 s window; the update itself ~2 ms). GTSAM caches that walk
        until the next update, so the states leaving in the next
        ``smoothed_covariance_batch`` seconds get theirs now, together: smoothed over
        the lag less at most that much."""
        if not (self.cfg.covariances and self.cfg.smoothed_covariances):
            return kf.covariances.get("x")
        cached = self._leaving_covariances.pop(kf.index, None)
        if cached is not None:
            return cached
        for other in self.window:
            if other.t > kf.t + self.cfg.smoothed_covariance_batch:
                break
            if other.index >= kf.index:
                self._leaving_covariances[other.index] = self.backend.covariance(X(other.index))
        cov = self._leaving_covariances.pop(kf.index, None)
        return cov if cov is not None else self._smoothed_covariance(kf)

    def _read(self, batch: _Batch) -> None:
        """Read back only the newest keyframe (never every value: that grows with history)."""
        kf = batch.keyframe if batch.keyframe is not None else self.kf
        i = kf.index
        kf.pose = self.backend.pose(X(i))
        if self.imu is not None:
            kf.velocity = self.backend.velocity(V(i))
            kf.bias = self.backend.bias(B(i))
        for j in kf.gnss_bias:
            kf.gnss_bias[j] = -self.backend.point(G(j, i))
            hist = self.bias_history[j]
            if not hist or kf.t - hist[-1][0] >= self.cfg.alignment_record_period:
                cov = self.backend.covariance(G(j, i)) if self.cfg.covariances else None
                kf.covariances[f"g{j}"] = cov
                sigma = [math.nan] * 3 if cov is None else np.sqrt(np.diag(cov)).tolist()
                hist.append((kf.t, kf.gnss_bias[j].tolist(), sigma))
            elif f"g{j}" not in kf.covariances and j in self._last_bias:
                # Between reads, the last one read: a rebuild's prior on this bias is then
                # near its marginal, not the loose stationary covariance.
                kf.covariances[f"g{j}"] = self._last_bias[j].covariances.get(f"g{j}")
        if self.cfg.covariances and self.backend.has_marginals:
            kf.covariances["x"] = self.backend.covariance(X(i))
            if self.imu is not None and self.cfg.velocity_bias_covariances:
                kf.covariances["v"] = self.backend.covariance(V(i))
                kf.covariances["b"] = self.backend.covariance(B(i))
        for j in kf.alignment:
            hist = self.alignment_history[j]
            # Read once a period: a new keyframe's alignment starts from the last one read
            # (a first guess; the solver keeps its own), and each read walks the tree.
            if not hist or kf.t - hist[-1][0] >= self.cfg.alignment_record_period:
                kf.alignment[j] = self.backend.pose(A(j, i))
                # Its marginal once a period (one more call; the history is for people).
                cov = self.backend.covariance(A(j, i)) if self.cfg.covariances else None
                kf.covariances[f"a{j}"] = cov
                sigma = math.degrees(math.sqrt(cov[2, 2])) if cov is not None else math.nan
                hist.append((kf.t, math.degrees(kf.alignment[j].rotation().yaw()), sigma))
        self._accept(batch, kf)

    def _accept(self, batch: _Batch, kf: Keyframe) -> None:
        for kind, f, idx in batch.factors:
            self.factor_counts[kind] += 1
            owner = kf if idx == kf.index or idx < 0 else self.keyframes[idx]
            if kind != "fault":
                owner.factors.append((kind, f))
        for j in kf.gnss_bias:
            self._last_bias[j] = kf
        if batch.keyframe is not None:
            self.keyframes.append(kf)
            self.window.append(kf)
            while self.window and self.window[0].t < kf.t - self.cfg.lag:
                self._retire(self.window.popleft())
        self.kf = kf
        self._kf_nav = gtsam.NavState(kf.pose, kf.velocity)
        self._kf_gyro_bias = kf.bias.gyroscope()
        cov = kf.covariances.get("x")
        kf.state = make_state(kf.t, kf.pose, kf.velocity, kf.omega,
                              None if cov is None else pose_covariance_to_ros(kf.pose, cov),
                              kf.covariances.get("v"))

    def _insert_state(self, kf: Keyframe, values: gtsam.Values, stamps: dict) -> None:
        """A keyframe's estimate as the values (and fixed-lag stamps) of an update: a new
        keyframe's prediction, or a rebuild's last good estimate."""
        # Keywords name the overload: pybind otherwise tries GTSAM's ~45 insert overloads in
        # turn, 25 us a keyframe for a ConstantBias (the 44th) against 8 us.
        values.insert(X(kf.index), pose3=kf.pose)
        stamps[X(kf.index)] = kf.t
        if self.imu is not None:
            values.insert(V(kf.index), vector=kf.velocity)
            values.insert(B(kf.index), constant_bias=kf.bias)
            stamps.update({V(kf.index): kf.t, B(kf.index): kf.t})
        for j, a in kf.alignment.items():
            values.insert(A(j, kf.index), pose3=a)
            stamps[A(j, kf.index)] = kf.t
        for j, b in kf.gnss_bias.items():
            values.insert(G(j, kf.index), point3=b)
            stamps[G(j, kf.index)] = kf.t

    def _retire(self, kf: Keyframe) -> None:
        """``kf`` has left the window: drop what only the window needed, its factors
        (recovery rebuilds from the window; the solver holds its own copy). Fixed-lag has
        recorded its final estimate: the keyframe goes altogether (a None slot)."""
        kf.factors = []
        if kf.index in self._smoothed:
            # Fixed-lag: its final estimate is recorded, nothing else needs the keyframe.
            self.keyframes[kf.index] = None
        elif not self.keep_history:
            kf.state = None

    def _recovered(self, message: str) -> None:
        self.recoveries += 1
        self.recovery_log.append(" ".join(message.split())[:160] or "failure")

    def _recover(self, batch: _Batch, message: str) -> None:
        """Rebuild the solver from our copy of the window; retry with less and less."""
        t_fail = batch.t
        self._recovered(f"t={t_fail:.2f}: {message}")
        motion_only = [(k, f, i) for k, f, i in batch.factors
                       if k in _MOTION or k == "prior" or k in _GNSS_STATES]
        attempts = [batch.factors, motion_only, "prediction"]
        for attempt in attempts:
            new = self.backend.restart()
            graph, values, stamps = self._window_graph()
            sub = _Batch(batch.t, batch.keyframe, [], gtsam.Values(), {})
            for key in batch.values.keys():
                if gtsam.Symbol(key).chr() == ord("z") and attempt is not batch.factors:
                    continue  # values that only the injected fault used
                if values.exists(key):
                    continue  # a lever arm the rebuilt window holds already
                _copy_value(batch.values, sub.values, key)
                if key in batch.stamps:  # (a lever arm has none: it never leaves)
                    sub.stamps[key] = batch.stamps[key]
            if attempt == "prediction":
                # A prior from the prediction (and on any bias the update made).
                kf = batch.keyframe or self.kf
                sub.factors = [(k, f, i) for k, f, i in batch.factors if k in _GNSS_STATES]
                if batch.keyframe is not None:
                    sub.factors += [("prior", f, kf.index) for f in self._priors(kf, loose=True)]
            elif attempt != "prediction":
                sub.factors = list(attempt)
            sub.factors = [self._rebuildable(item, values) for item in sub.factors]
            for _k, f, _ in sub.factors:
                graph.add(f)
            values.insert(sub.values)
            stamps.update(sub.stamps)
            try:
                new.update(graph, values, stamps)
                self.backend = new
                self._read(sub)
                return
            except (RuntimeError, IndexError) as exc:
                text = " ".join(str(exc).split())[:120]
                self.recovery_log.append(f"  retry failed: {type(exc).__name__}: {text}")
        # Nothing worked: keep the prediction as the estimate and start over from it next time.
        self.backend = self.backend.restart()
        kf = batch.keyframe or self.kf
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        for f in self._priors(kf, loose=False):
            graph.add(f)
        self._insert_state(kf, values, stamps)
        for j, arm in self._arms.items():  # the lever arms go on; the antennas start anew
            values.insert(L(j), point3=arm)
            graph.add(self._arm_prior(j))
        kf.antenna.clear()
        self.backend.update(graph, values, stamps)
        self.window.clear()
        self._accept(_Batch(batch.t, batch.keyframe, [], gtsam.Values(), {}), kf)

    def _priors(self, kf: Keyframe, loose: bool) -> list[gtsam.NonlinearFactor]:
        """Priors on a keyframe from its last good marginals (or loose defaults)."""
        scale = 10.0 if loose else 1.0
        cx = kf.covariances.get("x", np.diag([1e-2] * 3 + [1.0] * 3)) * scale
        out = [gtsam.PriorFactorPose3(X(kf.index), kf.pose, F.gaussian(cx))]
        if self.imu is not None:
            cv = kf.covariances.get("v", np.eye(3) * 0.25) * scale
            cb = kf.covariances.get("b", np.diag([self.cfg.init_accel_bias_sigma**2] * 3
                                                 + [self.cfg.init_gyro_bias_sigma**2] * 3))
            out.append(gtsam.PriorFactorVector(V(kf.index), kf.velocity, F.gaussian(cv)))
            out.append(gtsam.PriorFactorConstantBias(B(kf.index), kf.bias, F.gaussian(cb)))
        for j, a in kf.alignment.items():
            ca = kf.covariances.get(f"a{j}")
            if ca is None:
                ca = np.diag([self.cfg.alignment_fixed_sigma**2] * 2
                             + [self.cfg.init_alignment_yaw_sigma**2]
                             + [self.cfg.init_alignment_position_sigma**2] * 3)
            out.append(gtsam.PriorFactorPose3(A(j, kf.index), a, F.gaussian(ca * scale)))
        for j in kf.gnss_bias:
            out.append(self._bias_prior(kf, j, scale))
        return out

    def _bias_prior(self, kf: Keyframe, j: int, scale: float = 1.0) -> gtsam.NonlinearFactor:
        """A prior on G(j, i) from its last marginal, else the stationary covariance."""
        cg = kf.covariances.get(f"g{j}")
        if cg is None:
            cg = self._bias_cov[j]
        return gtsam.PriorFactorPoint3(G(j, kf.index), -kf.gnss_bias[j], F.gaussian(cg * scale))

    def _window_graph(self):
        """Our copy of the window: last good values, priors on its oldest keyframe, factors."""
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        window = list(self.window)
        if not window:
            return graph, values, stamps
        first = window[0]
        for f in self._priors(first, loose=False):
            graph.add(f)
        for kf in window:
            self._insert_state(kf, values, stamps)
        for j, arm in self._arms.items():
            values.insert(L(j), point3=arm)
            graph.add(self._arm_prior(j))
        for kf in window[1:]:  # (the oldest one's antenna factors stay out, as its others)
            for j in kf.antenna:  # P = X * L: from the pose, not read back each update
                values.insert(P(j, kf.index), point3=kf.pose.transformFrom(self._arms[j]))
                stamps[P(j, kf.index)] = kf.t
            for kind, f in kf.factors:
                if kind == "gnss bias" and not values.exists(f.keys()[0]):
                    # Its step from a bias before the window: a prior stands in.
                    graph.add(self._bias_prior(kf, self._receiver_of(f.keys()[1])))
                    continue
                graph.add(f)
        return graph, values, stamps

    def _rebuildable(self, item: tuple, values: gtsam.Values) -> tuple:
        """A new bias's step from a bias the rebuilt window lacks becomes its prior."""
        kind, f, index = item
        if kind != "gnss bias" or values.exists(f.keys()[0]):
            return item
        bias = np.zeros(3)
        return ("gnss bias prior", gtsam.PriorFactorPoint3(
            f.keys()[1], bias, F.gaussian(self._bias_cov[self._receiver_of(f.keys()[1])])), index)

    def _receiver_of(self, key: int) -> int:
        return F.GNSS_BIAS_CHARS.index(chr(gtsam.Symbol(key).chr()))


class SmoothedHistory:
    """Keyframe index -> State, kept as rows of two float64 arrays (t, position, quaternion,
    velocity, angular velocity | the 6x6 pose covariance): ~410 bytes a keyframe, where a
    State of six arrays with its keyframe kept for it is ~2 kB. A fixed-lag run's one part
    that grows with the log."""

    _N = 1 + 3 + 4 + 3 + 3

    def __init__(self, sink: Callable[[State], None] | None = None) -> None:
        self._rows = array("d")
        self._covs = array("d")  # NaN: no covariance
        self._where = array("q")  # keyframe index -> row, -1: none
        self._count = 0
        # With a sink, states are handed to it in keyframe order instead of kept: memory
        # stays flat however long the log (graphloc run with keep_states=False).
        self._sink = sink
        self._next = 0  # the next keyframe index the sink is owed
        self._pending: dict[int, State] = {}

    def __len__(self) -> int:
        return self._count

    def __contains__(self, index: int) -> bool:
        if self._sink is not None:
            return 0 <= index < self._next or index in self._pending
        return 0 <= index < len(self._where) and self._where[index] >= 0

    def __setitem__(self, index: int, s: State) -> None:
        if index in self:
            raise KeyError(f"keyframe {index} is recorded already")
        if self._sink is not None:
            self._count += 1
            self._pending[index] = s
            while self._next in self._pending:
                self._sink(self._pending.pop(self._next))
                self._next += 1
            return
        if index >= len(self._where):
            self._where.extend([-1] * (index + 1 - len(self._where)))
        self._where[index] = self._count
        self._count += 1
        # As bytes: extending an array("d") from numpy arrays goes element by element.
        self._rows.frombytes(np.concatenate(([s.t], s.position, s.orientation,
                                             s.linear_velocity, s.angular_velocity)).tobytes())
        cov = s.pose_covariance
        if cov is None:
            self._covs.extend([math.nan] * 36)
        else:
            self._covs.frombytes(np.asarray(cov, dtype=float).tobytes())  # C order

    def __getitem__(self, index: int) -> State:
        if index not in self:
            raise KeyError(index)
        k = self._where[index]
        r = np.array(self._rows[k * self._N:(k + 1) * self._N])
        cov = np.array(self._covs[k * 36:(k + 1) * 36]).reshape(6, 6)
        return State(float(r[0]), r[1:4], r[4:8], r[8:11], r[11:14],
                     None if np.isnan(cov[0, 0]) else cov)

    def trajectory(self, order: Sequence[int]) -> Trajectory:
        """The states of the keyframes ``order`` names, in that order, as one Trajectory
        (pose covariances only if every one has them). Recorded in that order (the usual
        case), its arrays are views of the history's: call this last, after every state.
        With a sink: empty (the states went to the sink)."""
        if self._sink is not None:
            return Trajectory.empty()
        rows = np.frombuffer(self._rows, dtype=float).reshape(-1, self._N)
        covs = np.frombuffer(self._covs, dtype=float).reshape(-1, 6, 6)
        where = np.frombuffer(self._where, dtype=np.int64)[np.asarray(order, dtype=np.int64)]
        if not np.array_equal(where, np.arange(self._count)):
            rows, covs = rows[where], covs[where]
        return Trajectory(rows[:, 0], rows[:, 1:4], rows[:, 4:8], rows[:, 8:11], rows[:, 11:14],
                          None if np.isnan(covs[:, 0, 0]).any() else covs)


_IMU_MOTION = ("vroll", "vpitch", "vyaw", "ax", "ay", "az")


def _fuses_any(sensor: Sensor, fields: tuple[str, ...]) -> bool:
    return any(f in sensor.fused for f in fields)


def _copy_value(src: gtsam.Values, dst: gtsam.Values, key: int) -> None:
    """dst[key] = src[key], by the key's type (keywords name the overload)."""
    c = chr(gtsam.Symbol(key).chr())
    if c == "v":
        dst.insert(key, vector=src.atVector(key))
    elif c == "b":
        dst.insert(key, constant_bias=src.atConstantBias(key))
    elif c in F.POINT_CHARS:
        dst.insert(key, point3=src.atPoint3(key))
    else:
        dst.insert(key, pose3=src.atPose3(key))


def _without_cov(s: State) -> State:
    return State(s.t, s.position, s.orientation, s.linear_velocity, s.angular_velocity, None, None)
