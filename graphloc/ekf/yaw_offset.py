"""The filters' yaw offsets: each aligned source's yaw reference to ENU as an augmented
state of the EKF and the UKF (the graph's world-from-source rotation, graph/alignments.py).

An aligned source (alignment.aligned_sources: an IMU whose yaw is fused, a pose or odometry
source whose absolute pose is) gets one state d after the 15 and any GNSS bias states, and
its yaw measures

    source yaw = yaw - d          (ENU yaw = source yaw + d; H: +1 on yaw, -1 on d)

with the source's own variance. d is a random walk, ``yaw_offset_random_walk`` rad/sqrt(s)
(a magnetometer's reference wanders near steel and motors; an AHRS's own start-up heading
hardly does). Fusing the offset's variance into each yaw as if it were white, the way a
scalar offset beside the filter must, lets a 100 Hz IMU average a constant offset error
away: the yaw, and in a GNSS outage the position, then claim what they do not know (the
tunnel scenario: 19 m off after the outage against a 2.5 m sigma). As a state, the offset
error is one error shared by every yaw, and the fixes that follow correct both.

Where navsat_transform's ``magnetic_declination_radians`` + ``yaw_offset`` give a prior,
d starts there with ``yaw_offset_sigma``. Otherwise it is unknown, and the source's yaw is
not fused, until the GNSS track has told the heading (heading.py); at the source's next yaw
d starts as the filter's yaw minus it (``start``): d's covariance then is the yaw's plus the
measurement's, and d is correlated with everything the yaw is. From there the filter alone
estimates it: the fixes observe the yaw through the motion, and the yaw the offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graphloc.alignment import aligned_sources, wrap
from graphloc.config import Config
from graphloc.ekf.state import YAW


@dataclass(slots=True)
class OffsetObservation:
    """A part's yaw row that measures yaw - d: the source, the row's position in z, and
    d's state column."""

    source: str
    row: int
    col: int


@dataclass
class Offset:
    col: int
    random_walk: float  # rad/sqrt(s)
    started: bool = False  # (YawOffsets._started: its walk's noise runs from then)
    fused: int = 0  # yaws fused through it (the summary's observations)
    # (t, offset deg, sigma deg) at most every record_period, for the summary
    history: list[tuple[float, float, float]] = field(default_factory=list)


class YawOffsets:
    """The aligned sources with an offset state and their columns (after ``first_col``)."""

    def __init__(self, config: Config, first_col: int):
        self.sources: dict[str, Offset] = {}
        self.priors: dict[str, tuple[float, float]] = {}
        col = first_col
        for s in aligned_sources(config):
            if "yaw" not in s.fused or s.differential:
                continue  # (a position only, or changes: nothing to align)
            self.sources[s.name] = Offset(col, s.yaw_offset_random_walk)
            if s.yaw_offset is not None:
                self.priors[s.name] = (wrap(s.yaw_offset), s.yaw_offset_sigma**2)
            col += 1
        self.first_col = first_col
        self.extra = col - first_col
        self.record_period = config.graph.alignment_record_period
        # per offset, its random walk's variance rate once started (0 before): noise()
        self._walk = np.zeros(self.extra)

    def with_priors(self, x: np.ndarray, p: np.ndarray) -> None:
        """In place, at construction: the offsets with a prior start there."""
        for name, (mean, var) in self.priors.items():
            o = self.sources[name]
            x[o.col], p[o.col, o.col] = mean, var
            self._started(o)

    def column(self, name: str) -> int | None:
        """The source's offset column once started (its yaw may then be fused), else None."""
        o = self.sources.get(name)
        return o.col if o is not None and o.started else None

    def noise(self, dt: float) -> np.ndarray:
        """The random walks' variance over dt, per offset (0 for one not started)."""
        return self._walk * max(dt, 0.0)

    def start(self, name: str, x: np.ndarray, p: np.ndarray, source_yaw: float,
              variance: float, yaw_ahead: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """d = yaw - source yaw from the filter's state (module doc); ``yaw_ahead``: what the
        yaw turns between the filter's time and the source's stamp. New (x, P)."""
        o = self.sources[name]
        c = o.col
        x = x.copy()
        x[c] = wrap(x[YAW] + yaw_ahead - source_yaw)
        p = p.copy()
        p[c, :] = p[YAW, :]
        p[:, c] = p[:, YAW]
        p[c, c] = p[YAW, YAW] + variance
        self._started(o)
        return x, p

    def _started(self, o: Offset) -> None:
        o.started = True
        self._walk[o.col - self.first_col] = o.random_walk**2

    def fused(self, obs: OffsetObservation, t: float, x: np.ndarray, p: np.ndarray) -> None:
        """A yaw was fused through its offset: counted, and the offsets recorded."""
        self.sources[obs.source].fused += 1
        self.record(t, x, p)

    def record(self, t: float, x: np.ndarray, p: np.ndarray, last: bool = False) -> None:
        """Each started offset and its sigma, at most once per record_period (``last``: now,
        the run's final state)."""
        for o in self.sources.values():
            since = t - o.history[-1][0] if o.history else math.inf
            if not o.started or since <= 0.0 or (since < self.record_period and not last):
                continue
            o.history.append((t, math.degrees(wrap(x[o.col])),  # (d is wrapped nowhere else)
                              math.degrees(math.sqrt(max(p[o.col, o.col], 0.0)))))

    def summary(self) -> dict[str, Any]:
        """The run summary's alignment entries, as the graph's (graph/alignments.py)."""
        out: dict[str, Any] = {}
        for name, o in self.sources.items():
            entry: dict[str, Any] = {"sensor": name, "estimated": o.started,
                                     "observations": o.fused}
            if o.history:
                entry.update(yaw_offset_deg=o.history[-1][1],
                             yaw_offset_sigma_deg=o.history[-1][2],
                             history=[list(h) for h in o.history])
            out[name] = entry
        return out
