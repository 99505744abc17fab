"""The built-in controllers in the compiled loop body against the Python loop, bit for bit:
those with a compiled law (rigid_pbac, open_loop, feedback_linearization; colbaugh_gallegos in
test_loop_kernel), with their kernels against their numpy references, and the other
model-based baselines in the hybrid body (the compiled body with their update, DART's M and h
of the nominal model, called from Python at each control sample)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rlfj.controllers.base import Measurement, Reference
from rlfj.runner import build, run_scenario
from rlfj.scenario.load import load_scenario

from .same_run import assert_same_run, both_bodies

COMPARE = Path(__file__).resolve().parent.parent / "scenarios" / "compare"

CASES = [
    # u = T_d on soft joints: the rotor mode grows until the run stops (expect: fail)
    ("rigid_pbac_soft_joint.yaml", []),
    ("rigid_pbac_soft_joint.yaml", ["simulation.duration=0.2", "controller.rate=2500.0"]),
    (
        "rigid_pbac_soft_joint.yaml",
        [
            "simulation.duration=0.2",
            "faults=[{type: sensor_bias, signal: theta, value: 1.0e-5}, "
            "{type: delay, samples: 1, at: 0.05}]",
        ],
    ),
    ("open_loop_identification.yaml", ["simulation.duration=1.0"]),
    (
        "open_loop_identification.yaml",
        ["simulation.duration=1.0", "controller.table.interpolation=hold"],
    ),
    (
        "open_loop_identification.yaml",
        [
            "simulation.duration=0.5",
            "faults=[{type: actuator_saturation, max_abs: 5.0}, "
            "{type: torque_disturbance, side: link, shape: white_noise, std: 0.2}]",
        ],
    ),
]


@pytest.mark.parametrize(
    ("name", "sets"), CASES, ids=[f"{n}:{s[-1][:30]}" if s else n for n, s in CASES]
)
def test_compiled_body_records_the_python_loops_run(name, sets):
    fast, ref = both_bodies(load_scenario(COMPARE / name, sets), batch_size=113)
    assert fast.timing["loop_body"] == "compiled"
    assert_same_run(fast, ref)


HYBRID = [
    ("pd_gravity_circle.yaml", ["simulation.duration=0.5"]),
    ("singular_perturbation_stiff.yaml", ["simulation.duration=0.5"]),
    ("iiwa14_exact/pd_gravity.yaml", ["simulation.duration=0.2"]),
    ("iiwa14_wrong_model/singular_perturbation.yaml", ["simulation.duration=0.2"]),
    (
        "pd_gravity_circle.yaml",
        [
            "simulation.duration=0.4",
            "faults=[{type: sensor_noise, signal: phi, std: 1.0e-5}, "
            "{type: delay, samples: 2, at: 0.1}, {type: payload, link: ee, mass: 0.3, at: 0.2}]",
        ],
    ),
]


@pytest.mark.parametrize(("name", "sets"), HYBRID, ids=[f"{n}:{s[-1][:24]}" for n, s in HYBRID])
def test_model_based_baselines_in_the_hybrid_body_record_the_python_loops_run(name, sets):
    fast, ref = both_bodies(load_scenario(COMPARE / name, sets), batch_size=113)
    assert_same_run(fast, ref, body="hybrid")


KERNELS = [
    "rigid_pbac_soft_joint.yaml",
    "open_loop_identification.yaml",
    "feedback_linearization_circle.yaml",
    "iiwa14_exact/feedback_linearization.yaml",
    "iiwa14_wrong_model/feedback_linearization.yaml",
]


@pytest.mark.parametrize("name", KERNELS)
def test_the_kernel_matches_the_numpy_reference(name):
    scn = load_scenario(COMPARE / name)
    fast, slow = build(scn).controller, build(scn).controller
    for c in (fast, slow):
        c.reset(scn.spec.controller, np.random.default_rng(0))
    rng = np.random.default_rng(11)
    n = fast.n
    th0 = build(scn).theta0
    for k in range(40):
        th = th0 + rng.uniform(-0.05, 0.05, n)
        m = Measurement(th, rng.uniform(-0.5, 0.5, n), th + 0.01, rng.uniform(-0.5, 0.5, n))
        xd = rng.uniform(-1, 1, (5, n))
        xd[0] += fast.context.task.at(th)[0]
        t = 0.0 if k == 0 else float(rng.uniform(0.0, 5.0)) if k % 5 else float(k // 5)
        a = fast.update(t, m, Reference(xd))
        b = slow.update_reference(t, m, Reference(xd))
        np.testing.assert_allclose(a.u, b.u, rtol=1e-10, atol=1e-9)
        for key in b.diagnostics:
            np.testing.assert_allclose(
                a.diagnostics[key], b.diagnostics[key], rtol=1e-10, atol=1e-9, err_msg=key
            )


def test_a_run_stopped_by_an_overflowing_square_names_the_signal_that_overflowed():
    """rigid_pbac on soft joints blows up until theta.theta overflows (every recorded value
    still finite): both bodies stop there and name theta, whose square is not finite."""
    fast, ref = both_bodies(load_scenario(COMPARE / "rigid_pbac_soft_joint.yaml"))
    assert_same_run(fast, ref)
    (ev,) = [e for e in ref.loop.events if e.kind == "diverged"]
    group, _, joint = ev.name.partition(".")
    last = ref.signal(group)[-1]
    assert np.isfinite(last).all()
    with np.errstate(over="ignore"):
        assert not np.isfinite(float(last @ last))
    assert f"non-finite {ev.name}**2" in ref.loop.message


def _random_samples(controller, theta0, k, seed):
    """k random measurements near theta0 with references x_d near the task there."""
    rng = np.random.default_rng(seed)
    n = controller.n
    out = []
    for _ in range(k):
        th = theta0 + rng.uniform(-0.05, 0.05, n)
        m = Measurement(th, rng.uniform(-0.5, 0.5, n), th + 0.01, rng.uniform(-0.5, 0.5, n))
        xd = rng.uniform(-1, 1, (5, n))
        xd[0] += controller.context.task.at(th)[0]
        out.append((m, Reference(xd)))
    return out


FL = ["feedback_linearization_circle.yaml", "iiwa14_exact/feedback_linearization.yaml"]


@pytest.mark.parametrize("name", FL)
def test_feedback_linearization_without_native_dart_runs_the_stages_with_the_same_commands(
    name, monkeypatch
):
    """Without DART's native calls the update runs the kernel's stages with dartpy's M and h in
    between (the hybrid body then): the commands of the whole kernel, bit for bit."""
    from rlfj.robot import native

    scn = load_scenario(COMPARE / name)
    b = build(scn)
    fast = b.controller
    monkeypatch.setenv(native.ENV, "0")
    staged = build(scn).controller
    assert fast.compiled_law() is not None
    assert staged.model.dynamics._native is None and staged.compiled_law() is None
    for c in (fast, staged):
        c.reset(scn.spec.controller, np.random.default_rng(0))
    for m, ref in _random_samples(fast, b.theta0, 30, 5):
        a = fast.update(0.0, m, ref)
        s = staged.update(0.0, m, ref)
        assert np.array_equal(a.u, s.u) and np.array_equal(a.diagnostics["T"], s.diagnostics["T"])


def test_feedback_linearization_at_a_singular_jacobian_commands_nan_as_the_reference_does():
    """The planar arm stretched out (q2 = 0) has an exactly singular J_a: the kernel, like the
    numpy update's LinAlgError, commands NaN and leaves T as the last sample set it."""
    scn = load_scenario(COMPARE / "feedback_linearization_circle.yaml")
    b = build(scn)
    fast, slow = b.controller, build(scn).controller
    for c in (fast, slow):
        c.reset(scn.spec.controller, np.random.default_rng(0))
    ((m, ref),) = _random_samples(fast, b.theta0, 1, 3)
    for c in (fast, slow):
        c.update(0.0, m, ref) if c is fast else c.update_reference(0.0, m, ref)
    T_before = fast.T.copy()
    np.testing.assert_allclose(slow.T, T_before, rtol=1e-12)
    th = np.zeros(2)
    m = Measurement(th, np.array([0.1, -0.2]), th + 0.01, np.zeros(2))
    a = fast.update(0.001, m, ref)
    r = slow.update_reference(0.001, m, ref)
    assert np.isnan(a.u).all() and np.isnan(r.u).all()
    assert np.array_equal(fast.T, T_before) and np.array_equal(slow.T, T_before)


