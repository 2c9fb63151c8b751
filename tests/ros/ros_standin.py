"""A trivial estimator for the node's own tests: dead reckoning, IMU attitude + wheel speed.

Orientation is the latest IMU orientation turned into base_link (world <- imu * imu <- base);
position integrates the odometry's forward/lateral velocity along it. It is what the husky
EKF mostly does, so it also gives a rough expectation for the bag test; it satisfies the
graphloc.estimator.Estimator protocol and needs nothing but the FrameTree.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from graphloc.config import Config
from graphloc.frames import FrameTree, matrix_to_quat, quat_to_matrix
from graphloc.measurements import Imu, Measurement, Odometry
from graphloc.trajectory import State, Trajectory


class DeadReckoning:
    name = "dead_reckoning"

    def __init__(self, config: Config, frames: FrameTree):
        self.base = config.frames.base_link_frame
        self.frames = frames
        self.t: float | None = None
        self.r = np.eye(3)
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.w = np.zeros(3)
        self.count: dict[str, int] = {}
        self.states: list[State] = []

    def process(self, m: Measurement) -> State | None:
        self.count[m.sensor] = self.count.get(m.sensor, 0) + 1
        if self.t is not None:
            self.p = self.p + self.r @ self.v * max(0.0, m.t - self.t)
        self.t = m.t
        if isinstance(m, Imu) and m.orientation is not None:
            base_imu = self.frames.lookup(self.base, m.frame_id)
            self.r = quat_to_matrix(m.orientation) @ base_imu.rotation.T
        elif isinstance(m, Odometry) and m.linear_velocity is not None:
            self.v = m.linear_velocity.copy()
            self.w = m.angular_velocity.copy()
        state = self.estimate()
        self.states.append(state)
        return state

    def estimate(self) -> State | None:
        if self.t is None:
            return None
        return State(self.t, self.p.copy(), matrix_to_quat(self.r), self.v.copy(),
                     self.w.copy())

    def finish(self) -> Trajectory:
        return Trajectory.from_states(self.states)

    def summary(self) -> dict[str, Any]:
        return {"processed": dict(self.count)}


def factory(config: Config, frames: FrameTree) -> DeadReckoning:
    return DeadReckoning(config, frames)
