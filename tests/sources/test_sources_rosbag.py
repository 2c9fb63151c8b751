"""The ROS log source on real data (husky_bag1.bag in three formats) and on tiny made bags."""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml
from fakebag import accel, ackermann, imu, navsatfix, odometry, pose, tf, twist, write_bag

from graphloc.config import Config, Sensor
from graphloc.errors import GraphlocError, LogError
from graphloc.measurements import Accel, Ackermann, Gnss, Imu, Odometry, Pose, Twist
from graphloc.sources import open_stream

R_EARTH = 6378137.0


def _kinds(ms) -> Counter:
    return Counter(type(m).__name__ for m in ms)


def test_husky_stream_counts_and_order(husky_stream):
    stream, ms = husky_stream
    kinds = _kinds(ms)
    print("husky_bag1.bag stream:", dict(kinds), "report:", stream.report.to_dict())
    assert kinds == {"Imu": 11865, "Odometry": 3952, "Gnss": 989}
    t = np.array([m.t for m in ms])
    assert np.all(np.diff(t) >= 0)
    assert stream.count_hint == 11865 + 3952 + 989
    assert stream.start_time == t[0]
    for name, counts in stream.report.sensors.items():
        assert counts.read == counts.passed, name
        assert counts.dropped == {}, name


def test_husky_fields(husky_stream):
    _, ms = husky_stream
    first = {type(m): m for m in reversed(ms)}
    i, o, g = first[Imu], first[Odometry], first[Gnss]
    assert (i.sensor, i.frame_id) == ("imu0", "imu_link")
    assert (o.sensor, o.frame_id, o.child_frame_id) == ("odom0", "odom", "base_link")
    assert (g.sensor, g.frame_id) == ("gps", "gps")  # '/gps' in the bag: '/' stripped
    # The first IMU message of the bag, as rosbag's own `rostopic echo` shows it.
    assert i.t == pytest.approx(1432235497.988949113, abs=1e-6)
    np.testing.assert_allclose(i.linear_acceleration, [0.5427615635, 9.6082194315, 0.2059310438])
    np.testing.assert_allclose(np.diag(i.orientation_covariance), [0.001225] * 3)
    assert i.orientation is not None and np.linalg.norm(i.orientation) == pytest.approx(1.0)
    np.testing.assert_allclose(np.diag(g.covariance), [0.81, 0.81, 3.24])
    assert int(g.status) == 1  # SBAS


def test_husky_gnss_enu_about_first_fix(husky_stream):
    """ENU positions against a flat-earth approximation (good to ~1e-3 over 200 m)."""
    stream, ms = husky_stream
    fixes = [m for m in ms if isinstance(m, Gnss)]
    d = stream.datum
    assert (d.latitude, d.longitude, d.altitude) == (
        fixes[0].latitude, fixes[0].longitude, fixes[0].altitude)
    np.testing.assert_allclose(fixes[0].position, 0.0, atol=1e-9)
    lat0 = math.radians(d.latitude)
    far = max(fixes, key=lambda f: np.linalg.norm(f.position))
    east = math.radians(far.longitude - d.longitude) * R_EARTH * math.cos(lat0)
    north = math.radians(far.latitude - d.latitude) * R_EARTH
    assert np.hypot(east, north) > 50  # the robot does go somewhere
    np.testing.assert_allclose(far.position[:2], [east, north], rtol=5e-3)
    assert far.position[2] == pytest.approx(far.altitude - d.altitude, abs=0.01)


@pytest.mark.parametrize("fmt", ["sqlite3", "mcap"])
def test_ros2_conversions_yield_identical_stream(husky_streams, fmt):
    _, ref = husky_streams["ros1"]
    stream, ms = husky_streams[fmt]
    assert len(ms) == len(ref)
    assert stream.count_hint == 16806
    def same(a, b) -> bool:
        if type(a) is not type(b):
            return False
        for f in dataclasses.fields(a):
            x, y = getattr(a, f.name), getattr(b, f.name)
            arrays = isinstance(x, np.ndarray) or isinstance(y, np.ndarray)
            if not (np.array_equal(x, y) if arrays else x == y):
                return False
        return True

    differ = [k for k, (a, b) in enumerate(zip(ref, ms, strict=True)) if not same(a, b)]
    assert differ == [], f"{len(differ)} differ, first: {ref[differ[0]]} vs {ms[differ[0]]}"


