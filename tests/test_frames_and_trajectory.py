"""Rotations, static transforms and TUM files, against hand values and evo's own reader."""

import math

import numpy as np
import pytest
from evo.tools import file_interface

from graphloc.config import StaticTransform
from graphloc.frames import (
    FrameTree,
    matrix_to_quat,
    quat_to_matrix,
    quat_to_rpy,
    rpy_to_matrix,
    rpy_to_quat,
)
from graphloc.trajectory import State, Trajectory, read_tum, write_tum


def test_rpy_is_zyx_as_robot_localization():
    # yaw = 90 deg maps body x onto world y.
    np.testing.assert_allclose(rpy_to_matrix(0, 0, math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # roll = 90 deg maps body y onto world z.
    np.testing.assert_allclose(rpy_to_matrix(math.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1], atol=1e-12)


@pytest.mark.parametrize("rpy", [(0.1, -0.2, 3.0), (-3.0, 1.2, -0.5), (0.0, 0.0, 0.0)])
def test_rotation_round_trips(rpy):
    q = rpy_to_quat(*rpy)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    np.testing.assert_allclose(quat_to_rpy(q), rpy, atol=1e-12)
    r = rpy_to_matrix(*rpy)
    np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(r)), r, atol=1e-12)


def test_frame_tree_chains_and_inverts():
    tree = FrameTree(
        [
            StaticTransform(parent="base_link", child="mast", translation=(1, 0, 2)),
            StaticTransform(
                parent="mast", child="gps", translation=(0, 0.5, 0), rpy=(0, 0, math.pi)
            ),
        ]
    )
    t = tree.lookup("base_link", "gps")
    np.testing.assert_allclose(t.apply(np.array([1.0, 0, 0])), [0, 0.5, 2], atol=1e-12)
    back = tree.lookup("gps", "base_link")
    p = np.array([0.3, -2, 1])
    np.testing.assert_allclose(back.apply(t.apply(p)), p, atol=1e-12)


def test_tum_file_reads_back_in_evo(tmp_path):
    states = [
        State(t=10.0 + i, position=np.array([i, 2.0 * i, 0.5]),
              orientation=rpy_to_quat(0, 0, 0.1 * i), linear_velocity=np.zeros(3),
              angular_velocity=np.zeros(3))
        for i in range(5)
    ]
    path = tmp_path / "a.tum"
    write_tum(path, Trajectory.from_states(states))
    traj = file_interface.read_tum_trajectory_file(str(path))
    ours = read_tum(path)
    np.testing.assert_allclose(traj.timestamps, [s.t for s in states])
    np.testing.assert_allclose(traj.positions_xyz, [s.position for s in states], atol=1e-6)
    # evo keeps quaternions as (w, x, y, z).
    np.testing.assert_allclose(traj.orientations_quat_wxyz[:, [1, 2, 3, 0]],
                               [s.orientation for s in states], atol=1e-6)
    np.testing.assert_allclose(ours.position, traj.positions_xyz, atol=1e-9)
