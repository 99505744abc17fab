"""rlfj's background server (rlfj.tools.server): a served command is the command a fresh
process runs (its output, exit code, files, folder, environment), signals reach it as they
would, a client that dies stops its run, and an installation that changed is not served."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from rlfj.tools.server import client as server

from .conftest import SCENARIOS
from .test_hardening import RLFJ, signals_at_their_defaults, wait_for

PLANAR = SCENARIOS / "planar2_circle.yaml"
#: a guard against a hang, never a timed assertion
GUARD_S = 180.0


def rlfj(args: list[str], env: dict[str, str], cwd: Path, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(RLFJ), *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=GUARD_S, **kw
    )


def status(env: dict[str, str], cwd: Path) -> list[dict]:
    res = rlfj(["server", "status", "--json"], env, cwd)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def served(env: dict[str, str], cwd: Path) -> int:
    return sum(s["served"] for s in status(env, cwd))


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def wait_gone(pid: int) -> None:
    deadline = time.monotonic() + GUARD_S
    while not gone(pid):
        assert time.monotonic() < deadline, f"process {pid} still runs"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def up(tmp_path_factory):
    """A server in a folder of its own (stray servers a test starts there exit after 60 s
    idle); stopped, and waited for, at the end."""
    where = tmp_path_factory.mktemp("srv") / "sockets"
    env = {
        **os.environ,
        server.SERVER_ENV: "1",
        server.DIR_ENV: str(where),
        server.IDLE_ENV: "60",
    }
    cwd = tmp_path_factory.mktemp("cwd")
    res = rlfj(["server", "start", "--json"], env, cwd)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    yield env, cwd, info
    rlfj(["server", "stop"], env, cwd)
    wait_gone(info["pid"])


def timing_free(lines: str) -> list[str]:
    return [line for line in lines.splitlines() if " simulated in " not in line]


def test_a_served_run_is_the_run_of_a_fresh_process(up, tmp_path):
    env, _, info = up
    before = served(env, tmp_path)
    # 1 s: too short for the error ball's window, so the run fails (exit 1) both ways
    args = ["run", str(PLANAR), "--set", "simulation.duration=1.0", "--json", "--out", "run"]
    (tmp_path / "served").mkdir()
    (tmp_path / "own").mkdir()
    a = rlfj(args, env, tmp_path / "served")  # --out relative to the client's folder
    assert served(env, tmp_path) == before + 1
    b = rlfj(args, {**env, server.SERVER_ENV: "0"}, tmp_path / "own")
    assert served(env, tmp_path) == before + 1
    assert a.returncode == b.returncode == 1, a.stderr + b.stderr
    assert timing_free(a.stderr) == timing_free(b.stderr)
    sa, sb = json.loads(a.stdout), json.loads(b.stdout)
    for s in (sa, sb):
        s.pop("timing")
        s.pop("out_dir", None)
    assert sa == sb
    names = sorted(p.name for p in (tmp_path / "served/run").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "own/run").iterdir())
    assert "run.mcap" in names and "summary.json" in names
    assert status(env, tmp_path)[0]["pid"] == info["pid"]


def test_a_served_bad_scenario_says_where_and_exits_2(up, tmp_path):
    env, _, _ = up
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: {urdf: nowhere.urdf}\nfoo: 1\n")
    before = served(env, tmp_path)
    a = rlfj(["run", "bad.yaml"], env, tmp_path)
    assert served(env, tmp_path) == before + 1
    b = rlfj(["run", "bad.yaml"], {**env, server.SERVER_ENV: "0"}, tmp_path)
    assert a.returncode == b.returncode == 2
    assert a.stderr == b.stderr and "bad.yaml:2:1: foo: unknown key 'foo'" in a.stderr
    assert "Traceback" not in a.stderr


def test_no_server_and_its_switch_run_in_their_own_process(up, tmp_path):
    env, _, _ = up
    before = served(env, tmp_path)
    args = ["validate", "--schema-only", str(PLANAR)]
    assert rlfj([*args, "--no-server"], env, tmp_path).returncode == 0
    assert rlfj(args, {**env, server.SERVER_ENV: "0"}, tmp_path).returncode == 0
    assert served(env, tmp_path) == before
    assert rlfj(args, env, tmp_path).returncode == 0  # validate uses a server that is up
    assert served(env, tmp_path) == before + 1


def long_run(
    env: dict[str, str], cwd: Path, out: Path, preexec, session: bool = True
) -> subprocess.Popen:
    return subprocess.Popen(
        [
            *(str(RLFJ), "run", str(PLANAR), "--out", str(out)),
            *("--set", "simulation.duration=60"),
            *("--set", "outputs.mcap.rate_hz=null"),
        ],
        env=env,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=session,
        preexec_fn=preexec,
    )


@contextlib.contextmanager
def writing(proc: subprocess.Popen, out: Path, kill=None):
    """Once ``proc``'s run writes its files; ``proc`` is killed (``kill``, else SIGKILL) if it is
    still alive after the block."""
    try:
        wait_for((out / "run.mcap.part").exists, proc, "run.mcap.part")
        yield
    finally:
        if proc.poll() is None:
            (kill or subprocess.Popen.kill)(proc)
            proc.wait()


def test_ctrl_c_stops_a_served_run_with_complete_files(up, tmp_path):
    env, cwd, _ = up
    out = tmp_path / "run"
    proc = long_run(env, cwd, out, signals_at_their_defaults)
    with writing(proc, out, lambda p: os.killpg(p.pid, signal.SIGKILL)):
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the terminal signals the client's group
        stdout, stderr = proc.communicate(timeout=GUARD_S)
    assert proc.returncode == 1, stderr
    assert "INTERRUPTED" in stdout and "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert summary["timing"]["sim_time_s"] < 60
    assert not any(p.name.endswith(".part") for p in out.iterdir())


def test_an_ignored_sigint_stays_ignored_in_a_served_run(up, tmp_path):
    """A background job (or nohup) ignores SIGINT; so does its command's process."""
    env, cwd, _ = up
    out = tmp_path / "run"

    def ignore_sigint() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    proc = long_run(env, cwd, out, ignore_sigint)
    with writing(proc, out):
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=GUARD_S)
    assert proc.returncode == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "passed" and summary["timing"]["sim_time_s"] == 60


