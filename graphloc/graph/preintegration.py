"""What happens between two keyframes: IMU preintegration and odometry increments.

Every input is held constant from its stamp until the next sample (zero-order hold), so an
interval can be split at any time: at a keyframe, or at a GNSS fix between IMU samples.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from graphloc import kinematics
from graphloc.config import ImuNoise

# ---------------------------------------------------------------------------------------
# IMU


EARTH_RATE = 7.2921150e-5  # rad/s


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors, as np.cross computes it (the same products, the same
    order), without its ~15 us of axis handling: three calls a sample at IMU rate."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def imu_params(
    noise: ImuNoise, gravity: float, body_p_sensor: gtsam.Pose3 | None,
    latitude: float | None = None,
) -> gtsam.PreintegrationCombinedParams:
    """Continuous-time noise densities and bias random walks; gravity along -z (ENU)."""
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(gravity)
    p.setAccelerometerCovariance(np.eye(3) * noise.accel_noise_density**2)
    p.setGyroscopeCovariance(np.eye(3) * noise.gyro_noise_density**2)
    p.setIntegrationCovariance(np.eye(3) * 1e-8)
    p.setBiasAccCovariance(np.eye(3) * noise.accel_bias_random_walk**2)
    p.setBiasOmegaCovariance(np.eye(3) * noise.gyro_bias_random_walk**2)
    if body_p_sensor is not None:
        p.setBodyPSensor(body_p_sensor)
    if latitude is not None:
        # Earth's rotation in the local ENU frame: a real gyroscope measures it.
        phi = math.radians(latitude)
        p.setOmegaCoriolis(EARTH_RATE * np.array([0.0, math.cos(phi), math.sin(phi)]))
    return p


def outage_params(
    noise: ImuNoise, gravity: float, latitude: float | None, accel_sigma: float,
    gyro_sigmas: tuple[float, float, float],
) -> gtsam.PreintegrationCombinedParams:
    """The noise of a held sample standing in for a silent IMU (base_link axes): white
    densities (m/s^2 and rad/s per sqrt(Hz)) of how far the vehicle's acceleration and its
    roll, pitch and yaw rates stray from their last values, never below the IMU's own.
    The bias random walks are the IMU's."""
    held = noise.model_copy(update={
        "accel_noise_density": max(accel_sigma, noise.accel_noise_density)})
    p = imu_params(held, gravity, None, latitude)
    p.setGyroscopeCovariance(np.diag(np.maximum(gyro_sigmas, noise.gyro_noise_density) ** 2))
    return p


def noise_from_messages(
    noise: ImuNoise, gyro_cov: np.ndarray | None, accel_cov: np.ndarray | None, rate: float,
    scale: float = 1.0, scatter: tuple[float, float] | None = None,
    white_scale: float | None = None,
) -> ImuNoise:
    """Noise densities from per-sample message variances: density = sigma / sqrt(rate).

    ``scale`` multiplies densities and bias random walks alike: a message's variance is the
    white noise only, and an IMU whose configuration gives no noise is rarely a good one
    (vibration, misalignment, scale errors are not in it).

    ``scatter``: the per-sample sigmas (gyro rad/s, accel m/s^2) the samples themselves
    show (imu_scatter). Given, each white density is the larger of the message's and the
    measured sigma, times ``white_scale`` instead of ``scale``: a message's variance can
    be far from the sensor's (husky_bag1: the gyro's yaw axis scatters 0.008 rad/s where
    the message says 0.02, the accelerometer 0.35-0.57 m/s^2 where it says 0.098), and a
    blanket factor of ten on the gyro made its heading worthless through a GNSS gap.
    """
    update = {
        "accel_bias_random_walk": noise.accel_bias_random_walk * scale,
        "gyro_bias_random_walk": noise.gyro_bias_random_walk * scale,
        "accel_noise_density": noise.accel_noise_density * scale,
        "gyro_noise_density": noise.gyro_noise_density * scale,
    }
    white = scale
    measured = (0.0, 0.0)
    if scatter is not None and white_scale is not None:
        white, measured = white_scale, scatter
    if gyro_cov is not None and np.trace(gyro_cov) > 0:
        sigma = max(math.sqrt(float(np.max(np.diag(gyro_cov)))), measured[0])
        update["gyro_noise_density"] = white * sigma / math.sqrt(rate)
    if accel_cov is not None and np.trace(accel_cov) > 0:
        sigma = max(math.sqrt(float(np.max(np.diag(accel_cov)))), measured[1])
        update["accel_noise_density"] = white * sigma / math.sqrt(rate)
    return noise.model_copy(update=update)


