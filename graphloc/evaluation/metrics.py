"""Accuracy, consistency and run-time metrics of an estimate against a reference trajectory.

The maths of the field is evo's: absolute and relative pose error (``evo.core.metrics.APE``
and ``RPE`` on ``PoseRelation.translation_part``) and Umeyama's SE(3) alignment
(``PosePath3D.align``), so the figures match what ``evo_ape`` / ``evo_rpe`` print. This module
prepares the data for evo and adds what evo has no word for: errors inside and outside GNSS
dropout windows, the NEES of the position against its covariance with its chi-square band,
and run time.

Horizontal metrics (``evaluate(..., horizontal=True)``, for ``two_d_mode`` where height is
not estimated): ATE and RPE of the trajectories projected onto the x-y plane as evo's
``PosePath3D.project(Plane.XY)`` does it (z = 0, orientation reduced to its yaw), and the
NEES of x, y against the 2x2 horizontal block of the covariance (2 dof). The 3-D figures
are kept beside them.

Association: the estimate is interpolated at the reference's stamps (linear in position,
slerp in orientation: evo's ``PoseTrajectory3D.interpolate``), so a 1 Hz reference against a
10-100 Hz estimate needs no ``max_diff`` to tune. Reference stamps outside the estimate's time
span are left out (no extrapolation). Inside a gap of the estimate longer than ``max_gap``
the last estimate before the stamp is held, not interpolated: an estimator that falls
silent during a GNSS outage is charged with the estimate it last gave, not credited with a
straight line to the one it gave after the outage.

A reference without orientation (GNSS fixes) has NaN orientation rows. All metrics here are
translation metrics; the only one that touches orientation is RPE, which expresses each
relative displacement in the frame of its first pose. Where the reference has no
orientation it borrows the estimate's, and RPE becomes the norm of the world-frame
displacement error ``|(p_j - p_i)_est - (p_j - p_i)_ref|``.

Errors are estimate minus reference, in the world frame, in metres. Quaternions are
(x, y, z, w) in graphloc and (w, x, y, z) in evo: converted here, at the boundary.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from evo.core import filters, geometry
from evo.core.metrics import APE, RPE, PoseRelation, Unit
from evo.core.trajectory import PoseTrajectory3D
from scipy.stats import chi2

from graphloc.diagnostics import CHI2_95
from graphloc.measurements import FixStatus, Gnss
from graphloc.trajectory import Trajectory

STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max")
DEFAULT_DELTAS = (10.0, 50.0, 100.0)  # RPE segment lengths (m)
RPE_MAX_POSES = 2000  # RPE over all pairs is O(N^2): thin a dense reference to this many

Window = tuple[float, float]


# --- conversions -------------------------------------------------------------------------


def has_orientation(trajectory: Trajectory) -> bool:
    """False for a position-only reference (GNSS fixes): its orientation rows are NaN."""
    return len(trajectory) > 0 and bool(np.all(np.isfinite(trajectory.orientation)))


def to_evo(trajectory: Trajectory, name: str | None = None) -> PoseTrajectory3D:
    """graphloc Trajectory -> evo PoseTrajectory3D (quaternions xyzw -> wxyz)."""
    q = trajectory.orientation
    if not has_orientation(trajectory):
        q = np.tile([0.0, 0.0, 0.0, 1.0], (len(trajectory), 1))
    return PoseTrajectory3D(
        positions_xyz=np.asarray(trajectory.position, dtype=float),
        orientations_quat_wxyz=np.asarray(q, dtype=float)[:, [3, 0, 1, 2]],
        timestamps=np.asarray(trajectory.t, dtype=float),
        name=name,
    )


def reference_from_gnss(fixes: Iterable[object], sensor: str | None = None) -> Trajectory:
    """GNSS fixes (e.g. those withheld from the estimators) as a position-only reference.

    Keeps ``Gnss`` measurements with a local ENU ``position`` and a fix (optionally only
    those of ``sensor``), sorted by time. Orientation is unknown (NaN); the fixes' ENU
    covariance becomes the position block of ``pose_covariance``, so NEES can account for
    the reference's own noise. The positions are the antenna's: pass its lever arm as
    ``body_point`` to ``evaluate`` to compare like with like.
    """
    kept = [
        f
        for f in fixes
        if isinstance(f, Gnss)
        and f.position is not None
        and f.status != FixStatus.NO_FIX
        and (sensor is None or f.sensor == sensor)
    ]
    kept.sort(key=lambda f: f.t)
    n = len(kept)
    if n == 0:
        return Trajectory.empty()
    cov = np.full((n, 6, 6), np.nan)  # rotation block: unknown
    cov[:, :3, :3] = np.stack([np.asarray(f.covariance, dtype=float) for f in kept])
    if not np.all(np.isfinite(cov[:, :3, :3])):
        cov = None
    z3 = np.zeros((n, 3))
    return Trajectory(
        t=np.array([f.t for f in kept], dtype=float),
        position=np.stack([np.asarray(f.position, dtype=float) for f in kept]),
        orientation=np.full((n, 4), np.nan),
        linear_velocity=z3,
        angular_velocity=z3.copy(),
        pose_covariance=cov,
    )


# --- association and alignment -----------------------------------------------------------


@dataclass
class Matched:
    """Reference and estimate at the same stamps, as evo trajectories, with covariances."""

    ref: PoseTrajectory3D
    est: PoseTrajectory3D
    est_cov: np.ndarray | None  # (M, 3, 3) estimate position covariance, world frame
    ref_cov: np.ndarray | None  # (M, 3, 3) reference position covariance, if it has one
    ref_has_orientation: bool
    held: int = 0  # stamps in a gap of the estimate, given its last state before the gap
    alignment: np.ndarray | None = None  # 4x4 SE(3) applied to the estimate, if aligned

    @property
    def t(self) -> np.ndarray:
        return self.ref.timestamps

    def __len__(self) -> int:
        return len(self.ref.timestamps)


def associate(
    reference: Trajectory,
    estimate: Trajectory,
    max_gap: float = 2.0,
    body_point: np.ndarray | None = None,
) -> Matched:
    """Interpolate ``estimate`` at the stamps of ``reference`` (see the module docstring).

    ``body_point`` (3,) moves the estimate from base_link to a point fixed in base_link
    (e.g. the GNSS antenna, to compare with raw fixes): p + R p_body. Its covariance is
    interpolated element-wise (a convex blend of covariances stays one); the rotation's
    contribution to a moved point's covariance is ignored.
    """
    if len(estimate) < 2:
        raise ValueError(f"the estimate has {len(estimate)} states; interpolation needs 2")
    order = np.argsort(estimate.t, kind="stable")
    estimate = estimate.slice(order)
    te, tr = estimate.t, np.asarray(reference.t, dtype=float)

    idx = np.clip(np.searchsorted(te, tr, side="left"), 1, len(te) - 1)
    keep = (tr >= te[0]) & (tr <= te[-1])
    if not np.any(keep):
        raise ValueError(
            "no reference stamp falls inside the estimate's time span "
            f"[{te[0]:.3f}, {te[-1]:.3f}] s (reference: [{tr.min():.3f}, {tr.max():.3f}] s)"
        )
    t, idx = tr[keep], idx[keep]
    # In a gap longer than max_gap, hold the last estimate before t (what a consumer had
    # then) instead of interpolating across it: an outage is measured, not bridged.
    on_sample = (te[idx] == t) | (te[idx - 1] == t)
    hold = (te[idx] - te[idx - 1] > max_gap) & ~on_sample
    query = np.where(hold, te[idx - 1], t)

    interpolated = to_evo(estimate).interpolate(query)
    positions = interpolated.positions_xyz
    if body_point is not None:
        rot = np.array(interpolated.poses_se3)[:, :3, :3]
        positions = positions + rot @ np.asarray(body_point, dtype=float)
    est = PoseTrajectory3D(
        positions_xyz=positions,
        orientations_quat_wxyz=interpolated.orientations_quat_wxyz,
        timestamps=t,
    )

    est_cov = None
    if estimate.pose_covariance is not None:
        p = estimate.pose_covariance[:, :3, :3]
        dt = te[idx] - te[idx - 1]
        frac = np.where(dt > 0, (query - te[idx - 1]) / np.where(dt > 0, dt, 1.0), 0.0)
        frac = np.clip(frac, 0.0, 1.0)[:, None, None]
        est_cov = (1 - frac) * p[idx - 1] + frac * p[idx]

    ref_ok = has_orientation(reference)
    ref_q = (
        np.asarray(reference.orientation)[keep][:, [3, 0, 1, 2]]
        if ref_ok
        else est.orientations_quat_wxyz  # borrowed: see the module docstring
    )
    ref = PoseTrajectory3D(
        positions_xyz=np.asarray(reference.position, dtype=float)[keep],
        orientations_quat_wxyz=ref_q,
        timestamps=t,
    )
    ref_cov = None
    if reference.pose_covariance is not None:
        ref_cov = np.asarray(reference.pose_covariance)[keep][:, :3, :3]
    return Matched(ref, est, est_cov, ref_cov, ref_ok, held=int(hold.sum()))


def project_xy(matched: Matched) -> Matched:
    """Reference and estimate projected onto the x-y plane: z = 0, each orientation reduced
    to its yaw, covariances cut to their x-y block (z row and column zero).

    The same as evo's ``PosePath3D.project(Plane.XY)`` (yaw = the z angle of the static
    xyz Euler decomposition), vectorized: evo's loops in Python over every pose, and a
    50 Hz ground truth has tens of thousands.
    """

    def flat(traj: PoseTrajectory3D) -> PoseTrajectory3D:
        w, x, y, z = np.asarray(traj.orientations_quat_wxyz, dtype=float).T
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        q = np.zeros((len(yaw), 4))
        q[:, 0], q[:, 3] = np.cos(yaw / 2), np.sin(yaw / 2)
        p = np.array(traj.positions_xyz, dtype=float)
        p[:, 2] = 0.0
        return PoseTrajectory3D(positions_xyz=p, orientations_quat_wxyz=q,
                                timestamps=np.array(traj.timestamps))

    def cut(cov: np.ndarray | None) -> np.ndarray | None:
        if cov is None:
            return None
        out = np.zeros_like(cov)
        out[:, :2, :2] = cov[:, :2, :2]
        return out

    return Matched(flat(matched.ref), flat(matched.est), cut(matched.est_cov),
                   cut(matched.ref_cov), matched.ref_has_orientation, matched.held,
                   matched.alignment)


def align_se3(matched: Matched) -> Matched:
    """Umeyama SE(3) alignment of the estimate onto the reference (evo), positions only.

    Rotates the estimate's covariances with it. Raises evo's GeometryException when the
    matched positions are collinear (a straight drive), where the rotation is undefined.
    """
    est = copy.deepcopy(matched.est)
    r, t, _ = est.align(matched.ref)
    cov = None if matched.est_cov is None else r @ matched.est_cov @ r.T
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = r, t
    return Matched(matched.ref, est, cov, matched.ref_cov, matched.ref_has_orientation,
                   matched.held, transform)


# --- the metrics -------------------------------------------------------------------------


def stats(errors: np.ndarray) -> dict[str, float] | None:
    """evo's statistics of an error array (rmse, mean, median, std, min, max) and count."""
    e = np.asarray(errors, dtype=float)
    if e.size == 0:
        return None
    out = {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
    }
    out["count"] = int(e.size)
    return out


