"""The filter core against hand computations: motion model, Jacobian, partial updates, gate."""

import math

import numpy as np
import pytest

from graphloc.config import Config, Sensor, StaticTransform
from graphloc.ekf import Ekf
from graphloc.ekf import filter as ekf_filter
from graphloc.ekf.fastpath import DirectImu
from graphloc.ekf.filter import (
    PITCH,
    ROLL,
    VX,
    VY,
    VYAW,
    YAW,
    Filter,
    X,
    Y,
    Z,
    inverse,
    transition,
    wrap,
)
from graphloc.ekf.parts import stack
from graphloc.ekf.sensors import SensorModels
from graphloc.ekf.ukf import UnscentedFilter
from graphloc.frames import FrameTree
from graphloc.measurements import Imu

TINY_Q = np.eye(15) * 1e-12


def _filter(x=None, p=None, q=TINY_Q):
    f = Filter(q, np.eye(15) * 1e-9 if p is None else p, x)
    f.initialized = True
    f.time = 0.0
    return f


def test_straight_line_at_constant_velocity():
    # Heading 0.3 rad, 2 m/s forward and 0.5 m/s to the left (omnidirectional model):
    # after 10 s the position is R(yaw) (v t) exactly, whatever the step.
    x = np.zeros(15)
    x[YAW], x[VX], x[VY] = 0.3, 2.0, 0.5
    f = _filter(x)
    for _ in range(100):
        f.predict(0.1)
    c, s = math.cos(0.3), math.sin(0.3)
    np.testing.assert_allclose(f.x[[X, Y, Z]], [10 * (2 * c - 0.5 * s), 10 * (2 * s + 0.5 * c), 0],
                               atol=1e-9)
    assert f.x[YAW] == pytest.approx(0.3)


def test_constant_acceleration_adds_half_a_t_squared():
    x = np.zeros(15)
    x[VX], x[12] = 1.0, 0.5  # 1 m/s, 0.5 m/s^2 forward
    f = _filter(x)
    f.predict(2.0)  # one step is exact for this model: 1*2 + 0.5*0.5*4 = 3
    assert f.x[X] == pytest.approx(3.0)
    assert f.x[VX] == pytest.approx(2.0)


def test_constant_turn_follows_the_circular_arc():
    v, w, T = 3.0, 0.4, 5.0  # radius 7.5 m, 2 rad of arc
    x = np.zeros(15)
    x[VX], x[VYAW] = v, w
    f = _filter(x)
    steps = 20000
    for _ in range(steps):
        f.predict(T / steps)
    # The model moves each step along the heading it starts with (a chord off by w dt / 2),
    # first order in dt: the gap to the arc after T is at most v * w * T * dt / 2 (7.5e-4 m).
    r = v / w
    expect = [r * math.sin(w * T), r * (1 - math.cos(w * T))]
    bound = v * w * T * (T / steps) / 2
    gap = np.linalg.norm(f.x[[X, Y]] - expect)
    assert 0.5 * bound < gap <= 1.01 * bound
    assert f.x[YAW] == pytest.approx(wrap(w * T), abs=1e-9)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    x = rng.normal(size=15)
    x[PITCH] = 0.4  # away from the pitch singularity
    dt = 0.07
    _, jac = transition(x, dt)
    num = np.zeros((15, 15))
    eps = 1e-6
    for j in range(15):
        d = np.zeros(15)
        d[j] = eps
        hi, _ = transition(x + d, dt)
        lo, _ = transition(x - d, dt)
        diff = hi - lo
        diff[ROLL:VX] = [wrap(a) for a in diff[ROLL:VX]]
        num[:, j] = diff / (2 * eps)
    np.testing.assert_allclose(jac, num, atol=1e-7)


