"""Parameter sets: a grid of overrides of a configuration, each combination one set.

``{"sensors.gnss.covariance": [[1, 1, 4], [4, 4, 16]], "ekf.frequency": [30, 50]}`` is four
parameter sets (``expand_grid``); a key is a dotted path into the configuration (see
``apply_overrides``); ``parse_grid_option`` reads the ``--grid KEY=V1,V2,...`` option.
"""

from __future__ import annotations

import copy
import itertools
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from graphloc.config import Config
from graphloc.config.loader import error_message
from graphloc.errors import ConfigError

Overrides = Mapping[str, Any]
Grid = Mapping[str, Sequence[Any]]


def apply_overrides(config: Config, overrides: Overrides) -> Config:
    """``config`` with each dotted key set to its value, validated as a whole again.

    A key is a dotted path into the configuration as the YAML file spells it, after
    loading: ``ekf.frequency``, ``graph.lag``, ``stream.reorder_window``,
    ``vehicle.wheelbase``, ``datum.latitude``. Sensors are addressed by name:
    ``sensors.gnss.covariance`` (a list of variances), ``sensors.imu.imu_noise.
    accel_noise_density``. Other lists take an index: ``static_transforms.0.translation``.
    A key that names nothing, or a value the configuration rejects, is a ConfigError that
    names the key.
    """
    if not overrides:
        return config
    # Only what was set goes round: a field left at its default stays unset, and what it
    # means is kept (a sensor with no imu_noise has its noise read from its messages; a
    # dump of every field would set it to the defaults and change the estimate).
    full, data = config.model_dump(), config.model_dump(exclude_unset=True)
    for key, value in overrides.items():
        _locate(full, key, config.source)  # the key names something, or a ConfigError
        parent, last = _settable(data, full, key)
        parent[last] = value
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        key = _key_for(loc, full, overrides)
        raise ConfigError(f"{error_message(err)} (override {key}={overrides.get(key)!r})",
                          config.source, key) from None


def _locate(data: dict[str, Any], key: str, source: Path | None) -> tuple[Any, Any]:
    """The container holding ``key``'s last part, and that part (a dict key or list index)."""
    parts = key.split(".")
    node: Any = data
    for depth, part in enumerate(parts):
        here = ".".join(parts[:depth + 1])
        if isinstance(node, dict):
            if part not in node:
                known = ", ".join(sorted(node))
                raise ConfigError(f"unknown configuration key '{here}' (known here: {known})",
                                  source, key)
            index: Any = part
        elif isinstance(node, list | tuple):
            index = _list_index(node, part, here, source, key)
        else:
            raise ConfigError(f"'{'.'.join(parts[:depth])}' is a value, it has no '{part}'",
                              source, key)
        if depth == len(parts) - 1:
            if isinstance(node, tuple):
                raise ConfigError("cannot set an item of a fixed tuple; set the whole value",
                                  source, key)
            return node, index
        child = node[index]
        if isinstance(child, tuple):  # model_dump gives tuples: make them settable
            child = list(child)
            node[index] = child
        node = child
    raise ConfigError("empty key", source, key)  # pragma: no cover - split never gives []


def _settable(data: dict[str, Any], full: dict[str, Any], key: str) -> tuple[Any, Any]:
    """As _locate (in ``full``, every field), but in ``data`` (the fields set), where the
    parents of ``key`` left at their defaults are made: a section from nothing, a list as
    ``full`` has it."""
    parts = key.split(".")
    node, ref = data, full
    for depth, part in enumerate(parts):
        index = _list_index(ref, part, "", None, key) if isinstance(ref, list | tuple) \
            else part
        if depth == len(parts) - 1:
            return node, index
        if isinstance(node, dict) and index not in node:
            node[index] = {} if isinstance(ref[index], dict) else copy.deepcopy(ref[index])
        child = node[index]
        if isinstance(child, tuple):
            child = list(child)
            node[index] = child
        node, ref = child, ref[index]
    raise ConfigError("empty key", None, key)  # pragma: no cover - split never gives []


def _list_index(node: Sequence[Any], part: str, here: str, source: Path | None,
                key: str) -> int:
    # Sensors (and anything else with a name) are addressed by name, lists by index.
    named = [i for i, item in enumerate(node) if isinstance(item, dict)
             and item.get("name") == part]
    if named:
        return named[0]
    if part.lstrip("-").isdigit() and -len(node) <= int(part) < len(node):
        return int(part)
    names = [item["name"] for item in node if isinstance(item, dict) and "name" in item]
    what = f"names: {', '.join(names)}" if names else f"{len(node)} items"
    raise ConfigError(f"no '{part}' in '{here.rsplit('.', 1)[0]}' ({what})", source, key)


def _key_for(loc: str, data: dict[str, Any], overrides: Overrides) -> str:
    """The override a validation error at ``loc`` (pydantic's path: indices for sensors)
    comes from: the one whose resolved path is a prefix of it (or the reverse)."""
    for key in overrides:
        resolved = _resolved(data, key)
        if loc == resolved or loc.startswith(resolved + ".") or resolved.startswith(loc + "."):
            return key
    return next(iter(overrides))


def _resolved(data: dict[str, Any], key: str) -> str:
    out, node = [], data
    for part in key.split("."):
        if isinstance(node, list):
            named = [i for i, it in enumerate(node) if isinstance(it, dict)
                     and it.get("name") == part]
            index: Any = named[0] if named else int(part)
            out.append(str(index))
        else:
            index = part
            out.append(part)
        try:
            node = node[index]
        except (KeyError, IndexError, TypeError):
            break
    return ".".join(out)


def parse_grid_option(text: str) -> tuple[str, list[Any]]:
    """``KEY=V1,V2,...`` (a ``--grid`` option) into the key and its values.

    Each value is read as YAML (``30``, ``0.5``, ``true``, ``[1, 1, 4]``); commas inside
    brackets belong to the value: ``sensors.gnss.covariance=[1,1,4],[4,4,16]``.
    """
    key, sep, rest = text.partition("=")
    key = key.strip()
    if not sep or not key or not rest.strip():
        raise ConfigError(f"'{text}' is not KEY=V1,V2,... (e.g. ekf.frequency=30,50)",
                          key="--grid")
    values, depth, start = [], 0, 0
    for i, ch in enumerate(rest + ","):
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            item = rest[start:i].strip()
            if not item:
                raise ConfigError(f"'{text}': an empty value", key="--grid")
            try:
                values.append(yaml.safe_load(item))
            except yaml.YAMLError:
                raise ConfigError(f"'{item}' is not a value", key=f"--grid {key}") from None
            start = i + 1
    if depth != 0:
        raise ConfigError(f"'{text}': unbalanced brackets", key="--grid")
    return key, values


def expand_grid(grid: Grid | None) -> list[dict[str, Any]]:
    """Every combination of the grid's values, in order (the last key varies fastest);
    ``[{}]`` (the configuration as it is) for no grid."""
    if not grid:
        return [{}]
    keys = list(grid)
    for k in keys:
        if isinstance(grid[k], str | bytes) or not isinstance(grid[k], Iterable):
            raise ConfigError("a grid key needs a list of values", key=k)
    combos = itertools.product(*(list(grid[k]) for k in keys))
    return [dict(zip(keys, c, strict=True)) for c in combos]
