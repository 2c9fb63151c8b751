"""Scenario files: a vehicle, a script of manoeuvres, the sensors and their faults.

A scenario is a YAML file (``config/scenarios/*.yaml``), read with ``yaml.safe_load`` and
validated by the pydantic models below; an unknown key is an error naming the file and
the key. The script is a list of one-key mappings::

    script:
      - drive: {speed: 8, distance: 100}
      - turn: {speed: 5, radius: 12, angle_deg: 90}
      - stop: {decel: 7, hold: 1}
      - reverse: {speed: 2, radius: -6, angle_deg: 60}
      - wait: {duration: 3}

Times in the file (dropouts, the duration) are seconds from the start of the simulation;
speeds m/s, distances m, angles degrees. The sections (all but ``description`` and
``script`` optional):

- ``rate`` (Hz of the simulation, default 100; every sensor rate must divide it),
  ``start_time`` (stamp of the first step), ``duration`` (s; the script is cut or run again
  from where the vehicle stands), ``datum`` (the local ENU origin), ``base_link_frame``;
- ``vehicle``: wheelbase, steering angle and rate limits, acceleration limits, ``slip``;
- ``initial``: x, y, z, yaw_deg of base_link at rest;
- ``chassis``: wheel speed and steering as nav_msgs/Odometry and AckermannDriveStamped;
- ``imus``: a list of IMUs, each with its ``mount`` (frame, translation, rpy_deg);
- ``gnss``: one receiver, with its antenna ``mount``, bias, ``multipath``;
- ``ground_truth``: topic, rate and frame of /ground_truth.

Every sensor takes ``dropouts: [{start, end}, ...]``. The keys and defaults are the
fields of the models below and in ``graphloc.sim.specs`` / ``graphloc.sim.vehicle``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from pydantic import Field, ValidationError, field_validator, model_validator

import graphloc
from graphloc.config import Datum
from graphloc.config.base import Model
from graphloc.config.loader import read_yaml, validation_error
from graphloc.errors import ConfigError
from graphloc.sim.specs import ChassisSpec, GnssSpec, ImuSpec
from graphloc.sim.vehicle import Drive, Manoeuvre, VehicleSpec, Wait

MANOEUVRES = ("drive", "turn", "reverse", "stop", "wait")


class Initial(Model):
    """Start pose of base_link in local ENU (m, deg); the vehicle starts at rest."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    yaw_deg: float = 0.0


class GroundTruthSpec(Model):
    topic: str = "/ground_truth"
    rate: float = Field(50.0, gt=0)
    frame: str = "map"  # local ENU about the datum


