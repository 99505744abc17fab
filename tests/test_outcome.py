"""rlfj.verdicts.outcome: the status enum, the expect-fail rule and summary.json as a RunSummary."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from rlfj.outputs.jsonio import dumps, write_json_atomic, write_text_atomic
from rlfj.verdicts.outcome import (
    COMPLETED_RUN,
    FAILURE_SHOWN,
    NO_VERDICT,
    RUN_STATUSES,
    Expect,
    RunSummary,
    Status,
    expected_outcome_met,
)

from .conftest import SCENARIOS


@pytest.fixture(scope="module")
def demo_summary(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """summary.json of the shipped demo scenario, run into a temporary folder."""
    from rlfj import run_scenario

    out = tmp_path_factory.mktemp("demo") / "run"
    result = run_scenario(SCENARIOS / "planar2_circle.yaml", out, report=False)
    return out / "summary.json", result


# --- Status -----------------------------------------------------------------------------------


def test_a_status_is_its_value_everywhere_a_user_sees_it():
    for s in Status:
        assert s == s.value and str(s) == s.value and f"{s}" == s.value
        assert json.dumps(s) == f'"{s.value}"'
        assert json.dumps({s: [s]}) == f'{{"{s.value}": ["{s.value}"]}}'
        assert {s.value: 1}[s] == 1  # a dict keyed by the plain value finds it
    assert [s.value for s in Status] == [
        "completed",
        "passed",
        "failed",
        "diverged",
        "interrupted",
        "timeout",
        "error",
        "running",
    ]


def test_status_of_keeps_what_is_not_a_status():
    assert Status.of("diverged") is Status.DIVERGED
    assert Status.of("sideways") == "sideways" and not isinstance(Status.of("sideways"), Status)
    assert Status.of(None) is None


def test_the_status_groups():
    assert set(RUN_STATUSES) == {"passed", "failed", "diverged", "interrupted", "timeout"}
    assert set(COMPLETED_RUN) == {"passed", "failed"}
    assert set(FAILURE_SHOWN) == {"failed", "diverged"}
    assert set(NO_VERDICT) == {"error", "timeout", "interrupted"}


# --- the expect-fail rule -----------------------------------------------------------------------

MET = {  # (expect, status) -> met; every other pair: not met
    ("pass", "passed"): True,
    ("fail", "failed"): True,
    ("fail", "diverged"): True,
}


@pytest.mark.parametrize("expect", ["pass", "fail"])
@pytest.mark.parametrize("status", [s.value for s in Status])
def test_expected_outcome_met_truth_table(expect: str, status: str):
    want = MET.get((expect, status), False)
    assert expected_outcome_met(expect, status) is want
    assert expected_outcome_met(Expect(expect), Status(status)) is want


def test_an_interrupted_or_timed_out_run_proves_nothing():
    for status in ("interrupted", "timeout", "error"):
        assert not expected_outcome_met("pass", status)
        assert not expected_outcome_met("fail", status)


def test_met_is_the_recorded_value_else_the_rule():
    assert RunSummary.from_dict({"status": "failed", "expect": "fail"}).met is True
    assert RunSummary.from_dict({"status": "passed"}).met is True  # expect defaults to pass
    assert RunSummary.from_dict({"status": "passed", "expect": "fail"}).met is False
    recorded = {"status": "passed", "expect": "pass", "expected_outcome_met": False}
    assert RunSummary.from_dict(recorded).met is False  # a runner that writes it: used as is


# --- RunSummary -------------------------------------------------------------------------------


def test_a_real_summary_json_round_trips_exactly(demo_summary):
    path, result = demo_summary
    text = path.read_text()
    data = json.loads(text)
    s = RunSummary.from_dict(data)
    assert s.extra == {}
    back = s.to_dict()
    assert back == data
    assert list(back) == list(data)  # the same keys in the same order
    assert type(back["status"]) is str and type(back["expect"]) is str
    assert dumps(back) == text  # byte for byte
    assert s.status is Status.PASSED and s.passed and s.met and s.scenario == "planar2_circle"
    assert result.status is Status.PASSED and result.summary["status"] == "passed"


def test_summary_json_keys_are_the_summary_fields(demo_summary):
    path, _ = demo_summary
    data = json.loads(path.read_text())
    assert list(data)[:13] == [
        "scenario",
        "passed",
        "status",
        "message",
        "expect",
        "expected_outcome_met",
        "criteria",
        "metrics",
        "timing",
        "theory",
        "scenario_sha256",
        "scenario_file",
        "events",
    ]
    assert "warnings" in data


def test_unknown_keys_are_kept_after_the_known_ones(demo_summary):
    path, _ = demo_summary
    data = json.loads(path.read_text())
    data["plugin"] = {"answer": 42}
    data["z_note"] = "kept"
    s = RunSummary.from_dict(data)
    assert s.extra == {"plugin": {"answer": 42}, "z_note": "kept"}
    back = s.to_dict()
    assert back == data and list(back) == list(data)


def test_a_partial_summary_reads_with_defaults():
    s = RunSummary.from_dict({"status": "diverged", "message": "non-finite u.j1"})
    assert s.status is Status.DIVERGED and s.expect == "pass" and not s.passed
    assert s.criteria == [] and s.metrics == {} and s.expected_outcome_met is None
    d = s.to_dict()
    assert "expected_outcome_met" not in d and "stability" not in d
    assert d["status"] == "diverged" and d["expect"] == "pass"


def test_a_status_that_is_not_one_survives_the_round_trip():
    d = {"scenario": "x", "status": "sideways"}
    assert RunSummary.from_dict(d).to_dict()["status"] == "sideways"


# --- the one atomic writer ----------------------------------------------------------------------


def test_atomic_writes_leave_only_the_file(tmp_path: Path):
    write_json_atomic(tmp_path / "a.json", {"x": float("nan"), "s": Status.TIMEOUT})
    write_text_atomic(tmp_path / "b.md", "é\n")
    write_text_atomic(tmp_path / "c.xml", b"<a/>")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.md", "c.xml"]
    assert (tmp_path / "a.json").read_text() == '{\n  "x": null,\n  "s": "timeout"\n}\n'
    assert (tmp_path / "b.md").read_bytes() == "é\n".encode()
    assert (tmp_path / "c.xml").read_bytes() == b"<a/>"


def test_a_failed_atomic_write_keeps_the_old_file(tmp_path: Path):
    p = tmp_path / "a.json"
    write_json_atomic(p, {"v": 1})
    with pytest.raises(TypeError):
        write_json_atomic(p, {"v": object()})
    assert json.loads(p.read_text()) == {"v": 1}
    assert [q.name for q in tmp_path.iterdir()] == ["a.json"]


def test_a_baseline_with_a_non_finite_metric_saves_it_as_null(tmp_path: Path):
    from rlfj.tools.suite.baselines import Baseline

    case = {"name": "c", "status": Status.DIVERGED, "metrics": {"rms_error": math.nan}}
    bl = Baseline({"k": case})
    p = bl.save(tmp_path / "baseline.json")
    data = json.loads(p.read_text())
    assert data["cases"]["k"] == {"name": "c", "status": "diverged", "metrics": {"rms_error": None}}
    assert [q.name for q in tmp_path.iterdir()] == ["baseline.json"]


def test_the_junit_file_is_the_xml_of_the_tree(tmp_path: Path):
    import xml.etree.ElementTree as ET

    from rlfj.tools.suite.executors import CaseResult
    from rlfj.tools.suite.junit import junit_xml, write_junit

    results = [
        CaseResult("a", "k1", "s.yaml", Status.PASSED, True, summary={"status": "passed"}),
        CaseResult("b", "k2", "s.yaml", Status.ERROR, False, "boom", error_kind="crash"),
    ]
    p = write_junit(results, tmp_path / "junit.xml")
    root = ET.fromstring(p.read_bytes())
    assert p.read_bytes().startswith(b"<?xml version='1.0' encoding='utf-8'?>\n")
    statuses = [e.get("value") for e in root.iter("property") if e.get("name") == "status"]
    assert statuses == ["passed", "error"]
    assert [e.get("type") for e in root.iter("error")] == ["crash"]
    assert len(list(junit_xml(results).iter("testcase"))) == 2
