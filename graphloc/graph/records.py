"""The records that travel between the smoother's parts: a keyframe, a factor, an update.

An update is what one call of the backend gets, in GTSAM's words: ``new_factors``,
``new_values`` and, for the fixed-lag smoothers, ``new_timestamps``. Each factor travels
with its kind (counted in the summary, and what recovery keeps or drops) and the keyframe
that owns it (kept with it for rebuilds while it is in the window).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import gtsam
import numpy as np

from graphloc.graph.factors import A, B, G, V, X
from graphloc.trajectory import State


class Kind(Enum):
    """What a factor is; the value is its name in ``summary()["factors"]``."""

    PRIOR = "prior"
    IMU = "imu"
    IMU_OUTAGE = "imu_outage"
    NONHOLONOMIC = "nonholonomic"
    ODOMETRY = "odometry"
    ACKERMANN = "ackermann"
    LINK = "link"
    ORIENTATION = "orientation"
    ALIGNED_ORIENTATION = "aligned orientation"
    ALIGNED_POSE = "aligned pose"
    ALIGNMENT = "alignment"
    ALIGNMENT_PRIOR = "alignment prior"
    PLANAR = "planar"
    POSE = "pose"
    GNSS = "gnss"
    GNSS_BIAS = "gnss bias"
    GNSS_BIAS_PRIOR = "gnss bias prior"
    GNSS_ANTENNA = "gnss antenna"
    GNSS_ARM_PRIOR = "gnss arm prior"


MOTION = {Kind.IMU, Kind.IMU_OUTAGE, Kind.ODOMETRY, Kind.ACKERMANN, Kind.LINK}  # chain keyframes
# The factors that define a GNSS receiver's states (bias, antenna, lever arm), not a fix.
GNSS_STATES = {Kind.GNSS_BIAS, Kind.GNSS_BIAS_PRIOR, Kind.GNSS_ANTENNA, Kind.GNSS_ARM_PRIOR}
# The factors that define a heading source's alignment states (its walk, its priors).
ALIGNMENT_STATES = {Kind.ALIGNMENT, Kind.ALIGNMENT_PRIOR}


@dataclass(frozen=True)
class NewFactor:
    kind: Kind
    factor: gtsam.NonlinearFactor
    # The keyframe that keeps it for rebuilds. None: an extra factor that belongs to no
    # keyframe (a test's fault): counted, never kept, and only in an update's first try.
    keyframe: int | None


@dataclass
class Keyframe:
    index: int
    t: float
    pose: gtsam.Pose3
    velocity: np.ndarray  # world frame (zeros without IMU)
    bias: gtsam.imuBias.ConstantBias
    omega: np.ndarray  # body angular velocity at the keyframe
    # source index -> world-from-source alignment at this keyframe (graphloc.alignment)
    alignment: dict[int, gtsam.Pose3] = field(default_factory=dict)
    # receiver index -> its GNSS bias (ENU m; the solver's G(j, i) holds minus it), and the
    # receivers with an antenna P(j, i) here, at keyframes with that receiver's fixes
    gnss_bias: dict[int, np.ndarray] = field(default_factory=dict)
    antenna: set[int] = field(default_factory=set)
    # GTSAM order, per key kind; None: a receiver's or an alignment's marginal not computed
    # (``covariances`` off), stored so that it counts as read
    covariances: dict[str, np.ndarray | None] = field(default_factory=dict)
    factors: list[NewFactor] = field(default_factory=list)
    state: State | None = None  # the online estimate, as returned

    def insert_into(self, values: gtsam.Values, stamps: dict, with_imu: bool) -> None:
        """The keyframe's estimate as the values (and fixed-lag stamps) of an update: a new
        keyframe's prediction, or a rebuild's last good estimate."""
        # Keywords name the overload: pybind otherwise tries GTSAM's ~45 insert overloads in
        # turn, 25 us a keyframe for a ConstantBias (the 44th) against 8 us.
        values.insert(X(self.index), pose3=self.pose)
        stamps[X(self.index)] = self.t
        if with_imu:
            values.insert(V(self.index), vector=self.velocity)
            values.insert(B(self.index), constant_bias=self.bias)
            stamps.update({V(self.index): self.t, B(self.index): self.t})
        for j, a in self.alignment.items():
            values.insert(A(j, self.index), pose3=a)
            stamps[A(j, self.index)] = self.t
        for j, b in self.gnss_bias.items():
            values.insert(G(j, self.index), point3=-b)  # the solver holds G = -b
            stamps[G(j, self.index)] = self.t


@dataclass
class Update:
    """One update of the backend: the new keyframe (None: factors for the last one)."""

    t: float
    keyframe: Keyframe | None
    new_factors: list[NewFactor] = field(default_factory=list)
    new_values: gtsam.Values = field(default_factory=gtsam.Values)
    new_timestamps: dict[int, float] = field(default_factory=dict)
    # Factors whose solver index is kept (provisional IMU factors, to be retired later);
    # factors the solver holds that this update removes, and those of new_factors that
    # replace them (a rebuilt window still holds the retired ones: its retry leaves these
    # out).
    watch: list[NewFactor] = field(default_factory=list)
    retire: list[NewFactor] = field(default_factory=list)
    replacements: list[NewFactor] = field(default_factory=list)

    def add(self, kind: Kind, factor: gtsam.NonlinearFactor, keyframe: int | None) -> None:
        self.new_factors.append(NewFactor(kind, factor, keyframe))


# A measurement's factor, built for the keyframe it lands on: (keyframe, the shift of the
# measured point back to it, the update) -> (kind, factor). It may add the variables it
# needs (a GNSS bias, an antenna) to the update first.
Build = Callable[[Keyframe, np.ndarray, Update], tuple[Kind, gtsam.NonlinearFactor]]