def position_errors(matched: Matched) -> np.ndarray:
    """(M, 3) estimate minus reference, world frame (after alignment, if aligned)."""
    return matched.est.positions_xyz - matched.ref.positions_xyz


def ate(matched: Matched) -> dict[str, float]:
    """Absolute trajectory error on translation: evo's APE, translation part (m)."""
    ape = APE(PoseRelation.translation_part)
    ape.process_data((matched.ref, matched.est))
    out = {k: float(v) for k, v in ape.get_all_statistics().items() if k in STAT_KEYS}
    out["count"] = len(matched)
    return out


def rpe_per_distance(
    matched: Matched, delta: float, rel_tol: float = 0.1, max_poses: int = RPE_MAX_POSES
) -> dict[str, float] | None:
    """Relative translation error over segments of ``delta`` metres travelled (evo's RPE).

    Segments are taken on the reference path (``pairs_from_reference``) from every pose
    (``all_pairs``, as in the KITTI odometry benchmark), so all estimators are measured on
    the same stretches; a segment counts when its length is within ``rel_tol * delta`` of
    ``delta``. ``*_pct`` are the errors in % of ``delta``. None when no segment fits.
    A reference denser than ``max_poses`` is thinned evenly first (all pairs is O(N^2)).
    """
    ref, est = matched.ref, matched.est
    if len(matched) > max_poses:
        ids = np.unique(np.linspace(0, len(matched) - 1, max_poses).round().astype(int))
        ref, est = copy.deepcopy(ref), copy.deepcopy(est)
        ref.reduce_to_ids(ids)
        est.reduce_to_ids(ids)
    if len(ref.timestamps) < 2:
        return None
    rpe = RPE(
        PoseRelation.translation_part,
        delta=delta,
        delta_unit=Unit.meters,
        rel_delta_tol=rel_tol,
        all_pairs=True,
        pairs_from_reference=True,
    )
    try:
        rpe.process_data((ref, est))
    except filters.FilterException:  # no segment of this length
        return None
    out = stats(rpe.error)
    assert out is not None
    for k in ("rmse", "mean", "median", "max"):
        out[f"{k}_pct"] = 100.0 * out[k] / delta
    out["delta_m"] = float(delta)
    return out


