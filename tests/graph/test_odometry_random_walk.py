"""Odometry between-factors: the messages' covariance plus a random walk of the position per
second (GraphConfig.odometry_random_walk): none in a graphloc configuration, the EKF's
process noise on x, y, z in one read from robot_localization. Hand values: one twist
sample held 0.5 s."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from graphloc.config import Config
from graphloc.graph.keyframes import Motion
from graphloc.graph.records import Keyframe, Kind, Update

DT = 0.5
FORWARD_VARIANCE = 1e-3  # (m/s)^2, the message's
MESSAGE_PART = FORWARD_VARIANCE * DT**2  # one sample's error over its hold: 2.5e-4 m^2


def _keyframe(index: int, t: float) -> Keyframe:
    return Keyframe(index, t, gtsam.Pose3(), np.zeros(3), gtsam.imuBias.ConstantBias(),
                    np.zeros(3))


def _between_covariance(config: Config, ackermann: bool = False) -> np.ndarray:
    """The covariance (GTSAM order: rotation, translation) of the one factor between two
    keyframes DT apart, over which one straight-driving sample at 1 m/s is held."""
    motion = Motion(config, {s.name: s for s in config.sensors})
    if ackermann:
        motion.ackermann("chassis").hold(0.0, 1.0, 0.0, FORWARD_VARIANCE, 1e-6)
    else:
        cov = np.diag([1e-4] * 3 + [FORWARD_VARIANCE] * 3)
        motion.twist("odom0").hold(0.0, np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0]), cov)
    motion.integrate_to(DT)
    update = Update(DT, _keyframe(1, DT))
    motion.add_factors(_keyframe(0, 0.0), update.keyframe, update)
    [new] = update.new_factors
    assert new.kind == (Kind.ACKERMANN if ackermann else Kind.ODOMETRY)
    return np.linalg.inv(new.factor.noiseModel().information())


def _config(**kw) -> Config:
    kw.setdefault("sensors", [{"name": "odom0", "kind": "odometry", "topic": "/odom"}])
    return Config.model_validate(kw)


PROCESS_NOISE = {"graph": {"odometry_random_walk": "process_noise"}}


def test_by_default_the_messages_covariance_alone():
    cov = _between_covariance(_config())
    assert cov[3, 3] == pytest.approx(MESSAGE_PART, rel=1e-4)


def test_process_noise_walk_by_default_is_robot_localizations_default():
    # robot_localization's default process noise: 0.05, 0.05, 0.06 m^2/s on x, y, z.
    cov = _between_covariance(_config(**PROCESS_NOISE))
    assert cov[3, 3] == pytest.approx(MESSAGE_PART + 0.05 * DT, rel=1e-6)
    assert cov[4, 4] == pytest.approx(FORWARD_VARIANCE * DT**2 + 0.05 * DT, rel=1e-6)
    assert cov[5, 5] == pytest.approx(FORWARD_VARIANCE * DT**2 + 0.06 * DT, rel=1e-6)
    # the rotation keeps the message's alone (the gyro's preintegration holds it)
    assert cov[2, 2] == pytest.approx(1e-4 * DT**2, rel=1e-4)


def test_walk_follows_the_configured_process_noise():
    q = np.diag([0.2, 0.1, 0.3] + [0.01] * 12).tolist()
    cov = _between_covariance(_config(ekf={"process_noise_covariance": q}, **PROCESS_NOISE))
    assert np.diag(cov)[3:] == pytest.approx(
        [MESSAGE_PART + 0.2 * DT, FORWARD_VARIANCE * DT**2 + 0.1 * DT,
         FORWARD_VARIANCE * DT**2 + 0.3 * DT], rel=1e-6)


def test_a_robot_localization_file_asks_for_its_process_noise(tmp_path):
    from graphloc.config import load_config
    rl = tmp_path / "ekf.yaml"
    rl.write_text("odom0: /odom\nodom0_config: [false, false, false, false, false, false,\n"
                  "  true, true, false, false, false, true, false, false, false]\n")
    assert load_config(rl).graph.odometry_random_walk == "process_noise"
    # a graphloc file on top of it may say otherwise
    own = tmp_path / "own.yaml"
    own.write_text("robot_localization: ekf.yaml\ngraph: {odometry_random_walk: [0, 0, 0]}\n")
    assert load_config(own).graph.odometry_random_walk == (0.0, 0.0, 0.0)


def test_ackermann_increment_gets_the_walk_too():
    sensors = [{"name": "chassis", "kind": "ackermann", "topic": "/ack"}]
    walked = _between_covariance(_config(sensors=sensors, **PROCESS_NOISE), ackermann=True)
    plain = _between_covariance(_config(sensors=sensors), ackermann=True)
    assert plain[3, 3] == pytest.approx(MESSAGE_PART, rel=1e-4)
    assert walked[3:, 3:] - plain[3:, 3:] == pytest.approx(np.diag([0.05, 0.05, 0.06]) * DT,
                                                            abs=1e-9)


def test_negative_walk_is_a_clear_error():
    with pytest.raises(ValueError, match="odometry_random_walk"):
        _config(graph={"odometry_random_walk": [-0.1, 0.0, 0.0]})
