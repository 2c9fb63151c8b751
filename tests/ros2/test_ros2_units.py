"""The ROS 2 node's parts, each against something it does not share code with: rosbags'
CDR serializer and the test's hand-written types (tests/ros2/ros2_msgs.py) for the DDS
types, rcl's naming rules for names and parameter files, Cyclone DDS's own matching for the
QoS profiles (in-process, on the loopback interface), and the CLI's one-line errors."""

from __future__ import annotations

import importlib
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def test_msgs():
    sys.path.insert(0, str(HERE))
    return importlib.import_module("ros2_msgs")


def _rosbags_odometry():
    from graphloc.sources.msgtypes import typestore

    T = typestore(2).types  # noqa: N806
    return T["nav_msgs/msg/Odometry"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=1432235893, nanosec=280979200),
            frame_id="odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=-39.87, y=-77.03, z=-2.55),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.99, w=0.13)),
            covariance=np.arange(36, dtype=float)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=T["geometry_msgs/msg/Vector3"](x=0.5, y=0.0, z=0.0),
                angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.1)),
            covariance=np.eye(6).reshape(36)))


def test_dds_types_write_the_bytes_rosbags_writes():
    """The same CDR as a ROS 2 bag holds: ROS 2's layout, XCDR1 little-endian."""
    from graphloc.ros.dds_types import dds_type, deserialize
    from graphloc.sources.msgtypes import typestore

    raw = bytes(typestore(2).serialize_cdr(_rosbags_odometry(), "nav_msgs/msg/Odometry"))
    ours = dds_type("nav_msgs/msg/Odometry").deserialize(raw)
    assert ours.serialize(use_version_2=False) == raw
    back = deserialize(ours.serialize(use_version_2=False), "nav_msgs/msg/Odometry")
    assert back.pose.pose.position.y == -77.03 and back.child_frame_id == "base_link"


def test_dds_types_agree_with_hand_written_ros2_types(test_msgs):
    """What convert.py builds in graphloc's types decodes in the test's own types."""
    from graphloc.ros.convert import odometry_msg
    from graphloc.ros.dds_types import dds_type
    from graphloc.trajectory import State

    state = State(t=12.25, position=np.array([1.0, 2.0, 3.0]),
                  orientation=np.array([0.0, 0.0, 0.6, 0.8]),
                  linear_velocity=np.array([0.5, 0.0, 0.0]),
                  angular_velocity=np.array([0.0, 0.0, 0.1]),
                  pose_covariance=np.eye(6) * 0.1, twist_covariance=np.eye(6) * 0.2)
    msg = odometry_msg(dds_type("nav_msgs/msg/Odometry"),
                       dds_type("builtin_interfaces/msg/Time"), state, "odom", "base_link")
    theirs = test_msgs.Odometry.deserialize(msg.serialize(use_version_2=False))
    assert (theirs.header.stamp.sec, theirs.header.stamp.nanosec) == (12, 250_000_000)
    assert (theirs.header.frame_id, theirs.child_frame_id) == ("odom", "base_link")
    assert theirs.pose.pose.orientation.z == 0.6 and theirs.twist.covariance[7] == 0.2


def test_names_follow_rmw_cyclonedds():
    from graphloc.ros.dds_types import dds_topic_name, dds_type, dds_type_name, ros_type_name

    assert dds_type_name("nav_msgs/msg/Odometry") == "nav_msgs::msg::dds_::Odometry_"
    assert ros_type_name("sensor_msgs::msg::dds_::Imu_") == "sensor_msgs/msg/Imu"
    assert ros_type_name("MyIdlType") == "MyIdlType"
    assert dds_topic_name("/odometry/filtered") == "rt/odometry/filtered"
    assert dds_type("tf2_msgs/msg/TFMessage").__idl_typename__ == \
        "tf2_msgs::msg::dds_::TFMessage_"


def test_ros_args_resolve_and_remap_as_rcl():
    from graphloc.ros.ros2_args import parse_ros_args

    a = parse_ros_args(["--ros-args", "-r", "__ns:=/robot", "-r", "__node:=ekf_se", "-r",
                        "odometry/filtered:=odom_fused", "-p", "use_sim_time:=true"], "x")
    assert a.fq_name == "/robot/ekf_se" and a.params == {"use_sim_time": True}
    assert a.resolve("odometry/filtered") == "/robot/odom_fused"
    assert a.resolve("/tf") == "/tf" and a.resolve("~/status") == "/robot/ekf_se/status"
    with pytest.raises(Exception, match="unknown ROS 2 argument"):
        parse_ros_args(["--bogus"])


def test_node_arguments_that_mean_nothing_name_their_key():
    # Each had been the "a bug" line (YAML, int()) or silently taken ('maybe' as true,
    # domain -1).
    from graphloc.config.robot_localization import ros_bool
    from graphloc.errors import ConfigError
    from graphloc.ros import dds
    from graphloc.ros.ros2_args import parse_ros_args

    with pytest.raises(ConfigError) as exc:
        parse_ros_args(["--ros-args", "-p", "frequency:=[1,2"])
    assert exc.value.key == "frequency" and "-p frequency:=[1,2" in exc.value.message
    for text in ("maybe", "'false'", 1):
        with pytest.raises(ConfigError, match="must be true or false"):
            ros_bool(text, Path("--ros-args"), "use_sim_time")
    assert ros_bool(True, Path("--ros-args"), "use_sim_time") is True
    for text in ("abc", "1e3", "-1", "233"):
        with pytest.raises(ConfigError) as exc:
            dds.domain_id({"ROS_DOMAIN_ID": text})
        assert exc.value.key == "ROS_DOMAIN_ID"
    assert dds.domain_id({"ROS_DOMAIN_ID": "232"}) == 232 and dds.domain_id({}) == 0


