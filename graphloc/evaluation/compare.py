"""Several estimators on one measurement stream, measured against one reference.

``compare`` feeds the same in-memory measurements to each estimator (a fresh one per run,
through ``pipeline.run_estimator``, which writes each run's files as ``graphloc run``
does), measures the online trajectory and, for offline estimators, the smoothed one too
(labelled ``"<name> (smoothed)"``), and writes the report.

The reference comes from ``load_reference``: a TUM or graphloc CSV file, a topic of the
log (nav_msgs/Odometry, geometry_msgs/PoseStamped or PoseWithCovarianceStamped, e.g. a
simulator's ``/ground_truth``), or the GNSS fixes the stream withheld in ``--drop`` windows.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.errors import ConfigError, LogError
from graphloc.estimator import Estimator
from graphloc.evaluation.metrics import (
    DEFAULT_DELTAS,
    Metrics,
    Window,
    evaluate,
    reference_from_gnss,
)
from graphloc.frames import FrameTree
from graphloc.measurements import Gnss, Measurement
from graphloc.pipeline import RunResult, run_estimator
from graphloc.trajectory import Trajectory, read_csv, read_tum

EstimatorFactory = Callable[[], Estimator]
REFERENCE_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
)

__all__ = [
    "ComparisonResult",
    "Evaluated",
    "compare",
    "dropout_windows",
    "evaluate_runs",
    "gnss_lever_arm",
    "load_reference",
    "reference_from_gnss",
    "reference_from_topic",
]


@dataclass
class Evaluated:
    """One trajectory of one run, and its metrics (None without a reference)."""

    label: str  # "isam2" or "isam2 (smoothed)"
    estimator: str
    kind: str  # "online" | "smoothed"
    trajectory: Trajectory
    metrics: Metrics | None
    error: str | None = None  # why it could not be measured, if it could not


@dataclass
class ComparisonResult:
    runs: dict[str, RunResult]
    evaluated: list[Evaluated]
    reference: Trajectory | None
    windows: list[Window]
    align: bool
    t0: float  # the time the plots and the report count from (s)
    files: dict[str, str] = field(default_factory=dict)

    def metrics(self) -> dict[str, Metrics]:
        """label -> metrics, for the trajectories that could be measured."""
        return {e.label: e.metrics for e in self.evaluated if e.metrics is not None}


def evaluate_runs(
    runs: Mapping[str, RunResult],
    reference: Trajectory | None,
    windows: Sequence[Window] = (),
    align: bool = False,
    deltas: Sequence[float] = DEFAULT_DELTAS,
    max_gap: float = 2.0,
    body_point: np.ndarray | None = None,
) -> ComparisonResult:
    """Measure the online and (where there is one) smoothed trajectory of each run."""
    evaluated = []
    for name, run in runs.items():
        kinds = [("online", run.online)]
        if run.smoothed is not None:
            kinds.append(("smoothed", run.smoothed))
        for kind, traj in kinds:
            label = name if kind == "online" else f"{name} (smoothed)"
            metrics, error = None, None
            if reference is not None and len(reference):
                try:
                    metrics = evaluate(traj, reference, windows, align, deltas, max_gap, body_point)
                except ValueError as exc:  # too short, or no overlap in time
                    error = str(exc)
            evaluated.append(Evaluated(label, name, kind, traj, metrics, error))
    starts = [r.online.t[0] for r in runs.values() if len(r.online)]
    if reference is not None and len(reference):
        starts.append(reference.t[0])
    return ComparisonResult(
        runs=dict(runs),
        evaluated=evaluated,
        reference=reference,
        windows=[(float(a), float(b)) for a, b in windows],
        align=align,
        t0=float(min(starts)) if starts else 0.0,
    )


def compare(
    measurements: Sequence[Measurement],
    estimators: Mapping[str, EstimatorFactory],
    reference: Trajectory | None = None,
    windows: Sequence[Window] = (),
    out_dir: str | Path | None = None,
    progress: Callable[[str, float], None] | None = None,
    *,
    align: bool = False,
    deltas: Sequence[float] = DEFAULT_DELTAS,
    max_gap: float = 2.0,
    body_point: np.ndarray | None = None,
    **run_kwargs: Any,
) -> ComparisonResult:
    """Run each estimator on ``measurements``, measure, and write the report to ``out_dir``.

    ``estimators`` maps a name to a factory building a fresh estimator. ``windows`` are the
    dropout windows as (start, end) absolute stamps (s). ``progress(name, stamp)`` is called
    per measurement. ``run_kwargs`` go to ``run_estimator`` (``frames``, ``stream_report``).
    """
    from graphloc.evaluation.report import write_report

    if not isinstance(measurements, Sequence):  # every estimator must see all of them
        measurements = list(measurements)
    out = None if out_dir is None else Path(out_dir)
    runs = {}
    for name, make in estimators.items():
        callback = None if progress is None else (lambda t, n=name: progress(n, t))
        runs[name] = run_estimator(measurements, make(), out, progress=callback, **run_kwargs)
    result = evaluate_runs(runs, reference, windows, align, deltas, max_gap, body_point)
    if out is not None:
        write_report(result, out)
    return result


# --- references --------------------------------------------------------------------------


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
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                if conn.msgtype == "geometry_msgs/msg/PoseStamped":
                    pose, cov = msg.pose, None
                else:
                    pose, cov = msg.pose.pose, np.asarray(msg.pose.covariance, float).reshape(6, 6)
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
        cov = np.stack(covs)
    z3 = np.zeros((len(rows), 3))
    return Trajectory(
        np.array([r[0] for r in rows]), data[:, :3], data[:, 3:], z3, z3.copy(), cov
    )


def load_reference(
    spec: str,
    log: str | Path | None = None,
    withheld: Sequence[Measurement] = (),
    measurements: Sequence[Measurement] = (),
) -> Trajectory:
    """The reference named on the command line (``--reference``).

    - ``withheld[:SENSOR]``: the GNSS fixes the stream withheld in the drop windows
      (``stream.withheld``): a reference inside the windows only;
    - ``gnss[:SENSOR]``: every GNSS fix, fused (from ``measurements``) and withheld: a
      reference along the whole log, the fused part of it not independent of the estimates;
    - an existing file: a TUM file (a ``.csv`` is read as a graphloc trajectory CSV);
    - ``/a/topic``: that topic of ``log`` (see ``reference_from_topic``).
    """
    kind, _, sensor = spec.partition(":")
    if kind in ("withheld", "gnss"):
        fixes = list(withheld) + (list(measurements) if kind == "gnss" else [])
        reference = reference_from_gnss(fixes, sensor or None)
        if not len(reference):
            raise LogError(f"no GNSS fix with a position to serve as reference ('{spec}')",
                           key="--reference")
        return reference
    path = Path(spec)
    if path.is_file():
        return read_csv(path) if path.suffix == ".csv" else read_tum(path)
    if spec.startswith("/") and not path.suffix:
        if log is None:
            raise LogError(f"a reference topic ({spec}) needs a log", key="--reference")
        return reference_from_topic(log, spec)
    raise LogError("reference trajectory file not found", path)


def dropout_windows(drops: Iterable[Any], start_time: float) -> list[Window]:
    """The stream's drop windows (``stream.drops``: seconds after the log's first
    measurement) as absolute (start, end) stamps, in time order, duplicates merged."""
    return sorted({(start_time + d.start, start_time + d.end) for d in drops})


def gnss_lever_arm(fixes: Sequence[Measurement], frames: FrameTree,
                   base_link: str = "base_link", sensor: str | None = None) -> np.ndarray | None:
    """The GNSS antenna's position in base_link (``body_point`` for a GNSS reference), from
    the static transforms; None when no fix (of ``sensor``) is given or its frame is not in
    the tree."""
    frame = next((f.frame_id for f in fixes
                  if isinstance(f, Gnss) and sensor in (None, f.sensor)), None)
    if frame is None:
        return None
    try:
        return frames.lookup(base_link, frame).translation
    except ConfigError:
        return None