def test_covariance_prediction_is_j_p_jt_plus_dt_q():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(15, 15))
    p = a @ a.T
    q = np.diag(rng.uniform(0.01, 0.1, 15))
    x = rng.normal(size=15) * 0.3
    f = _filter(x.copy(), p, q)
    f.predict(0.05)
    _, jac = transition(x, 0.05)
    np.testing.assert_allclose(f.P, jac @ p @ jac.T + 0.05 * q, atol=1e-12)


def test_scalar_update_by_hand():
    # P_vx = 4, R = 1: K = 4 / 5 = 0.8; x = 1 + 0.8 (2 - 1) = 1.8; P = (1 - 0.8)^2 4 + 0.8^2 = 0.8
    p = np.eye(15)
    p[VX, VX] = 4.0
    x = np.zeros(15)
    x[VX] = 1.0
    f = _filter(x, p)
    assert f.correct(np.array([VX]), np.array([2.0]), np.array([[1.0]]), math.inf)
    assert f.x[VX] == pytest.approx(1.8)
    assert f.P[VX, VX] == pytest.approx(0.8)


def test_masked_update_moves_only_measured_and_correlated_fields():
    rng = np.random.default_rng(5)
    # Correlation only inside {x, roll, vx} and inside {y, vy}; the rest independent.
    p = np.diag(rng.uniform(0.5, 2.0, 15))
    blk = [X, ROLL, VX]
    a = rng.normal(size=(3, 3))
    p[np.ix_(blk, blk)] = a @ a.T + np.eye(3)
    p[Y, VY] = p[VY, Y] = 0.3
    x0 = rng.normal(size=15) * 0.1
    idx = np.array([ROLL, VX])  # the mask: roll and vx only
    z = x0[idx] + np.array([0.2, -0.5])
    r = np.diag([0.04, 0.09])
    f = _filter(x0.copy(), p.copy())
    assert f.correct(idx, z, r, math.inf, angle_pos=(0,))
    # Hand computation with an explicit H.
    h = np.zeros((2, 15))
    h[0, ROLL] = h[1, VX] = 1.0
    k = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
    x_hand = x0 + k @ (z - h @ x0)
    i_kh = np.eye(15) - k @ h
    p_hand = i_kh @ p @ i_kh.T + k @ r @ k.T
    np.testing.assert_allclose(f.x, x_hand, atol=1e-12)
    np.testing.assert_allclose(f.P, p_hand, atol=1e-12)
    untouched = [i for i in range(15) if i not in blk]
    np.testing.assert_array_equal(f.x[untouched], x0[untouched])
    moved = np.flatnonzero(np.abs(f.x - x0) > 1e-12)
    assert set(moved) == set(blk)  # x moved only through its correlation with roll and vx


def test_angle_innovation_is_wrapped():
    x = np.zeros(15)
    x[YAW] = math.pi - 0.05
    p = np.eye(15)
    f = _filter(x, p)
    # A yaw of -pi + 0.05 is 0.1 rad ahead, not 2 pi - 0.1 behind.
    f.correct(np.array([YAW]), np.array([-math.pi + 0.05]), np.array([[1.0]]), math.inf,
              angle_pos=(0,))
    assert wrap(f.x[YAW] - (math.pi - 0.05)) == pytest.approx(0.05)
    assert -math.pi <= f.x[YAW] <= math.pi


def test_gate_rejects_outlier_and_passes_inlier():
    p = np.eye(15)  # S = P + R = 2 for a unit R
    f = _filter(np.zeros(15), p.copy())
    idx, r = np.array([X]), np.array([[1.0]])
    # Squared Mahalanobis distance 2.0^2 / 2 = 2 < 3^2: fused; 5^2 / 2 = 12.5 >= 9: rejected.
    assert f.correct(idx, np.array([2.0]), r, threshold=3.0)
    before = (f.x.copy(), f.P.copy())
    assert not f.correct(idx, np.array([f.x[X] + 5.0 * math.sqrt(f.P[X, X] + 1)]), r, 3.0)
    np.testing.assert_array_equal(f.x, before[0])
    np.testing.assert_array_equal(f.P, before[1])