def window_masks(t: np.ndarray, windows: Sequence[Window]) -> list[np.ndarray]:
    """One boolean mask per window over the stamps ``t``: start <= t < end, as the stream
    withholds measurements."""
    return [(t >= start) & (t < end) for start, end in windows]


def window_errors(
    t: np.ndarray, errors: np.ndarray, windows: Sequence[Window]
) -> dict[str, Any]:
    """ATE statistics inside each dropout window, inside any, and outside all of them.

    ``errors`` are error norms at stamps ``t``. Each window also gives ``final``, the error at
    its last matched stamp: the drift accumulated by the end of the outage.
    """
    masks = window_masks(t, windows)
    per_window = []
    for (start, end), mask in zip(windows, masks, strict=True):
        s = stats(errors[mask])
        if s is not None:
            s["final"] = float(errors[mask][-1])
        per_window.append({"start": float(start), "end": float(end), "ate": s})
    inside = np.any(masks, axis=0) if masks else np.zeros(len(t), dtype=bool)
    return {
        "windows": per_window,
        "inside": stats(errors[inside]),
        "outside": stats(errors[~inside]),
    }


def _nees(e: np.ndarray, s: np.ndarray) -> np.ndarray:
    """e_k^T S_k^-1 e_k per row; NaN where S_k is not finite and positive definite."""
    out = np.full(len(e), np.nan)
    ok = np.all(np.isfinite(s), axis=(1, 2))
    ok[ok] = np.all(np.linalg.eigvalsh(s[ok]) > 0, axis=1)
    out[ok] = np.einsum("ni,ni->n", e[ok], np.linalg.solve(s[ok], e[ok][:, :, None])[:, :, 0])
    return out


