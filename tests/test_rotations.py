"""graphloc.frames' rotation helpers: the row form (Python floats, the EKF's per-message
paths) and the array form agree to the last bit, and both are the rotations they name."""

import math

import numpy as np
import pytest

from graphloc.frames import (
    apply_rows,
    cross,
    matrix_to_quat,
    matrix_to_rpy,
    mul_rows,
    quat_rows,
    quat_rpy,
    quat_to_matrix,
    quat_to_rpy,
    rows_rpy,
    rpy_rotate_many,
    rpy_rows,
    rpy_rows_and_derivatives,
    rpy_to_matrix,
    rpy_to_quat,
    transpose_rows,
)


def _angles(rng):
    return (rng.uniform(-math.pi, math.pi), rng.uniform(-1.5, 1.5), rng.uniform(-math.pi, math.pi))


def test_array_helpers_are_the_row_helpers_bit_for_bit():
    rng = np.random.default_rng(30)
    for _ in range(2000):
        rpy = _angles(rng)
        q = rng.normal(size=4) * rng.choice([1e-3, 1.0, 1e3])
        assert np.array_equal(rpy_to_matrix(*rpy), np.array(rpy_rows(*rpy)))
        assert np.array_equal(quat_to_matrix(q), np.array(quat_rows(q)))
        assert np.array_equal(quat_to_rpy(q), np.array(quat_rpy(q)))
        assert quat_rpy(q) == rows_rpy(quat_rows(q))  # its five entries, the same expressions
        r = rpy_to_matrix(*rpy)
        assert np.array_equal(matrix_to_rpy(r), np.array(rows_rpy(r.tolist())))
        assert rpy_rows_and_derivatives(*rpy)[0] == rpy_rows(*rpy)


def test_rpy_is_zyx_and_round_trips():
    rng = np.random.default_rng(31)
    for _ in range(200):
        rpy = _angles(rng)
        r, p, y = rpy
        rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
        ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
        rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
        np.testing.assert_allclose(rpy_to_matrix(*rpy), rz @ ry @ rx, atol=1e-15)
        np.testing.assert_allclose(rows_rpy(rpy_rows(*rpy)), rpy, atol=1e-9)
        q = rpy_to_quat(*rpy)
        assert q[3] >= 0.0
        np.testing.assert_allclose(q, matrix_to_quat(rpy_to_matrix(*rpy)), atol=1e-14)
        np.testing.assert_allclose(quat_to_matrix(q), rpy_to_matrix(*rpy), atol=1e-14)


def test_a_zero_quaternion_reads_as_the_identity():
    assert quat_rows(np.zeros(4)) == ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    assert quat_rpy(np.zeros(4)) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("seed", [32, 33, 34])
def test_rotation_derivatives_are_the_finite_differences(seed):
    rng = np.random.default_rng(seed)
    rpy = np.array(_angles(rng))
    _, *derivatives = rpy_rows_and_derivatives(*rpy)
    eps = 1e-6
    for j, d in enumerate(derivatives):
        step = np.zeros(3)
        step[j] = eps
        numeric = (rpy_to_matrix(*(rpy + step)) - rpy_to_matrix(*(rpy - step))) / (2 * eps)
        np.testing.assert_allclose(np.array(d), numeric, atol=1e-8)


def test_row_products_and_the_batched_rotation():
    rng = np.random.default_rng(35)
    a, b = rpy_rows(*_angles(rng)), rpy_rows(*_angles(rng))
    v = tuple(rng.normal(size=3).tolist())
    np.testing.assert_allclose(mul_rows(a, b), np.array(a) @ np.array(b), atol=1e-15)
    np.testing.assert_allclose(apply_rows(a, v), np.array(a) @ v, atol=1e-15)
    np.testing.assert_allclose(transpose_rows(a), np.array(a).T, atol=0)
    np.testing.assert_allclose(cross(v, (1.0, 2.0, 3.0)), np.cross(v, [1.0, 2.0, 3.0]), atol=1e-15)
    angles = np.array([_angles(rng) for _ in range(5)]).T
    got = np.array(rpy_rotate_many(np.cos(angles), np.sin(angles), *v)).T
    for k in range(5):
        np.testing.assert_allclose(got[k], rpy_to_matrix(*angles[:, k]) @ v, atol=1e-14)
