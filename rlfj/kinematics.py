"""Task space: x = h_a(theta), x_dot = J_a theta_dot (the paper's eq. (2)), and the initial IK.

The task coordinates are the end-effector coordinates p (eq. (1)) chosen in the scenario
(``task.coordinates``: any of x, y, z of the task frame's origin in the world frame), augmented
with kinematic functions for redundant arms (configuration control, Seraji 1989):

* ``joint``: one joint angle theta_j; its Jacobian row is the unit row e_j, J_dot row zero.
* ``link_coordinate``: one world coordinate of a link origin; its rows are that link's linear
  Jacobian row and the row of its classical derivative.

All evaluations go through a :class:`rlfj.robot.model.Kinematics` object, so a controller
evaluates them at the *measured* state on its own copy of the skeleton.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rlfj.errors import ModelError, did_you_mean
from rlfj.robot.model import Kinematics

F64 = NDArray[np.float64]

_LINEAR_ROW = {"x": 3, "y": 4, "z": 5}  # rows of DART's world Jacobian (angular rows first)


@dataclass(frozen=True)
class _Row:
    kind: str  # "link" (a world coordinate of a body origin) or "joint"
    body: int  # body index for "link"
    index: int  # 0..2 (x, y, z) for "link"; joint index for "joint"


class TaskSpace:
    """The n task coordinates of a scenario (end-effector coordinates + augmentation).

    ``names`` are the coordinate names (``x``, ``y``, ... then the augmentation names).
    """

    def __init__(
        self,
        kin: Kinematics,
        joint_names: Sequence[str],
        frame: str,
        coordinates: Sequence[str],
        augment: Sequence[object] = (),
    ):
        self.kin = kin
        self.joint_names = tuple(joint_names)
        self.n = len(self.joint_names)
        self.frame = frame
        frame_idx = kin.body_index(frame)
        rows: list[_Row] = []
        names: list[str] = []
        for c in coordinates:
            if c not in _LINEAR_ROW:
                raise ModelError(f"task coordinate '{c}' is not supported yet (use x, y, z)")
            rows.append(_Row("link", frame_idx, _LINEAR_ROW[c] - 3))
            names.append(c)
        for aug in augment:
            atype = getattr(aug, "type", "")
            aname = getattr(aug, "name", "")
            if atype == "joint":
                jname = getattr(aug, "joint", "")
                if jname not in self.joint_names:
                    raise ModelError(
                        f"task.augment '{aname}': unknown joint '{jname}'"
                        f"{did_you_mean(jname, self.joint_names)}"
                    )
                rows.append(_Row("joint", -1, self.joint_names.index(jname)))
            elif atype == "link_coordinate":
                rows.append(
                    _Row("link", kin.body_index(getattr(aug, "link", "")),
                         "xyz".index(getattr(aug, "coordinate", "x")))
                )
            else:
                raise ModelError(f"task.augment '{aname}': type '{atype}' is not supported yet")
            names.append(aname)
        self.names = tuple(names)
        self.m = len(coordinates)
        if len(rows) != self.n:
            raise ModelError(
                f"the task has {len(rows)} coordinates ({', '.join(names)}) but the arm has "
                f"{self.n} actuated joints ({', '.join(self.joint_names)}); "
                f"add {self.n - len(rows)} task.augment entries"
                if len(rows) < self.n
                else f"the task has {len(rows)} coordinates but the arm has only {self.n} joints"
            )
        self._rows = tuple(rows)
        self._bodies = sorted({r.body for r in rows if r.kind == "link"})
        self.frame_index = frame_idx

    def evaluate(self, x: F64, J: F64, Jdot: F64 | None = None) -> None:
        """Fill x = h_a(theta), J = J_a(theta) and (optionally) J_dot = dJ_a/dt at the
        kinematic model's current state."""
        kin = self.kin
        cache: dict[int, tuple[F64, F64, F64 | None]] = {}
        for b in self._bodies:
            cache[b] = (
                kin.position(b),
                kin.jacobian(b),
                kin.jacobian_deriv(b) if Jdot is not None else None,
            )
        for i, r in enumerate(self._rows):
            if r.kind == "link":
                p, Jw, Jwd = cache[r.body]
                x[i] = p[r.index]
                J[i] = Jw[3 + r.index]
                if Jdot is not None:
                    assert Jwd is not None
                    Jdot[i] = Jwd[3 + r.index]
            else:  # joint
                x[i] = self._theta_of(r.index)
                J[i] = 0.0
                J[i, r.index] = 1.0
                if Jdot is not None:
                    Jdot[i] = 0.0

    def _theta_of(self, j: int) -> float:
        return float(self.kin._skel.getPosition(j))

    def world_position(self) -> F64:
        """World position of the task frame origin."""
        return self.kin.position(self.frame_index)

    def at(self, q: F64, qd: F64 | None = None) -> tuple[F64, F64, F64]:
        """(x, J_a, J_a_dot) at (q, q_dot) — moves the kinematic model (convenience, allocates)."""
        self.kin.set_state(np.asarray(q, float), np.zeros(self.n) if qd is None else qd)
        x = np.zeros(self.n)
        J = np.zeros((self.n, self.n))
        Jd = np.zeros((self.n, self.n))
        self.evaluate(x, J, Jd)
        return x, J, Jd


def solve_ik(
    task: TaskSpace,
    q0: F64,
    x_target: F64,
    mask: F64 | None = None,
    damping: float = 1e-3,
    tol: float = 1e-10,
    max_iter: int = 500,
) -> F64:
    """Damped least squares from ``q0`` to h_a(q) = x_target on the coordinates where
    ``mask`` is 1 (all by default). Raises ModelError when x_target cannot be reached."""
    n = task.n
    q = np.asarray(q0, dtype=float).copy()
    w = np.ones(n) if mask is None else np.asarray(mask, dtype=float)
    x = np.zeros(n)
    J = np.zeros((n, n))
    err = np.inf
    for _ in range(max_iter):
        task.kin.set_state(q, np.zeros(n))
        task.evaluate(x, J)
        r = w * (x_target - x)
        err = float(np.linalg.norm(r))
        if err < tol:
            return q
        Jw = J * w[:, None]
        lam2 = damping**2 * (1.0 + err)
        dq = Jw.T @ np.linalg.solve(Jw @ Jw.T + lam2 * np.eye(n), r)
        step = float(np.linalg.norm(dq))
        if step > 0.5:
            dq *= 0.5 / step
        q = q + dq
    if err > 1e-6:
        raise ModelError(
            "initial IK failed: cannot reach x_d(0) = "
            + np.array2string(x_target, precision=4)
            + f" from initial.q (residual {err:.3g}); move initial.q closer or change the trajectory"
        )
    return q