def mean_band(dof: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The two-sided ``level`` band of the mean of ``n`` independent chi-square(``dof``)
    samples: [chi2.ppf(a, n dof), chi2.ppf(1 - a, n dof)] / n with a = (1 - level) / 2.

    Bar-Shalom's test of a filter's consistency. Errors are correlated from one stamp to
    the next, so their mean spreads wider than this: a strict test for long runs (the band
    narrows as 1 / sqrt(n)); the fraction inside the one-sample bound is the robust one.
    """
    a = (1.0 - level) / 2.0
    lo, hi = chi2.ppf([a, 1.0 - a], n * dof) / n
    return float(lo), float(hi)


def nees_position(matched: Matched, dims: tuple[int, ...] = (0, 1, 2)) -> dict[str, float] | None:
    """Normalized estimation error squared of the position over ``dims`` (0, 1, 2 = x y z).

    NEES_k = e_k^T S_k^-1 e_k with S = the estimate's covariance, plus the reference's when it
    has one (withheld GNSS fixes are noisy and independent of the estimate), cut to ``dims``
    (the block, not the block of the inverse: the other axes are marginalized, not held).
    Its mean is len(dims) for a consistent estimator, inside ``band_95`` (``mean_band``),
    and it stays inside the chi-square 95% bound 95% of the time (``in_95``). Samples whose
    S is not positive definite are skipped (counted). None when the estimate has no
    covariance.
    """
    if matched.est_cov is None:
        return None
    d = list(dims)
    s = matched.est_cov[:, d][:, :, d]
    if matched.ref_cov is not None:
        s = s + matched.ref_cov[:, d][:, :, d]
    nees = _nees(position_errors(matched)[:, d], s)
    ok = np.isfinite(nees)
    skipped = int((~ok).sum())
    if not np.any(ok):
        return {"count": 0, "skipped": skipped}
    bound = CHI2_95[len(d)]
    mean, count = float(np.mean(nees[ok])), int(ok.sum())
    band = mean_band(len(d), count)
    return {
        "mean": mean,
        "median": float(np.median(nees[ok])),
        "in_95": float(np.mean(nees[ok] <= bound)),
        "bound_95": bound,
        "band_95": list(band),
        "mean_in_band": band[0] <= mean <= band[1],
        "dof": len(d),
        "count": count,
        "skipped": skipped,
    }


def timing(latencies: np.ndarray, wall_time: float, log_duration: float) -> dict[str, Any]:
    """Real-time factor (log seconds per second of estimator time) and update latencies."""
    lat = np.asarray(latencies, dtype=float)
    return {
        "real_time_factor": log_duration / wall_time if wall_time > 0 else None,
        "wall_time_s": float(wall_time),
        "log_duration_s": float(log_duration),
        "latency_ms_p50": float(np.percentile(lat, 50) * 1e3) if lat.size else None,
        "latency_ms_p99": float(np.percentile(lat, 99) * 1e3) if lat.size else None,
        "updates": int(lat.size),
    }


# --- everything for one trajectory -------------------------------------------------------


@dataclass
class ErrorSeries:
    """Per-stamp errors for plots: t (M,), error (M, 3), estimate covariance (M, 3, 3)."""

    t: np.ndarray
    error: np.ndarray
    covariance: np.ndarray | None


def inside_sigma(series: ErrorSeries, n_sigma: float = 3.0) -> np.ndarray | None:
    """(3,) fraction of stamps whose error on x, y, z lies within +/- n_sigma of that axis's
    own sigma (0.9973 per axis at 3 sigma for a consistent Gaussian estimate); None without
    covariances. Stamps with a non-finite variance are left out."""
    if series.covariance is None:
        return None
    var = np.diagonal(series.covariance, axis1=1, axis2=2)
    ok = np.isfinite(var) & (var >= 0)
    inside = np.abs(series.error) <= n_sigma * np.sqrt(np.where(ok, var, 0.0))
    counts = ok.sum(axis=0)
    return np.where(counts > 0, (inside & ok).sum(axis=0) / np.maximum(counts, 1), np.nan)


@dataclass
class Metrics:
    """The metrics of one estimated trajectory against one reference."""

    ate: dict[str, float]
    rpe: dict[str, dict[str, float] | None]  # "10m" -> stats, or None without such a segment
    final_drift: float  # m, position error at the last matched stamp
    final_drift_pct: float | None  # % of the reference path length
    dropouts: dict[str, Any]  # window_errors()
    nees: dict[str, float] | None  # 3-DOF
    nees_xy: dict[str, float] | None  # 2-DOF, horizontal
    matched: int
    reference_poses: int
    path_length: float  # m, of the matched reference
    alignment: str  # "none" | "se3"
    series: ErrorSeries
    notes: list[str] = field(default_factory=list)
    # Horizontal (x, y) figures, with ``evaluate(horizontal=True)``; None otherwise.
    ate_xy: dict[str, float] | None = None
    rpe_xy: dict[str, dict[str, float] | None] | None = None
    final_drift_xy: float | None = None

    @property
    def horizontal(self) -> bool:
        return self.ate_xy is not None

    def to_dict(self) -> dict[str, Any]:
        return {
            "alignment": self.alignment,
            "horizontal": self.horizontal,
            "matched": self.matched,
            "reference_poses": self.reference_poses,
            "path_length_m": self.path_length,
            "ate": self.ate,
            "rpe": self.rpe,
            "final_drift_m": self.final_drift,
            "final_drift_pct": self.final_drift_pct,
            "dropouts": self.dropouts,
            "nees": self.nees,
            "nees_xy": self.nees_xy,
            "ate_xy": self.ate_xy,
            "rpe_xy": self.rpe_xy,
            "final_drift_xy_m": self.final_drift_xy,
            "notes": self.notes,
        }


def evaluate(
    estimate: Trajectory,
    reference: Trajectory,
    windows: Sequence[Window] = (),
    align: bool = False,
    deltas: Sequence[float] = DEFAULT_DELTAS,
    max_gap: float = 2.0,
    body_point: np.ndarray | None = None,
    horizontal: bool = False,
) -> Metrics:
    """All metrics of ``estimate`` against ``reference`` (no alignment unless ``align``);
    ``horizontal``: ATE and RPE on the x-y plane as well (``project_xy``, after any
    alignment). NEES is given in 3-D and in x-y always: it costs nothing."""
    matched = associate(reference, estimate, max_gap=max_gap, body_point=body_point)
    notes = []
    if len(matched) < len(reference):
        notes.append(
            f"{len(reference) - len(matched)} of {len(reference)} reference stamps lie outside "
            "the estimate's time span and are not measured"
        )
    if matched.held:
        notes.append(
            f"{matched.held} reference stamps fall in gaps of the estimate longer than "
            f"{max_gap} s: measured against the last estimate before the gap"
        )
    alignment = "none"
    if align:
        try:
            matched = align_se3(matched)
            alignment = "se3"
        except geometry.GeometryException as exc:
            notes.append(f"SE(3) alignment impossible ({exc}); errors are unaligned")

    errors = position_errors(matched)
    norms = np.linalg.norm(errors, axis=1)
    path_length = float(np.sum(np.linalg.norm(np.diff(matched.ref.positions_xyz, axis=0), axis=1)))
    final = float(norms[-1])
    flat = project_xy(matched) if horizontal else None
    return Metrics(
        ate=ate(matched),
        rpe={f"{d:g}m": rpe_per_distance(matched, d) for d in deltas},
        final_drift=final,
        final_drift_pct=100.0 * final / path_length if path_length > 0 else None,
        dropouts=window_errors(matched.t, norms, windows),
        nees=nees_position(matched),
        nees_xy=nees_position(matched, (0, 1)),
        matched=len(matched),
        reference_poses=len(reference),
        path_length=path_length,
        alignment=alignment,
        series=ErrorSeries(matched.t.copy(), errors, matched.est_cov),
        notes=notes,
        ate_xy=None if flat is None else ate(flat),
        rpe_xy=None if flat is None else {f"{d:g}m": rpe_per_distance(flat, d) for d in deltas},
        final_drift_xy=None if flat is None else float(np.linalg.norm(errors[-1, :2])),
    )
