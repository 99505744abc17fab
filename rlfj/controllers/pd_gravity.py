"""Motor-side PD with gravity compensation and trajectory feed-forward (after Tomei, 1991).

Tomei's regulator u = Kp (phi_d - phi) - Kd phi_dot + g(q_d), phi_d = q_d + K^-1 g(q_d),
extended to tracking with the nominal model (M, C, g, K, B of ``controller.model``):

    q_d        h_a(q_d) = x_d, J_a q_d_dot = x_d_dot, J_a q_d_dd + J_a_dot q_d_dot = x_d_dd
    tau_d      = M(q_d) q_d_dd + C(q_d, q_d_dot) q_d_dot + g(q_d)   (the link torque along q_d)
    phi_d      = q_d + K^-1 tau_d           (the motor angle that transmits it, D neglected)
    u          = tau_d + B phi_d_dd + Kp (phi_d - phi) + Kd (phi_d_dot - phi_dot)

tau_d_dot and tau_d_dd in phi_d_dot, phi_d_dd are backward differences over the controller
samples (tau_d depends on the reference only, so they are smooth). Only the motor side is
measured for feedback: theta seeds the first inverse kinematics and is not used after that.

The update, the joint reference's Newton iterations with it, runs as a compiled kernel
(:func:`rlfj.controllers.baseline_kernels.pdg_update`, the controller's
:class:`~rlfj.controllers.base.CompiledLaw`) when DART's dynamics can be called natively and the
nominal model's kinematics are the controller's own; the numpy implementation
(:meth:`PdGravity.update_reference`, with :class:`~rlfj.controllers.common.JointReference`)
otherwise, and as the kernel's reference in the tests.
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
    IK_MAX_ITER,
    IK_TOL,
    PDG_ARENA,
    PDG_GROUPS,
    native_handle,
    pack_pdg,
    pdg_params_size,
    pdg_update,
    same_kinematics,
)
from rlfj.controllers.common import JointReference, vector
from rlfj.errors import ModelError
from rlfj.loop.record import Group
from rlfj.scenario import schema


class PdGravity(Controller):
    Spec = schema.PdGravity  # the section, validated as the scenario loads
    needs_model = True

    def __init__(self, context: ControllerContext):
        super().__init__(context)
        assert context.model is not None, "pd_gravity needs a nominal model"
        n = self.n
        self.model = context.model
        self.ref = JointReference(self.model.task, self.dt, IK_TOL, IK_MAX_ITER)
        # the kernel's arena (fields, then constants); the command and diagnostics are views
        # of it, for the kernel and the numpy reference alike (each keeps its own state)
        self._handle = native_handle(self.model)
        self._compiled = self._handle is not None and same_kinematics(self.model.task, context.task)
        self._arena = np.zeros(PDG_ARENA.size(n) + pdg_params_size(n))
        v = PDG_ARENA.views(self._arena, n)
        self.u, self.T, self.T_d, self.E = v["u"], v["T"], v["T_d"], v["E"]
        self.q_d, self.phi_d = v["q_d"], v["phi_d"]
        self._hist = np.zeros((3, n))  # tau_d at k, k-1, k-2 (the numpy reference's)
        self.diagnostics = {
            "T": self.T,
            "T_d": self.T_d,
            "E": self.E,
            "q_d": self.q_d,
            "phi_d": self.phi_d,
        }
        self._cmd = Command(self.u, self.diagnostics)
        self._pack(np.zeros(n), np.zeros(n))  # the gains come with reset()

    def diagnostic_groups(self) -> list[Group]:
        j = self.context.joint_names
        return [
            Group("q_d", j, "rad", "joint reference on the nominal model"),
            Group("phi_d", j, "rad", "motor reference q_d + K^-1 tau_d"),
        ]

    @classmethod
    def example_config(cls) -> dict[str, Any]:
        return {"type": "pd_gravity", "rate": 1000.0, "gains": {"kp": 200.0, "kd": 10.0}}

    def reset(self, spec: Any, rng: np.random.Generator) -> None:
        n = self.n
        self.kp = vector(spec.gains.kp, n, "controller.gains.kp")
        self.kd = vector(spec.gains.kd, n, "controller.gains.kd")
        self.ref.reset()
        self._k = 0
        self._hist[...] = 0.0
        self._arena[: PDG_ARENA.size(n)] = 0.0  # u, the joint reference (not started), k, tau_d
        self._pack(self.kp, self.kd)

    def _pack(self, kp: np.ndarray, kd: np.ndarray) -> None:
        """The kernel's constants into the arena (the model's handle: from the start, so the
        kernel never calls through an empty one)."""
        if self._compiled:
            m = self.model
            angular = np.asarray(m.task.angular, dtype=float)
            assert self._handle is not None
            self._arena[PDG_ARENA.size(self.n) :] = pack_pdg(
                kp, kd, m.stiffness, m.rotor_inertia, angular, self.dt,
                IK_TOL, IK_MAX_ITER, self._handle,
            )  # fmt: skip

    def compiled_law(self) -> CompiledLaw | None:
        """The update as :func:`~rlfj.controllers.baseline_kernels.pdg_update` on the arena, or
        None (the hybrid body) without native dynamics or when the nominal model's
        kinematics are not the controller's (another URDF)."""
        if not self._compiled:
            return None
        return CompiledLaw(pdg_update, self._arena, PDG_ARENA, PDG_GROUPS, PdGravity.update)

    def update(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        """One control period: the compiled law (numpy without it)."""
        if not self._compiled:
            return self.update_reference(t, measurement, reference)
        ci, cf, ti, work = self.context.task.kernel_args
        theta, theta_dot, phi, phi_dot = measurement
        pdg_update(
            ci, cf, ti, work, theta, theta_dot, phi, phi_dot, reference.derivs, float(t),
            self._arena,
        )  # fmt: skip
        return self._cmd

    def update_reference(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        """The law in numpy, with :class:`~rlfj.controllers.common.JointReference` (the
        reference of the kernel; its state is its own, not the kernel's)."""
        try:
            return self._update(measurement, reference)
        except (np.linalg.LinAlgError, ModelError):
            # a singular model matrix or an unreachable reference: the run reports a
            # non-finite command (diverged) at this time instead of crashing
            self.u[...] = np.nan
            return self._cmd

    def _update(self, measurement: Measurement, reference: Reference) -> Command:
        m = self.model
        dyn = m.dynamics
        q, qd, qdd = self.ref.update(reference.derivs, measurement.theta)
        M, hq, _ = dyn.at(q, qd)  # at (q_d, q_d_dot)
        tau = M @ qdd + hq
        h = self._hist
        h[2] = h[1]
        h[1] = h[0]
        h[0] = tau
        k = self._k
        self._k = k + 1
        dt = self.dt
        tau_dot = (h[0] - h[1]) / dt if k >= 1 else 0.0 * tau
        tau_dd = (h[0] - 2.0 * h[1] + h[2]) / (dt * dt) if k >= 2 else 0.0 * tau
        K, B = m.stiffness, m.rotor_inertia
        np.add(q, tau / K, out=self.phi_d)
        phi_d_dot = qd + tau_dot / K
        phi_d_dd = qdd + tau_dd / K
        u = self.u
        np.subtract(self.phi_d, measurement.phi, out=u)
        u *= self.kp
        u += self.kd * (phi_d_dot - measurement.phi_dot)
        u += tau + B * phi_d_dd
        self.q_d[:] = q
        self.T_d[:] = tau
        np.multiply(K, measurement.phi - measurement.theta, out=self.T)
        np.subtract(self.T_d, self.T, out=self.E)
        return self._cmd
