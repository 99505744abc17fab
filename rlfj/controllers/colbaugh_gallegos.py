"""The controller of Colbaugh & Gallegos, eqs. (4) and (5), with the OCR's typos corrected.

With x = h_a(theta), x_dot = J_a theta_dot, e = x_d - x, e_dot = x_d_dot - x_dot:

    w_dot = -2 gamma w + gamma^2 e_dot                                   (4, filter)
    q     = e_dot + (k2 / (k1 gamma)) e - w / gamma                      (5)
    f_dot = -sigma1 f + beta1 q                                          (5)
    A_dot = -sigma2 A + beta2 q x_d_dd^T                                 (5)
    B_dot = -sigma3 B + beta3 q x_d_d^T                                  (5)
    F_d   = A x_d_dd + B x_d_d + f + k1 gamma^2 w + k2 gamma^2 e         (4)
    T_d   = J_a^T F_d                                                    (4)
    T_d_dot = J_a_dot^T F_d + J_a^T F_d_dot, with
    F_d_dot = A_dot x_d_dd + A x_d_ddd + B_dot x_d_d + B x_d_dd + f_dot
              + k1 gamma^2 w_dot + k2 gamma^2 e_dot      (exact; needs no acceleration)
    T = K_hat (phi - theta), T_dot = K_hat (phi_dot - theta_dot)
    E = T_d - T, E_dot = T_d_dot - T_dot, s = E_dot + lambda E
    u = f0 + b (.) sat(s / epsilon) + k_a s                              (4)

w, f, A, B start at zero and are integrated (explicit Euler) at the controller rate; the
diagnostics of a sample show the states used to compute that sample's command. The
controller uses the kinematics and the measured theta, theta_dot, phi, phi_dot only.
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
    cg_law,
    cg_update,
    pack_params,
    params_size,
)
from rlfj.controllers.common import vector
from rlfj.controllers.theory import Finding, colbaugh_gallegos_findings
from rlfj.loop.record import Group
from rlfj.scenario import schema


class ColbaughGallegos(Controller):
    Spec = schema.ColbaughGallegos  # the section, validated as the scenario loads

    @classmethod
    def theory_findings(
        cls, spec: Any, plant_params: Mapping[str, Any], closed_loop: Any = None
    ) -> list[Finding]:
        """The theorem's sufficient conditions and the sampled torque loop
        (:func:`rlfj.controllers.theory.colbaugh_gallegos_findings`)."""
        return colbaugh_gallegos_findings(spec, plant_params, closed_loop)

    @classmethod
    def closed_loop_analysis(cls, built: Any) -> Any:
        """The linearised sampled closed loop (:func:`rlfj.controllers.stability.analyze`)."""
        from rlfj.controllers.stability import analyze

        return analyze(built)

    @classmethod
    def after_run_findings(
        cls,
        findings: list[dict[str, Any]],
        spec: Any,
        plant_params: Mapping[str, Any],
        t: np.ndarray,
        signals: Mapping[str, np.ndarray],
    ) -> list[dict[str, Any]]:
        """The robust gain b against the f_m estimated from the log
        (:func:`rlfj.controllers.robust_bound.after_run_findings`)."""
        from rlfj.controllers.robust_bound import after_run_findings

        return after_run_findings(findings, spec, plant_params, t, signals)

    def __init__(self, context: ControllerContext):
        super().__init__(context)
        n = self.n
        # every array is a view of one arena (cg_kernel.CG_ARENA), so the compiled update
        # takes few arguments and the compiled loop body can run the law in place
        self._arena = np.zeros(arena_size(n) + params_size(n))  # state fields, then constants
        v = CG_ARENA.views(self._arena, n)
        self.x, self.J, self.Jdot, self.x_dot = v["x"], v["J"], v["Jdot"], v["x_dot"]
        self.e, self.e_dot, self.w, self.f, self.A, self.B = (
            v["e"], v["e_dot"], v["w"], v["f"], v["A"], v["B"]
        )  # fmt: skip
        self.u, self.T, self.T_d, self.T_d_dot = v["u"], v["T"], v["T_d"], v["T_d_dot"]
        self.E, self.s, self.norms, self.frame_pos = v["E"], v["s"], v["norms"], v["frame_pos"]
        # norms: ||w||, ||f||, ||A||_F, ||B||_F
        self._norm_views = [self.norms[i : i + 1] for i in range(4)]
        self.diagnostics = {
            "T": self.T,
            "T_d": self.T_d,
            "E": self.E,
            "s": self.s,
            "w": self.w,
            "f": self.f,
            "A": self.A.reshape(-1),
            "B": self.B.reshape(-1),
            "w_norm": self._norm_views[0],
            "f_norm": self._norm_views[1],
            "A_norm": self._norm_views[2],
            "B_norm": self._norm_views[3],
            "T_d_dot": self.T_d_dot,
        }
        self._cmd = Command(self.u, self.diagnostics)
        self.task_signals = (
            self.x,
            self.J,
            self.x_dot,
            self.e,
            self.e_dot,
            self.frame_pos,
        )

    def diagnostic_groups(self) -> list[Group]:
        return [Group("T_d_dot", self.context.joint_names, "N m/s", "exact dT_d/dt")]

    @classmethod
    def example_config(cls) -> dict[str, Any]:
        """The demo's gains (scenarios/planar2_circle.yaml)."""
        return {
            "type": "colbaugh_gallegos",
            "rate": 10000.0,
            "nominal_stiffness": 100.0,
            "gains": {
                "k1": 0.1,
                "k2": 2.0,
                "gamma": 20.0,
                "ka": 1.0,
                "epsilon": 1.0,
                "lambda": 50.0,
                "sigma": 0.1,
                "beta": 2000.0,
                "b": 1.0,
                "f0": 0.0,
            },
        }

    def reset(self, spec: Any, rng: np.random.Generator) -> None:
        n = self.n
        g = spec.gains
        self.k1, self.k2, self.gamma = float(g.k1), float(g.k2), float(g.gamma)
        self.ka, self.eps, self.lam = float(g.ka), float(g.epsilon), float(g.lambda_)
        self.sigma = vector(g.sigma, 3, "controller.gains.sigma")
        self.beta = vector(g.beta, 3, "controller.gains.beta")
        self.b = vector(g.b, n, "controller.gains.b")
        self.f0 = vector(g.f0, n, "controller.gains.f0")
        k_hat = 1.0 if spec.nominal_stiffness is None else spec.nominal_stiffness
        self.K_hat = vector(k_hat, n, "controller.nominal_stiffness")
        state = arena_size(n)
        self._arena[:state] = 0.0
        self._pending: tuple[np.ndarray, ...] | None = None  # of update_reference
        task = self.context.task
        angular = np.zeros(n)
        angular[np.asarray(task.angular, dtype=bool)] = 1.0
        gains = np.array([self.k1, self.k2, self.gamma, self.ka, self.eps, self.lam])
        self._arena[state:] = pack_params(
            gains, self.sigma, self.beta, self.b, self.f0, self.K_hat, self.dt, angular
        )
        self._compiled = bool(getattr(task, "compiled", False))

    def compiled_law(self) -> CompiledLaw | None:
        """:func:`cg_kernel.cg_update` on the arena, for the compiled loop body; None when the
        task space has no compiled kinematics."""
        if not self._compiled:
            return None
        return CompiledLaw(
            cg_update, self._arena, CG_ARENA, CG_GROUPS, ColbaughGallegos.update, task_signals=True
        )

    def update(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        """One control period: the compiled kinematics and law (cg_kernel.cg_update)."""
        theta, theta_dot, phi, phi_dot = measurement
        task = self.context.task
        if self._compiled:
            ci, cf, ti, work = task.kernel_args
            cg_update(
                ci, cf, ti, work, theta, theta_dot, phi, phi_dot, reference.derivs, t,
                self._arena,
            )  # fmt: skip
        else:  # kinematics through DART, the law compiled
            task.compute(theta, theta_dot, self.x, self.J, self.Jdot)
            self.frame_pos[:] = task.frame_position
            cg_law(theta, theta_dot, phi, phi_dot, reference.derivs, self._arena)
        return self._cmd

    def update_reference(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        """The readable numpy implementation of eqs. (4)-(5): the reference for the kernel."""
        theta, theta_dot, phi, phi_dot = measurement
        xd = reference.derivs
        xd0, xd1, xd2, xd3 = xd[0], xd[1], xd[2], xd[3]
        task = self.context.task
        task.kin.set_state(theta, theta_dot)
        x, J, Jdot = self.x, self.J, self.Jdot
        task.evaluate(x, J, Jdot)
        self.frame_pos[:] = task.frame_position
        np.dot(J, theta_dot, out=self.x_dot)
        e = task.error(xd0, x, self.e)  # angle coordinates wrapped to (-pi, pi]
        e_dot = np.subtract(xd1, self.x_dot, out=self.e_dot)

        k1, k2, gam = self.k1, self.k2, self.gamma
        g2 = gam * gam
        w, f, A, B = self.w, self.f, self.A, self.B
        dt = self.dt
        if self._pending is not None:
            # integrate the filter and adaptive states from the previous sample (explicit Euler)
            pw, pf, pA, pB = self._pending
            w += dt * pw
            f += dt * pf
            A += dt * pA
            B += dt * pB
        w_dot = -2.0 * gam * w + g2 * e_dot
        q = e_dot + (k2 / (k1 * gam)) * e - w / gam
        s1, s2, s3 = self.sigma
        b1, b2, b3 = self.beta
        f_dot = -s1 * f + b1 * q
        A_dot = -s2 * A + b2 * np.outer(q, xd2)
        B_dot = -s3 * B + b3 * np.outer(q, xd1)
        F_d = A @ xd2 + B @ xd1 + f + (k1 * g2) * w + (k2 * g2) * e
        F_d_dot = (
            A_dot @ xd2
            + A @ xd3
            + B_dot @ xd1
            + B @ xd2
            + f_dot
            + (k1 * g2) * w_dot
            + (k2 * g2) * e_dot
        )
        np.dot(J.T, F_d, out=self.T_d)
        np.dot(Jdot.T, F_d, out=self.T_d_dot)
        self.T_d_dot += J.T @ F_d_dot

        K_hat = self.K_hat
        np.multiply(K_hat, phi - theta, out=self.T)
        T_dot = K_hat * (phi_dot - theta_dot)
        np.subtract(self.T_d, self.T, out=self.E)
        E_dot = self.T_d_dot - T_dot
        s = self.s
        np.multiply(self.lam, self.E, out=s)
        s += E_dot
        u = self.u
        np.clip(s / self.eps, -1.0, 1.0, out=u)
        u *= self.b
        u += self.f0
        u += self.ka * s

        norms = self.norms
        norms[0] = np.sqrt(w @ w)
        norms[1] = np.sqrt(f @ f)
        norms[2] = np.sqrt(np.vdot(A, A))
        norms[3] = np.sqrt(np.vdot(B, B))
        self._pending = (w_dot, f_dot, A_dot, B_dot)
        return self._cmd
