"""The smoother end to end on small synthetic drives whose truth is known exactly."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from graph_helpers import with_graph

from graphloc import kinematics
from graphloc.config import Config, Sensor, StaticTransform
from graphloc.frames import FrameTree, quat_to_rpy
from graphloc.graph import GraphSmoother
from graphloc.measurements import Ackermann, FixStatus, Gnss, Imu, Twist
from graphloc.sources import MessageChecks, StreamReport

WHEELBASE = 2.7
ARM = (1.0, 0.5, 1.5)  # antenna in base_link


def _config(*sensors: Sensor, two_d: bool = True) -> Config:
    return Config(
        sensors=sensors, two_d_mode=two_d,
        static_transforms=(StaticTransform(parent="base_link", child="gps", translation=ARM),),
        vehicle={"wheelbase": WHEELBASE},
    )


def _drive(duration: float = 40.0, speed: float = 5.0, steering: float = 0.05):
    """Truth (x, y, yaw) at 50 Hz for a constant-speed, constant-steering arc."""
    dt = 0.02
    pose = np.array([0.0, 0.0, 0.3])
    out = []
    for k in range(round(duration / dt) + 1):
        out.append((k * dt, pose.copy()))
        pose = kinematics.integrate(pose, speed, steering, WHEELBASE, dt)
    return out


def _antenna(pose: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([pose[0] + c * ARM[0] - s * ARM[1], pose[1] + s * ARM[0] + c * ARM[1],
                     ARM[2]])


def _fix(t: float, pose: np.ndarray, status: FixStatus = FixStatus.FIX) -> Gnss:
    return Gnss(t, "gps", "gps", math.nan, math.nan, math.nan, np.eye(3) * 1e-4, status,
                _antenna(pose))


@pytest.mark.parametrize("backend", ["isam2", "fixed_lag", "batch", "batch_fixed_lag"])
def test_ackermann_and_gnss_with_lever_arm(backend):
    speed, steering = 5.0, 0.05
    config = _config(Sensor(name="chassis", kind="ackermann", topic="/a"),
                     Sensor(name="gps", kind="gnss", topic="/fix"))
    if backend == "batch_fixed_lag":
        # Its covariance is a dense inversion of the whole window at every keyframe (the
        # cube of the window: over 5 s, the slowest test of the suite); a 2 s window, as
        # the husky and fault tests give it.
        config = with_graph(config, lag=2.0)
    smoother = GraphSmoother(config, FrameTree(config.static_transforms), backend)
    report = StreamReport()
    prepare = MessageChecks(config, report)  # as the stream prepares every message

    def process(m):
        prepared = prepare(m)
        return None if prepared is None else smoother.process(prepared)

    truth = _drive(speed=speed, steering=steering)
    fixes_at = {round(t, 2) for t, _ in truth if abs(t - round(t)) < 1e-9}
    outputs = []
    for t, pose in truth:
        if round(t, 2) in fixes_at:
            # One fix a second, with a bad one (no fix) that must be skipped.
            status = FixStatus.NO_FIX if round(t) == 7 else FixStatus.FIX
            # Stamped 3 ms after the chassis sample: between samples, as fixes come.
            at_fix = kinematics.integrate(pose, speed, steering, WHEELBASE, 0.003)
            outputs.append(process(_fix(t + 0.003, at_fix, status)))
        outputs.append(process(Ackermann(t, "chassis", "base_link", speed, steering,
                                         0.01, 1e-4)))
    states = [s for s in outputs if s is not None]
    assert states, "never initialized"
    # Start-up waited for GNSS motion (heading_baseline metres): nothing before.
    assert states[0].t >= 1.0
    final = smoother.finish()
    truth_t = np.array([t for t, _ in truth])
    truth_xy = np.array([p[:2] for _, p in truth])
    truth_yaw = np.array([p[2] for _, p in truth])
    err = [np.linalg.norm(final.position[i, :2] - [np.interp(t, truth_t, truth_xy[:, 0]),
                                                   np.interp(t, truth_t, truth_xy[:, 1])])
           for i, t in enumerate(final.t)]
    assert max(err) < 0.05, backend
    yaw = np.array([quat_to_rpy(q)[2] for q in final.orientation])
    yaw_err = np.angle(np.exp(1j * (yaw - np.interp(final.t, truth_t, truth_yaw))))
    assert np.max(np.abs(yaw_err)) < 0.01
    assert np.max(np.abs(final.position[:, 2])) < 0.05  # two_d_mode: z stays at the start's
    s = smoother.summary()
    assert report["gps"].dropped == {"no_fix": 1}
    assert s["factors"]["ackermann"] >= len(final) - 1
    assert s["factors"]["planar"] >= len(final) - 1
    assert s["recoveries"] == 0
    # Keyframes: every 0.1 s, and none closer than min_keyframe_gap.
    gaps = np.diff(final.t)
    assert gaps.min() >= smoother.cfg.min_keyframe_gap - 1e-9
    assert gaps.max() <= smoother.cfg.keyframe_period + 0.021


def test_twist_only_dead_reckons_in_the_odom_frame():
    # No absolute sensor: the first keyframe is the odom origin, heading zero, and a
    # masked twist (vx, vyaw fused) drives the arc exactly.
    config = _config(Sensor(name="wheels", kind="twist", topic="/tw",
                            fuse=["vx", "vy", "vyaw"]), two_d=False)
    smoother = GraphSmoother(config, FrameTree(config.static_transforms), "isam2")
    v, w = 2.0, 0.2
    cov = np.diag([1e-4, 1e-4, 1.0, 1.0, 1.0, 1e-4])
    last = None
    for k in range(501):
        last = smoother.process(Twist(k * 0.02, "wheels", "base_link", np.array([v, 0.0, 0.0]),
                                      np.array([0.0, 0.0, w]), cov)) or last
    final = smoother.finish()
    inc, _ = kinematics.arc_increment(v, w, final.t[-1] - final.t[0])
    np.testing.assert_allclose(final.position[-1, :2], inc[:2], atol=1e-3)
    assert quat_to_rpy(final.orientation[-1])[2] == pytest.approx(inc[2], abs=1e-3)
    np.testing.assert_allclose(last.linear_velocity[:2], [v, 0.0], atol=1e-2)
    assert smoother.summary()["factors"]["odometry"] == len(final) - 1


def _circle_imu_and_fixes(silent: tuple[float, float], turn_after: float | None = None,
                          fixes_too: bool = False):
    """A car at 8 m/s turning 0.3 rad/s (0 rad/s from ``turn_after`` on), on flat ground:
    exact 100 Hz IMU samples in base_link (specific force v w left plus g up, gyro w) and
    exact 1 Hz fixes of base_link. The IMU (and, ``fixes_too``, GNSS) is silent over
    ``silent``."""
    v, dt = 8.0, 0.01
    x = y = yaw = 0.0
    truth, ms = [], []
    for k in range(3001):
        t = k * dt
        w = 0.3 if turn_after is None or t < turn_after else 0.0
        truth.append((t, x, y))
        if not silent[0] < t < silent[1]:
            ms.append(Imu(t, "imu", "base_link", None, None, np.array([0.0, 0.0, w]),
                          np.eye(3) * 1e-6, np.array([0.0, v * w, 9.81]), np.eye(3) * 1e-4))
        if k % 100 == 50 and not (fixes_too and silent[0] < t < silent[1]):
            ms.append(Gnss(t, "gps", "base_link", math.nan, math.nan, math.nan,
                           np.eye(3) * 1e-4, FixStatus.FIX, np.array([x, y, 0.0])))
        # Exact arc over dt (constant w in the step).
        if w:
            x += v / w * (math.sin(yaw + w * dt) - math.sin(yaw))
            y -= v / w * (math.cos(yaw + w * dt) - math.cos(yaw))
        else:
            x, y = x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw)
        yaw += w * dt
    return truth, ms


def _imu_factor_spans(smoother: GraphSmoother, stamps: np.ndarray) -> list[tuple[float, float]]:
    """(preintegrated time, keyframe interval) of every IMU factor batch's log holds."""
    spans = []
    for k in range(smoother.backend.graph.size()):
        f = smoother.backend.graph.at(k)
        if isinstance(f, gtsam.CombinedImuFactor):
            i, j = (gtsam.Symbol(f.keys()[n]).index() for n in (0, 2))
            spans.append((f.preintegratedMeasurements().deltaTij(), stamps[j] - stamps[i]))
    return spans


