"""Shared runs of the smoother on real data (module-scoped: one run serves many asserts)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphloc.config import Config, ImuNoise
from graphloc.graph import GraphSmoother
from graphloc.measurements import Gnss, Measurement
from graphloc.trajectory import State, Trajectory

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
RL = DATA / "robot_localization"

def with_imu_noise(config: Config, noise: ImuNoise, **graph) -> Config:
    sensors = tuple(s.model_copy(update={"imu_noise": noise}) if s.kind == "imu" else s
                    for s in config.sensors)
    return config.model_copy(update={"sensors": sensors,
                                     "graph": config.graph.model_copy(update=graph)})


def with_graph(config: Config, **graph) -> Config:
    return config.model_copy(update={"graph": config.graph.model_copy(update=graph)})


@dataclass
class Run:
    smoother: GraphSmoother
    online: Trajectory
    smoothed: Trajectory
    withheld: list[Gnss]
    fixes: list[Gnss]


def run(smoother: GraphSmoother, measurements: Iterable[Measurement],
        withhold: Callable[[Gnss], bool] = lambda f: False) -> Run:
    """Feed every measurement; GNSS fixes for which ``withhold`` is true are kept back."""
    online: list[State] = []
    withheld, fixes = [], []
    for m in measurements:
        if isinstance(m, Gnss):
            fixes.append(m)
            if withhold(m):
                withheld.append(m)
                continue
        s = smoother.process(m)
        if s is not None:
            online.append(s)
    return Run(smoother, Trajectory.from_states(online), smoother.finish(), withheld, fixes)


def position_at(traj: Trajectory, t: float) -> np.ndarray:
    return np.array([np.interp(t, traj.t, traj.position[:, k]) for k in range(3)])


def rmse_against(traj: Trajectory, fixes: list[Gnss], dims: int = 3) -> tuple[float, int]:
    """RMSE of the trajectory, interpolated at the fix stamps, against the fixes' positions."""
    inside = [f for f in fixes if traj.t[0] <= f.t <= traj.t[-1]]
    err = [np.linalg.norm((position_at(traj, f.t) - f.position)[:dims]) for f in inside]
    return float(np.sqrt(np.mean(np.square(err)))), len(inside)
