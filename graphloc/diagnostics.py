"""Innovation statistics a user can act on: is a sensor's covariance, or its reference, right?

For a consistent estimator the normalized innovation squared of a measurement of ``dof``
fields, NIS = y^T S^-1 y, is chi-square distributed with mean ``dof``. Its mean over many
measurements far above that says the sensor is trusted too much (its covariance too small,
its frame or heading reference off, or the estimator's own covariance too small); far
below, that it is trusted too little. Both families keep these per sensor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

# A warning needs this many measurements and a mean this many times off its expectation
# (a factor of 3 is outside chi-square's spread for any dof once n >= 30).
MIN_COUNT = 30
FACTOR = 3.0


@dataclass
class NisStats:
    dof: int
    count: int = 0
    total: float = 0.0

    def add(self, nis: float) -> None:
        self.count += 1
        self.total += nis

    @property
    def mean(self) -> float:
        return self.total / self.count if self.count else float("nan")

    def to_dict(self) -> dict[str, Any]:
        return {"count": self.count, "nis_mean": self.mean, "expected": self.dof}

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
