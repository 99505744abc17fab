"""The local process pool: crash isolation, wall-clock limits, --resume, --shard, serial vs
parallel determinism, expect: fail, and the `rlfj suite` command with a baseline and JUnit."""

from __future__ import annotations

import io
import json
import os
import select
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import rlfj
from rlfj.cli import cli
from rlfj.controllers.base import Command, Controller
from rlfj.tools.suite import LocalExecutor, collect, run_cases, run_suite
from rlfj.tools.suite.progress import PlainProgress

from .conftest import ROOT, SCENARIOS

PLANAR = SCENARIOS / "planar2_circle.yaml"
SHORT = (
    "simulation: {duration: 0.3}\ncriteria:\n  - {name: tracking, type: error_ball, radius: 0.05}\n"
)


class SelfKillingController(Controller):
    """Kills its own process when built: a worker crash as a segfault would cause one."""

    def __init__(self, context):  # noqa: ARG002
        os.kill(os.getpid(), signal.SIGKILL)

    def reset(self, spec, rng): ...

    def update(self, t, measurement, reference): ...


class HangingController(Controller):
    """Never returns from its constructor: only the hard wall-clock limit stops it."""

    def __init__(self, context):  # noqa: ARG002
        time.sleep(600)

    def reset(self, spec, rng): ...

    def update(self, t, measurement, reference): ...


class SlowController(Controller):
    """Takes at least 1 ms per update and commands nothing: a run of 20 s at 10 kHz takes at
    least 200 s on any machine, so a 1 s budget always stops it."""

    def reset(self, spec, rng):  # noqa: ARG002
        self._u = np.zeros(len(self.context.joint_names))

    def update(self, t, measurement, reference):  # noqa: ARG002
        time.sleep(1e-3)
        return Command(self._u)


def scenario(dir_: Path, name: str, extra: str = "", short: str = SHORT) -> Path:
    p = dir_ / f"{name}.yaml"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(f"extends: {PLANAR}\nname: {name}\n{short}{extra}")
    return p


def plugin(cls: type) -> str:
    return f"controller: {{type: 'tests.test_suite_local:{cls.__name__}', rate: 10000.0}}\n"


def quiet() -> PlainProgress:
    return PlainProgress(open(os.devnull, "w"))  # noqa: SIM115


@pytest.mark.slow
def test_a_crash_a_hang_and_a_timeout_are_errors_and_the_others_finish(tmp_path):
    files = [
        scenario(tmp_path, "crash", plugin(SelfKillingController)),
        scenario(tmp_path, "hang", plugin(HangingController)),
        scenario(tmp_path, "slow", plugin(SlowController), short="simulation: {duration: 20.0}\n"),
        scenario(tmp_path, "fine"),
    ]
    cases = collect(files)
    limits = {"crash": 60.0, "hang": 0.5, "slow": 1.0, "fine": 60.0}
    ex = LocalExecutor(jobs=2, limit_s=lambda c: limits[c.name], report=False, grace_s=15.0)
    lines = io.StringIO()
    res = run_cases(
        cases, tmp_path / "out", ex, junit=tmp_path / "junit.xml", progress=PlainProgress(lines)
    )
    by = {r.name: r for r in res.results}
    assert by["fine"].ok and by["fine"].status == "passed"
    assert (by["crash"].status, by["crash"].error_kind) == ("error", "crash")
    assert "the worker crashed (killed by SIGKILL)" in by["crash"].message
    assert (by["hang"].status, by["hang"].error_kind) == ("error", "timeout")
    assert "wall-clock limit of 0.5 s (the worker was killed)" in by["hang"].message
    # the run itself stops at its budget: a valid summary with status timeout, counted an error
    assert by["slow"].status == "timeout" and by["slow"].error_kind == "timeout"
    assert json.loads((tmp_path / "out" / "slow" / "summary.json").read_text())["status"] == (
        "timeout"
    )
    assert not res.passed
    progress = lines.getvalue().splitlines()
    assert progress[0] == "rlfj suite: 4 cases" and len(progress) == 5
    assert any(line.startswith("[") and " ok    passed    fine (" in line for line in progress)
    assert any("crash (" in line and "killed by SIGKILL" in line for line in progress)
    errors = {
        tc.get("name"): tc.find("error") for tc in ET.parse(tmp_path / "junit.xml").iter("testcase")
    }
    assert list(errors) == ["crash", "hang", "slow", "fine"]
    assert [e is not None for e in errors.values()] == [True, True, True, False]


