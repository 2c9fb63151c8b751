"""The node's configuration: a file, the parameter server, or both.

A robot_localization launch file loads ekf_node's parameters into ``/<node name>``; the
dictionary ``rosparam get /<node name>`` returns is plain ROS 1 robot_localization YAML, so
graphloc.config's robot_localization reader takes it as it is. When a file is given too,
the file supplies what robot_localization has no parameter for (static transforms, datum,
vehicle, the graph section) and the parameter server's sensors, frames, two_d_mode and ekf
keys win: the launch file is what the robot runs.

No rospy here: the caller passes the dictionary, so this is testable without ROS.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import ValidationError

from graphloc.config import Config, load_config, load_static_transforms
from graphloc.config.loader import validation_error
from graphloc.config.robot_localization import is_robot_localization, read_robot_localization
from graphloc.errors import ConfigError

# Keys robot_localization's reader produces that the parameter server then owns.
_SERVER_KEYS = ("sensors", "frames", "ekf", "two_d_mode")


def server_path(node: str) -> Path:
    """How errors name the parameter server's block (there is no file)."""
    return Path(f"rosparam:/{node.strip('/')}")


def config_from_parameters(
    params: dict[str, Any] | None,
    node: str,
    config_path: str | Path | None = None,
    static_transforms: str | Path | None = None,
) -> Config:
    """The configuration from ``params`` (``rosparam get /<node>``, may be empty or None)
    on top of ``config_path``; one of the two must hold sensors."""
    base = None
    if config_path is not None:
        base = load_config(config_path, static_transforms=static_transforms,
                           node=_file_node(config_path, node))
    if not params or not is_robot_localization(params):
        if base is None:
            raise ConfigError("no robot_localization parameters on the parameter server and "
                              "no --config file", server_path(node))
        return base
    where = server_path(node)
    raw = read_robot_localization(dict(params), where)
    if base is None:
        # No file for the graph section: the one the robot_localization reader gives.
        data: dict[str, Any] = {"static_transforms": [], "graph": raw["graph"]}
        if static_transforms is not None:
            data["static_transforms"] = [
                st.model_dump() for st in load_static_transforms(static_transforms)
            ]
    else:
        data = base.model_dump(exclude={"source"}, exclude_unset=True)  # (apply_overrides)
    for key in _SERVER_KEYS:
        if key not in raw:
            continue
        if key in ("frames", "ekf") and isinstance(data.get(key), dict):
            data[key] = {**data[key], **raw[key]}
        else:
            data[key] = raw[key]
    try:
        return Config.model_validate({**data, "source": base.source if base else where})
    except ValidationError as exc:
        raise validation_error(exc, where) from None


def _file_node(config_path: str | Path, node: str) -> str | None:
    """Pick ``node``'s block of a multi-node parameter file if it has one, else let the
    reader choose (a launch file's node name rarely matches the file's)."""
    from graphloc.config.loader import read_yaml

    data = read_yaml(config_path)
    name = node.strip("/").split("/")[-1]
    return name if name in data and isinstance(data[name], dict) else None
