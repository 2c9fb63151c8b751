"""Sensor models against independent answers: geometry by finite differences, pymap3d
round trips, and noise statistics over long runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import TypeAdapter

from graphloc.config import Datum
from graphloc.frames import quat_to_matrix, rpy_to_matrix
from graphloc.geodetic import LocalTangentPlane
from graphloc.sim.sensors import (
    ChassisSpec,
    GnssSpec,
    ImuSpec,
    Mount,
    Multipath,
    Window,
    gauss_markov,
    imu_true,
    keep_mask,
    simulate_chassis,
    simulate_gnss,
    simulate_imu,
)
from graphloc.sim.vehicle import Manoeuvre, VehicleSpec, drive

SCRIPT = TypeAdapter(list[Manoeuvre])
DATUM = Datum(latitude=48.2625, longitude=11.668, altitude=480.0)


def script(*items: dict) -> list:
    return SCRIPT.validate_python(list(items))


@pytest.fixture(scope="module")
def parked():
    """Ten minutes standing still, yaw 30 deg."""
    return drive(script({"kind": "wait", "duration": 600}), VehicleSpec(), 100.0,
                 initial=(5.0, -3.0, 0.0, math.radians(30)))


@pytest.fixture(scope="module")
def circling():
    """A steady left circle of radius 20 m at 6 m/s (after the start-up)."""
    return drive(script({"kind": "turn", "speed": 6, "radius": 20, "duration": 30}),
                 VehicleSpec(), 100.0, initial=(0.0, 0.0, 0.0, 0.3))


def quiet_gnss(**kw) -> GnssSpec:
    return GnssSpec(horizontal_stddev=0, vertical_stddev=0, bias_horizontal_stddev=0,
                    bias_vertical_stddev=0, **kw)


# --- GNSS ----------------------------------------------------------------------------------


def test_gnss_white_noise_matches_sigma(parked):
    spec = GnssSpec(rate=10, horizontal_stddev=0.4, vertical_stddev=0.9,
                    bias_horizontal_stddev=0, bias_vertical_stddev=0)
    g = simulate_gnss(parked, spec, DATUM, np.random.default_rng(1))
    err = g.enu - g.antenna
    assert len(err) == 6001
    # 6000 samples: the std estimate is within ~1 % (1 sigma); 5 % is 5 sigma.
    np.testing.assert_allclose(err.std(axis=0), [0.4, 0.4, 0.9], rtol=0.05)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * np.array([0.4, 0.4, 0.9]) / math.sqrt(6001))
    np.testing.assert_allclose(np.diag(g.covariance), [0.16, 0.16, 0.81])


def test_gnss_reported_covariance_is_the_total_error():
    """White noise plus the Gauss-Markov bias: over many runs (the bias starts from its
    stationary distribution) the error variance is the message's covariance."""
    truth = drive(script({"kind": "wait", "duration": 20}), VehicleSpec(), 100.0)
    spec = GnssSpec(rate=5, horizontal_stddev=0.3, vertical_stddev=0.6,
                    bias_horizontal_stddev=0.5, bias_vertical_stddev=1.0,
                    bias_time_constant=60)
    errs = []
    for seed in range(300):
        g = simulate_gnss(truth, spec, DATUM, np.random.default_rng(seed))
        errs.append(g.enu[[0, -1]] - g.antenna[[0, -1]])
    e = np.concatenate(errs)  # 600 per axis; the two of a run share most of their bias
    # 300 independent biases: the variance estimate is within ~8 % (1 sigma); 25 % is 3.
    np.testing.assert_allclose(e.var(axis=0), np.diag(g.covariance), rtol=0.25)
    np.testing.assert_allclose(np.diag(g.covariance), [0.34, 0.34, 1.36])


def test_gauss_markov_statistics():
    """Stationary std and lag-one correlation exp(-dt/tau) of the bias process."""
    dt, tau, sd = 0.1, 2.0, 0.7
    b = gauss_markov(400_000, dt, sd, tau, np.random.default_rng(2))
    # ~400_000 / (2 tau / dt) = 10_000 independent samples: std within ~0.7 %.
    assert b.std() == pytest.approx(sd, rel=0.04)
    lag1 = np.corrcoef(b[:-1], b[1:])[0, 1]
    assert lag1 == pytest.approx(math.exp(-dt / tau), abs=0.005)
    lag20 = np.corrcoef(b[:-20], b[20:])[0, 1]
    assert lag20 == pytest.approx(math.exp(-20 * dt / tau), abs=0.02)


