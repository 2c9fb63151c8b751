"""What became of each sensor's measurements, in one shape for both estimator families, and
the one set of reasons a measurement is not used: the stream's, the live nodes' and the
estimators'. The EKF's and the smoother's summary.json can then be compared field by field.

An estimator's summary has, for every estimator::

    estimator   its name
    sensors     per sensor: SensorFusion.to_dict(), then the family's own counts
    alignment   heading offsets of yaw sources to ENU (graphloc.alignment)
    warnings    what the innovations say about the configured noise (diagnostics)

and beside them what only that family has (the EKF's ticks and timeouts, the graph's
keyframes, factors, solver recoveries and keyframe update latency).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any


class Reason(StrEnum):
    """Why a measurement, or one part of it, was not used. A ``str``: JSON writes the value."""

    # The stream's (sources/): not passed to any estimator
    NO_FIX = "no_fix"  # a GNSS status below the sensor's min_fix_status
    NO_USABLE_FIELD = "no_usable_field"  # every field group NaN, or its covariance unusable
    NAN_STAMP = "nan_stamp"
    DUPLICATE = "duplicate"  # the same stamp and sensor again
    BACKWARDS = "backwards"  # stamped before the sensor's previous message
    LATE = "late"  # arrived after the reorder window had passed its stamp
    FUTURE_STAMP = "future_stamp"  # stamped far past the log's end
    WITHHELD = "withheld"  # in a configured drop window (kept as a reference)
    # The live nodes' (ros/)
    UNREADABLE = "unreadable"  # the message could not be converted
    WRONG_TYPE = "wrong_type"
    NO_TRANSFORM = "no_transform"  # its frame is not (yet) connected to base_link
    ESTIMATOR_ERROR = "estimator_error"
    OFF_CLOCK = "off_ros_clock"  # stamped hours from ROS time (a bag played without sim time)
    # An estimator's
    UNKNOWN_SENSOR = "unknown_sensor"  # no sensor of that name is configured
    UNSUPPORTED_KIND = "unsupported_kind"  # the estimator has no model for this kind
    NOTHING_FUSED = "nothing_fused"  # the message has none of the fields the sensor fuses
    OLDER_THAN_PREVIOUS = "older_than_previous"  # robot_localization: a topic's order
    OLDER_THAN_KEYFRAME = "older_than_last_keyframe"  # the graph cannot insert into the past
    POSE_MISSING = "pose_missing"  # the sensor fuses pose fields the message lacks
    TWIST_MISSING = "twist_missing"
    ACCELERATION_MISSING = "acceleration_missing"
    ORIENTATION_MISSING = "orientation_missing"
    ANGULAR_VELOCITY_MISSING = "angular_velocity_missing"
    LINEAR_ACCELERATION_MISSING = "linear_acceleration_missing"
    YAW_BEFORE_ALIGNMENT = "yaw_before_alignment"  # the IMU's yaw offset is not known yet
    DIFFERENTIAL_FIRST = "differential_first"  # a differential pose needs a previous one
    DIFFERENTIAL_ZERO_DT = "differential_zero_dt"


@dataclass(slots=True)
class SensorFusion:
    """One sensor's measurements in one estimator: received, fused (by part: a message can
    feed several, e.g. an odometry's pose and twist), turned away by the gate, skipped."""

    messages: int = 0  # measurements handed to the estimator
    fused_by_part: dict[str, int] = field(default_factory=dict)
    rejected_by_gate: int = 0  # parts the gate (a Mahalanobis threshold) turned away
    let_in_after_gate_rejected_all: int = 0  # parts let in after too long a run of rejections
    skipped: dict[Reason, int] = field(default_factory=dict)
    events: dict[str, int] = field(default_factory=dict)  # the family's own counts

    def note(self, event: str) -> None:
        self.events[event] = self.events.get(event, 0) + 1

    def fuse(self, part: str, n: int = 1) -> None:
        self.fused_by_part[part] = self.fused_by_part.get(part, 0) + n

    def skip(self, reason: Reason) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1

    @property
    def fused(self) -> int:
        return sum(self.fused_by_part.values())

    def to_dict(self) -> dict[str, Any]:
        return {"messages": self.messages, "fused": self.fused,
                "fused_by_part": dict(self.fused_by_part),
                "rejected_by_gate": self.rejected_by_gate,
                "let_in_after_gate_rejected_all": self.let_in_after_gate_rejected_all,
                "skipped": {str(k): v for k, v in sorted(self.skipped.items())},
                **self.events}
