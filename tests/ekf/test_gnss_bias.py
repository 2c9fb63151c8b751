"""The filters' GNSS bias states (graphloc/ekf/gnss_bias.py) against hand computations: the
Gauss-Markov step, a biased fix's update as the Kalman filter by the book, the split of a
fix's covariance, and robot_localization's 15 states where errors are white."""

import math

import numpy as np
import pytest

from graphloc.config import Config, EkfConfig, Sensor
from graphloc.ekf import Ekf, Ukf
from graphloc.ekf.filter import Filter, N
from graphloc.ekf.gnss_bias import BiasObservation, GnssBiases
from graphloc.ekf.ukf import UnscentedFilter
from graphloc.frames import FrameTree
from graphloc.measurements import FixStatus, Gnss

B = np.diag([0.36, 0.25, 0.81])  # a stationary bias covariance (m^2)


def _config(**gps) -> Config:
    return Config(sensors=(Sensor(name="gps", kind="gnss", topic="/fix", **gps),),
                  ekf=EkfConfig())


def _started(core_cls=Filter, **kw) -> tuple[Filter, GnssBiases]:
    """A core with one code receiver (bias share 0.75, tau 60 s) whose first fix has been
    seen (bias states at 0, covariance B)."""
    biases = GnssBiases(_config())
    rng = np.random.default_rng(4)
    a = rng.normal(size=(N, N)) * 0.1
    core = core_cls(np.eye(N) * 1e-3, a @ a.T + np.eye(N) * 0.01, None, False,
                    gnss_biases=biases, **kw)
    core.initialized, core.time = True, 0.0
    receiver = biases.receivers["gps"]
    receiver.resolved(int(FixStatus.FIX))
    core.observe_bias(BiasObservation("gps", np.arange(3), receiver.cols, B))
    return core, biases


def test_a_code_receiver_adds_three_states_and_a_white_one_none():
    assert GnssBiases(_config()).extra == 3
    assert GnssBiases(_config(gnss_error="white")).extra == 0
    config = _config(gnss_error="white")
    assert Ekf(config, FrameTree(())).filter.n == N  # robot_localization's 15


def test_gauss_markov_step_by_hand_and_two_half_steps_are_one_step():
    core, biases = _started()
    cols = biases.receivers["gps"].cols
    x = core.x.copy()
    x[cols] = [1.0, -2.0, 0.5]
    core.x = x
    p0 = core.P.copy()
    core.predict(6.0)
    phi = math.exp(-6.0 / 60.0)
    np.testing.assert_allclose(core.x[cols], phi * np.array([1.0, -2.0, 0.5]), rtol=1e-12)
    np.testing.assert_allclose(core.P[np.ix_(cols, cols)],
                               phi**2 * p0[np.ix_(cols, cols)] + (1 - phi**2) * B, rtol=1e-12)
    # the bias's cross-covariance with the 15 follows F, scaled by phi
    two, _ = _started()
    two.x = x
    two.predict(3.0)
    two.predict(3.0)
    np.testing.assert_allclose(two.x[cols], core.x[cols], rtol=1e-12)
    np.testing.assert_allclose(two.P[np.ix_(cols, cols)], core.P[np.ix_(cols, cols)], rtol=1e-12)


def _kalman_fix(x, p, z, r, cols):
    """A fix of x, y, z plus the bias: the Kalman filter by the book, H = [I 0 | I]."""
    h = np.zeros((3, len(x)))
    h[:, :3] = np.eye(3)
    h[np.arange(3), cols] = 1.0
    s = h @ p @ h.T + r
    k = p @ h.T @ np.linalg.inv(s)
    return x + k @ (z - h @ x), (np.eye(len(x)) - k @ h) @ p


@pytest.mark.parametrize("core_cls,kw", [(Filter, {}), (UnscentedFilter, {"letter": False})])
def test_a_biased_fix_is_the_kalman_update_with_the_bias_columns(core_cls, kw):
    """The EKF's dense H, and the textbook UKF (its points carry p + b through the antenna's
    extra columns; the measurement is linear, so the transform is exact)."""
    core, biases = _started(core_cls, **kw)
    cols = biases.receivers["gps"].cols
    x0, p0 = core.x.copy(), core.P.copy()
    z, r = np.array([0.4, -0.3, 0.1]), np.eye(3) * 0.09
    obs = BiasObservation("gps", np.arange(3), cols, B)
    assert core.correct(np.arange(3), z, r, math.inf, bias=obs)
    x, p = _kalman_fix(x0, p0, z, r, cols)
    np.testing.assert_allclose(core.x, x, atol=1e-9)
    np.testing.assert_allclose(core.P, p, atol=1e-9)
    # the fix is shared between position and bias by their covariances: both moved
    assert np.all(np.abs(core.x[cols]) > 1e-3)


def test_a_fix_splits_into_white_noise_and_the_bias_share():
    config = _config()
    ekf = Ekf(config, FrameTree(()))
    reported = np.diag([0.64, 0.64, 2.56])
    fix = Gnss(0.0, "gps", "base_link", math.nan, math.nan, math.nan, reported, FixStatus.SBAS_FIX,
               np.array([1.0, 2.0, 3.0]))
    (part,) = ekf.models.parts(fix, ekf.filter.x)
    np.testing.assert_allclose(part.R, 0.25 * reported)  # code: 3/4 of the variance is bias
    assert part.bias is not None
    np.testing.assert_allclose(part.bias.stationary, 0.75 * reported)
    np.testing.assert_array_equal(part.bias.cols, [N, N + 1, N + 2])
    # the first fix initializes the position with its whole covariance
    ekf.process(fix)
    ekf.finish()
    np.testing.assert_allclose(ekf.filter.P[:3, :3], reported, rtol=1e-9)
    summary = ekf.summary()["gnss_bias"]["gps"]
    assert summary["model"] == "code" and summary["time_constant_s"] == 60.0