def test_tiny_and_negative_variances_are_floored():
    f = _filter(np.zeros(15), np.eye(15))
    # A variance of -0.25 counts as 0.25: K = 1 / 1.25 = 0.8.
    f.correct(np.array([X]), np.array([1.0]), np.array([[-0.25]]), math.inf)
    assert f.x[X] == pytest.approx(0.8)
    g = _filter(np.zeros(15), np.eye(15) * 1e-9)
    g.correct(np.array([X]), np.array([1.0]), np.array([[0.0]]), math.inf)  # R -> 1e-9
    assert g.x[X] == pytest.approx(0.5)


def test_joint_update_equals_sequential_updates():
    # Why the EKF may fuse an IMU's ungated parts in one update: with a selection H and
    # independent noise, one stacked update equals the updates one after another.
    rng = np.random.default_rng(6)
    a = rng.normal(size=(15, 15))
    p = a @ a.T + np.eye(15)
    x = rng.normal(size=15) * 0.1
    i1, z1, r1 = np.array([ROLL, PITCH, YAW]), rng.normal(size=3) * 0.1, np.diag([0.1, 0.2, .3])
    i2, z2, r2 = np.array([VX, VYAW]), rng.normal(size=2), np.diag([0.05, 0.02])
    seq = _filter(x.copy(), p.copy())
    seq.correct(i1, z1, r1, math.inf, (0, 1, 2))
    seq.correct(i2, z2, r2, math.inf)
    joint = _filter(x.copy(), p.copy())
    r = np.zeros((5, 5))
    r[:3, :3], r[3:, 3:] = r1, r2
    joint.correct(np.concatenate([i1, i2]), np.concatenate([z1, z2]), r, math.inf, (0, 1, 2))
    np.testing.assert_allclose(joint.x, seq.x, atol=1e-12)
    np.testing.assert_allclose(joint.P, seq.P, atol=1e-10)


@pytest.mark.parametrize("m", [1, 2, 3, 5])
def test_small_inverse(m):
    rng = np.random.default_rng(m)
    a = rng.normal(size=(m, m))
    s = a @ a.T + np.eye(m)
    np.testing.assert_allclose(inverse(s) @ s, np.eye(m), atol=1e-12)


def test_initialization_sets_only_measured_fields():
    p0 = np.eye(15) * 1e-9
    f = Filter(TINY_Q, p0)
    f.initialize(np.array([VX, VYAW]), np.array([2.0, 0.1]), np.array([[0.1, 0.01], [0.01, 0.2]]))
    assert f.initialized
    expect = np.zeros(15)
    expect[VX], expect[VYAW] = 2.0, 0.1
    np.testing.assert_array_equal(f.x, expect)
    assert f.P[VX, VYAW] == 0.01 and f.P[VYAW, VYAW] == 0.2 and f.P[X, X] == 1e-9


def test_dynamic_process_noise_scales_the_pose_block_by_the_squared_speed():
    q = np.eye(15) * 0.1
    x = np.zeros(15)
    x[VX], x[VY] = 3.0, 4.0  # |twist| = 5
    f = Filter(q, np.zeros((15, 15)), x, dynamic_process_noise=True)
    scaled, scale = f.process_noise()
    assert scale == pytest.approx(25.0)
    np.testing.assert_allclose(np.diag(scaled), [2.5] * 6 + [0.1] * 9)


def test_large_inverse_is_numpys_and_a_singular_one_raises():
    # Above 3x3 inverse() is np.linalg.inv, and a singular S raises rather than filling the
    # filter with NaN.
    rng = np.random.default_rng(8)
    a = rng.normal(size=(8, 8))
    s = a @ a.T + np.eye(8)
    np.testing.assert_array_equal(inverse(s), np.linalg.inv(s))
    with pytest.raises(np.linalg.LinAlgError):
        inverse(np.ones((6, 6)))


