"""The performance-based adaptive law of Colbaugh & Gallegos applied as if the joints were rigid.

The task-space part is eqs. (4), (5) unchanged (the filter w, the filtered error q, the adaptive
terms f, A, B and F_d = A x_d_dd + B x_d_d + f + k1 gamma^2 w + k2 gamma^2 e, T_d = J_a^T F_d),
but the torque loop is dropped: the motor torque is the desired link torque,

    u = T_d + f0,

which is what a rigid-arm adaptive controller commands. On a soft joint (the plant's
K(phi - theta) is not the motor torque) nothing damps the rotor-spring mode and the arm
oscillates or diverges: this controller shows what ignoring the flexibility costs.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from rlfj.controllers.base import (
    Command,
    CompiledLaw,
    Controller,
    ControllerContext,
    Measurement,
    Reference,
)
from rlfj.controllers.cg_kernel import (
    CG_ARENA,
    CG_GROUPS,
    arena_size,
    cg_update,
    pack_params,
    params_size,
)
from rlfj.controllers.common import task_error, vector
from rlfj.controllers.theory import Finding, rigid_pbac_findings
from rlfj.scenario import schema

#: the recorded groups this controller feeds (its diagnostics), by field of the arena
GROUPS = {
    g: CG_GROUPS[g] for g in ("T_d", "w", "f", "A", "B", "w_norm", "f_norm", "A_norm", "B_norm")
}


class RigidPbac(Controller):
    """The law runs in the paper's controller's kernel (:func:`cg_kernel.cg_update` with its
    ``rigid`` constant set) on an arena of the same layout; :meth:`update_reference` is the
    numpy reference."""

    Spec = schema.RigidPbac  # the section, validated as the scenario loads

    @classmethod
    def theory_findings(
        cls, spec: Any, plant_params: Mapping[str, Any], closed_loop: Any = None
    ) -> list[Finding]:
        """The adaptive law's gamma condition; the theorem itself does not apply
        (:func:`rlfj.controllers.theory.rigid_pbac_findings`)."""
        return rigid_pbac_findings(spec)

    def __init__(self, context: ControllerContext):
        super().__init__(context)
        n = self.n
        self._arena = np.zeros(arena_size(n) + params_size(n))  # state fields, then constants
        v = CG_ARENA.views(self._arena, n)
        self.x, self.J, self.Jdot, self.x_dot = v["x"], v["J"], v["Jdot"], v["x_dot"]
        self.e, self.e_dot, self.w, self.f, self.A, self.B = (
            v["e"], v["e_dot"], v["w"], v["f"], v["A"], v["B"]
        )  # fmt: skip
        self.u, self.T_d, self.norms, self.frame_pos = v["u"], v["T_d"], v["norms"], v["frame_pos"]
        self.diagnostics = {
            "T_d": self.T_d,
            "w": self.w,
            "f": self.f,
            "A": self.A.reshape(-1),
            "B": self.B.reshape(-1),
            "w_norm": self.norms[0:1],
            "f_norm": self.norms[1:2],
            "A_norm": self.norms[2:3],
            "B_norm": self.norms[3:4],
        }
        self._cmd = Command(self.u, self.diagnostics)
        self.task_signals = (self.x, self.J, self.x_dot, self.e, self.e_dot, self.frame_pos)

    @classmethod
    def example_config(cls) -> dict[str, Any]:
        return {
            "type": "rigid_pbac",
            "rate": 1000.0,
            "gains": {"k1": 0.1, "k2": 2.0, "gamma": 20.0, "sigma": 0.1, "beta": 2000.0},
        }

    def reset(self, spec: Any, rng: np.random.Generator) -> None:
        n = self.n
        g = spec.gains
        self.k1, self.k2, self.gamma = float(g.k1), float(g.k2), float(g.gamma)
        self.sigma = vector(g.sigma, 3, "controller.gains.sigma")
        self.beta = vector(g.beta, 3, "controller.gains.beta")
        self.f0 = vector(g.f0, n, "controller.gains.f0")
        state = arena_size(n)
        self._arena[:state] = 0.0
        self._pending: tuple[np.ndarray, ...] | None = None
        task = self.context.task
        angular = np.zeros(n)
        angular[np.asarray(task.angular, dtype=bool)] = 1.0
        # ka, epsilon, lambda, b and K_hat of the torque loop are not used (rigid)
        gains = np.array([self.k1, self.k2, self.gamma, 0.0, 1.0, 0.0])
        self._arena[state:] = pack_params(
            gains, self.sigma, self.beta, np.zeros(n), self.f0, np.ones(n), self.dt, angular,
            rigid=True,
        )  # fmt: skip
        self._compiled = bool(getattr(task, "compiled", False))

    def compiled_law(self) -> CompiledLaw | None:
        if not self._compiled:
            return None
        return CompiledLaw(
            cg_update, self._arena, CG_ARENA, GROUPS, RigidPbac.update, task_signals=True
        )

    def update(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        """One control period: the compiled kinematics and law (numpy without them)."""
        if not self._compiled:
            return self.update_reference(t, measurement, reference)
        ci, cf, ti, work = self.context.task.kernel_args
        theta, theta_dot, phi, phi_dot = measurement
        cg_update(
            ci, cf, ti, work, theta, theta_dot, phi, phi_dot, reference.derivs, t, self._arena
        )
        return self._cmd

    def update_reference(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        """The law in numpy on DART's kinematics (the reference of the kernel)."""
        theta, theta_dot = measurement.theta, measurement.theta_dot
        xd = reference.derivs
        task = self.context.task
        task.kin.set_state(theta, theta_dot)
        task.evaluate(self.x, self.J)
        self.frame_pos[:] = task.frame_position
        np.dot(self.J, theta_dot, out=self.x_dot)
        e = task_error(task, xd[0], self.x, self.e)
        e_dot = np.subtract(xd[1], self.x_dot, out=self.e_dot)
        k1, k2, gam = self.k1, self.k2, self.gamma
        g2 = gam * gam
        w, f, A, B = self.w, self.f, self.A, self.B
        if self._pending is not None:  # explicit Euler from the previous sample
            pw, pf, pA, pB = self._pending
            w += self.dt * pw
            f += self.dt * pf
            A += self.dt * pA
            B += self.dt * pB
        q = e_dot + (k2 / (k1 * gam)) * e - w / gam
        s1, s2, s3 = self.sigma
        b1, b2, b3 = self.beta
        self._pending = (
            -2.0 * gam * w + g2 * e_dot,
            -s1 * f + b1 * q,
            -s2 * A + b2 * np.outer(q, xd[2]),
            -s3 * B + b3 * np.outer(q, xd[1]),
        )
        F_d = A @ xd[2] + B @ xd[1] + f + (k1 * g2) * w + (k2 * g2) * e
        np.dot(self.J.T, F_d, out=self.T_d)
        np.add(self.T_d, self.f0, out=self.u)
        nm = self.norms
        nm[0] = np.sqrt(w @ w)
        nm[1] = np.sqrt(f @ f)
        nm[2] = np.sqrt(np.vdot(A, A))
        nm[3] = np.sqrt(np.vdot(B, B))
        return self._cmd
