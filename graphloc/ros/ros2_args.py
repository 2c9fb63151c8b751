"""ROS 2 command-line conventions without rcl: names, remappings, parameter files.

    graphloc node --ros2 ... --ros-args -r odometry/filtered:=/smoother/odom \\
        -r __node:=ekf_se -r __ns:=/robot -p use_sim_time:=true --params-file ekf.yaml

Names resolve as rcl resolves them: ``/x`` is absolute, ``~/x`` is under the node
(``/ns/node/x``), anything else is under the namespace; a remapping ``from:=to`` applies to
the resolved name. A parameter file is a ROS 2 one (``node: {ros__parameters: {...}}``): the
node reads the blocks of ``/**``, its bare name and its fully qualified name, later ones
winning, as rcl does; ``-p`` values win over files.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import yaml

from graphloc.config.loader import read_yaml
from graphloc.errors import ConfigError

ROS_ARGS = Path("--ros-args")  # what an error of the node's ROS 2 arguments is named by


@dataclasses.dataclass
class RosArgs:
    node: str = "graphloc"
    namespace: str = "/"
    remaps: dict[str, str] = dataclasses.field(default_factory=dict)
    params: dict[str, Any] = dataclasses.field(default_factory=dict)  # -p name:=value
    params_files: list[Path] = dataclasses.field(default_factory=list)

    @property
    def fq_name(self) -> str:
        return join(self.namespace, self.node)

    def resolve(self, name: str) -> str:
        """The absolute topic name, after the remapping rules (both sides resolved)."""
        full = self._absolute(name)
        for src, dst in self.remaps.items():
            if self._absolute(src) == full:
                return self._absolute(dst)
        return full

    def _absolute(self, name: str) -> str:
        if name.startswith("/"):
            return join(name)
        if name.startswith("~"):
            return join(self.fq_name, name[1:])
        return join(self.namespace, name)


def join(*parts: str) -> str:
    return "/" + "/".join(p.strip("/") for p in parts if p.strip("/"))


def parse_ros_args(argv: list[str], node: str | None = None) -> RosArgs:
    """``--ros-args`` and what follows it (``-r``, ``-p``, ``--params-file``); a bare
    ``from:=to`` is taken as a remapping too. Anything else is an error."""
    args = RosArgs(node=node or "graphloc")
    items = [a for a in argv if a not in ("--ros-args", "--")]
    i = 0
    while i < len(items):
        flag = items[i]
        if flag in ("-r", "--remap", "-p", "--param", "--params-file"):
            if i + 1 == len(items):
                raise ConfigError(f"{flag} needs a value", ROS_ARGS)
            value, i = items[i + 1], i + 2
        elif ":=" in flag:
            flag, value, i = "-r", flag, i + 1
        else:
            raise ConfigError(f"unknown ROS 2 argument '{flag}' (supported: -r FROM:=TO, "
                              "-p NAME:=VALUE, --params-file FILE)", ROS_ARGS)
        if flag == "--params-file":
            args.params_files.append(Path(value))
            continue
        if ":=" not in value:
            raise ConfigError(f"{flag} {value}: expected NAME:=VALUE", ROS_ARGS)
        key, val = value.split(":=", 1)
        if flag in ("-p", "--param"):
            try:
                args.params[key] = yaml.safe_load(val)
            except yaml.YAMLError as exc:
                problem = getattr(exc, "problem", None) or "not a YAML value"
                raise ConfigError(f"{flag} {value}: {problem}", ROS_ARGS, key) from None
        elif key == "__node":
            args.node = val
        elif key == "__ns":
            args.namespace = join(val)
        else:
            args.remaps[key] = val
    return args


def node_parameters(args: RosArgs) -> dict[str, Any]:
    """This node's parameters: its blocks of every ``--params-file``, then ``-p``."""
    out: dict[str, Any] = {}
    for path in args.params_files:
        data = read_yaml(path)
        blocks = [k for k in data if isinstance(data[k], dict)
                  and isinstance(data[k].get("ros__parameters"), dict)]
        mine = [k for k in blocks if k in ("/**", args.node, args.fq_name, args.fq_name[1:])]
        if not mine:
            raise ConfigError(
                f"no parameters for node '{args.fq_name}' (blocks: {', '.join(blocks) or 'none'}"
                "); name the node after a block with --node-name, or use a '/**' block",
                path)
        for k in sorted(mine, key=lambda k: k != "/**"):  # wildcard first, then the node's
            out.update(data[k]["ros__parameters"])
    out.update(args.params)
    return out
