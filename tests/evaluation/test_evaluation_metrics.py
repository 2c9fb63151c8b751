"""The metrics against hand-computed values on tiny trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest
from evo.core.metrics import PoseRelation, Unit
from scipy.stats import chi2

from graphloc.evaluation.metrics import (
    CHI2_95,
    ErrorSeries,
    associate,
    evaluate,
    inside_sigma,
    mean_band,
    nees_position,
    project_xy,
    reference_from_gnss,
    rpe_per_distance,
    to_evo,
    window_errors,
)
from graphloc.measurements import FixStatus, Gnss
from graphloc.timing import Timing
from graphloc.trajectory import Trajectory


def traj(t, position, yaw=None, cov=None) -> Trajectory:
    """A trajectory from stamps, positions and (optionally) headings and 3x3 covariances."""
    t = np.asarray(t, dtype=float)
    position = np.asarray(position, dtype=float)
    yaw = np.zeros(len(t)) if yaw is None else np.asarray(yaw, dtype=float)
    q = np.zeros((len(t), 4))
    q[:, 2], q[:, 3] = np.sin(yaw / 2), np.cos(yaw / 2)  # xyzw about z
    pose_cov = None
    if cov is not None:
        pose_cov = np.tile(np.eye(6) * 1e-2, (len(t), 1, 1))
        pose_cov[:, :3, :3] = cov
    z3 = np.zeros((len(t), 3))
    return Trajectory(t, position, q, z3, z3.copy(), pose_cov)


def line(n: int, step: float = 1.0) -> np.ndarray:
    return np.column_stack([np.arange(n) * step, np.zeros(n), np.zeros(n)])


# --- ATE ---------------------------------------------------------------------------------

OFFSETS = np.array([[0.6, 0.8, 0.0], [0.0, 0.0, 2.0], [0.0, -2.0, 0.0], [0.0, 2.4, 3.2]])
# error norms 1, 2, 2, 4: RMSE sqrt(25/4) = 2.5, mean 9/4, median 2, max 4,
# std sqrt(6.25 - 2.25^2) = sqrt(1.1875)


def test_ate_of_four_poses_matches_hand_computation():
    ref = traj([0, 1, 2, 3], line(4))
    est = traj([0, 1, 2, 3], line(4) + OFFSETS)
    m = evaluate(est, ref, deltas=())
    assert m.ate["rmse"] == pytest.approx(2.5)
    assert m.ate["mean"] == pytest.approx(2.25)
    assert m.ate["median"] == pytest.approx(2.0)
    assert m.ate["max"] == pytest.approx(4.0)
    assert m.ate["min"] == pytest.approx(1.0)
    assert m.ate["std"] == pytest.approx(np.sqrt(1.1875))
    assert m.matched == 4
    assert m.final_drift == pytest.approx(4.0)
    assert m.final_drift_pct == pytest.approx(100 * 4.0 / 3.0)  # path of 3 m
    np.testing.assert_allclose(m.series.error, OFFSETS)


def test_dense_estimate_is_interpolated_at_sparse_reference_stamps():
    # Reference at 1 Hz, estimate at 50 Hz with stamps that never hit the reference's:
    # linear motion plus a constant offset gives exactly that offset at every stamp.
    t_est = np.arange(0.0, 10.0, 0.02) + 0.0037
    v = np.array([2.0, -1.0, 0.1])
    offset = np.array([0.3, -0.4, 0.0])
    est = traj(t_est, t_est[:, None] * v + offset)
    t_ref = np.arange(0.0, 11.0, 1.0)
    ref = traj(t_ref, t_ref[:, None] * v)
    m = evaluate(est, ref, deltas=())
    # t = 0 is before the estimate starts and t = 10 after it ends: not extrapolated.
    assert m.matched == 9
    np.testing.assert_allclose(m.series.t, np.arange(1.0, 10.0))
    assert m.ate["rmse"] == pytest.approx(0.5)
    assert m.ate["std"] == pytest.approx(0.0, abs=1e-9)


def test_in_a_gap_of_the_estimate_its_last_state_is_held():
    # The estimate moves at 1 m/s but says nothing in (3, 8) s. Reference stamps 4..7 are
    # measured against the last estimate (x = 3 m at t = 3), not a line bridging the gap.
    # The first two states, at -3 and 0 s, are 3 s apart too: stamps on them are not held.
    t_est = np.round(np.r_[-3.0, np.arange(0.0, 3.01, 0.1), np.arange(8.0, 10.01, 0.1)], 9)
    est = traj(t_est, np.c_[t_est, 0 * t_est, 0 * t_est])
    ref = traj(np.r_[-3.0, np.arange(0.0, 11.0)], np.r_[[[-3.0, 0, 0]], line(11)])
    matched = associate(ref, est, max_gap=2.0)
    assert len(matched) == 12 and matched.held == 4
    err = matched.est.positions_xyz[:, 0] - matched.ref.positions_xyz[:, 0]
    np.testing.assert_allclose(err, [0, 0, 0, 0, 0, -1, -2, -3, -4, 0, 0, 0], atol=1e-12)
    bridged = associate(ref, est, max_gap=10.0)
    assert bridged.held == 0
    np.testing.assert_allclose(bridged.est.positions_xyz[:, 0], np.r_[-3, np.arange(11.0)],
                               atol=1e-12)
    m = evaluate(est, ref, deltas=())
    assert m.ate["max"] == pytest.approx(4.0)
    assert any("4 reference stamps fall in gaps" in n for n in m.notes)


def test_se3_alignment_removes_a_rigid_offset():
    # A square loop, rotated by 30 degrees about z and shifted: zero error once aligned.
    side = np.linspace(0, 10, 11)
    pts = np.r_[
        np.c_[side, 0 * side], np.c_[10 + 0 * side, side], np.c_[side[::-1], 10 + 0 * side]
    ]
    pts = np.c_[pts, 0.1 * np.arange(len(pts))]  # some height so it is not planar-only
    t = np.arange(len(pts), dtype=float)
    a = np.deg2rad(30)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    est = traj(t, pts @ rot.T + [5.0, -3.0, 1.0], yaw=np.full(len(t), a))
    ref = traj(t, pts)
    assert evaluate(est, ref, deltas=()).ate["rmse"] > 2.0
    aligned = evaluate(est, ref, align=True, deltas=())
    assert aligned.alignment == "se3"
    assert aligned.ate["rmse"] == pytest.approx(0.0, abs=1e-9)


def test_alignment_of_a_straight_drive_falls_back_to_unaligned_with_a_note():
    ref = traj(np.arange(5.0), line(5))
    est = traj(np.arange(5.0), line(5) + [1.0, 0, 0])
    m = evaluate(est, ref, align=True, deltas=())
    assert m.alignment == "none"
    assert m.ate["rmse"] == pytest.approx(1.0)
    assert any("alignment impossible" in n for n in m.notes)


# --- RPE ---------------------------------------------------------------------------------


def test_rpe_per_distance_of_a_ten_percent_scale_error():
    # Reference: 21 poses 2 m apart along x. Estimate: 10% too long. Every 10 m segment of
    # the reference (16 of them: start poses 0..15) is 11 m in the estimate: error 1 m, 10%.
    # Shorter tails (8 m left from pose 16) are outside the 10% length tolerance.
    t = np.arange(21.0)
    ref = traj(t, line(21, 2.0))
    est = traj(t, line(21, 2.2))
    r = rpe_per_distance(associate(ref, est), 10.0)
    assert r["count"] == 16
    assert r["rmse"] == pytest.approx(1.0)
    assert r["max"] == pytest.approx(1.0)
    assert r["mean_pct"] == pytest.approx(10.0)
    assert rpe_per_distance(associate(ref, est), 100.0) is None  # no 100 m segment


def test_rpe_expresses_displacements_in_the_pose_frame():
    # The estimate's positions are right but it believes it faces 90 degrees left: the
    # 10 m forward displacement reads as 10 m sideways in its frame: error sqrt(200) m.
    t = np.arange(21.0)
    ref = traj(t, line(21, 2.0))
    est = traj(t, line(21, 2.0), yaw=np.full(21, np.pi / 2))
    r = rpe_per_distance(associate(ref, est), 10.0)
    assert r["mean"] == pytest.approx(np.sqrt(200.0))


def test_rpe_against_positions_only_uses_world_displacements():
    # Same estimate, but the reference has no orientation (GNSS): the displacement error
    # |dp_est - dp_ref| is what is measured, whatever the estimate's heading.
    t = np.arange(21.0)
    ref = traj(t, line(21, 2.0))
    ref.orientation[:] = np.nan
    est = traj(t, line(21, 2.2) + [[0, 0.05 * x, 0] for x in line(21, 2.0)[:, 0]],
               yaw=np.full(21, np.pi / 2))
    r = rpe_per_distance(associate(ref, est), 10.0)
    # Per 10 m segment: 1 m too long and 0.5 m to the side.
    assert r["mean"] == pytest.approx(np.hypot(1.0, 0.5))


# --- dropouts ----------------------------------------------------------------------------


def test_errors_inside_and_outside_dropout_windows():
    t = np.arange(12.0)
    err = np.full(12, 0.1)
    err[3:6] = [1.0, 2.0, 3.0]  # window [3, 6): 6 is outside, as the stream has it
    err[8:10] = [0.5, 0.7]  # window [7.5, 9.2)
    d = window_errors(t, err, [(3.0, 6.0), (7.5, 9.2)])
    w1, w2 = d["windows"]
    assert w1["ate"]["count"] == 3
    assert w1["ate"]["rmse"] == pytest.approx(np.sqrt(14 / 3))
    assert w1["ate"]["max"] == pytest.approx(3.0)
    assert w1["ate"]["final"] == pytest.approx(3.0)
    assert w2["ate"]["final"] == pytest.approx(0.7)
    assert d["inside"]["count"] == 5
    assert d["inside"]["rmse"] == pytest.approx(np.sqrt((1 + 4 + 9 + 0.25 + 0.49) / 5))
    assert d["outside"]["count"] == 7
    assert d["outside"]["rmse"] == pytest.approx(0.1)


def test_dropout_errors_through_evaluate():
    t = np.arange(10.0)
    offsets = np.zeros((10, 3))
    offsets[4:7, 1] = [1.0, 2.0, 3.0]  # drifts sideways during [4, 7)
    offsets[[0, 1, 2, 3, 7, 8, 9], 0] = 0.2
    m = evaluate(traj(t, line(10) + offsets), traj(t, line(10)), windows=[(4.0, 7.0)], deltas=())
    assert m.dropouts["windows"][0]["ate"]["final"] == pytest.approx(3.0)
    assert m.dropouts["inside"]["mean"] == pytest.approx(2.0)
    assert m.dropouts["outside"]["max"] == pytest.approx(0.2)
    assert m.dropouts["windows"][0]["start"] == 4.0


def test_a_window_without_reference_stamps_has_no_statistics():
    d = window_errors(np.arange(5.0), np.ones(5), [(10.0, 20.0)])
    assert d["windows"][0]["ate"] is None
    assert d["inside"] is None
    assert d["outside"]["count"] == 5


# --- NEES --------------------------------------------------------------------------------


def test_nees_of_errors_of_exactly_one_sigma_per_axis_is_three():
    sigma = np.array([0.5, 2.0, 3.0])
    t = np.arange(6.0)
    cov = np.tile(np.diag(sigma**2), (6, 1, 1))
    signs = np.array([[1, 1, 1], [-1, 1, -1], [1, -1, 1], [-1, -1, -1], [1, 1, -1], [-1, 1, 1]])
    est = traj(t, line(6) + signs * sigma, cov=cov)
    m = evaluate(est, traj(t, line(6)), deltas=())
    assert m.nees["mean"] == pytest.approx(3.0)
    assert m.nees["in_95"] == 1.0
    assert m.nees["count"] == 6
    assert m.nees_xy["mean"] == pytest.approx(2.0)


def test_nees_adds_the_reference_covariance_and_counts_the_bound():
    # est var 1 + ref var 3 = 4 per axis; errors 2 per axis -> NEES 3 (inside the bound);
    # errors 6 per axis -> NEES 27 (outside). Half and half.
    t = np.arange(4.0)
    err = np.array([[2, 2, 2], [6, 6, 6], [2, -2, 2], [-6, 6, 6]], dtype=float)
    est = traj(t, line(4) + err, cov=np.tile(np.eye(3), (4, 1, 1)))
    ref = traj(t, line(4), cov=np.tile(3 * np.eye(3), (4, 1, 1)))
    n = nees_position(associate(ref, est))
    assert n["mean"] == pytest.approx(15.0)
    assert n["in_95"] == pytest.approx(0.5)


def test_nees_of_a_consistent_gaussian_estimate_matches_chi_square():
    rng = np.random.default_rng(7)
    n = 20000
    a = rng.normal(size=(n, 3, 3))
    cov = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(3)  # correlated, different per stamp
    err = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(n, 3)))
    t = np.arange(n, dtype=float)
    pos = np.c_[np.cos(t / 50), np.sin(t / 50), 0 * t] * 100
    res = nees_position(associate(traj(t, pos), traj(t, pos + err, cov=cov)))
    assert res["mean"] == pytest.approx(3.0, abs=0.06)
    assert res["in_95"] == pytest.approx(0.95, abs=0.006)


def test_chi_square_bounds_are_the_95_percent_quantiles():
    for dof, bound in CHI2_95.items():
        assert bound == pytest.approx(chi2.ppf(0.95, dof))


def test_nees_is_absent_without_covariance_and_skips_singular_ones():
    t = np.arange(3.0)
    assert evaluate(traj(t, line(3)), traj(t, line(3)), deltas=()).nees is None
    cov = np.tile(np.eye(3), (3, 1, 1))
    cov[1] = 0.0
    n = nees_position(associate(traj(t, line(3)), traj(t, line(3) + 1.0, cov=cov)))
    assert n["count"] == 2 and n["skipped"] == 1
    assert n["mean"] == pytest.approx(3.0)


def chi2_cdf(x: float, k: int) -> float:
    """The chi-square CDF in closed form, scipy-free: F(x; 1) = erf(sqrt(x/2)),
    F(x; 2) = 1 - exp(-x/2), and F(x; k+2) = F(x; k) - (x/2)^(k/2) exp(-x/2) / Gamma(k/2+1)."""
    f = math.erf(math.sqrt(x / 2)) if k % 2 else 1.0 - math.exp(-x / 2)
    for j in range(2 - k % 2, k - 1, 2):  # j = the k of each step: 1, 3, ... or 2, 4, ...
        f -= math.exp((j / 2) * math.log(x / 2) - x / 2 - math.lgamma(j / 2 + 1))
    return f


@pytest.mark.parametrize(("dof", "n"), [(2, 50), (3, 7), (2, 1), (3, 400)])
def test_band_of_the_nees_mean_holds_95_percent_of_chi2_n_dof_over_n(dof, n):
    lo, hi = mean_band(dof, n)
    assert chi2_cdf(lo * n, n * dof) == pytest.approx(0.025, abs=1e-9)
    assert chi2_cdf(hi * n, n * dof) == pytest.approx(0.975, abs=1e-9)
    assert lo < dof < hi


def test_band_of_one_two_dof_sample_in_closed_form():
    # chi2(2) is exponential with mean 2: its quantile p is -2 ln(1 - p).
    lo, hi = mean_band(2, 1)
    assert lo == pytest.approx(-2 * math.log(0.975))
    assert hi == pytest.approx(-2 * math.log(0.025))


def test_nees_reports_its_band_and_whether_the_mean_lies_in_it():
    # Errors of exactly one sigma per axis over 6 stamps: NEES 3 at every stamp, a mean in
    # its band; ten sigma: 300, far outside.
    t = np.arange(6.0)
    cov = np.tile(np.eye(3), (6, 1, 1))
    for scale, inside in ((1.0, True), (10.0, False)):
        est = traj(t, line(6) + scale * np.array([1.0, -1.0, 1.0]), cov=cov)
        n = evaluate(est, traj(t, line(6)), deltas=()).nees
        assert n["band_95"] == pytest.approx(list(mean_band(3, 6)))
        assert n["mean_in_band"] is inside


# --- horizontal (x, y) metrics -------------------------------------------------------------


def test_a_constant_height_offset_counts_in_3d_ate_only():
    # Offset (0.3, 0.4, 1.2): 3-D error hypot = 1.3 m at every stamp, horizontal 0.5 m.
    t = np.arange(20.0)
    ref = traj(t, np.c_[10 * np.cos(t / 5), 10 * np.sin(t / 5), 0 * t], yaw=t / 5)
    est = traj(t, ref.position + [0.3, 0.4, 1.2], yaw=t / 5)
    m = evaluate(est, ref, deltas=(), horizontal=True)
    assert m.ate["rmse"] == pytest.approx(1.3)
    assert m.ate_xy["rmse"] == pytest.approx(0.5)
    assert m.ate_xy["max"] == pytest.approx(0.5)
    assert m.final_drift == pytest.approx(1.3) and m.final_drift_xy == pytest.approx(0.5)
    assert m.horizontal and m.to_dict()["ate_xy"]["rmse"] == pytest.approx(0.5)


def test_without_horizontal_there_are_no_xy_accuracy_figures():
    t = np.arange(5.0)
    m = evaluate(traj(t, line(5) + [0, 0, 1.0]), traj(t, line(5)), deltas=())
    assert m.ate_xy is None and m.rpe_xy is None and not m.horizontal


def test_rpe_in_the_plane_leaves_out_the_climb():
    # Reference: 2 m steps along x on flat ground. Estimate: 10% too long, and climbing
    # 0.2 m a step. Per 10 m segment (16 of them): 1 m too long and 1 m up.
    t = np.arange(21.0)
    ref = traj(t, line(21, 2.0))
    est = traj(t, line(21, 2.2) + np.c_[0 * t, 0 * t, 0.2 * t])
    m = evaluate(est, ref, deltas=(10.0,), horizontal=True)
    assert m.rpe["10m"]["mean"] == pytest.approx(np.sqrt(2.0))
    assert m.rpe_xy["10m"]["mean"] == pytest.approx(1.0)
    assert m.rpe_xy["10m"]["count"] == m.rpe["10m"]["count"] == 16


def test_projection_onto_the_plane_matches_evos():
    from evo.core.trajectory import Plane

    rng = np.random.default_rng(5)
    n = 50
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)  # any attitude: roll and pitch too
    t = np.arange(n, dtype=float)
    a = Trajectory(t, rng.normal(size=(n, 3)) * 10, q, np.zeros((n, 3)), np.zeros((n, 3)))
    b = traj(t, rng.normal(size=(n, 3)), yaw=rng.uniform(-3, 3, n))
    ours = project_xy(associate(b, a))
    evo_est = to_evo(a)
    evo_est.project(Plane.XY)
    np.testing.assert_allclose(ours.est.positions_xyz, evo_est.positions_xyz, atol=1e-12)
    np.testing.assert_allclose(np.array(ours.est.poses_se3), np.array(evo_est.poses_se3),
                               atol=1e-9)


def test_height_held_at_zero_against_a_climbing_truth():
    # The case: ground truth climbing 3.5 m, estimates held at z = 0 with the tiny
    # variance two_d_mode gives z; x-y errors drawn from the covariance the estimate states.
    # The 3-D NEES is of the order of z^2 / 1e-6, the horizontal one ~2.
    rng = np.random.default_rng(11)
    n = 4000
    t = np.arange(n) * 0.1
    truth = np.c_[t, 0 * t, 1.75 - 1.75 * np.cos(t / 30)]
    cov = np.tile(np.diag([0.25, 0.25, 1e-6]), (n, 1, 1))
    exy = rng.normal(scale=0.5, size=(n, 2))
    est = traj(t, np.c_[truth[:, :2] + exy, 0 * t], cov=cov)
    m = evaluate(est, traj(t, truth), deltas=(), horizontal=True)
    ez = -truth[:, 2]
    assert m.ate_xy["rmse"] == pytest.approx(np.sqrt(np.mean(np.sum(exy**2, axis=1))))
    assert m.ate["rmse"] == pytest.approx(np.sqrt(np.mean(np.sum(exy**2, axis=1) + ez**2)))
    assert m.nees["mean"] > 1e5 and m.nees["in_95"] < 0.05
    assert m.nees_xy["mean"] == pytest.approx(2.0, abs=4 * 2 / np.sqrt(n))


def test_horizontal_nees_uses_the_2x2_block_of_a_correlated_covariance():
    # x and z correlated 0.9. The x-y NEES marginalizes z: e_xy^T (P_xy)^-1 e_xy, mean 2.
    # Taking the x-y block of P^-1 instead (conditioning on a z that is not known) would
    # average 1 / (1 - 0.81) + 1 = 6.26. Mean of N chi2(2): sd 2 / sqrt(N); 4 sd allowed.
    rng = np.random.default_rng(3)
    n = 6000
    p = np.array([[1.0, 0.0, 0.9], [0.0, 1.0, 0.0], [0.9, 0.0, 1.0]]) * 0.04
    err = rng.normal(size=(n, 3)) @ np.linalg.cholesky(p).T
    t = np.arange(n, dtype=float)
    pos = np.c_[np.cos(t / 100), np.sin(t / 100), 0 * t] * 50
    res = nees_position(associate(traj(t, pos), traj(t, pos + err, cov=np.tile(p, (n, 1, 1)))),
                        (0, 1))
    assert res["dof"] == 2
    assert res["mean"] == pytest.approx(2.0, abs=4 * 2 / np.sqrt(n))
    # Inside the chi2(2) 95% bound: a binomial fraction, sd sqrt(0.95 * 0.05 / N).
    assert res["in_95"] == pytest.approx(0.95, abs=4 * np.sqrt(0.95 * 0.05 / n))


def test_fraction_inside_three_sigma_per_axis():
    # sigma 1, 0.5, 2 on x, y, z; errors 1, 2, 4 on each axis in turn.
    err = np.array([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [4.0, 4.0, 4.0]])
    cov = np.tile(np.diag([1.0, 0.25, 4.0]), (3, 1, 1))
    frac = inside_sigma(ErrorSeries(np.arange(3.0), err, cov))
    # 3 sigma: 3, 1.5, 6 -> x: 1 and 2 inside; y: 1 inside; z: all three.
    np.testing.assert_allclose(frac, [2 / 3, 1 / 3, 1.0])
    assert inside_sigma(ErrorSeries(np.arange(3.0), err, None)) is None


# --- references, body point, timing ------------------------------------------------------


def gnss(t, position, status=FixStatus.FIX, sensor="gps"):
    return Gnss(t, sensor, "gps_link", np.nan, np.nan, np.nan, np.diag([4.0, 4.0, 9.0]),
                status, None if position is None else np.asarray(position, dtype=float))


def test_reference_from_gnss_keeps_located_fixes_in_time_order():
    fixes = [
        gnss(2.0, [2, 0, 0]),
        gnss(1.0, [1, 0, 0]),
        gnss(1.5, [9, 9, 9], status=FixStatus.NO_FIX),
        gnss(1.7, None),
        gnss(3.0, [3, 0, 0], sensor="other"),
    ]
    ref = reference_from_gnss(fixes, sensor="gps")
    np.testing.assert_allclose(ref.t, [1.0, 2.0])
    np.testing.assert_allclose(ref.position, [[1, 0, 0], [2, 0, 0]])
    assert np.all(np.isnan(ref.orientation))
    np.testing.assert_allclose(ref.pose_covariance[0, :3, :3], np.diag([4.0, 4.0, 9.0]))
    assert len(reference_from_gnss(fixes)) == 3
    assert len(reference_from_gnss([])) == 0


def test_body_point_moves_the_estimate_to_the_antenna():
    # Facing north (yaw 90 deg), an antenna 1 m ahead of base_link is 1 m north of it.
    t = np.arange(3.0)
    est = traj(t, line(3), yaw=np.full(3, np.pi / 2))
    ref = traj(t, line(3) + [0.0, 1.0, 0.0])
    assert evaluate(est, ref, deltas=()).ate["rmse"] == pytest.approx(1.0)
    m = evaluate(est, ref, deltas=(), body_point=np.array([1.0, 0.0, 0.0]))
    assert m.ate["rmse"] == pytest.approx(0.0, abs=1e-12)


def test_timing_real_time_factor_and_latency_percentiles():
    # The record of every run (summary.json's "timing", metrics.json's runs): Timing.to_dict().
    lat = 1e-3 * np.arange(1, 101)  # 1..100 ms
    t = Timing.of(lat, wall_time=4.0, log_duration=100.0).to_dict()
    assert t["real_time_factor"] == pytest.approx(25.0)
    assert t["latency"]["count"] == 100
    assert t["latency"]["p50_ms"] == pytest.approx(50.5)  # midway between 50 and 51
    assert t["latency"]["p99_ms"] == pytest.approx(99.01)  # 99 + 0.01 * (100 - 99)
    empty = Timing.of(np.array([]), 0.0, 1.0).to_dict()
    assert empty["real_time_factor"] is None
    assert empty["latency"] == {"count": 0, "p50_ms": None, "p99_ms": None}


def test_no_overlap_in_time_is_an_error():
    with pytest.raises(ValueError, match="time span"):
        associate(traj([10.0, 11.0], line(2)), traj([0.0, 1.0], line(2)))


def test_figures_match_evo_own_pipeline_on_a_dense_noisy_estimate():
    # evo's command-line path: associate by interpolation, align, APE / RPE. Our glue must
    # give the same figures on a 50 Hz estimate against a 1 Hz reference.
    from evo import main_ape, main_rpe
    from evo.core import sync
    from evo.core.sync_method import SyncMethod

    from graphloc.evaluation.metrics import to_evo

    rng = np.random.default_rng(3)
    t_ref = np.arange(1.0, 120.0, 1.0)  # inside the estimate's span: evo would clamp
    t_est = np.arange(0.013, 120.0, 0.02)

    def path(t):
        return np.c_[30 * np.cos(t / 20), 20 * np.sin(t / 15), 0.02 * t]

    ref = traj(t_ref, path(t_ref), yaw=t_ref / 20)
    drift = np.c_[0.01 * t_est, -0.004 * t_est, 0 * t_est]
    est = traj(t_est, path(t_est) + drift + rng.normal(scale=0.05, size=(len(t_est), 3)),
               yaw=t_est / 20 + 0.01)
    ours = evaluate(est, ref, align=True, deltas=(50.0,))

    r, e = sync.associate_trajectories(to_evo(ref), to_evo(est), max_diff=0.02,
                                       sync_method=SyncMethod.interpolation)
    ape = main_ape.ape(r, e, PoseRelation.translation_part, align=True)
    assert ours.matched == len(r.timestamps) == 119
    assert ours.ate["rmse"] == pytest.approx(ape.stats["rmse"], rel=1e-9)
    assert ours.ate["max"] == pytest.approx(ape.stats["max"], rel=1e-9)
    rpe = main_rpe.rpe(r, e, PoseRelation.translation_part, delta=50.0, delta_unit=Unit.meters,
                       all_pairs=True, pairs_from_reference=True, align=True)
    assert ours.rpe["50m"]["rmse"] == pytest.approx(rpe.stats["rmse"], rel=1e-9)
    assert ours.rpe["50m"]["count"] == len(rpe.np_arrays["error_array"])
