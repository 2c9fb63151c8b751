"""Every scenario file, simulated briefly into a log and read back: with rosbags directly
(topics, rates, dropout gaps, /tf_static) and through graphloc.sources.open_stream (the
measurements the simulator produced: counts, stamps, values)."""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from graphloc.config import load_config
from graphloc.errors import ConfigError, LogError
from graphloc.frames import quat_to_matrix
from graphloc.measurements import Ackermann, Gnss, Imu, Odometry
from graphloc.sim import list_scenarios, load_scenario, simulate
from graphloc.sim.run import config_yaml
from graphloc.sim.scenarios import find_scenario
from graphloc.sim.sensors import keep_mask
from graphloc.sources import open_stream
from graphloc.sources.msgtypes import typestore
from graphloc.trajectory import read_tum

EXPECTED = {"01_basic_motion", "02_direction_change", "03_imu_dropout",
            "04_gnss_odometry_long", "05_dual_imu_reverse_dropout", "tunnel", "multipath",
            "one_hour"}


def short_duration(name: str) -> float:
    """Long enough to cover the scenario's dropout windows, short enough for the suite."""
    sc = load_scenario(name)
    ends = [w.end for s in sc.sensors for w in s.dropouts]
    return max(ends) + 4.0 if ends else 12.0


def read_log(path: Path) -> dict[str, list[tuple[int, object, object]]]:
    """topic -> [(log time ns, message, connection)], straight from rosbags."""
    out: dict[str, list] = defaultdict(list)
    with AnyReader([path], default_typestore=typestore(2)) as reader:
        for conn, t, raw in reader.messages():
            out[conn.topic].append((t, reader.deserialize(raw, conn.msgtype), conn))
    return out


def stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    return {name: simulate(name, out / name, seed=11, duration=short_duration(name))
            for name, _ in list_scenarios()}


def test_the_named_scenarios_exist_and_validate():
    names = {n for n, _ in list_scenarios()}
    assert EXPECTED <= names
    for name in names:
        sc = load_scenario(name)
        assert sc.name == name and sc.description
    assert find_scenario("basic_motion") == find_scenario("01_basic_motion")


def test_what_a_scenario_asks_of_the_gnss_reaches_its_configuration(tmp_path):
    """The multipath scenario's street-canyon user asks for a Huber kernel and
    robot_localization's Mahalanobis gate on the fixes; a scenario that asks for neither
    leaves the sensor's defaults (no kernel, no gate)."""
    def gnss(name):
        path = tmp_path / f"{name}.yaml"
        path.write_text(config_yaml(load_scenario(name)), encoding="utf-8")
        return next(s for s in load_config(path).sensors if s.kind == "gnss")

    canyon = gnss("multipath")
    assert (canyon.robust_kernel, canyon.pose_rejection_threshold) == ("huber", 5.0)
    open_sky = gnss("04_gnss_odometry_long")
    assert (open_sky.robust_kernel, open_sky.pose_rejection_threshold) == ("none", math.inf)


