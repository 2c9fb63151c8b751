"""Several estimators on one measurement stream, measured against one reference.

``compare`` feeds the same in-memory measurements to each estimator (a fresh one per run,
through ``pipeline.run_estimator``, which writes each run's files as ``graphloc run``
does), measures the online trajectory and, for offline estimators, the smoothed one too
(labelled ``"<name> (smoothed)"``), and writes the report.

The reference comes from ``load_reference``: a TUM or graphloc CSV file, a topic of the
log (nav_msgs/Odometry, geometry_msgs/PoseStamped or PoseWithCovarianceStamped, e.g. a
simulator's ``/ground_truth``), or the GNSS fixes the stream withheld in ``--drop`` windows.
Without one named, ``default_reference`` picks the best the log has (see there), and
``compare_log`` is the whole experiment as ``graphloc compare`` runs it.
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
    "StreamedReference",
    "compare",
    "compare_log",
    "default_reference",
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
    reference_spec: str | None = None  # as --reference takes it: "withheld:gps", a file, ...
    reference_why: str | None = None  # why that one, when it was picked for the user
    horizontal: bool = False  # ATE and RPE also in x-y (two_d_mode, or asked for)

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
    horizontal: bool = False,
) -> ComparisonResult:
    """Measure the online and (where there is one) smoothed trajectory of each run;
    ``horizontal``: in x-y as well (see ``metrics.evaluate``)."""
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
                    metrics = evaluate(traj, reference, windows, align, deltas, max_gap,
                                       body_point, horizontal)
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
        horizontal=horizontal,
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
    log_start: float | None = None,
    horizontal: bool = False,
    **run_kwargs: Any,
) -> ComparisonResult:
    """Run each estimator on ``measurements``, measure, and write the report to ``out_dir``.

    ``estimators`` maps a name to a factory building a fresh estimator. ``windows`` are the
    dropout windows as (start, end) absolute stamps (s). ``progress(name, stamp)`` is called
    per measurement. ``log_start`` (s, the log's first stamp) is where the replay's clock
    starts (default: the result's t0). ``run_kwargs`` go to ``run_estimator`` (``frames``,
    ``stream_report``, ``bags``).
    """
    from graphloc.evaluation.report import write_report

    if not isinstance(measurements, Sequence):  # every estimator must see all of them
        measurements = list(measurements)
    out = None if out_dir is None else Path(out_dir)
    runs = {}
    for name, make in estimators.items():
        callback = None if progress is None else (lambda t, n=name: progress(n, t))
        runs[name] = run_estimator(measurements, make(), out, progress=callback, **run_kwargs)
    result = evaluate_runs(runs, reference, windows, align, deltas, max_gap, body_point,
                           horizontal)
    if out is not None:
        from graphloc.evaluation.replay import replay_from_comparison

        write_report(result, out)
        # Small (10 Hz, float32): what `graphloc animate DIR` draws, covariances included,
        # which the TUM files lack and the online CSV (opt-in) would hold at 100 Hz.
        result.files["replay_npz"] = str(
            replay_from_comparison(result, log_start).save(out / "replay.npz"))
    return result


def compare_log(
    log: str,
    config: Any,
    names: Sequence[str],
    reference: str | None = None,
    out_dir: str | Path | None = None,
    *,
    drops: Iterable[Any] = (),
    align: bool = False,
    bags: bool = False,
    horizontal: bool = False,
    on_read: Callable[[float], None] | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> tuple[ComparisonResult, Any]:
    """The experiment ``graphloc compare`` runs: read ``log`` once, run each estimator of
    ``names`` on that stream, measure against ``reference`` (``--reference``; None: the
    ``default_reference``), write the report. Returns the result and the spent stream.

    ``on_read(span)`` is called once the log is read (its span in s); ``progress(name, s)``
    per measurement, with the seconds since the first. ``bags``: also write each run's MCAP
    and online CSV. ``horizontal``: ATE and RPE in x-y as well; always so when the
    configuration's ``two_d_mode`` holds the height (every estimator family keeps z there).
    """
    from graphloc.errors import GraphlocError
    from graphloc.estimator import ESTIMATORS, make_estimator
    from graphloc.sources import open_stream

    unknown = [n for n in names if n not in ESTIMATORS]
    if unknown:
        raise GraphlocError(f"unknown estimator(s) {unknown}; choose from {', '.join(ESTIMATORS)}",
                            key="--estimators")
    stream = open_stream(log, config, drops=drops)
    measurements = list(stream)
    t0 = measurements[0].t if measurements else 0.0
    if on_read is not None:
        on_read(max(measurements[-1].t - t0, 1e-9) if measurements else 1.0)
    why = None
    if reference is None:
        reference, why = default_reference(log, stream.withheld, measurements)
    ref = load_reference(reference, log, stream.withheld, measurements)
    kind, _, sensor = reference.partition(":")
    body = (gnss_lever_arm(list(stream.withheld) + measurements, stream.frames,
                           config.frames.base_link_frame, sensor or None)
            if kind in ("withheld", "gnss") else None)
    result = compare(
        measurements,
        {n: (lambda n=n: make_estimator(n, config, stream.frames)) for n in names},
        ref, dropout_windows(stream.drops, stream.start_time), out_dir,
        progress=None if progress is None else (lambda n, t: progress(n, t - t0)),
        align=align, body_point=body, log_start=stream.start_time, bags=bags,
        horizontal=horizontal or config.two_d_mode,
        frames=(config.frames.world_frame, config.frames.base_link_frame),
        stream_report=lambda: stream.report.to_dict(),
    )
    result.reference_spec, result.reference_why = reference, why
    return result, stream


class StreamedReference:
    """The reference of one run that streams its log instead of holding it (``graphloc run
    --reference``, a batch task): a file or a topic is read before the run, so that a bad
    one fails first; for a GNSS reference the fixes are kept as the estimator reads the
    stream (``watch``; 5 Hz, small next to the IMU). ``measure`` then measures the run.
    """

    def __init__(self, spec: str | None, log: str):
        self.spec, self.log = spec, log
        kind, _, sensor = (spec or "").partition(":")
        self.gnss = kind in ("withheld", "gnss")
        self.sensor = sensor or None
        self.fixes: list[Gnss] = []
        self.trajectory = load_reference(spec, log) if spec and not self.gnss else None

    def watch(self, measurements: Iterable[Measurement]) -> Iterable[Measurement]:
        for m in measurements:
            if self.gnss and isinstance(m, Gnss):
                self.fixes.append(m)
            yield m

    def measure(self, run: RunResult, stream: Any, base_link: str = "base_link", *,
                align: bool = False, horizontal: bool = False) -> ComparisonResult:
        """``run`` (on ``stream``, now spent) against the reference, in the stream's drop
        windows; without a reference, a result with no metrics."""
        reference, body = self.trajectory, None
        if self.gnss:
            reference = load_reference(self.spec, self.log, stream.withheld, self.fixes)
            body = gnss_lever_arm(list(stream.withheld) + self.fixes, stream.frames,
                                  base_link, self.sensor)
        result = evaluate_runs({run.name: run}, reference,
                               dropout_windows(stream.drops, stream.start_time), align,
                               body_point=body, horizontal=horizontal)
        result.reference_spec = self.spec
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


def default_reference(
    log: str | Path, withheld: Sequence[Measurement], measurements: Sequence[Measurement]
) -> tuple[str, str]:
    """The reference ``compare`` uses when none is named, and why, in this order:

    1. the log's ground-truth topic (``ground_truth_topic``): independent of every sensor;
    2. the GNSS fixes the drops withheld: independent of the estimates, inside the windows;
    3. every GNSS fix: along the whole log, but the estimators fused them (not independent).

    None of them: a LogError (keyed ``--reference``) saying what to pass.
    """
    topic = ground_truth_topic(log)
    if topic is not None:
        return topic, f"the log's ground-truth topic {topic}"
    # Counted as load_reference will keep them: a fix with a position (no NO_FIX).
    n_withheld = len(reference_from_gnss(withheld))
    if n_withheld:
        return "withheld", f"the {n_withheld} GNSS fixes the drops withheld (withheld)"
    n_fixes = len(reference_from_gnss(list(withheld) + list(measurements)))
    if n_fixes:
        return "gnss", (f"every GNSS fix, {n_fixes} (gnss; fused by the estimators, so not "
                        "independent of them)")
    raise LogError("nothing to measure against: the log has no ground-truth topic and no GNSS "
                   "fix; pass --reference FILE or TOPIC", key="--reference")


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
