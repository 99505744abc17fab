"""``rlfj tune``: the screen, short runs, refinement and full runs find gains that pass."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

import rlfj
from rlfj.cli import cli
from rlfj.tools.tune import tune

from .conftest import ROBOTS, SCENARIOS, write_scenario


def short_demo(duration: float = 3.0) -> dict:
    d = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
    d["simulation"]["duration"] = duration
    d["trajectory"]["ramp"] = 1.0
    d["criteria"] = [
        {"name": "tracking", "type": "error_ball", "after": 2.0, "radius": 0.02},
        {"name": "torque", "type": "signal_bound", "signal": "u", "max_abs": 1000.0},
    ]
    return d


def light_wrist(tmp_path: Path) -> Path:
    """planar2 with a distal link of 20 g instead of 1 kg (inertia scaled alike)."""
    text = (ROBOTS / "planar2.urdf").read_text()
    start = text.index('<link name="link2">')
    head, tail = text[:start], text[start:]
    end = tail.index("</inertial>")
    block = tail[:end]
    import re

    block = re.sub(r'<mass value="[^"]*"/>', '<mass value="0.02"/>', block)
    block = re.sub(
        r'(i[xyz]{2})="([0-9.e-]+)"', lambda m: f'{m[1]}="{float(m[2]) * 0.02:.6g}"', block
    )
    p = tmp_path / "light_wrist.urdf"
    p.write_text(head + block + tail[end:])
    return p


@pytest.mark.slow
def test_tune_keeps_a_scenario_with_known_stable_gains_passing(tmp_path):
    path = write_scenario(tmp_path, short_demo())
    assert rlfj.run_scenario(path, write_outputs=False).passed  # the known stable gains
    res = tune(path, out=tmp_path / "tuned.yaml", out_dir=tmp_path / "tune", budget=6, jobs=2)
    assert res.passed and res.best is not None
    tuned = rlfj.run_scenario(tmp_path / "tuned.yaml", write_outputs=False)
    assert tuned.passed, tuned.message  # an independent run of the written file
    text = (tmp_path / "tuned.yaml").read_text()
    assert text.startswith("# Tuned by `rlfj tune`")
    doc = json.loads((tmp_path / "tune" / "tune.json").read_text())
    assert doc["passed"] is True and len(doc["grid"]) == 81
    assert (tmp_path / "tune" / "stability_map.png").stat().st_size > 1000
    assert "| beta x |" in (tmp_path / "tune" / "tune.md").read_text()


@pytest.mark.slow
def test_tune_finds_passing_gains_where_the_shipped_gains_diverge(tmp_path):
    d = short_demo()
    d["robot"]["urdf"] = str(light_wrist(tmp_path))
    d["controller"]["gains"]["beta"] = [20000.0, 20000.0, 20000.0]
    d["controller"]["gains"]["gamma"] = 40.0
    path = write_scenario(tmp_path, d)
    before = rlfj.run_scenario(path, write_outputs=False)
    assert before.status == "diverged", before.status
    runner = CliRunner()
    res = runner.invoke(
        cli,
        [
            "tune",
            str(path),
            "--out",
            str(tmp_path / "tuned.yaml"),
            "--report-dir",
            str(tmp_path / "tune"),
            "--budget",
            "10",
            "--jobs",
            "2",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "tuned:" in res.output
    tuned = rlfj.run_scenario(tmp_path / "tuned.yaml", write_outputs=False)
    assert tuned.passed, (tuned.status, tuned.message)


def test_tune_refuses_other_controllers(tmp_path):
    d = short_demo()
    other = yaml.safe_load((SCENARIOS / "compare" / "pd_gravity_circle.yaml").read_text())
    d["controller"] = other["controller"]
    path = write_scenario(tmp_path, d)
    res = CliRunner().invoke(cli, ["tune", str(path)])
    assert res.exit_code == 2 and "colbaugh_gallegos" in res.output
    with pytest.raises(rlfj.errors.UsageError):
        tune(path)


@pytest.mark.slow
def test_tune_runs_its_candidates_on_dask_and_resumes_them(tmp_path):
    """The candidates are suite cases: on a Dask LocalCluster (real scheduler and workers on
    127.0.0.1), and --resume takes the finished ones from their case.json."""
    path = write_scenario(tmp_path, short_demo(2.5))
    kw = {"out": tmp_path / "tuned.yaml", "out_dir": tmp_path / "tune", "budget": 3, "jobs": 2}
    first = tune(path, executor="dask", **kw)
    assert first.runs == 3 and first.resumed == 0
    written = (tmp_path / "tuned.yaml").read_text() if first.best else None
    cases = sorted(p.parent.name for p in (tmp_path / "tune").glob("*/case.json"))
    assert len(cases) == 3 and any(c.startswith("full-") for c in cases)
    again = tune(path, resume=True, **kw)
    assert again.runs == 3 and again.resumed == 3  # nothing simulated again
    assert again.passed == first.passed
    if written is not None:  # the same choice from the same results
        assert (tmp_path / "tuned.yaml").read_text() == written


@pytest.mark.slow
def test_tune_turns_a_diverging_scenario_on_a_soft_arm_into_a_passing_one(tmp_path):
    """The SO-100 hobby arm with servo joints (K <= 10 N m/rad): the starting gains diverge;
    tune simulates its way to gains that pass, and the written file passes on its own."""
    from rlfj.scenario.init import read_joints, scaffold, to_yaml

    from .user_joints import PACKAGES, SO100, SOFT, write_joints

    joints = read_joints(write_joints(tmp_path, SOFT))
    sc = scaffold(SO100, PACKAGES, joints=joints)
    d = sc.data
    d["simulation"]["duration"] = 3.0
    path = tmp_path / "soft.yaml"
    path.write_text(to_yaml(sc).split("name:", 1)[0] + yaml.safe_dump(d, sort_keys=False))
    before = rlfj.run_scenario(path, write_outputs=False)
    assert before.status == "diverged" or not before.passed, before.status
    assert before.status != "passed"
    res = CliRunner().invoke(
        cli,
        ["tune", str(path), "--out", str(tmp_path / "tuned.yaml"), "--report-dir",
         str(tmp_path / "tune"), "--budget", "8", "--jobs", "2"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    tuned = rlfj.run_scenario(tmp_path / "tuned.yaml", write_outputs=False)
    assert tuned.passed, (tuned.status, tuned.message)
    kept = yaml.safe_load((tmp_path / "tuned.yaml").read_text())["robot"]["joints"]
    assert kept["wrist_flex"]["stiffness"] == 5.0 and kept["shoulder_pan"]["damping"] == 0.3


def test_tune_simulates_candidates_the_analysis_calls_unstable(tmp_path):
    """The demo at 1 kHz (every candidate of the first grid predicted unstable) with a budget
    of 3 and no higher rate allowed: tune still simulates, spends its budget, exits 1 with no
    passing run, and says what it tried and the best run it saw."""
    d = short_demo(1.5)
    d["controller"]["rate"] = 1000.0
    d["controller"]["gains"]["ka"] = 100.0  # no grid point is stable at 1 kHz
    path = write_scenario(tmp_path, d)
    res = CliRunner().invoke(
        cli,
        ["tune", str(path), "--out", str(tmp_path / "tuned.yaml"), "--report-dir",
         str(tmp_path / "tune"), "--budget", "3", "--jobs", "1", "--max-rate", "1000"],
    )  # fmt: skip
    doc = json.loads((tmp_path / "tune" / "tune.json").read_text())
    assert all(c["level"] == "unstable" for c in doc["grid"])
    assert doc["runs"] == 3 and len(doc["candidates"]) == 3 and not doc["passed"]
    assert res.exit_code == 1, res.output
    assert "ran out with no passing run: 3 runs" in res.output and "the best run:" in res.output
