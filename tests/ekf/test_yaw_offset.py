"""The filters' yaw offset states (graphloc/ekf/yaw_offset.py) against hand computations: the
start from the filter's yaw, the random walk, a yaw fused through the offset as the Kalman
filter by the book (EKF and UKF), and the point of the state: a constant offset error is
not averaged away by many yaws."""

import math

import numpy as np
import pytest

from graphloc.config import Config, EkfConfig, Sensor
from graphloc.ekf import Ekf
from graphloc.ekf.filter import YAW, Filter, N
from graphloc.ekf.sensors import SensorModels
from graphloc.ekf.ukf import UnscentedFilter
from graphloc.ekf.yaw_offset import OffsetObservation, YawOffsets
from graphloc.frames import FrameTree, rpy_to_quat
from graphloc.measurements import Imu

_IMU_YAW = (False,) * 5 + (True,) + (False,) * 9  # robot_localization's mask: yaw alone


def _config(**imu) -> Config:
    return Config(sensors=(
        Sensor(name="gps", kind="gnss", topic="/fix", gnss_error="white"),
        Sensor(name="imu", kind="imu", topic="/imu", fuse=_IMU_YAW, **imu)), ekf=EkfConfig())


def _core(core_cls=Filter, core_kw=None, **imu) -> tuple[Filter, YawOffsets]:
    """A core with one aligned IMU (``imu``: its sensor settings), Q zero."""
    offsets = YawOffsets(_config(**imu), N)
    rng = np.random.default_rng(7)
    a = rng.normal(size=(N, N)) * 0.1
    core = core_cls(np.zeros((N, N)), a @ a.T + np.eye(N) * 0.01, None, False,
                    yaw_offsets=offsets, **(core_kw or {}))
    core.initialized, core.time = True, 0.0
    return core, offsets


def test_an_aligned_imu_adds_one_state_and_without_gnss_none():
    assert YawOffsets(_config(), N).extra == 1
    assert Ekf(_config(), FrameTree(())).filter.n == N + 1
    alone = Config(sensors=(Sensor(name="imu", kind="imu", topic="/imu", fuse=_IMU_YAW),),
                   ekf=EkfConfig())
    assert Ekf(alone, FrameTree(())).filter.n == N  # the world is the odometry frame


def test_start_is_the_yaw_minus_the_source_with_the_yaws_covariance():
    core, offsets = _core()
    assert offsets.column("imu") is None  # no prior: unknown, its yaw not fused
    x0, p0 = core.x.copy(), core.P.copy()
    x0[YAW] = 0.3
    core.x, core.P = offsets.start("imu", x0, p0, source_yaw=-1.7, variance=0.01,
                                   yaw_ahead=0.05)
    d = offsets.column("imu")
    assert d == N
    assert core.x[d] == pytest.approx(0.3 + 0.05 + 1.7)  # d = yaw - source yaw
    np.testing.assert_array_equal(core.P[d, :N], p0[YAW, :N])  # d moves with the yaw
    assert core.P[d, d] == pytest.approx(p0[YAW, YAW] + 0.01)
    # the yaw minus d has the measurement's variance alone: the source's yaw is what d is
    h = np.zeros(N + 1)
    h[YAW], h[d] = 1.0, -1.0
    assert h @ core.P @ h == pytest.approx(0.01, rel=1e-12)


def test_a_prior_starts_the_offset_and_its_random_walk_grows_the_variance():
    core, offsets = _core(yaw_offset=0.25, yaw_offset_sigma=0.1, yaw_offset_random_walk=0.02)
    d = offsets.column("imu")
    assert d == N and core.x[d] == 0.25 and core.P[d, d] == pytest.approx(0.01)
    core.predict(50.0)  # Q is zero: only the random walk moves d
    assert core.P[d, d] == pytest.approx(0.01 + 0.02**2 * 50.0, rel=1e-12)
    assert core.x[d] == 0.25


@pytest.mark.parametrize("core_cls,kw", [(Filter, {}), (UnscentedFilter, {"letter": False})])
def test_a_yaw_through_the_offset_is_the_kalman_update_with_h_yaw_minus_d(core_cls, kw):
    core, offsets = _core(core_cls, kw, yaw_offset=1.2, yaw_offset_sigma=0.2)
    d = offsets.column("imu")
    x = core.x.copy()
    x[YAW] = 0.4
    core.x = x
    p = core.P.copy()
    z, r = -0.75, np.array([[0.004]])
    h = np.zeros((1, N + 1))
    h[0, YAW], h[0, d] = 1.0, -1.0
    s = h @ p @ h.T + r
    k = p @ h.T @ np.linalg.inv(s)
    x_kf = x + k @ (np.array([z]) - h @ x)
    p_kf = (np.eye(N + 1) - k @ h) @ p
    assert core.correct(np.array([YAW]), np.array([z]), r, math.inf, (0,),
                        offset=OffsetObservation("imu", 0, d))
    np.testing.assert_allclose(core.x, x_kf, atol=1e-9)
    np.testing.assert_allclose(core.P, p_kf, atol=1e-9)


def test_a_constant_offset_error_is_not_averaged_away():
    """n yaws of variance R through an offset of prior variance s2, nothing else: the yaw's
    variance stays about s2 (the offset's error is one error, shared by every yaw), not
    (s2 + R) / n as when the offset's variance is added to each yaw as if it were white.
    By hand: n yaws are one of variance R / n; the prior diag(py, s2) and h = [1, -1] give
    P_yy = py - py^2 / (py + s2 + R / n)."""
    core, offsets = _core(yaw_offset=0.0, yaw_offset_sigma=0.1, yaw_offset_random_walk=0.0)
    p = core.P.copy()
    p[YAW, :] = p[:, YAW] = 0.0
    p[YAW, YAW] = 100.0  # the yaw unknown but for the IMU
    core.P = p
    obs = OffsetObservation("imu", 0, offsets.column("imu"))
    r, n = 1e-4, 1000
    for _ in range(n):
        core.correct(np.array([YAW]), np.array([0.0]), np.array([[r]]), math.inf, (0,),
                     offset=obs)
    assert core.P[YAW, YAW] == pytest.approx(100.0 - 100.0**2 / (100.0 + 0.01 + r / n),
                                             rel=1e-6)
    assert core.P[YAW, YAW] > 0.0099  # (white: (0.01 + 1e-4) / 1000 = 1e-5)


def test_a_relative_imu_starts_its_offset_from_the_yaw_it_measures():
    """_relative turns each orientation by the first one's inverse: the yaw its offset
    starts from is that turned yaw (0.8 - 0.5 = 0.3 rad), as its parts fuse it."""
    models = SensorModels(_config(relative=True), FrameTree(()))
    for k, yaw in enumerate((0.5, 0.8)):
        models.parts(Imu(float(k), "imu", "", rpy_to_quat(0.0, 0.0, yaw), np.eye(3) * 1e-3,
                         None, None, None, None), np.zeros(N + 1))
    assert models.source_yaw["imu"][1] == pytest.approx(0.3, abs=1e-12)


def test_the_offsets_history_is_wrapped_as_the_graphs():
    core, offsets = _core(yaw_offset=math.radians(179.0), yaw_offset_sigma=0.1)
    x = core.x.copy()
    x[offsets.column("imu")] = math.radians(182.0)  # d is a plain number in the state
    offsets.record(0.0, x, core.P)
    assert offsets.summary()["imu"]["yaw_offset_deg"] == pytest.approx(-178.0)
