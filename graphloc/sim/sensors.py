"""Sensor models: what GNSS, IMUs and the chassis report while the vehicle drives.

Each model samples the ground truth (``vehicle.Truth``) at its rate, as its spec
(``sim.specs``) says, and returns plain numpy arrays; ``sim.run`` turns them into messages.
Noise comes from a numpy Generator, so the same seed gives the same readings. Times in the
specs (dropout windows, multipath) are seconds from the start of the simulation.

- GNSS: antenna position (lever arm included) + white noise + a first-order Gauss-Markov
  bias (the slowly wandering error of a code receiver) + multipath jumps, in local ENU, then
  latitude/longitude/altitude about the datum. The message covariance is the error's
  stationary variance (white + bias); multipath is not in it, as a receiver would not know.
- IMU: specific force f = a - g at the IMU (lever-arm terms a + alpha x r + w x (w x r)
  included) and angular velocity, both rotated into the IMU frame, plus white noise and a
  random-walk bias (Kalibr/GTSAM densities); optionally a noisy orientation.
- Chassis: wheel speed and steering angle with a scale error, an offset, white noise and
  quantization, reported as ackermann_msgs/AckermannDriveStamped and as nav_msgs/Odometry
  (body twist from the bicycle model; pose dead-reckoned from the noisy readings, as a real
  chassis controller does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from graphloc import kinematics
from graphloc.config import Datum
from graphloc.frames import matrix_to_quat
from graphloc.geodetic import LocalTangentPlane
from graphloc.sim.specs import (  # noqa: F401 - the specs, importable from here too
    ChassisSpec,
    GnssSpec,
    ImuSpec,
    Mount,
    Multipath,
    SensorSpec,
    Window,
)
from graphloc.sim.vehicle import Truth

# --- sampling --------------------------------------------------------------------------


def sample_indices(truth: Truth, rate: float) -> np.ndarray:
    """Indices of the truth steps at which a sensor of ``rate`` Hz samples."""
    step = round(truth.rate / rate)
    return np.arange(0, len(truth), step)


def keep_mask(t: np.ndarray, dropouts: tuple[Window, ...]) -> np.ndarray:
    """True where a sample at ``t`` (s from the start) is outside every dropout window."""
    keep = np.ones(len(t), dtype=bool)
    for w in dropouts:
        keep &= ~((t >= w.start - 1e-9) & (t < w.end - 1e-9))
    return keep


def gauss_markov(n: int, dt: float, stddev: float, tau: float,
                 rng: np.random.Generator) -> np.ndarray:
    """First-order Gauss-Markov sequence with stationary ``stddev`` and time constant ``tau``.

    b[k+1] = phi b[k] + sqrt(1 - phi^2) stddev w[k], phi = exp(-dt / tau); b[0] is drawn
    from the stationary distribution.
    """
    out = np.empty(n)
    if n == 0:
        return out
    phi = math.exp(-dt / tau)
    w = rng.standard_normal(n) * stddev
    w[1:] *= math.sqrt(1.0 - phi * phi)
    b = w[0]
    out[0] = b
    for i in range(1, n):
        b = phi * b + w[i]
        out[i] = b
    return out


def random_walk(n: int, dt: float, density: float, start: np.ndarray,
                rng: np.random.Generator) -> np.ndarray:
    """(n, 3) random walk from ``start`` with ``density`` (units/sqrt(Hz) of its rate)."""
    steps = rng.standard_normal((n, 3)) * (density * math.sqrt(dt))
    steps[0] = 0.0
    return np.asarray(start, dtype=float) + np.cumsum(steps, axis=0)


def _yaw_matrices(yaw: np.ndarray) -> np.ndarray:
    """(N, 3, 3) world <- base_link for planar motion."""
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.zeros((len(yaw), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


def _quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (N, 4) or (4,) quaternions (x, y, z, w)."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def _rotation_vector_quat(v: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions of (N, 3) rotation vectors (exact exponential map)."""
    angle = np.linalg.norm(v, axis=1)
    half = 0.5 * angle
    # sin(half)/angle -> 1/2 as angle -> 0
    k = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 0, angle, 1.0), 0.5)
    return np.column_stack([v * k[:, None], np.cos(half)])


# --- GNSS --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class GnssData:
    t: np.ndarray  # (M,) s from the start
    latitude: np.ndarray
    longitude: np.ndarray
    altitude: np.ndarray
    enu: np.ndarray  # (M, 3) the reported position in local ENU
    antenna: np.ndarray  # (M, 3) the true antenna position
    multipath: np.ndarray  # (M,) bool, a reflection is active
    covariance: np.ndarray  # (3, 3), ENU, m^2
    status: np.ndarray  # (M,) NavSatStatus; -1 (NO_FIX, position NaN) in dropouts if asked

    @property
    def fix(self) -> np.ndarray:
        return self.status >= 0


