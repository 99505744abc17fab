"""The epsilon half of the paper's claim, end to end: the shipped epsilon sweep (the demo with
b = 2000, k_a = 0.1, lambda = 2), run in full as a suite: with b >= (f_m - f_0)^2 (checked on
each case's log after the run) the error ball over a full lap shrinks as epsilon falls.

Measured (11.5 s, ball over [5, 11.5) s): epsilon = 2000 -> 1.91e-3, 1000 -> 1.60e-3,
400 -> 1.41e-3, 220 -> 1.35e-3; the demo's gains give the same ball for every epsilon.
"""

from __future__ import annotations

import json

import pytest

from rlfj.tools.suite import run_suite
from rlfj.tools.suite.progress import PlainProgress

from .conftest import SCENARIOS


@pytest.mark.slow
def test_the_error_ball_shrinks_as_epsilon_falls_with_a_dominating_robust_gain(tmp_path):
    with open("/dev/null", "w") as devnull:
        res = run_suite(
            [SCENARIOS / "sweeps" / "planar2_epsilon.yaml"],
            out_dir=tmp_path,
            jobs=2,
            report=False,
            progress=PlainProgress(devnull),
        )
    cases = json.loads(res.suite_json.read_text())["cases"]
    eps = [c["values"]["controller.gains.epsilon"] for c in cases]
    assert eps == [2000.0, 1000.0, 400.0, 220.0]
    assert [c["status"] for c in cases] == ["passed"] * 4
    balls, limits = [], []
    for c in cases:
        summary = json.loads((tmp_path / c["name"] / "summary.json").read_text())
        (ball,) = [k for k in summary["criteria"] if k["type"] == "error_ball"]
        assert ball["window"] == {"after": 5.0, "before": None}
        balls.append(ball["value"])
        # the theorem's condition held on every joint for the whole run, by the log's f_m
        rg = [f for f in summary["theory"] if f["check"] == "robust_gain"]
        assert [f["level"] for f in rg] == ["ok", "ok"], rg
        assert all(f["value"] == 2000.0 and f["limit"] < 2000.0 for f in rg)
        limits.append(max(f["limit"] for f in rg))
    assert all(a > b for a, b in zip(balls, balls[1:], strict=False)), balls  # strictly shrinking
    assert balls[0] > 1.3 * balls[-1], balls
    assert min(limits) > 100.0  # (f_m - f_0)^2 is far above the demo's b = 1
