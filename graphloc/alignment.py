"""Heading from GNSS motion, and the yaw offset of a heading source's reference to ENU.

A GNSS receiver measures where the antenna is, not where the vehicle points; an IMU's (or
a pose source's) yaw is referenced to whatever its maker chose (magnetic north, its own
start-up heading, an odometry frame), often not ENU, and a magnetometer's reference wanders
near steel and motors. Both estimator families align such a source to the world (ENU,
when a GNSS receiver defines it) with an estimated offset, ENU yaw = source yaw + offset,
observed through the direction of travel that the fixes trace:

- ``track_heading``: the direction of travel from a consistent set of recent fixes. Fixes
  that do not fit a smooth path (a first fix 20 m off, a jump) are left out, so one bad
  fix cannot fix the start-up heading. A car drives forwards along its x axis (base_link
  at the rear axle, or a skid-steer's centre, does not slide sideways); the caller says
  when it reverses.

The offset itself is estimated by each family: the graph as a variable per keyframe
(graph/alignments.py), the filters as an augmented state (ekf/yaw_offset.py).

navsat_transform's parameters give the prior: ``magnetic_declination_radians`` and
``yaw_offset`` (ENU yaw = IMU yaw + declination + yaw_offset).

Which sources are aligned (``aligned_sources``): where a GNSS receiver makes the world ENU,
every IMU whose yaw is fused, and every pose or odometry source whose absolute pose is
fused (not ``differential``): an odometry frame starts wherever the vehicle was switched on,
so its x axis points wherever the vehicle did, and its origin drifts with wheel slip. The
graph estimates its world-from-source pose (yaw and position); the EKF its yaw offset, the
position going in as the change since the source's previous pose (which no world-from-source
shift changes: robot_localization's advice for a second absolute source, ``differential``).
Without GNSS the world is the odometry frame, and nothing is aligned.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from graphloc.config import Config, Sensor
from graphloc.frames import quat_to_matrix
from graphloc.measurements import Gnss, Imu, Measurement


def aligned_sources(config: Config) -> list[Sensor]:
    """The sources whose reference is aligned to ENU by an estimated offset (module doc)."""
    if not any(s.kind == "gnss" for s in config.sensors):
        return []
    return [s for s in config.sensors if aligned_to_enu(s)]


def aligned_to_enu(s: Sensor) -> bool:
    """Given GNSS: is ``s``'s reference aligned to ENU (module doc)?"""
    if s.kind == "imu":
        return "yaw" in s.fused
    return s.kind in ("pose", "odometry") and not s.differential and any(
        f in s.fused for f in ("x", "y", "yaw"))