def test_one_hour_and_long_scenarios_are_long():
    assert load_scenario("one_hour").duration == 3600
    sc = load_scenario("tunnel")
    (w,) = sc.gnss.dropouts
    assert w.end - w.start == 60


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_log_topics_rates_and_gaps(logs, name):
    res = logs[name]
    sc = res.scenario
    got = read_log(res.log)
    topics = {sc.ground_truth.topic, *sc.topics.values()}
    if sc.imus or sc.gnss:
        topics.add("/tf_static")
    assert set(got) == topics
    assert {t: len(v) for t, v in got.items()} == res.counts

    rates = {sc.ground_truth.topic: sc.ground_truth.rate}
    windows, no_fix = {}, {}
    for s in sc.sensors:
        for key, topic in sc.topics.items():
            if key.split(".")[0] == s.name:
                rates[topic] = s.rate
                windows[topic] = s.dropouts
                no_fix[topic] = getattr(s, "dropout_reports", "") == "no_fix"
    for topic, rate in rates.items():
        t_log = np.array([t for t, _, _ in got[topic]]) * 1e-9
        t_hdr = np.array([stamp(m) for _, m, _ in got[topic]])
        np.testing.assert_allclose(t_log, t_hdr, atol=1e-6)  # recorded when stamped
        rel = t_hdr - res.start_time
        assert rel[0] == pytest.approx(0.0, abs=1e-6)
        assert rel[-1] == pytest.approx(np.floor(res.duration * rate + 1e-6) / rate, abs=1e-3)
        gaps = np.diff(rel)
        assert np.median(gaps) == pytest.approx(1.0 / rate, abs=1e-6)
        if no_fix.get(topic):
            # The receiver goes on publishing: NO_FIX, without a position, in the windows.
            inside = ~keep_mask(rel, windows[topic])
            status = np.array([m.status.status for _, m, _ in got[topic]])
            lat = np.array([m.latitude for _, m, _ in got[topic]])
            assert inside.any() and np.all(status[inside] == -1)
            assert np.all(np.isnan(lat[inside])) and np.all(status[~inside] == 0)
            assert np.all(np.isfinite(lat[~inside]))
            assert np.max(gaps) == pytest.approx(1 / rate, abs=1e-6)
            continue
        for w in windows.get(topic, ()):
            assert not np.any((rel >= w.start + 1e-6) & (rel < w.end - 1e-6)), topic
            # The one gap across the window: last stamp before it to the first one after.
            before = rel[rel < w.start - 1e-6].max()
            after = rel[rel >= w.end - 1e-6].min()
            assert after - before == pytest.approx(w.end - w.start + 1 / rate, abs=1e-3)
        others = gaps[gaps > 1.5 / rate]
        assert len(others) == len(windows.get(topic, ()))


def test_ground_truth_topic_and_tum_file(logs):
    res = logs["02_direction_change"]
    truth, rate = res.truth, res.scenario.ground_truth.rate
    idx = np.arange(0, len(truth), round(truth.rate / rate))
    msgs = [m for _, m, _ in read_log(res.log)["/ground_truth"]]
    assert len(msgs) == len(idx) and msgs[0].header.frame_id == "map"
    pos = np.array([[m.pose.pose.position.x, m.pose.pose.position.y] for m in msgs])
    np.testing.assert_array_equal(pos, truth.position[idx, :2])
    yaw = np.array([2 * np.arctan2(m.pose.pose.orientation.z, m.pose.pose.orientation.w)
                    for m in msgs])
    np.testing.assert_allclose(np.unwrap(yaw), truth.yaw[idx], atol=1e-12)
    vx = np.array([m.twist.twist.linear.x for m in msgs])
    np.testing.assert_array_equal(vx, truth.speed[idx])
    assert (vx < 0).any()  # it reverses
    tum = read_tum(res.truth_tum)
    np.testing.assert_allclose(tum.t, res.start_time + truth.t[idx], atol=1e-6)
    np.testing.assert_allclose(tum.position, truth.position[idx], atol=1e-6)


