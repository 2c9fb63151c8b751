"""husky_bag1 with robot_localization's own sensor set: wheel odometry (vx vy vz) and the IMU.

robot_localization's EKF test ends at a known position (husky_bag1_expected.yaml). Every
backend must run to the end and finish within 3 m of it, upright. With /fix added
(config/husky.yaml) the RMSE against GNSS is printed and bounded loosely (SBAS fixes,
sigma ~1 m, no lever arm published).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from graph_helpers import RL, rmse_against, run, with_graph

from graphloc.alignment import gnss_minus_imu_yaw, stretch_medians
from graphloc.config import load_config
from graphloc.estimator import make_estimator
from graphloc.frames import quat_to_rpy
from graphloc.graph import GraphSmoother
from graphloc.sources import open_stream

BAG = RL / "husky_bag1.bag"
EXPECTED = RL / "husky_bag1_expected.yaml"
BACKENDS = ("isam2", "fixed_lag", "batch", "batch_fixed_lag")
# Keyframes every 0.5 s keep four whole-log runs inside the test budget; the 0.1 s default
# lands within 0.4 m of the same answer (see the report).
FAST = {"keyframe_period": 0.5, "covariances": False}


@pytest.fixture(scope="module")
def husky():
    config = load_config(RL / "husky_bag1_ekf.yaml", static_transforms=EXPECTED)
    config = with_graph(config, **FAST)
    stream = open_stream(BAG, config)
    return config, stream, list(stream)


@pytest.fixture(scope="module")
def runs(husky):
    config, stream, measurements = husky
    out = {}
    for backend in BACKENDS:
        cfg = config if backend != "batch_fixed_lag" else with_graph(config, lag=2.0)
        out[backend] = run(GraphSmoother(cfg, stream.frames, backend), measurements)
    return out


def expected_final() -> np.ndarray:
    return np.array(yaml.safe_load(EXPECTED.read_text())["ekf"]["final_position"], dtype=float)


@pytest.mark.parametrize("backend", BACKENDS)
def test_final_position_matches_robot_localization(runs, backend):
    r = runs[backend]
    target = expected_final()
    online = np.linalg.norm(r.online.position[-1] - target)
    smoothed = np.linalg.norm(r.smoothed.position[-1] - target)
    print(f"\nhusky {backend}: final online {np.round(r.online.position[-1], 2)} "
          f"({online:.2f} m from robot_localization), smoothed {smoothed:.2f} m, "
          f"{r.smoother.summary()['keyframes']} keyframes, "
          f"recoveries {r.smoother.summary()['recoveries']}")
    assert online < 3.0
    assert smoothed < 3.0
    roll, pitch, _ = quat_to_rpy(r.online.orientation[-1])
    assert abs(roll) < 0.1 and abs(pitch) < 0.1  # upright: the IMU mount is applied right
    counts = r.smoother.summary()["factors"]
    assert counts["imu"] > 0 and counts["odometry"] > 0 and counts["orientation"] > 0
    # The last online state is the last keyframe's estimate or a prediction after it.
    assert r.online.t[-1] >= r.smoothed.t[-1]


GAPS = ((60.0, 90.0), (200.0, 230.0), (300.0, 330.0))  # s after the first message


def _per_stretch(history: np.ndarray, t0: float, stretches: dict) -> dict:
    """An offset history (t, deg, ...) as its median per stretch of ``stretches``."""
    return stretch_medians(history[:, 0] - t0, history[:, 1], stretches)


def test_with_gnss_the_imu_heading_is_aligned_and_gaps_are_bridged():
    """config/husky.yaml as a user has it (robot_localization's file plus /fix): the IMU's
    yaw reference is 90-130 deg from ENU and wanders; the smoother estimates the offset
    and bridges three 30 s GNSS gaps, and does better than the EKF on the same stream.
    Before the alignment: 13.6 m smoothed against the fused fixes, 36.5 m against the
    withheld ones."""
    config = load_config(Path(__file__).resolve().parents[2] / "config" / "husky.yaml")
    stream = open_stream(BAG, config)
    ms = list(stream)
    t0 = ms[0].t

    def withhold(f):
        return any(a <= f.t - t0 < b for a, b in GAPS)

    r = run(GraphSmoother(config, stream.frames, "isam2"), ms, withhold=withhold)
    ekf = run(make_estimator("ekf", config, stream.frames), ms, withhold=withhold)
    used = [f for f in r.fixes if not withhold(f)]
    fused_online, n = rmse_against(r.online, used, dims=2)
    fused, _ = rmse_against(r.smoothed, used, dims=2)
    gap_online, m = rmse_against(r.online, r.withheld, dims=2)
    gap, _ = rmse_against(r.smoothed, r.withheld, dims=2)
    ekf_fused, _ = rmse_against(ekf.online, used, dims=2)
    ekf_gap, _ = rmse_against(ekf.online, ekf.withheld, dims=2)
    summary = r.smoother.summary()
    offset = summary["alignment"]["imu0"]
    smoothed = np.array(offset["smoothed"])
    track = gnss_minus_imu_yaw(ms, stream.frames.lookup("base_link", "imu_link").rotation, t0)
    est = _per_stretch(smoothed, t0, track)
    ekf_offset = _per_stretch(np.array(ekf.smoother.summary()["alignment"]["imu0"]["history"]),
                              t0, track)
    print(f"\nhusky + /fix, GNSS withheld {GAPS}: against {m} withheld fixes isam2 online "
          f"{gap_online:.2f} m, smoothed {gap:.2f} m, ekf {ekf_gap:.2f} m; against {n} fused "
          f"isam2 online {fused_online:.2f} m, smoothed {fused:.2f} m, ekf {ekf_fused:.2f} m")
    print("IMU yaw offset per 50 s (isam2 smoothed | ekf online | GNSS track - IMU yaw), "
          "deg: " + ", ".join(f"{a:.0f}: {est[a]:.1f} | {ekf_offset[a]:.1f} | {track[a]:.1f}"
                              for a in track))
    assert n > 700 and m > 200
    # The smoother at least as good as the EKF online and better smoothed across the gaps;
    # <= 1 m from the fixes it fused. Before odometry's random walk (its messages' 0.03 m/s
    # taken as white at 10 Hz) it was the other way round: 2.0 m online and 2.5 m smoothed
    # from the fused fixes against the EKF's 0.74 m, 4.2 m online across the gaps. (From
    # the fused fixes the smoothed estimate is not held to the EKF's: both carry the
    # receiver's bias and follow the fixes only so far, and with its IMU's yaw offset as a
    # state the EKF sits 0.64 m from them, the smoothed estimate 0.67 m.)
    assert gap_online < ekf_gap and fused_online < ekf_fused
    assert gap < ekf_gap and fused < 1.0
    # Across the gaps: the gyro and odometry's own dead reckoning, pinned to the fixes at
    # both ends of each gap, comes to 1.86 m from the withheld fixes (bench_husky_gnss.py).
    assert gap < 1.8
    # The offset follows the reference's drift: ~125 deg early, ~95 deg late.
    assert np.median([est[a] for a in (0, 50, 100, 150)]) > 115.0
    assert np.median([est[a] for a in (200, 250, 300)]) < 105.0
    assert np.median([abs(est[a] - track[a]) for a in track]) < 5.0
    assert np.median([abs(ekf_offset[a] - track[a]) for a in track]) < 5.0  # (its state)


def test_with_the_fixes_height_unfused_the_height_is_dead_reckoned(tmp_path):
    """navsat_transform's zero_altitude, read from its file, leaves the fixes' height unfused.
    Nothing else measures a height, so the smoother starts it at the world's origin (z = 0)
    and carries it on the odometry and the IMU's attitude, as the EKF does: both stay within
    0.4 m of it in these 100 s, where the Husky drives about 90 m at a mean pitch of 0.2 deg.
    Left free, the online height strayed 141 m within these 100 s (and with only the mask
    set, no navsat file, 8.7 m)."""
    navsat = tmp_path / "navsat.yaml"
    navsat.write_text("navsat_transform:\n  ros__parameters:\n    zero_altitude: true\n")
    cfg = tmp_path / "husky_zero_altitude.yaml"
    repo = Path(__file__).resolve().parents[2]
    cfg.write_text((repo / "config" / "husky.yaml").read_text()
                   .replace("../../shared", str(repo.parent / "shared"))
                   + f"navsat_transform: {navsat}\n")
    config = load_config(cfg)
    assert config.sensor("gps").fused == ("x", "y")
    stream = open_stream(BAG, config)
    ms = list(stream)
    ms = [m for m in ms if m.t - ms[0].t < 100.0]
    r = run(GraphSmoother(config, stream.frames, "isam2"), ms)
    ekf = run(make_estimator("ekf", config, stream.frames), ms)
    for name, traj in (("isam2 online", r.online), ("isam2 smoothed", r.smoothed),
                       ("ekf", ekf.online)):
        height = np.abs(traj.position[:, 2]).max()
        print(f"\nzero_altitude, first 100 s: {name} height within {height:.2f} m of 0")
        assert height < 1.0, name
