"""Load a configuration file, graphloc YAML or robot_localization parameters, into ``Config``.

Only ``yaml.safe_load`` touches a file: nothing from a configuration is ever executed.
Paths inside a configuration are resolved relative to that file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError
from pydantic_core import ErrorDetails

from graphloc.config.models import Config, StaticTransform
from graphloc.config.robot_localization import (
    ORIGIN,
    is_robot_localization,
    read_navsat_transform,
    read_robot_localization,
)
from graphloc.errors import ConfigError


def read_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("file not found", path) from None
    except UnicodeDecodeError:
        raise ConfigError("not a YAML text file (a log? a log is the command's LOG argument, "
                          "its configuration a YAML file)", path) from None
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc}", path) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else None
        raise ConfigError(f"not valid YAML: {getattr(exc, 'problem', exc)}", path, where) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError("the top level must be a mapping", path)
    return data


def validation_error(exc: ValidationError, path: Path) -> ConfigError:
    # An unknown key (a typo) explains the missing one it displaces: report it first.
    errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
    err = errors[0]
    key = ".".join(str(p) for p in err["loc"]) or None
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return ConfigError(f"{error_message(err)}{more}", path, key)


def error_message(err: ErrorDetails) -> str:
    """One pydantic error's message, without the "Value error, " it wraps ours in."""
    return str(err["msg"]).removeprefix("Value error, ")


def load_static_transforms(path: str | Path) -> list[StaticTransform]:
    """Read a YAML file with a ``static_transforms:`` list (parent, child, translation, rpy)."""
    path = Path(path)
    data = read_yaml(path)
    if "static_transforms" not in data:
        raise ConfigError("no 'static_transforms' list", path, "static_transforms")
    items = data["static_transforms"] or []
    if not isinstance(items, list):
        raise ConfigError("must be a list", path, "static_transforms")
    out = []
    for i, item in enumerate(items):
        try:
            out.append(StaticTransform.model_validate(item))
        except ValidationError as exc:
            err = validation_error(exc, path)
            err.key = f"static_transforms.{i}" + (f".{err.key}" if err.key else "")
            raise ConfigError(err.message, path, err.key) from None
    return out


def _graphloc_dict(data: dict[str, Any], path: Path, node: str | None) -> dict[str, Any]:
    """A graphloc YAML, which may start from a robot_localization file and add to it."""
    base_file = data.pop("robot_localization", None)
    if base_file is None:
        return data
    base_path = (path.parent / str(base_file)).resolve()
    base = read_robot_localization(read_yaml(base_path), base_path, node)
    extra_sensors = data.pop("sensors", []) or []
    merged = {**base, **{k: v for k, v in data.items() if k not in ("ekf", "frames", "graph")}}
    merged["sensors"] = base["sensors"] + list(extra_sensors)
    for section in ("ekf", "frames", "graph"):
        own = data.get(section) or {}
        if not isinstance(own, dict):
            raise ConfigError(f"must be a mapping of {section} settings, not {own!r}", path,
                              section)
        merged[section] = {**base.get(section, {}), **own}
    # What this file sets over the robot_localization file's values is its own to answer for.
    mine = set(data) | {f"{section}.{k}" for section in ("ekf", "frames", "graph")
                        for k in data.get(section) or {}}
    base_path, origin = base[ORIGIN]
    merged[ORIGIN] = (base_path, {k: v for k, v in origin.items() if k not in mine})
    return merged


def load_config(
    path: str | Path,
    static_transforms: str | Path | None = None,
    node: str | None = None,
) -> Config:
    """Read ``path`` (graphloc or robot_localization YAML) and, optionally, a static transform
    file whose transforms are added to the configuration's own."""
    path = Path(path)
    data = read_yaml(path)
    if "robot_localization" not in data and "sensors" not in data and is_robot_localization(data):
        raw = read_robot_localization(data, path, node)
    else:
        raw = _graphloc_dict(dict(data), path, node)
    navsat_file = raw.pop("navsat_transform", None)
    if navsat_file is not None:
        navsat_path = (path.parent / str(navsat_file)).resolve()
        raw = _with_navsat(raw, read_navsat_transform(read_yaml(navsat_path), navsat_path))
    transforms_file = raw.pop("static_transforms_file", None)
    extra: list[StaticTransform] = []
    if transforms_file is not None:
        extra += load_static_transforms((path.parent / str(transforms_file)).resolve())
    if static_transforms is not None:
        extra += load_static_transforms(static_transforms)
    origin = raw.pop(ORIGIN, None)
    try:
        config = Config.model_validate({**raw, "source": path})
    except ValidationError as exc:
        err = validation_error(exc, path)
        if origin is not None:  # a robot_localization value: its file and its key
            base_path, keys = origin
            key = next((k for k in keys if err.key == k or (err.key or "").startswith(k + ".")),
                       None)
            if key is not None:
                raise ConfigError(err.message, base_path, keys[key]) from None
        raise err from None
    if extra:
        config = config.model_copy(update={"static_transforms": config.static_transforms
                                           + tuple(extra)})
    return config


def _with_navsat(raw: dict[str, Any], navsat: dict[str, Any]) -> dict[str, Any]:
    """navsat_transform's word on the world frame: its yaw offset is the prior of every
    IMU's heading reference that the configuration gives none; zero_altitude leaves the
    fixes' height unfused; its datum, when it waits for one, is the world's origin."""
    sensors = []
    for s in raw.get("sensors", []):
        s = dict(s)
        if s.get("kind") == "imu" and "yaw_offset" not in s:
            s["yaw_offset"] = navsat["yaw_offset"]
        if s.get("kind") == "gnss" and navsat["zero_altitude"] and "fuse" not in s:
            s["fuse"] = ["x", "y"]
        sensors.append(s)
    out = {**raw, "sensors": sensors}
    if "datum" in navsat and raw.get("datum") is None:
        out["datum"] = navsat["datum"]
    return out
