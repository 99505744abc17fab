"""Small dense linear solves for the baseline controllers' per-sample updates.

``numpy.linalg.solve`` costs a few microseconds of Python and dispatch per call on a 7 x 7
system, more than the elimination itself; the baselines make three to five such solves per
control sample. :func:`solve` is Gaussian elimination with partial pivoting in one compiled
kernel, raising :class:`numpy.linalg.LinAlgError` for an exactly singular matrix as numpy
does.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rlfj._accel.jit import kernel

F64 = NDArray[np.float64]


@kernel
def lu_solve(A, b, x, W):  # pragma: no cover - compiled
    """x = A^-1 b by Gaussian elimination with partial pivoting on a copy of A in W (n x n+1);
    returns False when a pivot is exactly zero (A singular), True otherwise."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            W[i, j] = A[i, j]
        W[i, n] = b[i]
    for k in range(n):
        p = k
        big = abs(W[k, k])
        for i in range(k + 1, n):
            v = abs(W[i, k])
            if v > big:
                big = v
                p = i
        if big == 0.0:
            return False
        if p != k:
            for j in range(k, n + 1):
                tmp = W[k, j]
                W[k, j] = W[p, j]
                W[p, j] = tmp
        inv = 1.0 / W[k, k]
        for i in range(k + 1, n):
            f = W[i, k] * inv
            if f != 0.0:
                for j in range(k + 1, n + 1):
                    W[i, j] -= f * W[k, j]
    for i in range(n - 1, -1, -1):
        s = W[i, n]
        for j in range(i + 1, n):
            s -= W[i, j] * x[j]
        x[i] = s / W[i, i]
    return True


class Solver:
    """:func:`lu_solve` for systems of one size, with its work array bound once."""

    def __init__(self, n: int):
        self._work = np.zeros((n, n + 1))

    def __call__(self, A: F64, b: F64) -> F64:
        """A^-1 b (a new array), as ``numpy.linalg.solve(A, b)`` for a vector b."""
        x = np.empty(b.shape[0])
        if not lu_solve(A, b, x, self._work):
            raise np.linalg.LinAlgError("Singular matrix")
        return x
