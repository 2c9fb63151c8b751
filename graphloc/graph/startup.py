"""Start-up: the first keyframe, its initial state and priors.

Nothing reaches the solver until every variable of the first keyframe is determined: the
first IMU sample (gravity gives roll and pitch), a GNSS fix when GNSS is configured, and the
heading: the IMU's orientation when it is fused, else two GNSS fixes ``heading_baseline``
apart (the direction of travel, driving forwards). Until then measurements are buffered;
the first keyframe is made at the fix (or measurement) that completes them, with priors
from what was buffered.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass

import gtsam
import numpy as np

from graphloc.alignment import Track, track_heading, wrap
from graphloc.config import Config, ImuNoise, Sensor
from graphloc.graph import factors as F
from graphloc.graph.factors import B, V, X
from graphloc.graph.gnss import GnssReceivers
from graphloc.graph.inputs import GnssFix, Inputs, Orientation
from graphloc.graph.keyframes import Motion
from graphloc.graph.preintegration import (
    ImuPreintegrator,
    imu_params,
    imu_scatter,
    noise_from_messages,
    outage_params,
    roll_pitch_from_gravity,
)
from graphloc.graph.records import Keyframe, Kind, Update
from graphloc.measurements import Gnss, Imu, Measurement


@dataclass
class Start:
    """The first keyframe's update, and what the IMU preintegration uses from then on."""

    update: Update
    imu: ImuPreintegrator | None
    imu_noise: ImuNoise | None  # the noise read from the messages, if the config gave none
    z0: float  # the first keyframe's height (two_d_mode's plane)


