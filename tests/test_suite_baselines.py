"""Baseline comparison, JUnit XML and the suite summaries, on hand-made results (no runs)."""

from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET

import pytest

from rlfj.errors import RlfjError
from rlfj.tools.suite.baselines import Baseline, Tolerance
from rlfj.tools.suite.executors import CaseResult
from rlfj.tools.suite.junit import failure_message, junit_xml, write_junit
from rlfj.tools.suite.progress import PlainProgress
from rlfj.tools.suite.summary import suite_json, suite_markdown


def result(
    name: str,
    status: str = "passed",
    ok: bool = True,
    expect: str = "pass",
    metrics: dict | None = None,
    criteria: list | None = None,
    **kw,
) -> CaseResult:
    summary = {
        "scenario": name,
        "status": status,
        "expect": expect,
        "message": "",
        "expected_outcome_met": ok,
        "criteria": criteria
        if criteria is not None
        else [
            {
                "name": "tracking",
                "type": "error_ball",
                "passed": status == "passed",
                "value": 0.001,
                "limit": 0.002,
                "margin": 0.001,
                "worst_time": 5.5,
            }
        ],
        "metrics": metrics
        or {"rms_error": 0.0025, "max_error": 0.006, "final_error": 0.0008, "max_abs_u": 844.0},
    }
    return CaseResult(
        name, "k-" + name, "scenarios/sweeps/beta.yaml", status, ok, summary=summary, **kw
    )


def test_direction_and_tolerances():
    bl = Baseline(
        {"k": {"metrics": {"rms_error": 1.0, "max_abs_u": 100.0, "max_error": 2.0}}},
        {
            "rms_error": Tolerance(0.05, 0.0, "lower"),
            "max_abs_u": Tolerance(0.0, 1.0, "both"),
            "max_error": Tolerance(0.1, 0.0, "higher"),
        },
    )
    assert bl.compare("other", {}) is None  # not in the baseline: new
    assert bl.compare("k", {"rms_error": 0.5, "max_abs_u": 100.5, "max_error": 2.1}) == []
    regs = bl.compare("k", {"rms_error": 1.06, "max_abs_u": 98.0, "max_error": 1.7})
    assert [r.metric for r in regs] == ["rms_error", "max_abs_u", "max_error"]
    r = regs[0]
    assert (r.old, r.new) == (1.0, 1.06) and r.change == pytest.approx(0.06)
    assert r.relative == pytest.approx(0.06) and r.allowed == pytest.approx(0.05)
    assert r.describe() == "rms_error: 1 -> 1.06, change +0.06 (+6.0%), allowed 0.05"
    [gone] = bl.compare("k", {"rms_error": None, "max_abs_u": 100.0, "max_error": 2.0})
    assert gone.metric == "rms_error" and gone.new is None


def test_baseline_file_round_trip_keeps_tolerances_and_other_cases(tmp_path):
    path = tmp_path / "baseline.json"
    with pytest.raises(RlfjError, match="baseline file not found"):
        Baseline.load(path)
    bl = Baseline.load(path, missing_ok=True)
    bl.tolerances["rms_error"] = Tolerance(0.2, 0.0, "lower")
    bl.cases["kept"] = {"name": "old", "metrics": {"rms_error": 3.0}}
    bl.update([result("a"), CaseResult("bad", "", "x.yaml", "error", False)])
    bl.save(path)
    data = json.loads(path.read_text())
    assert data["rlfj_baseline"] == 1 and set(data["cases"]) == {"kept", "k-a"}
    assert data["tolerances"]["rms_error"] == {"rtol": 0.2, "atol": 0.0, "direction": "lower"}
    again = Baseline.load(path)
    assert again.tolerances["rms_error"] == Tolerance(0.2, 0.0, "lower")
    assert again.cases["k-a"]["metrics"]["rms_error"] == 0.0025
    path.write_text('{"cases": {}}')
    with pytest.raises(RlfjError, match="not an rlfj baseline file"):
        Baseline.load(path)
    path.write_text('{"rlfj_baseline": 1, "tolerances": {"rms_error": {"direction": "up"}}}')
    with pytest.raises(RlfjError, match="direction: expected lower, higher or both"):
        Baseline.load(path)


