"""A peer: the planar scenario written by hand as one ODE and given to scipy's LSODA.

The two-link model (as in tests/test_plant.py) and the Colbaugh-Gallegos controller (w, f, A,
B as ODE states, the command evaluated continuously) are integrated by ``solve_ivp`` (LSODA,
rtol 1e-6, atol 1e-9). The error-ball value must agree with rlfj's within 2%; the figure is
peer wall time / rlfj wall time for the scenario file as shipped.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from benchmarks.common import PLANAR, interleaved_ratio, record
from rlfj.model.trajectories import make_trajectory
from rlfj.runner import run_scenario
from rlfj.scenario.load import load_scenario

M1 = M2 = 1.0
L1 = L2 = 1.0
LC1 = LC2 = 0.5
I1 = I2 = 0.0833
G = 9.81


def peer_run() -> tuple[float, float]:
    scn = load_scenario(PLANAR)
    spec = scn.spec
    g = spec.controller.gains
    k1, k2, gam, ka, eps, lam = g.k1, g.k2, g.gamma, g.ka, g.epsilon, g.lambda_
    s1, s2, s3 = g.sigma if isinstance(g.sigma, list) else [g.sigma] * 3
    b1, b2, b3 = g.beta if isinstance(g.beta, list) else [g.beta] * 3
    K = spec.robot.joints.default.stiffness
    B_rot = spec.robot.joints.default.rotor_inertia
    K_hat = spec.controller.nominal_stiffness
    traj = make_trajectory(spec.trajectory)
    xd = np.zeros((5, 2))

    def kin(q, qd):
        c1, s1_ = math.cos(q[0]), math.sin(q[0])
        c12, s12 = math.cos(q[0] + q[1]), math.sin(q[0] + q[1])
        x = np.array([L1 * c1 + L2 * c12, L1 * s1_ + L2 * s12])
        J = np.array([[-L1 * s1_ - L2 * s12, -L2 * s12], [L1 * c1 + L2 * c12, L2 * c12]])
        w1, w12 = qd[0], qd[0] + qd[1]
        Jd = np.array(
            [
                [-L1 * c1 * w1 - L2 * c12 * w12, -L2 * c12 * w12],
                [-L1 * s1_ * w1 - L2 * s12 * w12, -L2 * s12 * w12],
            ]
        )
        return x, J, Jd

    def rhs(t, s):
        th, thd, ph, phd = s[0:2], s[2:4], s[4:6], s[6:8]
        w, f = s[8:10], s[10:12]
        A, Bm = s[12:16].reshape(2, 2), s[16:20].reshape(2, 2)
        traj.derivatives(t, xd)
        x, J, Jd = kin(th, thd)
        e = xd[0] - x
        ed = xd[1] - J @ thd
        wd = -2 * gam * w + gam**2 * ed
        q = ed + k2 / (k1 * gam) * e - w / gam
        fd = -s1 * f + b1 * q
        Ad = -s2 * A + b2 * np.outer(q, xd[2])
        Bd = -s3 * Bm + b3 * np.outer(q, xd[1])
        Fd = A @ xd[2] + Bm @ xd[1] + f + k1 * gam**2 * w + k2 * gam**2 * e
        Fdd = (
            Ad @ xd[2]
            + A @ xd[3]
            + Bd @ xd[1]
            + Bm @ xd[2]
            + fd
            + k1 * gam**2 * wd
            + k2 * gam**2 * ed
        )
        Td = J.T @ Fd
        Tdd = Jd.T @ Fd + J.T @ Fdd
        E = Td - K_hat * (ph - th)
        sv = (Tdd - K_hat * (phd - thd)) + lam * E
        u = g.f0 + g.b * np.clip(sv / eps, -1, 1) + ka * sv
        # plant
        c2 = math.cos(th[1])
        m11 = I1 + I2 + M1 * LC1**2 + M2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * c2)
        m12 = I2 + M2 * (LC2**2 + L1 * LC2 * c2)
        m22 = I2 + M2 * LC2**2
        h = M2 * L1 * LC2 * math.sin(th[1])
        cor = np.array([-h * (2 * thd[0] * thd[1] + thd[1] ** 2), h * thd[0] ** 2])
        g1 = M1 * G * LC1 * math.cos(th[0]) + M2 * G * (
            L1 * math.cos(th[0]) + LC2 * math.cos(th[0] + th[1])
        )
        g2 = M2 * G * LC2 * math.cos(th[0] + th[1])
        tau = K * (ph - th)
        thdd = np.linalg.solve(np.array([[m11, m12], [m12, m22]]), tau - cor - np.array([g1, g2]))
        phdd = (u - tau) / B_rot
        return np.concatenate([thd, thdd, phd, phdd, wd, fd, Ad.ravel(), Bd.ravel()])

    from rlfj.runner import build

    b = build(scn)
    th0 = b.theta0
    s0 = np.zeros(20)
    s0[0:2] = th0
    s0[4:6] = b.plant.phi
    T = spec.simulation.duration
    t_eval = np.arange(int(round(T / 1e-4))) * 1e-4
    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0, t_eval[-1]), s0, method="LSODA", rtol=1e-6, atol=1e-9, t_eval=t_eval)
    wall = time.perf_counter() - t0
    assert sol.success, sol.message
    after = spec.criteria[0].after
    errs = []
    for k in np.nonzero(t_eval >= after - 1e-9)[0]:
        traj.derivatives(t_eval[k], xd)
        x, _, _ = kin(sol.y[0:2, k], sol.y[2:4, k])
        errs.append(np.linalg.norm(xd[0] - x))
    return max(errs), wall


def main(figures: dict) -> None:
    balls: dict[str, float] = {}

    def peer() -> float:
        balls["peer"], wall = peer_run()
        return wall

    def rlfj() -> float:
        t0 = time.perf_counter()
        res = run_scenario(PLANAR, write_outputs=False)
        wall = time.perf_counter() - t0
        balls["rlfj"] = res.criteria[0].value
        return wall

    rlfj()  # load the compiled kernels from numba's cache once, as a suite's worker does
    ratio, peer_wall, rlfj_wall = interleaved_ratio(peer, rlfj, repeats=5)
    agree = abs(balls["rlfj"] - balls["peer"]) / balls["peer"]
    print(
        f"  peer error ball {balls['peer']:.6g}, rlfj {balls['rlfj']:.6g} (differ by {agree:.2%}); "
        f"peer {peer_wall:.2f} s, rlfj {rlfj_wall:.2f} s (medians of 5, interleaved)",
        flush=True,
    )
    assert agree < 0.02, "the peer and rlfj disagree on the error ball by more than 2%"
    record(
        figures,
        "peer_ratio",
        ratio,
        "scipy LSODA hand-written peer wall time / rlfj wall time, planar2_circle as shipped",
    )
    figures["peer_error_ball_rel_diff"] = agree


if __name__ == "__main__":
    main({})
