"""Estimated states and trajectories, and their TUM and CSV files.

A ``State`` is one estimate the way nav_msgs/Odometry carries it: the pose of base_link in
the world frame, the twist in base_link, covariances in ROS order. A ``Trajectory`` holds
many states as numpy arrays (one row per state) for evaluation and plotting.
``extrapolated`` carries a state forward at its own twist (a node's predict_to_current_time).

TUM files (``t x y z qx qy qz qw``, space separated) are what evo reads. The CSV adds the
velocities and the diagonal of the pose covariance.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphloc.errors import LogError
from graphloc.frames import matrix_to_quat, quat_to_matrix

CSV_COLUMNS = (
    "t,x,y,z,qx,qy,qz,qw,vx,vy,vz,wx,wy,wz,"
    "var_x,var_y,var_z,var_roll,var_pitch,var_yaw"
).split(",")


@dataclass(frozen=True, slots=True)
class State:
    """One estimate of base_link at time ``t``.

    position: (3,) in the world frame (m); orientation: (4,) world <- base_link, (x, y, z, w);
    linear_velocity, angular_velocity: (3,) in base_link; pose_covariance: 6x6 over
    (x, y, z, roll, pitch, yaw), position in the world frame; twist_covariance: 6x6 over
    (vx, vy, vz, wx, wy, wz) in base_link. Covariances are None where an estimator has none.
    """

    t: float
    position: np.ndarray
    orientation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    pose_covariance: np.ndarray | None = None
    twist_covariance: np.ndarray | None = None


@dataclass(slots=True)
class Trajectory:
    """States as arrays: t (N,), position (N, 3), orientation (N, 4) xyzw, and the rest."""

    t: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    pose_covariance: np.ndarray | None = None  # (N, 6, 6)

    @classmethod
    def empty(cls) -> Trajectory:
        z3 = np.zeros((0, 3))
        return cls(np.zeros(0), z3, np.zeros((0, 4)), z3.copy(), z3.copy(), None)

    @classmethod
    def from_states(cls, states: Iterable[State]) -> Trajectory:
        states = list(states)
        if not states:
            return cls.empty()
        covs = [s.pose_covariance for s in states]
        cov = None if any(c is None for c in covs) else np.stack(covs)  # type: ignore[arg-type]
        return cls(
            t=np.array([s.t for s in states], dtype=float),
            position=np.stack([s.position for s in states]).astype(float),
            orientation=np.stack([s.orientation for s in states]).astype(float),
            linear_velocity=np.stack([s.linear_velocity for s in states]).astype(float),
            angular_velocity=np.stack([s.angular_velocity for s in states]).astype(float),
            pose_covariance=cov,
        )

    def __len__(self) -> int:
        return len(self.t)

    def state(self, i: int) -> State:
        return State(
            t=float(self.t[i]),
            position=self.position[i],
            orientation=self.orientation[i],
            linear_velocity=self.linear_velocity[i],
            angular_velocity=self.angular_velocity[i],
            pose_covariance=None if self.pose_covariance is None else self.pose_covariance[i],
        )

    def slice(self, index: np.ndarray | slice) -> Trajectory:
        """The states selected by a boolean mask, index array or slice."""
        return Trajectory(
            self.t[index],
            self.position[index],
            self.orientation[index],
            self.linear_velocity[index],
            self.angular_velocity[index],
            None if self.pose_covariance is None else self.pose_covariance[index],
        )


class TrajectoryFile(Trajectory):
    """A trajectory CSV written by graphloc, read when first used: a long run's online
    states, which ``run_estimator(keep_states=False)`` does not keep in memory."""

    __slots__ = ("path",)

    def __init__(self, path: str | Path):  # the fields stay unset until first asked for
        self.path = Path(path)

    def __getattr__(self, name: str) -> object:
        # Called only for an unset slot: read the file once, then answer.
        if name not in Trajectory.__slots__:
            raise AttributeError(name)
        loaded = read_csv(self.path)
        for f in Trajectory.__slots__:
            object.__setattr__(self, f, getattr(loaded, f))
        return getattr(self, name)


def extrapolated(state: State, t: float) -> State:
    """``state`` carried forward to ``t`` at its own body twist, held constant: what
    robot_localization's ``predict_to_current_time`` publishes. R' = R exp([w] dt) and
    p' = p + R v dt: first order in dt for the position, whose next term (the arc's,
    w v dt^2 / 2) is under a millimetre over the tens of milliseconds a node predicts
    ahead. The pose covariance grows by the twist's over dt (where the state has one;
    roll, pitch and yaw by the body rates', as for small roll and pitch): first order, with
    no process noise and no cross terms, so less than ekf_node's predict adds. A ``t``
    not after the state's (or not finite) returns the state as it is."""
    dt = t - state.t
    if not (dt > 0.0 and math.isfinite(dt)):
        return state
    r = quat_to_matrix(state.orientation)
    w = np.asarray(state.angular_velocity, dtype=float) * dt
    angle = float(np.linalg.norm(w))
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    turn = np.eye(3) if angle < 1e-12 else np.eye(3) + math.sin(angle) / angle * k \
        + (1.0 - math.cos(angle)) / angle**2 * (k @ k)  # Rodrigues
    cov = state.pose_covariance
    if cov is not None and state.twist_covariance is not None:
        tw = np.asarray(state.twist_covariance, dtype=float)
        cov = np.array(cov, dtype=float)
        cov[:3, :3] += r @ tw[:3, :3] @ r.T * dt**2
        cov[3:, 3:] += tw[3:, 3:] * dt**2
    return State(t, np.asarray(state.position) + r @ np.asarray(state.linear_velocity) * dt,
                 matrix_to_quat(r @ turn), state.linear_velocity, state.angular_velocity, cov,
                 state.twist_covariance)