class Initializer:
    """Holds what the first keyframe needs until it is all there, then makes it."""

    def __init__(self, config: Config, sensors: dict[str, Sensor], imu_sensor: Sensor | None,
                 heading_sensor: Sensor | None, aligned: dict[str, int], inputs: Inputs,
                 motion: Motion, gnss: GnssReceivers):
        self.config = config
        self.cfg = config.graph
        self.sensors = sensors
        self.imu_sensor = imu_sensor
        self.heading_sensor = heading_sensor
        self.gnss_configured = any(s.kind == "gnss" for s in config.sensors)
        self.aligned = aligned
        self.inputs = inputs
        self.motion = motion
        self.gnss = gnss
        self.track: Track | None = None  # the GNSS track heading the start-up used
        self._gravity: deque[tuple[float, np.ndarray]] = deque()
        # The last IMU samples (base_link rates, accelerations): their scatter.
        self._samples: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=300)
        self._imu_dts: list[float] = []
        self._fixes: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._last_imu: Imu | None = None
        self._arm: np.ndarray | None = None
        self._receiver: tuple[Sensor, int] | None = None

    def hold_imu(self, m: Imu, sensor: Sensor) -> None:
        if sensor is not self.imu_sensor or m.linear_acceleration is None \
                or m.angular_velocity is None:
            return
        if self._last_imu is not None and m.t > self._last_imu.t:
            self._imu_dts.append(m.t - self._last_imu.t)
            self._imu_dts = self._imu_dts[-200:]
        self._last_imu = m
        tf = self.inputs.mounts.of(sensor, m.frame_id)
        self._gravity.append((m.t, tf.rotation @ m.linear_acceleration))
        self._samples.append((tf.rotation @ m.angular_velocity,
                              tf.rotation @ m.linear_acceleration))
        while self._gravity and self._gravity[0][0] < m.t - self.cfg.gravity_window:
            self._gravity.popleft()

    def hold_fix(self, fix: GnssFix, sensor: Sensor) -> None:
        self._fixes.append((fix.t, fix.position, fix.cov))
        self._fixes = self._fixes[-50:]
        self._arm = fix.arm
        self._receiver = (sensor, fix.status)

    def start(self, m: Measurement) -> Start | None:
        """The first keyframe's update at ``m``, if everything it needs is there."""
        if self.imu_sensor is not None and not self._imu_dts:
            return None  # two IMU samples: a held sample and the IMU's rate
        if self.gnss_configured and not (isinstance(m, Gnss) and self._fixes
                                         and self._fixes[-1][0] == m.t):
            return None  # the first keyframe sits on a fix
        # Heading.
        yaw, yaw_sigma, rot_from_sensor = 0.0, self.cfg.init_yaw_sigma, None
        velocity, velocity_sigma = np.zeros(3), self.cfg.init_velocity_sigma
        name, orient = next(iter(self.motion.orientations.items()), (None, None))
        known = orient is not None and (name not in self.aligned
                                        or self.sensors[name].yaw_offset is not None)
        if orient is not None and orient.mask[2] and known:
            rot_from_sensor = orient
            if name in self.aligned:  # a heading source with a known offset to ENU
                src = self.sensors[name]
                assert src.yaw_offset is not None  # known: an aligned source's offset is given
                rot = gtsam.Rot3.Rz(src.yaw_offset).compose(orient.rotation)
                cov = orient.cov.copy()
                cov[2, 2] += src.yaw_offset_sigma**2
                rot_from_sensor = Orientation(orient.t, rot, cov, orient.mask)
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
            if self.motion.reversing():
                yaw = wrap(yaw + math.pi)
        elif self.heading_sensor is not None and orient is None:
            return None  # wait for the orientation
        return self._first_keyframe(m.t, yaw, yaw_sigma, rot_from_sensor, velocity,
                                    velocity_sigma)

    def _roll_pitch(self) -> np.ndarray:
        return np.array(roll_pitch_from_gravity(np.mean([g for _, g in self._gravity], 0)))

    def _first_keyframe(self, t: float, yaw: float, yaw_sigma: float,
                        rot_from_sensor: Orientation | None, velocity: np.ndarray,
                        velocity_sigma: float) -> Start:
        cfg = self.cfg
        # Orientation: the IMU's when fused, else gravity for roll/pitch and the given yaw.
        if rot_from_sensor is not None:
            rot, cov_rpy, mask = rot_from_sensor.rotation, rot_from_sensor.cov, \
                rot_from_sensor.mask
            rp = np.array([rot.roll(), rot.pitch()])
            yaw = rot.yaw()
            rp_sigma = math.sqrt(max(cov_rpy[0, 0], 1e-6)) if mask[0] else cfg.init_roll_pitch_sigma
            yaw_sigma = math.sqrt(max(cov_rpy[2, 2], 1e-6))
            if not (mask[0] and mask[1]) and self._gravity:
                rp = self._roll_pitch()
        elif self._gravity:
            rp = self._roll_pitch()
            rp_sigma = cfg.init_roll_pitch_sigma
        else:
            rp, rp_sigma = np.zeros(2), cfg.init_yaw_sigma
        rot = gtsam.Rot3.Ypr(yaw, rp[1], rp[0])
        first_fix = None
        if self.gnss_configured:
            _, antenna, fix_cov = self._fixes[-1]
            arm, receiver = self._arm, self._receiver
            assert arm is not None and receiver is not None  # held with the fixes (hold_fix)
            position = antenna - rot.matrix() @ arm
            # The fix itself goes in as a GNSS factor (with its lever arm, so a yaw error at
            # start-up is not frozen into the position); the prior only keeps it bounded.
            sensor, status = receiver
            first_fix = (sensor, self.gnss.receiver(sensor, status), antenna, fix_cov, arm)
            pos_cov = fix_cov + np.eye(3) * (1.0 + float(np.dot(arm, arm)))
        else:
            position, pos_cov = np.zeros(3), np.eye(3) * cfg.init_position_sigma**2
        z_sigma = None  # the height's prior about z = 0, where it has one
        if self.config.two_d_mode:  # as robot_localization's two_d_mode
            z_sigma = cfg.planar_z_sigma
        elif first_fix is not None and not _measures_height(self.config):
            # The fixes' height left unfused (zero_altitude), and no other absolute one: it
            # starts at the world's origin, as the EKF's does, and is dead-reckoned from
            # there. (Left free, the online height strayed 141 m in husky_bag1's first 100 s.)
            z_sigma = cfg.init_position_sigma
        if z_sigma is not None:
            position = np.array([position[0], position[1], 0.0])
            pos_cov = np.array(pos_cov, dtype=float)
            pos_cov[2, :] = 0.0
            pos_cov[:, 2] = 0.0
            pos_cov[2, 2] = z_sigma**2
        pose = gtsam.Pose3(rot, position)
        z0 = float(position[2])
        # Prior covariance in GTSAM's body tangent (rotation, translation).
        cov = np.zeros((6, 6))
        cov[:3, :3] = np.diag([rp_sigma**2, rp_sigma**2, yaw_sigma**2])
        cov[3:, 3:] = rot.matrix().T @ pos_cov @ rot.matrix()
        kf = Keyframe(0, t, pose, velocity, gtsam.imuBias.ConstantBias(), np.zeros(3))
        update = Update(t, kf, new_timestamps={X(0): t})
        update.new_values.insert(X(0), pose)
        update.add(Kind.PRIOR, gtsam.PriorFactorPose3(X(0), pose, F.gaussian(cov)), 0)
        if first_fix is not None:
            sensor, j, antenna, fix_cov, arm = first_fix
            update.add(*self.gnss.fix_factor(sensor, j, kf, antenna, fix_cov, arm, update), 0)
        imu, imu_noise = None, None
        if self.imu_sensor is not None:
            imu, imu_noise, velocity = self._imu(t, rot, velocity)
            kf.velocity = velocity
            update.new_values.insert(V(0), velocity)
            update.new_values.insert(B(0), gtsam.imuBias.ConstantBias())
            update.new_timestamps.update({V(0): t, B(0): t})
            update.add(Kind.PRIOR, gtsam.PriorFactorVector(
                V(0), velocity, gtsam.noiseModel.Isotropic.Sigma(3, velocity_sigma)), 0)
            bias_sigmas = np.array([cfg.init_accel_bias_sigma] * 3 + [cfg.init_gyro_bias_sigma] * 3)
            update.add(Kind.PRIOR, gtsam.PriorFactorConstantBias(
                B(0), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(bias_sigmas)),
                0)
        for twist in self.motion.twists.values():
            twist.t = t
            twist.reset()
        for ack in self.motion.ackermanns.values():
            ack.t = t
            ack.reset()
        return Start(update, imu, imu_noise, z0)

    def _imu(self, t: float, rot: gtsam.Rot3, velocity: np.ndarray
             ) -> tuple[ImuPreintegrator, ImuNoise | None, np.ndarray]:
        """The IMU preintegrator from the held samples (its rate, noise, the last sample),
        and the start-up velocity (the held odometry's, if nothing else gave one)."""
        sensor, last = self.imu_sensor, self._last_imu
        # Called with an IMU configured, once start() has its samples (hold_imu keeps only
        # those with both an acceleration and a rate).
        assert sensor is not None and last is not None
        acc, gyro = last.linear_acceleration, last.angular_velocity
        assert acc is not None and gyro is not None
        noise, measured = sensor.imu_noise, None
        if "imu_noise" not in sensor.model_fields_set and self._imu_dts:
            # The configuration says nothing: the message's per-sample variances.
            rate = 1.0 / statistics.median(self._imu_dts)
            scatter = imu_scatter(np.array([w for w, _ in self._samples]),
                                  np.array([a for _, a in self._samples]))
            noise = noise_from_messages(noise, last.angular_velocity_covariance,
                                        last.linear_acceleration_covariance, rate,
                                        self.cfg.message_imu_noise_scale, scatter,
                                        self.cfg.measured_imu_noise_scale)
            measured = noise
        tf = self.inputs.mounts.of(sensor, last.frame_id)
        lat = self.cfg.earth_rotation_latitude
        if lat is None and self.config.datum is not None:
            lat = self.config.datum.latitude
        # Samples are moved into base_link by the preintegrator (lever arm with the
        # angular-acceleration term), so GTSAM sees a body-frame IMU.
        params = imu_params(noise, sensor.gravity, None, lat)
        held = outage_params(noise, sensor.gravity, lat,
                             self.cfg.imu_outage_accel_sigma, self.cfg.imu_outage_gyro_sigma)
        dt = statistics.median(self._imu_dts) if self._imu_dts else 0.01
        imu = ImuPreintegrator(params, held, tf.rotation, tf.translation,
                               max(self.cfg.imu_max_hold_samples * dt, 1e-3), dt)
        imu.hold(last.t, acc, gyro)
        imu.t = t
        imu.reset(gtsam.imuBias.ConstantBias())
        if not np.any(velocity) and self.motion.twists:
            tw = next(iter(self.motion.twists.values()))
            if tw.xi is not None:
                velocity = rot.matrix() @ tw.xi[3:]
        return imu, measured, velocity


def _measures_height(config: Config) -> bool:
    """Whether a sensor measures an absolute height: a GNSS fix's, a pose's (a differential
    one only measures its changes)."""
    return any(s.kind in ("gnss", "pose", "odometry") and not s.differential
               and "z" in s.fused for s in config.sensors)