# The bounds sit on the fixes' own 1 cm: the first case's largest error is outside the
# dropout (at 7.6 s), 0.97 cm, or 1.005 cm with the poses' translation relinearized only
# past 0.5 m; either is inside the final solve's convergence tolerance.
@pytest.mark.parametrize("silent,turn_after,cut,fixes_too,bound", [
    ((10.045, 11.6), None, 10.07, False, 0.011), ((10.045, 11.6), 10.8, 10.07, False, 0.05),
    ((20.045, 20.13), None, None, False, 0.01), ((10.045, 13.6), None, 10.07, True, 0.02)])
def test_imu_dropout_holds_the_last_sample_loosely(silent, turn_after, cut, fixes_too, bound):
    """Without IMU in a turn. Held, its last sample is the exact motion while the turn goes
    on (also for 3.5 s without fixes: held in steps of the IMU period, the arc stays an arc);
    when the car straightens inside the dropout it is 0.19 rad wrong, and the fixes must
    decide (the outage's noise lets them). A keyframe is cut where the IMU fell silent (3
    periods after its last sample) unless that is too close to the last one, as after the
    20.03 s keyframe, and one is made at its first sample after: every factor spans its
    interval."""
    config = Config(sensors=(Sensor(name="imu", kind="imu", topic="/imu", imu_noise={
        "accel_noise_density": 0.01, "gyro_noise_density": 1e-4,
        "accel_bias_random_walk": 1e-4, "gyro_bias_random_walk": 1e-5}),
        # The fixes are exact: white (1 cm), no receiver bias.
        Sensor(name="gps", kind="gnss", topic="/fix", gnss_error="white")),
        graph={"nonholonomic_sigma": 0.1})
    smoother = GraphSmoother(config, FrameTree(()), "batch")
    truth, ms = _circle_imu_and_fixes(silent, turn_after, fixes_too)
    for m in ms:
        smoother.process(m)
    final = smoother.finish()
    tt, tx, ty = (np.array(c) for c in zip(*truth, strict=True))
    err = np.hypot(final.position[:, 0] - np.interp(final.t, tt, tx),
                   final.position[:, 1] - np.interp(final.t, tt, ty))
    s = smoother.summary()
    print(f"\nIMU silent {silent} s, turn ends at {turn_after}, fixes too {fixes_too}: max "
          f"error {err.max():.4f} m; factors {s['factors']}")
    assert np.any(np.isclose(final.t, silent[1]))
    if cut is not None:
        assert np.any(np.isclose(final.t, cut))
    assert s["factors"]["imu_outage"] >= 1 and s["recoveries"] == 0
    assert s["factors"]["nonholonomic"] == s["factors"]["imu"]  # measured intervals only
    spans = _imu_factor_spans(smoother, final.t)
    assert len(spans) == len(final) - 1
    np.testing.assert_allclose(*zip(*spans, strict=True), atol=1e-9)
    assert err.max() < bound


def test_only_an_absolute_height_counts_as_measuring_one():
    # The start-up's rule for holding the height at z = 0 (startup._measures_height): a
    # robot_localization mask may flag z on an IMU or a twist, which measure none, and a
    # differential pose measures only its changes.
    from graphloc.graph.startup import _measures_height

    def cfg(*sensors: Sensor) -> Config:
        return Config(sensors=(Sensor(name="gps", kind="gnss", topic="/fix", fuse=["x", "y"]),
                               *sensors))

    flagged = [True] * 15
    assert not _measures_height(cfg())
    assert not _measures_height(cfg(Sensor(name="imu", kind="imu", topic="/imu", fuse=flagged),
                                    Sensor(name="tw", kind="twist", topic="/tw", fuse=flagged)))
    assert not _measures_height(cfg(Sensor(name="p", kind="pose", topic="/p", fuse=flagged,
                                           differential=True)))
    assert _measures_height(cfg(Sensor(name="p", kind="pose", topic="/p", fuse=["x", "z"])))
    assert _measures_height(Config(sensors=(Sensor(name="gps", kind="gnss", topic="/fix"),)))
