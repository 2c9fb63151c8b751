"""The result every evaluation gives: each trajectory of each run, and its metrics.

``ComparisonResult`` is what ``compare`` and ``evaluate_runs`` return and what ``report``,
``replay`` and the terminal read: one type for one estimator or many, for a run that
streamed its log or a comparison that held it (as evo's tools all return its ``Result``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from graphloc.evaluation.metrics import Metrics, Window
from graphloc.pipeline import RunResult
from graphloc.trajectory import Trajectory

__all__ = ["ComparisonResult", "Evaluated"]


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
    horizontal: bool = False  # ATE and RPE also in x-y (two_d_mode, GNSS fixes, or asked for)

    def metrics(self) -> dict[str, Metrics]:
        """label -> metrics, for the trajectories that could be measured."""
        return {e.label: e.metrics for e in self.evaluated if e.metrics is not None}
