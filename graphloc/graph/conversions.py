"""GTSAM types <-> graphloc's State, and covariances between their conventions.

GTSAM perturbs a Pose3 on the right, T * Exp([dtheta, dt]): its 6x6 covariance is ordered
(rotation, translation), both in the body frame. graphloc (like nav_msgs/Odometry) orders
(x, y, z, roll, pitch, yaw) with the position in the world frame.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from graphloc.frames import matrix_to_quat, quat_to_matrix
from graphloc.trajectory import State


def rot3(q_xyzw: np.ndarray) -> gtsam.Rot3:
    return gtsam.Rot3(quat_to_matrix(np.asarray(q_xyzw, dtype=float)))


def quat(rot: gtsam.Rot3) -> np.ndarray:
    return matrix_to_quat(rot.matrix())


def body_rate_to_rpy_rate(rpy: np.ndarray) -> np.ndarray:
    """W^-1: maps a body-frame rotation increment to (roll, pitch, yaw) increments."""
    r, p = rpy[0], rpy[1]
    cp = math.cos(p)
    cp = math.copysign(max(abs(cp), 1e-6), cp)  # gimbal lock: keep it finite
    sr, cr, tp = math.sin(r), math.cos(r), math.tan(p)
    return np.array([[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr / cp, cr / cp]])


def rpy_rate_to_body_rate(rpy: np.ndarray) -> np.ndarray:
    """W: (roll, pitch, yaw) increments -> body-frame rotation increment (Z-Y-X Euler)."""
    r, p = rpy[0], rpy[1]
    sr, cr, sp, cp = math.sin(r), math.cos(r), math.sin(p), math.cos(p)
    return np.array([[1.0, 0.0, -sp], [0.0, cr, sr * cp], [0.0, -sr, cr * cp]])


def rpy_of(rot: gtsam.Rot3) -> np.ndarray:
    """Roll, pitch, yaw (Z-Y-X), as graphloc.frames.matrix_to_rpy."""
    return rot.rpy()  # one C++ call: roll(), pitch() and yaw() each compute all three


def pose_covariance_to_ros(pose: gtsam.Pose3, cov: np.ndarray) -> np.ndarray:
    """GTSAM (rot, trans) body-frame covariance -> (x y z roll pitch yaw), position in world."""
    rot = pose.rotation()
    j = np.zeros((6, 6))
    j[:3, 3:] = rot.matrix()
    j[3:, :3] = body_rate_to_rpy_rate(rpy_of(rot))
    out = j @ cov @ j.T
    return 0.5 * (out + out.T)


def rpy_covariance_to_body(rot: gtsam.Rot3, cov_rpy: np.ndarray) -> np.ndarray:
    """A 3x3 (roll, pitch, yaw) covariance -> GTSAM's body-frame rotation tangent."""
    w = rpy_rate_to_body_rate(rpy_of(rot))
    out = w @ cov_rpy @ w.T
    return 0.5 * (out + out.T)


def make_state(
    t: float,
    pose: gtsam.Pose3,
    velocity_world: np.ndarray,
    angular_velocity: np.ndarray,
    pose_cov_ros: np.ndarray | None,
    velocity_cov_world: np.ndarray | None = None,
) -> State:
    """A State: pose in the world, velocity turned into base_link (R^T v_world)."""
    rot = pose.rotation()
    r = rot.matrix()
    # C++: ~10x cheaper than frames.matrix_to_quat at IMU rate. coeffs() is Eigen's
    # (x, y, z, w) in one call, a read-only view of the quaternion: the State gets a copy.
    # (The stub's Quaternion resolves to Rot3.Quaternion, the constructor, inside Rot3.)
    q = rot.toQuaternion().coeffs()  # type: ignore[attr-defined]
    orientation = -q if q[3] < 0 else q.copy()
    twist_cov = None
    if velocity_cov_world is not None:
        twist_cov = np.zeros((6, 6))
        twist_cov[:3, :3] = r.T @ velocity_cov_world @ r
    # Positional: called at IMU rate, and keywords cost a frozen dataclass ~0.3 us more.
    return State(float(t), np.asarray(pose.translation(), dtype=float), orientation,
                 r.T @ np.asarray(velocity_world, dtype=float),
                 np.asarray(angular_velocity, dtype=float), pose_cov_ros, twist_cov)
