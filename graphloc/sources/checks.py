"""One message, prepared once: the checks every measurement passes before any estimator
sees it, shared by the offline Stream and the live ROS nodes, and the counts they keep.

A sensor's ``covariance`` in the configuration replaces the message's. Then each message is
validated field group by field group (IMU orientation, angular velocity, linear
acceleration; pose and twist; ...). A group with a non-finite value or covariance becomes
None (``nan_<group>``); covariances are repaired as robot_localization repairs them
(negative diagonal -> absolute value, diagonal < 1e-9 -> 1e-9), symmetrized when they are
not symmetric beyond rounding, and a group whose covariance is still not positive
semi-definite is dropped; variances above 1e9 pass but are counted (``covariance_absurd``).
A message with no usable group left is dropped (``no_usable_field``).

GNSS fixes below the sensor's ``min_fix_status`` are dropped (``no_fix``); the others get
``position`` in local ENU about the datum (the configured one, or the first valid fix).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graphloc.config import Config, Datum, Sensor
from graphloc.config.models import COVARIANCE_FLOOR
from graphloc.counts import Reason
from graphloc.geodetic import LocalTangentPlane
from graphloc.measurements import (
    Accel,
    Ackermann,
    Gnss,
    Imu,
    Measurement,
    Odometry,
    Pose,
    Twist,
)

# A variance above this (m^2, rad^2, ...) says "do not trust me": it passes (it weighs
# nothing) but is counted, since it usually marks a driver's placeholder or a corrupt field.
COVARIANCE_ABSURD = 1e9

# Field groups: (name, value fields, covariance field). Their order is the order of the
# variances in a sensor's covariance override (config.models.COVARIANCE_SIZES).
GROUPS: dict[type, tuple[tuple[str, tuple[str, ...], str], ...]] = {
    Imu: (
        ("orientation", ("orientation",), "orientation_covariance"),
        ("angular_velocity", ("angular_velocity",), "angular_velocity_covariance"),
        ("linear_acceleration", ("linear_acceleration",), "linear_acceleration_covariance"),
    ),
    Odometry: (
        ("pose", ("position", "orientation"), "pose_covariance"),
        ("twist", ("linear_velocity", "angular_velocity"), "twist_covariance"),
    ),
    Pose: (("pose", ("position", "orientation"), "covariance"),),
    Twist: (("twist", ("linear_velocity", "angular_velocity"), "covariance"),),
    Accel: (("accel", ("linear_acceleration", "angular_acceleration"), "covariance"),),
}


# The state fields (robot_localization's 15, by index) each field group can feed: a group
# the sensor fuses none of is repaired as usual but not reported (a twist-only odometry's
# all-zero pose covariance is no finding).
GROUP_FIELDS = {"orientation": range(3, 6), "angular_velocity": range(9, 12),
                "linear_acceleration": range(12, 15), "pose": range(0, 6),
                "twist": range(6, 12), "accel": range(12, 15)}


@dataclass
class SensorCounts:
    read: int = 0
    passed: int = 0
    dropped: dict[Reason, int] = field(default_factory=dict)  # messages not passed, by reason
    issues: dict[str, int] = field(default_factory=dict)  # finding -> count (may still pass)


@dataclass
class StreamReport:
    """Per sensor: messages read, passed, dropped by reason, and field-level findings.

    ``read == passed + sum(dropped.values())`` once the stream has been read to the end.
    """

    sensors: dict[str, SensorCounts] = field(default_factory=dict)

    LOG = "(log)"  # pseudo-sensor: damage of the log itself, one issue per description
    DROPS = "(drops)"  # pseudo-sensor: a drop window that withheld nothing, described

    def __getitem__(self, sensor: str) -> SensorCounts:
        return self.sensors.setdefault(sensor, SensorCounts())

    def drop(self, sensor: str, reason: Reason) -> None:
        d = self[sensor].dropped
        d[reason] = d.get(reason, 0) + 1

    def issue(self, sensor: str, finding: str) -> None:
        d = self[sensor].issues
        d[finding] = d.get(finding, 0) + 1

    def to_dict(self) -> dict[str, Any]:
        return {name: dataclasses.asdict(c) for name, c in sorted(self.sensors.items())}


# What a finding means to the user, and what to do about it (input_notes).
_FINDINGS = {
    "covariance_floored": "variances below 1e-9 raised to it, as robot_localization does "
                          "(a driver that reports none, e.g. a NavSatFix of covariance type "
                          "0): set the sensor's covariance",
    "covariance_negative": "negative variances taken by their absolute value",
    "covariance_absurd": "variances above 1e9, which weigh nothing (a driver's placeholder?)",
    "covariance_symmetrized": "an asymmetric covariance made symmetric",
    "covariance_not_psd": "a covariance not positive semi-definite: that part dropped",
}


def input_notes(report: dict[str, Any]) -> list[str]:
    """What the user should hear of their input, from ``StreamReport.to_dict()``: first the
    log's own damage as the source described it (``LOG``: a truncated bag read up to its
    cut), then each drop window that withheld nothing (``DROPS``), then one line per sensor
    whose messages the stream dropped (other than withheld by a drop window) or repaired.
    Nothing for a clean log."""
    pseudo = (StreamReport.LOG, StreamReport.DROPS)
    out = [line for name in pseudo for line in report.get(name, {}).get("issues", {})]
    for name, c in report.items():
        if name in pseudo:
            continue
        dropped = {r: n for r, n in c.get("dropped", {}).items()
                   if r not in (Reason.WITHHELD, "interpolated")}  # (KITTI's: its own line)
        parts = [f"{n} dropped ({reason})" for reason, n in dropped.items()]
        for finding, n in c.get("issues", {}).items():
            why = _FINDINGS.get(finding) or (
                "non-finite values: that part dropped" if finding.startswith("nan_") else
                "an invalid quaternion: the orientation dropped"
                if finding.startswith("invalid_orientation") else finding)
            parts.append(f"{n} {finding}: {why}")
        if parts:
            out.append(f"{name}: of {c.get('read', 0)} messages, " + "; ".join(parts))
    return out


def _repair_variances(v: np.ndarray, findings: list[str]) -> np.ndarray:
    """Variances the robot_localization way: negative ones by their absolute value, tiny
    ones floored at COVARIANCE_FLOOR (a new array; counts what it changed)."""
    v = np.array(v, dtype=float)
    if (v < 0).any():
        findings.append("covariance_negative")
        v = np.abs(v)
    if (v < COVARIANCE_FLOOR).any():
        findings.append("covariance_floored")
        v = np.maximum(v, COVARIANCE_FLOOR)
    return v


def _repair_covariance(cov: np.ndarray, findings: list[str]) -> np.ndarray | None:
    """A finite covariance repaired the robot_localization way, or None if it is unusable."""
    d = cov.diagonal()
    if np.abs(d).max() > COVARIANCE_ABSURD:
        findings.append("covariance_absurd")
    if d.min() >= COVARIANCE_FLOOR and np.count_nonzero(cov) == np.count_nonzero(d):
        return cov  # the common case: a proper diagonal covariance, nothing to repair
    cov = np.array(cov, dtype=float)
    scale = max(1.0, float(np.abs(cov).max()))
    if np.abs(cov - cov.T).max() > 1e-9 * scale:
        findings.append("covariance_symmetrized")
    cov = 0.5 * (cov + cov.T)  # exact symmetry, also for rounding-level asymmetry
    diag = _repair_variances(np.diag(cov), findings)
    np.fill_diagonal(cov, diag)
    off = cov - np.diag(diag)
    # A diagonal matrix with a positive diagonal is positive definite; only check the rest.
    if off.any() and np.linalg.eigvalsh(cov).min() < -1e-9 * scale:
        findings.append("covariance_not_psd")
        return None
    return cov


def _override(m: Measurement, sensor: Sensor) -> Measurement:
    """The sensor's configured variances instead of the message's covariances."""
    c = sensor.covariance
    if c is None:
        return m
    if isinstance(m, Gnss):
        return dataclasses.replace(m, covariance=np.diag(c[:3]))
    if isinstance(m, Ackermann):
        return dataclasses.replace(m, speed_variance=c[0], steering_variance=c[1])
    changes: dict[str, Any] = {}
    i = 0
    for _, values, cov_field in GROUPS[type(m)]:
        cov = getattr(m, cov_field)
        n = 3 if isinstance(m, Imu) else 6
        if getattr(m, values[0]) is not None or cov is not None:
            changes[cov_field] = np.diag(c[i:i + n])
        i += n
    return dataclasses.replace(m, **changes)


def _finite(*values: Any) -> bool:
    return all(v is not None and bool(np.isfinite(v).all()) for v in values)


def validate(m: Measurement, findings: list[str],
             fuse: tuple[bool, ...] | None = None) -> Measurement | None:
    """Field groups checked one by one (see the module doc); None if nothing usable is left.
    ``fuse``: the sensor's 15-field mask; findings in groups it does not fuse are not
    reported (the group is still checked and repaired).

    GNSS position in ENU is not filled here (the Stream knows the datum)."""
    if isinstance(m, Gnss):
        have = m.position if m.position is not None else (m.latitude, m.longitude, m.altitude)
        if not _finite(have, m.covariance):
            findings.append("nan_position")
            return None
        cov = _repair_covariance(m.covariance, findings)
        return None if cov is None else dataclasses.replace(m, covariance=cov)
    if isinstance(m, Ackermann):
        if not _finite(m.speed, m.steering_angle, m.speed_variance, m.steering_variance):
            findings.append("nan_drive")
            return None
        v = np.array([m.speed_variance, m.steering_variance])
        if np.abs(v).max() > COVARIANCE_ABSURD:
            findings.append("covariance_absurd")
        v = _repair_variances(v, findings)
        return dataclasses.replace(m, speed_variance=float(v[0]), steering_variance=float(v[1]))

    changes: dict[str, Any] = {}
    usable = 0
    for group, values, cov_field in GROUPS[type(m)]:
        vals = [getattr(m, f) for f in values]
        cov = getattr(m, cov_field)
        if all(v is None for v in vals) and cov is None:
            continue  # not provided (e.g. an IMU without orientation)
        ok = _finite(*vals, cov)
        if not ok:
            findings.append(f"nan_{group}")
        else:
            fused = fuse is None or any(fuse[i] for i in GROUP_FIELDS[group])
            cov = _repair_covariance(cov, findings if fused else [])
            ok = cov is not None
        if ok and "orientation" in values:
            q = np.asarray(m.orientation, dtype=float)  # type: ignore[union-attr]
            norm = math.hypot(*q)  # no overflow for huge (corrupt) components
            # An all-zero quaternion is "no orientation" for some drivers.
            if not 1e-6 < norm < math.inf:
                findings.append(f"invalid_orientation_{group}")
                ok = False
            else:
                changes["orientation"] = q / norm
        if ok:
            changes[cov_field] = cov
            usable += 1
        else:
            changes.update({f: None for f in values})
            changes[cov_field] = None
    if usable == 0:
        return None
    return dataclasses.replace(m, **changes)


class MessageChecks:
    """The per-message half of the stream, shared with the live ROS node: the sensor's
    covariance override, the fix status, field validation, and GNSS positions in local ENU
    about the datum (the configured one, or the first valid fix). Counts go to ``report``.
    """

    def __init__(self, config: Config, report: StreamReport):
        self.sensors = {s.name: s for s in config.sensors}
        self.report = report
        self.datum: Datum | None = config.datum
        self._ltp = LocalTangentPlane(self.datum) if self.datum is not None else None

    def __call__(self, m: Measurement) -> Measurement | None:
        sensor = self.sensors[m.sensor]
        # A receiver without a fix often publishes NaN positions: that is "no fix",
        # not a corrupt field, so the status is checked first.
        if isinstance(m, Gnss) and int(m.status) < sensor.min_fix_status:
            self.report.drop(m.sensor, Reason.NO_FIX)
            return None
        findings: list[str] = []
        out = validate(_override(m, sensor), findings, sensor.fuse)
        for f in findings:
            self.report.issue(m.sensor, f)
        if out is None:
            self.report.drop(m.sensor, Reason.NO_USABLE_FIELD)
            return None
        if isinstance(out, Gnss) and out.position is None:
            if self._ltp is None:
                self.datum = Datum(latitude=out.latitude, longitude=out.longitude,
                                   altitude=out.altitude)
                self._ltp = LocalTangentPlane(self.datum)
            out = dataclasses.replace(
                out, position=self._ltp.to_enu(out.latitude, out.longitude, out.altitude))
        return out
