"""Loading configurations: robot_localization's own husky file against the YAML read here
independently, graphloc files built on it, and the errors a user can make."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from graphloc.config import STATE_FIELDS, load_config
from graphloc.errors import ConfigError


@pytest.fixture(scope="module")
def rl_params(husky_rl_yaml):
    return yaml.safe_load(husky_rl_yaml.read_text())[
        "test_ekf_localization_node_bag1_ekf"]["ros__parameters"]


def test_robot_localization_file(husky_rl_yaml, rl_params):
    config = load_config(husky_rl_yaml)
    names = {s.name: s for s in config.sensors}
    assert set(names) == {"imu0", "odom0"}
    for name in ("imu0", "odom0"):
        s = names[name]
        assert s.topic == rl_params[name]
        assert list(s.fuse) == rl_params[f"{name}_config"]
        assert s.differential is rl_params[f"{name}_differential"]
        assert s.relative is rl_params[f"{name}_relative"]
    assert names["imu0"].kind == "imu" and names["odom0"].kind == "odometry"
    assert names["imu0"].remove_gravitational_acceleration is True
    assert names["odom0"].fused == ("vx", "vy", "vz")
    assert len(STATE_FIELDS) == 15
    # float(): YAML 1.1 reads "1e-9" (no dot) as a string; robot_localization reads a double.
    np.testing.assert_array_equal(config.ekf.Q, np.reshape(
        [float(v) for v in rl_params["process_noise_covariance"]], (15, 15)))
    np.testing.assert_array_equal(config.ekf.P0, np.reshape(
        [float(v) for v in rl_params["initial_estimate_covariance"]], (15, 15)))
    assert config.ekf.frequency == rl_params["frequency"]
    assert config.ekf.timeout == rl_params["sensor_timeout"]
    assert config.two_d_mode is rl_params["two_d_mode"]
    f = config.frames
    assert (f.map_frame, f.odom_frame, f.base_link_frame, f.world_frame) == (
        "map", "odom", "base_link", "odom")


def test_static_transforms_file(husky_rl_yaml, husky_expected_yaml):
    config = load_config(husky_rl_yaml, static_transforms=husky_expected_yaml)
    (st,) = config.static_transforms
    assert (st.parent, st.child) == ("base_link", "imu_link")
    assert st.translation == (0.0, -0.3, 0.52)
    assert st.rpy == pytest.approx((np.pi / 2, 0.0, -np.pi / 2))


def test_husky_yaml_adds_gps_to_rl_file(husky_config, rl_params):
    names = {s.name: s for s in husky_config.sensors}
    assert set(names) == {"imu0", "odom0", "gps"}
    assert names["gps"].kind == "gnss" and names["gps"].topic == "/fix"
    assert list(names["imu0"].fuse) == rl_params["imu0_config"]
    np.testing.assert_array_equal(husky_config.ekf.Q, np.reshape(
        [float(v) for v in rl_params["process_noise_covariance"]], (15, 15)))
    assert {st.child for st in husky_config.static_transforms} == {"imu_link", "gps"}
    assert husky_config.datum is None  # the first fix


def _write(tmp_path, text: str, name="c.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD = """
sensors:
  - name: imu
    kind: imu
    topic: /imu
