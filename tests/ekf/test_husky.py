"""THE husky tests: robot_localization's own EKF and UKF bag tests, with their parameter
files and bag."""

import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import yaml

from graphloc.config import load_config
from graphloc.distributed.grid import apply_overrides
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


# The 99 % point of the chi-square distribution with 3 degrees of freedom, as a Mahalanobis
# distance: a filter whose covariance matches its errors rejects 1 % of the fixes there.
GATE_99 = math.sqrt(11.3449)


@cache
def husky_gnss_gated():
    """config/husky.yaml with /fix gated at GATE_99, its frames and measurements (read once)."""
    config = load_config(Path(__file__).resolve().parents[2] / "config" / "husky.yaml")
    config = apply_overrides(config, {"sensors.gps.pose_rejection_threshold": GATE_99})
    stream = open_stream(DATA / "husky_bag1.bag", config)
    return config, stream.frames, list(stream)


@pytest.mark.slow
@pytest.mark.parametrize("filter_type", ["ekf", "ukf"])
def test_with_gnss_and_the_imu_yaw_the_gate_passes_the_fixes(filter_type):
    """config/husky.yaml (robot_localization's file, the IMU's yaw fused, plus /fix) with
    the fixes gated at the 99 % chi-square point: the IMU's yaw reference is ~110 deg from
    ENU, and before its offset was estimated the gate rejected every fix. Now the filter
    rejects under 5 % of them (issue 15), a few times what a consistent filter would. The
    EKF's 38: 27 in 55-65 s, where the fixes step 2-3 m back along the track while the
    wheels keep their 0.95 m/s, the rest in the log's last 10 s."""
    config, frames, measurements = husky_gnss_gated()
    est = {"ekf": Ekf, "ukf": Ukf}[filter_type](config, frames)
    for m in measurements:
        est.process(m)
    fix = est.summary()["sensors"]["gps"]
    rejected = fix["rejected_by_gate"] / fix["messages"]
    print(f"\nhusky + /fix, {filter_type}, gate {GATE_99:.3f}: {fix['rejected_by_gate']} of "
          f"{fix['messages']} fixes rejected ({100 * rejected:.1f} %), "
          f"{fix['fused_by_part'].get('gnss', 0)} fused")
    assert fix["messages"] == 989
    assert rejected <= 0.05
    assert fix["fused_by_part"]["gnss"] + fix["rejected_by_gate"] == fix["messages"]
