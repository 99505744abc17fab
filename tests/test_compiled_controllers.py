"""The built-in controllers in the compiled loop body against the Python loop, bit for bit:
those with a compiled law (rigid_pbac, open_loop, and the model-based baselines
singular_perturbation, pd_gravity and feedback_linearization, which call DART's M and h of their
nominal model natively; colbaugh_gallegos in test_loop_kernel), with their kernels against their
numpy references, and a model-based baseline whose nominal model has other kinematics in the
hybrid body (the compiled body with its update called from Python at each control sample)."""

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
    assert_same_run(fast, ref)


#: model-based baselines with a compiled law (rlfj.controllers.baseline_kernels, fl_kernel): in the
#: compiled body, with the nominal model's M and h called natively from the kernel
MODEL_BASED = [
    ("singular_perturbation_stiff.yaml", ["simulation.duration=0.5"]),
    ("iiwa14_exact/singular_perturbation.yaml", ["simulation.duration=0.3"]),
    ("iiwa14_wrong_model/singular_perturbation.yaml", ["simulation.duration=0.2"]),
    ("planar2_wrong_model/singular_perturbation.yaml", ["simulation.duration=0.5"]),
    (
        "singular_perturbation_stiff.yaml",
        [
            "simulation.duration=0.4",
            "faults=[{type: sensor_noise, signal: theta_dot, std: 1.0e-4}, "
            "{type: sensor_bias, signal: theta, value: 1.0e-4, at: 0.1}, "
            "{type: delay, samples: 1, at: 0.15}, {type: payload, link: ee, mass: 0.3, at: 0.2}, "
            "{type: actuator_saturation, max_abs: 40.0}]",
        ],
    ),
    ("pd_gravity_circle.yaml", ["simulation.duration=0.5"]),
    ("iiwa14_exact/pd_gravity.yaml", ["simulation.duration=0.3"]),
    ("iiwa14_wrong_model/pd_gravity.yaml", ["simulation.duration=0.2"]),
    ("planar2_wrong_model/pd_gravity.yaml", ["simulation.duration=0.5"]),
    ("feedback_linearization_circle.yaml", ["simulation.duration=0.5"]),
    ("iiwa14_exact/feedback_linearization.yaml", ["simulation.duration=0.3"]),
    ("iiwa14_wrong_model/feedback_linearization.yaml", ["simulation.duration=0.2"]),
    ("planar2_wrong_model/feedback_linearization.yaml", ["simulation.duration=0.5"]),
    (
        "feedback_linearization_circle.yaml",
        [
            "simulation.duration=0.4",
            "faults=[{type: sensor_noise, signal: theta, std: 1.0e-5}, "
            "{type: delay, samples: 1, at: 0.1}, {type: payload, link: ee, mass: 0.3, at: 0.2}, "
            "{type: actuator_saturation, max_abs: 200.0}]",
        ],
    ),
    (
        "pd_gravity_circle.yaml",
        [
            "simulation.duration=0.4",
            "faults=[{type: sensor_noise, signal: phi, std: 1.0e-5}, "
            "{type: delay, samples: 2, at: 0.1}, {type: payload, link: ee, mass: 0.3, at: 0.2}]",
        ],
    ),
    (
        "iiwa14_exact/pd_gravity.yaml",
        [
            "simulation.duration=0.2",
            "faults=[{type: sensor_bias, signal: phi, value: 1.0e-4, at: 0.05}, "
            "{type: torque_disturbance, side: link, shape: white_noise, std: 0.5}]",
        ],
    ),
]


@pytest.mark.parametrize(
    ("name", "sets"), MODEL_BASED, ids=[f"{n}:{s[-1][:24]}" for n, s in MODEL_BASED]
)
def test_model_based_baselines_with_a_compiled_law_record_the_python_loops_run(name, sets):
    fast, ref = both_bodies(load_scenario(COMPARE / name, sets), batch_size=113)
    assert fast.timing["loop_body"] == "compiled"
    assert_same_run(fast, ref)


@pytest.mark.parametrize(
    "name",
    [
        "rigid_pbac_soft_joint.yaml",
        "open_loop_identification.yaml",
        "singular_perturbation_stiff.yaml",
        "iiwa14_exact/singular_perturbation.yaml",
        "iiwa14_wrong_model/singular_perturbation.yaml",
        "feedback_linearization_circle.yaml",
        "iiwa14_exact/feedback_linearization.yaml",
        "iiwa14_wrong_model/feedback_linearization.yaml",
    ],
)
def test_the_kernel_matches_the_numpy_reference(name):
    scn = load_scenario(COMPARE / name)
    fast, slow = build(scn).controller, build(scn).controller
    for c in (fast, slow):
        c.reset(scn.spec.controller, np.random.default_rng(0))
    assert fast.compiled_law() is not None  # update() runs the kernel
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


def _other_urdf(tmp_path: Path) -> Path:
    """planar2.urdf with a shorter distal link: other kinematics than the plant's."""
    text = (COMPARE.parent.parent / "robots" / "planar2.urdf").read_text()
    i = text.rindex('<origin xyz="1.0 0 0"')  # the fixed joint to the end effector
    path = tmp_path / "planar2_short.urdf"
    path.write_text(text[:i] + '<origin xyz="0.9 0 0"' + text[i + len('<origin xyz="1.0 0 0"') :])
    return path


