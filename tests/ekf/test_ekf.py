"""Ekf (ekf_node replayed offline) and its sensor preparation, against hand computations."""

import math

import numpy as np
import pytest

from graphloc import kinematics
from graphloc.config import Config, EkfConfig, Sensor, StaticTransform, Vehicle
from graphloc.ekf import Ekf
from graphloc.ekf.filter import (
    AX,
    AY,
    AZ,
    PITCH,
    ROLL,
    VPITCH,
    VROLL,
    VX,
    VY,
    VYAW,
    VZ,
    YAW,
    Filter,
    X,
    Y,
    Z,
)
from graphloc.ekf.sensors import SensorModels
from graphloc.estimator import make_estimator
from graphloc.frames import FrameTree, matrix_to_quat, rpy_to_matrix, rpy_to_quat
from graphloc.measurements import Ackermann, FixStatus, Gnss, Imu, Pose, Twist

HUSKY_IMU_MOUNT = StaticTransform(parent="base_link", child="imu_link",
                                  translation=(0.0, -0.3, 0.52), rpy=(math.pi / 2, 0, -math.pi / 2))


def make(*sensors, transforms=(), **kw) -> tuple[Config, FrameTree]:
    ekf = {k: kw.pop(k) for k in ("frequency", "sensor_timeout", "process_noise_covariance")
           if k in kw}
    config = Config(sensors=sensors, static_transforms=tuple(transforms), ekf=EkfConfig(**ekf),
                    **kw)
    return config, FrameTree(config.static_transforms)


def pose(t, x=0.0, y=0.0, yaw=0.0, var=0.01, sensor="pose0"):
    return Pose(t, sensor, "odom", np.array([x, y, 0.0]), rpy_to_quat(0, 0, yaw),
                np.eye(6) * var)


def twist(t, vx=0.0, vyaw=0.0, var=0.01, sensor="twist0"):
    return Twist(t, sensor, "base_link", np.array([vx, 0, 0]), np.array([0, 0, vyaw]),
                 np.eye(6) * var)


def test_gate_rejects_outlier_while_inlier_passes():
    s = Sensor(name="pose0", kind="pose", topic="/p", fuse=["x", "y"],
               pose_rejection_threshold=3.0)
    ekf = Ekf(*make(s))
    for m in (pose(0.0), pose(0.1, x=0.05), pose(0.2, x=5.0), pose(0.3, x=0.02)):
        ekf.process(m)
    ekf.finish()
    st = ekf.summary()["sensors"]["pose0"]
    assert st["fused"] == 3  # the first initializes, two inliers fuse
    assert st["rejected_by_gate"] == 1
    assert abs(ekf.estimate().position[0]) < 0.1  # the 5 m outlier left no trace


def test_ackermann_becomes_body_twist_through_the_bicycle_model():
    s = Sensor(name="chassis", kind="ackermann", topic="/a", lateral_stddev=0.05)
    config, frames = make(s, vehicle=Vehicle(wheelbase=2.5), frequency=10.0, sensor_timeout=1.0)
    ekf = Ekf(config, frames)
    sv, dv = 0.1**2, 0.02**2
    msgs = [Ackermann(0.1 * k, "chassis", "base_link", 2.0, 0.1, sv, dv) for k in range(31)]
    ekf.process(msgs[0])
    ekf.process(msgs[1])  # runs the tick that fuses the first: it initializes vx vy vyaw
    first = ekf.estimate()
    hand = 2.0 * math.tan(0.1) / 2.5  # v tan(delta) / L = 0.0802677 rad/s
    assert first.angular_velocity[2] == pytest.approx(hand, abs=1e-12)
    assert first.linear_velocity[:2] == pytest.approx([2.0, 0.0], abs=1e-12)
    cov = kinematics.body_twist_covariance(2.0, 0.1, 2.5, sv, dv, 0.05**2)
    assert first.twist_covariance[5, 5] == pytest.approx(cov[2, 2])
    assert first.twist_covariance[0, 5] == pytest.approx(cov[0, 2])
    for m in msgs[2:]:
        ekf.process(m)
    last = ekf.finish().state(-1)
    assert last.angular_velocity[2] == pytest.approx(hand, abs=1e-6)
    # 3 s on the circle of radius L / tan(delta): yaw = w t
    from graphloc.frames import quat_to_rpy
    assert quat_to_rpy(last.orientation)[2] == pytest.approx(hand * 3.0, abs=1e-3)


