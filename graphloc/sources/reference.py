"""A reference trajectory read from a pose topic of a log, and the log's ground-truth topic.

Bag reading, beside the rest of it in ``sources``: ``reference_from_topic`` reads
nav_msgs/Odometry, geometry_msgs/PoseStamped or PoseWithCovarianceStamped into a
``Trajectory`` (e.g. a simulator's ``/ground_truth``); ``ground_truth_topic`` names the
topic ``graphloc compare`` measures against when no ``--reference`` is given. What to do
with the trajectory (GNSS fixes as a reference, the default order, the metrics) is
``graphloc.evaluation``'s.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from graphloc.errors import LogError
from graphloc.trajectory import Trajectory

REFERENCE_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
)

__all__ = ["REFERENCE_TYPES", "ground_truth_topic", "reference_from_topic"]


def _ros_version(log: Path) -> int:
    return 1 if log.is_file() and log.suffix == ".bag" else 2


def reference_from_topic(log: str | Path, topic: str) -> Trajectory:
    """A reference trajectory from a pose topic of a log (ROS 1 bag, ROS 2 bag or MCAP).

    nav_msgs/Odometry, geometry_msgs/PoseStamped or PoseWithCovarianceStamped; stamps
    from the headers, the pose as given (in the message's frame_id, which should be the
    estimators' world frame), the pose covariance where the message has a usable one.
    """
    from rosbags.highlevel import AnyReader

    from graphloc.sources.msgtypes import typestore

    log = Path(log)
    if not log.exists():
        raise LogError("log not found", log)
    rows: list[tuple[float, list[float], np.ndarray | None]] = []
    try:
        with AnyReader([log], default_typestore=typestore(_ros_version(log))) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                topics = ", ".join(sorted({c.topic for c in reader.connections}))
                raise LogError(f"no topic '{topic}' in the log (it has: {topics})", log, topic)
            bad = {c.msgtype for c in conns} - set(REFERENCE_TYPES)
            if bad:
                raise LogError(
                    f"a reference topic must be one of {', '.join(REFERENCE_TYPES)}, "
                    f"not {', '.join(sorted(bad))}",
                    log,
                    topic,
                )
            for conn, _, raw in reader.messages(connections=conns):
                msg: Any = reader.deserialize(raw, conn.msgtype)
                stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                if conn.msgtype == "geometry_msgs/msg/PoseStamped":
                    pose, cov = msg.pose, None
                else:
                    pose = msg.pose.pose
                    cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
                p, q = pose.position, pose.orientation
                rows.append((stamp, [p.x, p.y, p.z, q.x, q.y, q.z, q.w], cov))
    except LogError:
        raise
    except Exception as exc:  # rosbags' reader errors: unreadable or truncated log
        raise LogError(f"cannot read the log: {exc}", log) from None
    if not rows:
        raise LogError("the reference topic has no messages", log, topic)
    rows.sort(key=lambda r: r[0])
    data = np.array([r[1] for r in rows])
    covs = [r[2] for r in rows]
    cov = None
    if all(c is not None and np.all(np.isfinite(c)) for c in covs):
        cov = np.stack(covs)  # type: ignore[arg-type]  # (none is None)
    z3 = np.zeros((len(rows), 3))
    return Trajectory(
        np.array([r[0] for r in rows]), data[:, :3], data[:, 3:], z3, z3.copy(), cov
    )


def ground_truth_topic(log: str | Path) -> str | None:
    """The log's ground-truth topic: a pose topic (``REFERENCE_TYPES``) named ground_truth
    or groundtruth (``/ground_truth`` first, as the simulator writes it); None without one,
    and for a source that is not a bag (``kitti``)."""
    from rosbags.highlevel import AnyReader

    from graphloc.sources.msgtypes import typestore

    path = Path(log)
    if not path.exists():
        return None
    try:
        with AnyReader([path], default_typestore=typestore(_ros_version(path))) as reader:
            topics = sorted({c.topic for c in reader.connections
                             if c.msgtype in REFERENCE_TYPES
                             and "groundtruth" in c.topic.lower().replace("_", "")})
    except Exception:  # not a bag rosbags reads: the stream has said so already, or will
        return None
    if "/ground_truth" in topics:
        return "/ground_truth"
    return topics[0] if topics else None