def imu_scatter(rates: np.ndarray, accels: np.ndarray) -> tuple[float, float] | None:
    """Per-sample white-noise sigmas (gyro, accel: the largest axis) from consecutive
    samples: second differences cancel any motion smooth over three samples, and
    std(x[k+1] - 2 x[k] + x[k-1]) = sqrt(6) sigma for white noise. None below 20 samples."""
    if len(rates) < 20 or len(accels) < 20:
        return None

    def sigma(x: np.ndarray) -> float:
        d2 = x[2:] - 2.0 * x[1:-1] + x[:-2]
        return float(np.max(np.std(d2, axis=0)) / math.sqrt(6.0))

    return sigma(np.asarray(rates)), sigma(np.asarray(accels))


def roll_pitch_from_gravity(mean_specific_force_body: np.ndarray) -> tuple[float, float]:
    """At rest the accelerometer reads +g along the body's up axis: roll and pitch from it."""
    fx, fy, fz = mean_specific_force_body
    return math.atan2(fy, fz), math.atan2(-fx, math.hypot(fy, fz))


class ImuPreintegrator:
    """Preintegrated combined IMU measurements since the last keyframe, with a held sample.

    Samples are moved into base_link here rather than by GTSAM's body_P_sensor, whose
    lever-arm correction keeps the centripetal term w x (w x r) but drops the angular
    acceleration's, dw/dt x r (on a car with the IMU 1.2 m ahead of the rear axle that is
    metres of drift through every curve entry): f_b = R f_s - dw/dt x r - w x (w x r),
    with dw/dt the difference of successive gyro samples (its integral telescopes, so the
    differenced noise never accumulates).

    A held sample is integrated into ``pim`` at most ``max_hold`` past its stamp. After that
    the IMU is silent: the sample is still held (a car goes on as it went), but into
    ``outage``, whose noise densities (``outage_params``) say how little that is worth, so
    the other sensors decide what happened. The smoother cuts a keyframe where the IMU falls
    silent (``falls_silent``), so one interval's factor is either measured or held. A held
    sample is integrated in steps of the IMU's ``period``: one long step would integrate a
    turning car's arc in its start frame (0.5 m off after 1.6 s at 8 m/s and 0.3 rad/s).
    ``t`` is the time covered up to; ``t_sample`` the held sample's stamp.
    """

    def __init__(self, params: gtsam.PreintegrationCombinedParams,
                 outage_params: gtsam.PreintegrationCombinedParams,
                 rotation: np.ndarray | None = None, lever_arm: np.ndarray | None = None,
                 max_hold: float = math.inf, period: float = 0.01):
        self.pim = gtsam.PreintegratedCombinedMeasurements(params, gtsam.imuBias.ConstantBias())
        self.outage = gtsam.PreintegratedCombinedMeasurements(outage_params,
                                                              gtsam.imuBias.ConstantBias())
        self.held = False  # this interval's factor is the outage's
        self.rotation = None if rotation is None or np.allclose(rotation, np.eye(3)) else \
            np.asarray(rotation, float)
        self.arm = None if lever_arm is None or np.allclose(lever_arm, 0.0) else \
            np.asarray(lever_arm, float)
        self.max_hold = max_hold
        self.period = period
        self.t: float | None = None  # time integrated up to
        self.t_sample: float | None = None
        self.acc: np.ndarray | None = None
        self.gyro: np.ndarray | None = None  # base_link
        self._params = (params, outage_params, rotation, lever_arm)
        # With ``record`` (a live node that does not wait for the IMU: keyframes.Motion),
        # the interval's start and its samples as they came, to replay it (replayed).
        self.record = False
        self.bias = gtsam.imuBias.ConstantBias()
        self._start: tuple = (None, None, None, None)
        self.samples: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.cuts: list[float] = []  # the times integrated to (other sensors' stamps)

    def to_body(self, t: float, acc: np.ndarray, gyro: np.ndarray):
        if self.rotation is not None:
            acc, gyro = self.rotation @ acc, self.rotation @ gyro
        if self.arm is not None:
            acc = acc - cross(gyro, cross(gyro, self.arm))
            if self.gyro is not None and self.t_sample is not None and \
                    0.0 < t - self.t_sample <= self.max_hold:
                acc = acc - cross((gyro - self.gyro) / (t - self.t_sample), self.arm)
        return acc, gyro

    def hold(self, t: float, acc: np.ndarray, gyro: np.ndarray) -> None:
        """A new sample: integrate the previous one up to ``t``, then hold this one."""
        if self.record:
            self.samples.append((t, acc, gyro))
        self._integrate_to(t)  # (a sample's own stamp is no cut: replayed holds it there)
        self.acc, self.gyro = self.to_body(t, acc, gyro)
        self.t = t
        self.t_sample = t

    def integrate_to(self, t: float) -> None:
        if self.record:
            self.cuts.append(t)
        self._integrate_to(t)

    def _integrate_to(self, t: float) -> None:
        if self.acc is None or self.t is None or t <= self.t:
            return
        assert self.gyro is not None and self.t_sample is not None  # held with acc
        end = min(t, self.t_sample + self.max_hold)
        if end > self.t:
            if self.held:  # an interval that was held once stays held to its keyframe
                self._hold(end - self.t)
            else:
                self.pim.integrateMeasurement(self.acc, self.gyro, end - self.t)
            self.t = end
        if t > self.t:
            if not self.held and self.pim.deltaTij() > 0:
                # No keyframe was cut where the IMU fell silent (too close to the last
                # one): the interval's few measured samples are taken as held too.
                self._hold(self.pim.deltaTij())
            self._hold(t - self.t)
            self.held = True
            self.t = t

    def _hold(self, duration: float) -> None:
        """The held sample into the outage's preintegration, in steps of one period."""
        assert self.acc is not None and self.gyro is not None  # integrate_to's held sample
        n = max(1, math.ceil(duration / self.period - 1e-9))
        for _ in range(n):
            self.outage.integrateMeasurement(self.acc, self.gyro, duration / n)

    def falls_silent(self, t: float) -> float | None:
        """The stamp inside (covered, t) where the held sample stops being a measurement,
        if there is one."""
        if self.acc is None or self.t is None:
            return None
        assert self.t_sample is not None  # held with acc
        silent = self.t_sample + self.max_hold
        return silent if self.t < silent < t else None

    def returns(self, t: float) -> bool:
        """Is a sample at ``t`` the first after an outage (longer than ``max_hold``)?"""
        return self.t_sample is not None and t - self.t_sample > self.max_hold + 1e-9

    @property
    def current(self) -> gtsam.PreintegratedCombinedMeasurements:
        """This interval's preintegration: the held one if the IMU was silent in it."""
        return self.outage if self.held else self.pim

    def reset(self, bias: gtsam.imuBias.ConstantBias) -> None:
        self.pim.resetIntegrationAndSetBias(bias)
        self.outage.resetIntegrationAndSetBias(bias)
        self.held = False
        self.bias = bias
        self._start = (self.t, self.t_sample, self.acc, self.gyro)
        self.samples, self.cuts = [], []

    def split(self) -> ImuPreintegrator:
        """The next interval's, from the time covered, holding this one's sample; this one
        stays as it is, to be replayed when its late samples have landed."""
        return self._sibling(self.t, self.t_sample, self.acc, self.gyro)

    def _sibling(self, t, t_sample, acc, gyro) -> ImuPreintegrator:  # noqa: ANN001
        """A preintegrator like this one, its interval starting at ``t`` holding the sample
        (``t_sample``, body ``acc``, ``gyro``), with this one's bias."""
        out = ImuPreintegrator(*self._params, max_hold=self.max_hold, period=self.period)
        out.record = self.record
        out.t, out.t_sample, out.acc, out.gyro = t, t_sample, acc, gyro
        out.reset(self.bias)
        return out

    def replayed(self, late: list[tuple[float, np.ndarray, np.ndarray]], until: float,
                 held: tuple[float, np.ndarray, np.ndarray] | None = None
                 ) -> ImuPreintegrator:
        """This interval as it would have been with every sample in stamp order: from its
        start (holding ``held``, (stamp, body acc, body gyro), instead of the sample it
        started with, when given), its samples and the ``late`` ones (raw, as hold takes
        them) and its cuts (a held sample's integration split where other sensors' stamps
        split it), covered up to ``until``."""
        start, *first = self._start
        out = self._sibling(start, *(held if held is not None else first))
        # (A cut and a sample at one stamp: the cut first, as hold() integrates to it.)
        events: list[tuple[float, int, tuple | None]] = [(t, 0, None) for t in self.cuts]
        events += [(s[0], 1, s) for s in self.samples + late]
        for t, _, sample in sorted(events, key=lambda e: (e[0], e[1])):
            if sample is None:
                out.integrate_to(t)
            else:
                out.hold(*sample)
        out.integrate_to(until)
        return out

    def held_sample(self) -> tuple[float, np.ndarray, np.ndarray]:
        """The sample held now: (stamp, body acc, body gyro)."""
        assert self.t_sample is not None and self.acc is not None and self.gyro is not None
        return self.t_sample, self.acc, self.gyro

    @property
    def dt(self) -> float:
        return self.current.deltaTij()


