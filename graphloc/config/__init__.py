"""Typed configuration: sensors, frames, datum, and one section per estimator family.

``load_config`` reads a graphloc YAML file or a robot_localization parameter file (ROS 1
or ROS 2) as it is; both become the same ``Config``.
"""

from graphloc.config.ekf import EkfConfig
from graphloc.config.graph import GraphConfig
from graphloc.config.loader import load_config, load_static_transforms
from graphloc.config.models import (
    STATE_FIELDS,
    Config,
    Datum,
    Frames,
    ImuNoise,
    Sensor,
    StaticTransform,
    StreamConfig,
    Vehicle,
)

__all__ = [
    "STATE_FIELDS",
    "Config",
    "Datum",
    "EkfConfig",
    "Frames",
    "GraphConfig",
    "ImuNoise",
    "Sensor",
    "StaticTransform",
    "StreamConfig",
    "Vehicle",
    "load_config",
    "load_static_transforms",
]
