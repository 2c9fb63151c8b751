"""The RTS smoother against batch least squares, its independent answer."""

import numpy as np
import pytest

from graphloc.config import Config, EkfConfig, Sensor
from graphloc.ekf import Ekf
from graphloc.ekf.rts import RtsHistory
from graphloc.frames import FrameTree, rpy_to_quat
from graphloc.measurements import Pose


@pytest.mark.parametrize("extra", [0, 3])
def test_rts_equals_batch_least_squares_on_a_linear_model(extra):
    """extra: states beyond the 15 with a noise of their own per step, not dt Q (the GNSS
    bias states' Gauss-Markov noise, ekf/gnss_bias.py)."""
    rng = np.random.default_rng(11)
    n15, steps, dt = 15, 12, 0.1
    n = n15 + extra
    q15 = np.diag(rng.uniform(0.01, 0.1, n15))
    q_bias = [np.diag(rng.uniform(0.001, 0.01, extra)) for _ in range(steps)]
    noise = []  # each step's whole process noise
    for k in range(steps):
        w = np.zeros((n, n))
        w[:n15, :n15] = dt * q15
        w[n15:, n15:] = q_bias[k]
        noise.append(w)
    m0 = rng.normal(size=n) * 0.1
    p0 = np.diag(rng.uniform(0.05, 0.2, n))
    fs = [np.eye(n) + 0.05 * rng.normal(size=(n, n)) for _ in range(steps)]
    hs, zs, rs = [], [], []
    for _ in range(steps):
        fields = rng.choice(n, size=4, replace=False)
        h = np.zeros((4, n))
        h[np.arange(4), fields] = 1.0
        hs.append(h)
        zs.append(rng.normal(size=4) * 0.1)
        rs.append(np.diag(rng.uniform(0.01, 0.05, 4)))

    # Forward Kalman filter (textbook form), recorded as the EKF records it.
    hist = RtsHistory(q15)
    x, p = m0.copy(), p0.copy()
    hist.open()
    for k in range(steps):
        if k > 0:
            hist.close(x, p)
            x, p = fs[k] @ x, fs[k] @ p @ fs[k].T + noise[k]
            hist.open(fs[k], dt, 1.0, x, q_bias[k] if extra else None)
        s = hs[k] @ p @ hs[k].T + rs[k]
        gain = p @ hs[k].T @ np.linalg.inv(s)
        x = x + gain @ (zs[k] - hs[k] @ x)
        p = (np.eye(n) - gain @ hs[k]) @ p
    hist.close(x, p)
    xs, ps = hist.smooth()

    # Batch: minimise the prior, process and measurement terms over all states at once.
    info = np.zeros((n * steps, n * steps))
    vec = np.zeros(n * steps)

    def add(rows, jac, w, target):  # || jac X[rows] - target ||^2_w
        nonlocal info, vec
        info[np.ix_(rows, rows)] += jac.T @ w @ jac
        vec[rows] += jac.T @ w @ target

    blk = [np.arange(k * n, (k + 1) * n) for k in range(steps)]
    add(blk[0], np.eye(n), np.linalg.inv(p0), m0)
    for k in range(1, steps):
        rows = np.concatenate([blk[k - 1], blk[k]])
        add(rows, np.hstack([-fs[k], np.eye(n)]), np.linalg.inv(noise[k]), np.zeros(n))
    for k in range(steps):
        add(blk[k], hs[k], np.linalg.inv(rs[k]), zs[k])
    cov = np.linalg.inv(info)
    mean = cov @ vec
    for k in range(steps):
        np.testing.assert_allclose(xs[k], mean[blk[k]], atol=1e-9)
        np.testing.assert_allclose(ps[k], cov[np.ix_(blk[k], blk[k])], atol=1e-9)


def test_ekf_rts_of_a_constant_position_is_the_batch_mean():
    s = Sensor(name="pose0", kind="pose", topic="/p", fuse=["x"])
    config = Config(sensors=(s,), ekf=EkfConfig(frequency=10.0, sensor_timeout=1.0,
                                                process_noise_covariance=[1e-12] * 15))
    rng = np.random.default_rng(2)
    r = 0.04
    zs = 3.0 + rng.normal(size=40) * np.sqrt(r)
    ekf = Ekf(config, FrameTree(), rts=True)
    for k, z in enumerate(zs):
        ekf.process(Pose(0.1 * k, "pose0", "odom", np.array([z, 0, 0]), rpy_to_quat(0, 0, 0),
                         np.eye(6) * r))
    smoothed = ekf.finish()
    filtered = ekf.trajectory()
    assert len(smoothed) == len(filtered) == len(zs)
    # Filtered: the running mean (the first measurement initializes with variance r).
    assert filtered.position[0, 0] == pytest.approx(zs[0])
    assert filtered.position[-1, 0] == pytest.approx(zs.mean(), abs=1e-6)
    # Smoothed: every state is the mean of all measurements, with variance r / N.
    np.testing.assert_allclose(smoothed.position[:, 0], zs.mean(), atol=1e-6)
    np.testing.assert_allclose(smoothed.pose_covariance[:, 0, 0], r / len(zs), rtol=1e-4)
    assert ekf.summary()["smoother_nodes"] == len(zs)


def test_rts_wraps_angle_differences_near_pi():
    s = Sensor(name="pose0", kind="pose", topic="/p", fuse=["yaw"])
    config = Config(sensors=(s,), ekf=EkfConfig(frequency=10.0, sensor_timeout=1.0,
                                                process_noise_covariance=[1e-12] * 15))
    ekf = Ekf(config, FrameTree(), rts=True)
    for k in range(20):  # yaw readings straddling +-pi: the truth is pi, not 0
        yaw = np.pi - 0.01 if k % 2 else -np.pi + 0.01
        ekf.process(Pose(0.1 * k, "pose0", "odom", np.zeros(3), rpy_to_quat(0, 0, yaw),
                         np.eye(6) * 0.01))
    smoothed = ekf.finish()
    from graphloc.frames import quat_to_rpy
    yaws = np.array([quat_to_rpy(q)[2] for q in smoothed.orientation])
    assert np.all(np.abs(yaws) > np.pi - 0.02)
