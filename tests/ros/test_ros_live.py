"""The node's core (graphloc.ros.live), its parameters and its message conversion, without
a ROS master: ordering, late messages, waiting for transforms, validation, latency."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from graphloc.config import Config, Sensor, StaticTransform, load_config
from graphloc.config.ekf import EkfConfig
from graphloc.errors import ConfigError
from graphloc.frames import FrameTree, Transform, rpy_to_matrix
from graphloc.measurements import Imu, Measurement, Odometry
from graphloc.ros.convert import measurement_from_bytes, ros1_type, sensor_frames
from graphloc.ros.live import LiveFilter, live_filter_for, sensor_names
from graphloc.ros.params import config_from_parameters
from graphloc.sources.checks import validate
from graphloc.sources.msgtypes import typestore
from graphloc.sources.rosbag import RosbagSource
from graphloc.trajectory import State


class Recorder:
    """Stand-in estimator: remembers what it was given, in order; its estimate is the
    stamp of the newest measurement."""

    name = "recorder"

    def __init__(self, config: Config, frames: FrameTree):
        self.frames = frames
        self.seen: list[Measurement] = []

    def process(self, m: Measurement) -> State | None:
        self.seen.append(m)
        return self.estimate()

    def estimate(self) -> State | None:
        if not self.seen:
            return None
        t = max(m.t for m in self.seen)
        return State(t, np.zeros(3), np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3))

    def finish(self):  # noqa: ANN201
        raise NotImplementedError

    def summary(self) -> dict:
        return {}


def _config(imu_mount: bool = True, predict: bool = False) -> Config:
    sensors = (Sensor(name="imu0", kind="imu", topic="/imu"),
               Sensor(name="odom0", kind="odometry", topic="/odom"))
    st = (StaticTransform(parent="base_link", child="imu_link", rpy=(0.0, 0.0, 0.5)),)
    return Config(sensors=sensors, static_transforms=st if imu_mount else (),
                  ekf=EkfConfig(predict_to_current_time=predict))


def _imu(t: float, frame: str = "imu_link", cov: float = 0.01) -> Imu:
    def c() -> np.ndarray:
        return np.eye(3) * cov

    return Imu(t, "imu0", frame, np.array([0, 0, 0, 1.0]), c(), np.zeros(3), c(),
               np.zeros(3), c())


def _odom(t: float) -> Odometry:
    c = np.eye(6) * 0.01
    return Odometry(t, "odom0", "odom", "base_link", np.zeros(3), np.array([0, 0, 0, 1.0]),
                    c, np.array([1.0, 0, 0]), np.zeros(3), c)


def _live(**kw) -> tuple[LiveFilter, list[Recorder]]:  # noqa: ANN003
    made: list[Recorder] = []

    def factory(config: Config, frames: FrameTree) -> Recorder:
        made.append(Recorder(config, frames))
        return made[-1]

    config = kw.pop("config", None) or _config()
    return LiveFilter(config, factory, **kw), made


def test_a_tick_fuses_the_queue_in_stamp_order():
    live, made = _live()
    for m in (_odom(10.02), _imu(10.00), _imu(10.033), _odom(10.0)):
        live.push(m, arrival_ros=0.0)
    assert made == []  # nothing is built before the first tick
    state = live.tick(now_ros=0.1)
    assert [m.t for m in made[0].seen] == [10.0, 10.0, 10.02, 10.033]
    assert state is not None and state.t == 10.033
    assert live.tick(now_ros=0.2) is None  # nothing new, nothing to publish


def test_a_message_stamped_hours_from_ros_time_is_dropped_and_said_once():
    # husky_bag1 (2015) played without --clock: ROS time is the wall clock's, 2026. The
    # EKF had predicted across the years and its covariance overflowed (numpy warnings).
    live, made = _live()
    wall = 1.79e9
    for k in range(3):
        live.push(_imu(1.43e9 + 0.01 * k), arrival_ros=wall + 0.01 * k)
    live.push(_odom(wall - 0.02), arrival_ros=wall + 0.03)  # its own clock: fused
    live.tick(now_ros=wall + 2.0)  # (past tf_wait: the IMU never came in)
    assert [m.sensor for m in made[0].seen] == ["odom0"]
    assert live.report["imu0"].dropped == {"off_ros_clock": 3}
    assert len(live.errors) == 1 and live.errors[0].startswith(
        "imu0: stamped 360000000 s from ROS time, dropped: a bag played without --clock")


@pytest.mark.parametrize("window", [math.nan, math.inf, -1.0])
def test_a_reorder_window_that_means_nothing_is_refused(window):
    # NaN had held every message for good: the node ran and fused nothing, without a word.
    with pytest.raises(ConfigError) as exc:
        live_filter_for(_config(), "isam2", reorder_window=window)
    assert exc.value.key == "--reorder-window"


def _with_imu_topic(topic: str) -> Config:
    return _config().model_copy(update={"sensors": (Sensor(name="imu0", kind="imu",
                                                           topic=topic),)})


@pytest.mark.parametrize("topic", ["bad_topic!", "/imu//data", "9imu", "/imu-data"])
def test_a_topic_that_is_no_ros_name_is_refused_before_the_node_subscribes(topic):
    # rospy had logged FATAL and run on without the sensor; Cyclone had raised.
    with pytest.raises(ConfigError) as exc:
        live_filter_for(_with_imu_topic(topic), "ekf")
    assert exc.value.key == "sensors.0.topic"


def test_ros_names_are_taken_and_a_topic_with_a_space_refused_by_the_configuration():
    for good in ("/imu/data", "imu", "~imu", "~/imu", "/robot_1/imu"):
        live_filter_for(_with_imu_topic(good), "ekf")
    with pytest.raises(ValueError, match="should match pattern"):
        Sensor(name="imu0", kind="imu", topic="bad topic")


def test_late_messages_are_dropped_or_fused_and_counted():
    for policy, fused in (("drop", [10.0, 10.1]), ("fuse", [10.0, 10.1, 10.05])):
        live, made = _live(late=policy)
        live.push(_imu(10.0))
        live.push(_odom(10.1))
        live.tick()
        live.push(_imu(10.05))  # arrives after a newer odometry was fused
        live.tick()
        assert [m.t for m in made[0].seen] == fused
        counts = live.report["imu0"]
        assert counts.read == 2
        if policy == "drop":
            assert (counts.passed, counts.dropped) == (1, {"late": 1})
        else:
            assert (counts.passed, counts.issues) == (2, {"late_fused": 1})


def test_a_smoother_holds_a_message_until_every_sensor_is_past_its_stamp():
    live, made = _live(reorder_window=0.05)
    live.push(_odom(10.1))
    live.push(_imu(10.07))
    live.tick()
    # Both sensors are past 10.07; the odometry waits for the IMU (10.1 - 0.05 < 10.1).
    assert [m.t for m in made[0].seen] == [10.07]
    assert live.next_due() is None  # no ROS times, no delays: only the IMU's next message
    live.push(_imu(10.09))  # older than the odometry, held: it comes in order
    live.push(_odom(10.2))
    live.tick()
    assert [m.t for m in made[0].seen] == [10.07, 10.09, 10.1]
    assert live.report["imu0"].dropped == {}
    live.push(_odom(10.3))  # the window caps the wait: 10.2 <= 10.3 - 0.05
    live.tick()
    assert [m.t for m in made[0].seen][-1] == 10.2


def test_a_sensors_delay_says_when_nothing_older_can_come():
    # The husky's way: the IMU lands 25 ms after its stamp, the odometry at once.
    live, made = _live(reorder_window=0.3, clock=lambda: 0.0)  # ticks take no time
    for k in range(5):  # the record: each sensor's delay
        live.push(_imu(10.0 + 0.033 * k), arrival_ros=10.025 + 0.033 * k)
        live.push(_odom(10.0 + 0.033 * k + 0.001), arrival_ros=10.0012 + 0.033 * k)
    live.tick(now_ros=10.2)
    live.push(_odom(10.2), arrival_ros=10.2004)
    live.tick(now_ros=10.2004)
    assert made[0].seen[-1].t < 10.2  # an IMU sample stamped before it may still come
    due = live.next_due()
    assert due == pytest.approx(10.2 + 0.025 + 0.002, abs=1e-5)  # its delay and margin
    live.tick(now_ros=due - 0.001)
    assert made[0].seen[-1].t < 10.2
    live.tick(now_ros=due)
    assert made[0].seen[-1].t == 10.2  # no arrival needed
    assert live.next_due() is None
    # A sensor silent past its timeout is not waited for.
    live.push(_odom(11.5), arrival_ros=11.5)
    live.tick(now_ros=11.5)
    assert made[0].seen[-1].t == 11.5


def test_a_sensor_the_order_does_not_wait_for_is_dropped_when_late_instead():
    # As above, but the IMU is not waited for: the odometry is fused as it lands, and the
    # IMU sample stamped before it, landing 25 ms later, is dropped and counted.
    live, made = _live(reorder_window=0.3, clock=lambda: 0.0, no_wait_for=("imu0",))
    for k in range(5):
        live.push(_imu(10.0 + 0.033 * k), arrival_ros=10.025 + 0.033 * k)
        live.push(_odom(10.0 + 0.033 * k + 0.001), arrival_ros=10.0012 + 0.033 * k)
    live.tick(now_ros=10.2)
    live.push(_odom(10.2), arrival_ros=10.2004)
    live.tick(now_ros=10.2004)
    assert made[0].seen[-1].t == 10.2  # not held for the IMU's 25 ms
    assert live.next_due() is None
    dropped_before = live.report["imu0"].dropped.get("late", 0)
    live.push(_imu(10.198), arrival_ros=10.223)
    live.tick(now_ros=10.223)
    assert made[0].seen[-1].t == 10.2
    assert live.report["imu0"].dropped["late"] == dropped_before + 1
    # An IMU sample stamped after everything fused is fused as it lands: the odometry,
    # still waited for, is past it by its own delay.
    live.push(_imu(10.231), arrival_ros=10.256)
    live.tick(now_ros=10.256)
    assert made[0].seen[-1].t == 10.231


class Completer(Recorder):
    """Stand-in smoother that takes a late IMU sample (as GraphSmoother.takes_late does for
    the interval it belongs to) once told which sensors are not waited for."""

    def __init__(self, config: Config, frames: FrameTree):
        super().__init__(config, frames)
        self.not_waited: set[str] = set()

    def complete_late(self, sensors) -> bool:  # noqa: ANN001
        self.not_waited = set(sensors)
        return True

    def takes_late(self, m: Measurement) -> bool:
        return m.sensor in self.not_waited and m.t > 10.1


def test_a_late_sample_the_estimator_takes_is_completed_not_dropped():
    made: list[Completer] = []

    def factory(config: Config, frames: FrameTree) -> Completer:
        made.append(Completer(config, frames))
        return made[-1]

    live = LiveFilter(_config(), factory, reorder_window=0.3, clock=lambda: 0.0,
                      no_wait_for=("imu0",))
    for k in range(5):
        live.push(_imu(10.0 + 0.033 * k), arrival_ros=10.025 + 0.033 * k)
        live.push(_odom(10.0 + 0.033 * k + 0.001), arrival_ros=10.0012 + 0.033 * k)
    live.tick(now_ros=10.2)
    assert made[0].not_waited == {"imu0"}  # told before the first measurement
    live.push(_odom(10.2), arrival_ros=10.2004)
    live.tick(now_ros=10.2004)
    live.push(_imu(10.198), arrival_ros=10.223)  # after the odometry at 10.2: late
    live.tick(now_ros=10.223)
    assert made[0].seen[-1].t == 10.198  # given to the estimator, which takes it
    assert live.report["imu0"].issues["late_completed"] == 1
    assert "late" not in live.report["imu0"].dropped
    live.push(_imu(10.05), arrival_ros=10.224)  # one it does not take: dropped
    live.tick(now_ros=10.224)
    assert live.report["imu0"].dropped["late"] == 1


class MovingCompleter(Completer):
    """Completer whose estimate drives east at 1 m/s, turning at 0.5 rad/s."""

    def estimate(self) -> State | None:
        state = super().estimate()
        if state is None:
            return None
        return dataclasses.replace(state, position=np.array([state.t, 0.0, 0.0]),
                                   linear_velocity=np.array([1.0, 0.0, 0.0]),
                                   angular_velocity=np.array([0.0, 0.0, 0.5]))


@pytest.mark.parametrize("predict", [False, True])
def test_predicting_to_the_current_time_publishes_a_late_sample_in_its_own_tick(predict):
    """A late IMU sample (not waited for) changes the newest estimate but not its stamp:
    it reaches a publication with the next message, unless the node publishes the
    estimate carried to the tick's time (predict_to_current_time, as ekf_node does)."""
    config = _config(predict=predict)
    clock = iter([])
    live = LiveFilter(config, MovingCompleter, reorder_window=0.3,
                      clock=lambda: next(clock), no_wait_for=("imu0",))
    for k in range(5):
        live.push(_imu(10.0 + 0.033 * k), arrival=0.0, arrival_ros=10.025 + 0.033 * k)
        live.push(_odom(10.0 + 0.033 * k + 0.001), arrival=0.0,
                  arrival_ros=10.0012 + 0.033 * k)
    clock = iter([1.0, 1.0])
    live.mark_published(live.tick(now_ros=10.2), wall=1.0)  # the start-up's
    live.push(_odom(10.2), arrival=2.0, arrival_ros=10.2004)
    clock = iter([2.0, 2.0])
    live.mark_published(live.tick(now_ros=10.2004), wall=2.001)
    live.push(_imu(10.198), arrival=2.022, arrival_ros=10.223)  # after the odometry: late
    clock = iter([2.022, 2.022])
    state = live.tick(now_ros=10.223)
    assert live.report["imu0"].issues["late_completed"] == 1
    if not predict:
        assert state is None  # the newest stamp, 10.2, is published already
        assert live.sensor_latencies.get("imu0", []) == []
        return
    assert state.t == pytest.approx(10.223)
    # By hand: from (10.2, 0) heading east at 1 m/s and turning at 0.5 rad/s, 23 ms on:
    # 23 mm east, yaw 0.0115 rad.
    np.testing.assert_allclose(state.position, [10.223, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(state.orientation, [0, 0, math.sin(0.0115 / 2),
                                                   math.cos(0.0115 / 2)], atol=1e-12)
    live.mark_published(state, wall=2.023)
    assert live.sensor_latencies["imu0"] == [pytest.approx(0.001)]


def test_predicting_timer_ticks_publish_while_a_sensor_is_live():
    """With nothing new to fuse, a timer tick still publishes the estimate carried to its
    time, as ekf_node does, until every sensor is past its timeout (imu0 and odom0: 1 s)."""
    config = _config(predict=True)
    live = LiveFilter(config, MovingCompleter, clock=lambda: 0.0)
    live.push(_imu(10.0), arrival=0.0, arrival_ros=10.001)
    live.push(_odom(10.0), arrival=0.0, arrival_ros=10.001)
    first = live.tick(now_ros=10.01)
    live.mark_published(first)
    assert first.t == pytest.approx(10.01)
    ahead = live.tick(now_ros=10.5)  # nothing queued: carried on, 0.5 s at 1 m/s
    assert ahead is not None and ahead.t == 10.5
    np.testing.assert_allclose(ahead.position[:2], [10.5, 0.0], atol=1e-12)
    live.mark_published(ahead)
    assert live.tick(now_ros=11.2) is None  # both sensors silent for over 1 s: stale


class Holding(Recorder):
    """Stand-in EKF: its estimate leaves out the newest measurement (its timer has not
    reached it yet)."""

    def estimate(self) -> State | None:
        if len(self.seen) < 2:
            return None
        t = sorted(m.t for m in self.seen)[-2]
        return State(t, np.zeros(3), np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3))


def test_a_predicted_publication_counts_only_what_the_estimate_includes():
    config = _config(predict=True)
    clock = iter([])
    live = LiveFilter(config, Holding, late="fuse", clock=lambda: next(clock))
    live.push(_imu(9.99), arrival=0.5, arrival_ros=9.991)
    for k, t in enumerate((10.0, 10.01, 10.02)):
        live.push(_odom(t), arrival=1.0 + k, arrival_ros=t + 0.001)
    clock = iter([3.5, 3.5])
    first = live.tick(now_ros=10.03)
    assert first.t == pytest.approx(10.03)  # the estimate, at 10.01, carried to now
    live.mark_published(first, wall=3.5)  # the start-up's: no latency; 10.02 not in it
    live.push(_odom(10.04), arrival=4.0, arrival_ros=10.041)
    clock = iter([4.0, 4.0])
    live.mark_published(live.tick(now_ros=10.05), wall=4.01)
    # The estimate is at 10.02 now: 10.02's latency, and not yet 10.04's, fused but held.
    np.testing.assert_allclose(live.latencies, [1.01])
    live.push(_odom(10.06), arrival=5.0, arrival_ros=10.061)
    clock = iter([5.0, 5.0])
    live.mark_published(live.tick(now_ros=10.07), wall=5.01)
    np.testing.assert_allclose(live.latencies, [1.01, 1.01])  # 10.04's, now included


def test_a_sensor_not_waited_for_still_waits_for_the_others():
    # imu0 is not waited for; odom1 lands 20 ms after its stamps and is. An odometry
    # message of odom0 is held for odom1 alone: due at its stamp + odom1's delay + margin,
    # not at the later time the IMU's 25 ms would give; and an IMU sample ahead of odom1
    # is held too (only its own lateness is not waited for).
    sensors = (Sensor(name="imu0", kind="imu", topic="/imu"),
               Sensor(name="odom0", kind="odometry", topic="/odom"),
               Sensor(name="odom1", kind="odometry", topic="/odom1"))
    st = (StaticTransform(parent="base_link", child="imu_link"),)
    live, made = _live(config=Config(sensors=sensors, static_transforms=st),
                       reorder_window=0.3, clock=lambda: 0.0, no_wait_for=("imu0",))
    odom1 = _odom(0.0)
    for k in range(3):
        t = 10.0 + 0.1 * k
        live.push(_imu(t), arrival_ros=t + 0.025)
        live.push(_odom(t + 0.001), arrival_ros=t + 0.0012)
        live.push(dataclasses.replace(odom1, t=t + 0.002, sensor="odom1"), arrival_ros=t + 0.022)
    live.tick(now_ros=10.3)
    live.push(_odom(10.4), arrival_ros=10.4002)
    live.tick(now_ros=10.4002)
    assert made[0].seen[-1].t < 10.4
    assert live.next_due() == pytest.approx(10.4 + 0.02 + 0.002, abs=1e-4)
    live.push(_imu(10.41), arrival_ros=10.411)  # ahead of odom1's record: held
    live.tick(now_ros=10.411)
    assert [m.t for m in made[0].seen if m.t >= 10.4] == []
    live.tick(now_ros=10.425)  # odom1 is past 10.4 by its delay, not yet past 10.41
    assert [m.t for m in made[0].seen if m.t >= 10.4] == [10.4]
    live.tick(now_ros=10.435)
    assert [m.t for m in made[0].seen if m.t >= 10.4] == [10.4, 10.41]


def test_sensor_names_reads_a_comma_separated_option():
    assert sensor_names("imu0, imu1,") == ("imu0", "imu1")
    assert sensor_names("") == ()


def test_no_wait_for_names_a_configured_sensor_of_a_smoother():
    with pytest.raises(ConfigError, match="no sensor named gps") as err:
        _live(no_wait_for=("gps",))
    assert err.value.key == "--no-wait-for"
    with pytest.raises(ConfigError, match="for the smoothers") as err:
        live_filter_for(_config(), "ekf", no_wait_for=("imu0",))  # it waits for nothing
    assert err.value.key == "--no-wait-for"
    assert live_filter_for(_config(), "isam2", no_wait_for=("imu0",)).no_wait_for == {"imu0"}


def test_duplicates_and_nan_stamps_are_dropped_as_the_stream_drops_them():
    live, made = _live()
    live.push(_imu(1.0))
    live.push(_imu(1.0))
    live.push(_imu(math.nan))
    live.push(_odom(1.0))
    live.tick()
    assert live.report["imu0"].dropped == {"duplicate": 1, "nan_stamp": 1}
    assert live.report["imu0"].read == 3 and live.report["imu0"].passed == 1


def test_validation_is_the_streams():
    """An IMU whose orientation covariance is NaN loses that group, as offline; one with
    nothing usable left is dropped with the Stream's reason."""
    live, made = _live()
    bad = _imu(1.0)
    bad.orientation_covariance[0, 0] = math.nan
    worse = Imu(1.1, "imu0", "imu_link", None, None, None, None, np.full(3, np.nan),
                np.eye(3))
    for m in (bad, worse, _odom(1.2)):
        live.push(m)
    live.tick()
    fused = made[0].seen[0]
    expected = validate(bad, [])
    assert fused.orientation is None and expected.orientation is None
    np.testing.assert_array_equal(fused.angular_velocity_covariance,
                                  expected.angular_velocity_covariance)
    assert live.report["imu0"].dropped == {"no_usable_field": 1}
    assert live.report["imu0"].issues == {"nan_orientation": 1, "nan_linear_acceleration": 1}


def test_nothing_is_fused_before_the_mounts_are_known():
    """The IMU's mount comes from tf only after a while; until then (or tf_wait) the queue
    waits, and the estimator is built on a FrameTree that has it."""
    mount = Transform(rpy_to_matrix(0.0, 0.0, 0.5), np.array([0.1, 0.0, 0.2]))
    available: dict[str, Transform] = {}
    live, made = _live(config=_config(imu_mount=False),
                       lookup=lambda target, source: available.get(source), tf_wait=1.0)
    live.push(_odom(10.0), arrival_ros=100.0)
    live.push(_imu(10.01), arrival_ros=100.0)
    assert live.tick(now_ros=100.5) is None and made == []
    available["imu_link"] = mount  # /tf_static arrived
    assert live.tick(now_ros=100.6) is not None
    tf = made[0].frames.lookup("base_link", "imu_link")
    np.testing.assert_allclose(tf.translation, [0.1, 0.0, 0.2])
    assert [m.sensor for m in made[0].seen] == ["odom0", "imu0"]


def test_an_unresolvable_mount_is_dropped_after_tf_wait():
    live, made = _live(config=_config(imu_mount=False), lookup=lambda t, s: None, tf_wait=1.0)
    live.push(_imu(10.0), arrival_ros=100.0)
    live.push(_odom(10.01), arrival_ros=100.0)
    assert live.tick(now_ros=100.5) is None
    live.tick(now_ros=101.0)
    assert [m.sensor for m in made[0].seen] == ["odom0"]
    assert live.report["imu0"].dropped == {"no_transform": 1}


def test_latency_runs_from_arrival_to_the_publication_that_includes_it():
    clock = iter([])  # every time is given explicitly below
    live, made = _live(clock=lambda: next(clock))
    # The first publication ends the start-up: its own figure, not a latency.
    live.push(_imu(9.0), arrival=4.000)
    live.push(_odom(9.0), arrival=4.001)
    clock = iter([4.5, 4.5])  # tick start, tick end
    first = live.tick()
    assert first is not None
    live.mark_published(first, wall=4.600)
    assert live.latencies == [] and live.first_estimate_s == pytest.approx(0.6)
    live.push(_imu(10.0), arrival=5.000)
    live.push(_odom(10.02), arrival=5.010)
    clock = iter([5.020, 5.021])
    state = live.tick()
    live.mark_published(state, wall=5.030)
    np.testing.assert_allclose(sorted(live.latencies), [0.020, 0.030])
    lat = live.latency().to_dict()
    assert lat["count"] == 2 and lat["p50_ms"] == pytest.approx(25.0)


def test_status_reports_timeouts_per_sensor():
    live, _ = _live()
    live.push(_imu(10.0), arrival_ros=100.0)
    status = live.status(now_ros=100.5)
    assert status["sensors"]["imu0"]["timed_out"] is False
    assert status["sensors"]["odom0"]["timed_out"] is True  # never heard
    assert live.status(now_ros=102.0)["sensors"]["imu0"]["timed_out"] is True
    assert status["initialized"] is False and status["queued"] == 1


def test_live_messages_convert_exactly_as_the_offline_reader_converts_them(husky_bag,
                                                                          husky_rl_yaml):
    """The serialized bytes a subscriber receives are the bag's; measurement_from_bytes must
    give what RosbagSource gives for the same messages."""
    config = load_config(husky_rl_yaml)
    offline = {}
    for m in RosbagSource(husky_bag, config).messages():
        offline.setdefault(m.sensor, []).append(m)
        if all(len(v) >= 50 for v in offline.values()) and len(offline) == 2:
            break
    sensors = {s.topic: s for s in config.sensors}
    live: dict[str, list[Measurement]] = {}
    with AnyReader([husky_bag], default_typestore=typestore(1)) as reader:
        conns = [c for c in reader.connections if c.topic in sensors]
        for conn, _, raw in reader.messages(connections=conns):
            s = sensors[conn.topic]
            assert conn.msgtype.replace("/msg/", "/") == ros1_type(s.kind)
            live.setdefault(s.name, []).append(measurement_from_bytes(raw, s))
            if all(len(live.get(n, [])) >= 50 for n in offline):
                break
    for name, ms in offline.items():
        for a, b in zip(ms[:50], live[name][:50], strict=True):
            assert a.t == b.t and a.frame_id == b.frame_id
            for f in ("orientation", "linear_acceleration", "linear_velocity", "position"):
                if hasattr(a, f):
                    np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert sensor_frames(live["imu0"][0]) == ("imu_link",)
    assert sensor_frames(live["odom0"][0]) == ("base_link",)


def _husky_block(husky_rl_yaml) -> dict:  # noqa: ANN001
    data = yaml.safe_load(husky_rl_yaml.read_text())
    return data["test_ekf_localization_node_bag1_ekf"]["ros__parameters"]


def test_parameter_server_block_reads_like_the_file(husky_rl_yaml, husky_expected_yaml):
    """``rosparam get /node`` of the launch file's parameters: the same configuration as
    load_config on the file."""
    from_file = load_config(husky_rl_yaml, static_transforms=husky_expected_yaml)
    live = config_from_parameters(_husky_block(husky_rl_yaml), "/graphloc_ekf",
                                  static_transforms=husky_expected_yaml)
    assert live.sensors == from_file.sensors
    assert live.ekf == from_file.ekf and live.frames == from_file.frames
    assert live.static_transforms == from_file.static_transforms
    # and the smoother weighs odometry as that filter does, as from the file
    assert live.graph.odometry_random_walk == from_file.graph.odometry_random_walk \
        == "process_noise"


def test_parameter_server_wins_over_the_file(husky_rl_yaml):
    block = {**_husky_block(husky_rl_yaml), "frequency": 50.0, "world_frame": "map"}
    config = config_from_parameters(block, "/ekf_se", husky_rl_yaml)
    assert config.ekf.frequency == 50.0 and config.frames.world_frame == "map"
    assert config_from_parameters({}, "/ekf_se", husky_rl_yaml).ekf.frequency == 30.0


def test_parameter_errors_name_the_parameter_server(husky_rl_yaml):
    block = {**_husky_block(husky_rl_yaml), "frequncy": 50.0}
    with pytest.raises(ConfigError) as err:
        config_from_parameters(block, "/ekf_se")
    assert "rosparam:/ekf_se" in str(err.value) and "frequncy" in str(err.value)
    assert "did you mean 'frequency'" in str(err.value)
    with pytest.raises(ConfigError, match="no robot_localization parameters"):
        config_from_parameters({}, "/ekf_se")


def test_an_estimator_with_its_own_timer_is_advanced_to_the_tick_time():
    class Timed(Recorder):
        def __init__(self, config: Config, frames: FrameTree):
            super().__init__(config, frames)
            self.advanced: list[float] = []

        def advance(self, t: float) -> None:
            self.advanced.append(t)

    live = LiveFilter(_config(), Timed)
    live.push(_odom(10.0))
    live.push(_imu(10.01))
    live.tick(now_ros=10.02)
    live.tick(now_ros=10.05)  # nothing queued: still advanced
    assert live.estimator.advanced == [10.02, 10.05]


def test_graphloc_without_the_node_never_imports_ros():
    """ROS stays optional: the CLI, the pipeline and even the node's ROS-free modules load
    without rospy and leave sys.path alone."""
    import subprocess
    import sys

    code = ("import sys, graphloc.cli, graphloc.pipeline, graphloc.ros.live, "
            "graphloc.ros.params, graphloc.ros.convert\n"
            "assert 'rospy' not in sys.modules, 'rospy imported'\n"
            "assert not any('dist-packages' in p for p in sys.path), sys.path\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_an_estimator_error_drops_that_measurement_only():
    class Fragile(Recorder):
        def process(self, m: Measurement) -> State | None:
            if m.sensor == "imu0":
                raise ValueError("bad mount")
            return super().process(m)

    live = LiveFilter(_config(), Fragile)
    live.push(_imu(1.0))
    live.push(_odom(1.1))
    assert live.tick() is not None
    assert live.report["imu0"].dropped == {"estimator_error": 1}
    assert live.report["imu0"].passed == 0  # read == passed + dropped, as the Stream's
    assert [m.sensor for m in live.estimator.seen] == ["odom0"]
    assert live.errors == ["imu0 t=1.000: ValueError: bad mount"]


def test_a_live_smoother_publishes_what_it_would_with_smoothed_covariances(husky_config,
                                                                           husky_stream):
    # The node's smoothers skip the smoothed covariances (nothing live reads them, and
    # fixed_lag's cost its update's path): the estimates they publish are unchanged.
    from graphloc.estimator import make_estimator
    from graphloc.ros.live import live_smoother_config

    stream, measurements = husky_stream
    live = live_smoother_config(husky_config)
    assert not live.graph.smoothed_covariances and husky_config.graph.smoothed_covariances
    assert live.sensors == husky_config.sensors
    t0 = measurements[0].t
    outputs = []
    for config in (husky_config, live):
        est = make_estimator("fixed_lag", config, stream.frames)
        outputs.append([s for m in measurements if m.t - t0 < 30.0
                        if (s := est.process(m)) is not None])
    assert len(outputs[0]) == len(outputs[1]) > 100
    for a, b in zip(*outputs, strict=True):
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.pose_covariance, b.pose_covariance)
    assert live_filter_for(husky_config, "fixed_lag").factory(
        husky_config, stream.frames).cfg.smoothed_covariances is False
