"""What an estimate is measured against: the reference, its point on the vehicle, the windows.

``load_reference`` reads the reference ``--reference`` names: a TUM or graphloc CSV file, a
topic of the log (``sources.reference``: nav_msgs/Odometry, geometry_msgs/PoseStamped or
PoseWithCovarianceStamped, e.g. a simulator's ``/ground_truth``), or the GNSS fixes
(``reference_from_gnss``: those the stream withheld in ``--drop`` windows, or every one).
Without one named, ``default_reference`` picks the best the log has. A GNSS reference is
the antenna's position: ``gnss_lever_arm`` is that point in base_link, which the metrics
move the estimate to. ``dropout_windows`` are the stream's drops as absolute stamps.

Plain functions of measurements and files; running estimators is ``graphloc.experiment``'s.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.config import Sensor
from graphloc.errors import ConfigError, LogError
from graphloc.frames import Mounts
from graphloc.measurements import FixStatus, Gnss, Measurement
from graphloc.sources import KITTI
from graphloc.sources.reference import REFERENCE_TYPES, ground_truth_topic, reference_from_topic
from graphloc.trajectory import Trajectory, read_csv, read_tum

__all__ = [
    "REFERENCE_TYPES",
    "default_reference",
    "dropout_windows",
    "gnss_lever_arm",
    "gnss_reference",
    "ground_truth_topic",
    "load_reference",
    "reference_from_gnss",
    "reference_from_topic",
]


def reference_from_gnss(fixes: Iterable[object], sensor: str | None = None) -> Trajectory:
    """GNSS fixes (e.g. those withheld from the estimators) as a position-only reference.

    Keeps ``Gnss`` measurements with a local ENU ``position`` and a fix (optionally only
    those of ``sensor``), sorted by time. Orientation is unknown (NaN); the fixes' ENU
    covariance becomes the position block of ``pose_covariance``, so NEES can account for
    the reference's own noise. The positions are the antenna's: pass its lever arm as
    ``body_point`` to ``evaluate`` to compare like with like.
    """
    kept = [
        f
        for f in fixes
        if isinstance(f, Gnss)
        and f.position is not None
        and f.status != FixStatus.NO_FIX
        and (sensor is None or f.sensor == sensor)
    ]
    kept.sort(key=lambda f: f.t)
    n = len(kept)
    if n == 0:
        return Trajectory.empty()
    full = np.full((n, 6, 6), np.nan)  # rotation block: unknown
    full[:, :3, :3] = np.stack([np.asarray(f.covariance, dtype=float) for f in kept])
    cov = full if np.all(np.isfinite(full[:, :3, :3])) else None
    z3 = np.zeros((n, 3))
    return Trajectory(
        t=np.array([f.t for f in kept], dtype=float),
        position=np.stack([np.asarray(f.position, dtype=float) for f in kept]),
        orientation=np.full((n, 4), np.nan),
        linear_velocity=z3,
        angular_velocity=z3.copy(),
        pose_covariance=cov,
    )


def gnss_reference(spec: str | None) -> tuple[str | None, str | None]:
    """The GNSS fixes ``--reference`` names: ``'withheld'`` or ``'gnss'`` (None: not fixes)
    and the receiver (None: every one)."""
    kind, _, sensor = (spec or "").partition(":")
    if kind not in ("withheld", "gnss"):
        return None, None
    return kind, sensor or None


def _in_time_order(trajectory: Trajectory, path: Path) -> Trajectory:
    """A reference file's poses sorted by stamp (a file merged from several is not; the
    evaluation interpolates between neighbours), a pose written twice once; two different
    poses at one stamp are an error."""
    order = np.argsort(trajectory.t, kind="stable")
    ordered = trajectory if (np.diff(order) > 0).all() else trajectory.slice(order)
    same = np.flatnonzero(np.diff(ordered.t) == 0)
    if not len(same):
        return ordered
    pose = np.hstack([ordered.position, ordered.orientation])
    differ = same[(pose[same] != pose[same + 1]).any(axis=1)]
    if len(differ):
        raise LogError(f"two different poses at one stamp, {len(differ)} times (the first "
                       f"at {float(ordered.t[differ[0]])!r} s): which is the reference?", path,
                       key="--reference")
    keep = np.ones(len(ordered), dtype=bool)
    keep[same + 1] = False
    return ordered.slice(keep)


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
    - an existing file: a TUM file (a ``.csv`` is read as a graphloc trajectory CSV, or
      its first 8 columns, t,x,y,z,qx,qy,qz,qw);
    - ``/a/topic``: that topic of ``log`` (see ``reference_from_topic``).
    """
    kind, sensor = gnss_reference(spec)
    if kind is not None:
        fixes = list(withheld) + (list(measurements) if kind == "gnss" else [])
        reference = reference_from_gnss(fixes, sensor)
        if not len(reference):
            why = ": the drop windows withheld none (one outside the receiver's fixes?)" \
                if kind == "withheld" else ""
            raise LogError(f"no GNSS fix with a position to serve as reference ('{spec}')"
                           f"{why}", key="--reference")
        return reference
    path = Path(spec)
    if path.is_file():
        trajectory = read_csv(path) if path.suffix == ".csv" else read_tum(path)
        if not len(trajectory):  # (else every metric would come out empty, without a word)
            raise LogError("reference trajectory file holds no pose", path, key="--reference")
        return _in_time_order(trajectory, path)
    if path.is_dir():
        raise LogError("is a folder; a reference is a TUM or CSV file, a topic of the log, "
                       "'withheld' or 'gnss'", path, key="--reference")
    if spec.startswith("/") and not path.suffix:
        if log is None:
            raise LogError(f"a reference topic ({spec}) needs a log", key="--reference")
        if str(log) == KITTI:
            raise LogError(f"no topic {spec}: the KITTI drive is files, not a bag (take "
                           "withheld, gnss, or a TUM or CSV file)", key="--reference")
        return reference_from_topic(log, spec)
    raise LogError("reference trajectory file not found", path)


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


def dropout_windows(drops: Iterable[Any], start_time: float) -> list[tuple[float, float]]:
    """The stream's drop windows (``stream.drops``: seconds after the log's first
    measurement) as absolute (start, end) stamps, in time order, duplicates merged."""
    return sorted({(start_time + d.start, start_time + d.end) for d in drops})


def gnss_lever_arm(fixes: Sequence[Measurement], mounts: Mounts,
                   sensors: Mapping[str, Sensor], sensor: str | None = None
                   ) -> np.ndarray | None:
    """The GNSS antenna's position in base_link (``body_point`` for a GNSS reference): the
    lever arm the estimators use (``Mounts``, the sensor's configured ``frame`` first). None
    when no fix (of ``sensor``) is given or its frame is not in the tree."""
    fix = next((f for f in fixes if isinstance(f, Gnss) and sensor in (None, f.sensor)), None)
    if fix is None:
        return None
    configured = sensors.get(fix.sensor)
    try:
        if configured is None:  # a reference receiver the configuration does not fuse
            return mounts.lookup(mounts.base_link, fix.frame_id.lstrip("/")).translation
        return mounts.lever_arm(configured, fix.frame_id)
    except ConfigError:
        return None
