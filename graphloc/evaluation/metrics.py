"""Accuracy and consistency metrics of an estimate against a reference trajectory.

The maths of the field is evo's: absolute and relative pose error (``evo.core.metrics.APE``
and ``RPE`` on ``PoseRelation.translation_part``) and Umeyama's SE(3) alignment
(``PosePath3D.align``), so the figures match what ``evo_ape`` / ``evo_rpe`` print. This module
prepares the data for evo and adds what evo has no word for: errors inside and outside GNSS
dropout windows, the NEES of the position against its covariance with its chi-square band.
A run's timing (real-time factor, latencies) is ``graphloc.timing.Timing``, a run's
``RunResult.timing``.

Horizontal metrics (``evaluate(..., horizontal=True)``, for ``two_d_mode`` where height is
not estimated): ATE and RPE of the trajectories projected onto the x-y plane as evo's
``PosePath3D.project(Plane.XY)`` does it (z = 0, orientation reduced to its yaw), and the
NEES of x, y against the 2x2 horizontal block of the covariance (2 dof). The 3-D figures
are kept beside them.

The parts, each in its own module: ``association`` puts the estimate at the reference's
stamps (interpolated, held across its gaps, projected onto x-y, SE(3)-aligned) as evo's
trajectories; ``consistency`` has the NEES and its chi-square band; ``reference`` makes a
reference of GNSS fixes. Their names are importable from here as well.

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
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from evo.core import filters, geometry
from evo.core.metrics import APE, RPE, PoseRelation, Unit

from graphloc.diagnostics import CHI2_95
from graphloc.evaluation.association import (
    Matched,
    align_se3,
    associate,
    has_orientation,
    position_errors,
    project_xy,
    to_evo,
)
from graphloc.evaluation.consistency import ErrorSeries, inside_sigma, mean_band, nees_position
from graphloc.evaluation.reference import reference_from_gnss
from graphloc.trajectory import Trajectory

__all__ = [  # the figures here; the rest re-exported from where they moved
    "CHI2_95", "DEFAULT_DELTAS", "ErrorSeries", "Matched", "Metrics", "Window", "align_se3",
    "associate", "ate", "evaluate", "has_orientation", "inside_sigma", "mean_band",
    "nees_position", "position_errors", "project_xy", "reference_from_gnss",
    "rpe_per_distance", "stats", "to_evo", "window_errors", "window_masks",
]

STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max")
DEFAULT_DELTAS = (10.0, 50.0, 100.0)  # RPE segment lengths (m)
RPE_MAX_POSES = 2000  # RPE over all pairs is O(N^2): thin a dense reference to this many

Window = tuple[float, float]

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

# --- everything for one trajectory -------------------------------------------------------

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
