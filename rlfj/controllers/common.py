"""Helpers shared by the baseline controllers: per-joint gain vectors, the task error, and the
joint-space reference q_d(t) that a task reference x_d(t) implies on a nominal model."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from rlfj.controllers.linalg import Solver
from rlfj.errors import ModelError
from rlfj.model.kinematics import TaskSpace

F64 = NDArray[np.float64]


def vector(value: Any, n: int, what: str) -> F64:
    """A scalar (broadcast) or exactly ``n`` values, as a float array."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ModelError(f"{what}: expected a scalar or {n} values, got {arr.size}", key=what)
    return arr.copy()


def task_error(task: TaskSpace, x_d: F64, x: F64, out: F64) -> F64:
    """e = x_d - x (angles wrapped where the task space knows how)."""
    err = getattr(task, "error", None)
    if err is not None:
        return err(x_d, x, out)
    return np.subtract(x_d, x, out=out)


class JointReference:
    """q_d, q_d_dot, q_d_ddot with h_a(q_d) = x_d, J_a q_d_dot = x_d_dot and
    J_a q_d_ddot + J_a_dot q_d_dot = x_d_ddot, on the task space of a nominal model.

    q_d comes from Newton's method warm-started at the previous sample's second-order
    prediction (one or two iterations per sample); the first call starts from ``seed``.
    """

    def __init__(self, task: TaskSpace, dt: float, tol: float = 1e-12, max_iter: int = 8):
        n = task.n
        self.task = task
        self.dt = dt
        self.tol = tol
        self.max_iter = max_iter
        self.q = np.zeros(n)
        self.qd = np.zeros(n)
        self.qdd = np.zeros(n)
        self._x = np.zeros(n)
        self._r = np.zeros(n)
        self._J = np.zeros((n, n))
        self._Jd = np.zeros((n, n))
        self._zero = np.zeros(n)
        self._solve = Solver(n)
        self.started = False

    def reset(self) -> None:
        self.started = False

    def update(self, xd: F64, seed: F64) -> tuple[F64, F64, F64]:
        task, kin = self.task, self.task.kin
        q = self.q
        if not self.started:
            q[:] = seed
            self.started = True
        else:
            dt = self.dt
            q += dt * self.qd + (0.5 * dt * dt) * self.qdd
        x, r, J, Jd = self._x, self._r, self._J, self._Jd
        for _ in range(self.max_iter):
            task.compute(q, self._zero, x, J)  # compiled kinematics when the chain allows
            task_error(task, xd[0], x, r)
            if float(r @ r) < self.tol * self.tol:
                break
            q += self._solve(J, r)
        else:
            if float(r @ r) > 1e-12:
                raise ModelError(
                    f"the reference x_d left the nominal model's reach (|r| = {np.sqrt(r @ r):.3g})"
                )
        task.compute(q, self._zero, x, J)
        self.qd[:] = self._solve(J, xd[1])
        task.compute(q, self.qd, x, J, Jd)
        self.qdd[:] = self._solve(J, xd[2] - Jd @ self.qd)
        kin.set_state(q, self.qd)  # the model's state at (q_d, q_d_dot), for M and h there
        return self.q, self.qd, self.qdd