def test_ackermann_update_is_a_kalman_correction_of_vx_vy_vyaw():
    tw = Sensor(name="twist0", kind="twist", topic="/t", fuse=["vx", "vy", "vyaw"])
    ack = Sensor(name="chassis", kind="ackermann", topic="/a")
    config, frames = make(tw, ack, vehicle=Vehicle(wheelbase=2.5))
    ekf = Ekf(config, frames)
    ekf.process(twist(0.0, vx=2.0, vyaw=0.0, var=1.0))  # initializes: vx vy vyaw variance 1
    m = Ackermann(0.0, "chassis", "base_link", 2.0, 0.1, 1e-4, 1e-6)
    ekf.process(m)
    ekf.finish()  # one tick: the twist initializes, the Ackermann report corrects (dt = 0)
    s = Ekf(config, frames).models.parts(m, np.zeros(15))[0]
    assert list(s.idx) == [VX, VY, VYAW]
    # Hand-computed gain with P = I on (vx, vy, vyaw), uncorrelated with the rest.
    k = np.linalg.inv(np.eye(3) + s.R)
    expect = np.array([2.0, 0.0, 0.0]) + k @ (s.z - np.array([2.0, 0.0, 0.0]))
    got = ekf.filter.x[[VX, VY, VYAW]]
    np.testing.assert_allclose(got, expect, atol=1e-12)
    assert got[2] == pytest.approx(2.0 * math.tan(0.1) / 2.5, rel=1e-3)


def _imu_at(t, base_rpy, yaw_rate=0.0, g=9.80665):
    """A perfect IMU with the Husky mount on a base at attitude base_rpy."""
    mount = rpy_to_matrix(math.pi / 2, 0, -math.pi / 2)
    r_wi = rpy_to_matrix(*base_rpy) @ mount  # world <- imu
    f = r_wi.T @ np.array([0, 0, g])  # specific force at rest, IMU frame
    w = mount.T @ np.array([0, 0, yaw_rate])
    cov = np.eye(3) * 1e-3
    return Imu(t, "imu0", "imu_link", matrix_to_quat(r_wi), cov, w, cov, f, cov)


def test_imu_prepared_as_robot_localization_with_the_husky_mount():
    s = Sensor(name="imu0", kind="imu", topic="/imu",
               fuse=["roll", "pitch", "yaw", "vroll", "vpitch", "ax", "ay", "az"],
               remove_gravitational_acceleration=True)
    config, frames = make(s, transforms=[HUSKY_IMU_MOUNT])
    models = SensorModels(config, frames)
    ori, gyro, acc = models.parts(_imu_at(0.0, (0.0, 0.0, 0.7), yaw_rate=0.2), np.zeros(15))
    # Level base: mount angles subtracted, turned by the mount yaw -> the base's own yaw.
    assert list(ori.idx) == [ROLL, PITCH, YAW]
    np.testing.assert_allclose(ori.z, [0.0, 0.0, 0.7], atol=1e-9)
    # The IMU's x/y rates land on base pitch/yaw rates; the yaw rate reads 0.2 rad/s.
    assert list(gyro.idx) == [VPITCH, VYAW]
    np.testing.assert_allclose(gyro.z, [0.0, 0.2], atol=1e-12)
    assert list(acc.idx) == [AX, AY, AZ]
    np.testing.assert_allclose(acc.z, 0.0, atol=1e-9)
    # Tilted base: gravity removed in the IMU frame with the IMU's orientation, then rotated.
    acc = models.parts(_imu_at(0.1, (0.1, -0.05, 0.3)), np.zeros(15))[2]
    np.testing.assert_allclose(acc.z, 0.0, atol=1e-9)
    # The raw specific force at rest maps to +g on base z (robot_localization's example).
    np.testing.assert_allclose(rpy_to_matrix(math.pi / 2, 0, -math.pi / 2)
                               @ _imu_at(0, (0, 0, 0)).linear_acceleration,
                               [0, 0, 9.80665], atol=1e-9)


