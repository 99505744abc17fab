"""The baseline controllers: each on its own documented scenario in scenarios/compare/, the
nominal model they read from ``controller.model``, and the pieces checked independently."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from rlfj.runner import build, run_scenario
from rlfj.scenario.load import load_scenario, load_scenario_text

from .conftest import ROBOTS, SCENARIOS

COMPARE = SCENARIOS / "compare"


@pytest.mark.parametrize(
    "file, ball",
    [
        ("pd_gravity_circle.yaml", 1e-4),
        ("singular_perturbation_stiff.yaml", 2e-4),
        ("feedback_linearization_circle.yaml", 1e-4),
    ],
)
def test_each_model_based_baseline_tracks_its_own_scenario(file, ball):
    result = run_scenario(COMPARE / file, write_outputs=False)
    assert result.status == "passed", result.message
    tracking = next(c for c in result.criteria if c.type == "error_ball")
    assert tracking.value is not None and tracking.value < ball


def test_rigid_pbac_on_a_soft_joint_fails_the_way_its_scenario_expects():
    scn = load_scenario(COMPARE / "rigid_pbac_soft_joint.yaml")
    assert scn.spec.expect == "fail"
    result = run_scenario(scn, write_outputs=False)
    # the undamped rotor-spring mode grows until the run stops, long before the error ball
    assert result.status in ("failed", "diverged")
    assert result.t[-1] < 1.0
    assert result.metrics["max_abs_u"] > 1e4


def test_open_loop_commands_exactly_the_table_plus_the_signal_shapes():
    scn = load_scenario(COMPARE / "open_loop_identification.yaml")
    result = run_scenario(scn, write_outputs=False)
    assert result.status == "passed"
    t, u = result.t, result.signal("u")
    table = np.loadtxt(COMPARE / "open_loop_torques.csv", delimiter=",", skiprows=1)
    f0, f1, sweep = 0.2, 3.0, 4.0
    chirp = 0.2 * np.sin(2 * math.pi * (f0 * t + 0.5 * (f1 - f0) * t * t / sweep))
    square = 0.05 * np.where(np.sin(2 * math.pi * 0.5 * t) >= 0, 1.0, -1.0)
    np.testing.assert_allclose(u[:, 0], np.interp(t, table[:, 0], table[:, 1]) + chirp, atol=1e-12)
    np.testing.assert_allclose(u[:, 1], np.interp(t, table[:, 0], table[:, 2]) + square, atol=1e-12)


def _planar(controller: dict, **sim) -> dict:
    data = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
    data["robot"]["urdf"] = str(ROBOTS / "planar2.urdf")
    data["controller"] = controller
    data["simulation"] = {"duration": 0.01, "dt": 1e-4, **sim}
    data["criteria"] = []
    return data


def test_the_nominal_model_is_its_own_and_takes_a_wrong_stiffness_and_payload():
    wrong = {
        "joints": {"default": {"stiffness": 70.0}, "j2": {"rotor_inertia": 0.04}},
        "mass_scale": {"link2": 1.3},
    }
    cfg = {"type": "pd_gravity", "rate": 1000.0, "gains": {"kp": 1.0, "kd": 1.0}, "model": wrong}
    b = build(load_scenario_text(yaml.safe_dump(_planar(cfg)), SCENARIOS / "x.yaml"))
    m = b.controller.context.model
    assert m is not None
    np.testing.assert_array_equal(m.stiffness, [70.0, 70.0])
    np.testing.assert_array_equal(m.rotor_inertia, [0.05, 0.04])
    assert list(b.plant.K) == [100.0, 100.0]  # the plant is untouched
    assert m.dynamics._skel is not b.plant.skeleton
    # M(q) of the two-link arm in closed form, link 2 (m2, I2) scaled by 1.3
    q = np.array([0.3, 1.1])
    m.dynamics.set_state(q, np.zeros(2))
    M = m.dynamics.mass_matrix()
    m1, I1, m2, I2, l1, c = 1.0, 0.0833, 1.3, 1.3 * 0.0833, 1.0, 0.5
    c2 = math.cos(q[1])
    M11 = I1 + m1 * c * c + I2 + m2 * (l1 * l1 + c * c + 2 * l1 * c * c2)
    M12 = I2 + m2 * (c * c + l1 * c * c2)
    M22 = I2 + m2 * c * c
    np.testing.assert_allclose(M, [[M11, M12], [M12, M22]], atol=1e-12)
    g = m.dynamics.gravity_forces()
    g1 = 9.81 * ((m1 * c + m2 * l1) * math.cos(q[0]) + m2 * c * math.cos(q.sum()))
    np.testing.assert_allclose(g, [g1, 9.81 * m2 * c * math.cos(q.sum())], atol=1e-12)


def test_controllers_without_a_model_get_none():
    cfg = {
        "type": "rigid_pbac",
        "rate": 1000.0,
        "gains": {"k1": 0.1, "k2": 2.0, "gamma": 20.0, "sigma": 0.1, "beta": 2000.0},
    }
    b = build(load_scenario_text(yaml.safe_dump(_planar(cfg)), SCENARIOS / "x.yaml"))
    assert b.controller.context.model is None


def test_feedback_linearization_pole_polynomial_and_exact_model_tracking():
    """The gains are the coefficients of prod (s + p_i); with the exact model the error stays at
    the level of the time-shift approximation."""
    from rlfj.controllers.feedback_linearization import poly_coefficients

    np.testing.assert_allclose(
        poly_coefficients(np.array([1.0, 2.0, 3.0, 4.0])), [24.0, 50.0, 35.0, 10.0]
    )
    np.testing.assert_allclose(
        poly_coefficients(np.full(4, 20.0)), [20.0**4, 4 * 20.0**3, 6 * 20.0**2, 80.0]
    )
    # the closed loop with the exact model makes e obey (s + p)^4 e = 0: from rest at x_d(0)
    # the error stays at the level of the time-shift approximation
    cfg = {"type": "feedback_linearization", "rate": 1000.0, "gains": {"poles": 20.0}}
    data = _planar(cfg, duration=1.0)
    result = run_scenario(
        load_scenario_text(yaml.safe_dump(data), SCENARIOS / "x.yaml"), write_outputs=False
    )
    assert result.metrics["max_error"] < 5e-5


def test_singular_perturbation_error_grows_as_the_joint_softens():
    errors = []
    for k in (2000.0, 100.0):
        cfg = {
            "type": "singular_perturbation",
            "rate": 1000.0,
            "gains": {"kp": 100.0, "kd": 20.0, "kv": 2.0},
        }
        data = _planar(cfg, duration=2.0)
        data["robot"]["joints"]["default"]["stiffness"] = k
        r = run_scenario(
            load_scenario_text(yaml.safe_dump(data), SCENARIOS / "x.yaml"), write_outputs=False
        )
        errors.append(r.metrics["max_error"])
    assert errors[0] * 5 < errors[1]


def test_the_example_plugin_runs_from_its_scenario():
    from .conftest import ROOT

    result = run_scenario(
        ROOT / "examples" / "rlfj-example-controller" / "scenario.yaml", write_outputs=False
    )
    assert result.status == "passed", result.message
    assert result.scenario.spec.controller.type == "task_pd"
    assert np.all(np.isfinite(result.signal("F_task")))


def test_a_reference_out_of_the_models_reach_ends_the_run_as_diverged_not_a_crash():
    cfg = {"type": "pd_gravity", "rate": 1000.0, "gains": {"kp": 200.0, "kd": 10.0}}
    data = _planar(cfg, duration=2.0)
    data["trajectory"].update(radius=0.9, start_angle=math.pi, ramp=0.0, angular_velocity=2.0)
    result = run_scenario(
        load_scenario_text(yaml.safe_dump(data), SCENARIOS / "x.yaml"), write_outputs=False
    )
    assert result.status == "diverged"
    assert "non-finite u" in result.message
