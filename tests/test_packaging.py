"""Packaging: the version in one place, dask as an extra, the pre-commit hook rlfj offers."""

from __future__ import annotations

import shlex
import tomllib
from pathlib import Path

import yaml
from click.testing import CliRunner

import rlfj
from rlfj.cli import cli

from .conftest import SCENARIOS

ROOT = Path(__file__).resolve().parent.parent


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def test_the_version_is_written_once_and_the_build_reads_it():
    project = _pyproject()
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "rlfj.__version__"}
    res = CliRunner().invoke(cli, ["--version"])
    assert res.exit_code == 0 and res.stdout == f"rlfj, version {rlfj.__version__}\n"


def test_dask_is_an_extra_not_a_dependency():
    project = _pyproject()["project"]
    assert not [d for d in project["dependencies"] if d.startswith(("dask", "distributed"))]
    assert [
        d for d in project["optional-dependencies"]["dask"] if d.startswith("dask[distributed]")
    ]
    assert project["license"] == "MIT" and (ROOT / "LICENSE").is_file()


def test_the_pre_commit_hook_validates_scenario_files(tmp_path):
    (hook,) = yaml.safe_load((ROOT / ".pre-commit-hooks.yaml").read_text(encoding="utf-8"))
    assert hook["id"] == "rlfj-validate" and hook["language"] == "python"
    prog, *args = shlex.split(hook["entry"])
    assert prog == "rlfj" and "--schema-only" in args
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nrobot: {}\n")
    runner = CliRunner()
    good = runner.invoke(cli, [*args, str(SCENARIOS / "planar2_circle.yaml")])
    assert good.exit_code == 0, good.output
    res = runner.invoke(cli, [*args, str(SCENARIOS / "planar2_circle.yaml"), str(bad)])
    assert res.exit_code == 2 and f"{bad}:2:8: robot.urdf:" in res.stderr