def test_gnss_geodetic_is_the_antenna(circling):
    """Noise off: lat/lon/alt back through LocalTangentPlane give the antenna position,
    i.e. base_link position + R(yaw) * lever arm, computed here from the truth."""
    lever = np.array([0.8, -0.2, 1.6])
    spec = quiet_gnss(mount=Mount(frame="gps_link", translation=tuple(lever)))
    g = simulate_gnss(circling, spec, DATUM, np.random.default_rng(0))
    ltp = LocalTangentPlane(DATUM)
    enu = np.array([ltp.to_enu(*x) for x in zip(g.latitude, g.longitude, g.altitude,
                                                strict=True)])
    idx = np.searchsorted(circling.t, g.t)
    yaw = circling.yaw[idx]
    expected = circling.position[idx] + np.column_stack(
        [np.cos(yaw) * lever[0] - np.sin(yaw) * lever[1],
         np.sin(yaw) * lever[0] + np.cos(yaw) * lever[1], np.full(len(yaw), lever[2])])
    np.testing.assert_allclose(enu, expected, atol=1e-6)


def test_gnss_multipath_jumps(parked):
    spec = quiet_gnss(rate=10, multipath=Multipath(per_minute=3, jump=(10, 50),
                                                   duration=(2, 6)))
    g = simulate_gnss(parked, spec, DATUM, np.random.default_rng(5))
    jump = np.linalg.norm((g.enu - g.antenna)[:, :2], axis=1)
    assert np.all(jump[~g.multipath] < 1e-9)
    assert np.all((jump[g.multipath] >= 10 - 1e-9) & (jump[g.multipath] <= 50 + 1e-9))
    events = np.count_nonzero(np.diff(g.multipath.astype(int)) == 1) + int(g.multipath[0])
    # About 3 a minute over 10 minutes, minus the time spent inside events (~4 s each).
    assert 15 <= events <= 45
    assert np.all(np.abs((g.enu - g.antenna)[:, 2]) < 1e-9)  # horizontal jumps


def test_gnss_dropout_window(parked):
    spec = quiet_gnss(rate=5, dropouts=(Window(start=10, end=70),))
    g = simulate_gnss(parked, spec, DATUM, np.random.default_rng(0))
    assert not np.any((g.t >= 10) & (g.t < 70))
    assert np.max(np.diff(g.t)) == pytest.approx(60.2)  # 9.8 s to 70 s
    assert len(g.t) == 3001 - 300


# --- IMU -----------------------------------------------------------------------------------


def test_imu_at_rest_reads_gravity_and_its_noise(parked):
    mount = Mount(frame="imu_link", translation=(1.0, 0.2, 0.4), rpy_deg=(10, -5, 90))
    spec = ImuSpec(mount=mount, accel_noise_density=0.02, gyro_noise_density=3e-4,
                   accel_bias_random_walk=0, gyro_bias_random_walk=0)
    d = simulate_imu(parked, spec, np.random.default_rng(3))
    g_imu = rpy_to_matrix(*np.radians([10, -5, 90])).T @ [0, 0, 9.80665]
    n = len(d.t)
    np.testing.assert_allclose(d.linear_acceleration.mean(axis=0), g_imu,
                               atol=5 * 0.02 * 10 / math.sqrt(n))
    # Discrete white noise: density * sqrt(rate).
    np.testing.assert_allclose(d.linear_acceleration.std(axis=0), 0.2, rtol=0.03)
    np.testing.assert_allclose(d.angular_velocity.std(axis=0), 3e-3, rtol=0.03)
    np.testing.assert_allclose(np.diag(d.linear_acceleration_covariance), 0.04)


def test_imu_bias_random_walk_grows_as_sqrt_time(parked):
    spec = ImuSpec(gyro_bias_random_walk=1e-3, accel_bias_random_walk=0)
    # 40 independent runs: var(b(T) - b(0)) = rw^2 * T.
    ends = [simulate_imu(parked, spec, np.random.default_rng(s)).gyro_bias[-1]
            for s in range(40)]
    var = np.mean(np.square(ends))
    assert var == pytest.approx(1e-6 * 600, rel=0.35)  # chi2 with 120 dof: ~13 % (1 sigma)