def test_bias_follows_a_constant_offset_between_fixes_and_a_twist():
    """Fixes 1 m east of a vehicle whose twist says it stands still: with the bias states
    the filter splits the offset between the position and the bias, and its position sigma
    stays above the bias's share, where a white receiver shrinks it with every fix."""
    from graphloc.measurements import Twist

    sigmas = {}
    for error in ("code", "white"):
        config = Config(sensors=(Sensor(name="gps", kind="gnss", topic="/fix", gnss_error=error),
                                 Sensor(name="twist0", kind="twist", topic="/t",
                                        fuse=["vx", "vy", "vyaw"])),
                        ekf=EkfConfig(process_noise_covariance=[1e-9] * 15))
        for ekf in (Ekf(config, FrameTree(())), Ukf(config, FrameTree(()))):  # type: ignore[assignment]
            # (a vehicle at rest traces no track: say its heading is known, as a compass
            # with a known offset would; the bias starts only then)
            ekf.heading.heading_known = True
            for k in range(300):  # 60 s at 5 Hz
                t = 0.2 * k
                ekf.process(Twist(t + 0.1, "twist0", "base_link", np.zeros(3), np.zeros(3),
                                  np.eye(6) * 1e-4))
                ekf.process(Gnss(t, "gps", "base_link", math.nan, math.nan, math.nan,
                                 np.eye(3) * 1.0, FixStatus.FIX, np.array([1.0, 0.0, 0.0])))
            ekf.finish()
            sigmas[(error, ekf.name)] = math.sqrt(ekf.filter.P[0, 0])
    # white: 1 m^2 averaged over 300 fixes, 1/sqrt(300) = 0.058 m (the UKF on
    # robot_localization's letter shrinks P by K P_zz K^T, less than the Kalman filter);
    # code: the bias (0.75 m^2, tau 60 s) cannot be averaged away in a minute
    assert sigmas[("white", "ekf")] == pytest.approx(1 / math.sqrt(300), rel=0.1)
    for name in ("ekf", "ukf"):
        assert sigmas[("code", name)] > 0.5
        assert sigmas[("code", name)] > 2 * sigmas[("white", name)]


def test_two_receivers_each_have_their_own_states():
    """Two code receivers: 21 states; a fix of the second moves its bias, not the first's
    (which has seen no fix: unit variance, uncorrelated), and each steps with its own B."""
    config = Config(sensors=(Sensor(name="gps", kind="gnss", topic="/fix"),
                             Sensor(name="gps2", kind="gnss", topic="/fix2")),
                    ekf=EkfConfig())
    ekf = Ekf(config, FrameTree(()))
    ekf.heading.heading_known = True  # (no track needed: this is about the bias states)
    core = ekf.filter
    assert core.n == N + 6
    first, second = (ekf.filter.biases.receivers[n].cols for n in ("gps", "gps2"))  # type: ignore[union-attr]
    np.testing.assert_array_equal(first, [N, N + 1, N + 2])
    np.testing.assert_array_equal(second, [N + 3, N + 4, N + 5])
    for k in range(10):
        ekf.process(Gnss(0.2 * k, "gps2", "base_link", math.nan, math.nan, math.nan,
                         np.eye(3) * 0.64, FixStatus.FIX, np.array([1.0, 0.0, 0.0])))
    ekf.finish()
    p = core.P
    np.testing.assert_allclose(p[np.ix_(first, first)], np.eye(3))  # untouched
    np.testing.assert_allclose(p[first][:, :N], 0.0)
    assert np.abs(p[second][:, :3]).max() > 1e-3  # the second's bias is tied to the position
    assert ekf.summary()["gnss_bias"]["gps2"]["model"] == "code"
    assert "bias_m" not in ekf.summary()["gnss_bias"]["gps"]
    phi, noise = core.biases.step(1.0)  # type: ignore[union-attr]
    ph = math.exp(-1.0 / 60.0)
    np.testing.assert_allclose(phi, [1.0] * 3 + [ph] * 3)
    np.testing.assert_allclose(noise[3:, 3:], (1 - ph * ph) * 0.75 * 0.64 * np.eye(3))
    np.testing.assert_allclose(noise[:3, :3], 0.0)


def test_a_first_fix_leaves_the_antenna_with_its_white_share():
    """The first fix initializes the position at its whole covariance W + B and the bias at
    B; the antenna p + b is then known to W (cov(p, b) = -B), as one fix says of it."""
    ekf = Ekf(_config(), FrameTree(()))
    reported = np.diag([0.64, 0.64, 2.56])
    ekf.process(Gnss(0.0, "gps", "base_link", math.nan, math.nan, math.nan, reported,
                     FixStatus.FIX, np.array([1.0, 2.0, 3.0])))
    ekf.finish()
    p = ekf.filter.P
    h = np.zeros((3, ekf.filter.n))
    h[:, :3] = np.eye(3)
    h[:, N:N + 3] = np.eye(3)
    np.testing.assert_allclose(h @ p @ h.T, 0.25 * reported, atol=1e-12)
    np.testing.assert_allclose(p[:3, :3], reported, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(p) > -1e-12)


def test_a_bias_share_of_zero_is_a_white_receiver():
    assert GnssBiases(_config(gnss_bias_fraction=0.0)).extra == 0
