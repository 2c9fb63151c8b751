"""THE husky test: robot_localization's own EKF bag test, with its parameter file and bag."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from graphloc.config import load_config
from graphloc.ekf import Ekf
from graphloc.frames import quat_to_rpy
from graphloc.sources import open_stream

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "robot_localization"


@pytest.mark.slow
def test_husky_bag_ends_where_robot_localization_ends():
    expected = yaml.safe_load((DATA / "husky_bag1_expected.yaml").read_text())["ekf"]
    config = load_config(DATA / "husky_bag1_ekf.yaml",
                         static_transforms=DATA / "husky_bag1_expected.yaml")
    stream = open_stream(DATA / "husky_bag1.bag", config)
    ekf = Ekf(config, stream.frames)
    for m in stream:
        ekf.process(m)
    trajectory = ekf.finish()
    final = trajectory.position[-1]
    distance = float(np.linalg.norm(final - np.array(expected["final_position"])))
    roll, pitch, yaw = quat_to_rpy(trajectory.orientation[-1])
    print(f"\nhusky final position {final.round(4)}, {distance:.4f} m from robot_localization's "
          f"{expected['final_position']} (tolerance {expected['tolerance']} m); "
          f"roll {roll:.4f} pitch {pitch:.4f} yaw {yaw:.4f} rad")
    assert distance < expected["tolerance"]
    # The package's test checks the position only: a run upside down could pass it.
    assert abs(roll) < 0.1 and abs(pitch) < 0.1
    summary = ekf.summary()["sensors"]
    assert summary["imu0"]["rejected_by_gate"] == 0 and summary["odom0"]["fused"] == 3952
