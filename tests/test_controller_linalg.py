"""The baselines' small solver against LAPACK's (numpy.linalg.solve)."""

from __future__ import annotations

import numpy as np
import pytest

from rlfj.controllers.linalg import Solver


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_solver_matches_lapack_on_random_and_pivoting_systems(n):
    rng = np.random.default_rng(n)
    solve = Solver(n)
    for _ in range(50):
        A = rng.normal(size=(n, n))
        b = rng.normal(size=n)
        x = solve(A, b)
        ref = np.linalg.solve(A, b)
        np.testing.assert_allclose(x, ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(A @ x, b, rtol=1e-10, atol=1e-12)
    if n > 1:  # a zero leading pivot needs a row exchange
        A = np.eye(n)[::-1].copy()
        b = np.arange(1.0, n + 1)
        np.testing.assert_array_equal(solve(A, b), b[::-1])


def test_solver_raises_as_numpy_on_a_singular_matrix():
    A = np.array([[1.0, 2.0], [2.0, 4.0]])
    with pytest.raises(np.linalg.LinAlgError):
        Solver(2)(A, np.ones(2))
    with pytest.raises(np.linalg.LinAlgError):
        Solver(3)(np.zeros((3, 3)), np.ones(3))
