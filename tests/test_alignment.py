"""graphloc.alignment: heading from GNSS motion, against hand values."""

from __future__ import annotations

import math

import numpy as np

from graphloc.alignment import track_heading, wrap


def _fixes(heading_deg: float, speed: float, n: int, sigma: float, seed: int = 0,
           rate: float = 2.5):
    rng = np.random.default_rng(seed)
    h = math.radians(heading_deg)
    out = []
    for k in range(n):
        t = k / rate
        p = np.array([speed * t * math.cos(h), speed * t * math.sin(h), 0.0])
        out.append((t, p + np.r_[rng.normal(0.0, sigma, 2), 0.0], sigma))
    return out


def test_track_heading_of_a_straight_drive():
    track = track_heading(_fixes(30.0, 1.0, 20, 0.1), baseline=5.0)
    assert track is not None
    assert abs(wrap(track.yaw - math.radians(30.0))) < 3 * track.yaw_sigma
    assert math.degrees(track.yaw_sigma) < 4.0
    assert np.linalg.norm(track.velocity[:2] - [math.cos(math.radians(30)),
                                                math.sin(math.radians(30))]) < 0.1
    assert track.outliers == 0 and track.inliers == 20


def test_a_first_fix_20_m_off_is_left_out():
    fixes = _fixes(-72.5, 1.0, 20, 0.1)
    t, p, s = fixes[0]
    fixes[0] = (t, p + np.array([20.0, 0.0, 0.0]), s)
    track = track_heading(fixes, baseline=5.0)
    assert track is not None and track.outliers == 1
    # Within three of its own sigmas, and that sigma a few degrees.
    assert abs(wrap(track.yaw - math.radians(-72.5))) < 3 * track.yaw_sigma
    assert math.degrees(track.yaw_sigma) < 4.0


def test_no_heading_before_the_fixes_span_the_baseline():
    assert track_heading(_fixes(0.0, 1.0, 10, 0.1), baseline=5.0) is None  # 3.6 m
    assert track_heading(_fixes(0.0, 0.0, 30, 0.1), baseline=5.0) is None  # standing


def test_heading_in_a_turn_is_the_tangent_at_the_newest_fix():
    # A circle of radius 20 m at 2 m/s, counter-clockwise: after t s the tangent is
    # 90 deg + t * 0.1 rad (hand value).
    radius, speed = 20.0, 2.0
    fixes = []
    for k in range(21):
        t = k / 2.5
        a = speed * t / radius
        fixes.append((t, np.array([radius * math.sin(a), radius * (1 - math.cos(a)), 0]), 0.05))
    track = track_heading(fixes, baseline=5.0)
    expected = speed * fixes[-1][0] / radius  # tangent angle from +x
    assert abs(math.degrees(wrap(track.yaw - expected))) < 2.0
