"""The interface both estimator families satisfy, and the factory that builds them by name.

Every estimator is fed the same time-ordered measurements one at a time. ``process`` returns
the newest (online, filtered) estimate when the measurement produced one; ``finish`` is
called once after the stream and returns the final trajectory: smoothed for the smoothers
and ``ekf_rts``, the filtered history for the plain EKF and the UKF.
"""

from __future__ import annotations

from typing import Any, Protocol

from graphloc.config import Config
from graphloc.frames import FrameTree
from graphloc.measurements import Measurement
from graphloc.trajectory import State, Trajectory

ESTIMATORS = ("ekf", "ekf_rts", "ukf", "isam2", "fixed_lag", "batch", "batch_fixed_lag")
# Those whose finish() re-estimates the past: they write a smoothed trajectory too.
OFFLINE = ("ekf_rts", "isam2", "fixed_lag", "batch", "batch_fixed_lag")


class Estimator(Protocol):
    name: str

    def process(self, m: Measurement) -> State | None:
        """Fuse one measurement; the newest estimate if this produced one."""
        ...

    def estimate(self) -> State | None:
        """The newest estimate now (None before initialization)."""
        ...

    def finish(self) -> Trajectory:
        """After the last measurement: the smoothed (or, for a filter, the final) trajectory."""
        ...

    def summary(self) -> dict[str, Any]:
        """Counts for the run summary: fused, rejected and why, per sensor; recoveries."""
        ...


def make_estimator(name: str, config: Config, frames: FrameTree,
                   keep_history: bool = True) -> Estimator:
    """Build an estimator by name. GTSAM is imported only when a smoother is asked for.

    ``keep_history=False`` (a long log, with ``run_estimator(keep_states=False)``): the
    estimator keeps no online history of its own, only what its final answer needs; its
    ``trajectory()`` is then empty, and so is the plain EKF's ``finish()``."""
    if name in ("ekf", "ekf_rts"):
        from graphloc.ekf import Ekf

        return Ekf(config, frames, rts=(name == "ekf_rts"), keep_history=keep_history)
    if name == "ukf":
        from graphloc.ekf import Ukf

        return Ukf(config, frames, keep_history=keep_history)
    if name in ("isam2", "fixed_lag", "batch", "batch_fixed_lag"):
        from graphloc.graph import GraphSmoother

        return GraphSmoother(config, frames, backend=name, keep_history=keep_history)
    raise ValueError(f"unknown estimator '{name}'; choose from {', '.join(ESTIMATORS)}")
