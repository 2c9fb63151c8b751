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


@dataclass
class Turn:
    """A turn of the KITTI drive, between two straight stretches (s after the first fix)."""

    start: float
    end: float
    gps: float   # heading change of the GPS track (deg)
    gyro: float  # the z gyro integrated over the same time (deg)


def kitti_dropouts() -> list[tuple[float, float]]:
    """The IMU file's interpolated stretches (s after the first fix), which the KITTI source
    drops: (last real sample before, first real sample after)."""
    from graphloc.sources import kitti

    d = kitti.data_dir()
    imu = np.loadtxt(d / kitti.IMU_FILE, skiprows=1)
    t0 = np.loadtxt(d / kitti.GPS_FILE, skiprows=1, delimiter=",")[0, 0]
    return [(float(imu[a - 1, 0] - t0), float(imu[b, 0] - t0))
            for a, b in kitti.stretches(kitti.interpolated(imu))]


def kitti_turns(min_turn: float = 20.0) -> list[Turn]:
    """Every turn of more than ``min_turn`` degrees, measured twice: by the GPS course on the
    straights either side, and by the z gyro (every row of the file, the interpolated ones
    too). Read from the raw files, without graphloc: an independent check of the data. The
    car is level within 2 degrees (mean specific force), so z gyro is yaw rate to 0.1 %;
    its bias (~1e-4 rad/s) adds < 0.1 degree over a turn."""
    from graphloc.sources import kitti

    d = kitti.data_dir()
    imu = np.loadtxt(d / kitti.IMU_FILE, skiprows=1)
    gps = np.loadtxt(d / kitti.GPS_FILE, skiprows=1, delimiter=",")
    t_imu, t_gps = imu[:, 0] - gps[0, 0], gps[:, 0] - gps[0, 0]
    dt = np.diff(t_imu, prepend=t_imu[0])
    dt[dt > 0.05] = 0.0  # the 1.9 s before the second sample
    yaw = np.cumsum(imu[:, 7] * dt)
    chord = np.diff(gps[:, 1:3], axis=0)
    t_mid = (t_gps[1:] + t_gps[:-1]) / 2
    speed = np.hypot(chord[:, 0], chord[:, 1]) / np.diff(t_gps)
    course = np.unwrap(np.arctan2(chord[:, 1], chord[:, 0]))
    # Straight: fast, and the course within 1.5 degrees of the chords either side.
    bend = np.abs(np.diff(course))
    level = np.radians(1.5)
    straight = (speed > 6) & np.r_[True, bend < level] & np.r_[bend < level, True]
    straight[[0, -1]] = False
    idx = np.flatnonzero(straight)
    gyro_yaw = np.interp(t_mid, t_imu, yaw)
    turns = []
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        gps_turn = np.degrees(course[b] - course[a])
        if abs(gps_turn) > min_turn:
            turns.append(Turn(float(t_mid[a]), float(t_mid[b]), float(gps_turn),
                              float(np.degrees(gyro_yaw[b] - gyro_yaw[a]))))
    return turns