def test_prediction_refills_its_jacobian_in_place():
    # Filter.predict reuses one F; each call must give the Jacobian at the current state.
    rng = np.random.default_rng(9)
    f = _filter(rng.normal(size=15) * 0.3)
    for _ in range(3):
        x = f.x.copy()
        jac, _ = f.predict(0.05)
        np.testing.assert_array_equal(jac, transition(x, 0.05)[1])


def test_dense_h_update_is_the_joseph_form():
    # A GNSS antenna on a lever arm: h(x) is not a selection, H has attitude columns.
    rng = np.random.default_rng(11)
    a = rng.normal(size=(15, 15))
    p = a @ a.T / 15 + np.eye(15) * 0.1
    x0 = rng.normal(size=15) * 0.2
    idx = np.array([X, Y, Z])
    lever = (np.array([0.5, -0.2, 1.1]), np.array([0, 1, 2]))
    z = x0[idx] + np.array([0.3, -0.1, 0.2])
    r = np.diag([0.07, 0.05, 0.09])
    f = _filter(x0.copy(), p.copy())
    _, h = f.innovation(idx, z, None, lever)
    assert f.correct(idx, z, r, math.inf, lever=lever)
    k = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
    i_kh = np.eye(15) - k @ h
    np.testing.assert_allclose(f.P, i_kh @ p @ i_kh.T + k @ r @ k.T, atol=1e-12)


def test_negligible_covariances_are_flushed_to_zero():
    # Entries far below any variance (which would decay into slow subnormal arithmetic)
    # become exact zeros at every FLUSH_EVERY-th correction; nothing else changes.
    p = np.eye(15)
    p[VX, VYAW] = p[VYAW, VX] = 1e-70
    f = _filter(np.zeros(15), p.copy())
    ref = _filter(np.zeros(15), p.copy())
    ref_flush, ekf_filter.NEGLIGIBLE = ekf_filter.NEGLIGIBLE, 0.0  # the reference: no flush
    try:
        for _ in range(ekf_filter.FLUSH_EVERY):
            ref.correct(np.array([X]), np.array([0.1]), np.array([[1.0]]), math.inf)
    finally:
        ekf_filter.NEGLIGIBLE = ref_flush
    for _ in range(ekf_filter.FLUSH_EVERY):
        f.correct(np.array([X]), np.array([0.1]), np.array([[1.0]]), math.inf)
    assert ref.P[VX, VYAW] == 1e-70 and f.P[VX, VYAW] == 0.0 and f.P[VYAW, VX] == 0.0
    keep = np.abs(ref.P) >= ekf_filter.NEGLIGIBLE
    np.testing.assert_array_equal(f.P[keep], ref.P[keep])
    np.testing.assert_array_equal(f.x, ref.x)


def _imu_setup(**sensor_kw):
    s = Sensor(name="imu0", kind="imu", topic="/imu", frame="imu_link",
               fuse=["vroll", "vpitch", "vyaw", "ax", "ay", "az"],
               remove_gravitational_acceleration=True, **sensor_kw)
    mount = StaticTransform(parent="base_link", child="imu_link", translation=(0.5, 0.1, 0.2),
                            rpy=(0.1, -0.2, 0.3))
    config = Config(sensors=(s,), static_transforms=(mount,))
    return config, FrameTree(config.static_transforms)


def _imu_message(t, rng, cov=1e-3):
    return Imu(t, "imu0", "imu_link", None, None, rng.normal(size=3) * 0.2, np.eye(3) * cov,
               rng.normal(size=3) + np.array([0, 0, 9.8]), np.eye(3) * cov)