def wrap(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class Track:
    """The direction of travel at ``t``, from the fixes that fit one smooth path."""

    t: float
    yaw: float  # rad, ENU, the antenna's direction of travel
    yaw_sigma: float  # rad
    velocity: np.ndarray  # m/s, ENU (horizontal; z 0)
    position: np.ndarray  # m, ENU: the path at t (the newest fix, smoothed)
    inliers: int
    outliers: int


def track_heading(fixes: Sequence[tuple[float, np.ndarray, float]], baseline: float,
                  window: float = 10.0, outlier_sigmas: float = 4.0) -> Track | None:
    """The direction of travel at the newest fix, from ``fixes`` (t, ENU position, horizontal
    sigma m), or None while they do not show it.

    The newest fixes that span twice the baseline (at most ``window`` s of them) are fitted
    with a smooth path (position, velocity and acceleration in each horizontal axis: a turn
    is not a straight line) by least squares, refitted without the worst fix while it lies
    more than ``outlier_sigmas`` sigmas (and 1 m) off. The heading counts when the newest
    fix is an inlier, the inliers span at least ``baseline`` metres, and at least three fit
    (a first fix 20 m off makes three inconsistent: the next one tells which is off).
    Its sigma is the fitted velocity's, scaled up when the fixes scatter about the path more
    than their sigmas say (a path the fit does not follow, not only noise)."""
    if len(fixes) < 3:
        return None
    t_new, p_new = fixes[-1][0], fixes[-1][1]
    recent = []
    for f in reversed(fixes):
        if f[0] < t_new - window:
            break
        recent.append(f)
        if len(recent) >= 6 and np.linalg.norm(f[1][:2] - p_new[:2]) >= 2.0 * baseline:
            break
    recent.reverse()
    if len(recent) < 3:
        return None
    t = np.array([f[0] for f in recent]) - t_new
    p = np.array([f[1][:2] for f in recent], dtype=float)
    sig = np.maximum(np.array([f[2] for f in recent], dtype=float), 0.05)
    keep = np.ones(len(t), dtype=bool)
    while keep.sum() >= 3:
        order = 2 if keep.sum() >= 5 else 1
        a = np.vander(t[keep], order + 1, increasing=True) / sig[keep, None]
        coef, *_ = np.linalg.lstsq(a, p[keep] / sig[keep, None], rcond=None)
        full = np.vander(t, order + 1, increasing=True) @ coef
        res = np.linalg.norm(full - p, axis=1)
        bad = np.where(keep, res / np.maximum(outlier_sigmas * sig, 1.0), 0.0)
        worst = int(np.argmax(bad))
        if bad[worst] <= 1.0:
            break
        keep[worst] = False
    else:
        return None
    if not keep[-1]:
        return None  # the newest fix is the odd one out: wait for the next
    inl = np.flatnonzero(keep)
    span = float(np.linalg.norm(p[inl[-1]] - p[inl[0]]))
    if span < baseline:
        return None
    v = coef[1]
    speed = float(np.linalg.norm(v))
    # The velocity's sigma from the fit's covariance (the fixes' sigma as given), times the
    # residuals' excess over those sigmas.
    info = a.T @ a
    dof = max(2 * (int(keep.sum()) - (order + 1)), 1)
    chi2 = float(np.sum((res[keep] / sig[keep]) ** 2))
    cov_v = float(np.linalg.inv(info)[1, 1]) * max(1.0, chi2 / dof)
    yaw_sigma = min(math.sqrt(cov_v) / max(speed, 1e-3), math.pi)
    return Track(float(t_new), math.atan2(v[1], v[0]), yaw_sigma,
                 np.array([v[0], v[1], 0.0]), np.array([*coef[0], fixes[-1][1][2]]),
                 int(keep.sum()), int((~keep).sum()))


def gnss_minus_imu_yaw(ms: Sequence[Measurement], base_from_imu: np.ndarray, t0: float,
                       span: float = 2.0, moved: float = 1.0, stretch: float = 50.0
                       ) -> dict[float, float]:
    """What an IMU's estimated yaw offset should follow, from the data alone: per
    ``stretch`` s (keys: its start, s after ``t0``), the median of the fixes' direction of
    travel over ``span`` s (where the vehicle moves at least ``moved`` m) minus the IMU's
    yaw of base_link (its orientation through the mount ``base_from_imu``, a rotation
    matrix) at the middle of that span, in degrees. A reference for a log without ground
    truth (husky_bag1: benchmarks/bench_husky_gnss.py, tests/graph/test_graph_husky.py);
    ``track_minus_yaw`` gives its rows, ``stretch_median_intervals`` its uncertainty."""
    r = track_minus_yaw(ms, base_from_imu, t0, span, moved)
    return stretch_medians(r[:, 0], r[:, 1],
                           np.arange(0.0, r[-1, 0] if len(r) else 0.0, stretch), stretch)


def track_minus_yaw(ms: Sequence[Measurement], base_from_imu: np.ndarray, t0: float,
                    span: float = 2.0, moved: float = 1.0) -> np.ndarray:
    """gnss_minus_imu_yaw's rows: (s after ``t0``, the fixes' direction of travel over
    ``span`` s minus the IMU's yaw, deg), one a fix where the vehicle moved ``moved`` m."""
    imus = [(m.t, m.orientation) for m in ms if isinstance(m, Imu) and m.orientation is not None]
    yaw_t = np.array([t for t, _ in imus])
    yaw = np.unwrap([math.atan2(r[1, 0], r[0, 0]) for r in (
        quat_to_matrix(q) @ base_from_imu.T for _, q in imus)])
    fixes = [m for m in ms if isinstance(m, Gnss)]
    fix_t = np.array([m.t for m in fixes])
    fix_xy = np.array([m.local_position()[:2] for m in fixes])
    rows = []
    for k in range(len(fix_t)):
        j = int(np.searchsorted(fix_t, fix_t[k] + span))
        if j < len(fix_t) and np.linalg.norm(fix_xy[j] - fix_xy[k]) > moved:
            d = fix_xy[j] - fix_xy[k]
            tm = 0.5 * (fix_t[k] + fix_t[j])
            diff = math.atan2(d[1], d[0]) - float(np.interp(tm, yaw_t, yaw))
            rows.append((tm - t0, math.degrees(wrap(diff))))
    return np.array(rows).reshape(-1, 2)


def stretch_medians(t: np.ndarray, values: np.ndarray, starts: Iterable[float],
                    stretch: float = 50.0) -> dict[float, float]:
    """The median of ``values`` over each [start, start + stretch) of ``t`` (s), keyed by
    its start, for every start with samples in it: an offset's history against
    gnss_minus_imu_yaw(), stretch by stretch."""
    out: dict[float, float] = {}
    for a in starts:
        inside = (t >= a) & (t < a + stretch)
        if inside.any():
            out[float(a)] = float(np.median(values[inside]))
    return out


def stretch_median_intervals(t: np.ndarray, values: np.ndarray, starts: Iterable[float],
                             stretch: float = 50.0, block: float = 10.0, level: float = 0.95,
                             draws: int = 2000, seed: int = 0
                             ) -> dict[float, tuple[float, float]]:
    """How well ``stretch_medians`` knows each stretch's median: its ``level`` interval by
    a moving-block bootstrap, blocks of ``block`` s of consecutive samples redrawn. The
    blocks because the samples are not independent: the fixes' errors persist for seconds
    (husky_bag1's wander 3-5 m over 5-10 s where the wheels and the accelerometer say the
    robot drove straight on), and overlapping spans share fixes. With only a few blocks a
    stretch the interval is still too narrow (errors persisting 10 s, 50 s stretches: it
    holds the true median ~62 % of the time, tests/test_alignment.py): a lower bound on
    how uncertain the median is."""
    rng = np.random.default_rng(seed)
    out: dict[float, tuple[float, float]] = {}
    for a in starts:
        inside = (t >= a) & (t < a + stretch)
        v, n = values[inside], int(inside.sum())
        if n == 0:
            continue
        step = float(np.median(np.diff(t[inside]))) if n > 1 else block
        length = int(min(max(round(block / max(step, 1e-9)), 1), n))
        count = -(-n // length)
        first = rng.integers(0, n - length + 1, size=(draws, count))
        idx = (first[:, :, None] + np.arange(length)).reshape(draws, -1)[:, :n]
        medians = np.median(v[idx], axis=1)
        lo, hi = np.quantile(medians, [(1 - level) / 2, (1 + level) / 2])
        out[float(a)] = (float(lo), float(hi))
    return out
