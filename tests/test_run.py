"""End-to-end runs: the demo scenario, the paper's beta claim, criteria, divergence."""

from __future__ import annotations

import numpy as np
import pytest

from rlfj.runner import run_scenario
from rlfj.verdicts.criteria import evaluate_criteria, run_metrics

from .conftest import SCENARIOS, write_scenario


@pytest.fixture(scope="module")
def demo_runs(tmp_path_factory):
    """The shipped scenario, and the same scenario with beta = 200."""
    import yaml

    tmp = tmp_path_factory.mktemp("beta")
    data = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
    hi = run_scenario(SCENARIOS / "planar2_circle.yaml", write_outputs=False)
    data["controller"]["gains"]["beta"] = [200.0, 200.0, 200.0]
    lo = run_scenario(write_scenario(tmp, data), write_outputs=False)
    return hi, lo


def test_demo_scenario_passes(demo_runs):
    hi, _ = demo_runs
    assert hi.status == "passed", hi.summary
    ball = hi.summary["criteria"][0]
    assert ball["name"] == "tracking" and ball["passed"] and ball["value"] <= 0.002
    # the run really tracked a circle of radius 0.3: x_d moved, x followed
    xd = hi.signal("x_d")
    assert np.ptp(xd[:, 0]) > 0.5
    assert hi.timing["physics_steps"] == 115000  # 11.5 s at dt = 1e-4


def test_error_ball_shrinks_as_beta_grows(demo_runs):
    hi, lo = demo_runs
    v_hi = hi.summary["criteria"][0]["value"]
    v_lo = lo.summary["criteria"][0]["value"]
    assert lo.status == "failed"
    assert v_lo > 3.0 * v_hi, (v_lo, v_hi)


def test_summary_metrics_agree_with_the_recorded_error(demo_runs):
    hi, _ = demo_runs
    e = hi.signal("e")
    t = hi.t
    norm = np.sqrt((e**2).sum(axis=1))
    assert hi.metrics["max_error"] == pytest.approx(norm.max())
    assert hi.metrics["rms_error"] == pytest.approx(np.sqrt(np.mean(norm**2)))
    assert hi.metrics["final_error"] == pytest.approx(norm[-1])
    ball = hi.criteria[0]
    assert ball.value == pytest.approx(norm[t >= 5.0 - 1e-9].max())


def test_criteria_windows_and_worst_time():
    t = np.linspace(0, 1, 11)
    e = np.zeros((11, 1))
    e[3, 0] = 0.5
    e[8, 0] = 0.2
    u = np.zeros((11, 2))
    u[5, 1] = -7.0
    data = {"e_norm": e, "u": u}
    res = evaluate_criteria(
        [
            {"name": "all", "type": "error_ball", "radius": 0.3},
            {"name": "late", "type": "error_ball", "radius": 0.3, "after": 0.5},
            {"name": "early", "type": "error_ball", "radius": 0.3, "before": 0.3},
            {"name": "u", "type": "signal_bound", "signal": "u", "max_abs": 5.0},
            {"name": "empty", "type": "error_ball", "radius": 0.3, "after": 2.0},
        ],
        t,
        data,
    )
    by = {r.name: r for r in res}
    assert not by["all"].passed and by["all"].worst_time == pytest.approx(0.3)
    assert by["late"].passed and by["late"].value == pytest.approx(0.2)
    assert by["late"].margin == pytest.approx(0.1)
    assert by["early"].passed and by["early"].value == 0.0  # t in [0, 0.3): sample 3 excluded
    assert not by["u"].passed and by["u"].value == 7.0 and by["u"].worst_time == pytest.approx(0.5)
    assert not by["empty"].passed and by["empty"].value is None
    m = run_metrics(t, data)
    assert m["max_abs_u"] == 7.0 and m["max_error"] == 0.5 and m["final_error"] == 0.0


def test_divergence_stops_the_run_and_names_time_and_signal(tmp_path, planar_yaml):
    planar_yaml["robot"]["joints"]["default"]["stiffness"] = 1.0e12
    planar_yaml["simulation"]["duration"] = 1.0
    result = run_scenario(write_scenario(tmp_path, planar_yaml), write_outputs=False)
    assert result.status == "diverged"
    assert not result.passed
    assert "non-finite" in result.message and " at t = " in result.message
    # the record stops at the first non-finite value: everything kept is finite
    for g in result.layout.groups:
        assert np.isfinite(result.signal(g.name)).all(), g.name
    assert result.timing["sim_time_s"] < 1.0


def test_gain_vector_of_the_wrong_length_is_a_scenario_error_at_its_key(tmp_path, planar_yaml):
    from rlfj.errors import ScenarioError

    planar_yaml["controller"]["gains"]["b"] = [1.0, 1.0, 1.0]
    p = write_scenario(tmp_path, planar_yaml)
    with pytest.raises(ScenarioError) as info:
        run_scenario(p, write_outputs=False)
    (item,) = info.value.items
    assert item.path == "controller.gains.b" and item.line is not None
    assert "expected a scalar or 2 values, got 3" in item.message


def test_a_paced_run_keeps_to_its_realtime_factor_and_records_the_same(tmp_path):
    """``realtime=2``: the loop sleeps at each batch until the wall clock reaches t / 2, so
    0.4 s of simulated time take at least 0.2 s of wall time on any machine (a lower bound:
    sleeping, not speed); the record is the unpaced run's, value for value."""
    scn = str(SCENARIOS / "planar2_circle.yaml")
    sets = ["simulation.duration=0.4"]
    free = run_scenario(scn, write_outputs=False, overrides=sets)
    paced = run_scenario(scn, write_outputs=False, overrides=sets, realtime=2.0)
    assert paced.timing["wall_time_s"] >= 0.4 / 2.0 - 0.02  # the last batch ends at t = 0.4
    for name in ("theta", "u", "e_norm"):
        np.testing.assert_array_equal(paced.signal(name), free.signal(name), err_msg=name)
    assert paced.metrics == free.metrics