def test_imu_without_orientation_removes_gravity_with_the_filter_attitude():
    # graphloc's extension (KITTI's IMU reports no orientation): the IMU's attitude is the
    # filter's roll/pitch/yaw composed with the mount. A tilted base at rest, Husky mount.
    s = Sensor(name="imu0", kind="imu", topic="/imu", fuse=["ax", "ay", "az"],
               remove_gravitational_acceleration=True)
    mount = StaticTransform(parent="base_link", child="imu_link",
                            rpy=(math.pi / 2, 0, -math.pi / 2))
    config, frames = make(s, transforms=[mount])
    models = SensorModels(config, frames)
    base_rpy = (0.2, -0.3, 1.1)
    full = _imu_at(0.0, base_rpy)
    m = Imu(0.0, "imu0", "imu_link", None, None, None, None, full.linear_acceleration,
            np.eye(3) * 1e-3)
    x = np.zeros(15)
    x[ROLL], x[PITCH], x[YAW] = base_rpy
    (acc,) = models.parts(m, x)
    np.testing.assert_allclose(acc.z, 0.0, atol=1e-9)
    # A filter that believes the base level leaves the tilt's share of gravity in: in
    # base_link the result is R_base^T g e_z - g e_z (R_base^T e_z: R_base's third row).
    x[ROLL] = x[PITCH] = 0.0
    (acc,) = SensorModels(config, frames).parts(m, x)
    expect = rpy_to_matrix(*base_rpy)[2] * 9.80665 - np.array([0, 0, 9.80665])
    np.testing.assert_allclose(acc.z, expect, atol=1e-9)


def test_imu_lever_arm_removes_centripetal_acceleration():
    s = Sensor(name="imu0", kind="imu", topic="/imu", fuse=["ax", "ay", "az"])
    config, frames = make(s, transforms=[StaticTransform(parent="base_link", child="imu_link",
                                                         translation=(1.0, 0.0, 0.0))])
    x = np.zeros(15)
    x[VYAW] = 0.5  # turning at 0.5 rad/s: an IMU 1 m ahead feels 0.25 m/s^2 towards the centre
    m = Imu(0.0, "imu0", "imu_link", None, None, None, None, np.array([-0.25, 0, 0]),
            np.eye(3))
    (acc,) = SensorModels(config, frames).parts(m, x)
    np.testing.assert_allclose(acc.z, 0.0, atol=1e-12)


def test_twist_lever_arm_and_mask_rotation():
    # A sensor 1 m left of base_link, rotated 90 deg: its x is the base's y.
    s = Sensor(name="twist0", kind="twist", topic="/t", fuse=["vx"])
    config, frames = make(s, transforms=[StaticTransform(parent="base_link", child="s",
                                                         translation=(0, 1, 0),
                                                         rpy=(0, 0, math.pi / 2))])
    x = np.zeros(15)
    x[VYAW] = 0.5
    m = Twist(0.0, "twist0", "s", np.array([2.0, 0, 0]), np.zeros(3), np.eye(6) * 0.01)
    (p,) = SensorModels(config, frames).parts(m, x)
    assert list(p.idx) == [VY]  # the rotated mask row: vx of the sensor is vy of the base
    # v_base = R v + t x w = (0, 2, 0) + (0, 1, 0) x (0, 0, 0.5) = (0.5, 2, 0)
    assert p.z[0] == pytest.approx(2.0)


def test_two_d_mode_adds_pseudo_measurements():
    s = Sensor(name="twist0", kind="twist", topic="/t", fuse=["vx", "vyaw"])
    config, frames = make(s, two_d_mode=True)
    (p,) = SensorModels(config, frames).parts(twist(0.0, vx=1.0, vyaw=0.1), np.zeros(15))
    assert list(p.idx) == [Z, ROLL, PITCH, VX, VZ, VROLL, VPITCH, VYAW, AZ]
    forced = [k for k, i in enumerate(p.idx) if i not in (VX, VYAW)]
    np.testing.assert_array_equal(p.z[forced], 0.0)
    np.testing.assert_allclose(np.diag(p.R)[forced], 1e-6)


