"""Read a robot_localization parameter file (ROS 2 ``ros__parameters`` or plain ROS 1 YAML).

Only what ekf_node reads is mapped; parameters it has that graphloc does not use (queue
sizes, debug output, tf publishing) are accepted and ignored, and anything else is an error
naming the key, so a typo is not silently lost.
"""

from __future__ import annotations

import difflib
import math
import re
from pathlib import Path
from typing import Any

from graphloc.errors import ConfigError

# The entry of read_robot_localization's dictionary that says where each value came from:
# (file, {graphloc key: its robot_localization key}); loader.load_config takes it out.
ORIGIN = "_robot_localization_keys"

_SENSOR_KINDS = {"odom": "odometry", "imu": "imu", "pose": "pose", "twist": "twist"}
_SENSOR_KEY = re.compile(r"^(odom|imu|pose|twist)(\d+)(?:_(.+))?$")

# Per-sensor suffixes robot_localization reads.
_SENSOR_SUFFIXES = {
    "config": "fuse",
    "differential": "differential",
    "relative": "relative",
    "rejection_threshold": "rejection_threshold",  # the old single one: pose and twist alike
    "pose_rejection_threshold": "pose_rejection_threshold",
    "twist_rejection_threshold": "twist_rejection_threshold",
    "angular_velocity_rejection_threshold": "angular_velocity_rejection_threshold",
    "linear_acceleration_rejection_threshold": "linear_acceleration_rejection_threshold",
    "remove_gravitational_acceleration": "remove_gravitational_acceleration",
}
_IGNORED_SENSOR_SUFFIXES = {"queue_size", "nodelay", "pose_use_child_frame"}

_FILTER_KEYS = {
    "frequency": ("ekf", "frequency"),
    "sensor_timeout": ("ekf", "sensor_timeout"),
    "process_noise_covariance": ("ekf", "process_noise_covariance"),
    "initial_estimate_covariance": ("ekf", "initial_estimate_covariance"),
    "initial_state": ("ekf", "initial_state"),
    "dynamic_process_noise_covariance": ("ekf", "dynamic_process_noise_covariance"),
    "predict_to_current_time": ("ekf", "predict_to_current_time"),
    # ukf_node's (the ekf ignores them)
    "alpha": ("ekf", "alpha"),
    "kappa": ("ekf", "kappa"),
    "beta": ("ekf", "beta"),
    "two_d_mode": ("two_d_mode",),
    "map_frame": ("frames", "map_frame"),
    "odom_frame": ("frames", "odom_frame"),
    "base_link_frame": ("frames", "base_link_frame"),
    "world_frame": ("frames", "world_frame"),
    "gravitational_acceleration": ("gravity",),
}
# Parameters of ekf_node that do not change the estimate graphloc computes.
_IGNORED_KEYS = {
    "use_sim_time", "clear_params", "filter_type", "transform_time_offset", "transform_timeout",
    "print_diagnostics", "debug", "debug_out_file", "publish_tf", "publish_acceleration",
    "permit_corrected_publication", "reset_on_time_jump",
    "smooth_lagged_data", "history_length", "disabled_at_startup", "base_link_frame_output",
    "use_control", "stamped_control", "control_timeout", "control_config",
    "acceleration_limits", "acceleration_gains", "deceleration_limits", "deceleration_gains",
    "tf_prefix",
}


def is_robot_localization(data: dict[str, Any]) -> bool:
    """Does this YAML look like a robot_localization parameter file?"""
    return _find_params(data) is not None


def _looks_like_params(d: object) -> bool:
    return isinstance(d, dict) and any(
        isinstance(k, str) and (_SENSOR_KEY.match(k) or k in _FILTER_KEYS) for k in d
    )


def _find_params(data: dict[str, Any]) -> list[tuple[str, dict[str, Any]]] | None:
    """The (node name, parameters) blocks of a ROS 2 or ROS 1 parameter file."""
    if _looks_like_params(data):
        return [("", data)]
    found = []
    for name, block in data.items():
        if isinstance(block, dict) and isinstance(block.get("ros__parameters"), dict):
            block = block["ros__parameters"]
        if _looks_like_params(block):
            found.append((str(name), block))
    return found or None


