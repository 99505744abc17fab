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
    Controller,
    ControllerContext,
    Measurement,
    Reference,
)
from rlfj.controllers.common import task_error, vector
from rlfj.controllers.linalg import Solver
from rlfj.errors import ModelError
from rlfj.scenario import schema


def poly_coefficients(poles: np.ndarray) -> np.ndarray:
    """(c0, c1, c2, c3) with s^4 + c3 s^3 + c2 s^2 + c1 s + c0 = prod (s + p_i)."""
    c = np.poly(-np.asarray(poles, dtype=float))  # [1, c3, c2, c1, c0]
    return c[::-1][:4].copy()


class FeedbackLinearization(Controller):
    Spec = schema.FeedbackLinearization  # the section, validated as the scenario loads
    needs_model = True

    def __init__(self, context: ControllerContext):
        super().__init__(context)
        assert context.model is not None, "feedback_linearization needs a nominal model"
        n = self.n
        self.model = context.model
        self.x = np.zeros(n)
        self.J = np.zeros((n, n))
        self.Jd = np.zeros((n, n))
        self._xs = np.zeros(n)
        self._Js = np.zeros((n, n))
        self._Jds = np.zeros((n, n))
        self.e = np.zeros(n)
        self.u = np.zeros(n)
        self.T = np.zeros(n)
        self._solve = Solver(n)
        self.diagnostics = {"T": self.T}
        self._cmd = Command(self.u, self.diagnostics)

    @classmethod
    def example_config(cls) -> dict[str, Any]:
        return {"type": "feedback_linearization", "rate": 1000.0, "gains": {"poles": 20.0}}

    def reset(self, spec: Any, rng: np.random.Generator) -> None:
        self.c = poly_coefficients(vector(spec.gains.poles, 4, "controller.gains.poles"))
        self.delta = float(spec.delta)
        self.u[...] = 0.0

    def _at(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, ...]:
        """M, h, J, g = J_dot q_dot at (q, q_dot) on the nominal model."""
        dyn, task = self.model.dynamics, self.model.task
        M, h, _ = dyn.at(q, qd)
        task.compute(q, qd, self._xs, self._Js, self._Jds)  # compiled when it can
        return M.copy(), h.copy(), self._Js.copy(), self._Jds @ qd

    def update(self, t: float, measurement: Measurement, reference: Reference) -> Command:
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
