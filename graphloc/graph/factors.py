"""Measurements -> native GTSAM factors (no Python CustomFactor: 24 us vs 2 us each, and
far worse called back from GTSAM's threads).

Key layout: X(i) pose of base_link at keyframe i, V(i) its world-frame velocity, B(i) the
IMU bias, A(j, i) the world-from-reference alignment of heading source j at keyframe i.
A GNSS receiver j whose errors have a bias (graphloc.gnss_error), at keyframes with its
fixes: P(j, i) its antenna's world position, G(j, i) minus its bias (the world position of
the origin of the frame its fixes are in), and L(j, i) its lever arm, held to the
configured one, so that P = X * L (ReferenceFrameFactor) and a fix z = P - G
(BetweenFactorPoint3): all native.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from graphloc.graph.conversions import rpy_covariance_to_body

__all__ = ["A", "B", "G", "L", "P", "V", "X"]


def A(source: int, index: int) -> int:
    """The alignment key of heading source ``source`` (0, 1, ...) at keyframe ``index``:
    upper-case symbols 'A', 'C', 'D', ... (X, V, B are lower case)."""
    return gtsam.symbol(ALIGNMENT_CHARS[source], index)


ALIGNMENT_CHARS = "ACDEFGHIJKLMNOPQRSTUVWY"


def G(receiver: int, index: int) -> int:
    """Minus the GNSS bias (a Point3, ENU m) of receiver ``receiver`` at keyframe ``index``."""
    return gtsam.symbol(GNSS_BIAS_CHARS[receiver], index)


def P(receiver: int, index: int) -> int:
    """The antenna position (a Point3, ENU m) of receiver ``receiver`` at keyframe ``index``."""
    return gtsam.symbol(GNSS_ANTENNA_CHARS[receiver], index)


def L(receiver: int, index: int) -> int:
    """The lever arm (a Point3 in base_link, m) of receiver ``receiver`` at keyframe
    ``index``: one per fix, each held to the configured arm by its prior. (One arm shared
    by every fix tied them all together in the Bayes tree: on husky_bag1 + /fix, isam2 ran
    at 12.5x real time with it and 22.8x with one per fix, every RMSE the same.)"""
    return gtsam.symbol(GNSS_ARM_CHARS[receiver], index)


GNSS_BIAS_CHARS, GNSS_ANTENNA_CHARS, GNSS_ARM_CHARS = "ghjk", "mnop", "rstu"
POINT_CHARS = GNSS_BIAS_CHARS + GNSS_ANTENNA_CHARS + GNSS_ARM_CHARS  # every Point3 key

BIG_VARIANCE = 1e6  # "not measured": a direction the factor leaves practically free

# nonholonomic_factor's information: the rotation left free, the translation block to fill.
_ROTATION_FREE_INFO = np.zeros((6, 6))
_ROTATION_FREE_INFO[:3, :3] = np.eye(3) / BIG_VARIANCE


def gaussian(cov: np.ndarray) -> gtsam.noiseModel.Base:
    """A full Gaussian from a covariance (symmetrized, tiny eigenvalues lifted)."""
    cov = np.asarray(cov, dtype=float)
    cov = 0.5 * (cov + cov.T)
    var = np.diag(cov)
    if not (cov - np.diag(var)).any():
        return gtsam.noiseModel.Diagonal.Variances(np.maximum(var, 1e-12))
    try:  # the common case, well conditioned: no eigendecomposition (4x faster)
        if np.linalg.cholesky(cov).diagonal().min() > 1e-6:
            return gtsam.noiseModel.Gaussian.Covariance(cov)
    except np.linalg.LinAlgError:
        pass
    w, u = np.linalg.eigh(cov)
    cov = (u * np.maximum(w, 1e-12)) @ u.T
    return gtsam.noiseModel.Gaussian.Covariance(cov)


def robust(model: gtsam.noiseModel.Base, kernel: str, width: float) -> gtsam.noiseModel.Base:
    """Wrap a noise model in a Huber or Cauchy M-estimator (width in sigmas)."""
    m = gtsam.noiseModel.mEstimator
    if kernel == "huber":
        return gtsam.noiseModel.Robust.Create(m.Huber.Create(width), model)
    if kernel == "cauchy":
        return gtsam.noiseModel.Robust.Create(m.Cauchy.Create(width), model)
    return model


def gnss_factor(
    key: int, antenna_world: np.ndarray, cov: np.ndarray, lever_arm: np.ndarray,
    kernel: str = "none", width: float = 1.345,
) -> gtsam.NonlinearFactor:
    """Antenna position in the world. GPSFactorArm when the antenna is off base_link."""
    model = robust(gaussian(cov), kernel, width)
    if np.allclose(lever_arm, 0.0):
        return gtsam.GPSFactor(key, np.asarray(antenna_world, float), model)
    return gtsam.GPSFactorArm(key, np.asarray(antenna_world, float), np.asarray(lever_arm, float),
                              model)


def antenna_factor(arm_key: int, pose_key: int, antenna_key: int,
                   sigma: float = 1e-4) -> gtsam.NonlinearFactor:
    """P = X * L: the antenna is the lever arm's point of base_link (held to ``sigma`` m)."""
    return gtsam.ReferenceFrameFactorPoint3Pose3(arm_key, pose_key, antenna_key,
                                                 gtsam.noiseModel.Isotropic.Sigma(3, sigma))