@pytest.mark.parametrize("name", ["03_imu_dropout", "05_dual_imu_reverse_dropout"])
def test_tf_static_gives_the_mounts_latched(logs, name):
    res = logs[name]
    ((_, msg, conn),) = read_log(res.log)["/tf_static"]
    qos = conn.ext.offered_qos_profiles
    assert qos and qos[0].durability.name == "TRANSIENT_LOCAL"
    by_child = {tf.child_frame_id: tf for tf in msg.transforms}
    for imu in res.scenario.imus:
        tf = by_child[imu.mount.frame]
        assert tf.header.frame_id == "base_link"
        r = tf.transform.rotation
        np.testing.assert_allclose(quat_to_matrix(np.array([r.x, r.y, r.z, r.w])),
                                   imu.mount.rotation, atol=1e-12)
        t = tf.transform.translation
        np.testing.assert_allclose([t.x, t.y, t.z], imu.mount.translation)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_stream_gives_what_the_simulator_produced(logs, name):
    res = logs[name]
    config = load_config(res.config)
    sc = res.scenario
    assert config.vehicle.wheelbase == sc.vehicle.wheelbase
    assert config.datum == sc.datum
    stream = open_stream(res.log, config)
    by_sensor: dict[str, list] = defaultdict(list)
    for m in stream:
        by_sensor[m.sensor].append(m)
    assert set(by_sensor) == {s.name for s in config.sensors}
    assert stream.frames.has("base_link") == bool(sc.imus or sc.gnss)
    for s in sc.imus:
        ms = by_sensor[s.name]
        d = res.imus[s.name]
        assert all(isinstance(m, Imu) for m in ms) and len(ms) == len(d.t)
        np.testing.assert_allclose([m.t for m in ms], res.start_time + d.t, atol=1e-6)
        np.testing.assert_array_equal([m.angular_velocity for m in ms], d.angular_velocity)
        np.testing.assert_array_equal([m.linear_acceleration for m in ms],
                                      d.linear_acceleration)
        np.testing.assert_allclose(ms[0].angular_velocity_covariance,
                                   d.angular_velocity_covariance)
        assert (ms[0].orientation is None) == (d.orientation is None)
        lookup = stream.frames.lookup("base_link", s.mount.frame)
        np.testing.assert_allclose(lookup.rotation, s.mount.rotation, atol=1e-12)
    if sc.gnss is not None:
        ms = by_sensor[sc.gnss.name]
        fix = res.gnss.fix
        assert all(isinstance(m, Gnss) for m in ms) and len(ms) == fix.sum()
        np.testing.assert_allclose([m.t for m in ms], res.start_time + res.gnss.t[fix],
                                   atol=1e-6)
        # ENU about the configured datum: the simulator's ENU back through pymap3d.
        np.testing.assert_allclose([m.position for m in ms], res.gnss.enu[fix], atol=1e-6)
        report = stream.report[sc.gnss.name]
        assert report.read == len(res.gnss.t)
        assert sum(report.dropped.values()) == (~fix).sum()
        np.testing.assert_allclose(ms[0].covariance, res.gnss.covariance)
    if sc.chassis is not None:
        ms = by_sensor[sc.chassis.name]
        c = res.chassis
        assert len(ms) == len(c.t)
        np.testing.assert_allclose([m.t for m in ms], res.start_time + c.t, atol=1e-6)
        if sc.chassis.fuse_as == "odometry":
            assert all(isinstance(m, Odometry) for m in ms)
            np.testing.assert_array_equal([m.linear_velocity[0] for m in ms], c.speed)
            np.testing.assert_array_equal([m.angular_velocity[2] for m in ms], c.twist[:, 2])
            np.testing.assert_array_equal([m.position[:2] for m in ms], c.position[:, :2])
        else:
            assert all(isinstance(m, Ackermann) for m in ms)
            np.testing.assert_array_equal([m.speed for m in ms], c.speed)


def test_ackermann_report_through_the_stream(tmp_path):
    """fuse_as: ackermann writes a configuration that reads AckermannDriveStamped."""
    text = find_scenario("01_basic_motion").read_text()
    path = tmp_path / "scenario.yaml"
    path.write_text(text.replace("chassis:\n", "chassis:\n  fuse_as: ackermann\n"))
    res = simulate(path, tmp_path / "ack", seed=1, duration=8)
    config = load_config(res.config)
    assert [s.kind for s in config.sensors] == ["ackermann"]
    ms = list(open_stream(res.log, config))
    assert all(isinstance(m, Ackermann) for m in ms) and len(ms) == len(res.chassis.t)
    np.testing.assert_array_equal([m.speed for m in ms], res.chassis.speed)
    np.testing.assert_array_equal([m.steering_angle for m in ms], res.chassis.steering)
    assert ms[0].speed_variance == pytest.approx(0.05**2)