def test_imu_specific_force_by_finite_differences(circling):
    """The IMU's world position p + R r differenced twice, minus gravity, in the IMU frame."""
    r = np.array([1.2, -0.3, 0.5])
    mount = Mount(frame="imu_link", translation=tuple(r), rpy_deg=(0, 0, 90))
    gyro, force = imu_true(circling, mount, 9.80665)
    dt = 1.0 / circling.rate
    yaw = circling.yaw
    c, s = np.cos(yaw), np.sin(yaw)
    p = circling.position + np.column_stack([c * r[0] - s * r[1], s * r[0] + c * r[1],
                                             np.full(len(yaw), r[2])])
    acc_world = (p[2:] - 2 * p[1:-1] + p[:-2]) / dt**2
    f_world = acc_world + [0, 0, 9.80665]
    k = slice(1, -1)
    f_body = np.column_stack([c[k] * f_world[:, 0] + s[k] * f_world[:, 1],
                              -s[k] * f_world[:, 0] + c[k] * f_world[:, 1], f_world[:, 2]])
    f_imu = f_body @ mount.rotation  # rows: R^T f
    steady = (circling.t[k] > 5) & (circling.t[k] < circling.t[-1] - 2)
    np.testing.assert_allclose(force[k][steady], f_imu[steady], atol=2e-4)
    # The centripetal term at the IMU is not small: v^2 / R = 1.8 m/s^2 at base_link.
    assert np.max(np.linalg.norm(force[k][steady][:, :2], axis=1)) > 1.8
    # The gyro: the yaw rate about the IMU's z (its z is base_link's z here).
    np.testing.assert_allclose(gyro[:, 2], circling.yaw_rate)


def test_imu_orientation_without_noise(circling):
    mount = Mount(frame="imu_link", rpy_deg=(0, 0, -90))
    spec = ImuSpec(mount=mount, orientation=True, orientation_stddev_deg=(0, 0, 0))
    d = simulate_imu(circling, spec, np.random.default_rng(0))
    idx = np.searchsorted(circling.t, d.t)
    for i in range(0, len(idx), 97):
        expected = rpy_to_matrix(0, 0, circling.yaw[idx[i]]) @ mount.rotation
        np.testing.assert_allclose(quat_to_matrix(d.orientation[i]), expected, atol=1e-12)


def test_imu_dropouts(circling):
    spec = ImuSpec(rate=50, dropouts=(Window(start=5, end=8), Window(start=20, end=21)))
    d = simulate_imu(circling, spec, np.random.default_rng(0))
    gaps = np.diff(d.t)
    assert sorted(gaps)[-2:] == pytest.approx([1.02, 3.02])
    assert len(d.t) == len(circling.t[::2]) - 150 - 50


# --- chassis -------------------------------------------------------------------------------


def test_chassis_without_noise_dead_reckons_the_truth():
    """Noise off, the chassis's dead-reckoned odom pose follows the truth (its 50 Hz
    integration of held readings differs from the truth's exact arcs by very little)."""
    truth = drive(script({"kind": "drive", "speed": 6, "distance": 40},
                         {"kind": "turn", "speed": 5, "radius": 12, "angle_deg": 120},
                         {"kind": "reverse", "speed": 2, "radius": -8, "angle_deg": 40},
                         {"kind": "stop"}), VehicleSpec(), 100.0)
    spec = ChassisSpec(rate=50, speed_stddev=0, steering_stddev_deg=0)
    c = simulate_chassis(truth, spec, np.random.default_rng(0))
    idx = np.searchsorted(truth.t, c.t)
    np.testing.assert_allclose(c.speed, truth.wheel_speed[idx], atol=1e-6)  # float32
    np.testing.assert_allclose(c.twist[:, 2], truth.yaw_rate[idx], atol=1e-6)
    err = np.linalg.norm(c.position[:, :2] - truth.position[idx, :2], axis=1)
    path = np.sum(np.abs(truth.speed)) / truth.rate
    assert np.max(err) < 1e-3 * path
    # Holding each reading for 0.02 s while the steering ramps: a fraction of a degree.
    assert np.max(np.abs(c.yaw - truth.yaw[idx])) < 0.01


def test_chassis_errors_scale_offset_quantization():
    truth = drive(script({"kind": "drive", "speed": 7, "duration": 20}), VehicleSpec(), 100.0)
    spec = ChassisSpec(speed_scale_error=0.03, steering_offset_deg=1.0, speed_stddev=0,
                       steering_stddev_deg=0, speed_quantum=0.01)
    c = simulate_chassis(truth, spec, np.random.default_rng(0))
    cruise = c.t > 10
    np.testing.assert_allclose(c.speed[cruise], 7.21, atol=1e-5)
    np.testing.assert_allclose(np.round(c.speed / 0.01) * 0.01, c.speed, atol=1e-6)
    np.testing.assert_allclose(c.steering, math.radians(1.0), atol=1e-7)
    # The offset makes a straight drive curve in the dead-reckoned pose.
    assert c.yaw[-1] == pytest.approx(np.sum(c.speed[:-1]) / 50 * math.tan(c.steering[0]) / 2.7,
                                      rel=1e-6)


