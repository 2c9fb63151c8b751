"""Rotations, static transforms and TUM files, against hand values and evo's own reader."""

import math

import numpy as np
import pytest
from evo.tools import file_interface

from graphloc.config import StaticTransform
from graphloc.errors import LogError
from graphloc.frames import (
    FrameTree,
    matrix_to_quat,
    quat_to_matrix,
    quat_to_rpy,
    rpy_to_matrix,
    rpy_to_quat,
)
from graphloc.trajectory import (
    State,
    Trajectory,
    extrapolated,
    read_csv,
    read_tum,
    write_tum,
)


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


def test_a_csv_of_the_tum_columns_reads_as_the_tum_file(tmp_path):
    # t,x,y,z,qx,qy,qz,qw comma-separated, a header first (a reference users export): the
    # same poses as the TUM file of those rows; a CSV of other columns is named.
    rows = np.array([[10.0 + i, i, 2.0 * i, 0.5, *rpy_to_quat(0, 0, 0.1 * i)]
                     for i in range(5)])
    lines = [[f"{v!r}" for v in r.tolist()] for r in rows]
    (tmp_path / "a.tum").write_text("".join(" ".join(v) + "\n" for v in lines))
    (tmp_path / "a.csv").write_text("t,x,y,z,qx,qy,qz,qw\n"
                                    + "".join(",".join(v) + "\n" for v in lines))
    tum, csv = read_tum(tmp_path / "a.tum"), read_csv(tmp_path / "a.csv")
    np.testing.assert_array_equal(csv.t, tum.t)
    np.testing.assert_array_equal(csv.position, rows[:, 1:4])
    np.testing.assert_array_equal(csv.orientation, tum.orientation)
    (tmp_path / "b.csv").write_text("t,x,y\n1.0,2.0,3.0\n")
    with pytest.raises(LogError) as exc:
        read_csv(tmp_path / "b.csv")
    assert exc.value.path == str(tmp_path / "b.csv") and "this one 3" in exc.value.message


def test_a_state_extrapolated_at_its_twist_matches_the_arc_by_hand():
    # Heading north (yaw 90 deg), driving 2 m/s forward and turning left at 0.4 rad/s,
    # carried 0.05 s ahead. By hand: the arc's chord, 2 v sin(w dt / 2) / w = 0.09999833 m,
    # points 0.01 rad left of north; first order gives the 0.1 m north alone, 1 mm off
    # sideways (w v dt^2 / 2), far under what a node predicts for. The yaw grows by 0.02.
    q = np.array([0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    twist_cov = np.diag([0.04, 0.01, 0.0, 0.0, 0.0, 0.0025])
    state = State(3.0, np.array([1.0, 2.0, 0.0]), q, np.array([2.0, 0.0, 0.0]),
                  np.array([0.0, 0.0, 0.4]), np.eye(6) * 0.01, twist_cov)
    out = extrapolated(state, 3.05)
    assert out.t == 3.05
    chord = 2.0 * 2.0 * math.sin(0.01) / 0.4
    arc_end = [1.0 - chord * math.sin(0.01), 2.0 + chord * math.cos(0.01), 0.0]
    np.testing.assert_allclose(out.position, arc_end, atol=1.1e-3)
    np.testing.assert_allclose(out.position, [1.0, 2.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(quat_to_rpy(out.orientation), [0.0, 0.0, math.pi / 2 + 0.02],
                               atol=1e-12)
    # The covariance grows by the twist's over dt, forward speed now along world y: 0.04 and
    # 0.01 m^2/s^2 times 0.0025 s^2 onto y and x, 0.0025 rad^2/s^2 onto yaw.
    np.testing.assert_allclose(np.diag(out.pose_covariance),
                               [0.01 + 0.01 * 0.0025, 0.01 + 0.04 * 0.0025, 0.01, 0.01, 0.01,
                                0.01 + 0.0025 * 0.0025], atol=1e-15)
    assert extrapolated(state, 2.9) is state  # never backwards


def test_extrapolation_turns_about_the_body_axis():
    # Rolled 90 deg (body z along world -y), turning at 1 rad/s about body z for 0.1 s: the
    # body x axis tilts up toward world z, (cos 0.1, 0, sin 0.1). A turn about world z (the
    # rotation on the wrong side) would swing it toward world y instead.
    q = np.array([math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)])
    state = State(0.0, np.zeros(3), q, np.zeros(3), np.array([0.0, 0.0, 1.0]))
    x_axis = quat_to_matrix(extrapolated(state, 0.1).orientation)[:, 0]
    np.testing.assert_allclose(x_axis, [math.cos(0.1), 0.0, math.sin(0.1)], atol=1e-12)
    assert extrapolated(state, math.inf) is state