def test_seeded_determinism(tmp_path):
    def raw(path: Path) -> list[tuple[str, int, bytes]]:
        with AnyReader([path], default_typestore=typestore(2)) as reader:
            return [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]

    a = simulate("03_imu_dropout", tmp_path / "a", seed=5, duration=6)
    b = simulate("03_imu_dropout", tmp_path / "b", seed=5, duration=6)
    c = simulate("03_imu_dropout", tmp_path / "c", seed=6, duration=6)
    ra, rb, rc = raw(a.log), raw(b.log), raw(c.log)
    assert len(ra) > 1000 and ra == rb
    assert ra != rc
    truth = [m for m in zip(ra, rc, strict=True) if m[0][0] == "/ground_truth"]
    assert all(x == y for x, y in truth)  # the vehicle is the script's, whatever the seed
    # The configurations differ only in the log's name in their first line.
    assert a.config.read_text().split("\n")[1:] == b.config.read_text().split("\n")[1:]


@pytest.mark.parametrize("fmt, suffix", [("ros1", ".bag"), ("sqlite3", "")])
def test_other_formats_hold_the_same_messages(logs, tmp_path, fmt, suffix):
    mcap = logs["05_dual_imu_reverse_dropout"]
    res = simulate("05_dual_imu_reverse_dropout", tmp_path / "run", seed=11,
                   duration=mcap.duration, fmt=fmt)
    assert res.log.name == "run" + suffix and res.config.name == "run.yaml"
    assert (res.log.is_dir()) == (fmt == "sqlite3")
    a, b = read_log(mcap.log), read_log(res.log)
    assert {t: len(v) for t, v in a.items()} == {t: len(v) for t, v in b.items()}
    for topic in a:
        for (ta, ma, _), (tb, mb, _) in zip(a[topic][::50], b[topic][::50], strict=True):
            assert ta == tb
            if hasattr(ma, "header"):
                assert stamp(ma) == stamp(mb)
            if topic.startswith("/imu"):
                assert ma.linear_acceleration.x == mb.linear_acceleration.x
    if fmt == "ros1":
        ((_, _, conn),) = b["/tf_static"]
        assert conn.ext.latching == 1
    ms = list(open_stream(res.log, load_config(res.config)))
    assert len(ms) == sum(n for t, n in res.counts.items()
                          if t not in ("/tf_static", "/ground_truth", "/chassis/ackermann"))


def test_existing_output_is_not_overwritten(logs, tmp_path):
    res = simulate("01_basic_motion", tmp_path / "x", duration=2)
    with pytest.raises(LogError, match="exists already"):
        simulate("01_basic_motion", tmp_path / "x", duration=2)
    again = simulate("01_basic_motion", tmp_path / "x", duration=3, overwrite=True)
    assert again.log == res.log and again.duration == pytest.approx(3.0)


def test_unknown_keys_name_file_and_key(tmp_path):
    good = find_scenario("03_imu_dropout").read_text()
    bad = tmp_path / "typo.yaml"
    bad.write_text(good.replace("chassis:", "chasis:"))
    with pytest.raises(ConfigError) as err:
        load_scenario(bad)
    assert err.value.path == str(bad) and err.value.key == "chasis"
    bad.write_text(good.replace("drive: {speed: 8, distance: 100}",
                                "drive: {speed: 8, distance: 100, sped: 3}"))
    with pytest.raises(ConfigError) as err:
        load_scenario(bad)
    assert err.value.key == "script.0.drive.sped"
    bad.write_text(good.replace("drive: {speed: 8, distance: 100}",
                                "drive: {sped: 8, distance: 100}"))
    with pytest.raises(ConfigError, match="Extra inputs") as err:  # the typo, not 'speed'
        load_scenario(bad)
    assert err.value.key == "script.0.drive.sped"
    bad.write_text(good.replace("- drive: {speed: 8, distance: 100}", "- jump: {height: 3}"))
    with pytest.raises(ConfigError, match="unknown manoeuvre 'jump'"):
        load_scenario(bad)
    bad.write_text(good.replace("rate: 5\n", "rate: 3\n"))
    with pytest.raises(ConfigError, match="must divide"):
        load_scenario(bad)
    with pytest.raises(ConfigError, match="unknown scenario"):
        load_scenario("no_such_scenario")