def frames_equal(a: Path, b: Path) -> bool:
    fa, fb = rlfj.read_run(a / "run.mcap"), rlfj.read_run(b / "run.mcap")
    return (
        list(fa.columns) == list(fb.columns)
        and np.array_equal(fa.to_numpy(), fb.to_numpy(), equal_nan=True)
        and np.array_equal(fa.index, fb.index)
    )


def messages(path: Path) -> list[tuple[str, int, bytes]]:
    """Every message of an MCAP log: topic, log time and the encoded bytes."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [
            (ch.topic, m.log_time, bytes(m.data))
            for _, ch, m in make_reader(f).iter_messages(log_time_order=True)
        ]


def finished(case_json: Path) -> bool:
    try:
        return json.loads(case_json.read_text())["status"] == "passed"
    except (OSError, ValueError, KeyError):
        return False


#: a serial suite that holds once its first case is done: the listener says so on stdout and
#: waits for ever (the coordinator calls it before it starts the next case), so that a kill
#: lands after the first case and before the second, however fast the machine
HELD_SUITE = """
import sys, threading
from rlfj.tools.suite import run_suite
from rlfj.tools.suite.progress import Progress

class Hold(Progress):
    def __call__(self, event, case, result):
        if event == "done":
            print("done", case.name, result.status, flush=True)
            threading.Event().wait()