def _suggest(key: str, known: list[str]) -> str:
    close = difflib.get_close_matches(key, known, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def read_robot_localization(
    data: dict[str, Any], path: Path, node: str | None = None
) -> dict[str, Any]:
    """Turn robot_localization parameters into a graphloc configuration dictionary."""
    blocks = _find_params(data)
    if not blocks:
        raise ConfigError("no robot_localization parameters found", path)
    if node is not None:
        blocks = [b for b in blocks if b[0] == node]
        if not blocks:
            raise ConfigError(f"no parameters for node '{node}'", path, node)
    elif len(blocks) > 1:
        # The husky file also holds the test's own pose parameters; pick the filter's block.
        filters = [b for b in blocks if any(_SENSOR_KEY.match(k) for k in b[1])]
        if len(filters) != 1:
            names = ", ".join(b[0] for b in blocks)
            raise ConfigError(f"several nodes ({names}); choose one with --node", path)
        blocks = filters
    node_name, params = blocks[0]
    prefix = f"{node_name}.ros__parameters." if node_name else ""

    # The smoother weighs odometry as this user's filter does: its process noise is how far
    # they said the vehicle strays from its odometry (GraphConfig.odometry_random_walk).
    out: dict[str, Any] = {"sensors": [], "ekf": {}, "frames": {},
                           "graph": {"odometry_random_walk": "process_noise"}}
    sensors: dict[str, dict[str, Any]] = {}
    gravity = None
    known = list(_FILTER_KEYS) + list(_IGNORED_KEYS)
    for key, value in params.items():
        m = _SENSOR_KEY.match(str(key))
        if m:
            kind, index, suffix = m.group(1), m.group(2), m.group(3)
            name = f"{kind}{index}"
            sensor = sensors.setdefault(name, {"name": name, "kind": _SENSOR_KINDS[kind]})
            if suffix is None:
                if not isinstance(value, str) or not value:
                    raise ConfigError(f"must be a topic name, not {value!r}", path, prefix + key)
                sensor["topic"] = value
            elif suffix in _IGNORED_SENSOR_SUFFIXES:
                continue
            elif suffix not in _SENSOR_SUFFIXES:
                hint = _suggest(suffix, list(_SENSOR_SUFFIXES) + list(_IGNORED_SENSOR_SUFFIXES))
                raise ConfigError(f"unknown sensor parameter{hint}", path, prefix + key)
            elif suffix == "rejection_threshold":
                value = _number(value, path, prefix + key)
                sensor.setdefault("pose_rejection_threshold", value)
                sensor.setdefault("twist_rejection_threshold", value)
            elif suffix.endswith("rejection_threshold"):
                sensor[_SENSOR_SUFFIXES[suffix]] = _number(value, path, prefix + key)
            else:
                sensor[_SENSOR_SUFFIXES[suffix]] = value
            continue
        if key in _IGNORED_KEYS:
            continue
        if key not in _FILTER_KEYS:
            raise ConfigError(f"unknown robot_localization parameter{_suggest(key, known)}",
                              path, prefix + key)
        target = _FILTER_KEYS[key]
        if target == ("gravity",):
            gravity = _number(value, path, prefix + key)
        elif len(target) == 1:
            out[target[0]] = value
        else:
            out[target[0]][target[1]] = value

    # Where each value came from, so that a value graphloc's validation refuses is named by
    # the user's own key (imu0_config, not sensors.1.fuse): loader.load_config reads it.
    origin = {".".join(t): prefix + k for k, t in _FILTER_KEYS.items() if k in params}
    fields = {v: k for k, v in _SENSOR_SUFFIXES.items() if k != "rejection_threshold"}
    for name, sensor in sorted(sensors.items()):
        if "topic" not in sensor:
            raise ConfigError("sensor parameters without a topic", path, prefix + name)
        for k, v in list(sensor.items()):
            if k.endswith("rejection_threshold") and not math.isfinite(v):
                sensor[k] = math.inf
        i = len(out["sensors"])
        if gravity is not None and sensor["kind"] == "imu":
            sensor["gravity"] = gravity
            origin[f"sensors.{i}.gravity"] = prefix + "gravitational_acceleration"
        origin[f"sensors.{i}.topic"] = prefix + name
        origin.update({f"sensors.{i}.{f}": f"{prefix}{name}_{suffix}"
                       for f, suffix in fields.items() if f in sensor})
        out["sensors"].append(sensor)
    if not out["sensors"]:
        raise ConfigError("no sensors (odomN, imuN, poseN, twistN) configured", path)
    out[ORIGIN] = (path, origin)
    return out


def ros_bool(value: Any, path: Path, key: str) -> bool:
    """A ROS boolean parameter's value, or an error naming the file and the key (bool() of
    the string "false" or 'maybe' would be true)."""
    if not isinstance(value, bool):
        raise ConfigError(f"must be true or false, not {value!r}", path, key)
    return value


def _number(value: Any, path: Path, key: str, unit: str = "") -> float:
    """A number of the user's file, or an error naming the file and the key."""
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise ConfigError(f"must be a number{unit}, not {value!r}", path, key)
    try:
        return float(value)
    except ValueError:
        raise ConfigError(f"must be a number{unit}, not {value!r}", path, key) from None


# navsat_transform_node's parameters: those that decide how a fix and a heading meet the
# world frame. The rest (rates, tf broadcasting, filtered-GPS output) change no estimate.
_NAVSAT_KEYS = {"magnetic_declination_radians", "yaw_offset", "zero_altitude", "datum",
                "wait_for_datum", "use_odometry_yaw"}
_NAVSAT_IGNORED = {
    "use_sim_time", "frequency", "delay", "transform_timeout", "broadcast_utm_transform",
    "broadcast_utm_transform_as_parent_frame", "broadcast_cartesian_transform",
    "broadcast_cartesian_transform_as_parent_frame", "publish_filtered_gps",
    "use_local_cartesian", "cartesian_frame_id", "use_manual_datum",
}


def read_navsat_transform(data: dict[str, Any], path: Path) -> dict[str, Any]:
    """navsat_transform parameters (ROS 2 ``ros__parameters`` or ROS 1) -> what graphloc
    takes from them: ``yaw_offset`` (declination + yaw_offset, rad: ENU yaw = IMU yaw +
    it), ``zero_altitude`` and ``datum`` (latitude, longitude, altitude in degrees and m;
    navsat_transform's datum parameter lists latitude, longitude, heading)."""
    params = None
    if any(k in data for k in _NAVSAT_KEYS):
        params, prefix = data, ""
    else:
        for name, block in data.items():
            if isinstance(block, dict) and isinstance(block.get("ros__parameters"), dict):
                block = block["ros__parameters"]
            if isinstance(block, dict) and any(k in block for k in _NAVSAT_KEYS):
                params, prefix = block, f"{name}.ros__parameters."
                break
    if params is None:
        raise ConfigError("no navsat_transform parameters (magnetic_declination_radians, "
                          "yaw_offset, zero_altitude, datum) found", path)
    out: dict[str, Any] = {}
    known = sorted(_NAVSAT_KEYS | _NAVSAT_IGNORED)
    for key in params:
        if key not in _NAVSAT_KEYS and key not in _NAVSAT_IGNORED:
            raise ConfigError(f"unknown navsat_transform parameter{_suggest(key, known)}",
                              path, prefix + key)
    out["yaw_offset"] = sum(_number(params.get(k, 0.0), path, prefix + k, " (radians)")
                            for k in ("magnetic_declination_radians", "yaw_offset"))
    out["zero_altitude"] = ros_bool(params.get("zero_altitude", False), path,
                                    prefix + "zero_altitude")
    datum = params.get("datum")
    if ros_bool(params.get("wait_for_datum", False), path, prefix + "wait_for_datum") \
            and datum is not None:
        if not (isinstance(datum, list) and len(datum) >= 2):
            raise ConfigError("datum must list latitude, longitude[, heading]", path,
                              prefix + "datum")
        out["datum"] = {"latitude": _number(datum[0], path, prefix + "datum", " (degrees)"),
                        "longitude": _number(datum[1], path, prefix + "datum", " (degrees)")}
    return out
