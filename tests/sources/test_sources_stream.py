"""The Stream: ordering, validation, GNSS datum, drops — over a tiny fake source, and drops
on the real husky bag."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graphloc.config import Config, Datum, Sensor, StreamConfig
from graphloc.config.models import Drop
from graphloc.errors import ConfigError
from graphloc.measurements import Ackermann, FixStatus, Gnss, Imu, Odometry
from graphloc.sources import Stream, open_stream, parse_drop
from graphloc.sources.checks import input_notes

SENSORS = (
    Sensor(name="imu", kind="imu", topic="/imu"),
    Sensor(name="gps", kind="gnss", topic="/fix", min_fix_status=0),
    Sensor(name="wheel", kind="odometry", topic="/odom"),
    Sensor(name="drive", kind="ackermann", topic="/drive"),
)


class FakeSource:
    """Measurements given in a list, in 'arrival' order."""

    name = "fake"
    static_transforms: list = []
    start_time = end_time = math.nan

    def __init__(self, ms):
        self.ms = list(ms)
        self.count_hint = len(self.ms)

    def messages(self):
        yield from self.ms


def make_imu(t, sensor="imu", **over):
    fields = dict(
        t=t, sensor=sensor, frame_id="imu_link",
        orientation=np.array([0.0, 0.0, 0.0, 1.0]), orientation_covariance=np.eye(3) * 0.01,
        angular_velocity=np.array([0.1, 0.2, 0.3]), angular_velocity_covariance=np.eye(3) * 1e-3,
        linear_acceleration=np.array([0.0, 0.0, 9.8]),
        linear_acceleration_covariance=np.eye(3) * 0.1)
    fields.update(over)
    return Imu(**fields)


def make_fix(t, lat=48.0, lon=11.0, alt=500.0, status=FixStatus.FIX, **over):
    return Gnss(t=t, sensor="gps", frame_id="gps", latitude=lat, longitude=lon, altitude=alt,
                covariance=np.diag([1.0, 1.0, 4.0]), status=status, **over)


def make_odom(t, **over):
    fields = dict(t=t, sensor="wheel", frame_id="odom", child_frame_id="base_link",
                  position=np.zeros(3), orientation=np.array([0, 0, 0, 1.0]),
                  pose_covariance=np.eye(6) * 0.1, linear_velocity=np.array([1.0, 0, 0]),
                  angular_velocity=np.zeros(3), twist_covariance=np.eye(6) * 0.01)
    fields.update(over)
    return Odometry(**fields)


def stream_of(ms, sensors=SENSORS, window=0.5, **kw):
    config = Config(sensors=sensors, stream=StreamConfig(reorder_window=window), **kw)
    s = Stream(FakeSource(ms), config)
    return s, list(s)


def test_reorders_within_window_and_counts_the_rest():
    arrivals = [make_imu(1.00), make_imu(1.10), make_odom(1.05),  # 50 ms late: reordered
                make_imu(1.20), make_imu(1.20),  # duplicate stamp
                make_imu(2.00), make_odom(1.08),  # 0.92 s late (> window 0.5): late
                make_imu(2.10), make_imu(0.50)]  # imu clock jumps back 1.6 s: backwards
    s, out = stream_of(arrivals)
    assert [m.t for m in out] == [1.00, 1.05, 1.10, 1.20, 2.00, 2.10]
    assert s.report["imu"].dropped == {"duplicate": 1, "backwards": 1}
    assert s.report["wheel"].dropped == {"late": 1}
    for c in s.report.sensors.values():
        assert c.read == c.passed + sum(c.dropped.values())
    assert s.start_time == 1.0


def test_nan_in_one_group_keeps_the_rest():
    bad = make_imu(1.0, angular_velocity=np.array([0.1, np.nan, 0.3]))
    s, out = stream_of([bad, make_imu(1.1)])
    assert len(out) == 2
    m = out[0]
    assert m.angular_velocity is None and m.angular_velocity_covariance is None
    np.testing.assert_allclose(m.linear_acceleration, [0, 0, 9.8])
    assert m.orientation is not None
    assert s.report["imu"].issues == {"nan_angular_velocity": 1}
    assert s.report["imu"].passed == 2


def test_nan_covariance_drops_its_group_and_nothing_usable_drops_the_message():
    cov = np.eye(6) * 0.01
    cov[2, 2] = np.inf
    odom = make_odom(1.0, twist_covariance=cov)
    dead = make_odom(1.1, twist_covariance=cov, position=np.array([np.nan, 0, 0]))
    s, out = stream_of([odom, dead])
    assert len(out) == 1 and out[0].twist_covariance is None and out[0].position is not None
    assert s.report["wheel"].issues == {"nan_twist": 2, "nan_pose": 1}
    assert s.report["wheel"].dropped == {"no_usable_field": 1}


def test_covariance_repairs():
    neg = np.eye(3) * 0.01
    neg[1, 1] = -0.04
    zero = np.zeros((3, 3))
    asym = np.eye(3) * 0.1
    asym[0, 1] = 0.02
    not_psd = np.array([[1.0, 2.0, 0], [2.0, 1.0, 0], [0, 0, 1.0]])  # eigenvalue -1
    s, out = stream_of([
        make_imu(1.0, orientation_covariance=neg),
        make_imu(1.1, angular_velocity_covariance=zero),
        make_imu(1.2, linear_acceleration_covariance=asym),
        make_imu(1.3, linear_acceleration_covariance=not_psd),
    ])
    np.testing.assert_allclose(np.diag(out[0].orientation_covariance), [0.01, 0.04, 0.01])
    np.testing.assert_allclose(out[1].angular_velocity_covariance, np.eye(3) * 1e-9)
    c = out[2].linear_acceleration_covariance
    np.testing.assert_allclose(c, c.T)
    assert c[0, 1] == pytest.approx(0.01)
    assert out[3].linear_acceleration is None and out[3].angular_velocity is not None
    assert s.report["imu"].issues == {"covariance_negative": 1, "covariance_floored": 1,
                                      "covariance_symmetrized": 1, "covariance_not_psd": 1}


def test_a_group_the_sensor_does_not_fuse_is_repaired_without_a_finding():
    # The default odometry sensor fuses the twist only: its all-zero pose covariance is
    # what a twist-only driver sends, not a fault (the husky's wheel odometry does it).
    zero = np.zeros((6, 6))
    s, out = stream_of([make_odom(1.0, pose_covariance=zero),
                        make_odom(1.1, twist_covariance=zero)])
    assert len(out) == 2 and out[0].pose_covariance is not None
    assert s.report["wheel"].issues == {"covariance_floored": 1}  # the fused twist's only


def test_zero_quaternion_is_no_orientation_and_others_are_normalized():
    s, out = stream_of([make_imu(1.0, orientation=np.zeros(4)),
                        make_imu(1.1, orientation=np.array([0, 0, 0, 2.0]))])
    assert out[0].orientation is None
    np.testing.assert_allclose(out[1].orientation, [0, 0, 0, 1])
    assert s.report["imu"].issues == {"invalid_orientation_orientation": 1}


def test_covariance_override_replaces_message():
    sensors = (Sensor(name="imu", kind="imu", topic="/imu",
                      covariance=(1, 2, 3, 4, 5, 6, 7, 8, 9)),
               Sensor(name="drive", kind="ackermann", topic="/drive", covariance=(0.5, 0.25)))
    drive = Ackermann(t=1.05, sensor="drive", frame_id="base_link", speed=1.0,
                      steering_angle=0.0, speed_variance=0.01, steering_variance=0.01)
    _, out = stream_of([make_imu(1.0, orientation=None, orientation_covariance=None), drive],
                       sensors=sensors)
    assert out[0].orientation is None and out[0].orientation_covariance is None
    np.testing.assert_array_equal(np.diag(out[0].angular_velocity_covariance), [4, 5, 6])
    np.testing.assert_array_equal(np.diag(out[0].linear_acceleration_covariance), [7, 8, 9])
    assert (out[1].speed_variance, out[1].steering_variance) == (0.5, 0.25)


def test_gnss_datum_is_first_valid_fix_and_no_fix_is_dropped():
    ms = [make_fix(1.0, lat=50.0, status=FixStatus.NO_FIX),
          make_fix(1.1, lat=math.nan),
          make_fix(1.2), make_fix(1.3, lat=48.0 + 1e-5)]
    s, out = stream_of(ms)
    assert s.datum == Datum(latitude=48.0, longitude=11.0, altitude=500.0)
    assert [m.t for m in out] == [1.2, 1.3]
    np.testing.assert_allclose(out[0].position, 0, atol=1e-9)
    assert out[1].position[1] == pytest.approx(1.112, rel=2e-3)  # 1e-5 deg north
    assert s.report["gps"].dropped == {"no_fix": 1, "no_usable_field": 1}
    assert s.report["gps"].issues == {"nan_position": 1}


def test_configured_datum_is_used():
    s, out = stream_of([make_fix(1.0)], datum=Datum(latitude=48.0, longitude=11.0 - 1e-5,
                                                    altitude=400.0))
    assert out[0].position[0] == pytest.approx(0.746, rel=2e-3)  # 1e-5 deg east at 48 N
    assert out[0].position[2] == pytest.approx(100.0, abs=0.01)


def test_iterating_twice_rereads():
    s, first = stream_of([make_imu(1.0), make_odom(1.05), make_imu(1.1)])
    second = list(s)
    assert [m.t for m in first] == [m.t for m in second]
    assert s.report["imu"].read == 2  # reset, not accumulated


def test_drops_withhold_exactly_the_window():
    ms = [make_imu(10.0 + 0.1 * k) for k in range(50)]
    config = Config(sensors=SENSORS)
    s = Stream(FakeSource(ms), config, drops=["imu:1-2", Drop(sensor="*", start=4.0, end=4.3)])
    out = list(s)
    rel = [round(m.t - 10.0, 6) for m in s.withheld]
    assert rel == [1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 4.0, 4.1, 4.2]
    assert len(out) == 50 - 13
    assert s.report["imu"].dropped == {"withheld": 13}


def test_a_drop_window_that_withholds_nothing_is_said():
    # 5 s of IMU from t = 10 s: a window after its end and one over a sensor with no
    # messages simulate no outage, and the report says so (input_notes: the terminal and
    # report.md); the window that withholds is not named.
    ms = [make_imu(10.0 + 0.1 * k) for k in range(50)]
    s = Stream(FakeSource(ms), Config(sensors=SENSORS),
               drops=["imu:1-2", "imu:60-90", "wheel:0-10"])
    assert len(list(s)) == 40
    assert s.report["imu"].dropped == {"withheld": 10}
    notes = input_notes(s.report.to_dict())
    assert notes == [
        "drop window imu:60-90 withheld nothing: imu's measurements span 0.0-4.9 s after "
        "the log's start",
        "drop window wheel:0-10 withheld nothing: the log has no wheel measurement",
    ]


def test_drops_on_husky_gps(husky_bag, husky_config, husky_stream):
    ref_stream, ref = husky_stream
    stream = open_stream(husky_bag, husky_config, drops=["gps:100-160"])
    out = list(stream)
    t0 = ref_stream.start_time

    def in_window(m):
        return m.sensor == "gps" and 100 <= m.t - t0 < 160

    expected = [m.t for m in ref if in_window(m)]
    print("husky gps:100-160 withheld", len(expected), "of", stream.report["gps"].read)
    assert len(expected) == pytest.approx(150, abs=2)  # 60 s at 2.5 Hz
    assert [m.t for m in stream.withheld] == expected
    assert [m.t for m in out] == [m.t for m in ref if not in_window(m)]
    assert stream.report["gps"].dropped == {"withheld": len(expected)}
    np.testing.assert_array_equal(stream.withheld[0].position,
                                  next(m for m in ref if in_window(m)).position)


@pytest.mark.parametrize("text", ["gps", "gps:10", "gps:a-b", ":1-2", "gps:5-3", "gps:1-1"])
def test_parse_drop_rejects(text):
    with pytest.raises(ConfigError) as exc:
        parse_drop(text)
    assert exc.value.key == "--drop"


def test_parse_drop_accepts():
    assert parse_drop("gps:200-260") == Drop(sensor="gps", start=200.0, end=260.0)
    assert parse_drop(" *:0.5-1.25 ") == Drop(sensor="*", start=0.5, end=1.25)


def test_drop_of_unknown_sensor_is_a_config_error(tmp_path):
    # Named where it was written: --drop (the caller's), or the configuration's stream.drops.
    with pytest.raises(ConfigError) as exc:
        Stream(FakeSource([]), Config(sensors=SENSORS), drops=["gnss:1-2"])
    assert "gnss" in str(exc.value) and (exc.value.path, exc.value.key) == (None, "--drop")
    config = Config(sensors=SENSORS, source=tmp_path / "c.yaml",
                    stream=StreamConfig(drops=(Drop(sensor="gnss", start=1, end=2),)))
    with pytest.raises(ConfigError) as exc:
        Stream(FakeSource([]), config)
    assert (exc.value.path, exc.value.key) == (str(tmp_path / "c.yaml"), "stream.drops")