def test_bare_mcap_file_reads(husky_bags, husky_config, husky_stream):
    """A lone .mcap file (no metadata.yaml) is a log too."""
    mcap = next(husky_bags["mcap"].glob("*.mcap"))
    stream = open_stream(mcap, husky_config)
    assert stream.count_hint == 16806
    head = [m.t for _, m in zip(range(200), stream, strict=False)]
    assert head == [m.t for m in husky_stream[1][:200]]


def test_gravity_at_rest_in_base_link(husky_stream):
    """husky_bag1_expected.yaml: with its mount the IMU specific force maps to about
    (-0.21, -0.54, +9.61) m/s^2 in base_link. That is the bag's first message: the IMU is
    noisy (sigma ~0.5 m/s^2) and the average of the first seconds is gravity straight up."""
    stream, ms = husky_stream
    rot = stream.frames.lookup("base_link", "imu_link").rotation
    imus = [m for m in ms if isinstance(m, Imu)]
    np.testing.assert_allclose(rot @ imus[0].linear_acceleration, [-0.21, -0.54, 9.61],
                               atol=0.05)
    mean = np.mean([m.linear_acceleration for m in imus if m.t < stream.start_time + 3.0],
                   axis=0)
    g_base = rot @ mean
    print("mean specific force, first 3 s, base_link:", g_base)
    assert np.hypot(g_base[0], g_base[1]) < 0.15
    assert g_base[2] == pytest.approx(9.8, abs=0.05)


# ---- bad input -----------------------------------------------------------------------------

def test_missing_log(husky_config, tmp_path):
    with pytest.raises(LogError) as exc:
        open_stream(tmp_path / "nope.bag", husky_config)
    assert "nope.bag" in str(exc.value)


def test_truncated_bag(husky_bag, husky_config, tmp_path):
    cut = tmp_path / "half.bag"
    data = husky_bag.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    # What was recorded before the cut is salvaged, and the damage is reported.
    stream = open_stream(cut, husky_config)
    got = list(stream)
    full = sum(1 for _ in open_stream(husky_bag, husky_config))
    assert 0.3 * full < len(got) < 0.6 * full
    assert any("index is lost" in e for e in stream.errors), stream.errors


def test_garbage_file(husky_config, tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    with pytest.raises(LogError) as exc:
        list(open_stream(junk, husky_config))
    assert str(junk) in str(exc.value)


def test_configured_topic_missing(husky_bag, husky_config):
    config = husky_config.model_copy(update={"sensors": husky_config.sensors + (
        Sensor(name="wheels", kind="ackermann", topic="/ackermann"),)})
    with pytest.raises(LogError) as exc:
        open_stream(husky_bag, config)
    assert exc.value.key == "/ackermann" and "husky_bag1.bag" in str(exc.value)
    assert "/imu/data" in exc.value.message  # lists what the log has


def test_message_type_mismatch(husky_bag):
    config = Config(sensors=(Sensor(name="gps", kind="gnss", topic="/imu/data"),))
    with pytest.raises(LogError) as exc:
        open_stream(husky_bag, config)
    assert exc.value.key == "/imu/data" and "sensor_msgs/msg/Imu" in exc.value.message
    assert isinstance(exc.value, GraphlocError)


# ---- made bags: every kind, "not provided", tf ---------------------------------------------

@pytest.fixture
def made_bag(tmp_path) -> Path:
    q90 = (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5))
    msgs = [
        ("/tf_static", tf(0.0, ("base_link", "imu_link", (0.1, 0.0, 0.2), q90)), 0.0),
        ("/tf", tf(0.0, ("base_link", "gps", (0.0, 0.5, 1.0), (0, 0, 0, 1)),
                   ("odom", "base_link", (0.0, 0.0, 0.0), (0, 0, 0, 1))), 0.0),
    ]
    for k in range(10):
        t = 100.0 + 0.1 * k
        msgs += [
            ("/imu", imu(t, frame="/imu_link", ocov=None), t + 0.01),
            ("/fix", navsatfix(t, 48.0 + 1e-6 * k, 11.0, 500.0), t),
            ("/odom", odometry(t), t),
            ("/pose", pose(t), t),
            ("/twist", twist(t), t),
            ("/accel", accel(t), t),
            ("/drive", ackermann(t, speed=2.0 + k, steering=0.1), t),
            ("/tf", tf(t, ("base_link", "gps", (0.0, 0.5, 1.0), (0, 0, 0, 1)),
                       ("odom", "base_link", (0.1 * k, 0.0, 0.0), (0, 0, 0, 1))), t),
        ]
    return write_bag(tmp_path / "made.bag", msgs)


