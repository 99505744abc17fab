"""The command line: exit codes, outputs, error format (click's CliRunner)."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from rlfj.cli import cli

from .conftest import SCENARIOS, write_scenario


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


def short(planar_yaml: dict, duration: float = 0.3) -> dict:
    planar_yaml["simulation"]["duration"] = duration
    planar_yaml["criteria"] = [
        {"name": "tracking", "type": "error_ball", "radius": 0.05},
        {"name": "torque", "type": "signal_bound", "signal": "u", "max_abs": 1000.0},
    ]
    return planar_yaml


def test_run_passes_with_exit_0_and_writes_the_summary(runner, tmp_path, planar_yaml):
    scn = write_scenario(tmp_path, short(planar_yaml))
    out = tmp_path / "out"
    res = runner.invoke(cli, ["run", str(scn), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "PASSED" in res.output and "tracking" in res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "planar2_circle"
    assert summary["passed"] is True and summary["status"] == "passed"
    assert [c["name"] for c in summary["criteria"]] == ["tracking", "torque"]
    for c in summary["criteria"]:
        assert set(c) >= {"name", "type", "passed", "value", "limit"}
    assert set(summary["metrics"]) >= {"rms_error", "max_error", "final_error", "max_abs_u"}
    assert set(summary["timing"]) >= {
        "sim_time_s",
        "wall_time_s",
        "physics_steps",
        "realtime_factor",
    }
    assert summary["timing"]["physics_steps"] == 3000
    assert summary["timing"]["sim_time_s"] == pytest.approx(0.3)


def test_failed_criterion_exits_1(runner, tmp_path, planar_yaml):
    data = short(planar_yaml)
    data["criteria"][0]["radius"] = 1e-9
    res = runner.invoke(
        cli, ["run", str(write_scenario(tmp_path, data)), "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 1, res.output
    assert "FAILED" in res.output and "FAIL" in res.output
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["passed"] is False


def test_diverged_run_exits_1(runner, tmp_path, planar_yaml):
    data = short(planar_yaml, 0.5)
    data["controller"]["gains"]["ka"] = 1.0e9
    res = runner.invoke(
        cli, ["run", str(write_scenario(tmp_path, data)), "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 1, res.output
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["status"] == "diverged"
    assert "non-finite" in summary["message"]


def test_bad_scenario_exits_2_with_file_line_and_key(runner, tmp_path):
    text = (
        (SCENARIOS / "planar2_circle.yaml")
        .read_text()
        .replace("  dt: 1.0e-4", "  dt: 1.0e-4\n  colour: red")
    )
    text = text.replace(
        "../robots/planar2.urdf", str((SCENARIOS / "../robots/planar2.urdf").resolve())
    )
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    line = text.splitlines().index("  colour: red") + 1
    for args in (["run", str(p)], ["validate", str(p)]):
        res = runner.invoke(cli, args)
        assert res.exit_code == 2, res.output
        assert f"{p}:{line}:3: simulation.colour:" in res.output
        assert "Traceback" not in res.output


def test_missing_scenario_file_exits_2(runner, tmp_path):
    res = runner.invoke(cli, ["run", str(tmp_path / "nope.yaml")])
    assert res.exit_code == 2
    assert "nope.yaml" in res.output


def test_validate_ok_and_schema(runner):
    res = runner.invoke(cli, ["validate", str(SCENARIOS / "planar2_circle.yaml")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(cli, ["schema"])
    assert res.exit_code == 0
    schema = json.loads(res.output)
    assert "robot" in schema["properties"] and "controller" in schema["properties"]


def test_every_command_has_help(runner):
    for name, cmd in cli.commands.items():
        assert cmd.help, name
        res = runner.invoke(cli, [name, "--help"])
        assert res.exit_code == 0, name