@pytest.mark.parametrize(
    "name",
    [
        "pd_gravity_circle.yaml",
        "iiwa14_exact/pd_gravity.yaml",
        "iiwa14_wrong_model/pd_gravity.yaml",
    ],
)
def test_the_pd_gravity_kernel_matches_the_numpy_reference_along_the_path(name):
    """The kernel (with the joint reference's Newton iterations, warm-started from sample to
    sample) against the numpy update with JointReference: runs of consecutive samples of x_d
    from random times, at random measurements. tau_d's second difference divides rounding
    by dt^2, hence the tolerance."""
    scn = load_scenario(COMPARE / name)
    b = build(scn)
    fast, slow = b.controller, build(scn).controller
    rng = np.random.default_rng(3)
    n = fast.n
    for _ in range(4):
        for c in (fast, slow):
            c.reset(scn.spec.controller, np.random.default_rng(0))
        assert fast.compiled_law() is not None
        t0 = float(rng.uniform(0.0, 4.0))
        th0 = b.theta0 + rng.uniform(-0.02, 0.02, n)
        for k in range(25):
            t = t0 + k * fast.dt
            xd = b.desired.evaluate(t).copy()
            th = th0 + rng.uniform(-0.05, 0.05, n)
            m = Measurement(th, rng.uniform(-0.5, 0.5, n), th + 0.01, rng.uniform(-0.5, 0.5, n))
            a = fast.update(t, m, Reference(xd))
            r = slow.update_reference(t, m, Reference(xd))
            assert np.isfinite(r.u).all()
            np.testing.assert_allclose(a.u, r.u, rtol=1e-9, atol=1e-8)
            for key in r.diagnostics:
                np.testing.assert_allclose(
                    a.diagnostics[key], r.diagnostics[key], rtol=1e-9, atol=1e-8, err_msg=key
                )


def test_an_unreachable_reference_makes_the_nan_command_in_the_kernel_as_in_numpy():
    """x_d out of the nominal arm's reach: JointReference raises ModelError, which the numpy
    update turns into a NaN command; the kernel commands NaN too, and both recover when x_d
    comes back (the reference's Newton iterations start from where they got)."""
    scn = load_scenario(COMPARE / "pd_gravity_circle.yaml")
    b = build(scn)
    fast, slow = b.controller, build(scn).controller
    for c in (fast, slow):
        c.reset(scn.spec.controller, np.random.default_rng(0))
    th = b.theta0
    m = Measurement(th, np.zeros(2), th, np.zeros(2))
    for k, far in enumerate([False, True, True, False, False]):
        xd = b.desired.evaluate(k * fast.dt).copy()
        if far:
            xd[0] = [3.0, 1.0]  # the arm reaches 2 m
        a = fast.update(k * fast.dt, m, Reference(xd)).u.copy()
        r = slow.update_reference(k * fast.dt, m, Reference(xd)).u.copy()
        assert np.isnan(a).all() == np.isnan(r).all() == far
        np.testing.assert_allclose(a, r, rtol=1e-9, atol=1e-8)


@pytest.mark.parametrize("name", ["singular_perturbation_stiff.yaml", "pd_gravity_circle.yaml"])
def test_a_nominal_model_with_other_kinematics_stays_in_the_hybrid_body(name, tmp_path):
    """The loop hands a law the controller's own kinematics (context.task): a nominal model of
    another URDF has other kinematics, so its update runs from Python (the hybrid body)."""
    sets = ["simulation.duration=0.3", f"controller.model.urdf={_other_urdf(tmp_path)}"]
    scn = load_scenario(COMPARE / name, sets)
    ctrl = build(scn).controller
    ctrl.reset(scn.spec.controller, np.random.default_rng(0))
    assert ctrl.model.task.compiled and ctrl.compiled_law() is None
    fast, ref = both_bodies(scn, batch_size=113)
    assert_same_run(fast, ref, body="hybrid")
    # the same scenario with the plant's URDF named explicitly: the same kinematics, compiled
    same = load_scenario(
        COMPARE / name, [sets[0], "controller.model.urdf=../../robots/planar2.urdf"]
    )
    assert run_scenario(same, write_outputs=False).timing["loop_body"] == "compiled"


@pytest.mark.parametrize("name", ["singular_perturbation_stiff.yaml", "pd_gravity_circle.yaml"])
def test_the_kernel_makes_the_nan_command_of_a_singular_jacobian_as_the_reference(name):
    """At a stretched arm (theta_2 = 0) J_a is singular: both updates command NaN, or both
    the same finite torques where rounding leaves a pivot."""
    scn = load_scenario(COMPARE / name)
    fast, slow = build(scn).controller, build(scn).controller
    for c in (fast, slow):
        c.reset(scn.spec.controller, np.random.default_rng(0))
    for th in ([0.3, 0.0], [0.0, 0.0], [1.0, np.pi]):
        th = np.array(th)
        m = Measurement(th, np.zeros(2), th, np.zeros(2))
        xd = np.zeros((5, 2))
        xd[0] = fast.context.task.at(th)[0]
        a = fast.update(0.0, m, Reference(xd)).u.copy()
        b = slow.update_reference(0.0, m, Reference(xd)).u.copy()
        assert np.isnan(a).any() == np.isnan(b).any()
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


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
    from rlfj.model import native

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
