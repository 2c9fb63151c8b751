"""Evaluation: metrics against a reference, comparison of estimators, plots and report.

``metrics`` prepares trajectories for evo's APE / RPE / Umeyama and adds dropout, NEES and
run-time figures; ``compare`` runs several estimators on one stream; ``plots`` and
``report`` write the figures, report.md and metrics.json.
"""

from graphloc.evaluation.compare import (
    ComparisonResult,
    Evaluated,
    compare,
    dropout_windows,
    evaluate_runs,
    gnss_lever_arm,
    load_reference,
    reference_from_topic,
)
from graphloc.evaluation.metrics import Metrics, evaluate, reference_from_gnss
from graphloc.evaluation.report import write_report

__all__ = [
    "ComparisonResult",
    "Evaluated",
    "Metrics",
    "compare",
    "dropout_windows",
    "evaluate",
    "evaluate_runs",
    "gnss_lever_arm",
    "load_reference",
    "reference_from_gnss",
    "reference_from_topic",
    "write_report",
]
