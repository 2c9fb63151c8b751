"""What the node publishes, built with rospy's own message classes and read back through
rosbags' independent ROS 1 deserializer; and the transform robot_localization broadcasts."""

from __future__ import annotations

import io

import numpy as np
import pytest

from graphloc.config import Frames
from graphloc.frames import Transform, quat_to_matrix, rpy_to_matrix, rpy_to_quat
from graphloc.ros.convert import odometry_msg, transform_msg, world_transform
from graphloc.sources.msgtypes import typestore
from graphloc.trajectory import State

STATE = State(
    t=1432235893.247659, position=np.array([-39.98, -76.97, -2.55]),
    orientation=rpy_to_quat(0.01, -0.02, 2.9), linear_velocity=np.array([0.8, 0.01, 0.0]),
    angular_velocity=np.array([0.0, 0.0, 0.2]),
    pose_covariance=np.diag(np.arange(1.0, 7.0)), twist_covariance=None)


def _reread(msg, msgtype: str):  # noqa: ANN001, ANN202
    buf = io.BytesIO()
    msg.serialize(buf)
    return typestore(1).deserialize_ros1(buf.getvalue(), msgtype)


@pytest.mark.ros
def test_odometry_message_carries_the_state(ros):
    import rospy
    from nav_msgs.msg import Odometry

    msg = _reread(odometry_msg(Odometry, rospy.Time, STATE, "odom", "base_link"),
                  "nav_msgs/msg/Odometry")
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
    t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    assert abs(t - STATE.t) < 1e-6 and msg.header.stamp.nanosec < 1_000_000_000
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    np.testing.assert_allclose([p.x, p.y, p.z], STATE.position)
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], STATE.orientation)
    np.testing.assert_allclose(msg.pose.covariance.reshape(6, 6), STATE.pose_covariance)
    assert not msg.twist.covariance.any()  # no twist covariance: zeros, as ROS marks unknown
    v = msg.twist.twist.linear
    np.testing.assert_allclose([v.x, v.y, v.z], STATE.linear_velocity)


@pytest.mark.ros
def test_transform_message_round_trips(ros):
    import rospy
    from geometry_msgs.msg import TransformStamped

    tf = Transform(rpy_to_matrix(0.3, -0.1, 1.2), np.array([1.0, 2.0, 3.0]))
    msg = _reread(transform_msg(TransformStamped, rospy.Time, 12.5, "odom", "base_link", tf),
                  "geometry_msgs/msg/TransformStamped")
    r, t = msg.transform.rotation, msg.transform.translation
    np.testing.assert_allclose(quat_to_matrix(np.array([r.x, r.y, r.z, r.w])), tf.rotation,
                               atol=1e-12)
    np.testing.assert_allclose([t.x, t.y, t.z], tf.translation)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 500_000_000)


def test_world_transform_is_odom_to_base_link_or_map_to_odom():
    parent, child, tf = world_transform(STATE, Frames(), lambda: None)
    assert (parent, child) == ("odom", "base_link")
    np.testing.assert_allclose(tf.translation, STATE.position)
    # world_frame: map. map -> odom composed with tf's odom -> base_link gives the state.
    odom_base = Transform(rpy_to_matrix(0.0, 0.0, 0.4), np.array([5.0, -1.0, 0.0]))
    frames = Frames(world_frame="map")
    parent, child, map_odom = world_transform(STATE, frames, lambda: odom_base)
    assert (parent, child) == ("map", "odom")
    map_base = map_odom @ odom_base
    np.testing.assert_allclose(map_base.translation, STATE.position, atol=1e-12)
    np.testing.assert_allclose(map_base.rotation, quat_to_matrix(STATE.orientation),
                               atol=1e-12)
    assert world_transform(STATE, frames, lambda: None) is None  # no odom -> base_link yet


@pytest.mark.ros
def test_node_without_a_master_is_one_line_and_exit_2(tmp_path):
    # rospy without a master warns it will keep trying, raises from its clock set-up and
    # keeps the process alive with its registration thread: a traceback, then a hang.
    import os
    import subprocess
    import sys

    config = tmp_path / "odom.yaml"
    config.write_text("sensors:\n  - {name: odom0, kind: odometry, topic: /odom}\n")
    env = dict(os.environ, ROS_MASTER_URI="http://127.0.0.1:11399")  # nothing listens here
    done = subprocess.run([sys.executable, "-m", "graphloc.cli", "node", "-c", str(config)],
                          capture_output=True, text=True, timeout=60, env=env)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr + done.stdout
    assert done.stderr.strip() == ("error: ROS_MASTER_URI: no ROS master at "
                                   "http://127.0.0.1:11399: start roscore (or the launch "
                                   "file), or point ROS_MASTER_URI at yours")



@pytest.mark.ros
def test_a_master_uri_rosgraph_cannot_parse_and_an_unknown_estimator_name_their_key(
        tmp_path, monkeypatch):
    # Both had been "a bug" (exit 1). In this process, not a node's: a subprocess costs a
    # core for seconds while the husky scenario needs both.
    from graphloc.errors import GraphlocError
    from graphloc.ros.node import _init_node, run_node

    monkeypatch.setenv("ROS_MASTER_URI", "notaurl")
    with pytest.raises(GraphlocError) as exc:
        _init_node("graphloc", ["graphloc"])
    assert exc.value.key == "ROS_MASTER_URI" and "http://HOST:PORT/" in exc.value.message
    config = tmp_path / "odom.yaml"
    config.write_text("sensors:\n  - {name: odom0, kind: odometry, topic: /odom}\n")
    with pytest.raises(GraphlocError) as exc:
        run_node(config, "foo")
    assert exc.value.key == "--estimator"
