"""The KITTI drive shipped with GTSAM: GPS withheld, estimates checked against the withheld fixes.

Two experiments, as the project asks:
- every other fix withheld (filtered here, fix by fix, from one stream): the online
  estimate, 1 s from the last fix, and the smoothed one, against the withheld fixes;
- all fixes withheld 200-260 s after the first one (a stream ``Drop``): the smoothed
  trajectory (isam2, batch) over the gap, and fixed-lag's online error against isam2's.
Estimates are interpolated at the fix stamps. Both use config/kitti.yaml as it is (one
configuration: IMU noise from this drive's residuals, GNSS sigma from the data, the
nonholonomic factor, 0.5 s keyframes; see the YAML's comments).
"""

from __future__ import annotations

import numpy as np
import pytest
from graph_helpers import rmse_against, run, with_graph

from graphloc.config import load_config
from graphloc.config.models import Drop
from graphloc.graph import GraphSmoother
from graphloc.measurements import Gnss
from graphloc.sources import open_stream

CONFIG = "config/kitti.yaml"
GAP = (200.0, 260.0)  # s after the first fix


@pytest.fixture(scope="module")
def kitti():
    from pathlib import Path

    config = load_config(Path(__file__).resolve().parents[2] / CONFIG)
    stream = open_stream("kitti", config)
    measurements = list(stream)
    return config, stream, measurements


@pytest.fixture(scope="module")
def alternate(kitti):
    config, stream, measurements = kitti
    config = with_graph(config, covariances=False)
    fixes = [m for m in measurements if isinstance(m, Gnss)]
    held = {id(f) for f in fixes[1::2]}
    return run(GraphSmoother(config, stream.frames, "isam2"), measurements,
               lambda f: id(f) in held)


@pytest.fixture(scope="module")
def gap(kitti):
    config, stream, measurements = kitti
    config = with_graph(config, covariances=False)
    first_fix = next(m.t for m in measurements if isinstance(m, Gnss))
    start = first_fix - stream.start_time
    drops = [Drop(sensor="gps", start=start + GAP[0], end=start + GAP[1])]
    gapped = open_stream("kitti", config, drops=drops)
    ms = list(gapped)
    withheld = [m for m in gapped.withheld if isinstance(m, Gnss)]
    assert len(withheld) >= 55  # one fix a second
    runs = {b: run(GraphSmoother(config, gapped.frames, b), ms) for b in ("isam2", "batch",
                                                                          "fixed_lag")}
    return runs, withheld


def test_first_keyframe_waits_for_gnss_heading(alternate):
    # No state before two fixes a heading baseline apart (the heading is unobservable).
    first = alternate.online.t[0]
    used = [f for f in alternate.fixes if f not in alternate.withheld and f.t <= first]
    baseline = alternate.smoother.cfg.heading_baseline
    assert len(used) >= 2
    assert np.linalg.norm(used[-1].position[:2] - used[0].position[:2]) >= baseline
    assert alternate.smoother.summary()["recoveries"] == 0


def _alternate_rmse(alternate) -> tuple[float, float, int]:
    online, n = rmse_against(alternate.online, alternate.withheld)
    smoothed, _ = rmse_against(alternate.smoothed, alternate.withheld)
    print(f"\nKITTI every other fix withheld ({n} fixes): online RMSE {online:.3f} m, "
          f"smoothed {smoothed:.3f} m")
    return online, smoothed, n


def test_alternate_fixes_smoothing_beats_filtering(alternate):
    online, smoothed, n = _alternate_rmse(alternate)
    assert n > 200
    assert smoothed < online / 2  # smoothing must clearly beat filtering


@pytest.mark.xfail(strict=True, reason="measured 0.303 m online (median 0.12 m; "
                   "isam2, config/kitti.yaml); target 0.25 m")
def test_alternate_fixes_online_target(alternate):
    online, _, _ = _alternate_rmse(alternate)
    assert online < 0.25  # project target


@pytest.mark.xfail(strict=True, reason="measured 0.110 m smoothed (median 0.04 m, "
                   "0.07 m without the 5 worst: fixes in turns, off by 0.5-0.6 m); "
                   "target 0.10 m")
def test_alternate_fixes_smoothed_target(alternate):
    _, smoothed, _ = _alternate_rmse(alternate)
    assert smoothed < 0.10  # project target


def _gap_rmse(gap, name: str) -> tuple[float, float]:
    runs, withheld = gap
    online, _ = rmse_against(runs[name].online, withheld)
    smoothed, _ = rmse_against(runs[name].smoothed, withheld)
    return online, smoothed


def test_gap_smoothed_beats_online(gap):
    runs, withheld = gap
    lines = []
    for name, r in runs.items():
        online, n = rmse_against(r.online, withheld)
        smoothed, _ = rmse_against(r.smoothed, withheld)
        lines.append(f"{name}: online {online:.2f} m, smoothed {smoothed:.2f} m ({n} fixes), "
                     f"recoveries {r.smoother.summary()['recoveries']}")
    print("\nKITTI GPS withheld 200-260 s:\n  " + "\n  ".join(lines))
    for name in ("isam2", "batch"):
        online, smoothed = _gap_rmse(gap, name)
        assert smoothed < online / 3, name
    fl, _ = rmse_against(runs["fixed_lag"].online, withheld)
    isam, _ = rmse_against(runs["isam2"].online, withheld)
    assert fl <= isam * 1.02 + 0.05  # same online information, same prediction


@pytest.mark.xfail(strict=True, reason="measured 7.20 m (isam2), 6.98 m (batch) "
                   "smoothed: the IMU-integrated speed is ~1 m/s low after the turn and "
                   "acceleration at 201-208 s; target 3 m")
@pytest.mark.parametrize("name", ["isam2", "batch"])
def test_gap_smoothed_target(gap, name):
    _, smoothed = _gap_rmse(gap, name)
    print(f"\n{name}: smoothed RMSE over the gap {smoothed:.2f} m")
    assert smoothed < 3.0  # project target
