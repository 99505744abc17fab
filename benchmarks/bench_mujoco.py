"""A peer in MuJoCo: the paper's controller on the same arm, written the way a skilled user would.

The model (MuJoCo's own URDF import of the scenario's robot, then :class:`mujoco.MjSpec`):

- each rotor is a hinge joint with ``armature`` = B on a near-massless body of the world;
- each joint spring is a fixed tendon (rotor angle - link angle) with ``stiffness`` = K and
  ``damping`` = D, at rest at zero length;
- the Euler integrator (semi-implicit, like DART's step), with its implicit damping switched off
  (``eulerdamp``: DART and rlfj's rotors take the damper force from the start of the step);
  contacts and joint limits off (rlfj enforces neither).

The Colbaugh-Gallegos law (eqs. (4)-(5), the filter and adaptive states advanced by explicit
Euler at the control rate) is written here by hand in numba and called once per control sample
from a plain Python loop around ``mujoco.mj_step``; it reads ``qpos`` / ``qvel`` and writes the
rotor torques into ``qfrc_applied`` in place. The planar arm's kinematics are hand-written too.
(The 7-DOF comparison, ``mujoco_peer_ratio_7dof``, is retired: it timed rlfj with DART's link
step on a thread of its own, a configuration no user command ran.) x_d comes from rlfj's
trajectories, evaluated for the whole run before the loop (inside the peer's timing), and the
initial state (the IK solution, the rotors' pre-load) from rlfj's build.

The two must agree on the first error-ball criterion within 1 % (an independent check of the
physics and the law). The figures are peer wall time / rlfj wall time
(``run_scenario(write_outputs=False)``), measured interleaved, median of repeats; the peer's
time includes building its model.
"""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np
from numba import njit

from benchmarks.common import PLANAR, interleaved_ratio, record
from rlfj.runner import build, run_scenario
from rlfj.scenario.load import load_scenario

TWO_PI = 2.0 * math.pi
#: mass and principal inertia of the rotor bodies (MuJoCo refuses massless moving bodies); the
#: rotor's inertia about its axis is armature + this, 1e-8 relative to the smallest B here
ROTOR_BODY_MASS = 1e-9


def mujoco_model(scn, b) -> tuple[mujoco.MjModel, np.ndarray, np.ndarray, np.ndarray]:
    """(model, link qpos indices, rotor qpos indices, rotor dof indices) for a built scenario."""
    spec = mujoco.MjSpec.from_file(str(b.model.urdf_path))
    sim = scn.spec.simulation
    spec.option.timestep = sim.dt
    spec.option.gravity = list(scn.spec.robot.gravity)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT) | int(
        mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    )
    names = list(b.model.joint_names)
    for j in spec.joints:
        j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    K, D, B = b.plant.K, b.plant.D, b.plant.B
    for i, name in enumerate(names):
        rotor = spec.worldbody.add_body(
            name=f"rotor_{name}",
            mass=ROTOR_BODY_MASS,
            inertia=[ROTOR_BODY_MASS] * 3,
        )
        rotor.add_joint(
            name=f"rotor_{name}",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0.0, 0.0, 1.0],
            armature=float(B[i]),
        )
        t = spec.add_tendon(
            name=f"spring_{name}",
            stiffness=float(K[i]),
            damping=float(D[i]),
            springlength=[0.0, 0.0],
        )
        t.wrap_joint(f"rotor_{name}", 1.0)
        t.wrap_joint(name, -1.0)
    m = spec.compile()

    def adr(jname: str, table) -> int:
        return int(table[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, jname)])

    link_q = np.array([adr(n, m.jnt_qposadr) for n in names], dtype=np.int64)
    rotor_q = np.array([adr(f"rotor_{n}", m.jnt_qposadr) for n in names], dtype=np.int64)
    rotor_v = np.array([adr(f"rotor_{n}", m.jnt_dofadr) for n in names], dtype=np.int64)
    assert np.array_equal(link_q, [adr(n, m.jnt_dofadr) for n in names])  # hinges: q = v index
    return m, link_q, rotor_q, rotor_v


