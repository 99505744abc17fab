"""The command line's conventions: exit 3 for an internal error, --debug, -q/-v, --json (the
result on stdout, the human text on stderr), the options that stand for environment switches,
shell completion, and help on every command and option."""

from __future__ import annotations

import json
import os
import sys

import pytest
from click.testing import CliRunner

import rlfj.scenario.validate
from rlfj.cli import CASE_TIMEOUT_ENV, NATIVE_DART_ENV, SINK_PROCESS_ENV, cli

from .conftest import SCENARIOS, write_scenario

PLANAR = str(SCENARIOS / "planar2_circle.yaml")
INTERNAL = (
    "rlfj: internal error: RuntimeError: boom on two lines "
    "(--debug or RLFJ_DEBUG=1 for the traceback)\n"
)


@pytest.fixture
def runner(monkeypatch) -> CliRunner:
    monkeypatch.delenv("RLFJ_DEBUG", raising=False)
    return CliRunner()


@pytest.fixture
def broken_validate(monkeypatch):
    def boom(*args, **kwargs):
        raise RuntimeError("boom on\ntwo lines")

    monkeypatch.setattr(rlfj.scenario.validate, "validate_paths", boom)


def short(planar_yaml: dict) -> dict:
    planar_yaml["simulation"]["duration"] = 0.2
    planar_yaml["criteria"] = [{"name": "tracking", "type": "error_ball", "radius": 0.05}]
    return planar_yaml


# --------------------------------------------------------------------------- exit 3


def test_an_internal_error_exits_3_with_one_line_and_no_traceback(runner, broken_validate):
    res = runner.invoke(cli, ["validate", PLANAR])
    assert res.exit_code == 3
    assert res.stdout == ""
    assert res.stderr == INTERNAL


@pytest.mark.parametrize(
    "args, env",
    [
        (["validate", PLANAR, "--debug"], {}),
        (["--debug", "validate", PLANAR], {}),
        (["validate", PLANAR], {"RLFJ_DEBUG": "1"}),
    ],
)
def test_debug_prints_the_traceback_and_still_exits_3(runner, broken_validate, args, env):
    res = runner.invoke(cli, args, env=env)
    assert res.exit_code == 3 and res.stdout == ""
    assert res.stderr.startswith("Traceback (most recent call last):\n")
    assert res.stderr.endswith("RuntimeError: boom on\ntwo lines\n")
    assert ", in boom\n" in res.stderr and "internal error" not in res.stderr


def test_rlfj_debug_0_is_off(runner, broken_validate):
    res = runner.invoke(cli, ["validate", PLANAR], env={"RLFJ_DEBUG": "0"})
    assert res.exit_code == 3 and res.stderr == INTERNAL


def test_bad_input_and_usage_keep_exit_2(runner, tmp_path):
    res = runner.invoke(cli, ["validate", str(tmp_path / "nope.yaml")])
    assert res.exit_code == 2 and "nope.yaml" in res.stderr and "Traceback" not in res.output
    res = runner.invoke(cli, ["run", PLANAR, "--writer", "elsewhere"])  # click's usage error
    assert res.exit_code == 2 and "Invalid value for '--writer'" in res.stderr


# --------------------------------------------------------------------------- -q / -v / --json


