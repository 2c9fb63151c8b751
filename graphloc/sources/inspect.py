"""What is in a log, without a configuration: topics, types, counts, rates, gaps.

Rates and gaps come from header stamps (the receive time for messages without a header,
such as /tf). Header stamps are read straight from the serialized bytes, so inspecting a log
of images costs no deserialization.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from graphloc.sources import kitti
from graphloc.sources.rosbag import open_reader, stamps_of

GAP_FACTOR = 5.0  # a gap is a silence longer than this many median periods


def _topic_summary(stamps: np.ndarray, origin: float) -> dict[str, Any]:
    stamps = np.sort(stamps[np.isfinite(stamps)])
    out: dict[str, Any] = {"rate_hz": math.nan, "first": math.nan, "last": math.nan,
                           "median_period": math.nan, "gaps": []}
    if len(stamps) == 0:
        return out
    out["first"], out["last"] = float(stamps[0] - origin), float(stamps[-1] - origin)
    if len(stamps) < 2:
        return out
    span = stamps[-1] - stamps[0]
    periods = np.diff(stamps)
    median = float(np.median(periods))
    out["rate_hz"] = (len(stamps) - 1) / span if span > 0 else math.nan
    out["median_period"] = median
    if median > 0:
        idx = np.nonzero(periods > GAP_FACTOR * median)[0]
        out["gaps"] = [(float(stamps[i] - origin), float(stamps[i + 1] - origin)) for i in idx]
    return out


def _finish(path: str, fmt: str, per_topic: dict[str, tuple[str, np.ndarray]]) -> dict[str, Any]:
    finite = [s[np.isfinite(s)] for _, s in per_topic.values()]
    finite = [s for s in finite if len(s)]
    start = float(min(s.min() for s in finite)) if finite else math.nan
    end = float(max(s.max() for s in finite)) if finite else math.nan
    topics = {}
    for topic, (msgtype, stamps) in sorted(per_topic.items()):
        topics[topic] = {"type": msgtype, "count": int(len(stamps)),
                         **_topic_summary(stamps, start)}
    return {"path": path, "format": fmt, "start": start, "end": end,
            "duration": end - start, "topics": topics}


def inspect_log(path: str | Path) -> dict[str, Any]:
    """Topics of a ROS 1 / ROS 2 (sqlite3, MCAP) log, or 'kitti', with counts, rates (Hz from
    header stamps), time span and gaps ((start, end) in s after the log's first stamp)."""
    if str(path) == "kitti":
        return _inspect_kitti()
    path = Path(path)
    with open_reader(path) as reader:
        conns = list(reader.connections)
        stamps: dict[str, list[float]] = {c.topic: [] for c in conns}
        types = {c.topic: c.msgtype for c in conns}
        for conn, ts, stamp in stamps_of(reader, path, conns):
            stamps[conn.topic].append(stamp if math.isfinite(stamp) else ts * 1e-9)
        fmt = "ROS 1 bag" if not reader.is2 else _ros2_storage(path)
    per_topic = {t: (types[t], np.array(s, dtype=float)) for t, s in stamps.items()}
    return _finish(str(path), fmt, per_topic)


def _ros2_storage(path: Path) -> str:
    if path.suffix == ".mcap" or any(path.glob("*.mcap")):
        return "ROS 2 bag (MCAP)"
    return "ROS 2 bag (sqlite3)"


def _inspect_kitti() -> dict[str, Any]:
    d = kitti.data_dir()
    imu = kitti._load(d / kitti.IMU_FILE, None, 8)
    gps = kitti._load(d / kitti.GPS_FILE, ",", 4)
    return _finish("kitti", "KITTI text files (gtsam/Data)", {
        kitti.IMU_FILE: ("imu: time dt acc xyz gyro xyz", imu[:, 0]),
        kitti.GPS_FILE: ("gnss: time x y z (local metric)", gps[:, 0]),
    })


def print_inspect(info: dict[str, Any], console: Console) -> None:
    """The inspect_log result as a rich table, and the gaps below it."""
    title = (f"{info['path']}  [{info['format']}]  {info['duration']:.1f} s "
             f"(stamps {info['start']:.3f} .. {info['end']:.3f})")
    table = Table(title=title)
    for col, justify in (("topic", "left"), ("type", "left"), ("count", "right"),
                         ("rate (Hz)", "right"), ("first (s)", "right"), ("last (s)", "right"),
                         ("gaps", "right")):
        # Topic and type names are what a user copies into a configuration: never cut them.
        table.add_column(col, justify=justify, no_wrap=col in ("topic", "type"))  # type: ignore[arg-type]
    for topic, t in info["topics"].items():
        table.add_row(topic, t["type"], str(t["count"]), f"{t['rate_hz']:.2f}",
                      f"{t['first']:.2f}", f"{t['last']:.2f}", str(len(t["gaps"])))
    console.print(table)
    for topic, t in info["topics"].items():
        if t["gaps"]:
            spans = ", ".join(f"{a:.2f}-{b:.2f}" for a, b in t["gaps"][:10])
            more = f" (+{len(t['gaps']) - 10} more)" if len(t["gaps"]) > 10 else ""
            console.print(f"[yellow]gaps in {topic}[/] (> {GAP_FACTOR:g} median periods of "
                          f"{t['median_period'] * 1e3:.1f} ms): {spans}{more}")
