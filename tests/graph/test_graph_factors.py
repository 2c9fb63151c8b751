"""One small graph per factor kind, each with an answer known in closed form."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from graphloc import kinematics
from graphloc.config import ImuNoise
from graphloc.graph import factors as F
from graphloc.graph.conversions import pose_covariance_to_ros
from graphloc.graph.factors import X
from graphloc.graph.preintegration import (
    AckermannIntegrator,
    ImuPreintegrator,
    TwistIntegrator,
    imu_params,
    outage_params,
)


def _solve(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> gtsam.Values:
    return gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()


def _iso(n: int, sigma: float) -> gtsam.noiseModel.Base:
    return gtsam.noiseModel.Isotropic.Sigma(n, sigma)


def test_gnss_lever_arm_recovers_base_position():
    # Antenna 1.2 m ahead and 0.8 m above base_link; vehicle yawed 90 degrees: the antenna
    # sits 1.2 m north of base_link. The fix is the antenna's; the factor must put
    # base_link 1.2 m south of it.
    truth = gtsam.Pose3(gtsam.Rot3.Rz(math.pi / 2), np.array([10.0, 20.0, 1.0]))
    arm = np.array([1.2, 0.0, 0.8])
    antenna = truth.transformFrom(arm)
    np.testing.assert_allclose(antenna, [10.0, 21.2, 1.8], atol=1e-12)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(F.gnss_factor(X(0), antenna, np.eye(3) * 0.01, arm))
    graph.add(gtsam.PoseRotationPrior3D(X(0), truth.rotation(), _iso(3, 1e-3)))
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3(truth.rotation(), antenna))  # naive guess: at the antenna
    result = _solve(graph, values).atPose3(X(0))
    np.testing.assert_allclose(result.translation(), truth.translation(), atol=1e-6)
    # Zero arm: a plain GPSFactor.
    assert isinstance(F.gnss_factor(X(0), antenna, np.eye(3), np.zeros(3)), gtsam.GPSFactor)
    assert isinstance(F.gnss_factor(X(0), antenna, np.eye(3), arm), gtsam.GPSFactorArm)


def test_imu_preintegration_constant_acceleration_and_rotation():
    # Constant body rate w and constant world acceleration a: R(t) = R0 Exp(w t),
    # p(t) = p0 + v0 t + a t^2 / 2. The accelerometer reads R(t)^T (a - g).
    g = 9.81
    w = np.array([0.0, 0.0, 0.3])
    a = np.array([0.5, -0.2, 0.1])
    v0 = np.array([2.0, 1.0, 0.0])
    r0 = gtsam.Rot3.Rz(0.4)
    gravity = np.array([0.0, 0.0, -g])
    params = imu_params(ImuNoise(), g, None)
    imu = ImuPreintegrator(params, params)
    dt, duration = 0.001, 2.0
    n = round(duration / dt)
    for k in range(n + 1):
        t = k * dt
        # Mid-interval sample: the held sample [t, t+dt] represents the interval's middle.
        r_mid = r0.compose(gtsam.Rot3.Expmap(w * (t + dt / 2)))
        imu.hold(t, r_mid.matrix().T @ (a - gravity), w)
    imu.integrate_to(n * dt)
    assert imu.dt == pytest.approx(duration)
    start = gtsam.NavState(gtsam.Pose3(r0, np.zeros(3)), v0)
    nav = imu.pim.predict(start, gtsam.imuBias.ConstantBias())
    np.testing.assert_allclose(nav.position(), v0 * duration + 0.5 * a * duration**2, atol=2e-3)
    np.testing.assert_allclose(nav.velocity(), v0 + a * duration, atol=1e-3)
    expected_r = r0.compose(gtsam.Rot3.Expmap(w * duration))
    np.testing.assert_allclose(nav.attitude().matrix(), expected_r.matrix(), atol=1e-9)

    # The factor in a graph: priors on the first state pin the second to the same answer.
    graph = gtsam.NonlinearFactorGraph()
    from graphloc.graph.factors import B, V

    graph.add(gtsam.PriorFactorPose3(X(0), start.pose(), _iso(6, 1e-4)))
    graph.add(gtsam.PriorFactorVector(V(0), v0, _iso(3, 1e-4)))
    graph.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(), _iso(6, 1e-4)))
    graph.add(gtsam.CombinedImuFactor(X(0), V(0), X(1), V(1), B(0), B(1), imu.pim))
    values = gtsam.Values()
    values.insert(X(0), start.pose())
    values.insert(V(0), v0)
    values.insert(B(0), gtsam.imuBias.ConstantBias())
    values.insert(X(1), gtsam.Pose3())
    values.insert(V(1), np.zeros(3))
    values.insert(B(1), gtsam.imuBias.ConstantBias())
    p = gtsam.ISAM2Params()
    p.setFactorization("QR")
    isam = gtsam.ISAM2(p)
    isam.update(graph, values)
    np.testing.assert_allclose(isam.calculateEstimatePose3(X(1)).translation(),
                               nav.position(), atol=1e-3)


def test_ackermann_between_factor_follows_the_arc():
    wheelbase, speed, steering = 2.7, 5.0, 0.1
    integ = AckermannIntegrator(wheelbase)
    dt = 0.02
    for k in range(51):  # 1 s, the last sample only closes the interval
        integ.hold(k * dt, speed, steering, 0.01, 1e-4)
    assert integ.duration == pytest.approx(1.0)
    pose, cov = integ.increment(lateral_variance=0.0025, out_of_plane_sigma=0.2)
    expected = kinematics.integrate(np.zeros(3), speed, steering, wheelbase, 1.0)
    np.testing.assert_allclose([pose.x(), pose.y(), pose.rotation().yaw()], expected, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(cov) > 0)

    start = gtsam.Pose3(gtsam.Rot3.Rz(0.7), np.array([3.0, -1.0, 0.0]))
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(X(0), start, _iso(6, 1e-6)))
    graph.add(F.between_factor(X(0), X(1), pose, cov))
    values = gtsam.Values()
    values.insert(X(0), start)
    values.insert(X(1), start)
    end = _solve(graph, values).atPose3(X(1))
    world = kinematics.compose(np.array([3.0, -1.0, 0.7]), expected)
    np.testing.assert_allclose([end.x(), end.y(), end.rotation().yaw()], world, atol=1e-6)
    assert abs(end.z()) < 1e-6


def test_ackermann_increment_covariance_is_in_the_end_frame():
    # GTSAM perturbs the increment on the right (end frame): the start-frame (dx, dy)
    # covariance from kinematics.preintegrate must be turned by -dyaw.
    from graphloc.graph.preintegration import planar_increment_to_pose3

    cov3 = np.diag([4.0, 1.0, 0.01])
    _, cov = planar_increment_to_pose3(np.array([1.0, 0.0, math.pi / 2]), cov3, 0.0, 1.0)
    np.testing.assert_allclose(cov[3:5, 3:5], np.diag([1.0, 4.0]), atol=1e-12)
    assert cov[2, 2] == pytest.approx(0.01)


def test_twist_between_factor_matches_the_arc():
    v, wz, duration = 2.0, 0.5, 1.0
    integ = TwistIntegrator()
    xi = np.array([0.0, 0.0, wz, v, 0.0, 0.0])
    cov = np.diag([1e2, 1e2, 1e-4, 1e-4, 1e-4, 1e2])  # vz, wx, wy not measured: large
    n = 100
    for k in range(n + 1):
        integ.hold(k * duration / n, xi, cov)
    inc, _ = kinematics.arc_increment(v, wz, duration)
    p = integ.increment
    np.testing.assert_allclose([p.x(), p.y(), p.rotation().yaw()], inc, atol=1e-9)
    # Unmeasured directions stay loose, measured ones tight.
    var = np.diag(integ.cov)
    assert var[0] > 0.5 and var[5] > 0.5 and var[2] < 1e-3 and var[3] < 1e-3

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), _iso(6, 1e-6)))
    graph.add(F.between_factor(X(0), X(1), p, integ.cov))
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3())
    values.insert(X(1), gtsam.Pose3(gtsam.Rot3(), np.array([1.0, 1.0, 0.0])))
    end = _solve(graph, values).atPose3(X(1))
    np.testing.assert_allclose([end.x(), end.y(), end.rotation().yaw()], inc, atol=1e-6)


def test_orientation_prior_constrains_only_the_fused_angles():
    # A yaw-only prior (a magnetometer heading) against a tight roll/pitch prior from
    # elsewhere: yaw goes to the measurement, roll and pitch stay where the other says.
    measured = gtsam.Rot3.Ypr(1.0, 0.3, -0.2)  # its roll and pitch must be ignored
    graph = gtsam.NonlinearFactorGraph()
    other = gtsam.Rot3.Ypr(0.0, 0.05, 0.02)
    graph.add(F.rotation_prior(X(0), measured, np.eye(3) * 1e-4, (False, False, True),
                               guess=other))
    # Roll and pitch from elsewhere: the gravity direction (AttitudeFactor leaves yaw free).
    up = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
    graph.add(gtsam.AttitudeFactorPose3(X(0), up, _iso(2, 1e-4),
                                        gtsam.Unit3(other.unrotate(np.array([0.0, 0.0, 1.0])))))
    graph.add(gtsam.PoseTranslationPrior3D(X(0), np.zeros(3), _iso(3, 1.0)))
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3())
    r = _solve(graph, values).atPose3(X(0)).rotation()
    assert r.yaw() == pytest.approx(1.0, abs=1e-3)
    assert r.pitch() == pytest.approx(0.05, abs=1e-3)
    assert r.roll() == pytest.approx(0.02, abs=1e-3)


def test_planar_prior_holds_z_roll_pitch_only():
    guess = gtsam.Pose3(gtsam.Rot3.Ypr(0.8, 0.1, -0.1), np.array([5.0, 6.0, 2.0]))
    graph = gtsam.NonlinearFactorGraph()
    graph.add(F.planar_prior(X(0), guess, z=0.5, z_sigma=0.01, roll_pitch_sigma=0.001))
    # Elsewhere: x, y and yaw well known, a weak pull on z, roll and pitch.
    graph.add(gtsam.PoseTranslationPrior3D(X(0), np.array([4.0, 7.0, 2.0]),
                                           gtsam.noiseModel.Diagonal.Sigmas([0.01, 0.01, 1.0])))
    graph.add(gtsam.PoseRotationPrior3D(X(0), gtsam.Rot3.Ypr(0.9, 0.1, -0.1),
                                        gtsam.noiseModel.Diagonal.Sigmas([1.0, 1.0, 0.01])))
    values = gtsam.Values()
    values.insert(X(0), guess)
    p = _solve(graph, values).atPose3(X(0))
    assert p.z() == pytest.approx(0.5, abs=0.01)
    assert abs(p.rotation().roll()) < 0.01 and abs(p.rotation().pitch()) < 0.01
    np.testing.assert_allclose([p.x(), p.y(), p.rotation().yaw()], [4.0, 7.0, 0.9], atol=0.02)


def test_nonholonomic_factor_puts_the_next_pose_on_the_chord_of_the_arc():
    # A car turning 0.4 rad on a circle of radius 10 m: the chord from the start is
    # 2 r sin(0.2) long, 0.2 rad (half the turn) left of the start heading.
    turn, radius = 0.4, 10.0
    chord = 2 * radius * math.sin(turn / 2)
    end = np.array([chord * math.cos(turn / 2), chord * math.sin(turn / 2), 0.0])
    graph = gtsam.NonlinearFactorGraph()
    tight = gtsam.noiseModel.Isotropic.Sigma(6, 1e-4)
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), tight))
    # Elsewhere: the end heading (the gyro) and how far along x the car got; y and z free.
    graph.add(gtsam.PoseRotationPrior3D(X(1), gtsam.Rot3.Rz(turn),
                                        gtsam.noiseModel.Isotropic.Sigma(3, 1e-4)))
    graph.add(gtsam.PoseTranslationPrior3D(X(1), np.array([end[0], 0.0, 0.0]),
                                           gtsam.noiseModel.Diagonal.Sigmas([1e-3, 1e3, 1e3])))
    graph.add(F.nonholonomic_factor(X(0), X(1), gtsam.Rot3.Rz(turn), distance=3.0, dt=0.5,
                                    sigma_lateral=0.05, sigma_vertical=0.05))
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3())
    values.insert(X(1), gtsam.Pose3(gtsam.Rot3.Rz(0.3), np.array([3.0, 2.0, 1.0])))
    p = _solve(graph, values).atPose3(X(1))
    np.testing.assert_allclose(p.translation(), end, atol=1e-3)  # y = 0.7947 m, z = 0


def test_nonholonomic_factor_is_a_density_and_leaves_the_along_track_free():
    f = F.nonholonomic_factor(X(0), X(1), gtsam.Rot3(), distance=1.0, dt=0.25,
                              sigma_lateral=0.2, sigma_vertical=0.4)
    cov = np.linalg.inv(f.noiseModel().information())
    # Straight motion: the end frame's axes are the chord frame's; sigma * sqrt(dt).
    np.testing.assert_allclose(cov[4, 4], (0.2 * 0.5) ** 2, rtol=1e-9)
    np.testing.assert_allclose(cov[5, 5], (0.4 * 0.5) ** 2, rtol=1e-9)
    assert cov[3, 3] >= 1e5 and min(np.diag(cov)[:3]) >= 1e5  # along-track and rotation free


def test_pose_covariance_to_ros_turns_the_position_block_into_the_world():
    pose = gtsam.Pose3(gtsam.Rot3.Rz(math.pi / 2), np.zeros(3))
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.diag([0.01, 0.02, 0.03])  # body rotation
    cov[3:, 3:] = np.diag([1.0, 4.0, 9.0])  # body translation: forward, left, up
    out = pose_covariance_to_ros(pose, cov)
    # Facing north: body forward is world y, body left is world -x.
    np.testing.assert_allclose(np.diag(out)[:3], [4.0, 1.0, 9.0], atol=1e-12)
    np.testing.assert_allclose(np.diag(out)[3:], [0.01, 0.02, 0.03], atol=1e-12)


def test_imu_lever_arm_includes_angular_acceleration():
    # base_link at rest, spinning up about z (w = alpha t); the IMU 1.2 m ahead and 0.5 m up,
    # turned 90 deg. It feels g up plus the lever arm's tangential (dw/dt x r) and
    # centripetal (w x (w x r)) accelerations; moved into base_link, only g is left.
    alpha, r = 0.8, np.array([1.2, 0.0, 0.5])
    r_bi = gtsam.Rot3.Rz(math.pi / 2).matrix()  # base_link <- imu
    noise = ImuNoise(accel_noise_density=0.01, gyro_noise_density=1e-4,
                     accel_bias_random_walk=1e-4, gyro_bias_random_walk=1e-5)
    params = imu_params(noise, 9.81, None)
    pre = ImuPreintegrator(params, params, r_bi, r, max_hold=0.05)
    for k in range(1, 101):
        t = k * 0.01
        w = np.array([0.0, 0.0, alpha * t])
        f_b = np.cross([0, 0, alpha], r) + np.cross(w, np.cross(w, r)) + [0, 0, 9.81]
        pre.hold(t, r_bi.T @ f_b, r_bi.T @ w)
        np.testing.assert_allclose(pre.gyro, w, atol=1e-12)
        if k > 1:  # dw/dt needs two samples
            np.testing.assert_allclose(pre.acc, [0, 0, 9.81], atol=1e-9)
    # At rest, spinning: after a second the preintegrated position has not moved.
    nav = pre.pim.predict(gtsam.NavState(), gtsam.imuBias.ConstantBias())
    assert np.linalg.norm(nav.pose().translation()) < 0.02


def test_imu_sample_is_held_through_an_outage_with_the_outage_noise():
    noise = ImuNoise(accel_noise_density=0.01, gyro_noise_density=1e-4,
                     accel_bias_random_walk=1e-4, gyro_bias_random_walk=1e-5)
    held = outage_params(noise, 9.81, None, accel_sigma=1.0, gyro_sigmas=(0.05, 0.05, 0.2))
    np.testing.assert_allclose(np.diag(held.getGyroscopeCovariance()), [0.05**2, 0.05**2, 0.04])
    np.testing.assert_allclose(np.diag(held.getAccelerometerCovariance()), [1.0] * 3)
    np.testing.assert_allclose(held.getBiasOmegaCovariance(), np.eye(3) * 1e-10)  # the IMU's
    pre = ImuPreintegrator(imu_params(noise, 9.81, None), held, max_hold=0.03)
    pre.hold(0.0, np.array([1.0, 0.0, 9.81]), np.array([0.0, 0.0, 0.5]))
    assert pre.falls_silent(0.02) is None
    assert pre.falls_silent(2.0) == pytest.approx(0.03)  # where the smoother cuts a keyframe
    pre.integrate_to(0.03)
    assert pre.current is pre.pim and pre.dt == pytest.approx(0.03)
    pre.reset(gtsam.imuBias.ConstantBias())
    pre.integrate_to(2.0)  # silent from 0.03 s: the sample held, into the outage
    assert pre.returns(2.0) and pre.falls_silent(3.0) is None
    assert pre.current is pre.outage and pre.dt == pytest.approx(1.97)
    assert pre.pim.deltaTij() == 0.0
    assert gtsam.Rot3.Logmap(pre.outage.deltaRij())[2] == pytest.approx(0.5 * 1.97)
    # Held in steps of the IMU period, not in one: the arc of 8 m/s at 0.5 rad/s to 2 cm
    # (first order in the 0.01 s step); one 2 s step would put it at (16, 8), 2.6 m off.
    straight = ImuPreintegrator(imu_params(noise, 9.81, None), held, max_hold=0.03)
    straight.hold(0.0, np.array([0.0, 8.0 * 0.5, 9.81]), np.array([0.0, 0.0, 0.5]))
    straight.integrate_to(2.0)
    nav = straight.outage.predict(gtsam.NavState(gtsam.Pose3(), np.array([8.0, 0.0, 0.0])),
                                  gtsam.imuBias.ConstantBias())
    radius = 8.0 / 0.5
    np.testing.assert_allclose(nav.pose().translation()[:2],
                               [radius * math.sin(1.0), radius * (1 - math.cos(1.0))], atol=0.03)
    # Rotation noise of a held sample that does not turn: density^2 x 2 s, per axis.
    still = ImuPreintegrator(imu_params(noise, 9.81, None), held, max_hold=0.03)
    still.hold(0.0, np.array([0.0, 0.0, 9.81]), np.zeros(3))
    still.integrate_to(2.0)
    np.testing.assert_allclose(np.diag(still.outage.preintMeasCov())[:3],
                               np.array([0.05**2, 0.05**2, 0.2**2]) * 2.0, rtol=1e-6)
    pre.hold(2.0, np.array([0.0, 0.0, 9.81]), np.zeros(3))
    assert not pre.returns(2.02)


def test_few_measured_samples_before_an_outage_are_held_too():
    # No keyframe cut where the IMU fell silent (the smoother skips a cut closer than
    # min_keyframe_gap to the last keyframe): the interval is held throughout, 2 s of it.
    noise = ImuNoise(accel_noise_density=0.01, gyro_noise_density=1e-4,
                     accel_bias_random_walk=1e-4, gyro_bias_random_walk=1e-5)
    pre = ImuPreintegrator(imu_params(noise, 9.81, None),
                           outage_params(noise, 9.81, None, 1.0, (0.05, 0.05, 0.2)), max_hold=0.03)
    pre.hold(0.0, np.array([1.0, 0.0, 9.81]), np.array([0.0, 0.0, 0.5]))
    pre.integrate_to(2.0)
    assert pre.current is pre.outage and pre.dt == pytest.approx(2.0)
    assert gtsam.Rot3.Logmap(pre.outage.deltaRij())[2] == pytest.approx(1.0)


def test_pose_priors_take_their_own_covariance_blocks():
    # A pose source fusing position and rotation: the translation prior takes the message's
    # position block and the rotation prior its rotation block (once, the translation prior
    # took the rotation's: two builders shared one late-bound variable).
    from graphloc.config import Config, Sensor
    from graphloc.frames import FrameTree
    from graphloc.graph import GraphSmoother
    from graphloc.graph.inputs import PoseParts
    from graphloc.graph.records import Keyframe, Kind

    config = Config(sensors=(Sensor(name="mocap", kind="pose", topic="/p",
                                    fuse=["x", "y", "z", "roll", "pitch", "yaw"]),))
    smoother = GraphSmoother(config, FrameTree(()), "isam2")
    c_p = np.diag([0.01, 0.02, 0.03])
    c_r = np.diag([0.4, 0.5, 0.6])
    parts = PoseParts(np.array([1.0, 2.0, 3.0]), c_p, (True, True, True),
                      gtsam.Rot3(), c_r, (True, True, True))
    builders = smoother._pose_builders(config.sensors[0], parts)
    kf = Keyframe(0, 0.0, gtsam.Pose3(), np.zeros(3), gtsam.imuBias.ConstantBias(), np.zeros(3))
    kind, factor = builders[0](kf, np.zeros(3), None)
    assert kind is Kind.POSE
    np.testing.assert_allclose(factor.noiseModel().covariance(), c_p, rtol=1e-9)


def test_a_differential_pose_is_its_change_as_a_body_twist():
    # Hand values: a base turning at 0.2 rad/s while driving 2 m/s along its x axis, seen
    # as absolute poses in some odometry frame (rotated and shifted: the change is the
    # same in any). The twist from two poses 0.1 s apart is the arc's, in the first pose's
    # frame; its covariance robot_localization's (the two summed, times dt); an unfused
    # field is free.
    from graphloc.config import Config, Sensor
    from graphloc.counts import Reason
    from graphloc.frames import FrameTree
    from graphloc.graph.inputs import Inputs

    sensor = Sensor(name="odom", kind="odometry", topic="/o", differential=True,
                    fuse=["x", "y", "yaw"])
    inputs = Inputs(Config(sensors=(sensor,)), FrameTree(()))
    frame = gtsam.Pose3(gtsam.Rot3.Rz(1.0), np.array([5.0, -3.0, 0.0]))
    xi = np.array([0.0, 0.0, 0.2, 2.0, 0.0, 0.0])  # (angular, linear), GTSAM order
    cov = np.diag([0.01, 0.02, 1e-6, 1e-6, 1e-6, 0.03])  # ROS order

    def message(t):
        pose = frame.compose(gtsam.Pose3.Expmap(xi * t))
        q = pose.rotation().toQuaternion()
        return pose.translation(), np.array([q.x(), q.y(), q.z(), q.w()])

    first = inputs.differential(sensor, 10.0, *message(0.0), cov)
    assert first is Reason.DIFFERENTIAL_FIRST
    obs = inputs.differential(sensor, 10.1, *message(0.1), cov)
    assert not isinstance(obs, Reason) and obs.t == 10.1
    np.testing.assert_allclose(obs.xi, xi, atol=1e-9)
    floor = inputs.cfg.twist_min_sigma**2
    # x, y (linear 3, 4 in GTSAM order) and yaw (angular 2): 2 cov dt, plus the floor
    np.testing.assert_allclose(np.diag(obs.xi_cov)[[3, 4, 2]],
                               np.array([0.01, 0.02, 0.03]) * 2 * 0.1 + floor, rtol=1e-9)
    # z, roll, pitch: not fused, free
    assert np.all(np.diag(obs.xi_cov)[[0, 1, 5]] == inputs.cfg.unfused_twist_sigma**2)
    again = inputs.differential(sensor, 10.1, *message(0.1), cov)
    assert again is Reason.DIFFERENTIAL_ZERO_DT


def test_a_relative_pose_is_taken_from_the_sources_first_one():
    # robot_localization's _relative: each pose in the frame of the source's first pose
    # (hand values: the second pose 2 m ahead and turned 0.3 rad from the first).
    from graphloc.config import Config, Sensor
    from graphloc.frames import FrameTree
    from graphloc.graph.inputs import Inputs

    sensor = Sensor(name="mocap", kind="pose", topic="/p", relative=True,
                    fuse=["x", "y", "yaw"])
    inputs = Inputs(Config(sensors=(sensor,)), FrameTree(()))
    first = gtsam.Pose3(gtsam.Rot3.Rz(1.0), np.array([5.0, -3.0, 0.0]))
    second = first.compose(gtsam.Pose3(gtsam.Rot3.Rz(0.3), np.array([2.0, 0.0, 0.0])))

    def parts(pose):
        q = pose.rotation().toQuaternion()
        return inputs.pose(sensor, pose.translation(), np.array([q.x(), q.y(), q.z(), q.w()]),
                           np.eye(6) * 0.01)

    zero = parts(first)
    np.testing.assert_allclose(zero.position, np.zeros(3), atol=1e-12)
    assert abs(zero.rotation.yaw()) < 1e-12
    moved = parts(second)
    np.testing.assert_allclose(moved.position, [2.0, 0.0, 0.0], atol=1e-12)
    assert moved.rotation.yaw() == pytest.approx(0.3)