def test_run_json_prints_the_summary_on_stdout_and_the_verdict_on_stderr(
    runner, tmp_path, planar_yaml
):
    scn = write_scenario(tmp_path, short(planar_yaml))
    out = tmp_path / "out"
    res = runner.invoke(cli, ["run", str(scn), "--out", str(out), "--no-report", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == json.loads((out / "summary.json").read_text())
    assert "scenario planar2_circle: PASSED" in res.stderr
    assert f"  outputs in {out}\n" in res.stderr


def test_run_quiet_prints_nothing_and_keeps_the_exit_code(runner, tmp_path, planar_yaml):
    data = short(planar_yaml)
    data["criteria"][0]["radius"] = 1e-9  # fails
    scn = write_scenario(tmp_path, data)
    res = runner.invoke(cli, ["run", str(scn), "--out", str(tmp_path / "o"), "-q", "--no-report"])
    assert res.exit_code == 1
    assert res.stdout == "" and res.stderr == ""
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["status"] == "failed"


def test_run_verbose_says_which_loop_ran(runner, tmp_path, planar_yaml):
    scn = write_scenario(tmp_path, short(planar_yaml))
    args = ["run", str(scn), "--out", str(tmp_path / "o"), "--no-report"]
    plain = runner.invoke(cli, args)
    verbose = runner.invoke(cli, [*args, "-v"])
    assert plain.exit_code == verbose.exit_code == 0
    line = "  loop body compiled, DART calls native\n"
    assert line not in plain.stdout and line in verbose.stdout


def test_validate_json_lists_each_file_with_its_errors(runner, tmp_path):
    text = open(PLANAR).read().replace("  dt: 1.0e-4", "  dt: 1.0e-4\n  colour: red")
    text = text.replace("../robots/planar2.urdf", str(SCENARIOS.parent / "robots/planar2.urdf"))
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    line = text.splitlines().index("  colour: red") + 1
    res = runner.invoke(cli, ["validate", "--schema-only", "--json", PLANAR, str(bad)])
    assert res.exit_code == 2
    ok, wrong = json.loads(res.stdout)
    assert ok == {"path": PLANAR, "ok": True, "errors": [], "warnings": []}
    assert wrong["path"] == str(bad) and wrong["ok"] is False
    (err,) = wrong["errors"]
    assert (err["file"], err["line"], err["col"], err["key"]) == (
        str(bad),
        line,
        3,
        "simulation.colour",
    )
    assert err["text"] in res.stderr and err["text"].startswith(f"{bad}:{line}:3: ")
    assert f"{PLANAR}: ok\n" in res.stderr  # the human text, off stdout


def test_validate_quiet_and_verbose(runner):
    quiet = runner.invoke(cli, ["-q", "validate", "--schema-only", PLANAR])
    assert quiet.exit_code == 0 and quiet.output == ""
    verbose = runner.invoke(cli, ["validate", "--schema-only", "-v", PLANAR])
    assert verbose.stdout == f"{PLANAR}: ok\n1 file(s) checked, 0 with errors\n"


def test_every_command_takes_quiet_verbose_and_debug_and_the_result_commands_json():
    with_json = set()
    for name, cmd in cli.commands.items():
        opts = {o for p in cmd.params for o in p.opts}
        assert {"-q", "--quiet", "-v", "--verbose", "--debug"} <= opts, name
        if "--json" in opts:
            with_json.add(name)
    assert {"run", "validate", "suite", "tune"} <= with_json


def test_every_command_and_option_has_help(runner):
    for name, cmd in cli.commands.items():
        assert cmd.help, name
        for p in cmd.params:
            if isinstance(p, __import__("click").Option):
                assert p.help, (name, p.name)
        res = runner.invoke(cli, [name, "--help"])
        assert res.exit_code == 0 and res.stdout.startswith(f"Usage: cli {name} "), name


# --------------------------------------------------------------------------- switches


def test_writer_and_dart_calls_options_set_their_switches_for_the_run_only(
    runner, tmp_path, planar_yaml, monkeypatch
):
    import rlfj.runner
    from rlfj.outputs.sinks.process import SinkProcess

    monkeypatch.setenv(SINK_PROCESS_ENV, "1")
    monkeypatch.delenv(NATIVE_DART_ENV, raising=False)
    seen = {}
    default_sinks = rlfj.runner.default_sinks

    def spy(out_dir, *args, **kwargs):
        sinks = default_sinks(out_dir, *args, **kwargs)
        seen["env"] = os.environ.get(SINK_PROCESS_ENV)
        seen["forked"] = any(isinstance(s, SinkProcess) for s in sinks)
        return sinks

    monkeypatch.setattr(rlfj.runner, "default_sinks", spy)
    scn = write_scenario(tmp_path, short(planar_yaml))
    args = ["run", str(scn), "--out", str(tmp_path / "o"), "--no-report", "--json"]
    res = runner.invoke(cli, [*args, "--writer", "inline", "--dart-calls", "dartpy"])
    assert res.exit_code == 0, res.output
    assert seen == {"env": "0", "forked": False}
    assert json.loads(res.stdout)["timing"]["dart_calls"] == "dartpy"
    assert os.environ[SINK_PROCESS_ENV] == "1" and NATIVE_DART_ENV not in os.environ
    res = runner.invoke(cli, args)
    assert json.loads(res.stdout)["timing"]["dart_calls"] == "native"


def test_suite_case_timeout_reaches_the_library(runner, monkeypatch, tmp_path):
    import rlfj.tools.suite

    got = {}

    def fake_run_suite(paths, **kwargs):
        got.update(kwargs)
        raise rlfj.errors.UsageError("stop here")

    monkeypatch.setattr(rlfj.tools.suite, "run_suite", fake_run_suite)
    res = runner.invoke(cli, ["suite", PLANAR, "--case-timeout", "12.5", "-q"])
    assert res.exit_code == 2 and res.stderr == "error: stop here\n"
    assert got["case_limit_s"] == 12.5
    (option,) = [p for p in cli.commands["suite"].params if p.name == "case_timeout"]
    assert CASE_TIMEOUT_ENV in option.help


def test_dask_executor_without_dask_says_how_to_install_it(runner, monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` fails
    message = (
        "error: --executor: the dask executor needs dask[distributed], which is not "
        "installed: pip install 'rlfj[dask]'\n"
    )
    res = runner.invoke(cli, ["suite", PLANAR, "--executor", "dask", "--out", str(tmp_path)])
    assert (res.exit_code, res.stderr) == (2, message)
    res = runner.invoke(cli, ["tune", PLANAR, "--executor", "dask", "--report-dir", str(tmp_path)])
    assert (res.exit_code, res.stderr) == (2, message)
    assert not (tmp_path / "suite.json").exists()


def test_shell_completion_script(runner):
    res = runner.invoke(cli, [], prog_name="rlfj", env={"_RLFJ_COMPLETE": "bash_source"})
    assert res.exit_code == 0
    assert "_rlfj_completion()" in res.stdout and "complete -o nosort -F _rlfj_completion rlfj" in (
        res.stdout
    )


@pytest.mark.slow  # two suites, each a worker pool and a report: ~10-30 s on 2 busy cores
def test_suite_json_prints_suite_json_and_quiet_hides_the_progress(runner, tmp_path, planar_yaml):
    scn = write_scenario(tmp_path, short(planar_yaml))
    out = tmp_path / "out"
    res = runner.invoke(cli, ["suite", str(scn), "--out", str(out), "-j", "1", "--json", "-q"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == json.loads((out / "suite.json").read_text())
    assert res.stderr == ""  # -q: neither the progress lines nor the table
    loud = runner.invoke(cli, ["suite", str(scn), "--out", str(out), "-j", "1", "--json"])
    assert json.loads(loud.stdout)["cases"][0]["name"] == "planar2_circle"
    assert "rlfj suite: 1 cases" in loud.stderr and f"wrote {out / 'suite.json'}" in loud.stderr
