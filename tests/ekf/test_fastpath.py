"""The EKF's fast paths (graphloc.ekf.fastpath) against plain implementations of the same
maths."""

import math

import numpy as np
import pytest
from reference import transition as reference_transition

from graphloc.ekf.fastpath import EYE, F_FLAT, inverse, transition
from graphloc.ekf.state import ANGLES


def _random_state(rng: np.random.Generator) -> np.ndarray:
    x = np.concatenate([
        rng.uniform(-50.0, 50.0, 3),  # position
        [rng.uniform(-math.pi, math.pi), rng.uniform(-1.4, 1.4), rng.uniform(-math.pi, math.pi)],
        rng.normal(0.0, 5.0, 3),  # body velocity
        rng.normal(0.0, 1.0, 3),  # body rates
        rng.normal(0.0, 2.0, 3),  # body acceleration
    ])
    return x


def test_fast_transition_is_robot_localizations_model_and_jacobian():
    rng = np.random.default_rng(18)
    for _ in range(2000):
        x = _random_state(rng)
        dt = float(rng.choice([rng.uniform(0.0, 0.05), rng.uniform(0.0, 1.0)]))
        got_x, got_f = transition(x, dt)
        want_x, want_f = reference_transition(x, dt)
        d = got_x - want_x
        for a in ANGLES:  # (a wrap at +-pi may land on either end)
            d[a] = math.remainder(d[a], 2 * math.pi)
        np.testing.assert_allclose(d, 0.0, atol=1e-12 * (1.0 + np.abs(want_x)).max())
        np.testing.assert_allclose(got_f, want_f, rtol=1e-12, atol=1e-12)


def test_fast_jacobian_fills_only_its_entries_and_leaves_the_identity():
    rng = np.random.default_rng(19)
    out = EYE.copy()
    for _ in range(20):
        x, dt = _random_state(rng), float(rng.uniform(0.0, 0.2))
        _, f = transition(x, dt, out)
        assert f is out
        rest = np.ones(15 * 15, dtype=bool)
        rest[F_FLAT] = False
        np.testing.assert_array_equal(f.ravel()[rest], EYE.ravel()[rest])
        np.testing.assert_array_equal(f, transition(x, dt)[1])  # a new F: the same bits


def test_fast_transition_at_zero_dt_is_the_identity():
    x = _random_state(np.random.default_rng(20))
    new, f = transition(x, 0.0)
    np.testing.assert_array_equal(new, x)
    np.testing.assert_array_equal(f, np.eye(15))


@pytest.mark.parametrize("m", [1, 2, 3, 4, 6, 9])
def test_inverse_is_the_inverse_and_numpys_bits_above_three(m):
    rng = np.random.default_rng(21 + m)
    a = rng.normal(size=(m, m))
    s = a @ a.T + np.eye(m) * 0.1
    np.testing.assert_allclose(inverse(s) @ s, np.eye(m), atol=1e-10)
    if m > 3:
        np.testing.assert_array_equal(inverse(s), np.linalg.inv(s))


def test_the_reference_jacobian_is_the_derivative_of_the_reference_model():
    rng = np.random.default_rng(22)
    for _ in range(20):
        x, dt = _random_state(rng), float(rng.uniform(0.01, 0.5))
        x[ANGLES[0]] = rng.uniform(-2.5, 2.5)  # (away from the wrap, for the differences)
        x[ANGLES[2]] = rng.uniform(-2.5, 2.5)
        _, jac = reference_transition(x, dt)
        eps = 1e-6
        for j in range(15):
            step = np.zeros(15)
            step[j] = eps
            hi, _ = reference_transition(x + step, dt)
            lo, _ = reference_transition(x - step, dt)
            np.testing.assert_allclose((hi - lo) / (2 * eps), jac[:, j], rtol=1e-5, atol=1e-5)
