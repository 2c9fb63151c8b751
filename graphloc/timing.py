"""One timing record for every run and both estimator families: the real-time factor and
latency percentiles, under the same names in summary.json, the comparison report, a Dask
batch's results and the benchmarks.

A real-time factor is log seconds per second spent inside the estimator; with no time
spent (an empty log) it is None, never ``inf`` (JSON has no infinity).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Latency:
    """How long one kind of step took: the count and the median and 99th percentile (ms),
    None when there was none."""

    count: int
    p50_ms: float | None
    p99_ms: float | None

    @classmethod
    def of(cls, seconds: Sequence[float] | np.ndarray) -> Latency:
        lat = np.asarray(seconds, dtype=float)
        if lat.size == 0:
            return cls(0, None, None)
        return cls(int(lat.size), float(np.percentile(lat, 50) * 1e3),
                   float(np.percentile(lat, 99) * 1e3))

    def to_dict(self) -> dict[str, Any]:
        return {"count": self.count, "p50_ms": self.p50_ms, "p99_ms": self.p99_ms}


@dataclass(frozen=True)
class Timing:
    """One estimator's run: the time inside it and the latency of each process() call that
    returned a state."""

    wall_time_s: float  # inside the estimator: process() calls and finish()
    log_duration_s: float  # log covered, first to last measurement
    latency: Latency  # per process() call that returned a state
    finish_s: float = 0.0  # of wall_time_s, spent in finish() (batch solves, smoothing)

    @classmethod
    def of(cls, latencies: Sequence[float] | np.ndarray, wall_time: float,
           log_duration: float, finish: float = 0.0) -> Timing:
        return cls(float(wall_time), float(log_duration), Latency.of(latencies), float(finish))

    @property
    def real_time_factor(self) -> float | None:
        return self.log_duration_s / self.wall_time_s if self.wall_time_s > 0 else None

    def to_dict(self) -> dict[str, Any]:
        return {"real_time_factor": self.real_time_factor, "wall_time_s": self.wall_time_s,
                "log_duration_s": self.log_duration_s, "finish_s": self.finish_s,
                "latency": self.latency.to_dict()}

    def to_row(self) -> dict[str, Any]:
        """``to_dict`` flat, for one row of a table (a batch's results.csv): the latency's
        keys prefixed ``latency_`` (``latency_count``, ``latency_p50_ms``, ...)."""
        row = self.to_dict()
        row.update({f"latency_{k}": v for k, v in row.pop("latency").items()})
        return row