def multipath_offsets(t: np.ndarray, spec: Multipath, rng: np.random.Generator) -> np.ndarray:
    """(M, 3) horizontal multipath offsets at times ``t`` (zero outside the events)."""
    out = np.zeros((len(t), 3))
    if len(t) == 0:
        return out
    start, end = float(t[0]), float(t[-1])
    at = start + rng.exponential(60.0 / spec.per_minute)
    while at <= end:
        length = rng.uniform(*spec.duration)
        size = rng.uniform(*spec.jump)
        heading = rng.uniform(0.0, 2.0 * math.pi)
        inside = (t >= at) & (t < at + length)
        out[inside] = (size * math.cos(heading), size * math.sin(heading), 0.0)
        at += length + rng.exponential(60.0 / spec.per_minute)
    return out


def simulate_gnss(truth: Truth, spec: GnssSpec, datum: Datum,
                  rng: np.random.Generator) -> GnssData:
    idx = sample_indices(truth, spec.rate)
    t = truth.t[idx]
    dt = 1.0 / spec.rate
    lever = np.asarray(spec.mount.translation, dtype=float)
    antenna = truth.position[idx] + _yaw_matrices(truth.yaw[idx]) @ lever
    n = len(idx)
    sig = np.array([spec.horizontal_stddev, spec.horizontal_stddev, spec.vertical_stddev])
    white = rng.standard_normal((n, 3)) * sig
    bias_sig = (spec.bias_horizontal_stddev, spec.bias_horizontal_stddev,
                spec.bias_vertical_stddev)
    bias = np.column_stack(
        [gauss_markov(n, dt, s, spec.bias_time_constant, rng) for s in bias_sig]
    )
    jumps = (multipath_offsets(t, spec.multipath, rng) if spec.multipath is not None
             else np.zeros((n, 3)))
    enu = antenna + white + bias + jumps
    keep = keep_mask(t, spec.dropouts)
    status = np.full(n, spec.status, dtype=int)
    if spec.dropout_reports == "no_fix":
        # A receiver without a fix still publishes: status NO_FIX, no position.
        status[~keep] = -1
        enu[~keep] = np.nan
        keep[:] = True
    geo = LocalTangentPlane(datum).to_geodetic(enu[keep]).reshape(-1, 3)
    return GnssData(
        t=t[keep],
        latitude=geo[:, 0],
        longitude=geo[:, 1],
        altitude=geo[:, 2],
        enu=enu[keep],
        antenna=antenna[keep],
        multipath=np.any(jumps != 0.0, axis=1)[keep],
        covariance=np.diag(spec.variance),
        status=status[keep],
    )


# --- IMU ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ImuData:
    t: np.ndarray  # (M,)
    angular_velocity: np.ndarray  # (M, 3) rad/s, IMU frame
    linear_acceleration: np.ndarray  # (M, 3) m/s^2, specific force, IMU frame
    orientation: np.ndarray | None  # (M, 4) world <- IMU, (x, y, z, w)
    gyro_bias: np.ndarray  # (M, 3) the true biases
    accel_bias: np.ndarray
    angular_velocity_covariance: np.ndarray  # (3, 3)
    linear_acceleration_covariance: np.ndarray
    orientation_covariance: np.ndarray | None