def test_chassis_noise_statistics_and_rest():
    truth = drive(script({"kind": "wait", "duration": 5},
                         {"kind": "drive", "speed": 5, "duration": 200}), VehicleSpec(), 100.0)
    spec = ChassisSpec(speed_stddev=0.05, steering_stddev_deg=0.3)
    c = simulate_chassis(truth, spec, np.random.default_rng(4))
    idx = np.searchsorted(truth.t, c.t)
    rest = truth.wheel_speed[idx] == 0
    assert rest.sum() > 200 and np.all(c.speed[rest] == 0.0)
    moving = ~rest
    assert np.std(c.speed[moving] - truth.wheel_speed[idx][moving]) == pytest.approx(0.05,
                                                                                     rel=0.05)
    assert np.std(c.steering - truth.steering[idx]) == pytest.approx(math.radians(0.3),
                                                                     rel=0.05)
    # The twist covariance is the bicycle model's first-order propagation (+ a floor).
    i = int(np.flatnonzero(moving)[-1])
    v, d = c.speed[i], c.steering[i]
    var_w = (math.tan(d) / 2.7) ** 2 * 0.05**2 + (v / (2.7 * math.cos(d) ** 2)) ** 2 * \
        math.radians(0.3) ** 2
    assert c.twist_covariance[i, 5, 5] == pytest.approx(var_w + 1e-6, rel=1e-9)
    assert c.twist_covariance[i, 0, 0] == pytest.approx(0.05**2 + 1e-6, rel=1e-9)


def test_keep_mask_windows_are_half_open():
    t = np.arange(0, 10, 0.5)
    keep = keep_mask(t, (Window(start=2, end=4),))
    assert list(t[~keep]) == [2.0, 2.5, 3.0, 3.5]


@pytest.mark.parametrize("rpy", [(0, 0, 0), (0, 0, 90), (180, 0, -90), (10, -20, 30)])
def test_imu_integrates_to_the_truth_in_gtsam(rpy):
    """An independent strapdown integration: GTSAM's preintegration of the noise-free IMU
    (mount rotation as body_P_sensor, no lever arm: GTSAM's lever-arm handling drops the
    angular-acceleration term) lands where the vehicle went."""
    import gtsam  # a dependency of graphloc; only the library code keeps it under graph/

    truth = drive(script({"kind": "drive", "speed": 8, "distance": 50},
                         {"kind": "turn", "speed": 6, "radius": 20, "angle_deg": 120},
                         {"kind": "stop"}), VehicleSpec(), 100.0, initial=(3.0, 4.0, 0.0, 0.4))
    mount = Mount(frame="imu_link", rpy_deg=rpy)
    spec = ImuSpec(mount=mount, accel_noise_density=0, gyro_noise_density=0,
                   accel_bias_random_walk=0, gyro_bias_random_walk=0)
    d = simulate_imu(truth, spec, np.random.default_rng(0))
    params = gtsam.PreintegrationParams.MakeSharedU(9.80665)
    params.setAccelerometerCovariance(np.eye(3) * 1e-6)
    params.setGyroscopeCovariance(np.eye(3) * 1e-8)
    params.setIntegrationCovariance(np.eye(3) * 1e-8)
    params.setBodyPSensor(gtsam.Pose3(gtsam.Rot3(mount.rotation), np.zeros(3)))
    pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
    for i in range(len(d.t) - 1):
        pim.integrateMeasurement(d.linear_acceleration[i], d.angular_velocity[i], 0.01)
    start = gtsam.NavState(gtsam.Rot3.Rz(truth.yaw[0]), truth.position[0], np.zeros(3))
    end = pim.predict(start, gtsam.imuBias.ConstantBias())
    k = len(d.t) - 1
    assert np.sum(np.abs(truth.speed)) / truth.rate > 90  # m driven, a third of it turning
    np.testing.assert_allclose(end.position(), truth.position[k], atol=0.3)
    assert end.attitude().yaw() == pytest.approx(truth.yaw[k], abs=0.01)
    np.testing.assert_allclose(end.velocity(), 0.0, atol=0.05)  # stopped