def test_stacked_imu_is_the_stack_of_its_parts():
    # fastpath.DirectImu (SensorModels.stacked_imu), the direct path of an ungated IMU's
    # rates and accelerations, hands over the very update parts() and stacking would: a
    # miss builds it from the parts, a hit (the same covariances) computes z with the same
    # helpers.
    config, frames = _imu_setup()
    rng = np.random.default_rng(12)
    fast, ref = SensorModels(config, frames), SensorModels(config, frames)
    for k in range(4):
        x = rng.normal(size=15) * 0.3
        m = _imu_message(0.01 * k, rng, cov=1e-3 if k < 3 else 2e-3)
        got, want = fast.stacked_imu(m, x), stack(ref.parts(m, x))
        assert got.groups == want.groups == ("angular_velocity", "linear_acceleration")
        assert got.values == want.values and got.t == want.t and got.angle_pos is None
        np.testing.assert_array_equal(got.idx, want.idx)
        np.testing.assert_array_equal(got.R, want.R)
    x = np.zeros(15)
    assert fast.stacked_imu(_imu_message(0.0, rng), x) is None  # before the previous stamp
    bad = _imu_message(1.0, rng)
    bad.linear_acceleration[0] = math.nan
    assert fast.stacked_imu(bad, x) is None  # parts() drops the NaN field
    gated_config, gated_frames = _imu_setup(linear_acceleration_rejection_threshold=3.0)
    assert SensorModels(gated_config, gated_frames).stacked_imu(_imu_message(0.0, rng),
                                                               x) is None


def test_ekf_with_stacked_imu_equals_the_general_path(monkeypatch):
    config, frames = _imu_setup()
    rng = np.random.default_rng(13)
    stream = [_imu_message(0.01 * k, rng) for k in range(50)]
    fast = Ekf(config, frames)
    for m in stream:
        fast.process(m)
    fast.finish()
    monkeypatch.setattr(DirectImu, "__call__", lambda self, m, x: None)
    ref = Ekf(config, frames)
    for m in stream:
        ref.process(m)
    ref.finish()
    np.testing.assert_array_equal(fast.filter.x, ref.filter.x)
    np.testing.assert_array_equal(fast.filter.P, ref.filter.P)
    assert fast.summary() == ref.summary()


@pytest.mark.parametrize("unscented", [False, True])
@pytest.mark.parametrize("kernel", ["huber", "cauchy"])
def test_a_robust_kernel_inflates_r_by_its_weight_by_hand(kernel, unscented):
    # P_x = 3, R = 1: S = 4; z = 10 is at Mahalanobis distance d = 10 / 2 = 5. Huber (k =
    # 1.345): w = k / d, R / w = 5 / 1.345 = 3.7175; Cauchy (k = 2.3849): w = 1 / (1 +
    # (d / k)^2), R / w = 1 + 4.3955 = 5.3955. Then the Kalman update with that R.
    width = {"huber": 1.345, "cauchy": 2.3849}[kernel]
    inflated = {"huber": 5.0 / 1.345, "cauchy": 1.0 + (5.0 / 2.3849) ** 2}[kernel]
    p = np.eye(15)
    p[X, X] = 3.0
    if unscented:  # the textbook UKF: on a selection, the Kalman filter
        f = UnscentedFilter(TINY_Q, p, None, letter=False)
        f.initialized, f.time = True, 0.0
    else:
        f = _filter(np.zeros(15), p)
    assert f.correct(np.array([X]), np.array([10.0]), np.array([[1.0]]), math.inf,
                     robust=(kernel, width))
    k = 3.0 / (3.0 + inflated)
    assert f.x[X] == pytest.approx(10.0 * k, rel=1e-12)
    assert f.P[X, X] == pytest.approx((1 - k) ** 2 * 3.0 + k * k * inflated, rel=1e-12)
    # Within the Huber width (d = 1 / 2 = 0.5) the update is the plain one
    plain = _filter(np.zeros(15), p)
    assert plain.correct(np.array([X]), np.array([1.0]), np.array([[1.0]]), math.inf,
                         robust=("huber", 1.345))
    assert plain.x[X] == pytest.approx(0.75, rel=1e-12)