# -------------------------------------------------------------------- the law, by hand (numba)


@njit(cache=True, nogil=True)
def cg_law(q, qd, ph, phd, x, J, Jd, xd, angle, p, s, u):  # pragma: no cover - compiled
    """u (n,) from the measurement, the task kinematics x, J, Jd and xd (5, n).

    p: k1, k2, gamma, ka, eps, lambda, sigma1..3, beta1..3, dt_control, then per joint f0, b,
    K_hat. s: w, f, A, B (n, n, n*n, n*n), then their derivatives from the previous sample, then
    a flag (1: a previous sample exists). Returns |e|."""
    n = q.shape[0]
    nn = n * n
    k1, k2, gam, ka, eps, lam = p[0], p[1], p[2], p[3], p[4], p[5]
    sg1, sg2, sg3, bt1, bt2, bt3, h = p[6], p[7], p[8], p[9], p[10], p[11], p[12]
    w, f, A, Bm = 0, n, 2 * n, 2 * n + nn
    d0 = 2 * n + 2 * nn  # derivatives follow the states in the same order
    flag = 2 * d0
    if s[flag] == 1.0:
        for i in range(d0):
            s[i] += h * s[d0 + i]
    s[flag] = 1.0
    g2 = gam * gam
    e = np.empty(n)  # (with numba's runtime: this is a peer, not rlfj)
    ed = np.empty(n)
    Fd = np.empty(n)
    Fdd = np.empty(n)
    en = 0.0
    for i in range(n):
        v = 0.0
        for j in range(n):
            v += J[i, j] * qd[j]
        ei = xd[0, i] - x[i]
        if angle[i]:
            ei = math.pi - ((math.pi - ei) % TWO_PI)
        e[i] = ei
        ed[i] = xd[1, i] - v
        en += ei * ei
    for i in range(n):
        wi, fi = s[w + i], s[f + i]
        wd = -2.0 * gam * wi + g2 * ed[i]
        qi = ed[i] + k2 / (k1 * gam) * e[i] - wi / gam
        fd = -sg1 * fi + bt1 * qi
        a = fi + k1 * g2 * wi + k2 * g2 * e[i]
        ad = fd + k1 * g2 * wd + k2 * g2 * ed[i]
        for j in range(n):
            aij = s[A + i * n + j]
            bij = s[Bm + i * n + j]
            daij = -sg2 * aij + bt2 * qi * xd[2, j]
            dbij = -sg3 * bij + bt3 * qi * xd[1, j]
            a += aij * xd[2, j] + bij * xd[1, j]
            ad += daij * xd[2, j] + aij * xd[3, j] + dbij * xd[1, j] + bij * xd[2, j]
            s[d0 + A + i * n + j] = daij
            s[d0 + Bm + i * n + j] = dbij
        s[d0 + w + i] = wd
        s[d0 + f + i] = fd
        Fd[i] = a
        Fdd[i] = ad
    for j in range(n):
        td = 0.0
        tdd = 0.0
        for i in range(n):
            td += J[i, j] * Fd[i]
            tdd += Jd[i, j] * Fd[i] + J[i, j] * Fdd[i]
        kh = p[13 + 3 * j + 2]
        E = td - kh * (ph[j] - q[j])
        sj = tdd - kh * (phd[j] - qd[j]) + lam * E
        r = min(1.0, max(-1.0, sj / eps))
        u[j] = p[13 + 3 * j] + p[13 + 3 * j + 1] * r + ka * sj
    return math.sqrt(en)


@njit(cache=True, nogil=True)
def planar_kin(q, qd, geo, x, J, Jd):  # pragma: no cover - compiled
    """End point of a two-link planar arm (link lengths geo[0], geo[1]), J and J_dot."""
    l1, l2 = geo[0], geo[1]
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c12, s12 = math.cos(q[0] + q[1]), math.sin(q[0] + q[1])
    x[0] = l1 * c1 + l2 * c12
    x[1] = l1 * s1 + l2 * s12
    J[0, 0], J[0, 1] = -l1 * s1 - l2 * s12, -l2 * s12
    J[1, 0], J[1, 1] = l1 * c1 + l2 * c12, l2 * c12
    w1, w12 = qd[0], qd[0] + qd[1]
    Jd[0, 0], Jd[0, 1] = -l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12
    Jd[1, 0], Jd[1, 1] = -l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12


