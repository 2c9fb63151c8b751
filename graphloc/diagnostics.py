"""Innovation statistics a user can act on: is a sensor's covariance, or its reference, right?

For a consistent estimator the normalized innovation squared of a measurement of ``dof``
fields, NIS = y^T S^-1 y, is chi-square distributed with mean ``dof``. Its mean over many
measurements far above that says the sensor is trusted too much (its covariance too small,
its frame or heading reference off, or the estimator's own covariance too small); far
below, that it is trusted too little. Both families keep these per sensor.

Two messages come of it: ``warning`` (off by more than ``FACTOR``: something is wrong) and
``tune`` (off by more than ``TUNE_FACTOR``: by how much to scale the covariance). The tune
factor is the ratio NIS mean / dof. Scaling the sensor's covariance R by it brings the
mean back to dof when R dominates S = H P H^T + R, as it does for a fix once the filter
has converged; where the estimator's own P is a large part of S it over-corrects, hence
"looks". NIS sees only what the estimate has not already followed: a GNSS error that
is correlated in time (a receiver's slow bias, multipath) is absorbed into the estimate,
so the innovations look small (NIS low, "too large") while the error against the truth
is large (NEES high). Read the hint beside the NEES: the cure there is a bias model, not
a smaller covariance.

numpy-free on purpose: the estimators import this, and the EKF needs numpy alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

# chi-square 95% quantiles of one sample (scipy.stats.chi2.ppf(0.95, dof)): a consistent
# NIS or NEES of that many dof stays below them 95% of the time.
CHI2_95 = {
    1: 3.841458820694124,
    2: 5.991464547107979,
    3: 7.814727903251179,
    4: 9.487729036781154,
    5: 11.070497693516351,
    6: 12.591587243743977,
    7: 14.067140449340169,
    8: 15.50731305586545,
    9: 16.918977604620448,
    10: 18.307038053275146,
    11: 19.67513757268249,
    12: 21.02606981748307,
    13: 22.362032494826934,
    14: 23.684791304840576,
    15: 24.995790139728616,  # the EKF's 15 states: no update has more fields
}

# A message needs this many measurements. At n = 30 a consistent sensor's NIS mean,
# chi2(n dof) / n, strays more than a factor of 2 from dof 1.1% of the time with dof 1,
# under 0.1% with 2 or more (a fix): the hint is rarely noise; a factor of 3 never is.
MIN_COUNT = 30
FACTOR = 3.0
TUNE_FACTOR = 2.0


@dataclass
class NisStats:
    dof: int
    count: int = 0
    total: float = 0.0
    inside_95: int = 0  # samples at or below CHI2_95[dof]

    def add(self, nis: float) -> None:
        self.count += 1
        self.total += nis
        if nis <= CHI2_95.get(self.dof, math.inf):
            self.inside_95 += 1

    @property
    def mean(self) -> float:
        return self.total / self.count if self.count else float("nan")

    @property
    def ratio(self) -> float:
        """NIS mean / dof: 1 for a consistent sensor; the factor its covariance looks off by."""
        return self.mean / self.dof if self.dof and self.count else float("nan")

    def to_dict(self) -> dict[str, Any]:
        known = self.dof in CHI2_95 and self.count
        return {
            "count": self.count,
            "nis_mean": self.mean,
            "expected": self.dof,
            "in_95": self.inside_95 / self.count if known else None,
            "ratio": self.ratio,
            "tune": self.tune(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> NisStats:
        """Back from ``to_dict`` (a summary.json's), for the messages; the in-bound count
        only where the dict has it."""
        count, mean = int(d["count"]), d["nis_mean"]
        total = float(mean) * count if count and mean is not None else 0.0
        inside = round((d.get("in_95") or 0.0) * count)
        return cls(int(d["expected"]), count, total, inside)

    def warning(self, sensor: str) -> str | None:
        if self.count < MIN_COUNT or self.dof == 0:
            return None
        if self.mean > FACTOR * self.dof:
            return (f"{sensor}: innovations average NIS {self.mean:.1f} against {self.dof} "
                    "expected: its covariance is too small, or its frame or heading "
                    "reference is off")
        if self.mean < self.dof / FACTOR:
            return (f"{sensor}: innovations average NIS {self.mean:.2f} against {self.dof} "
                    "expected: its covariance is larger than its errors")
        return None

    def tune(self, sensor: str | None = None) -> str | None:
        """By how much, and which way, the sensor's covariance looks off (module doc);
        None while it is within ``TUNE_FACTOR`` or there are too few samples."""
        if self.count < MIN_COUNT or self.dof == 0 or not math.isfinite(self.ratio):
            return None
        r = self.ratio
        head = f"{sensor}: " if sensor else ""
        head += f"NIS mean {self.mean:.3g} vs {self.dof} expected — its covariance looks"
        if r > TUNE_FACTOR:
            return f"{head} ~{r:.1f}x too small (multiply it by ~{r:.1f})"
        if r < 1 / TUNE_FACTOR:
            return f"{head} ~{1 / r:.1f}x too large (multiply it by ~{r:.2f})"
        return None


def sensor_innovations(estimator_summary: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """sensor -> its NisStats.to_dict(), from an estimator's summary of either family (both
    keep them under ``sensors.<name>.innovations``: graphloc.counts)."""
    found: dict[str, dict[str, Any]] = {}
    for sensor, st in (estimator_summary.get("sensors") or {}).items():
        if isinstance(st, Mapping) and st.get("innovations"):
            found[sensor] = st["innovations"]
    return found


def tune_hints(estimator_summary: Mapping[str, Any]) -> list[str]:
    """The ``tune`` hint of each sensor of an estimator's summary that has one."""
    hints = []
    for sensor, d in sensor_innovations(estimator_summary).items():
        hint = NisStats.from_dict(d).tune(sensor)
        if hint:
            hints.append(hint)
    return hints
