"""The theory check of the Colbaugh-Gallegos gains, and the sampled torque loop it predicts,
verified by simulation: at 1 kHz the demo gains go unstable (and the check warns), at 5 kHz
they track (and it does not)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from rlfj.controllers.theory import (
    fastest_pole,
    min_stable_rate,
    theory_check,
    torque_loop_radius,
)
from rlfj.runner import run_scenario
from rlfj.scenario.load import load_scenario, load_scenario_text

from .conftest import ROBOTS, SCENARIOS

PLANT = {"stiffness": [100.0, 100.0], "rotor_inertia": [0.05, 0.05], "joint_names": ["j1", "j2"]}


def _spec(**gains):
    spec = load_scenario(SCENARIOS / "planar2_circle.yaml").spec
    g = spec.controller.gains.model_copy(update=gains)
    return spec.model_copy(update={"controller": spec.controller.model_copy(update={"gains": g})})


def _levels(findings, check):
    return [f.level for f in findings if f.check == check]


def test_the_demo_gains_meet_the_sufficient_conditions():
    findings = theory_check(_spec(), PLANT)
    assert _levels(findings, "gamma") == ["ok"]
    # b >= (f_m - f_0)^2 needs f_m: unverified before the run (test_controllers_robust_bound)
    assert _levels(findings, "robust_gain") == ["unverified"]
    assert _levels(findings, "epsilon_beta") == ["info"]
    assert _levels(findings, "torque_loop") == ["ok", "ok"]


def test_gamma_below_k2_over_k1_and_b_below_one_warn():
    findings = theory_check(_spec(gamma=10.0, b=0.5), PLANT)
    (gamma,) = [f for f in findings if f.check == "gamma"]
    assert gamma.level == "warning" and gamma.limit == pytest.approx(20.0)
    assert _levels(findings, "robust_gain") == ["warning"]


def test_the_torque_loop_radius_against_the_closed_form_sampled_loop():
    # independent check: with no spring (K -> 0) and lambda -> 0 the loop is phi_dot+ =
    # (1 - a T) phi_dot with a = k K_hat / B, whose pole leaves the unit circle at a T = 2
    K_hat, k, B = 100.0, 2.0, 0.05
    a = k * K_hat / B
    for rate in (1000.0, 3000.0, 10000.0):
        rho = torque_loop_radius(1e-9, B, K_hat, k, 1e-9, rate)
        assert rho == pytest.approx(max(abs(1 - a / rate), 1.0), rel=1e-6)
    assert fastest_pole(100.0, B, K_hat, k, 50.0) == pytest.approx(3949, rel=1e-3)
    assert 1900.0 < min_stable_rate(100.0, B, K_hat, k, 50.0) < 2100.0


def test_closed_form_zoh_equals_the_matrix_exponential():
    """The closed-form ZOH discretization against scipy's expm of the augmented matrix."""
    import numpy as np
    from scipy.linalg import expm

    kinds = set()
    sweep = [
        (K, B, K_hat, k, 50.0, r)
        for K, B, K_hat, k in ((100.0, 0.05, 100.0, 1.0), (5000.0, 0.6, 5000.0, 0.01))
        for r in np.geomspace(30.0, 1e5, 12)
    ]
    for K, B, K_hat, k, lam, rate in [
        (100.0, 0.05, 100.0, 1.0, 50.0, 1000.0),
        (5000.0, 0.6, 5000.0, 0.1, 50.0, 5000.0),
        (30.0, 0.01, 1.0, 3.0, 10.0, 20000.0),
        *sweep,  # from real eigenvalues outside the unit circle to a stable complex pair
    ]:
        Tc = 1.0 / rate
        aug = np.zeros((3, 3))
        aug[:2, :2] = [[0.0, 1.0], [-K / B, 0.0]]
        aug[1, 2] = 1.0 / B
        E = expm(aug * Tc)
        F = k * K_hat * np.array([[lam, 1.0]])
        eig = np.linalg.eigvals(E[:2, :2] - E[:2, 2:] @ F)
        kinds.add("complex" if abs(eig[0].imag) > 0 else "real")
        rho = float(np.max(np.abs(eig)))
        assert torque_loop_radius(K, B, K_hat, k, lam, rate) == pytest.approx(rho, rel=1e-9)
    assert kinds == {"complex", "real"}  # both branches of the closed-form eigenvalues


def _run_at(rate_hz: float):
    data = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
    data["robot"]["urdf"] = str(ROBOTS / "planar2.urdf")
    data["controller"]["rate"] = rate_hz
    data["simulation"]["duration"] = 1.0
    data["criteria"] = [
        {"name": "torque", "type": "signal_bound", "signal": "u", "max_abs": 1000.0}
    ]
    return run_scenario(
        load_scenario_text(yaml.safe_dump(data), SCENARIOS / "rate.yaml"), write_outputs=False
    )


def test_at_1khz_the_loop_is_unstable_and_the_check_says_so():
    result = _run_at(1000.0)
    warnings = [f for f in result.summary["theory"] if f["check"] == "closed_loop"]
    assert [f["level"] for f in warnings] == ["warning"]
    assert "unstable at 1000 Hz" in warnings[0]["message"]
    assert result.summary["stability"]["level"] == "unstable"
    # the simulation agrees: the torque-loop error s grows without bound, u blows the bound
    assert result.status != "passed"
    s = np.abs(result.signal("s")).max(axis=1)
    t = result.t
    assert s[t > 0.8].max() > 5 * s[t < 0.2].max()
    assert result.metrics["max_abs_u"] > 5000.0


def test_at_5khz_the_loop_is_stable_and_tracks():
    result = _run_at(5000.0)
    # (robust_gain is checked on the log after the run: the demo's b = 1 is below (f_m - f_0)^2)
    assert all(
        f["level"] != "warning" for f in result.summary["theory"] if f["check"] != "robust_gain"
    )
    assert result.status == "passed"
    s = np.abs(result.signal("s")).max(axis=1)
    t = result.t
    assert s[t > 0.8].max() < s[t < 0.2].max()
    assert result.metrics["max_error"] < 0.01


def test_other_controllers_have_no_theory_findings():
    spec = load_scenario(SCENARIOS / "compare" / "pd_gravity_circle.yaml").spec
    assert theory_check(spec, PLANT) == []