@njit(cache=True, nogil=True)
def planar_control(qpos, qvel, lq, rq, rv, geo, x, J, Jd, xd, angle, p, s, u, qfrc):  # noqa
    n = lq.shape[0]
    q, qd, ph, phd = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        q[i], qd[i] = qpos[lq[i]], qvel[lq[i]]
        ph[i], phd[i] = qpos[rq[i]], qvel[rv[i]]
    planar_kin(q, qd, geo, x, J, Jd)
    en = cg_law(q, qd, ph, phd, x, J, Jd, xd, angle, p, s, u)
    for i in range(n):
        qfrc[rv[i]] = u[i]
    return en


def _per_joint(v, n: int) -> list[float]:
    return [float(a) for a in v] if isinstance(v, (list, tuple)) else [float(v)] * n


def law_parameters(spec, n: int) -> np.ndarray:
    c = spec.controller
    g = c.gains
    sig = _per_joint(g.sigma, 3)
    bet = _per_joint(g.beta, 3)
    f0, bb = _per_joint(g.f0, n), _per_joint(g.b, n)
    kh = _per_joint(c.nominal_stiffness if c.nominal_stiffness is not None else 1.0, n)
    head = [g.k1, g.k2, g.gamma, g.ka, g.epsilon, g.lambda_, *sig, *bet, 1.0 / c.rate]
    return np.array(head + [v for j in range(n) for v in (f0[j], bb[j], kh[j])], dtype=float)