class Scenario(Model):
    name: str = ""  # the file's stem when not given
    description: str
    rate: float = Field(100.0, gt=0)  # Hz of the simulation (and the finest sensor rate)
    start_time: float = Field(1_700_000_000.0, ge=0)  # s, stamp of the first step
    duration: float | None = Field(None, gt=0)  # None: the script once
    datum: Datum = Datum(latitude=48.2625, longitude=11.6680, altitude=480.0)
    base_link_frame: str = "base_link"
    vehicle: VehicleSpec = VehicleSpec()
    initial: Initial = Initial()
    script: tuple[Manoeuvre, ...]
    chassis: ChassisSpec | None = None
    imus: tuple[ImuSpec, ...] = ()
    gnss: GnssSpec | None = None
    ground_truth: GroundTruthSpec = GroundTruthSpec()

    @field_validator("script", mode="before")
    @classmethod
    def _one_key_items(cls, v: object) -> object:
        """``- drive: {...}`` (or a bare ``- stop``) -> ``{kind: drive, ...}``."""
        if not isinstance(v, list | tuple) or not v:
            raise ValueError("needs a non-empty list of manoeuvres")
        out = []
        for i, item in enumerate(v):
            if isinstance(item, str):
                item = {item: None}
            if not isinstance(item, dict) or len(item) != 1:
                raise ValueError(f"item {i}: one of {', '.join(MANOEUVRES)} with its "
                                 "parameters, e.g. '- drive: {speed: 5, distance: 20}'")
            (kind, params), = item.items()
            if kind not in MANOEUVRES:
                raise ValueError(f"item {i}: unknown manoeuvre '{kind}'; "
                                 f"known: {', '.join(MANOEUVRES)}")
            if params is not None and not isinstance(params, dict):
                raise ValueError(f"item {i}: the parameters of '{kind}' must be a mapping")
            out.append({"kind": kind, **(params or {})})
        return out

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        sensors = self.sensors
        if not sensors:
            raise ValueError("no sensors: give chassis, imus or gnss")
        names = [s.name for s in sensors]
        if len(set(names)) != len(names):
            raise ValueError(f"sensor names must be unique: {names}")
        topics = [self.ground_truth.topic, *self.topics.values()]
        if len(set(topics)) != len(topics):
            raise ValueError(f"topics must be unique: {topics}")
        for s in (*sensors, self.ground_truth):
            ratio = self.rate / s.rate
            if abs(ratio - round(ratio)) > 1e-9:
                name = getattr(s, "name", "ground_truth")
                raise ValueError(f"{name}: rate {s.rate} Hz must divide the simulation "
                                 f"rate {self.rate} Hz")
        limit = self.vehicle.max_steering
        for i, m in enumerate(self.script):
            steer = m.target_steering(self.vehicle.wheelbase) if isinstance(m, Drive) else (
                math.radians(m.steering_deg) if isinstance(m, Wait) and m.steering_deg else 0.0
            )
            if abs(steer) > limit + 1e-12:
                raise ValueError(
                    f"script item {i}: steering {math.degrees(steer):.1f} deg exceeds "
                    f"vehicle.max_steering_deg {self.vehicle.max_steering_deg}")
        return self

    @property
    def sensors(self) -> list[ChassisSpec | ImuSpec | GnssSpec]:
        out: list[ChassisSpec | ImuSpec | GnssSpec] = []
        if self.chassis is not None:
            out.append(self.chassis)
        out.extend(self.imus)
        if self.gnss is not None:
            out.append(self.gnss)
        return out

    @property
    def topics(self) -> dict[str, str]:
        """Every sensor topic, keyed '<sensor>' or '<sensor>.odometry|ackermann'."""
        out = {}
        if self.chassis is not None:
            if self.chassis.odom_topic:
                out[f"{self.chassis.name}.odometry"] = self.chassis.odom_topic
            if self.chassis.ackermann_topic:
                out[f"{self.chassis.name}.ackermann"] = self.chassis.ackermann_topic
        for imu in self.imus:
            out[imu.name] = imu.topic
        if self.gnss is not None:
            out[self.gnss.name] = self.gnss.topic
        return out


def scenario_dirs() -> list[Path]:
    """Where named scenarios live: the package's own copy (an installed wheel that ships
    them as graphloc/scenarios/) and the source checkout's config/scenarios/."""
    package = Path(graphloc.__file__).resolve().parent
    candidates = (package / "scenarios", package.parent / "config" / "scenarios")
    return [d for d in candidates if d.is_dir()]


def _files() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for d in scenario_dirs():
        for f in sorted(d.glob("*.yaml")):
            found.setdefault(f.stem, f)
    return found


def list_scenarios() -> list[tuple[str, str]]:
    """(name, description) of every named scenario, sorted by name."""
    out = []
    for name, path in sorted(_files().items()):
        description = read_yaml(path).get("description", "")
        out.append((name, " ".join(str(description).split())))
    return out


def find_scenario(scenario: str | Path) -> Path:
    """A scenario file: a path, a name (``tunnel``) or a numbered name without its number
    (``basic_motion`` for ``01_basic_motion``)."""
    path = Path(scenario)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ConfigError("scenario file not found", path)
        return path
    files = _files()
    name = str(scenario)
    if name in files:
        return files[name]
    by_bare = {stem.split("_", 1)[1]: p for stem, p in files.items()
               if "_" in stem and stem.split("_", 1)[0].isdigit()}
    if name in by_bare:
        return by_bare[name]
    known = ", ".join(files) or "none found"
    raise ConfigError(f"unknown scenario; known: {known}", key=name)


def load_scenario(scenario: str | Path) -> Scenario:
    """Read and validate a scenario file (by name or path)."""
    path = find_scenario(scenario)
    data: dict[str, Any] = read_yaml(path)
    data.setdefault("name", path.stem)
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise validation_error(exc, path) from None
