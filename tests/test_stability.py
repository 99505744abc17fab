"""The linearised sampled closed loop (rlfj.stability) against the simulated loop itself, and
each verdict on a case built to trigger it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rlfj import stability as st
from rlfj.controllers.base import Measurement, Reference
from rlfj.runner import build, run_scenario
from rlfj.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "scenarios" / "planar2_circle.yaml"
IIWA = ROOT / "scenarios" / "iiwa14_waypoints_arm_angle.yaml"


def _built(path: Path, *overrides: str):
    scn = load_scenario(path, list(overrides))
    b = build(scn)
    b.controller.reset(scn.spec.controller, np.random.default_rng(0))
    return scn, b


class ClosedLoop:
    """One control period of the real thing: the controller's update at the measurement, then
    ``decimation`` steps of the DART plant with the command held. The state is
    (theta, theta_dot, phi, phi_dot, w, f, A, B) with the controller states as the update uses
    them (its integration of the previous sample done)."""

    def __init__(self, b, xd: np.ndarray, t: float):
        self.b, self.xd, self.t = b, xd, t
        self.n = b.plant.n

    def __call__(self, x: np.ndarray) -> np.ndarray:
        n, b = self.n, self.b
        p, c = b.plant, b.controller
        p.reset(x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n : 4 * n])
        o = 4 * n
        c.w[:] = x[o : o + n]
        c.f[:] = x[o + n : o + 2 * n]
        c.A[:] = x[o + 2 * n : o + 2 * n + n * n].reshape(n, n)
        c.B[:] = x[o + 2 * n + n * n :].reshape(n, n)
        c._pending_flag[0] = 0.0  # the states are z_k: no integration at this update
        meas = Measurement(p.theta, p.theta_dot, p.phi, p.phi_dot)
        u = c.update(self.t, meas, Reference(self.xd.copy())).u.copy()
        for _ in range(b.decimation):
            p.step(u)
        Tc = c.dt
        z = np.concatenate(
            [c.w + Tc * c._pw, c.f + Tc * c._pf, (c.A + Tc * c._pA).ravel(),
             (c.B + Tc * c._pB).ravel()]
        )  # fmt: skip
        return np.concatenate([p.theta, p.theta_dot, p.phi, p.phi_dot, z])


def _state_on_path(b, t: float, rng: np.random.Generator):
    """A state near the path at time t with non-zero controller states."""
    from rlfj.kinematics import solve_ik

    task = b.controller.context.task
    xd = b.desired.evaluate(t).copy()
    theta = solve_ik(task, b.theta0, xd[0])
    n = b.plant.n
    _, J, _ = task.at(theta)
    theta_dot = np.linalg.solve(J, xd[1]) + 0.01 * rng.standard_normal(n)
    b.plant.reset(theta)
    phi = b.plant.phi.copy() + 1e-3 * rng.standard_normal(n)
    phi_dot = theta_dot + 0.01 * rng.standard_normal(n)
    z = np.concatenate(
        [0.01 * rng.standard_normal(2 * n), 0.1 * rng.standard_normal(2 * n * n)]
    )
    return xd, np.concatenate([theta, theta_dot, phi, phi_dot, z])


def _fd_jacobian(F, x: np.ndarray) -> np.ndarray:
    cols = []
    for i in range(x.size):
        h = 1e-6 * max(1.0, abs(x[i]))
        e = np.zeros(x.size)
        e[i] = h
        cols.append((F(x + e) - F(x - e)) / (2 * h))
    return np.array(cols).T


def _model_map(b, loop_fn, xd, x, t, inside):
    """Phi of rlfj.stability at the state x (its F_d, F_d_dot from the controller there)."""
    n = b.plant.n
    loop_fn(x)  # leaves the controller's F_d, F_d_dot of the update at x in its arena
    c = b.controller
    from rlfj.controllers.cg_kernel import field_offsets

    o = field_offsets(n)
    F_d = c._arena[o[23] : o[23] + n].copy()
    F_d_dot = c._arena[o[24] : o[24] + n].copy()
    s = c.s.copy()
    p = b.plant
    p.reset(x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n : 4 * n])
    pt = st.point_at(
        p, c.context.task, t, x[:n], xd, theta_dot=x[n : 2 * n], tau_J=p.tau_J.copy(),
        F_d=F_d, F_d_dot=F_d_dot,
    )  # fmt: skip
    gains = st.Gains.from_spec(b.scenario.spec.controller, n)
    return st.closed_loop_map(pt, gains, st.loop_of(b), inside=inside, reduced=False), s, gains