def test_a_client_that_dies_has_its_run_stopped(up, tmp_path):
    env, cwd, _ = up
    out = tmp_path / "run"
    proc = long_run(env, cwd, out, signals_at_their_defaults)
    with writing(proc, out):
        proc.kill()  # SIGKILL: nothing of the client's own runs
        proc.wait()
        summary = out / "summary.json"
        deadline = time.monotonic() + GUARD_S
        while not summary.exists() or any(s["running"] for s in status(env, cwd)):
            assert time.monotonic() < deadline, "the run went on after its client died"
            time.sleep(0.05)
    assert json.loads(summary.read_text())["status"] == "interrupted"


def test_what_a_server_serves_is_keyed(monkeypatch):
    key = server.server_key()
    assert server.server_key() == key
    monkeypatch.setenv("RLFJ_SERVER_IDLE_S", "5")  # the server's own switches are not keyed
    monkeypatch.setenv("RLFJ_DEBUG", "1")
    assert server.server_key() == key
    monkeypatch.setenv("NUMBA_OPT", "1")  # read when numba is imported: a server of its own
    other = server.server_key()
    assert other != key
    monkeypatch.setenv("PYTHONPATH", "/nowhere")
    assert server.server_key() not in (key, other)
    third = server.server_key()
    monkeypatch.setenv("TMPDIR", "/nowhere")  # where a process finds its temporary folder
    assert server.server_key() != third
    assert server.command_of(["-q", "run", "x.yaml"]) == "run"
    assert server.command_of(["--help"]) is None


def test_a_changed_environment_is_not_served(up, tmp_path):
    env, _, _ = up
    before = served(env, tmp_path)
    res = rlfj(
        ["run", str(PLANAR), "--outputs", "none", "--set", "simulation.duration=0.2"],
        {**env, "NUMBA_OPT": "3"},  # numba's default, but set: another server's key
        tmp_path,
    )
    assert res.returncode == 1 and "FAILED" in res.stdout, res.stderr  # 0.2 s: too short
    assert served(env, tmp_path) == before
    assert "started a background server" in res.stderr  # for that environment
    deadline = time.monotonic() + GUARD_S  # that one up, then stopped
    while len(status(env, tmp_path)) < 2:
        assert time.monotonic() < deadline, "no second server"
        time.sleep(0.05)
    (other,) = [s for s in status(env, tmp_path) if s["pid"] != up[2]["pid"]]
    assert server.request(Path(other["socket"]), "stop") is not None
    wait_gone(other["pid"])


def test_a_server_exits_when_idle(tmp_path):
    where = tmp_path / "sockets"
    env = {
        **os.environ,
        server.SERVER_ENV: "1",
        server.DIR_ENV: str(where),
        server.IDLE_ENV: "1",
    }
    res = rlfj(["server", "start", "--json"], env, tmp_path)
    assert res.returncode == 0, res.stderr
    pid = json.loads(res.stdout)["pid"]
    wait_gone(pid)
    assert not list(where.glob("*.sock"))  # its socket went with it


def test_a_folder_others_may_enter_is_not_used(tmp_path, monkeypatch):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    monkeypatch.setenv(server.DIR_ENV, str(shared))
    assert server.socket_dir() is None
    monkeypatch.setenv(server.SERVER_ENV, "1")
    assert server.run_served(["run", str(PLANAR)]) is None  # runs in its own process
    assert not list(shared.iterdir())


def children_of(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


def state_of(pid: int) -> str:
    return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]


def test_ctrl_z_stops_the_served_run_and_fg_continues_it(up, tmp_path):
    env, cwd, info = up
    out = tmp_path / "run"

    def job() -> None:
        """A job of this session (its own process group, as a shell makes one): a stop
        signal stops it (in a session of its own, an orphaned group, it would be ignored)."""
        signals_at_their_defaults()
        os.setpgrp()

    proc = long_run(env, cwd, out, job, session=False)
    with writing(proc, out):
        (child,) = children_of(info["pid"])
        proc.send_signal(signal.SIGTSTP)  # Ctrl-Z
        deadline = time.monotonic() + GUARD_S
        while state_of(child) != "T" or state_of(proc.pid) != "T":
            assert time.monotonic() < deadline, "the served run did not stop"
            time.sleep(0.02)
        proc.send_signal(signal.SIGCONT)  # fg
        stdout, stderr = proc.communicate(timeout=GUARD_S)
    assert proc.returncode == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "passed" and summary["timing"]["sim_time_s"] == 60