def test_differential_pose_becomes_a_body_velocity():
    s = Sensor(name="pose0", kind="pose", topic="/p", fuse=["x", "y", "yaw"], differential=True)
    models = SensorModels(*make(s))
    assert models.parts(pose(0.0, 1.0, 2.0, yaw=0.5), np.zeros(15)) == []  # needs a previous
    c, sn = math.cos(0.5), math.sin(0.5)
    # 0.5 s later: 1 m forward in the previous pose's frame and 0.1 rad of turn.
    (p,) = models.parts(pose(0.5, 1.0 + c, 2.0 + sn, yaw=0.6), np.zeros(15))
    assert list(p.idx) == [VX, VY, VYAW]
    np.testing.assert_allclose(p.z, [2.0, 0.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(np.diag(p.R), 0.02 * 0.5)  # (R_now + R_prev) dt
    assert models.skipped["pose0"].skipped == {"differential_first": 1}


def test_relative_pose_is_taken_from_the_first():
    s = Sensor(name="pose0", kind="pose", topic="/p", fuse=["x", "y", "yaw"], relative=True)
    models = SensorModels(*make(s))
    (p,) = models.parts(pose(0.0, 5.0, 5.0, yaw=1.0), np.zeros(15))
    np.testing.assert_allclose(p.z, 0.0, atol=1e-12)
    (p,) = models.parts(pose(1.0, 5.0 + math.cos(1), 5.0 + math.sin(1), yaw=1.2), np.zeros(15))
    np.testing.assert_allclose(p.z, [1.0, 0.0, 0.2], atol=1e-12)


def test_measurement_older_than_the_filter_is_corrected_without_prediction():
    a = Sensor(name="twist0", kind="twist", topic="/a", fuse=["vx"])
    b = Sensor(name="twist1", kind="twist", topic="/b", fuse=["vx"])
    ekf = Ekf(*make(a, b, frequency=10.0, sensor_timeout=1.0))
    ekf.process(twist(1.0, vx=1.0))
    ekf.process(twist(1.2, vx=1.0))  # the tick at 1.0 fuses the first: filter time 1.0
    assert ekf.filter.time == 1.0
    ekf.process(twist(0.5, vx=1.0, sensor="twist1"))
    traj = ekf.finish()
    st = ekf.summary()["sensors"]
    assert st["twist1"]["older_than_filter"] == 1 and st["twist1"]["fused"] == 1
    assert np.all(np.diff(traj.t) > 0)  # time never moved back
    assert traj.t[-1] == pytest.approx(1.2)


def test_sensor_timeout_predicts_on_the_timer():
    s = Sensor(name="twist0", kind="twist", topic="/t", fuse=["vx"])
    ekf = Ekf(*make(s, frequency=10.0, sensor_timeout=0.25))
    ekf.process(twist(0.0, vx=1.0))
    ekf.process(twist(2.0, vx=1.0))
    traj = ekf.finish()
    # Ticks every 0.1 s; with an empty queue the filter predicts once 0.25 s have passed
    # since its last time: at 0.3, 0.6, ..., 1.8; each published at its tick time.
    np.testing.assert_allclose(traj.t, [0.0, 0.3, 0.6, 0.9, 1.2, 1.5, 1.8, 2.0], atol=1e-9)
    np.testing.assert_allclose(traj.position[:, 0], traj.t, atol=1e-9)  # at 1 m/s
    summary = ekf.summary()
    assert summary["timeout_predictions"] == 6
    st = summary["sensors"]["twist0"]
    assert st["timeout_ticks"] == 17  # ticks 0.3 .. 1.9 found it silent past 0.25 s
    assert st["longest_silence"] == pytest.approx(2.0)


def test_gnss_lever_arm_initializes_and_linearizes():
    s = Sensor(name="gps", kind="gnss", topic="/fix", frame="gps")
    config, frames = make(s, transforms=[StaticTransform(parent="base_link", child="gps",
                                                         translation=(1.0, 0.0, 0.5))])
    ekf = Ekf(config, frames)
    fix = Gnss(0.0, "gps", "gps", math.nan, math.nan, math.nan, np.eye(3), FixStatus.FIX,
               np.array([10.0, 0.0, 0.5]))
    ekf.process(fix)
    ekf.finish()
    np.testing.assert_allclose(ekf.filter.x[:3], [9.0, 0.0, 0.0], atol=1e-12)
    # A fix the stream did not prepare (no local position yet) is a caller's error, said
    # plainly, not a silent skip.
    with pytest.raises(ValueError, match="MessageChecks"):
        ekf.process(Gnss(1.0, "gps", "gps", 0, 0, 0, np.eye(3), FixStatus.FIX, None))
        ekf.finish()
    # The antenna Jacobian w.r.t. orientation, against central differences.
    f = Filter(np.eye(15), np.eye(15), np.array([1, 2, 3, .1, -.2, .7] + [0] * 9, dtype=float))
    idx, arm = np.array([X, Y, Z]), np.array([1.0, -0.4, 0.5])
    _, h = f.innovation(idx, np.zeros(3), None, (arm, np.array([0, 1, 2])))
    for j in (ROLL, PITCH, YAW):
        hi, lo = f.x.copy(), f.x.copy()
        hi[j] += 1e-6
        lo[j] -= 1e-6
        ant = [(rpy_to_matrix(*v[3:6]) @ arm + v[:3]) for v in (hi, lo)]
        np.testing.assert_allclose(h[:, j], (ant[0] - ant[1]) / 2e-6, atol=1e-8)
    np.testing.assert_array_equal(h[:, :3], np.eye(3))


def test_make_estimator_builds_the_ekf_by_name():
    s = Sensor(name="twist0", kind="twist", topic="/t")
    config, frames = make(s)
    assert make_estimator("ekf", config, frames).name == "ekf"
    assert make_estimator("ekf_rts", config, frames).name == "ekf_rts"


def test_nan_fields_are_dropped_from_the_update():
    s = Sensor(name="twist0", kind="twist", topic="/t", fuse=["vx", "vyaw"])
    ekf = Ekf(*make(s))
    ekf.process(Twist(0.0, "twist0", "base_link", np.array([1.5, 0, 0]),
                      np.array([0, 0, np.nan]), np.eye(6) * 0.01))
    ekf.finish()
    st = ekf.summary()["sensors"]["twist0"]
    assert st["nan_fields_dropped"] == 1 and st["fused"] == 1  # vyaw dropped, vx fused
    assert ekf.filter.x[VX] == 1.5 and ekf.filter.x[VYAW] == 0.0


def test_advance_runs_the_ticks_due_without_a_new_message():
    s = Sensor(name="twist0", kind="twist", topic="/t", fuse=["vx"])
    ekf = Ekf(*make(s, frequency=10.0, sensor_timeout=10.0))
    assert ekf.advance(5.0) is None  # nothing heard yet: no clock to tick on
    ekf.process(twist(0.0, vx=1.0))
    ekf.process(twist(0.05, vx=1.0))
    # Offline, 0.05 waits for a later message; live, the tick at 0.1 s fuses it now.
    state = ekf.advance(0.12)
    assert state is not None and state.t == pytest.approx(0.05)
    assert state.position[0] == pytest.approx(0.05, abs=1e-9)  # 0.05 s at 1 m/s
    assert ekf.advance(0.15) is None  # no new data, no timeout: nothing new to publish


def test_trajectory_is_trajectory_from_states_bit_for_bit():
    # Ekf.finish() builds its Trajectory with np.array over the states (faster than
    # Trajectory.from_states' np.stack); the arrays must be the same.
    from graphloc.ekf.node import _trajectory
    from graphloc.trajectory import Trajectory

    s = Sensor(name="twist0", kind="twist", topic="/t", fuse=["vx", "vyaw"])
    ekf = Ekf(*make(s, frequency=10.0))
    for k in range(30):
        ekf.process(twist(0.05 * k, vx=1.0 + 0.01 * k, vyaw=0.2))
    ekf.finish()
    ours, theirs = _trajectory(ekf._states), Trajectory.from_states(ekf._states)
    assert len(ours) > 10
    for name in ("t", "position", "orientation", "linear_velocity", "angular_velocity",
                 "pose_covariance"):
        a, b = getattr(ours, name), getattr(theirs, name)
        assert a.dtype == b.dtype and a.flags.c_contiguous
        np.testing.assert_array_equal(a, b)
    assert len(_trajectory([])) == 0