def test_feedback_linearization_with_a_nominal_urdf_of_other_kinematics_stays_hybrid(tmp_path):
    """A nominal model on another URDF (a longer second link) has other task kinematics than
    the controller's task space, whose kernel arguments the loop passes: no compiled law, and
    the hybrid body (the update with the nominal model's own kinematics) records the Python
    loop's run."""
    urdf = (COMPARE.parent.parent / "robots" / "planar2.urdf").read_text()
    longer = urdf.replace(
        '<parent link="link2"/>\n    <child link="ee"/>\n    <origin xyz="1.0 0 0"',
        '<parent link="link2"/>\n    <child link="ee"/>\n    <origin xyz="1.05 0 0"',
    )
    assert longer != urdf
    path = tmp_path / "planar2_longer.urdf"
    path.write_text(longer)
    scn = load_scenario(
        COMPARE / "feedback_linearization_circle.yaml",
        ["simulation.duration=0.2", f"controller.model={{urdf: {path}}}"],
    )
    c = build(scn).controller
    assert c.model.task.compiled and c.model.dynamics._native is not None
    assert c.compiled_law() is None
    fast, ref = both_bodies(scn, batch_size=113)
    assert fast.timing["loop_body"] == "hybrid"
    assert_same_run(fast, ref, body="hybrid")
    # the controller used the nominal model's kinematics: other commands than with the plant's
    plants = run_scenario(
        load_scenario(COMPARE / "feedback_linearization_circle.yaml", ["simulation.duration=0.2"]),
        write_outputs=False,
    )
    assert not np.array_equal(fast.signal("u"), plants.signal("u"))