run_suite([sys.argv[1]], out_dir=sys.argv[2], jobs=1, report=False, progress=Hold())
"""


def read_line(proc: subprocess.Popen, bound_s: float) -> str:
    """The next line ``proc`` writes on stdout, waiting at most ``bound_s`` for it."""
    ready, _, _ = select.select([proc.stdout], [], [], bound_s)
    assert ready, f"no line within {bound_s} s"
    return proc.stdout.readline()


@pytest.mark.slow
def test_resume_after_a_kill_and_serial_vs_parallel_give_the_same_results(tmp_path):
    sweep = scenario(
        tmp_path,
        "det",
        "sweep:\n  grid:\n    controller.gains.beta: [200, 2000]\n    simulation.seed: [1]\n",
    )
    parallel = run_suite([sweep], out_dir=tmp_path / "par", jobs=2, report=False, progress=quiet())
    assert parallel.passed and [r.name for r in parallel.results] == [
        "det-beta_200-seed_1",
        "det-beta_2000-seed_1",
    ]
    # a serial suite, killed once its first case is done (and before the second starts)
    ser = tmp_path / "ser"
    cmd = [sys.executable, "-c", HELD_SUITE, str(sweep), str(ser)]
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
    )
    try:
        assert read_line(proc, 180) == "done det-beta_200-seed_1 passed\n"
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(30)
        proc.stdout.close()
    assert finished(ser / "det-beta_200-seed_1" / "case.json")
    assert not (ser / "det-beta_2000-seed_1" / "case.json").exists()
    assert not (ser / "suite.json").exists()
    resumed = run_suite([sweep], out_dir=ser, jobs=1, resume=True, report=False, progress=quiet())
    assert [r.resumed for r in resumed.results] == [True, False]
    assert resumed.passed
    for a, b in zip(parallel.results, resumed.results, strict=True):
        assert (a.name, a.key, a.status) == (b.name, b.key, b.status)
        assert a.summary["metrics"] == b.summary["metrics"]
        assert a.summary["criteria"] == b.summary["criteria"]
        assert frames_equal(Path(a.out_dir), Path(b.out_dir))
        # byte-identical message data (the metadata holds wall times, so it is not compared)
        assert messages(Path(a.out_dir) / "run.mcap") == messages(Path(b.out_dir) / "run.mcap")
    # nothing left to do: a second resume runs nothing; a changed case (new key) runs again
    again = run_suite([sweep], out_dir=ser, jobs=1, resume=True, report=False, progress=quiet())
    assert all(r.resumed for r in again.results)
    shard = run_suite(
        [sweep], out_dir=ser, jobs=1, resume=True, shard="2/2", report=False, progress=quiet()
    )
    assert [(r.name, r.resumed) for r in shard.results] == [("det-beta_2000-seed_1", True)]


@pytest.mark.slow
def test_the_suite_command_with_a_baseline_junit_and_expect_fail(tmp_path):
    scenario(tmp_path / "s", "good")
    scenario(
        tmp_path / "s",
        "meant_to_fail",
        "expect: fail\ncriteria:\n  - {name: tracking, type: error_ball, radius: 1.0e-9}\n",
        short="simulation: {duration: 0.3}\n",
    )
    (tmp_path / "s" / "typo.yaml").write_text(
        f"extends: {PLANAR}\nname: typo\ncontroller: {{gains: {{betta: 1}}}}\n"
    )
    out, bl, junit = tmp_path / "out", tmp_path / "baseline.json", tmp_path / "junit.xml"
    runner = CliRunner()
    res = runner.invoke(
        cli,
        [
            "suite",
            str(tmp_path / "s"),
            "--out",
            str(out),
            "--jobs",
            "2",
            "--baseline",
            str(bl),
            "--update-baseline",
        ],
    )
    assert res.exit_code == 1, res.output  # the typo is an error
    assert "## rlfj suite: FAILED" in res.output
    assert "| good | ok | passed |" in res.output
    assert "| meant_to_fail | ok (expected fail) | failed |" in res.output
    assert "| typo | ERROR | error |" in res.output
    assert f"wrote {out / 'suite.json'} and {out / 'suite.md'}" in res.output
    for f in ("report.html", "run.mcap", "run.rrd", "summary.json", "case.json"):
        assert (out / "good" / f).exists()
    data = json.loads(bl.read_text())
    assert sorted(c["name"] for c in data["cases"].values()) == ["good", "meant_to_fail"]
    # the stored rms error of `good` was lower: now it regressed
    good_key = next(k for k, c in data["cases"].items() if c["name"] == "good")
    old = data["cases"][good_key]["metrics"]["rms_error"]
    data["cases"][good_key]["metrics"]["rms_error"] = old / 2
    bl.write_text(json.dumps(data))
    (tmp_path / "s" / "typo.yaml").unlink()
    res = runner.invoke(
        cli,
        [
            "suite",
            str(tmp_path / "s"),
            "--out",
            str(out),
            "--resume",
            "--baseline",
            str(bl),
            "--junit",
            str(junit),
        ],
    )
    assert res.exit_code == 1, res.output
    assert "| good | REGRESSED | passed |" in res.output
    md = (out / "suite.md").read_text()
    assert f"| good | rms_error | {old / 2:.4g} | {old:.4g} | +{old / 2:.4g} (+100.0%) |" in md
    suite = json.loads((out / "suite.json").read_text())
    assert suite["counts"] == {
        "total": 2,
        "ok": 1,
        "failed": 1,
        "errors": 0,
        "regressions": 1,
        "resumed": 2,
    }
    tc = {t.get("name"): t for t in ET.parse(junit).iter("testcase")}
    assert tc["good"].find("failure").get("message").startswith("regression rms_error: ")
    assert tc["meant_to_fail"].find("failure") is None
    # all good again once the baseline is back
    data["cases"][good_key]["metrics"]["rms_error"] = old
    bl.write_text(json.dumps(data))
    res = runner.invoke(
        cli, ["suite", str(tmp_path / "s"), "--out", str(out), "--resume", "--baseline", str(bl)]
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(cli, ["suite", str(tmp_path / "s"), "--shard", "0/2"])
    assert res.exit_code == 2 and "--shard: expected I/N" in res.output
    res = runner.invoke(cli, ["suite", str(tmp_path / "s"), "--update-baseline"])
    assert res.exit_code == 2 and "--update-baseline needs --baseline FILE" in res.output


def test_the_pool_server_starts_before_the_suite_machinery_is_imported():
    """`rlfj suite` starts the pool's fork server first, so that its imports overlap the loading
    of the scenarios: starting it imports neither the schema nor the simulator in this process,
    and the server it started is the one that then runs the case."""
    code = (
        "import sys\n"
        "from rlfj.tools.suite import pool\n"
        "pool.start()\n"
        "from multiprocessing import forkserver\n"
        "pid = forkserver._forkserver._forkserver_pid\n"
        "heavy = sorted(m for m in ('pydantic', 'numpy', 'numba', 'dartpy', 'rlfj.scenario')\n"
        "               if m in sys.modules)\n"
        "print(pid is not None, heavy)\n"
        "from rlfj.tools.suite import LocalExecutor, collect, run_cases\n"
        "import tempfile, pathlib\n"
        f"cases = collect([{str(PLANAR)!r}], ['simulation.duration=0.05', 'criteria=[]'])\n"
        "with tempfile.TemporaryDirectory() as d:\n"
        "    r = run_cases(cases, pathlib.Path(d), LocalExecutor(1), progress=None)\n"
        "print(forkserver._forkserver._forkserver_pid == pid, r.results[0].status)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    # started, and nothing heavy imported here; then the same server ran the case
    assert out.stdout.split("\n")[:2] == ["True []", "True passed"], out.stdout + out.stderr


def _gc_state(conn) -> None:
    import gc

    conn.send((gc.isenabled(), gc.get_freeze_count(), gc.get_stats()[2]["collections"]))


def test_the_pool_server_imports_without_collections_and_its_cases_collect():
    """The fork server imports the simulator with the garbage collector off (each full
    collection walked every object imported so far), freezes what it imported and turns the
    collector back on: a process it forks has it on, the imported heap frozen, and no full
    collection behind it."""
    from rlfj.tools.suite.pool import context

    ctx = context()
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_gc_state, args=(child,))
    proc.start()
    enabled, frozen, full = parent.recv()
    proc.join(60)
    assert enabled
    assert frozen > 100_000  # (numba, dartpy, rerun, pydantic: about a million objects)
    assert full == 0


def test_the_pool_starts_the_longest_cases_first_and_reports_in_the_suites_order(tmp_path):
    """Cases start by physics steps, most first (ties in the suite's order), so that a suite
    does not end on one long case while the other processes idle; the results keep the order
    the suite gave."""
    from rlfj.scenario.sweep import Case

    steps = {"a": ("0.02", "1.0e-4"), "b": ("0.06", "1.0e-4"), "c": ("0.02", "5.0e-5")}
    steps["d"] = steps["a"]
    cases = []
    for name, (duration, dt) in steps.items():
        scn = rlfj.load_scenario(
            PLANAR, [f"simulation.duration={duration}", f"simulation.dt={dt}", "criteria=[]"]
        )
        cases.append(Case(name, str(PLANAR), scn, name))
    started: list[str] = []

    def listen(event, case, result):
        if event == "start":
            started.append(case.name)

    results = LocalExecutor(1, report=False).run(cases, tmp_path, listen)
    assert started == ["b", "c", "a", "d"]  # 600, 400, 200, 200 steps
    suite = run_cases(cases, tmp_path / "again", LocalExecutor(2, report=False), progress=None)
    assert [r.name for r in suite.results] == ["a", "b", "c", "d"]
    assert all(r.status == "passed" for r in results.values())
