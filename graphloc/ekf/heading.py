"""The EKF's heading where a GNSS receiver makes the world ENU (graphloc's, not ekf_node's).

robot_localization leaves this to navsat_transform: one yaw offset, fixed at start-up from
the IMU and a magnetic declination the user looks up, and a filter that starts heading east
with a 1e-9 variance when nothing says otherwise. Here, per aligned source (an IMU, a pose
or odometry source: alignment.aligned_sources), the offset of its yaw reference to ENU is
an augmented state of the filter, a random walk (yaw_offset.py), and the source's yaw
measures yaw - offset. Until the offset is known its yaw is not fused (roll, pitch and
rates are). An aligned pose's position goes in as its change (sensor_pose).

Until something tells the heading (an aligned IMU with a prior offset, a pose or odometry
yaw), the filter's yaw is made up: the node publishes nothing and says so in the summary.
The direction of travel that the fixes trace (alignment.track_heading) then tells it: the
first track sets the yaw, its variance and the horizontal position (correlations cleared).
Each aligned source's offset without a prior starts at its first yaw after a track, as the
filter's yaw minus it; the filter estimates it from there (the fixes observe the yaw through
the motion).

``HeadingAligner`` keeps the track; ``HeadingSteps`` is the node's side (a part of
FilterNode): each message feeds the aligner before it is queued, and, once the heading is
known, a fix the gate would reject makes no track.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from graphloc.alignment import Track, aligned_sources, track_heading, wrap
from graphloc.config import Config
from graphloc.ekf.filter import FLOOR
from graphloc.ekf.state import VX, VYAW, YAW
from graphloc.measurements import Gnss, Measurement

if TYPE_CHECKING:
    from graphloc.ekf.filter import Filter
    from graphloc.ekf.sensors import SensorModels


class HeadingAligner:
    def __init__(self, config: Config, baseline: float):
        self.baseline = baseline
        gnss = [s for s in config.sensors if s.kind == "gnss"]
        self.active = bool(gnss)
        aligned = {s.name for s in aligned_sources(config)}
        heading_sources = 0
        for s in config.sensors:
            if "yaw" not in s.fused or s.kind not in ("imu", "pose", "odometry") \
                    or s.differential:
                continue
            # an aligned source tells the heading once its offset is known
            heading_sources += s.yaw_offset is not None if s.name in aligned else 1
        # Nothing to wait for without GNSS (the world is the odometry frame), or with a
        # heading source whose reference is known.
        self.heading_known = not self.active or heading_sources > 0
        self.fixes: deque[tuple[float, np.ndarray, float]] = deque(maxlen=60)
        self._last_used: np.ndarray | None = None
        self.tracks = 0

    def on_fix(self, t: float, position: np.ndarray, cov: np.ndarray, reversing: bool,
               lever_velocity: np.ndarray | None = None) -> Track | None:
        """A fix: the track, when the vehicle has moved a baseline since the last one used.
        ``lever_velocity``: the antenna's world velocity relative to base_link's (w x arm,
        turned into the world), taken off the track's: in a turn an antenna ahead of the
        rear axle moves sideways too."""
        self.fixes.append((t, np.asarray(position, float),
                           math.sqrt(max(0.5 * (cov[0, 0] + cov[1, 1]), 1e-6))))
        if self._last_used is not None and \
                np.linalg.norm(position[:2] - self._last_used[:2]) < self.baseline:
            return None
        track = track_heading(list(self.fixes), self.baseline)
        if track is None:
            return None
        self._last_used = np.asarray(position, float)
        self.tracks += 1
        v = track.velocity[:2] if lever_velocity is None else \
            track.velocity[:2] - lever_velocity[:2]
        yaw = math.atan2(v[1], v[0])
        yaw = wrap(yaw + math.pi) if reversing else yaw
        return Track(track.t, yaw, track.yaw_sigma, track.velocity, track.position,
                     track.inliers, track.outliers)


class HeadingSteps:
    """FilterNode's side of the alignment (a part of that class: node.py): each message
    feeds the aligner before it is queued."""

    # The host's (FilterNode, node.py): what this part of it uses
    config: Config
    filter: Filter
    heading: HeadingAligner
    models: SensorModels

    def _align(self, m: Measurement) -> None:
        """Heading alignment (module doc), before m's parts are made: a fix feeds the
        track, which sets the yaw the first time."""
        h = self.heading
        if type(m) is Gnss and not (h.heading_known and h.tracks):
            # (once a track has told the heading, and started what offsets wait for one,
            # later tracks would feed nothing)
            f = self.filter
            # The gate will reject it: no track through a jump. (Not while the heading is made
            # up: the position then is dead reckoning on a made-up yaw, and the track's own
            # fit leaves outliers out. After a long GNSS silence it had drifted so far that
            # no fix passed, and the heading was never found: tests/faults, 120 s silence.)
            if f.initialized and h.heading_known and not self._passes_gate(m):
                return
            arm = self._antenna_arm(m)
            w, c, s = f.x[VX + 5], math.cos(f.x[YAW]), math.sin(f.x[YAW])
            lever = (-w * arm[1], w * arm[0])  # w x arm (yaw rate only), base_link
            track = h.on_fix(m.t, m.local_position(), m.covariance, bool(f.x[VX] < 0.0),
                             np.array([c * lever[0] - s * lever[1], s * lever[0] + c * lever[1]]))
            if track is not None and not h.heading_known and f.initialized:
                # The heading is known at last: yaw, and the horizontal position the filter
                # reached with a made-up one, start again from the track (its newest fix,
                # smoothed; base_link a lever arm behind the antenna).
                f.reset_state(YAW, track.yaw, max(track.yaw_sigma, 0.05) ** 2)
                arm = self._antenna_arm(m)
                c, s = math.cos(track.yaw), math.sin(track.yaw)
                base = track.position[:2] - np.array([c * arm[0] - s * arm[1],
                                                      s * arm[0] + c * arm[1]])
                for i in (0, 1):
                    f.reset_state(i, float(base[i]), float(m.covariance[i, i]))
                f.restart_biases(m.sensor, m.covariance)
                h.heading_known = True

    def _start_offset(self, m: Measurement) -> None:
        """After m's parts are made: an aligned source's first yaw since a track told the
        heading starts its offset, as the filter's yaw (moved on to m's stamp) minus it
        (yaw_offset.YawOffsets.start). That yaw itself was not fused: the next one is."""
        f, h = self.filter, self.heading
        offsets = f.offsets
        if offsets is None or m.sensor not in offsets.sources \
                or offsets.column(m.sensor) is not None:
            return
        seen = self.models.source_yaw.get(m.sensor)
        if not (h.heading_known and h.tracks and f.initialized) or seen is None \
                or seen[0] != m.t:
            return
        ahead = float(f.x[VYAW]) * max(m.t - f.time, 0.0)
        variance = max(abs(seen[2]), FLOOR)  # robot_localization's floors, as correct()'s
        f.x, f.P = offsets.start(m.sensor, f.x, f.P, seen[1], variance, ahead)

    def _antenna_arm(self, m: Gnss) -> np.ndarray:
        return self.models.mounts.lever_arm(self.config.sensor(m.sensor), m.frame_id)

    def _passes_gate(self, m: Gnss) -> bool:
        """The fix's horizontal position against the filter's, moved on to its stamp, as the
        sensor's gate will judge it at the tick (lever arm left out: a heading aid): plus
        the receiver's bias, with the fix's white share, where it has bias states."""
        threshold = self.config.sensor(m.sensor).pose_rejection_threshold
        if not math.isfinite(threshold):
            return True
        x, p = self.filter.x, self.filter.P
        dt = max(m.t - self.filter.time, 0.0)
        c, s = math.cos(x[YAW]), math.sin(x[YAW])
        vx, vy = x[VX], x[VX + 1]
        d = m.local_position()[:2] - (
            x[:2] + dt * np.array([c * vx - s * vy, s * vx + c * vy]))
        cov = p[:2, :2] + m.covariance[:2, :2]
        biases = self.filter.biases
        rc = None if biases is None else biases.receivers.get(m.sensor)
        if rc is not None and rc.model is not None and rc.stationary is not None:
            b = rc.cols[:2]  # the antenna at p + b: var(p + b), and the white share
            d = d - x[b]
            pb = p[:2].take(b, 1)  # cov(p, b)
            cov = (p[:2, :2] + p[np.ix_(b, b)] + pb + pb.T
                   + (1.0 - rc.model.bias_fraction) * m.covariance[:2, :2])
        return float(d @ np.linalg.solve(cov, d)) <= threshold * threshold