def biased_fix_factor(offset_key: int, antenna_key: int, fix: np.ndarray, cov: np.ndarray,
                      kernel: str = "none", width: float = 1.345) -> gtsam.NonlinearFactor:
    """A fix z = P + b + white noise of ``cov``, with G = -b: z = P - G."""
    return gtsam.BetweenFactorPoint3(offset_key, antenna_key, np.asarray(fix, dtype=float),
                                     robust(gaussian(cov), kernel, width))


def gauss_markov_factor(prev_key: int, key: int, phi: float, cov: np.ndarray
                        ) -> gtsam.NonlinearFactor:
    """g_k = phi g_(k-1) + w, w ~ N(0, ``cov``): a first-order Gauss-Markov step. Linear,
    so a JacobianFactor in a LinearContainerFactor is exact (Point3's chart is x - x0), and
    native: a Python CustomFactor, called back from GTSAM's threads, took 1.4 s to
    linearize on a 150 s log where the rest took 0.01 s."""
    w = np.linalg.inv(np.linalg.cholesky(0.5 * (cov + cov.T)))
    jf = gtsam.JacobianFactor(prev_key, -phi * w, key, w, np.zeros(3),
                              gtsam.noiseModel.Unit.Create(3))
    point = gtsam.Values()
    point.insert(prev_key, point3=np.zeros(3))
    point.insert(key, point3=np.zeros(3))
    return gtsam.LinearContainerFactor(jf, point)


def _unfused_free(cov: np.ndarray, fused: tuple[bool, ...]) -> np.ndarray:
    """A copy of ``cov`` whose unfused axes are uncorrelated and get a huge variance."""
    c = np.array(cov, dtype=float)
    for i, on in enumerate(fused):
        if not on:
            c[i, :] = 0.0
            c[:, i] = 0.0
            c[i, i] = BIG_VARIANCE
    return c


def rotation_prior(
    key: int, rot: gtsam.Rot3, cov_rpy: np.ndarray, fused: tuple[bool, bool, bool],
    guess: gtsam.Rot3 | None = None,
) -> gtsam.NonlinearFactor:
    """Prior on a pose's orientation; unfused angles among (roll, pitch, yaw) get a huge variance.

    The unfused angles of the measurement are replaced by the current guess's, so that the
    body-frame error of the fused ones is not mixed with what the sensor did not measure.
    The roll/pitch/yaw covariance is mapped into GTSAM's body-frame rotation tangent.
    """
    if guess is not None and not all(fused):
        m = [rot.roll(), rot.pitch(), rot.yaw()]
        g = [guess.roll(), guess.pitch(), guess.yaw()]
        r, p, y = (m[i] if fused[i] else g[i] for i in range(3))
        rot = gtsam.Rot3.Ypr(y, p, r)
    c = _unfused_free(cov_rpy, fused)
    return gtsam.PoseRotationPrior3D(key, rot, gaussian(rpy_covariance_to_body(rot, c)))


def translation_prior(
    key: int, position: np.ndarray, cov: np.ndarray, fused: tuple[bool, bool, bool]
) -> gtsam.NonlinearFactor:
    """Prior on a pose's world position; unfused axes get a huge variance."""
    c = _unfused_free(cov, fused)
    return gtsam.PoseTranslationPrior3D(key, np.asarray(position, float), gaussian(c))


def planar_prior(
    key: int, guess: gtsam.Pose3, z: float, z_sigma: float, roll_pitch_sigma: float
) -> gtsam.NonlinearFactor:
    """two_d_mode: a loose prior holding z, roll and pitch near (z, 0, 0).

    A PriorFactorPose3 about the pose's own x, y and yaw, with those three left free
    (huge sigma): a native factor acting only on the out-of-plane directions.
    """
    free = np.sqrt(BIG_VARIANCE)
    t = guess.translation()
    target = gtsam.Pose3(gtsam.Rot3.Rz(guess.rotation().yaw()), np.array([t[0], t[1], z]))
    sigmas = np.array([roll_pitch_sigma, roll_pitch_sigma, free, free, free, z_sigma])
    return gtsam.PriorFactorPose3(key, target, gtsam.noiseModel.Diagonal.Sigmas(sigmas))