def peer_run(path) -> tuple[float, float, float]:
    """(error ball, wall time in all, wall time of the loop) of the MuJoCo peer (the planar
    two-link arm of robots/planar2.urdf)."""
    t_start = time.perf_counter()
    scn = load_scenario(path)
    spec = scn.spec
    b = build(scn)
    m, lq, rq, rv = mujoco_model(scn, b)
    d = mujoco.MjData(m)
    n = len(lq)
    d.qpos[lq] = b.theta0
    d.qpos[rq] = b.plant.phi
    d.qvel[:] = 0.0
    dec = b.decimation
    steps = int(round(spec.simulation.duration / spec.simulation.dt))
    n_samples = -(-steps // dec)
    t_samples = np.arange(n_samples) * (dec * spec.simulation.dt)
    xd_all = b.desired.evaluate_block(t_samples, np.zeros((n_samples, 5, n)))
    task = b.controller.context.task
    angle = task.angular.astype(np.bool_)
    p = law_parameters(spec, n)
    s = np.zeros(2 * (2 * n + 2 * n * n) + 1)
    x, J, Jd, u = np.zeros(n), np.zeros((n, n)), np.zeros((n, n)), np.zeros(n)
    crit = next(c for c in spec.criteria if c.type == "error_ball")
    first_kept = int(np.searchsorted(t_samples, crit.after - 1e-9))
    e_norm = np.zeros(n_samples)
    qpos, qvel, qfrc = d.qpos, d.qvel, d.qfrc_applied
    step = mujoco.mj_step
    t_loop = time.perf_counter()
    geo = np.array([1.0, 1.0])  # robots/planar2.urdf: 1 m links
    for k in range(steps):
        if k % dec == 0:
            e_norm[k // dec] = planar_control(
                qpos, qvel, lq, rq, rv, geo, x, J, Jd, xd_all[k // dec], angle, p, s, u, qfrc
            )
        step(m, d)
    t_end = time.perf_counter()
    return float(e_norm[first_kept:].max()), t_end - t_start, t_end - t_loop


def compare(path, repeats: int) -> tuple[float, float, float, float, float]:
    """(ratio, peer time, rlfj time, peer loop time, relative error-ball difference)."""
    balls: dict[str, float] = {}
    loops: list[float] = []

    def peer() -> float:
        balls["peer"], wall, loop = peer_run(path)
        loops.append(loop)
        return wall

    def rlfj() -> float:
        t0 = time.perf_counter()
        res = run_scenario(path, write_outputs=False)
        wall = time.perf_counter() - t0
        balls["rlfj"] = next(c.value for c in res.criteria if c.type == "error_ball")
        return wall

    peer()  # compile / load both from numba's cache before timing
    rlfj()
    loops.clear()
    ratio, peer_wall, rlfj_wall = interleaved_ratio(peer, rlfj, repeats=repeats)
    agree = abs(balls["rlfj"] - balls["peer"]) / balls["rlfj"]
    return ratio, peer_wall, rlfj_wall, float(np.median(loops)), agree


PEER_SCRIPT = """
import json, sys
sys.path.insert(0, {root!r})
from pathlib import Path
from benchmarks.bench_mujoco import peer_run
ball, _, loop = peer_run(Path({path!r}))
print(json.dumps({{"ball": ball, "loop": loop}}))
"""


def whole_commands(path, repeats: int) -> tuple[float, float, float, float, float]:
    """(ratio, peer wall, rlfj wall, peer loop, relative error-ball difference) of the peer's
    whole script (a fresh interpreter: imports, model, loop) against a whole
    ``rlfj run --outputs none`` (summary.json only) in a fresh process too (``RLFJ_SERVER=0``),
    interleaved."""
    import json
    import os
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from benchmarks.bench_commands import rlfj_command
    from benchmarks.common import ROOT

    balls: dict[str, float] = {}
    loops: list[float] = []
    tmp = Path(tempfile.mkdtemp(prefix="rlfj-bench-"))

    def peer() -> float:
        code = PEER_SCRIPT.format(root=str(ROOT), path=str(path))
        t0 = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True
        ).stdout
        wall = time.perf_counter() - t0
        got = json.loads(out.strip().splitlines()[-1])
        balls["peer"] = got["ball"]
        loops.append(got["loop"])
        return wall

    def rlfj() -> float:
        t0 = time.perf_counter()
        subprocess.run(
            [*rlfj_command(), "run", str(path), "--outputs", "none", "--out", str(tmp)],
            capture_output=True,
            text=True,
            cwd=ROOT,
            env={**os.environ, "RLFJ_SERVER": "0"},
        )
        wall = time.perf_counter() - t0
        summary = json.loads((tmp / "summary.json").read_text())
        balls["rlfj"] = next(c["value"] for c in summary["criteria"] if c["type"] == "error_ball")
        return wall

    peer()  # both kernel caches filled and in the page cache before timing
    rlfj()
    loops.clear()
    ratio, peer_wall, rlfj_wall = interleaved_ratio(peer, rlfj, repeats=repeats)
    agree = abs(balls["rlfj"] - balls["peer"]) / balls["rlfj"]
    return ratio, peer_wall, rlfj_wall, float(np.median(loops)), agree


def main(figures: dict, repeats: int = 5) -> None:
    # (mujoco_peer_ratio_7dof is retired: it timed run_scenario without outputs on a
    # configuration no user command runs; issue 29)
    key, path = "mujoco_peer_ratio_planar", PLANAR
    ratio, pw, rw, loop, agree = whole_commands(path, repeats)
    print(
        f"  {path.name}: error balls differ by {agree:.3%}; MuJoCo peer's script {pw:.3f} s "
        f"(its loop {loop:.3f} s), rlfj run --outputs none {rw:.3f} s (medians of {repeats}, "
        "interleaved)",
        flush=True,
    )
    assert agree < 0.01, f"{path.name}: the MuJoCo peer and rlfj disagree by {agree:.2%}"
    record(
        figures,
        key,
        ratio,
        f"MuJoCo peer's whole script / whole rlfj run --outputs none, {path.name}",
    )
    figures[key.replace("ratio", "error_ball_rel_diff")] = agree


if __name__ == "__main__":
    main({})