def test_junit_has_one_testcase_per_case_with_failures_and_errors(tmp_path):
    failing = result(
        "b200",
        "failed",
        ok=False,
        criteria=[
            {
                "name": "tracking",
                "type": "error_ball",
                "passed": False,
                "value": 0.0082,
                "limit": 0.002,
                "margin": -0.0062,
                "worst_time": 5.0,
            },
            {
                "name": "torque",
                "type": "signal_bound",
                "passed": True,
                "value": 844.0,
                "limit": 1000.0,
                "margin": 156.0,
                "worst_time": 0.1,
            },
        ],
    )
    regressed = result("b2000", ok=False, values={"controller.gains.beta": 2000.0})
    regressed.summary["expected_outcome_met"] = True  # a runner that writes it: used as is
    regressed.regressions = [
        {
            "metric": "rms_error",
            "old": 0.002,
            "new": 0.0025,
            "change": 0.0005,
            "relative": 0.25,
            "allowed": 0.0001,
        }
    ]
    crashed = CaseResult(
        "boom",
        "k",
        "scenarios/x.yaml",
        "error",
        False,
        "the worker crashed (killed by SIGKILL)",
        error_kind="crash",
    )
    bad = CaseResult(
        "typo",
        "",
        "scenarios/typo.yaml",
        "error",
        False,
        "scenarios/typo.yaml:3:5: a.b: unknown key 'b'\nscenarios/typo.yaml:4:1: c: x",
        error_kind="bad_scenario",
    )
    xfail = result("meant_to_fail", "failed", ok=True, expect="fail")
    results = [result("ok"), failing, regressed, crashed, bad, xfail]
    root = junit_xml(results)
    suite = root.find("testsuite")
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("6", "2", "2")
    cases = {tc.get("name"): tc for tc in suite.iter("testcase")}
    assert list(cases) == ["ok", "b200", "b2000", "boom", "typo", "meant_to_fail"]
    assert cases["ok"].get("classname") == "scenarios.sweeps.beta"
    f = cases["b200"].find("failure")
    assert f.get("type") == "criterion" and f.get("message") == (
        "criterion tracking (error_ball): value 0.0082 > limit 0.002, margin -0.0062, "
        "worst at t=5 s"
    )
    g = cases["b2000"].find("failure")
    assert g.get("type") == "regression"
    assert g.get("message") == "regression rms_error: 0.002 -> 0.0025, change +0.0005 (+25.0%)"
    e = cases["boom"].find("error")
    assert e.get("type") == "crash" and "SIGKILL" in e.get("message")
    e = cases["typo"].find("error")
    assert e.get("type") == "bad_scenario" and e.get("message").endswith("(+1 more)")
    assert cases["meant_to_fail"].find("failure") is None
    assert cases["meant_to_fail"].find("error") is None
    props = {p.get("name"): p.get("value") for p in cases["b2000"].iter("property")}
    assert props["sweep.controller.gains.beta"] == "2000.0" and props["key"] == "k-b2000"
    path = write_junit(results, tmp_path / "j" / "junit.xml")
    assert ET.parse(path).getroot().tag == "testsuites"
    assert failure_message(result("xp", "passed", ok=False, expect="fail")) == (
        "expected to fail, but every criterion passed"
    )


def test_summaries_list_cases_regressions_and_sweep_tables():
    a = result("sw-beta_200", "failed", ok=False, values={"controller.gains.beta": 200.0})
    b = result("sw-beta_2000", values={"controller.gains.beta": 2000.0})
    b.regressions = [
        {
            "metric": "rms_error",
            "old": 0.002,
            "new": 0.0025,
            "change": 0.0005,
            "relative": 0.25,
            "allowed": 0.0001,
        }
    ]
    b.ok = False
    js = suite_json([a, b], 12.5)
    assert js["passed"] is False and js["counts"]["regressions"] == 1
    assert js["cases"][0]["values"] == {"controller.gains.beta": 200.0}
    md = suite_markdown([a, b], 12.5)
    assert md.startswith("## rlfj suite: FAILED\n")
    assert "| sw-beta_200 | FAIL | failed | 0.001 |" in md
    assert "| sw-beta_2000 | REGRESSED | passed |" in md
    assert "| sw-beta_2000 | rms_error | 0.002 | 0.0025 | +0.0005 (+25.0%) |" in md
    assert "### Sweep scenarios/sweeps/beta.yaml" in md
    assert "| controller.gains.beta | status | error ball | rms_error" in md
    assert "| 200 | failed | 0.001 | 0.0025 |" in md


def test_progress_rich_on_a_terminal_plain_otherwise():
    import io

    from rlfj.tools.suite.expansion import Case
    from rlfj.tools.suite.progress import PlainProgress, RichProgress, make_progress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    assert isinstance(make_progress(io.StringIO()), PlainProgress)
    assert isinstance(make_progress(Tty()), RichProgress)
    stream = Tty()
    prog = make_progress(stream)
    case = Case("c1", "x.yaml", None, "k")
    prog.begin(2)
    prog("start", case, None)
    prog("done", case, result("c1", "failed", ok=False))
    prog.end()
    text = stream.getvalue()
    assert "rlfj suite" in text and "1/2" in text and "1 failed" in text and "FAIL" in text


def test_an_interrupted_suite_still_writes_its_summaries(tmp_path):
    import pytest

    from rlfj.scenario.load import load_scenario
    from rlfj.tools.suite.executors import Executor
    from rlfj.tools.suite.expansion import expand
    from rlfj.tools.suite.run import run_cases

    from .conftest import SCENARIOS

    scn = load_scenario(SCENARIOS / "planar2_circle.yaml")
    [a] = expand(scn)
    [b] = expand(load_scenario(SCENARIOS / "planar2_circle.yaml", ["name=other"]))

    class CtrlC(Executor):
        def run(self, cases, out_root, listener):
            listener("start", cases[0], None)
            listener("done", cases[0], result(cases[0].name))
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_cases(
            [a, b],
            tmp_path,
            CtrlC(),
            junit=tmp_path / "j.xml",
            progress=PlainProgress(io.StringIO()),
        )
    suite = json.loads((tmp_path / "suite.json").read_text())
    assert [(c["name"], c["status"]) for c in suite["cases"]] == [
        ("planar2_circle", "passed"),
        ("other", "interrupted"),
    ]
    errors = [tc.find("error") for tc in ET.parse(tmp_path / "j.xml").iter("testcase")]
    assert errors[0] is None and errors[1].get("type") == "interrupted"
