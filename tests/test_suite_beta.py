"""The paper's claim as a sweep, end to end: the shipped β sweep (extends the planar demo), run as
a suite; its summary shows the error ball shrinking as β grows.

Shortened to 1.5 s simulated with the ball measured over 1.25 s <= t (the demo: 11.5 s, t >= 5 s).
Measured here at 1.5 s: β = 200 -> 0.0136, 2000 -> 0.0033, 20000 -> 0.00021 (the sweep file
sets k_a = 5: with the demo's k_a = 1, β = 20000 diverges; the file says why).
"""

from __future__ import annotations

import json

import pytest

from rlfj.tools.suite import run_suite
from rlfj.tools.suite.progress import PlainProgress

from .conftest import SCENARIOS


@pytest.mark.slow  # three 1.5 s runs: about 20 s on a busy 2-core machine
def test_the_error_ball_shrinks_as_beta_grows(tmp_path):
    res = run_suite(
        [SCENARIOS / "sweeps" / "planar2_beta.yaml"],
        out_dir=tmp_path,
        jobs=2,
        report=False,
        overrides=["simulation.duration=1.5", "criteria.0.after=1.25"],
        progress=PlainProgress(open("/dev/null", "w")),  # noqa: SIM115
    )
    suite = json.loads(res.suite_json.read_text())
    cases = suite["cases"]
    assert [c["name"] for c in cases] == [
        "planar2_beta-beta_200",
        "planar2_beta-beta_2000",
        "planar2_beta-beta_20000",
    ]
    betas = [c["values"]["controller.gains.beta"] for c in cases]
    balls = [next(k["value"] for k in c["criteria"] if k["type"] == "error_ball") for c in cases]
    assert betas == [200.0, 2000.0, 20000.0]
    assert all(c["status"] in ("passed", "failed") for c in cases)  # none diverged
    assert balls[0] > 2 * balls[1] and balls[1] > 2 * balls[2], balls
    md = res.suite_md.read_text()
    table = md.split("### Sweep ")[1].splitlines()
    assert table[2].startswith("| controller.gains.beta | status | error ball |")
    rows = [r.split(" | ") for r in table[4:7]]
    assert [r[0].strip("| ") for r in rows] == ["200", "2000", "20000"]
    shown = [float(r[2]) for r in rows]
    assert shown == sorted(shown, reverse=True)


@pytest.mark.slow  # three 11.5 s runs: about 30 s on a busy 2-core machine
def test_the_shipped_study_meets_its_expectations_in_full(tmp_path):
    """As shipped (11.5 s, the ball over [5, 11.5) s): beta = 200 misses the 2 mm ball, as its
    `expect: fail` says, and the suite passes (`rlfj suite scenarios/` is green)."""
    res = run_suite(
        [SCENARIOS / "sweeps" / "planar2_beta.yaml"],
        out_dir=tmp_path,
        jobs=2,
        report=False,
        progress=PlainProgress(open("/dev/null", "w")),  # noqa: SIM115
    )
    by_name = {r.name: r for r in res.results}
    low = by_name["planar2_beta-beta_200"].run_summary
    assert low.status == "failed" and low.expect == "fail" and low.met
    ball = next(c for c in low.criteria if c["type"] == "error_ball")
    assert ball["value"] > ball["limit"] == 0.002
    for name in ("planar2_beta-beta_2000", "planar2_beta-beta_20000"):
        assert by_name[name].run_summary.status == "passed", name
    assert res.passed
