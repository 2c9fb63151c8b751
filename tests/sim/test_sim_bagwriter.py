"""graphloc.bagwriter: messages built from plain values read back unchanged by rosbags."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from graphloc.bagwriter import ACKERMANN, IMU, NAVSATFIX, ODOMETRY, BagWriter
from graphloc.config import StaticTransform
from graphloc.errors import LogError
from graphloc.sources.msgtypes import typestore
from graphloc.trajectory import State, Trajectory

T0 = 1_700_000_123.25


def read(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=typestore(2)) as r:
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, r.deserialize(raw, c.msgtype), c))
    return out


def write_sample(path: Path, fmt: str) -> State:
    cov6 = np.diag([0.1, 0.2, 0.3, 0.01, 0.02, 0.03])
    state = State(t=T0 + 0.5, position=np.array([1.0, -2.0, 0.5]),
                  orientation=np.array([0.0, 0.0, 0.6, 0.8]),
                  linear_velocity=np.array([3.0, 0.1, 0.0]),
                  angular_velocity=np.array([0.0, 0.0, -0.2]), pose_covariance=cov6,
                  twist_covariance=2 * cov6)
    with BagWriter(path, fmt) as w:  # type: ignore[arg-type]
        w.write_tf_static([StaticTransform(parent="base_link", child="imu_link",
                                           translation=(0.1, 0.2, 0.3), rpy=(0, 0, 1.0))], T0)
        w.write("/imu", IMU, w.msg.imu(T0, "imu_link", (0.1, 0.2, 0.3), (0.0, 0.0, 9.8),
                                       np.eye(3) * 1e-4, np.eye(3) * 4e-2), T0)
        w.write("/fix", NAVSATFIX, w.msg.navsatfix(T0 + 0.1, "gps", 48.1, 11.5, 500.25,
                                                   np.diag([1.0, 2.0, 3.0]), status=2), T0 + 0.1)
        w.write("/odometry/filtered", ODOMETRY, w.msg.odometry_from_state(state), state.t)
        w.write("/ack", ACKERMANN, w.msg.ackermann(T0 + 1, "base_link", -1.5, 0.25), T0 + 1)
    return state


@pytest.mark.parametrize("fmt, name", [("mcap", "out.mcap"), ("ros1", "out.bag"),
                                       ("sqlite3", "out_bag"), ("mcap", "out_dir")])
def test_messages_round_trip(tmp_path, fmt, name):
    path = tmp_path / name
    state = write_sample(path, fmt)
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # no temporary left
    assert path.is_file() == (fmt == "ros1" or name.endswith(".mcap"))
    got = read(path)
    ((t, imu, _),) = got["/imu"]
    assert t == 1_700_000_123_250_000_000
    assert (imu.header.stamp.sec, imu.header.stamp.nanosec) == (1_700_000_123, 250_000_000)
    assert imu.header.frame_id == "imu_link"
    assert imu.orientation_covariance[0] == -1.0  # REP-145: no orientation
    assert list(imu.angular_velocity_covariance) == list((np.eye(3) * 1e-4).ravel())
    ((_, fix, _),) = got["/fix"]
    assert (fix.latitude, fix.longitude, fix.altitude) == (48.1, 11.5, 500.25)
    assert fix.status.status == 2 and fix.position_covariance_type == 3
    ((_, odom, _),) = got["/odometry/filtered"]
    assert odom.header.frame_id == "odom" and odom.child_frame_id == "base_link"
    p, q = odom.pose.pose.position, odom.pose.pose.orientation
    assert [p.x, p.y, p.z, q.x, q.y, q.z, q.w] == [*state.position, *state.orientation]
    np.testing.assert_array_equal(odom.pose.covariance.reshape(6, 6), state.pose_covariance)
    np.testing.assert_array_equal(odom.twist.covariance.reshape(6, 6), state.twist_covariance)
    assert odom.twist.twist.angular.z == -0.2
    ((_, ack, _),) = got["/ack"]
    assert ack.drive.speed == -1.5 and ack.drive.steering_angle == 0.25
    ((_, tf, conn),) = got["/tf_static"]
    (ts,) = tf.transforms
    assert ts.child_frame_id == "imu_link" and ts.transform.translation.y == 0.2
    assert ts.transform.rotation.z == pytest.approx(np.sin(0.5))
    if fmt == "ros1":
        assert conn.ext.latching == 1
    else:
        assert conn.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"


def test_refuses_to_overwrite_and_cleans_up_after_errors(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"")
    with pytest.raises(LogError, match="exists already"):
        BagWriter(path)
    path.unlink()
    with pytest.raises(RuntimeError), BagWriter(path) as w:
        w.write("/ack", ACKERMANN, w.msg.ackermann(T0, "base_link", 1.0, 0.0), T0)
        raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="unknown log format"):
        BagWriter(tmp_path / "y", "zip")  # type: ignore[arg-type]


@pytest.mark.parametrize("fmt", ["mcap", "ros1"])
def test_bulk_serialization_is_rosbags_serialization(tmp_path, fmt):
    """serialize_many against rosbags' serializer message by message, on random values."""
    rng = np.random.default_rng(0)
    n = 300
    t = T0 + np.cumsum(rng.uniform(0.001, 0.3, n))
    p, v, w_ = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    q = rng.normal(size=(n, 4))
    cov = rng.normal(size=(n, 6, 6))
    speed, steer = rng.normal(size=n).astype(np.float32), rng.normal(size=n).astype(np.float32)
    with BagWriter(tmp_path / ("x.bag" if fmt == "ros1" else "x.mcap"), fmt) as bw:
        m = bw.msg

        def odom(t, p, q, v, w_, cov):
            return m.odometry(t, "odom", "base_link", p, q, v, w_, np.eye(6), cov)

        def imu(t, g, a, q):
            return m.imu(t, "imu_link", g, a, np.eye(3), np.eye(3) * 2, q, np.eye(3) * 3)

        def ack(t, v, d):
            return m.ackermann(t, "base_link", float(v), float(d))

        cases = [
            (ODOMETRY, odom, {"p": p, "q": q, "v": v, "w_": w_, "cov": cov}),
            (IMU, imu, {"g": p, "a": v, "q": q}),
            (ACKERMANN, ack, {"v": speed, "d": steer}),
            (NAVSATFIX, lambda t, lat: m.navsatfix(t, "gps", float(lat), 11.0, 500.0,
                                                   np.eye(3)), {"lat": p[:, 0] + 48}),
        ]
        for msgtype, build, cols in cases:
            rows = bw.serialize_many(msgtype, build, t, **cols)
            for i in range(n):
                row = {k: c[i] for k, c in cols.items()}
                one = bw.serialize(msgtype, build(float(t[i]), **row))
                assert rows[i].tobytes() == bytes(one), (msgtype, i)


def test_write_trajectory(tmp_path):
    rng = np.random.default_rng(3)
    n = 50
    q = rng.normal(size=(n, 4))
    traj = Trajectory(T0 + np.arange(n) * 0.1, rng.normal(size=(n, 3)),
                      q / np.linalg.norm(q, axis=1)[:, None], rng.normal(size=(n, 3)),
                      rng.normal(size=(n, 3)), np.abs(rng.normal(size=(n, 6, 6))))
    with BagWriter(tmp_path / "t.mcap") as w:
        w.write_trajectory("/odometry/filtered", traj, "map")
    got = read(tmp_path / "t.mcap")["/odometry/filtered"]
    assert len(got) == n
    for i in (0, 17, n - 1):
        _, msg, _ = got[i]
        assert stamp_of(msg) == pytest.approx(traj.t[i], abs=1e-6)
        assert msg.header.frame_id == "map"
        p = msg.pose.pose.position
        assert [p.x, p.y, p.z] == list(traj.position[i])
        np.testing.assert_array_equal(msg.pose.covariance.reshape(6, 6),
                                      traj.pose_covariance[i])
        assert msg.twist.twist.angular.z == traj.angular_velocity[i, 2]


def stamp_of(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
