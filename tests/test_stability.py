"""The linearised sampled closed loop (rlfj.controllers.stability) against the simulated loop
itself, and each verdict on a case built to trigger it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rlfj.controllers import stability as st
from rlfj.controllers.base import Measurement, Reference
from rlfj.controllers.cg_kernel import CG_ARENA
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
        arena = CG_ARENA.views(c._arena, n)  # the controller's state fields, by name
        arena["pending"][0] = 0.0  # the states are z_k: no integration at this update
        meas = Measurement(p.theta, p.theta_dot, p.phi, p.phi_dot)
        u = c.update(self.t, meas, Reference(self.xd.copy())).u.copy()
        for _ in range(b.decimation):
            p.step(u)
        Tc = c.dt
        z = np.concatenate(
            [c.w + Tc * arena["pw"], c.f + Tc * arena["pf"], (c.A + Tc * arena["pA"]).ravel(),
             (c.B + Tc * arena["pB"]).ravel()]
        )  # fmt: skip
        return np.concatenate([p.theta, p.theta_dot, p.phi, p.phi_dot, z])


def _state_on_path(b, t: float, rng: np.random.Generator):
    """A state near the path at time t with non-zero controller states."""
    from rlfj.model.kinematics import solve_ik

    task = b.controller.context.task
    xd = b.desired.evaluate(t).copy()
    theta = solve_ik(task, b.theta0, xd[0])
    n = b.plant.n
    _, J, _ = task.at(theta)
    theta_dot = np.linalg.solve(J, xd[1]) + 0.01 * rng.standard_normal(n)
    b.plant.reset(theta)
    phi = b.plant.phi.copy() + 1e-3 * rng.standard_normal(n)
    phi_dot = theta_dot + 0.01 * rng.standard_normal(n)
    z = np.concatenate([0.01 * rng.standard_normal(2 * n), 0.1 * rng.standard_normal(2 * n * n)])
    return xd, np.concatenate([theta, theta_dot, phi, phi_dot, z])


def _fd_jacobian(F, x: np.ndarray) -> np.ndarray:
    cols = []
    for i in range(x.size):
        h = 1e-6 * max(1.0, abs(x[i]))
        e = np.zeros(x.size)
        e[i] = h
        cols.append((F(x + e) - F(x - e)) / (2 * h))
    return np.array(cols).T


def _model_map(b, loop_fn, xd, x, t, reduced=False):
    """Phi of rlfj.controllers.stability at the state x (its F_d, F_d_dot from the controller
    there, each joint's sat slope from where its s is: b/eps + k_a inside the layer, k_a
    outside)."""
    n = b.plant.n
    loop_fn(x)  # leaves the controller's F_d, F_d_dot of the update at x in its arena
    c = b.controller
    arena = CG_ARENA.views(c._arena, n)
    F_d = arena["Fd"].copy()
    F_d_dot = arena["Fdd"].copy()
    s = c.s.copy()
    p = b.plant
    p.reset(x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n : 4 * n])
    pt = st.point_at(
        p, c.context.task, t, x[:n], xd, theta_dot=x[n : 2 * n], tau_J=p.tau_J.copy(),
        F_d=F_d, F_d_dot=F_d_dot,
    )  # fmt: skip
    gains = st.Gains.from_spec(b.scenario.spec.controller, n)
    slope = np.where(np.abs(s) < gains.epsilon, gains.b / gains.epsilon + gains.ka, gains.ka)
    Phi = st.closed_loop_map(pt, gains, st.loop_of(b), reduced=reduced, slope=slope)
    return Phi, s, gains, pt, slope


def _compare(path, *overrides, t=3.0, where="inside", tol=1e-6):
    scn, b = _built(path, *overrides)
    xd, x = _state_on_path(b, t, np.random.default_rng(1))
    F = ClosedLoop(b, xd, t)
    Phi, s, gains, _, _ = _model_map(b, F, xd, x, t)
    margin = np.abs(s) / gains.epsilon
    # the perturbations must not cross the layer's edge
    assert (margin < 0.5).all() if where == "inside" else (margin > 2.0).all()
    J_fd = _fd_jacobian(F, x)
    scale = np.abs(J_fd).max(axis=1, keepdims=True)
    assert np.abs(J_fd - Phi).max() / np.abs(J_fd).max() < tol
    assert (np.abs(J_fd - Phi) / scale).max() < 100 * tol  # row by row
    rho_fd, rho = st.spectral_radius(J_fd), st.spectral_radius(Phi)
    assert rho == pytest.approx(rho_fd, rel=1e-3 * tol**0.5)
    return rho


def test_the_map_is_the_jacobian_of_the_simulated_loop_inside_the_layer():
    # 5 physics steps per control period (the held command over semi-implicit Euler steps),
    # transmission damping, s inside a wide boundary layer (slope b/eps + ka)
    _compare(
        DEMO, "controller.rate=2000", "controller.gains.epsilon=10000",
        "controller.gains.b=20000", "robot.joints.default.damping=0.5", tol=3e-4,
    )  # fmt: skip


def test_the_map_is_the_jacobian_of_the_simulated_loop_outside_the_layer():
    # the demo's eps = 1: |s| is far outside, the sat is flat and the slope is ka alone
    _compare(DEMO, "controller.rate=2000", where="outside", tol=3e-4)


def test_the_map_is_the_jacobian_of_the_simulated_loop_on_the_7dof_arm():
    # one physics step per period: the linearised map is exact up to the differences
    rho = _compare(
        IIWA, "controller.gains.epsilon=100000", "controller.gains.b=10000", t=2.5, tol=1e-7
    )
    assert rho > 1.0  # b/eps = 0.1 on the light wrist at 5 kHz: the layer's loop is unstable


def test_the_reduced_adaptive_states_keep_the_spectrum():
    """A, B act only along span(x_d derivatives): the full map's extra eigenvalues are the
    decoupled 1 - Tc sigma of the other columns."""
    scn, b = _built(DEMO, "controller.rate=2000", "controller.gains.sigma=[0.1, 0.3, 0.7]")
    xd, x = _state_on_path(b, 3.0, np.random.default_rng(2))
    F = ClosedLoop(b, xd, 3.0)
    full, *_ = _model_map(b, F, xd, x, 3.0)
    red, _, gains, pt, slope = _model_map(b, F, xd, x, 3.0, reduced=True)
    ev_full = np.sort_complex(np.linalg.eigvals(full))
    ev_red = np.linalg.eigvals(red)
    Tc = 1.0 / 2000.0
    n, r = 2, st._basis(pt.xd).shape[1]
    extra = [1 - Tc * 0.3] * (n * (n - r)) + [1 - Tc * 0.7] * (n * (n - r))
    assert ev_full.size == ev_red.size + len(extra)
    np.testing.assert_allclose(
        ev_full, np.sort_complex(np.concatenate([ev_red, extra])), rtol=0, atol=1e-9
    )


def test_the_held_command_map_is_the_step_repeated():
    scn, b = _built(DEMO, "controller.rate=1000", "robot.joints.default.damping=0.3")
    pts = st.operating_points(b, [2.0])
    S, G1 = st.plant_step_matrices(pts[0], st.loop_of(b))
    P, G = st.held_command_map(S, G1, 10)
    P_ref, G_ref = np.eye(8), np.zeros((8, 2))
    for _ in range(10):
        P_ref, G_ref = S @ P_ref, S @ G_ref + G1
    np.testing.assert_allclose(P, P_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(G, G_ref, rtol=1e-12, atol=1e-15)


# -- each verdict on a case built for it, and the simulation agreeing -------------------------


def _verdict(path, *overrides):
    scn = load_scenario(path, list(overrides))
    return scn, st.analyze(build(scn))


def test_the_demo_as_shipped_is_stable():
    _, v = _verdict(DEMO)
    assert v.level == "stable" and v.rho < 1.0 and v.suggestions == ()
    assert "stable at 10000 Hz" in v.message()


def test_the_demo_at_1khz_is_unstable_and_the_suggested_rate_tracks():
    scn, v = _verdict(DEMO, "controller.rate=1000")
    assert v.level == "unstable" and v.rho > 1.0 and v.growth_per_s > 1.0
    rate = {s.parameter: s for s in v.suggestions}["rate"].value
    assert rate is not None and 1000.0 < rate <= 5000.0
    bad = run_scenario(scn, write_outputs=False)
    assert bad.status == "diverged"  # at 5.6 s
    ok = run_scenario(load_scenario(DEMO, [f"controller.rate={rate!r}"]), write_outputs=False)
    assert ok.status == "passed"


def test_a_tiny_epsilon_in_use_is_bounded_chattering():
    # b = 50 holds the demo's torques, so s sits in a layer of half-width 0.05 whose gain
    # b/eps = 1000 the 10 kHz loop cannot take: u chatters across it, and stays bounded
    over = ("controller.gains.b=50", "controller.gains.epsilon=0.05", "simulation.duration=3")
    scn, v = _verdict(DEMO, *over)
    assert v.level == "chattering" and v.rho > 1.0
    assert v.rho_ka < 1.0
    eps = {s.parameter: s for s in v.suggestions}["epsilon"].value
    assert eps is not None and eps > 0.05
    r = run_scenario(scn, write_outputs=False)
    assert r.status in ("passed", "failed") and r.metrics["max_error"] < 0.01
    u = r.signal("u")[len(r.t) // 2 :]
    du = np.diff(u, axis=0)
    flips = (du[1:] * du[:-1] < 0).mean(axis=0)
    assert flips.max() > 0.3  # the command zig-zags sample to sample
    # with the suggested epsilon it no longer does, and the verdict says stable
    scn2, v2 = _verdict(DEMO, *over[:1], f"controller.gains.epsilon={eps * 1.1!r}", over[2])
    assert v2.level == "stable"


def test_the_demo_with_eps_0_01_chatters_but_stays_bounded():
    # with b = 1 the demo's s enters the layer only where joint j2's torque passes through
    # zero; there the layer's gain b/eps = 100 cannot be sampled at 10 kHz: bounded chattering
    # (the old per-joint check said "unstable"), and the run keeps the error ball of eps = 1
    scn, v = _verdict(DEMO, "controller.gains.epsilon=0.01")
    assert v.level == "chattering" and v.rho_inside > 1.0 and v.rho_ka < 1.0
    r = run_scenario(scn, write_outputs=False)
    ref = run_scenario(load_scenario(DEMO), write_outputs=False)
    assert r.status == ref.status == "passed"
    assert r.criteria[0].value == pytest.approx(ref.criteria[0].value, rel=0.02)


def _light_wrist(tmp_path, factor):
    import xml.etree.ElementTree as ET

    tree = ET.parse(ROOT / "robots" / "iiwa14.urdf")
    link = [ln for ln in tree.getroot().iter("link") if ln.find("inertial") is not None][-1]
    inertial = link.find("inertial")
    m = inertial.find("mass")
    m.set("value", repr(float(m.get("value")) * factor))
    i = inertial.find("inertia")
    for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz"):
        if k in i.attrib:
            i.set(k, repr(float(i.get(k)) * factor))
    out = tmp_path / "iiwa14_light_wrist.urdf"
    tree.write(out)
    return out


def test_a_light_wrist_is_unstable_and_the_suggested_rate_holds(tmp_path):
    """link7 at a tenth of its mass: its rotor-link mode sqrt(K (1/B + 1/I)) outruns 5 kHz."""
    urdf = _light_wrist(tmp_path, 0.1)
    over = [f"robot.urdf={urdf}", "simulation.duration=0.3"]
    scn, v = _verdict(IIWA, *over)
    assert v.level == "unstable"
    fix = {s.parameter: s for s in v.suggestions}["rate"]
    assert fix.value is not None and fix.value > 5000.0
    assert run_scenario(scn, write_outputs=False).status == "diverged"
    dt = 1.0 / fix.value  # the suggestion is one physics step per period here
    scn2 = load_scenario(IIWA, over + [f"controller.rate={fix.value!r}", f"simulation.dt={dt!r}"])
    assert st.analyze(build(scn2), suggest=False).level != "unstable"
    r = run_scenario(scn2, write_outputs=False)
    assert r.status != "diverged" and r.metrics["max_error"] < 0.1


def test_screening_needs_no_simulation_and_reuses_the_points():
    scn, b = _built(DEMO)
    pts = st.operating_points(b)
    loop = st.loop_of(b)
    g = st.Gains.from_spec(scn.spec.controller, 2)
    from dataclasses import replace

    levels = [st.screen(pts, replace(g, ka=k), loop, suggest=False).level for k in (1, 10)]
    assert levels == ["stable", "unstable"]  # ka = 10: the 10 kHz torque loop cannot take it


def test_rlfj_run_prints_the_prediction_before_the_run(tmp_path):
    from click.testing import CliRunner

    from rlfj.cli import cli

    out = CliRunner().invoke(
        cli,
        ["run", str(DEMO), "--out", str(tmp_path / "r"), "--set", "controller.rate=1000",
         "--set", "simulation.duration=1.0"],
    )  # fmt: skip
    assert out.exit_code == 1
    text = out.output
    pred = text.index("theory closed_loop: warning: the sampled closed loop is unstable at 1000")
    assert "theory robust_gain: unverified" in text
    assert pred < text.index("scenario planar2_circle: FAILED")
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["stability"]["level"] == "unstable"
    assert [f["level"] for f in summary["theory"] if f["check"] == "closed_loop"] == ["warning"]


# -- the verdict over the path -----------------------------------------------------------------


def test_path_growth_is_the_log_spectral_radius_of_the_product_over_the_duration():
    """Against the product formed directly (matrix powers, no rescaling), on maps that do not
    commute; and on diagonal maps held for thousands of periods, in closed form."""
    rng = np.random.default_rng(3)
    phis = [np.eye(4) + 0.05 * rng.standard_normal((4, 4)) for _ in range(3)]
    counts = [7, 3, 12]
    direct = np.eye(4)
    for phi, n in zip(phis, counts, strict=True):
        direct = np.linalg.matrix_power(phi, n) @ direct
    T = 0.37
    want = np.log(np.max(np.abs(np.linalg.eigvals(direct)))) / T
    assert st.path_growth(phis, counts, T) == pytest.approx(want, rel=1e-10)
    # a locally unstable map held briefly, stable ones around it: e^{g T} over the whole path
    d = [np.diag([0.9999, 0.5]), np.diag([1.0004, 0.4]), np.diag([0.9999, 0.3])]
    counts = [20000, 5000, 20000]
    T = 45000 * 1e-4
    want = (40000 * np.log(0.9999) + 5000 * np.log(1.0004)) / T
    assert want < 0
    assert st.path_growth(d, counts, T) == pytest.approx(want, rel=1e-9)


def test_periods_per_point_cover_the_path_once():
    pts = [type("P", (), {"t": t})() for t in (0.0, 1.0, 2.0, 4.0)]
    assert st.periods_per_point(pts, 0.01) == [50, 100, 150, 100]


def test_a_transient_local_instability_is_a_note_and_the_run_holds():
    """The demo with beta x 3 over 2 s: the frozen loop is unstable at t = 1.5 s (the worst
    instant), but not over the path; the verdict is stable with a note naming the time, and
    the simulated run stays on its path."""
    over = ("controller.gains.beta=[6000.0, 6000.0, 6000.0]", "simulation.duration=2")
    scn, v = _verdict(DEMO, *over)
    assert v.local_level == "unstable" and v.growth_per_s > 0.5 and v.t_worst == 1.5
    assert v.level == "stable" and v.growth_path_per_s < 0 and v.duration_s == 2.0
    assert v.notes and "t = 1.5 s" in v.notes[0] and "locally unstable" in v.notes[0]
    assert "note: locally unstable at t = 1.5 s" in v.message()
    d = v.to_dict()
    assert d["level"] == "stable" and d["notes"] == list(v.notes)
    r = run_scenario(scn, write_outputs=False)
    assert r.status != "diverged" and r.metrics["max_error"] < 0.01
