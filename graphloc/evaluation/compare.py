"""Several estimators on one measurement stream, measured against one reference.

``compare`` feeds the same in-memory measurements to each estimator (a fresh one per run,
through ``pipeline.run_estimator``, which writes each run's files as ``graphloc run``
does), measures the online trajectory and, for offline estimators, the smoothed one too
(labelled ``"<name> (smoothed)"``), and writes the report. ``evaluate_runs`` is the
measuring alone, for runs made elsewhere.

What to measure against is ``reference``'s (its names are importable from here as well);
opening a log, choosing its reference and running ``compare`` on it, as ``graphloc
compare`` does, is ``graphloc.experiment``'s.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.estimator import Estimator
from graphloc.evaluation.metrics import DEFAULT_DELTAS, Window, evaluate
from graphloc.evaluation.reference import (
    REFERENCE_TYPES,
    default_reference,
    dropout_windows,
    gnss_lever_arm,
    ground_truth_topic,
    load_reference,
    reference_from_gnss,
    reference_from_topic,
)
from graphloc.evaluation.replay import replay_from_comparison
from graphloc.evaluation.report import write_report
from graphloc.evaluation.result import ComparisonResult, Evaluated
from graphloc.measurements import Measurement
from graphloc.pipeline import RunResult, run_estimator
from graphloc.trajectory import Trajectory

EstimatorFactory = Callable[[], Estimator]

__all__ = [
    "REFERENCE_TYPES",
    "ComparisonResult",
    "Evaluated",
    "compare",
    "default_reference",
    "dropout_windows",
    "evaluate_runs",
    "gnss_lever_arm",
    "ground_truth_topic",
    "load_reference",
    "reference_from_gnss",
    "reference_from_topic",
]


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
        write_report(result, out)
        # Small (10 Hz, float32): what `graphloc animate DIR` draws, covariances included,
        # which the TUM files lack and the online CSV (opt-in) would hold at 100 Hz.
        result.files["replay_npz"] = str(
            replay_from_comparison(result, log_start).save(out / "replay.npz"))
    return result
