"""THE husky tests: robot_localization's own EKF and UKF bag tests, with their parameter
files and bag."""

from functools import cache
from pathlib import Path

import numpy as np
import pytest
import yaml

from graphloc.config import load_config
from graphloc.ekf import Ekf, Ukf
from graphloc.frames import quat_to_rpy
from graphloc.sources import open_stream

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "robot_localization"
EXPECTED = DATA / "husky_bag1_expected.yaml"


@cache
def husky_run(filter_type: str):
    """(final position, final roll/pitch/yaw, summary, distance to robot_localization's
    answer, its entry in husky_bag1_expected.yaml) of the filter on the bag with
    robot_localization's parameter file for that filter; run once per session."""
    expected = yaml.safe_load(EXPECTED.read_text())[filter_type]
    config = load_config(DATA / f"husky_bag1_{filter_type}.yaml", static_transforms=EXPECTED)
    stream = open_stream(DATA / "husky_bag1.bag", config)
    est = {"ekf": Ekf, "ukf": Ukf}[filter_type](config, stream.frames)
    for m in stream:
        est.process(m)
    trajectory = est.finish()
    final = trajectory.position[-1]
    distance = float(np.linalg.norm(final - np.array(expected["final_position"])))
    rpy = quat_to_rpy(trajectory.orientation[-1])
    print(f"\nhusky {filter_type} final position {final.round(4)}, {distance:.4f} m from "
          f"robot_localization's {expected['final_position']} (tolerance "
          f"{expected['tolerance']} m); roll {rpy[0]:.4f} pitch {rpy[1]:.4f} yaw {rpy[2]:.4f}")
    return final, rpy, est.summary(), distance, expected


def _check(filter_type: str):
    _, (roll, pitch, _), summary, distance, expected = husky_run(filter_type)
    assert distance < expected["tolerance"]
    # The package's test checks the position only: a run upside down could pass it.
    assert abs(roll) < 0.1 and abs(pitch) < 0.1
    sensors = summary["sensors"]
    assert sensors["imu0"]["rejected_by_gate"] == 0 and sensors["odom0"]["fused"] == 3952
    return summary


@pytest.mark.slow
def test_husky_bag_ends_where_robot_localization_ends():
    _check("ekf")


@pytest.mark.slow
def test_husky_bag_ukf_ends_where_robot_localizations_ukf_ends():
    summary = _check("ukf")
    assert summary["unscented"]["covariance_repairs"] == 0
    final = husky_run("ukf")[0]
    rl_ekf = np.array(yaml.safe_load(EXPECTED.read_text())["ekf"]["final_position"])
    ours = husky_run("ekf")[0]
    print(f"husky ukf final position {np.linalg.norm(final - rl_ekf):.4f} m from "
          f"robot_localization's EKF answer, {np.linalg.norm(final - ours):.4f} m from "
          "graphloc's EKF")