MADE_SENSORS = (
    Sensor(name="imu", kind="imu", topic="/imu"),
    Sensor(name="gps", kind="gnss", topic="/fix"),
    Sensor(name="wheel", kind="odometry", topic="/odom"),
    Sensor(name="scan_match", kind="pose", topic="/pose"),
    Sensor(name="vel", kind="twist", topic="/twist"),
    Sensor(name="acc", kind="accel", topic="/accel"),
    Sensor(name="drive", kind="ackermann", topic="drive", speed_stddev=0.3,
           steering_stddev=0.05, frame="rear_axle"),
)


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_every_kind(made_bag, fmt, tmp_path):
    if fmt == "mcap":  # the same messages through rosbags' ROS 1 -> ROS 2 converter (CDR)
        from rosbags.convert import convert

        dst = tmp_path / "made_mcap"
        convert([made_bag], dst, "mcap", 9, None, "file", None, None, [], [], [], [])
        made_bag = dst
    stream = open_stream(made_bag, Config(sensors=MADE_SENSORS))
    ms = list(stream)
    assert _kinds(ms) == {k: 10 for k in
                          ("Imu", "Gnss", "Odometry", "Pose", "Twist", "Accel", "Ackermann")}
    by = {type(m): m for m in ms}
    i = by[Imu]
    assert i.orientation is None and i.orientation_covariance is None  # covariance[0] == -1
    np.testing.assert_allclose(i.angular_velocity, [0.1, 0.2, 0.3])
    assert i.frame_id == "imu_link"
    assert sum(stream.report["imu"].issues.values()) == 0  # "not provided" is no fault
    d = by[Ackermann]
    assert d.speed == pytest.approx(11.0) and d.steering_angle == pytest.approx(0.1)
    assert (d.speed_variance, d.steering_variance) == pytest.approx((0.09, 0.0025))
    assert d.frame_id == "rear_axle"  # the sensor's frame override
    np.testing.assert_allclose(by[Pose].position, [1, 2, 3])
    np.testing.assert_allclose(by[Twist].angular_velocity, [0, 0, 0.5])
    np.testing.assert_allclose(by[Accel].linear_acceleration, [0.5, 0, 0])
    assert by[Odometry].twist_covariance.shape == (6, 6)
    # 1e-6 deg of latitude is 0.111 m north.
    fixes = [m for m in ms if isinstance(m, Gnss)]
    assert fixes[-1].position[1] == pytest.approx(9 * 0.1112, rel=2e-3)


def test_static_transforms_from_tf(made_bag):
    stream = open_stream(made_bag, Config(sensors=MADE_SENSORS))
    imu_tf = stream.frames.lookup("base_link", "imu_link")
    np.testing.assert_allclose(imu_tf.translation, [0.1, 0.0, 0.2])
    np.testing.assert_allclose(imu_tf.rotation @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(stream.frames.lookup("base_link", "gps").translation,
                               [0, 0.5, 1.0])
    # odom -> base_link moves: it is dynamic, not a static transform.
    assert not stream.frames.has("odom")
    assert stream.source.dynamic_tf == ["odom->base_link"]


def test_config_transform_overrides_log(made_bag):
    from graphloc.config import StaticTransform

    config = Config(sensors=MADE_SENSORS, static_transforms=(
        StaticTransform(parent="base_link", child="imu_link", translation=(9.0, 0, 0)),))
    stream = open_stream(made_bag, config)
    np.testing.assert_allclose(stream.frames.lookup("base_link", "imu_link").translation,
                               [9, 0, 0])


def test_yaml_of_expected_matches_husky_config(husky_config, husky_expected_yaml):
    """config/husky.yaml carries exactly the static transform robot_localization's test uses."""
    want = yaml.safe_load(husky_expected_yaml.read_text())["static_transforms"][0]
    got = [s for s in husky_config.static_transforms if s.child == "imu_link"]
    assert len(got) == 1
    assert got[0].parent == want["parent"]
    assert got[0].translation == tuple(want["translation"])
    assert got[0].rpy == tuple(want["rpy"])