"""


def test_graphloc_yaml_minimal(tmp_path):
    config = load_config(_write(tmp_path, GOOD))
    assert config.sensors[0].fused == ("roll", "pitch", "yaw", "vroll", "vpitch", "vyaw",
                                       "ax", "ay", "az")


@pytest.mark.parametrize("text,key", [
    (GOOD + "sensorz: []\n", "sensorz"),
    (GOOD + "    fram: imu_link\n", "sensors.0.fram"),
    (GOOD + "stream:\n  reorder_windw: 1.0\n", "stream.reorder_windw"),
])
def test_graphloc_key_typo(tmp_path, text, key):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert exc.value.key == key and exc.value.path == str(p)


@pytest.mark.parametrize("text,key", [
    (GOOD.replace("kind: imu", "kind: lidar"), "sensors.0.kind"),
    (GOOD + "ekf:\n  frequency: fast\n", "ekf.frequency"),
    (GOOD + "    fuse: [true, false]\n", "sensors.0.fuse"),
    (GOOD + "    covariance: [1.0, 2.0]\n", "sensors.0"),
])
def test_graphloc_wrong_type(tmp_path, text, key):
    with pytest.raises(ConfigError) as exc:
        load_config(_write(tmp_path, text))
    assert exc.value.key == key


# Values of the right type that mean nothing: each one had run (NaN states, a diverged
# filter, a crash in GTSAM, a run that never ends) where now the file and key are named.
MEANINGLESS = [
    (GOOD + "graph: {keyframe_period: 0}\n", "graph.keyframe_period"),
    (GOOD + "graph: {relinearize_skip: 0}\n", "graph.relinearize_skip"),  # SIGFPE in GTSAM
    (GOOD + "graph: {lag: -1}\n", "graph.lag"),
    (GOOD + "stream: {reorder_window: -1}\n", "stream.reorder_window"),
    (GOOD + "datum: {latitude: .nan, longitude: 8.0}\n", "datum.latitude"),
    (GOOD + "datum: {latitude: 200, longitude: 8.0}\n", "datum.latitude"),
    (GOOD + "static_transforms:\n  - {parent: base_link, child: imu_link, "
            "translation: [.nan, 0, 0]}\n", "static_transforms.0.translation.0"),
    (GOOD + "static_transforms:\n  - {parent: base_link, child: imu_link, "
            "quaternion: [0, 0, 0, 0]}\n", "static_transforms.0"),
    (GOOD + "    yaw_offset: .nan\n", "sensors.0.yaw_offset"),
    (GOOD + "    robust_kernel_width: 0\n", "sensors.0.robust_kernel_width"),
    (GOOD + "frames: {world_frame: ''}\n", "frames.world_frame"),
    # Below robot_localization's floor: it had been floored and blamed on the driver.
    (GOOD + "    covariance: [1e-300, 1, 1, 1, 1, 1, 1, 1, 1]\n", "sensors.0"),
    (GOOD + "    pose_rejection_threshold: .nan\n", "sensors.0.pose_rejection_threshold"),
    (GOOD + "ekf: {frequency: .inf}\n", "ekf.frequency"),
    (GOOD + "ekf: {process_noise_covariance: [-0.05, 0.05, 0.06, 0.03, 0.03, 0.06, 0.025, "
            "0.025, 0.04, 0.01, 0.01, 0.02, 0.01, 0.01, 0.015]}\n",
     "ekf.process_noise_covariance"),
]


@pytest.mark.parametrize("text,key", MEANINGLESS, ids=[k for _, k in MEANINGLESS])
def test_graphloc_value_that_means_nothing(tmp_path, text, key):
    with pytest.raises(ConfigError) as exc:
        load_config(_write(tmp_path, text))
    assert exc.value.key == key


def test_graphloc_values_at_their_limits_are_taken(tmp_path):
    # No gate is an infinite threshold (robot_localization's default); one field's name
    # alone is a mask of that field.
    config = load_config(_write(tmp_path, GOOD + "    pose_rejection_threshold: .inf\n"
                                "    fuse: yaw\ngraph: {gnss_gate_reacquire: .inf}\n"))
    assert config.sensors[0].pose_rejection_threshold == float("inf")
    assert config.sensors[0].fused == ("yaw",)
    assert config.graph.gnss_gate_reacquire == float("inf")


def _rl_text(husky_rl_yaml, old: str, new: str) -> str:
    text = husky_rl_yaml.read_text()
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize("old,new,key", [
    ("odom0_config:", "odom0_confg:", "odom0_confg"),
    ("frequency: 30.0", "frequncy: 30.0", "frequncy"),
])
def test_robot_localization_key_typo(tmp_path, husky_rl_yaml, old, new, key):
    p = _write(tmp_path, _rl_text(husky_rl_yaml, old, new), "ekf.yaml")
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert exc.value.key.endswith(key) and str(p) in str(exc.value)
    assert "did you mean" in exc.value.message


NODE = "test_ekf_localization_node_bag1_ekf.ros__parameters."  # the husky file's block


def test_robot_localization_wrong_type(tmp_path, husky_rl_yaml):
    # Named by the user's own key, not graphloc's (ekf.frequency).
    p = _write(tmp_path, _rl_text(husky_rl_yaml, "frequency: 30.0", "frequency: fast"))
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert exc.value.key == NODE + "frequency"
    assert exc.value.path == str(p)


def test_a_robot_localization_topic_that_is_no_name_names_its_key(tmp_path, husky_rl_yaml):
    # It had been looked for in the bag as topic 'None', and the bag was blamed.
    p = _write(tmp_path, _rl_text(husky_rl_yaml, "odom0: /husky_velocity_controller/odom",
                                  "odom0: null"))
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert (exc.value.path, exc.value.key) == (str(p), NODE + "odom0")


@pytest.mark.parametrize("line", ["odom0_rejection_threshold: fast",
                                  "odom0_pose_rejection_threshold: [3, 4]",
                                  "gravitational_acceleration: heavy"])
def test_a_robot_localization_value_that_is_no_number_names_its_key(tmp_path, husky_rl_yaml, line):
    # Read before graphloc's validation (a threshold sets two of graphloc's values): this was
    # a ValueError traceback from the CLI.
    p = _write(tmp_path, _rl_text(husky_rl_yaml, "odom0_config:", line + "\n        odom0_config:"))
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert (exc.value.path, exc.value.key) == (str(p), NODE + line.split(":")[0])
    assert exc.value.message.startswith("must be a number, not ")


def test_a_robot_localization_value_is_named_in_its_file_by_its_key(tmp_path, husky_rl_yaml):
    # odom0's mask one field short, in the robot_localization file a graphloc YAML starts
    # from: the error names that file and odom0_config (graphloc's name: sensors.1.fuse).
    rl = tmp_path / "rl" / "ekf.yaml"
    rl.parent.mkdir()
    rl.write_text(_rl_text(husky_rl_yaml, "odom0_config: [false,  false,  false,",
                           "odom0_config: [false,  false,"))
    p = _write(tmp_path, "robot_localization: rl/ekf.yaml\n"
               "sensors:\n  - {name: gps, kind: gnss, topic: /fix, fuse: [x, qq]}\n")
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert (exc.value.path, exc.value.key) == (str(rl.resolve()), NODE + "odom0_config")
    assert "needs 15 booleans" in exc.value.message
    # The graphloc file's own values are its own: its receiver's mask, and an ekf value it
    # sets over the robot_localization file's.
    rl.write_text(_rl_text(husky_rl_yaml, "frequency: 30.0", "frequency: fast"))
    with pytest.raises(ConfigError) as exc:
        load_config(_write(tmp_path, "robot_localization: rl/ekf.yaml\nekf: {frequency: 20}\n"
                           "sensors:\n  - {name: gps, kind: gnss, topic: /fix, fuse: [x, qq]}\n"))
    assert (exc.value.path, exc.value.key) == (str(tmp_path / "c.yaml"), "sensors.2.fuse")


def test_graphloc_file_on_top_of_robot_localization(tmp_path, husky_rl_yaml):
    p = _write(tmp_path, f"robot_localization: {husky_rl_yaml}\nekf:\n  frequency: 50.0\n"
               "sensors:\n  - {name: gps, kind: gnss, topic: /fix}\n")
    config = load_config(p)
    assert config.ekf.frequency == 50.0
    assert [s.name for s in config.sensors] == ["imu0", "odom0", "gps"]
    assert config.ekf.timeout == 0.1  # the rest of the robot_localization file stays


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_config(tmp_path / "none.yaml")
    assert "none.yaml" in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        load_config(_write(tmp_path, "sensors: [\n"))
    assert "YAML" in exc.value.message


def test_robot_localization_initial_state(tmp_path, husky_rl_yaml):
    state = [1.5, -2.0, 0.25] + [0.0] * 12
    text = _rl_text(husky_rl_yaml, "        frequency: 30.0",
                    f"        initial_state: {state}\n        frequency: 30.0")
    config = load_config(_write(tmp_path, text, "ekf.yaml"))
    assert config.ekf.initial_state == tuple(state)


def test_robot_localization_predict_to_current_time(tmp_path, husky_rl_yaml):
    """ekf_node's predict_to_current_time reaches the nodes (graphloc.ros.live); off by
    default, as in robot_localization."""
    assert not load_config(husky_rl_yaml).ekf.predict_to_current_time
    text = _rl_text(husky_rl_yaml, "        frequency: 30.0",
                    "        predict_to_current_time: true\n        frequency: 30.0")
    assert load_config(_write(tmp_path, text, "ekf.yaml")).ekf.predict_to_current_time