# ---------------------------------------------------------------------------------------
# Body twist (odometry, twist messages) -> relative pose


def _small_adjoint_propagation(step: gtsam.Pose3, cov: np.ndarray, step_cov: np.ndarray):
    """Right-perturbation covariance of T * step: Ad(step^-1) cov Ad(step^-1)^T + step_cov."""
    ad = step.inverse().AdjointMap()
    return ad @ cov @ ad.T + step_cov


class TwistIntegrator:
    """Integrates a held body twist (base_link) into a Pose3 increment and its covariance.

    ``cov`` of a sample is the 6x6 twist covariance in GTSAM order (angular, linear). Each
    sample's error is taken as independent of the others, as kinematics.preintegrate does,
    but as one error over the whole time it is held: cutting a held sample at other
    sensors' stamps (a 30 Hz IMU cuts a 10 Hz odometry sample in three) leaves the mean as
    it was and must leave the variance too (three pieces of dt/3 summed as independent
    would claim a third of it). The run of the held sample since its last cut is kept
    pending and integrated in one step when it ends (a new sample, a keyframe).
    """

    def __init__(self) -> None:
        self.t: float | None = None
        self.xi: np.ndarray | None = None  # (wx, wy, wz, vx, vy, vz)
        self.xi_cov: np.ndarray | None = None
        self.reset()

    def reset(self) -> None:
        self._increment = gtsam.Pose3()
        self._cov = np.zeros((6, 6))
        self._pending = 0.0  # s of the held sample not yet integrated
        self.duration = 0.0

    @property
    def increment(self) -> gtsam.Pose3:
        if self._pending == 0.0:
            return self._increment
        assert self.xi is not None  # only a held twist makes time pending
        return self._increment.compose(gtsam.Pose3.Expmap(self.xi * self._pending))

    @property
    def cov(self) -> np.ndarray:
        if self._pending == 0.0:
            return self._cov
        assert self.xi is not None and self.xi_cov is not None  # as in increment
        step = gtsam.Pose3.Expmap(self.xi * self._pending)
        return _small_adjoint_propagation(step, self._cov, self.xi_cov * self._pending**2)

    def _flush(self) -> None:
        if self._pending > 0.0:
            self._increment, self._cov = self.increment, self.cov
            self._pending = 0.0

    def hold(self, t: float, xi: np.ndarray, xi_cov: np.ndarray) -> None:
        self.integrate_to(t)
        self._flush()
        self.t = t
        self.xi, self.xi_cov = xi, xi_cov

    def integrate_to(self, t: float) -> None:
        if self.xi is not None and self.t is not None and t > self.t:
            self._pending += t - self.t
            self.duration += t - self.t
        if self.t is None or t > self.t:
            self.t = t