def imu_true(truth: Truth, mount: Mount, gravity: float) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free (angular velocity, specific force) in the IMU frame at every truth step."""
    r = np.asarray(mount.translation, dtype=float)
    w = np.column_stack([0.0 * truth.t, 0.0 * truth.t, truth.yaw_rate])
    alpha = truth.angular_acceleration()
    accel = truth.body_acceleration() + np.cross(alpha, r) + np.cross(w, np.cross(w, r))
    # Specific force: what an accelerometer at rest on flat ground reads is +g upwards.
    force = accel + np.array([0.0, 0.0, gravity])
    rot = mount.rotation  # base_link <- imu; row vectors times R = R^T applied to each
    return w @ rot, force @ rot


def simulate_imu(truth: Truth, spec: ImuSpec, rng: np.random.Generator) -> ImuData:
    idx = sample_indices(truth, spec.rate)
    t = truth.t[idx]
    n = len(idx)
    dt = 1.0 / spec.rate
    gyro_true, force_true = imu_true(truth, spec.mount, spec.gravity)
    gyro_sd = spec.gyro_noise_density * math.sqrt(spec.rate)  # discrete white noise
    accel_sd = spec.accel_noise_density * math.sqrt(spec.rate)
    gyro_bias = random_walk(n, dt, spec.gyro_bias_random_walk, np.array(spec.gyro_bias), rng)
    accel_bias = random_walk(n, dt, spec.accel_bias_random_walk, np.array(spec.accel_bias),
                             rng)
    gyro = gyro_true[idx] + gyro_bias + rng.standard_normal((n, 3)) * gyro_sd
    accel = force_true[idx] + accel_bias + rng.standard_normal((n, 3)) * accel_sd
    orientation = orientation_cov = None
    if spec.orientation:
        yaw = truth.yaw[idx] - math.radians(spec.orientation_yaw_offset_deg)
        q_wb = np.column_stack([0.0 * yaw, 0.0 * yaw, np.sin(yaw / 2), np.cos(yaw / 2)])
        q_bi = matrix_to_quat(spec.mount.rotation)
        sd = np.radians(spec.orientation_stddev_deg)
        noise = _rotation_vector_quat(rng.standard_normal((n, 3)) * sd)
        orientation = _quat_multiply(_quat_multiply(q_wb, q_bi), noise)
        orientation_cov = np.diag(sd**2)
    keep = keep_mask(t, spec.dropouts)
    return ImuData(
        t=t[keep],
        angular_velocity=gyro[keep],
        linear_acceleration=accel[keep],
        orientation=None if orientation is None else orientation[keep],
        gyro_bias=gyro_bias[keep],
        accel_bias=accel_bias[keep],
        angular_velocity_covariance=np.eye(3) * gyro_sd**2,
        linear_acceleration_covariance=np.eye(3) * accel_sd**2,
        orientation_covariance=orientation_cov,
    )


# --- chassis -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ChassisData:
    t: np.ndarray  # (M,)
    speed: np.ndarray  # (M,) reported rear-axle speed, m/s
    steering: np.ndarray  # (M,) reported steering angle, rad
    position: np.ndarray  # (M, 3) dead-reckoned pose in the odom frame
    yaw: np.ndarray  # (M,)
    twist: np.ndarray  # (M, 3) vx, vy, yaw rate from the reported speed and steering
    twist_covariance: np.ndarray  # (M, 6, 6)
    pose_covariance: np.ndarray  # (6, 6)


def _quantize(x: np.ndarray, quantum: float) -> np.ndarray:
    return np.round(x / quantum) * quantum if quantum > 0 else x


def simulate_chassis(truth: Truth, spec: ChassisSpec, rng: np.random.Generator) -> ChassisData:
    idx = sample_indices(truth, spec.rate)
    t = truth.t[idx]
    n = len(idx)
    dt = 1.0 / spec.rate
    L = truth.wheelbase  # noqa: N806 - the field's own symbol
    wheel = truth.wheel_speed[idx]
    noise = rng.standard_normal(n) * spec.speed_stddev
    if not spec.noise_at_rest:
        noise[wheel == 0.0] = 0.0  # encoders do not tick at standstill
    speed = _quantize((1.0 + spec.speed_scale_error) * wheel + noise, spec.speed_quantum)
    steering = truth.steering[idx] + math.radians(spec.steering_offset_deg)
    steering = _quantize(steering + rng.standard_normal(n) * spec.steering_stddev,
                         math.radians(spec.steering_quantum_deg))
    # The AckermannDrive fields are float32: every consumer sees these values.
    speed = speed.astype(np.float32).astype(float)
    steering = steering.astype(np.float32).astype(float)

    twist = np.zeros((n, 3))
    twist_cov = np.zeros((n, 6, 6))
    poses = np.zeros((n, 3))
    pose = np.zeros(3)  # a chassis starts its odom frame where it is switched on
    # A floor on every twist variance: vz, roll and pitch rates are known zero on flat
    # ground but not exactly, and the yaw rate's propagated variance is 0 at standstill.
    small = 1e-6
    lateral_var = spec.lateral_stddev**2
    cov_flat = twist_cov.reshape(n, 36)
    vx_vy_wz = np.array([[0, 1, 5], [6, 7, 11], [30, 31, 35]]).ravel()  # in the 6x6
    cov_flat[:, [14, 21, 28]] = small
    floor = np.eye(3) * small
    speed_var, steering_var = spec.speed_variance, spec.steering_variance
    for i, (v, d) in enumerate(zip(speed.tolist(), steering.tolist(), strict=True)):
        twist[i] = (v, 0.0, kinematics.yaw_rate(v, d, L))
        c = kinematics.body_twist_covariance(v, d, L, speed_var, steering_var, lateral_var)
        cov_flat[i, vx_vy_wz] = (c + floor).ravel()
        poses[i] = pose
        pose = kinematics.integrate(pose, v, d, L, dt)
    keep = keep_mask(t, spec.dropouts)
    return ChassisData(
        t=t[keep],
        speed=speed[keep],
        steering=steering[keep],
        position=np.column_stack([poses[keep, :2], np.zeros(int(keep.sum()))]),
        yaw=poses[keep, 2],
        twist=twist[keep],
        twist_covariance=twist_cov[keep],
        pose_covariance=np.diag(spec.pose_variance),
    )