def test_params_file_blocks_wildcard_then_node_then_p(tmp_path, husky_rl_yaml):
    from graphloc.errors import ConfigError
    from graphloc.ros.ros2_args import node_parameters, parse_ros_args

    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters: {use_sim_time: true, frequency: 10.0}\n"
                 "ekf_se:\n  ros__parameters: {frequency: 30.0}\n")
    a = parse_ros_args(["--params-file", str(f), "-p", "use_sim_time:=false"], "ekf_se")
    assert node_parameters(a) == {"use_sim_time": False, "frequency": 30.0}
    with pytest.raises(ConfigError, match="test_ekf_localization_node_bag1_ekf"):
        node_parameters(parse_ros_args(["--params-file", str(husky_rl_yaml)], "other"))


@pytest.fixture()
def loopback_participant(monkeypatch):
    """The node's own participant on its loopback-only configuration (no CYCLONEDDS_URI)."""
    from graphloc.ros import dds

    monkeypatch.delenv("CYCLONEDDS_URI", raising=False)
    dp, how = dds.participant(200 + os.getpid() % 30, localhost=True)
    assert how.startswith("loopback only")
    return dp


def _wait(cond, timeout: float = 10.0) -> bool:  # noqa: ANN001
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.05)
    return cond()


def test_qos_sensor_readers_hear_reliable_and_best_effort_tf_static_refuses_best_effort(
        loopback_participant, test_msgs):
    """Cyclone's own matching: a sensor-data reader takes both kinds of driver; tf2's
    static listener QoS reports a best-effort /tf_static publisher as incompatible."""
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from graphloc.ros import dds

    rmw = importlib.import_module("rmw")  # the test's own rmw QoS (tests/ros2/rmw.py)
    ours = dds.Endpoints(loopback_participant)
    got, refused = [], []
    ours.reader("/imu/data", "sensor_msgs/msg/Imu", dds.SENSOR_DATA, got.append,
                refused.append)
    ours.reader("/tf_static", "tf2_msgs/msg/TFMessage", dds.TF_STATIC, got.append,
                refused.append)
    stop = threading.Event()
    reading = threading.Thread(target=ours.spin, args=(stop,))
    reading.start()
    try:
        theirs = DomainParticipant(loopback_participant.domain_id)  # same domain, config
        imu = Topic(theirs, "rt/imu/data", test_msgs.Imu)
        for q in (rmw.qos(reliable=True), rmw.qos(reliable=False)):
            w = DataWriter(theirs, imu, qos=q)
            assert _wait(lambda w=w: len(w.get_matched_subscriptions()) == 1)
            w.write(test_msgs.Imu())
        assert _wait(lambda: len(got) == 2), got
        DataWriter(theirs, Topic(theirs, "rt/tf_static", test_msgs.TFMessage),
                   qos=rmw.qos(reliable=False, depth=1))
        assert _wait(lambda: refused == ["RELIABILITY"]), refused
    finally:
        stop.set()
        reading.join(5.0)


def test_cli_node_ros2_bad_params_file_is_one_line_exit_2(husky_rl_yaml):
    from typer.testing import CliRunner

    from graphloc.cli import app

    r = CliRunner().invoke(app, ["node", "--ros2", "--params-file", str(husky_rl_yaml),
                                 "--node-name", "not_in_the_file"])
    text = " ".join(r.output.split())  # rich wraps the one message at the terminal width
    assert r.exit_code == 2, r.output
    assert text.startswith("error: ") and text.count("error:") == 1, r.output
    assert "no parameters for node '/not_in_the_file'" in text
    assert "Traceback" not in r.output


def test_cli_node_no_wait_for_reaches_the_live_filter(monkeypatch):
    """``--no-wait-for`` goes through the CLI and the ROS 2 node to the LiveFilter, which
    checks its names against the configuration before any DDS is opened (should the option
    not get there, the node must fail here rather than spin: Ros2Node is replaced)."""
    from typer.testing import CliRunner

    from graphloc.cli import app
    from graphloc.ros import ros2

    def no_dds(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise RuntimeError("the LiveFilter accepted the option: DDS would be opened")

    monkeypatch.setattr(ros2, "Ros2Node", no_dds)

    config = Path(__file__).resolve().parents[2] / "config" / "husky.yaml"
    r = CliRunner().invoke(app, ["node", "--ros2", "-c", str(config), "-e", "isam2",
                                 "--no-wait-for", "imu9"])
    text = " ".join(r.output.split())
    assert r.exit_code == 2, r.output
    assert text.startswith("error: ") and "no sensor named imu9" in text, r.output
    assert "--no-wait-for" in text and "Traceback" not in r.output
