"""Error-ball windows against the trajectory's lap (rlfj.verdicts.criteria.lap_coverage_warnings):
a window
that covers less than one lap of a periodic path is warned about, by `rlfj validate` and in the
run's warnings; every shipped scenario's windows cover a full lap."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from rlfj.cli import cli
from rlfj.runner import run_scenario
from rlfj.scenario.load import load_scenario, load_scenario_text
from rlfj.scenario.validate import validate_paths
from rlfj.verdicts.criteria import lap_coverage_warnings

from .conftest import SCENARIOS, write_scenario


def _spec(duration, criteria, **traj):
    data = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
    data["simulation"]["duration"] = duration
    data["criteria"] = criteria
    data["trajectory"].update(traj)
    return load_scenario_text(yaml.safe_dump(data), SCENARIOS / "w.yaml").spec


def _ball(after=0.0, before=None):
    c = {"name": "tracking", "type": "error_ball", "after": after, "radius": 0.002}
    if before is not None:
        c["before"] = before
    return c


def _phase(t, w=1.0, T=2.0):
    """The circle's phase by hand: the ramp's rate w (10u^3 - 15u^4 + 6u^5) integrated, then w."""
    if t >= T:
        return w * T / 2 + w * (t - T)
    u = t / T
    return w * T * (2.5 * u**4 - 3 * u**5 + u**6)


def test_the_demo_window_of_the_issue_covers_16_percent_of_a_lap():
    (w,) = lap_coverage_warnings(_spec(6.0, [_ball(5.0)]))
    assert w[0] == "criteria.0"
    assert "[5, 6) s covers 16% of one lap" in w[1] and "period 6.283 s" in w[1]
    # past the ramp a lap takes 2 pi / w: the window that would do ends at 5 + 2 pi
    assert f"[5, {5 + 2 * math.pi:.4g}) covers a lap" in w[1]


@pytest.mark.parametrize(
    "after, end",
    [(0.0, 2 * math.pi + 1.0), (1.0, None), (5.0, 5 + 2 * math.pi)],
)
def test_the_lap_boundary_against_the_phase_by_hand(after, end):
    """Just short of the end at which the hand-computed phase has advanced by 2 pi: a warning;
    just past it: none. A window starting in the ramp needs longer than one period."""
    if end is None:  # solve _phase(end) - _phase(after) = 2 pi by bisection on the hand formula
        lo, hi = after, 20.0
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _phase(mid) - _phase(after) < 2 * math.pi else (lo, mid)
        end = hi
    assert end - after >= 2 * math.pi - 1e-9
    assert len(lap_coverage_warnings(_spec(end - 1e-3, [_ball(after)]))) == 1
    assert lap_coverage_warnings(_spec(end + 1e-3, [_ball(after)])) == []
    # `before` ends a window as the run's end does
    assert len(lap_coverage_warnings(_spec(30.0, [_ball(after, end - 1e-3)]))) == 1
    assert lap_coverage_warnings(_spec(30.0, [_ball(after, end + 1e-3)])) == []


def test_a_faster_path_has_a_shorter_lap_and_waypoints_have_none():
    assert (
        lap_coverage_warnings(_spec(5.0 + math.pi + 0.01, [_ball(5.0)], angular_velocity=2.0)) == []
    )
    assert (
        len(lap_coverage_warnings(_spec(5.0 + math.pi - 0.01, [_ball(5.0)], angular_velocity=2.0)))
        == 1
    )
    iiwa = load_scenario(SCENARIOS / "iiwa14_waypoints_arm_angle.yaml").spec
    assert iiwa.trajectory.type == "waypoints" and lap_coverage_warnings(iiwa) == []
    # a window the run never reaches is the criterion's own failure, not a warning
    assert lap_coverage_warnings(_spec(1.0, [_ball(5.0)])) == []


def test_every_shipped_error_ball_covers_a_full_lap():
    files = sorted(SCENARIOS.rglob("*.yaml"))
    assert len(files) > 30
    checks = validate_paths(files, schema_only=True)
    assert all(fc.ok for fc in checks)
    assert [(fc.path, w) for fc in checks for w in fc.warnings if w.startswith("window:")] == []


@pytest.mark.parametrize("schema_only", [False, True])
def test_validate_prints_the_warning_and_exits_0(tmp_path, planar_yaml, schema_only):
    planar_yaml["simulation"]["duration"] = 6.0
    p = write_scenario(tmp_path, planar_yaml)
    res = CliRunner().invoke(cli, ["validate", str(p)] + ["--schema-only"] * schema_only)
    assert res.exit_code == 0, res.output
    want = f"{p}: warning: window: criteria.0: error_ball 'tracking': the window [5, 6) s covers"
    assert re.search(re.escape(want) + r" 16% of one lap", res.output), res.output
    assert f"{p}: ok" in res.output


def test_a_run_with_a_short_window_says_so_in_its_warnings(tmp_path, planar_yaml):
    planar_yaml["simulation"]["duration"] = 0.05
    planar_yaml["criteria"] = [_ball(0.0, None) | {"radius": 0.05}]
    result = run_scenario(write_scenario(tmp_path, planar_yaml), write_outputs=False)
    (w,) = result.summary["warnings"]
    assert w.startswith("window: criteria.0: error_ball 'tracking': the window [0, 0.05) s covers")


def _numpy_criteria(criteria, t, data):
    """evaluate_criteria and run_metrics by whole-array numpy (the compiled window pass's
    reference): (value, worst_time) per criterion, and max |u|."""
    out = []
    for c in criteria:
        mask = t >= c["after"] - 1e-9
        if c.get("before") is not None:
            mask &= t < c["before"] - 1e-9
        if c["type"] == "min_singular_value":
            sel = data["sigma_min"][:, 0][mask]
            k = int(np.argmin(sel)) if sel.size else -1
        else:
            v = data["e_norm" if c["type"] == "error_ball" else c["signal"]]
            sel = np.max(np.abs(v), axis=1)[mask]
            k = int(np.argmax(sel)) if sel.size else -1
        out.append((None, None) if k < 0 else (float(sel[k]), float(t[mask][k])))
    return out, float(np.max(np.abs(data["u"])))


def test_the_compiled_window_pass_gives_numpys_extremes_and_times_bit_for_bit():
    """Random records with ties, NaN and infinities, windows with and without an end, some on a
    sample's time, read through strided views of one record as a run's are."""
    from rlfj.verdicts.criteria import evaluate_criteria, run_metrics

    rng = np.random.default_rng(3)
    for _ in range(400):
        n_rows, w = int(rng.integers(1, 40)), int(rng.integers(1, 4))
        t = np.round(np.sort(rng.uniform(0.0, 10.0, n_rows)), int(rng.integers(0, 3)))
        record = np.round(rng.normal(size=(n_rows, w + 3)), int(rng.integers(0, 3)))
        for _ in range(int(rng.integers(0, 4))):
            record[rng.integers(n_rows), rng.integers(w + 3)] = rng.choice(
                [np.nan, np.inf, -np.inf, -0.0]
            )
        data = {"e_norm": np.abs(record[:, :1]), "u": record[:, 1 : 1 + w]}
        data["sigma_min"] = record[:, 1 + w : 2 + w]
        after = float(t[rng.integers(n_rows)]) if rng.random() < 0.3 else rng.uniform(-1, 8)
        before = None if rng.random() < 0.5 else float(rng.uniform(0.0, 11.0))
        criteria = [
            {"name": "b", "type": "error_ball", "after": after, "before": before, "radius": 1.0},
            {"name": "u", "type": "signal_bound", "signal": "u", "after": after, "max_abs": 1.0},
            {"name": "m", "type": "min_singular_value", "after": after, "before": before, "min": 0},
        ]
        with np.errstate(invalid="ignore"):
            want, max_u = _numpy_criteria(criteria, t, data)
        got = [(c.value, c.worst_time) for c in evaluate_criteria(criteria, t, data)]
        assert repr(got) == repr(want)
        assert repr(run_metrics(t, data)["max_abs_u"]) == repr(max_u)


@pytest.mark.parametrize("w, T, a0", [(1.0, 2.0, 0.0), (-2.5, 0.7, 0.3), (3.0, 0.0, -1.0)])
def test_phase_angle_is_the_integrated_rate(w, T, a0):
    """windows.phase_angle (plain Python, for `validate --schema-only`) against the rate
    w s(t/T), s(u) = 10u^3 - 15u^4 + 6u^5 (then w), integrated numerically from a0."""
    from rlfj.verdicts.windows import phase_angle

    t = np.linspace(0.0, 4.0, 40001)
    u = np.clip(t / T, 0.0, 1.0) if T > 0 else np.ones_like(t)
    rate = w * (10 * u**3 - 15 * u**4 + 6 * u**5)
    integral = a0 + np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    for k in range(0, t.size, 2500):
        assert phase_angle(float(t[k]), w, T, a0) == pytest.approx(integral[k], abs=1e-6)
