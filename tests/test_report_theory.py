"""The paper's controller's report section: the theory check, rendered from the log."""

from __future__ import annotations

import yaml

from rlfj.outputs.report import render_report
from rlfj.runner import run_scenario
from rlfj.scenario.load import load_scenario_text

from .conftest import SCENARIOS


def _run(tmp_path, rate: float):
    data = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
    data["controller"]["rate"] = rate
    data["simulation"]["duration"] = 1.0
    data["criteria"] = []
    out = tmp_path / f"r{int(rate)}"
    run_scenario(load_scenario_text(yaml.safe_dump(data), SCENARIOS / "t.yaml"), out)
    (out / "summary.json").unlink()  # the section comes from run.mcap alone
    html, md = render_report(out)
    return html.read_text(), md.read_text()


def test_theory_section_warns_at_1khz_and_not_at_10khz(tmp_path):
    html, md = _run(tmp_path, 1000.0)
    assert "Theory check" in html
    assert "the sampled closed loop is unstable at 1000 Hz" in html
    assert "unstable at 1000 Hz" in md
    html, md = _run(tmp_path, 10000.0)
    assert "Theory check" in html and "unstable" not in html
    # checked after the run, from the log: the demo's b = 1 is below (f_m - f_0)^2
    assert "robust_gain" in html and "f_m estimated from the log" in html
    assert "did not hold" in md and "torque loop" not in md