def tum_line(state: State) -> str:
    """One TUM row: ``t x y z qx qy qz qw``."""
    values = [state.t, *state.position, *state.orientation]
    return " ".join(f"{v:.9f}" if i == 0 else f"{v:.6f}" for i, v in enumerate(values)) + "\n"


def csv_line(state: State) -> str:
    cov = state.pose_covariance
    variances = np.full(6, np.nan) if cov is None else np.diag(cov)
    values = [
        state.t,
        *state.position,
        *state.orientation,
        *state.linear_velocity,
        *state.angular_velocity,
        *variances,
    ]
    return ",".join(f"{v:.9f}" if i == 0 else f"{v:.10g}" for i, v in enumerate(values)) + "\n"


class TrajectoryWriter:
    """Writes a TUM and a CSV file state by state, so a long run never gathers them in memory.

    Each row is flushed as it is written: a run that stops early leaves complete files.
    """

    def __init__(self, tum_path: Path | None, csv_path: Path | None):
        self._tum = None if tum_path is None else open(tum_path, "w", encoding="utf-8")  # noqa: SIM115
        self._csv = None if csv_path is None else open(csv_path, "w", encoding="utf-8")  # noqa: SIM115
        if self._tum:
            self._tum.write("# t x y z qx qy qz qw\n")
        if self._csv:
            self._csv.write(",".join(CSV_COLUMNS) + "\n")
        self.count = 0
        self.last: State | None = None  # the newest state written

    def write(self, state: State) -> None:
        self.last = state
        if self._tum:
            self._tum.write(tum_line(state))
            self._tum.flush()
        if self._csv:
            self._csv.write(csv_line(state))
            self._csv.flush()
        self.count += 1

    def close(self) -> None:
        for f in (self._tum, self._csv):
            if f:
                f.close()

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_tum(path: str | Path, trajectory: Trajectory | Sequence[State]) -> None:
    states = trajectory if not isinstance(trajectory, Trajectory) else (
        trajectory.state(i) for i in range(len(trajectory))
    )
    with TrajectoryWriter(Path(path), None) as w:
        for s in states:
            w.write(s)


def write_csv(path: str | Path, trajectory: Trajectory | Sequence[State]) -> None:
    states = trajectory if not isinstance(trajectory, Trajectory) else (
        trajectory.state(i) for i in range(len(trajectory))
    )
    with TrajectoryWriter(None, Path(path)) as w:
        for s in states:
            w.write(s)


def _has_rows(path: Path, header: str) -> bool:
    """Does the file hold a data row (not only its header or comments)? An empty run
    writes such a file, and numpy warns on it."""
    with open(path, encoding="utf-8") as f:
        return any(line.strip() and not line.startswith(header) for line in f)


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM file (comments with #). Velocities are unknown and set to zero."""
    path = Path(path)
    if path.is_file() and not _has_rows(path, "#"):
        return Trajectory.empty()
    try:
        data = np.loadtxt(path, comments="#", ndmin=2)
    except (OSError, ValueError) as exc:
        raise LogError(f"cannot read TUM trajectory: {exc}", path) from None
    if data.size == 0:
        return Trajectory.empty()
    if data.shape[1] != 8:
        raise LogError(f"a TUM row has 8 columns, found {data.shape[1]}", path)
    return _poses(data)


def _poses(data: np.ndarray) -> Trajectory:
    """Rows of t x y z qx qy qz qw: poses, their velocities unknown (zero)."""
    z3 = np.zeros((len(data), 3))
    return Trajectory(data[:, 0], data[:, 1:4], data[:, 4:8], z3, z3.copy(), None)


def read_csv(path: str | Path) -> Trajectory:
    """Read a trajectory CSV written by graphloc (pose covariance: diagonal only), or one
    of its first 8 columns alone (t,x,y,z,qx,qy,qz,qw: poses, velocities unknown, zero)."""
    path = Path(path)
    if path.is_file() and not _has_rows(path, "t,"):
        return Trajectory.empty()
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        raise LogError(f"cannot read trajectory CSV: {exc}", path) from None
    if data.size == 0:
        return Trajectory.empty()
    if data.shape[1] == 8:  # t,x,y,z,qx,qy,qz,qw: the TUM columns, comma-separated
        return _poses(data)
    if data.shape[1] != len(CSV_COLUMNS):
        raise LogError(f"a trajectory CSV has the {len(CSV_COLUMNS)} columns graphloc writes "
                       f"({','.join(CSV_COLUMNS[:8])},...) or the first 8 of them, this one "
                       f"{data.shape[1]}", path)
    variances = data[:, 14:20]
    cov = None
    if np.all(np.isfinite(variances)):
        cov = np.zeros((len(data), 6, 6))
        cov[:, range(6), range(6)] = variances
    return Trajectory(data[:, 0], data[:, 1:4], data[:, 4:8], data[:, 8:11], data[:, 11:14], cov)
