"""ROS time and tf for the ROS 2 node, kept as rclcpp and tf2 keep them, without rcl.

ROS time is the wall clock, or under ``use_sim_time`` the newest /clock (0 until the first
one, as rclcpp's time source): the node's timer runs on it, so a bag played at 8x ticks the
filter 8x as often, as ekf_node's timer would. tf is the newest transform of each edge:
the node only ever asks for the latest (tf2's Time(0)).
"""

from __future__ import annotations

import threading
import time
from typing import Any

from graphloc.errors import ConfigError
from graphloc.frames import FrameTree, Transform
from graphloc.ros.convert import transform_from_msg


class RosClock:
    """ROS time: the wall clock, or the newest /clock (0 until one arrives, as rclcpp)."""

    def __init__(self, sim: bool):
        self.sim = sim
        self._sim_now = 0.0
        self.wake_at = 0.0  # the timer's next expiry: /clock wakes it only then
        self.changed = threading.Condition()

    def now(self) -> float:
        return self._sim_now if self.sim else time.time()

    def set(self, t: float) -> None:
        self._sim_now = t
        if t >= self.wake_at or t < self.wake_at - 1.0:  # due, or time jumped back
            with self.changed:
                self.changed.notify_all()

    def wait(self, until: float, timeout: float) -> None:
        """Until ROS time reaches ``until`` (or ``timeout`` s of wall time, or a poke)."""
        with self.changed:
            if not self.sim:
                self.changed.wait(max(0.0, min(until - time.time(), timeout)))
                return
            self.wake_at = until
            if self._sim_now < until:
                self.changed.wait(timeout)

    def poke(self) -> None:
        """Wake a waiter now (a message arrived that a node fuses at once)."""
        with self.changed:
            self.changed.notify_all()


class TfBuffer:
    """The newest transform of each tf edge (live lookups are 'latest', as Time(0))."""

    def __init__(self) -> None:
        self._tree = FrameTree()
        self._lock = threading.Lock()

    def add(self, msg: Any) -> None:
        with self._lock:
            for ts in msg.transforms:
                self._tree.add(ts.header.frame_id, ts.child_frame_id,
                               transform_from_msg(ts.transform))

    def lookup(self, target: str, source: str) -> Transform | None:
        with self._lock:
            try:
                return self._tree.lookup(target, source)
            except ConfigError:
                return None
