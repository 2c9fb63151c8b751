"""navsat_transform's parameter file, read as it is: its declination and yaw offset become
the prior of the IMU's heading reference, zero_altitude leaves the fixes' height unfused."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from graphloc.config import load_config
from graphloc.errors import ConfigError

RL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "robot_localization"
NAVSAT = """navsat_transform:
  ros__parameters:
    frequency: 30.0
    delay: 3.0
    magnetic_declination_radians: -0.2530
    yaw_offset: 1.570796327
    zero_altitude: true
    broadcast_cartesian_transform: false
    publish_filtered_gps: true
    use_odometry_yaw: false
    wait_for_datum: false
"""


def _config(tmp_path: Path, navsat: str) -> Path:
    (tmp_path / "navsat.yaml").write_text(navsat)
    cfg = tmp_path / "graphloc.yaml"
    cfg.write_text(f"robot_localization: {RL / 'husky_bag1_ekf.yaml'}\n"
                   "navsat_transform: navsat.yaml\n"
                   "sensors:\n  - {name: gps, kind: gnss, topic: /fix}\n")
    return cfg


def test_navsat_offsets_are_the_imu_heading_prior(tmp_path):
    config = load_config(_config(tmp_path, NAVSAT))
    imu = config.sensor("imu0")
    assert imu.yaw_offset == pytest.approx(-0.2530 + math.pi / 2)  # ENU = IMU + both
    assert config.sensor("gps").fused == ("x", "y")  # zero_altitude


def test_unknown_navsat_key_names_file_and_key(tmp_path):
    with pytest.raises(ConfigError) as err:
        load_config(_config(tmp_path, NAVSAT.replace("zero_altitude", "zero_altitud")))
    assert "zero_altitud" in str(err.value) and "navsat.yaml" in str(err.value)


@pytest.mark.parametrize("old,new,key", [
    ("yaw_offset: 1.570796327", "yaw_offset: east", "yaw_offset"),
    ("magnetic_declination_radians: -0.2530", "magnetic_declination_radians: [1]",
     "magnetic_declination_radians"),
    ("wait_for_datum: false", "wait_for_datum: true\n    datum: [north, 1.0, 0.0]", "datum"),
])
def test_a_navsat_value_that_is_no_number_names_its_key(tmp_path, old, new, key):
    assert old in NAVSAT
    with pytest.raises(ConfigError) as err:
        load_config(_config(tmp_path, NAVSAT.replace(old, new)))
    assert err.value.key == "navsat_transform.ros__parameters." + key
    assert err.value.path.endswith("navsat.yaml") and "must be a number" in err.value.message


@pytest.mark.parametrize("old,new,key", [
    ("zero_altitude: true", 'zero_altitude: "false"', "zero_altitude"),
    ("wait_for_datum: false", "wait_for_datum: 'no'", "wait_for_datum"),
])
def test_a_navsat_flag_that_is_a_string_names_its_key(tmp_path, old, new, key):
    # A string flag had read as true (bool("false")): the height unfused, a datum waited for.
    with pytest.raises(ConfigError) as err:
        load_config(_config(tmp_path, NAVSAT.replace(old, new)))
    assert err.value.key == "navsat_transform.ros__parameters." + key
    assert "must be true or false" in err.value.message
