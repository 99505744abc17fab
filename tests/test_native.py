"""DART's calls made from compiled code (rlfj.model.native) are dartpy's, bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rlfj import run_scenario
from rlfj.loop.sim import _sigma_min
from rlfj.model import native
from rlfj.runner import build
from rlfj.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
IIWA = ROOT / "scenarios" / "iiwa14_waypoints_arm_angle.yaml"
PLANAR = ROOT / "scenarios" / "planar2_circle.yaml"
FL = ROOT / "scenarios" / "compare" / "iiwa14_exact" / "feedback_linearization.yaml"
FRICTION = "faults=[{type: friction, side: link, viscous: 0.1, coulomb: 0.5, at: 0.02, until: 0.3}]"


def _states(rng: np.random.Generator, n: int, k: int) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(rng.uniform(-2, 2, n), rng.uniform(-3, 3, n)) for _ in range(k)]


@pytest.mark.parametrize("bare", [True, False], ids=["unconstrained", "world_step"])
def test_native_link_step_is_dartpys_bit_for_bit(bare):
    """The same 300 steps under changing joint forces, once through dartpy's calls and once
    through the native ones, from the same state: identical positions and velocities."""
    b = build(load_scenario(IIWA))
    plant = b.plant
    skel, world, n = plant.skeleton, plant.world, plant.n
    nl = native.native_links(skel, world, bare)
    assert nl is not None and nl.bare is bare
    rng = np.random.default_rng(7)
    forces = rng.normal(scale=20.0, size=(300, n))
    q0, v0 = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)

    def by_dartpy() -> tuple[np.ndarray, np.ndarray]:
        skel.setPositions(q0)
        skel.setVelocities(v0)
        for f in forces:
            skel.setForces(f)
            if bare:
                skel.computeForwardDynamics()
                skel.integrateVelocities(plant.dt)
                skel.integratePositions(plant.dt)
            else:
                world.step()
        return np.array(skel.getPositions()), np.array(skel.getVelocities())

    def by_native() -> tuple[np.ndarray, np.ndarray]:
        skel.setPositions(q0)
        skel.setVelocities(v0)
        pos, vel = np.zeros(n), np.zeros(n)
        for f in forces:
            native.link_step(nl.fns, nl.skeleton, nl.world, nl.dofs, bare, f, pos, vel, plant.dt)
        assert np.array_equal(pos, skel.getPositions())  # what it read is DART's state
        return pos, vel

    qa, va = by_dartpy()
    qb, vb = by_native()
    assert np.abs(qa - q0).max() > 1e-3  # the arm moved
    assert np.array_equal(qa, qb) and np.array_equal(va, vb)


@pytest.mark.parametrize("external", [False, True], ids=["plain", "fault_terms"])
def test_the_plants_step_is_the_same_natively_or_through_dartpy(external, monkeypatch):
    """FlexibleJointPlant.step (the Python loop's step: World::step and the rotors in one
    compiled call) against the same plant stepping through dartpy: identical states over 400
    steps under changing torques, with link Coulomb friction (a constraint DART's world solves)
    switched on halfway, and with the fault terms' step (``external``)."""
    ref, fast = build(load_scenario(IIWA)).plant, build(load_scenario(IIWA)).plant
    rng = np.random.default_rng(3)
    for p in (fast, ref):
        p.reset(np.linspace(-0.5, 0.9, p.n), theta_dot=np.full(p.n, 0.3))
        if external:
            p.enable_external_torques()
            p.motor_viscous[:] = 0.2
            p.motor_coulomb[:] = 0.1
    u0 = ref.gravity_torques()
    monkeypatch.setenv(native.ENV, "0")
    ref.step(u0.copy())  # a plant asks for the native step at its first
    monkeypatch.delenv(native.ENV)
    fast.step(u0.copy())
    for k in range(1, 400):
        u = ref.gravity_torques() + rng.normal(scale=5.0, size=ref.n)
        if k == 200:
            for p in (fast, ref):
                p.set_link_friction(1, 0.1, 0.5)
        for p in (fast, ref):
            if external:
                p.tau_ext_link[:] = 0.5 * np.sin(k / 30.0)
                p.tau_ext_motor[:] = 0.2
            p.step(u.copy())
    assert fast._native is not None and ref._native is None  # the two paths ran
    assert fast.steps == ref.steps == 400
    assert np.abs(fast.theta - np.linspace(-0.5, 0.9, fast.n)).max() > 1e-2  # it moved
    assert np.array_equal(fast.state, ref.state)
    assert np.array_equal(fast.skeleton.getPositions(), ref.skeleton.getPositions())


def test_native_dynamics_are_dartpys_bit_for_bit():
    """M(q), h(q, q_dot), g(q) read natively equal dartpy's at random states."""
    b = build(load_scenario(FL))
    dyn = b.controller.model.dynamics
    skel = dyn._skel
    nd = native.native_dynamics(skel)
    assert nd is not None and dyn._native is not None
    n = skel.getNumDofs()
    M, h, g = np.zeros((n, n)), np.zeros(n), np.zeros(n)
    for q, qd in _states(np.random.default_rng(1), n, 20):
        native.dynamics_at(nd.fns, nd.skeleton, nd.dofs, q, qd, M, h, g, 7)
        skel.setPositions(q)
        skel.setVelocities(qd)
        assert np.array_equal(M, skel.getMassMatrix())
        assert np.array_equal(h, skel.getCoriolisAndGravityForces())
        assert np.array_equal(g, skel.getGravityForces())
        assert not np.array_equal(h, g)  # the velocity terms are there
        assert np.array_equal(np.array(skel.getPositions()), q)  # the state was set


def test_native_calls_can_be_turned_off_and_read_only_pybind11_wrappers(monkeypatch):
    class NotAWrapper:
        def getNumDofs(self) -> int:
            return 2

    assert native._value_pointer(NotAWrapper()) == 0  # its memory is never read
    assert native.native_dynamics(NotAWrapper()) is None
    monkeypatch.setenv(native.ENV, "0")
    b = build(load_scenario(PLANAR))
    assert native.native_links(b.plant.skeleton, b.plant.world, True) is None
    assert native.native_dynamics(b.plant.skeleton) is None


@pytest.mark.parametrize(
    "path, overrides",
    [(PLANAR, []), (FL, []), (PLANAR, ["simulation.duration=0.5", FRICTION])],
    ids=["cg", "hybrid", "link_friction"],
)
@pytest.mark.slow
def test_a_run_is_the_same_with_dart_called_natively_or_through_dartpy(
    path, overrides, monkeypatch
):
    """The compiled (or hybrid) body with DART's calls made natively records the run that the
    same body records calling dartpy (link friction changes the step from the unconstrained
    one to World::step and back, mid-run)."""
    scn = load_scenario(path, overrides)
    a = run_scenario(scn, write_outputs=False)
    assert a.timing["dart_calls"] == "native" and a.timing["loop_body"] != "python"
    monkeypatch.setenv(native.ENV, "0")
    b = run_scenario(scn, write_outputs=False)
    assert b.timing["dart_calls"] == "dartpy"
    assert a.status == b.status and a.message == b.message
    for name in ("theta", "theta_dot", "phi", "u", "e_norm", "sigma_min"):
        assert np.array_equal(a.signal(name), b.signal(name), equal_nan=True), name


def test_sigma_min_by_jacobi_matches_the_svd_on_a_drifting_sequence():
    """The warm-started Jacobi of the flush against LAPACK's SVD along a smooth sequence of
    7 x 7 matrices (as J_a along a path), one that passes close to a rank drop, and random
    matrices."""
    from rlfj.loop.compiled import sigma_min_stack

    rng = np.random.default_rng(4)
    A0, A1 = rng.normal(size=(7, 7)), rng.normal(size=(7, 7))
    s = np.linspace(0, 1, 3000)
    J = np.array([(1 - a) * A0 + a * A1 for a in s])
    u, sv, vt = np.linalg.svd(A0)
    sv[-1] = 1e-7  # nearly singular at the start
    J[:50] = np.array([u @ np.diag(sv * (1 + 1e-3 * k)) @ vt for k in range(50)])
    J = np.concatenate([J, rng.normal(size=(200, 7, 7))])
    out = np.zeros(len(J))
    sigma_min_stack(J, np.eye(7), np.zeros((7, 7)), np.zeros(7), out, 0)
    ref = np.linalg.svd(J, compute_uv=False)[:, -1]
    np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(_sigma_min(J[:100]), ref[:100], rtol=1e-9, atol=1e-14)
    bad = J[:3].copy()
    bad[1, 2, 3] = np.nan
    sig = np.zeros(3)
    sigma_min_stack(bad, np.eye(7), np.zeros((7, 7)), np.zeros(7), sig, 0)
    assert np.isnan(sig[1]) and np.isfinite(sig[[0, 2]]).all()


def test_packed_dynamics_handle_gives_the_same_values():
    b = build(load_scenario(FL))
    skel = b.controller.model.dynamics._skel
    nd = native.native_dynamics(skel)
    assert nd is not None
    handle = nd.packed()
    assert handle.shape == (native.packed_size(skel.getNumDofs()),)
    n = skel.getNumDofs()
    out_a = [np.zeros((n, n)), np.zeros(n), np.zeros(n)]
    out_b = [np.zeros((n, n)), np.zeros(n), np.zeros(n)]
    for q, qd in _states(np.random.default_rng(2), n, 5):
        native.dynamics_at(nd.fns, nd.skeleton, nd.dofs, q, qd, *out_a, 7)
        native.dynamics_at_packed(handle, q, qd, *out_b, 7)
        for a, c in zip(out_a, out_b, strict=True):
            assert np.array_equal(a, c)
