"""Exact feedback linearization (Spong, 1987) of the task coordinates with the full nominal model.

With D = 0, the link equation M(q) q_dd + h(q, q_dot) = K (phi - q) differentiated twice and the
rotor equation B phi_dd + K (phi - q) = u give q'''' affinely in u:

    q_dd  = M^-1 (K (phi - q) - h)
    q_ddd = M^-1 (K (phi_dot - q_dot) - M_dot q_dd - h_dot)
    M q'''' + 2 M_dot q_ddd + M_dd q_dd + h_dd = K (phi_dd - q_dd),  phi_dd = B^-1 (u - K (phi - q))

and for x = h_a(q) (with g = J_a_dot q_dot):

    x_dd = J q_dd + g,  x_ddd = J q_ddd + J_dot q_dd + g_dot,
    x'''' = J q'''' + 2 J_dot q_ddd + J_dd q_dd + g_dd.

Choosing x'''' = v = x_d'''' + c3 (x_d''' - x''') + c2 (x_d'' - x'') + c1 (x_d' - x')
+ c0 (x_d - x), with c the coefficients of prod (s + p_i) over the four ``poles``, makes every
coordinate's error a stable linear fourth-order system: the controller that "knows everything".
M_dot, M_dd, h_dot, h_dd, g_dot, g_dd, J_dd are central differences of the model along the
motion's Taylor expansion, q(t +- delta) = q +- delta q_dot + delta^2/2 q_dd +- delta^3/6 q_ddd
(exact to O(delta^2)). The law is exact for D = 0: the nominal damping is not modelled (with
transmission damping the relative degree drops to three, and the error shows it).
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
from rlfj.controllers.baseline_kernels import native_handle, same_kinematics
from rlfj.controllers.common import task_error, vector
from rlfj.controllers.fl_kernel import (
    FL_ARENA,
    FL_GROUPS,
    arena_size,
    fl_begin,
    fl_end,
    fl_middle,
    fl_singular,
    fl_update,
    pack_params,
    params_size,
)
from rlfj.controllers.linalg import Solver
from rlfj.errors import ModelError
from rlfj.model.native import packed_size
from rlfj.scenario import schema


def poly_coefficients(poles: np.ndarray) -> np.ndarray:
    """(c0, c1, c2, c3) with s^4 + c3 s^3 + c2 s^2 + c1 s + c0 = prod (s + p_i)."""
    c = np.poly(-np.asarray(poles, dtype=float))  # [1, c3, c2, c1, c0]
    return c[::-1][:4].copy()


class FeedbackLinearization(Controller):
    """The law runs in compiled kernels (:mod:`rlfj.controllers.fl_kernel`) on one arena of
    the layout :data:`~rlfj.controllers.fl_kernel.FL_ARENA`, and in the loop's compiled body
    when its nominal model's kinematics are the controller's task space's;
    :meth:`update_reference` is the numpy reference."""

    Spec = schema.FeedbackLinearization  # the section, validated as the scenario loads
    needs_model = True

    def __init__(self, context: ControllerContext):
        super().__init__(context)
        assert context.model is not None, "feedback_linearization needs a nominal model"
        n = self.n
        self.model = context.model
        self._arena = np.zeros(arena_size(n) + params_size(n))  # fields, then constants
        v = FL_ARENA.views(self._arena, n)
        self.x, self.J, self.Jd, self.e = v["x"], v["J"], v["Jd"], v["e"]
        self.u, self.T = v["u"], v["T"]
        self._xs = np.zeros(n)
        self._Js = np.zeros((n, n))
        self._Jds = np.zeros((n, n))
        self._solve = Solver(n)
        self.diagnostics = {"T": self.T}
        self._cmd = Command(self.u, self.diagnostics)
        #: the arena's model fields and shifted states, for the stages run from Python
        self._stage = tuple(
            v[f]
            for f in ("M0", "h0", "qa", "qda", "Ma", "ha", "qb", "qdb", "Mb", "hb")
            + ("qsa", "qdsa", "qsb", "qdsb")
        )
        self._handle = native_handle(self.model)
        #: the update runs in the kernels (:mod:`rlfj.controllers.fl_kernel`) when the nominal
        #: task's kinematics are compiled: all of it in :func:`fl_kernel.fl_update` when DART's
        #: M and h can be called natively, else its stages with ``Dynamics.at`` in between
        self._kernels = bool(self.model.task.compiled)
        #: the loop's compiled body can run it too when the nominal model's task kinematics are
        #: those of the controller's task space (whose kernel arguments the loop passes)
        self._compiled = (
            self._kernels
            and self._handle is not None
            and same_kinematics(self.model.task, context.task)
        )

    @classmethod
    def example_config(cls) -> dict[str, Any]:
        return {"type": "feedback_linearization", "rate": 1000.0, "gains": {"poles": 20.0}}

    def reset(self, spec: Any, rng: np.random.Generator) -> None:
        self.c = poly_coefficients(vector(spec.gains.poles, 4, "controller.gains.poles"))
        self.delta = float(spec.delta)
        n, m = self.n, self.model
        handle = self._handle if self._handle is not None else np.zeros(packed_size(n))
        self._arena[: arena_size(n)] = 0.0
        self._arena[arena_size(n) :] = pack_params(
            self.c, self.delta, m.task.angular, m.stiffness, m.rotor_inertia, handle
        )

    def compiled_law(self) -> CompiledLaw | None:
        if not self._compiled:
            return None
        return CompiledLaw(
            fl_update, self._arena, FL_ARENA, FL_GROUPS, FeedbackLinearization.update
        )

    def _at(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, ...]:
        """M, h, J, g = J_dot q_dot at (q, q_dot) on the nominal model."""
        dyn, task = self.model.dynamics, self.model.task
        M, h, _ = dyn.at(q, qd)
        task.compute(q, qd, self._xs, self._Js, self._Jds)  # compiled when it can
        return M.copy(), h.copy(), self._Js.copy(), self._Jds @ qd

    def update(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        """One control period in the compiled kernels (the loop's compiled body calls the same
        :func:`fl_kernel.fl_update`), or :meth:`update_reference` without compiled kinematics.
        A singular M or J_a gives u = NaN (the run reports a non-finite command)."""
        if not self._kernels:
            return self.update_reference(t, measurement, reference)
        ci, cf, ti, work = self.model.task.kernel_args
        theta, theta_dot, phi, phi_dot = measurement
        a = self._arena
        if self._handle is not None:
            fl_update(ci, cf, ti, work, theta, theta_dot, phi, phi_dot, reference.derivs, t, a)
            return self._cmd
        # the stages, with M and h from dartpy in between (the values of the native calls)
        M0, h0, qa, qda, Ma, ha, qb, qdb, Mb, hb, qsa, qdsa, qsb, qdsb = self._stage
        self._model_into(theta, theta_dot, M0, h0)
        if fl_begin(ci, cf, ti, work, theta, theta_dot, phi, a):
            self._model_into(qa, qda, Ma, ha)
            self._model_into(qb, qdb, Mb, hb)
            if fl_middle(ci, cf, ti, work, theta_dot, phi_dot, a):
                self._model_into(qsa, qdsa, Ma, ha)
                self._model_into(qsb, qdsb, Mb, hb)
                if fl_end(ci, cf, ti, work, theta_dot, reference.derivs, a):
                    return self._cmd
        fl_singular(a, self.n)
        return self._cmd

    def _model_into(self, q: np.ndarray, qd: np.ndarray, M: np.ndarray, h: np.ndarray) -> None:
        """M(q), h(q, q_dot) of the nominal model (dartpy) into the arena's ``M``, ``h``."""
        Mq, hq, _ = self.model.dynamics.at(q, qd)
        M[:] = Mq
        h[:] = hq

    def update_reference(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        """The law in numpy, the model through :meth:`rlfj.model.robot.Dynamics.at` and the
        nominal task space (the reference of the kernel)."""
        try:
            return self._update(measurement, reference)
        except (np.linalg.LinAlgError, ModelError):
            # a singular model matrix or an unreachable reference: the run reports a
            # non-finite command (diverged) at this time instead of crashing
            self.u[...] = np.nan
            return self._cmd

    def _update(self, measurement: Measurement, reference: Reference) -> Command:
        th, thd, phi, phid = measurement
        xd = reference.derivs
        m = self.model
        K, B = m.stiffness, m.rotor_inertia
        dyn, task = m.dynamics, m.task
        dl = self.delta
        M0, h0 = (a.copy() for a in dyn.at(th, thd)[:2])
        task.compute(th, thd, self.x, self.J, self.Jd)  # compiled when it can
        J0, Jd0 = self.J, self.Jd
        g0 = Jd0 @ thd
        tau = K * (phi - th)
        qdd = self._solve(M0, tau - h0)
        # pass 1: first derivatives along q(t +- delta) (q_ddd not needed to O(delta^2))
        qa, qda = th + dl * thd + 0.5 * dl * dl * qdd, thd + dl * qdd
        qb, qdb = th - dl * thd + 0.5 * dl * dl * qdd, thd - dl * qdd
        Ma, ha, _, ga = self._at(qa, qda)
        Mb, hb, _, gb = self._at(qb, qdb)
        M_dot = (Ma - Mb) / (2 * dl)
        h_dot = (ha - hb) / (2 * dl)
        g_dot = (ga - gb) / (2 * dl)
        qddd = self._solve(M0, K * (phid - thd) - M_dot @ qdd - h_dot)
        # pass 2: second derivatives, with the q_ddd terms of the expansion
        c3 = dl**3 / 6.0 * qddd
        c2 = 0.5 * dl * dl * qddd
        Ma, ha, Ja, ga = self._at(qa + c3, qda + c2)
        Mb, hb, Jb, gb = self._at(qb - c3, qdb + c2)
        d2 = dl * dl
        M_dd = (Ma - 2 * M0 + Mb) / d2
        h_dd = (ha - 2 * h0 + hb) / d2
        J_dd = (Ja - 2 * J0 + Jb) / d2
        g_dd = (ga - 2 * g0 + gb) / d2
        # task-space derivatives of the measured motion, as the model sees it
        x_d1 = J0 @ thd
        x_d2 = J0 @ qdd + g0
        x_d3 = J0 @ qddd + Jd0 @ qdd + g_dot
        e = task_error(task, xd[0], self.x, self.e)
        k0, k1, k2, k3 = self.c
        v = xd[4] + k3 * (xd[3] - x_d3) + k2 * (xd[2] - x_d2) + k1 * (xd[1] - x_d1) + k0 * e
        q4 = self._solve(J0, v - 2.0 * Jd0 @ qddd - J_dd @ qdd - g_dd)
        phi_dd = qdd + (M0 @ q4 + 2.0 * M_dot @ qddd + M_dd @ qdd + h_dd) / K
        u = self.u
        np.multiply(B, phi_dd, out=u)
        u += tau
        self.T[:] = tau
        return self._cmd