def between_factor(
    key_from: int, key_to: int, increment: gtsam.Pose3, cov: np.ndarray
) -> gtsam.NonlinearFactor:
    """Relative pose (GTSAM tangent order: rotation, translation; right perturbation)."""
    return gtsam.BetweenFactorPose3(key_from, key_to, increment, gaussian(cov))


def nonholonomic_factor(key_from: int, key_to: int, rotation: gtsam.Rot3, distance: float,
                        dt: float, sigma_lateral: float, sigma_vertical: float,
                        ) -> gtsam.NonlinearFactor:
    """A wheeled vehicle neither slides sideways nor leaves the road: from one keyframe to
    the next, base_link moves along the chord of its path and not across it.

    On an arc about a fixed axis that turns the body by ``rotation`` (the preintegrated
    gyro increment), the chord lies along the body's x axis turned by half the rotation,
    Exp(phi / 2) e_x. A BetweenFactorPose3 measuring (rotation, distance along the chord)
    whose information acts only across the chord: the along-chord distance and the rotation
    are left to the other factors (both get a huge variance). The error's translation is in
    the end keyframe's frame, where the chord frame's axes are the columns of Exp(-phi / 2).

    ``sigma_*`` are densities (m/s per sqrt(Hz)) of a white side-slip and vertical velocity,
    so the constraint is worth the same whatever the keyframe period: sigma * sqrt(dt) m.
    Native (~2 us a linearization, relinearized by the solver); a Python CustomFactor on
    R^T v made ISAM2 updates and batch optimization of KITTI at 0.1 s keyframes 10-70x slower.
    """
    phi = gtsam.Rot3.Logmap(rotation)
    half = gtsam.Rot3.Expmap(phi / 2).matrix()
    axes = half.T  # Exp(-phi / 2): chord, lateral, vertical in the end frame
    span = math.sqrt(max(dt, 1e-3))
    inverse_variances = [1.0 / BIG_VARIANCE, 1.0 / (sigma_lateral * span) ** 2,
                         1.0 / (sigma_vertical * span) ** 2]
    info = _ROTATION_FREE_INFO.copy()  # one per keyframe: fewer small numpy calls
    info[3:, 3:] = (axes * inverse_variances) @ axes.T
    measured = gtsam.Pose3(rotation, distance * half[:, 0])
    return gtsam.BetweenFactorPose3(key_from, key_to, measured,
                                    gtsam.noiseModel.Gaussian.Information(info))


def aligned_pose_factor(
    align_key: int, key: int, measured: gtsam.Pose3, cov_rpy: np.ndarray,
    rot_fused: tuple[bool, bool, bool], cov_xyz: np.ndarray | None = None,
    pos_fused: tuple[bool, bool, bool] = (False, False, False),
    guess: gtsam.Pose3 | None = None,
) -> gtsam.NonlinearFactor:
    """A source's pose of base_link in its own reference frame, A^-1 X = measured, where A
    is the world-from-reference alignment: a native BetweenFactorPose3(A, X).

    Unfused angles and axes take the guess's (A^-1 X at the current estimate) and a huge
    variance, as rotation_prior does. The error is in the measured pose's body tangent:
    the roll/pitch/yaw covariance is mapped there, the reference-frame position covariance
    turned into it."""
    rot, pos = measured.rotation(), np.asarray(measured.translation(), float)
    if guess is not None:
        if not all(rot_fused):
            m, g = rot.rpy(), guess.rotation().rpy()
            r, p, y = (m[i] if rot_fused[i] else g[i] for i in range(3))
            rot = gtsam.Rot3.Ypr(y, p, r)
        gp = np.asarray(guess.translation(), float)
        pos = np.where(np.array(pos_fused), pos, gp)
    cov = np.zeros((6, 6))
    cov[:3, :3] = rpy_covariance_to_body(rot, _unfused_free(cov_rpy, rot_fused))
    c = _unfused_free(np.zeros((3, 3)) if cov_xyz is None else cov_xyz, pos_fused)
    r = rot.matrix()
    cov[3:, 3:] = r.T @ c @ r
    return gtsam.BetweenFactorPose3(align_key, key, gtsam.Pose3(rot, pos), gaussian(cov))
