"""Reference and estimate at the same stamps: the data evo's metrics take.

Association: the estimate is interpolated at the reference's stamps (linear in position,
slerp in orientation: evo's ``PoseTrajectory3D.interpolate``), so a 1 Hz reference against a
10-100 Hz estimate needs no ``max_diff`` to tune. Reference stamps outside the estimate's time
span are left out (no extrapolation). Inside a gap of the estimate longer than ``max_gap``
the last estimate before the stamp is held, not interpolated: an estimator that falls
silent during a GNSS outage is charged with the estimate it last gave, not credited with a
straight line to the one it gave after the outage.

A reference without orientation (GNSS fixes) has NaN orientation rows; where the reference
has none, its matched poses borrow the estimate's orientation (see ``metrics``: RPE is the
only figure that reads it).

Also here: the x-y projection (``project_xy``) and Umeyama's SE(3) alignment
(``align_se3``). Quaternions are (x, y, z, w) in graphloc and (w, x, y, z) in evo:
converted here, at the boundary.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from evo.core.trajectory import PoseTrajectory3D

from graphloc.trajectory import Trajectory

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

def position_errors(matched: Matched) -> np.ndarray:
    """(M, 3) estimate minus reference, world frame (after alignment, if aligned)."""
    return matched.est.positions_xyz - matched.ref.positions_xyz
