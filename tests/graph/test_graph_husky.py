"""husky_bag1 with robot_localization's own sensor set: wheel odometry (vx vy vz) and the IMU.

robot_localization's EKF test ends at a known position (husky_bag1_expected.yaml). Every
backend must run to the end and finish within 3 m of it, upright. With /fix added
(config/husky.yaml) the RMSE against GNSS is printed and bounded loosely (SBAS fixes,
sigma ~1 m, no lever arm published).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from graph_helpers import RL, rmse_against, run, with_graph

from graphloc.config import load_config
from graphloc.frames import quat_to_rpy
from graphloc.graph import GraphSmoother
from graphloc.sources import open_stream

BAG = RL / "husky_bag1.bag"
EXPECTED = RL / "husky_bag1_expected.yaml"
BACKENDS = ("isam2", "fixed_lag", "batch", "batch_fixed_lag")
# Keyframes every 0.5 s keep four whole-log runs inside the test budget; the 0.1 s default
# lands within 0.4 m of the same answer (see the report).
FAST = {"keyframe_period": 0.5, "covariances": False}


@pytest.fixture(scope="module")
def husky():
    config = load_config(RL / "husky_bag1_ekf.yaml", static_transforms=EXPECTED)
    config = with_graph(config, **FAST)
    stream = open_stream(BAG, config)
    return config, stream, list(stream)


@pytest.fixture(scope="module")
def runs(husky):
    config, stream, measurements = husky
    out = {}
    for backend in BACKENDS:
        cfg = config if backend != "batch_fixed_lag" else with_graph(config, lag=2.0)
        out[backend] = run(GraphSmoother(cfg, stream.frames, backend), measurements)
    return out


def expected_final() -> np.ndarray:
    return np.array(yaml.safe_load(EXPECTED.read_text())["ekf"]["final_position"], dtype=float)


@pytest.mark.parametrize("backend", BACKENDS)
def test_final_position_matches_robot_localization(runs, backend):
    r = runs[backend]
    target = expected_final()
    online = np.linalg.norm(r.online.position[-1] - target)
    smoothed = np.linalg.norm(r.smoothed.position[-1] - target)
    print(f"\nhusky {backend}: final online {np.round(r.online.position[-1], 2)} "
          f"({online:.2f} m from robot_localization), smoothed {smoothed:.2f} m, "
          f"{r.smoother.summary()['keyframes']} keyframes, "
          f"recoveries {r.smoother.summary()['recoveries']}")
    assert online < 3.0
    assert smoothed < 3.0
    roll, pitch, _ = quat_to_rpy(r.online.orientation[-1])
    assert abs(roll) < 0.1 and abs(pitch) < 0.1  # upright: the IMU mount is applied right
    counts = r.smoother.summary()["factors"]
    assert counts["imu"] > 0 and counts["odometry"] > 0 and counts["orientation"] > 0
    # The last online state is the last keyframe's estimate or a prediction after it.
    assert r.online.t[-1] >= r.smoothed.t[-1]


def test_with_gnss_rmse():
    config = with_graph(load_config(Path(__file__).resolve().parents[2] / "config" /
                                    "husky.yaml"), **FAST)
    stream = open_stream(BAG, config)
    r = run(GraphSmoother(config, stream.frames, "isam2"), stream)
    online, n = rmse_against(r.online, r.fixes, dims=2)
    smoothed, _ = rmse_against(r.smoothed, r.fixes, dims=2)
    distance = np.linalg.norm(r.smoothed.position[-1] - r.smoothed.position[0])
    print(f"\nhusky + /fix (isam2): horizontal RMSE against {n} fixes: online {online:.2f} m, "
          f"smoothed {smoothed:.2f} m; final position {np.round(r.smoothed.position[-1], 2)}")
    assert n > 900
    assert r.smoother.summary()["factors"]["gnss"] > 900
    # SBAS fixes (sigma 0.9 m) against a heading held by the IMU's magnetometer at 2 degrees:
    # about 6 m here; a magnetic-vs-true-north offset is the likely cause (see the report).
    assert smoothed < 10.0
    assert distance > 10.0
