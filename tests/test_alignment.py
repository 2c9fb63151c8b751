"""graphloc.alignment: heading from GNSS motion, against hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graphloc.alignment import stretch_median_intervals, track_heading, wrap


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


def test_a_stretch_medians_interval_covers_the_true_median_as_often_as_it_says():
    """Independent samples (blocks of one sample): the 95 % interval of each stretch's
    median holds the true median (0) in about 95 % of 200 stretches, and no stretch is
    reported where there are no samples."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 200 * 50.0, 0.4)
    values = rng.normal(0.0, 10.0, len(t))
    starts = np.arange(0.0, 200 * 50.0 + 100.0, 50.0)
    got = stretch_median_intervals(t, values, starts, block=0.4, draws=500)
    assert len(got) == 200  # (the last two starts have no samples)
    covered = np.mean([lo <= 0.0 <= hi for lo, hi in got.values()])
    assert 0.90 <= covered <= 0.99
    # the median's sigma is sqrt(pi / 2) sigma / sqrt(n): the interval is ~3.92 of it
    width = np.median([hi - lo for lo, hi in got.values()])
    assert width == pytest.approx(3.92 * math.sqrt(math.pi / 2) * 10.0 / math.sqrt(125), rel=0.2)


def test_correlated_samples_get_the_wider_interval_their_blocks_say():
    """Samples that persist for 10 s (an AR(1) of 0.4 s steps, correlation time 10 s) know
    their median far worse than as many independent ones: the 10 s blocks' interval is
    over twice the width one-sample blocks give, and covers the true median over twice as
    often. With five blocks a stretch it still covers it less often than it says (~62 %,
    the doc's lower bound), and one-sample blocks far less (~20-30 %)."""
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 100 * 50.0, 0.4)
    phi = math.exp(-0.4 / 10.0)
    e = np.empty(len(t))
    e[0] = rng.normal(0.0, 10.0)
    for k in range(1, len(t)):
        e[k] = phi * e[k - 1] + rng.normal(0.0, 10.0 * math.sqrt(1 - phi**2))
    starts = np.arange(0.0, 100 * 50.0, 50.0)
    blocks = stretch_median_intervals(t, e, starts, block=10.0, draws=500)
    single = stretch_median_intervals(t, e, starts, block=0.4, draws=500)
    ratio = np.median([(b[1] - b[0]) / (s[1] - s[0])
                       for b, s in zip(blocks.values(), single.values(), strict=True)])
    assert ratio > 2.0
    covered = np.mean([lo <= 0.0 <= hi for lo, hi in blocks.values()])
    covered_single = np.mean([lo <= 0.0 <= hi for lo, hi in single.values()])
    assert covered > 2.0 * covered_single
    assert 0.5 < covered < 0.8