class AckermannIntegrator:
    """Collects held (speed, steering, dt) samples; kinematics.preintegrate does the arc."""

    def __init__(self, wheelbase: float):
        self.wheelbase = wheelbase
        self.t: float | None = None
        self.sample: tuple[float, float, float, float] | None = None
        self.reset()

    def reset(self) -> None:
        self.samples: list[tuple[float, float, float]] = []
        self._open = False  # the last sample is the held one's run: extend it

    def hold(self, t: float, speed: float, steering: float, speed_var: float, steer_var: float):
        self.integrate_to(t)
        self._open = False
        self.t = t
        self.sample = (speed, steering, speed_var, steer_var)

    def integrate_to(self, t: float) -> None:
        """Add the held sample up to ``t``; a sample cut by other sensors' stamps stays one
        sample (its error is one error over its hold; see TwistIntegrator)."""
        if self.sample is not None and self.t is not None and t > self.t:
            if self._open and self.samples:
                speed, steering, dt = self.samples[-1]
                self.samples[-1] = (speed, steering, dt + t - self.t)
            else:
                self.samples.append((self.sample[0], self.sample[1], t - self.t))
            self._open = True
        if self.t is None or t > self.t:
            self.t = t

    def increment(self, lateral_variance: float, out_of_plane_sigma: float):
        """Pose3 increment with z/roll/pitch loosely constrained, and its 6x6 covariance."""
        speed_var = self.sample[2] if self.sample else 0.01
        steer_var = self.sample[3] if self.sample else 1e-4
        inc, cov3 = kinematics.preintegrate(
            self.samples, self.wheelbase, speed_var, steer_var, lateral_variance
        )
        return planar_increment_to_pose3(inc, cov3, out_of_plane_sigma, self.duration)

    @property
    def duration(self) -> float:
        return float(sum(s[2] for s in self.samples))


def planar_increment_to_pose3(
    inc: np.ndarray, cov3: np.ndarray, out_of_plane_sigma: float, duration: float
) -> tuple[gtsam.Pose3, np.ndarray]:
    """(dx, dy, dyaw) in the start frame + covariance -> Pose3 and GTSAM-tangent covariance.

    The tangent of T * Exp(d) perturbs the translation in the END frame, so the (dx, dy)
    covariance is turned by -dyaw; z, roll and pitch get ``out_of_plane_sigma`` per second.
    """
    pose = gtsam.Pose3(gtsam.Rot3.Rz(inc[2]), np.array([inc[0], inc[1], 0.0]))
    c, s = math.cos(inc[2]), math.sin(inc[2])
    # rows: tangent (rx, ry, rz, tx, ty, tz); columns: (dx, dy, dyaw)
    j = np.zeros((6, 3))
    j[2, 2] = 1.0
    j[3:5, 0:2] = np.array([[c, s], [-s, c]])
    cov = j @ cov3 @ j.T
    loose = (out_of_plane_sigma * max(duration, 1e-3)) ** 2
    cov[0, 0] += loose
    cov[1, 1] += loose
    cov[5, 5] += loose
    return pose, cov
