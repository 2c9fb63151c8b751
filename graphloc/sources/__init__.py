"""Sources of measurements and the Stream every estimator reads.

``open_stream(log, config)`` is the one entry point: ``log`` is a ROS 1 ``.bag``, a ROS 2
bag directory (sqlite3 or MCAP), a bare ``.db3`` / ``.mcap`` file, or the word ``kitti``
for the KITTI drive shipped with GTSAM.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from graphloc.config import Config, load_config
from graphloc.config.models import Drop
from graphloc.errors import ConfigError, LogError
from graphloc.sources.checks import MessageChecks, SensorCounts, StreamReport
from graphloc.sources.kitti import KittiSource, kitti_config_path
from graphloc.sources.reference import ground_truth_topic, reference_from_topic
from graphloc.sources.rosbag import RosbagSource
from graphloc.sources.stream import Source, Stream, parse_drop

KITTI = "kitti"


def open_source(log: str | Path, config: Config) -> Source:
    if str(log) == KITTI:
        return KittiSource(config)
    path = Path(log)
    if not path.exists():
        raise LogError("log not found (a ROS 1 .bag, a ROS 2 bag folder, an .mcap or .db3 "
                       "file, or 'kitti')", path)
    return RosbagSource(path, config)


def open_stream(
    log: str | Path, config: Config | None = None, drops: Iterable[Drop | str] = ()
) -> Stream:
    """The validated, stamp-ordered measurement stream of ``log`` under ``config``.

    ``config`` may be None only for ``kitti``, which then uses config/kitti.yaml. ``drops``
    (Drop or 'SENSOR:START-END' strings) are added to the configuration's own.
    """
    if config is None:
        if str(log) != KITTI:
            raise ConfigError(f"reading '{log}' needs a configuration (--config)")
        config = load_config(kitti_config_path())
    return Stream(open_source(log, config), config, drops)


__all__ = [
    "KITTI",
    "KittiSource",
    "MessageChecks",
    "RosbagSource",
    "SensorCounts",
    "Source",
    "Stream",
    "StreamReport",
    "ground_truth_topic",
    "open_source",
    "open_stream",
    "parse_drop",
    "reference_from_topic",
]
