"""Spong's composite control for stiff flexible joints (Spong, Khorasani & Kokotovic, 1987).

For K -> infinity the arm behaves like the rigid one with the rotors added, (M + B) q_dd + h = u
(the slow model). The composite law is a rigid computed-torque law on that slow model plus a
fast term that damps the joint deflection rate, all with the nominal model:

    e = x_d - x,   a = x_d_dd + Kd e_dot + Kp e,   q_dd_r = J_a^-1 (a - J_a_dot theta_dot)
    u_s = (M(theta) + B) q_dd_r + C(theta, theta_dot) theta_dot + g(theta)
    u   = u_s + Kv (theta_dot - phi_dot)

It is exact only in the limit of stiff joints: the softer the joint, the larger its error.

The update runs as a compiled kernel (:func:`rlfj.controllers.baseline_kernels.sp_update`,
the controller's :class:`~rlfj.controllers.base.CompiledLaw`) when DART's dynamics can be
called natively and the nominal model's kinematics are the controller's own; the numpy
implementation (:meth:`SingularPerturbation.update_reference`) otherwise, and as the kernel's
reference in the tests.
"""

from __future__ import annotations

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
from rlfj.controllers.baseline_kernels import (
    SP_ARENA,
    SP_GROUPS,
    native_handle,
    pack_sp,
    same_kinematics,
    sp_params_size,
    sp_update,
)
from rlfj.controllers.common import task_error, vector
from rlfj.controllers.linalg import Solver
from rlfj.errors import ModelError
from rlfj.scenario import schema


class SingularPerturbation(Controller):
    Spec = schema.SingularPerturbation  # the section, validated as the scenario loads
    needs_model = True

    def __init__(self, context: ControllerContext):
        super().__init__(context)
        assert context.model is not None, "singular_perturbation needs a nominal model"
        n = self.n
        self.model = context.model
        # the kernel's arena (fields, then constants); the command and diagnostics are views
        # of it, for the kernel and the numpy reference alike
        self._handle = native_handle(self.model)
        self._compiled = self._handle is not None and same_kinematics(self.model.task, context.task)
        self._arena = np.zeros(SP_ARENA.size(n) + sp_params_size(n))
        v = SP_ARENA.views(self._arena, n)
        self.u, self.T = v["u"], v["T"]
        self.T_d = v["T_d"]  # u_s: the slow (rigid) part of the command
        self.x = np.zeros(n)
        self.J = np.zeros((n, n))
        self._solve = Solver(n)
        self.Jd = np.zeros((n, n))
        self.e = np.zeros(n)
        self.diagnostics = {"T": self.T, "T_d": self.T_d}
        self._cmd = Command(self.u, self.diagnostics)
        self._pack(np.zeros(n), np.zeros(n), np.zeros(n))  # the gains come with reset()

    @classmethod
    def example_config(cls) -> dict[str, Any]:
        return {
            "type": "singular_perturbation",
            "rate": 1000.0,
            "gains": {"kp": 100.0, "kd": 20.0, "kv": 2.0},
        }

    def reset(self, spec: Any, rng: np.random.Generator) -> None:
        n = self.n
        g = spec.gains
        self.kp = vector(g.kp, n, "controller.gains.kp")
        self.kd = vector(g.kd, n, "controller.gains.kd")
        self.kv = vector(g.kv, n, "controller.gains.kv")
        self._arena[: SP_ARENA.size(n)] = 0.0
        self._pack(self.kp, self.kd, self.kv)

    def _pack(self, kp: np.ndarray, kd: np.ndarray, kv: np.ndarray) -> None:
        """The kernel's constants into the arena (the model's handle: from the start, so the
        kernel never calls through an empty one)."""
        if self._compiled:
            m = self.model
            angular = np.asarray(m.task.angular, dtype=float)
            assert self._handle is not None
            self._arena[SP_ARENA.size(self.n) :] = pack_sp(
                kp, kd, kv, m.stiffness, m.rotor_inertia, angular, self._handle
            )

    def compiled_law(self) -> CompiledLaw | None:
        """The update as :func:`~rlfj.controllers.baseline_kernels.sp_update` on the arena, or
        None (the hybrid body) without native dynamics or when the nominal model's
        kinematics are not the controller's (another URDF)."""
        if not self._compiled:
            return None
        return CompiledLaw(sp_update, self._arena, SP_ARENA, SP_GROUPS, SingularPerturbation.update)

    def update(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        """One control period: the compiled law (numpy without it)."""
        if not self._compiled:
            return self.update_reference(t, measurement, reference)
        ci, cf, ti, work = self.context.task.kernel_args
        theta, theta_dot, phi, phi_dot = measurement
        sp_update(
            ci, cf, ti, work, theta, theta_dot, phi, phi_dot, reference.derivs, float(t),
            self._arena,
        )  # fmt: skip
        return self._cmd

    def update_reference(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        """The law in numpy (the reference of the kernel)."""
        try:
            return self._update(measurement, reference)
        except (np.linalg.LinAlgError, ModelError):
            # a singular model matrix or an unreachable reference: the run reports a
            # non-finite command (diverged) at this time instead of crashing
            self.u[...] = np.nan
            return self._cmd

    def _update(self, measurement: Measurement, reference: Reference) -> Command:
        theta, theta_dot, phi, phi_dot = measurement
        xd = reference.derivs
        m = self.model
        task, dyn = m.task, m.dynamics
        M, h, _ = dyn.at(theta, theta_dot)
        task.compute(theta, theta_dot, self.x, self.J, self.Jd)  # compiled when it can
        e = task_error(task, xd[0], self.x, self.e)
        e_dot = xd[1] - self.J @ theta_dot
        a = xd[2] + self.kd * e_dot + self.kp * e
        qdd_r = self._solve(self.J, a - self.Jd @ theta_dot)
        u_s = M @ qdd_r + m.rotor_inertia * qdd_r + h
        self.T_d[:] = u_s
        u = self.u
        np.subtract(theta_dot, phi_dot, out=u)
        u *= self.kv
        u += u_s
        np.multiply(m.stiffness, phi - theta, out=self.T)
        return self._cmd
