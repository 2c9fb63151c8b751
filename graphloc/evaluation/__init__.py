"""Evaluation: metrics against a reference, comparison of estimators, plots and report.

Maths apart from files, as evo keeps them: ``association`` puts an estimate at a
reference's stamps, ``metrics`` and ``consistency`` measure it (evo's APE / RPE / Umeyama,
dropout and NEES figures; a run's timing is ``graphloc.timing``'s), ``reference`` says
what it is measured against, ``compare`` runs several estimators on one stream into a
``result.ComparisonResult``; ``plots``, ``report``, ``replay`` and ``animate`` write the
figures, report.md, metrics.json and the replay. Opening a log and setting an experiment
up is ``graphloc.experiment``'s.
"""

from graphloc.evaluation.compare import compare, evaluate_runs
from graphloc.evaluation.metrics import Metrics, evaluate
from graphloc.evaluation.reference import (
    dropout_windows,
    gnss_lever_arm,
    load_reference,
    reference_from_gnss,
    reference_from_topic,
)
from graphloc.evaluation.report import write_report
from graphloc.evaluation.result import ComparisonResult, Evaluated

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
