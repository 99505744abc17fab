"""The writer process (rlfj.outputs.sinks.process): the same files as sinks in the loop's
process, its errors reach the run, it is not forked where that is unsafe, and it leaves the
.part files when its parent dies."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from rlfj.errors import RlfjError
from rlfj.loop.record import Batch, Event, standard_layout
from rlfj.outputs.sinks.base import RunInfo, RunOutcome, Sink
from rlfj.outputs.sinks.process import SinkProcess, can_fork_writer
from tests.conftest import SCENARIOS
from tests.test_hardening import channels, leftovers, mcap_check, messages, rrd_verify

ROOT = Path(__file__).resolve().parent.parent
PLANAR = ROOT / "scenarios" / "planar2_circle.yaml"

RUN = """
import json, sys
from rlfj.runner import default_sinks, run_scenario
from rlfj.scenario.load import load_scenario
from rlfj.outputs.sinks.process import SinkProcess
out = sys.argv[1]
scn = load_scenario(sys.argv[2], ["simulation.duration=0.3"])
made = default_sinks(__import__("pathlib").Path(out))
kinds = [type(getattr(s, "sink", s)).__name__ for s in made]
res = run_scenario(scn, out)
print(json.dumps({"sinks": kinds, "status": res.status}))
"""


def _run(out: Path, process: bool) -> dict:
    env = {**os.environ, "RLFJ_SINK_PROCESS": "1" if process else "0"}
    res = subprocess.run(
        [sys.executable, "-c", RUN, str(out), str(PLANAR)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=ROOT,
    )
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_the_writer_process_writes_what_the_loops_process_would(tmp_path):
    a = _run(tmp_path / "process", process=True)
    b = _run(tmp_path / "inline", process=False)
    assert a["sinks"] == ["SinkProcess"]
    assert b["sinks"] == ["McapSink", "RerunSink", "ReportSink"]
    assert a["status"] == b["status"]  # (0.3 s is too short for the error-ball criterion)
    pa, pb = tmp_path / "process", tmp_path / "inline"
    assert messages(pa / "run.mcap") == messages(pb / "run.mcap")
    assert channels(pa / "run.mcap") == channels(pb / "run.mcap")
    mcap_check(pa / "run.mcap")
    rrd_verify(pa / "run.rrd")
    assert (pa / "report.html").is_file()  # rendered by the writer, from its stream
    page_a = (pa / "report.html").read_text().replace(str(pa), "RUN")
    assert page_a == (pb / "report.html").read_text().replace(str(pb), "RUN")
    assert json.loads((pa / "summary.json").read_text())["status"] == a["status"]
    assert leftovers(pa) == []


def _info(tmp_path: Path) -> RunInfo:
    layout = standard_layout(["j1"], ["x"], [])
    return RunInfo(
        "t", "name: t\n", "0" * 64, layout, tmp_path / "r.urdf", "<robot/>", {}, {}, [], 1.0, 1.0
    )


def _batch(layout, m: int = 5) -> Batch:
    return Batch(
        t=np.arange(m) * 0.1,
        data={g.name: np.full((m, g.width), 1.0) for g in layout.groups},
        pose_t=np.zeros(0),
        poses=np.zeros((0, 0, 7)),
    )


class Recording(Sink):
    """Writes what it is given as JSON at finish (in the writer process)."""

    preloaded_in: list[int] = []  # pids of the processes whose preload ran

    def __init__(self, path: Path, fail_on_write: bool = False):
        self.path, self.fail, self.seen = path, fail_on_write, []

    @classmethod
    def preload(cls) -> None:
        cls.preloaded_in.append(os.getpid())

    def start(self, info: RunInfo) -> None:
        self.seen.append(["start", info.scenario_name, self.preloaded_in])

    def flush(self) -> None:
        self.seen.append(["flush"])

    def write(self, batch: Batch) -> None:
        if self.fail:
            raise ValueError("disk full (a test)")
        self.seen.append(["write", batch.t.tolist(), batch.data["theta"][:, 0].tolist()])

    def finish(self, outcome: RunOutcome) -> None:
        self.seen.append(["finish", outcome.status])
        self.path.write_text(json.dumps(self.seen))


@pytest.mark.parametrize("slot_rows", [4096, 3], ids=["shared_slot", "larger_than_a_slot"])
def test_batches_and_the_outcome_reach_the_sinks_in_the_writer(tmp_path, monkeypatch, slot_rows):
    import rlfj.outputs.sinks.process as process

    monkeypatch.setattr(process, "SLOT_ROWS", slot_rows)  # 3: the 5-sample batch uses the pipe
    monkeypatch.setattr(process, "SEND_EVERY_S", 0.0)  # each batch sent as it comes
    info = _info(tmp_path)
    Recording.preloaded_in.clear()
    sp = SinkProcess([lambda: Recording(tmp_path / "seen.json")], (Recording,))
    sp.start(info)
    batch = _batch(info.layout)
    batch.data["theta"][:, 0] = [1.0, 2.0, 3.0, 4.0, 5.0]
    for _ in range(6):  # more batches than slots: each slot is freed and used again
        sp.write(batch)
    batch.data["theta"][:] = -1.0  # the loop reuses its block: the writer has its own copy
    sp.flush()
    sp.finish(RunOutcome("passed", True, {}))
    seen = json.loads((tmp_path / "seen.json").read_text())
    # the sink kind's preload ran here, before the fork: the writer inherited it
    assert seen[0] == ["start", "t", [os.getpid()]]
    for k in range(1, 7):
        assert seen[k] == ["write", [0.0, 0.1, 0.2, 0.30000000000000004, 0.4], [1, 2, 3, 4, 5]]
    assert seen[7:] == [["flush"], ["finish", "passed"]]


class RecordingEvents(Recording):
    def event(self, ev: Event) -> None:
        self.seen.append(["event", ev.name])


@pytest.mark.parametrize("slot_rows", [4096, 12], ids=["one_slot", "two_batches_a_slot"])
def test_the_samples_of_several_batches_go_in_one_message(tmp_path, monkeypatch, slot_rows):
    """Batches that come within SEND_EVERY_S of each other share a slot and a message (until
    the slot is full); an event goes after the samples before it, and flush and finish send
    what is held: the writer sees every sample, in order."""
    import rlfj.outputs.sinks.process as process

    monkeypatch.setattr(process, "SLOT_ROWS", slot_rows)
    monkeypatch.setattr(process, "SEND_EVERY_S", 3600.0)  # sent only when it must be
    info = _info(tmp_path)
    sp = SinkProcess([lambda: RecordingEvents(tmp_path / "seen.json")])
    sp.start(info)
    sent = []
    for k in range(7):
        batch = _batch(info.layout)
        batch.t[:] += k
        batch.data["theta"][:, 0] = 10 * k + np.arange(5)
        sent.append(batch.t.copy())
        sp.write(batch)
        if k == 2:
            sp.event(Event(float(batch.t[-1]), "fault", "kick", ""))
    sp.flush()
    sp.finish(RunOutcome("passed", True, {}))
    seen = json.loads((tmp_path / "seen.json").read_text())
    writes = [s for s in seen if s[0] == "write"]
    sizes = [len(w[1]) for w in writes]
    # one message for the three batches before the event and one for the four after it; with
    # room for two batches a slot, at most two batches a message
    assert sizes == ([15, 20] if slot_rows == 4096 else [10, 5, 10, 10])
    assert [s[0] for s in seen].index("event") == 1 + (1 if slot_rows == 4096 else 2)
    np.testing.assert_array_equal(np.concatenate([w[1] for w in writes]), np.concatenate(sent))
    theta = np.concatenate([w[2] for w in writes])
    np.testing.assert_array_equal(theta, (10 * np.arange(7)[:, None] + np.arange(5)).ravel())
    assert seen[-2:] == [["flush"], ["finish", "passed"]]


def test_a_batch_with_the_recorders_matrix_reaches_the_writer_whole(tmp_path):
    """A batch of the recorder (its matrix) goes over in one copy; the writer's batch has the
    same groups and the same matrix."""
    from rlfj.loop.record import Recorder, batch_matrix

    info = _info(tmp_path)
    rec = Recorder(info.layout, 8, 2)
    rec.matrix[:] = np.arange(rec.matrix.size, dtype=float).reshape(rec.matrix.shape)
    rec.t[:] = np.arange(8) * 0.1
    batch = rec.batch(2, 7, 0, 0)
    whole = batch_matrix(batch, info.layout)
    assert whole is batch.matrix and whole.shape == (5, rec.matrix.shape[1])
    np.testing.assert_array_equal(
        whole, np.concatenate([batch.data[g.name] for g in info.layout.groups], axis=1)
    )
    sp = SinkProcess([lambda: Recording(tmp_path / "seen.json")])
    sp.start(info)
    sp.write(batch)
    sp.finish(RunOutcome("passed", True, {}))
    seen = json.loads((tmp_path / "seen.json").read_text())
    assert seen[1] == ["write", rec.t[2:7].tolist(), rec.data["theta"][2:7, 0].tolist()]


def test_finished_writers_are_reaped(tmp_path):
    """finish returns when the files are final, without waiting for the writer to exit; the
    next start joins the writers that have exited."""

    import rlfj.outputs.sinks.process as process

    info = _info(tmp_path)
    procs = []
    for k in range(3):
        sp = SinkProcess([lambda k=k: Recording(tmp_path / f"seen{k}.json")])
        sp.start(info)
        procs.append(sp._proc)
        sp.finish(RunOutcome("passed", True, {}))
        if k < 2:  # the next start reaps this writer once it has exited: wait until it has
            procs[k].join(timeout=30)
    assert procs[0] not in process._exiting and procs[1] not in process._exiting
    assert procs[0].exitcode == 0 and procs[1].exitcode == 0
    procs[2].join(timeout=30)
    process._reap()
    assert process._exiting == []


def test_an_error_in_the_writer_fails_the_run_with_its_message(tmp_path):
    info = _info(tmp_path)
    sp = SinkProcess([lambda: Recording(tmp_path / "seen.json", fail_on_write=True)])
    sp.start(info)
    sp.write(_batch(info.layout))
    with pytest.raises(RlfjError, match="disk full"):
        sp.finish(RunOutcome("passed", True, {}))


def test_a_failing_sink_does_not_stop_the_other_from_finishing_its_file(tmp_path, monkeypatch):
    """The writer runs each sink in a worker of its own: one sink's error fails the run, and
    the other sink still gets every batch and finishes."""
    import rlfj.outputs.sinks.process as process

    monkeypatch.setattr(process, "SEND_EVERY_S", 0.0)  # each batch sent as it comes
    info = _info(tmp_path)
    sp = SinkProcess(
        [
            lambda: Recording(tmp_path / "bad.json", fail_on_write=True),
            lambda: Recording(tmp_path / "good.json"),
        ]
    )
    sp.start(info)
    for _ in range(6):  # more batches than slots: a slot is freed when both sinks are through
        sp.write(_batch(info.layout))
    with pytest.raises(RlfjError, match="disk full"):
        sp.finish(RunOutcome("passed", True, {}))
    seen = json.loads((tmp_path / "good.json").read_text())
    assert [k[0] for k in seen] == ["start"] + ["write"] * 6 + ["finish"]
    assert not (tmp_path / "bad.json").exists()


def test_no_writer_process_is_forked_from_a_thread(monkeypatch):
    monkeypatch.delenv("RLFJ_SINK_PROCESS", raising=False)
    seen = []
    th = threading.Thread(target=lambda: seen.append(can_fork_writer()))
    th.start()
    th.join()
    assert seen == [False]
    monkeypatch.setenv("RLFJ_SINK_PROCESS", "0")
    assert not can_fork_writer()


def test_the_writer_leaves_the_part_files_when_its_parent_goes(tmp_path):
    from rlfj.outputs.sinks.mcap_sink import McapSink

    info = _info(tmp_path)
    sp = SinkProcess([lambda: McapSink(tmp_path / "run.mcap")], (McapSink,))
    sp.start(info)
    sp.write(_batch(info.layout))
    assert sp._conn is not None
    sp._conn.close()  # as if the parent had died: the pipe closes
    sp._proc.join(timeout=30)
    assert sp._proc.exitcode == 1
    assert not (tmp_path / "run.mcap").exists()
    assert (tmp_path / "run.mcap.part").exists()


def test_a_writer_that_died_fails_the_next_write(tmp_path, monkeypatch):
    import rlfj.outputs.sinks.process as process

    monkeypatch.setattr(process, "SEND_EVERY_S", 0.0)  # each write sends (else the next send)
    info = _info(tmp_path)
    sp = SinkProcess([lambda: Recording(tmp_path / "seen.json")])
    sp.start(info)
    sp._proc.kill()
    sp._proc.join(timeout=30)
    with pytest.raises(RlfjError, match="writing the run's outputs failed: the writer process"):
        for _ in range(3):
            sp.write(_batch(info.layout))
    with pytest.raises(RlfjError, match="writing the run's outputs failed"):
        sp.finish(RunOutcome("passed", True, {}))


def test_the_record_is_not_inherited_by_the_writer_and_costs_no_copy_on_write():
    """Forked inside not_inherited, the child has no copy of the array's pages: the parent's
    writes to it afterwards fault no page in (a shared page is copied at its first write).
    After the block a fork inherits the array again, and the child reads it."""
    import resource

    from rlfj.outputs.sinks.process import not_inherited

    a = np.ones((4096, 1024))  # 32 MB, every page touched

    def faults_writing_after_fork(private: tuple) -> int:
        r, w = os.pipe()
        with not_inherited(private):
            pid = os.fork()
        if pid == 0:  # the child waits, holding whatever it inherited
            os.read(r, 1)
            os._exit(0)
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        a[:] = 2.0
        after = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        os.write(w, b"x")
        os.waitpid(pid, 0)
        return after - before

    shared = faults_writing_after_fork(())
    private = faults_writing_after_fork((a,))
    assert shared > 4000  # ~8192 pages copied on write
    assert private < shared / 8
    # the advice is undone: the next fork inherits the array, and its child reads it
    a[:] = 3.0
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.write(w, str(float(a.sum())).encode())
        os._exit(0)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0
    assert float(os.read(r, 64).decode()) == 3.0 * a.size


def _mark_preload(path: str) -> None:
    """A preload that says in which process it ran."""
    Path(path).write_text(str(os.getpid()))


@pytest.fixture
def no_writer_ahead(monkeypatch):
    """No writer waiting, and this process's first writer (as in ``rlfj run``: the preloads
    run in the writer; from a process's second writer on they run in the process itself). The
    test process may hold other tests' idle threads, which would keep fork_ahead from forking:
    it forks as from the single-threaded process it checks for (as SinkProcess.start does in
    the tests above)."""
    import rlfj.outputs.sinks.process as process

    process.discard_ahead()
    monkeypatch.setattr(process, "can_fork_writer", lambda: True)
    monkeypatch.setattr(process, "_started", [0])
    monkeypatch.setattr(process, "_preloaded", set())
    yield process
    process.discard_ahead()


def test_a_writer_forked_ahead_preloads_then_serves_the_next_run(
    tmp_path, no_writer_ahead, monkeypatch
):
    """fork_ahead starts the writer before the run exists: its preloads run there (not here),
    and the next SinkProcess takes that same process over and gets every batch and the
    outcome through its slots."""
    from functools import partial

    process = no_writer_ahead
    monkeypatch.setattr(process, "SEND_EVERY_S", 0.0)  # each batch sent as it comes
    marker = tmp_path / "preloaded"
    assert process.fork_ahead([partial(_mark_preload, str(marker))])
    ahead_pid = process._ahead[0].proc.pid
    assert process.fork_ahead([]) and process._ahead[0].proc.pid == ahead_pid  # one at a time
    info = _info(tmp_path)
    sp = SinkProcess([partial(Recording, tmp_path / "seen.json")])
    sp.start(info)
    assert sp._proc.pid == ahead_pid and process._ahead == []
    batch = _batch(info.layout)
    batch.data["theta"][:, 0] = [1.0, 2.0, 3.0, 4.0, 5.0]
    for _ in range(6):  # more batches than slots
        sp.write(batch)
    batch.data["theta"][:] = -1.0
    sp.flush()
    sp.finish(RunOutcome("passed", True, {}))
    seen = json.loads((tmp_path / "seen.json").read_text())
    assert seen[0][:2] == ["start", "t"]
    for k in range(1, 7):
        assert seen[k] == ["write", [0.0, 0.1, 0.2, 0.30000000000000004, 0.4], [1, 2, 3, 4, 5]]
    assert seen[7:] == [["flush"], ["finish", "passed"]]
    assert marker.read_text() == str(ahead_pid) != str(os.getpid())


def test_a_writer_ahead_that_cannot_take_the_sinks_is_ended(tmp_path, no_writer_ahead):
    """Sinks that cannot be sent to a process (a lambda) are written by a writer forked at the
    start, as before; the one forked ahead is ended."""
    process = no_writer_ahead
    assert process.fork_ahead()
    ahead = process._ahead[0].proc
    info = _info(tmp_path)
    sp = SinkProcess([lambda: Recording(tmp_path / "seen.json")])
    sp.start(info)
    assert sp._proc.pid != ahead.pid and not ahead.is_alive() and ahead.exitcode == 0
    sp.write(_batch(info.layout))
    sp.finish(RunOutcome("passed", True, {}))
    assert [k[0] for k in json.loads((tmp_path / "seen.json").read_text())] == [
        "start",
        "write",
        "finish",
    ]


class EnvRecording(Sink):
    """Writes, as it starts in the writer process, an environment variable and the folder."""

    def __init__(self, path: Path):
        self.path = path

    def start(self, info: RunInfo) -> None:
        self.path.write_text(json.dumps([os.environ.get("RLFJ_TEST_WRITER_ENV"), os.getcwd()]))

    def write(self, batch: Batch) -> None:
        pass

    def finish(self, outcome: RunOutcome) -> None:
        pass


@pytest.mark.parametrize("change", ["environment", "folder"])
def test_a_writer_ahead_is_not_given_a_run_whose_environment_changed(
    tmp_path, no_writer_ahead, monkeypatch, change
):
    """A writer forked ahead holds the environment and the folder of when it was forked (the
    package paths its meshes are found by, the folder relative paths start from): a run
    started after either changed gets a writer forked then, which sees the new ones; the stale
    one is ended."""
    from functools import partial

    process = no_writer_ahead
    monkeypatch.setenv("RLFJ_TEST_WRITER_ENV", "before")
    assert process.fork_ahead()
    ahead = process._ahead[0].proc
    if change == "environment":
        monkeypatch.setenv("RLFJ_TEST_WRITER_ENV", "after")
    else:
        (tmp_path / "elsewhere").mkdir()
        monkeypatch.chdir(tmp_path / "elsewhere")
    sp = SinkProcess([partial(EnvRecording, tmp_path / "env.json")])
    sp.start(_info(tmp_path))
    sp.finish(RunOutcome("passed", True, {}))
    assert sp._proc.pid != ahead.pid and process._ahead == []
    ahead.join(10)
    assert not ahead.is_alive()
    assert json.loads((tmp_path / "env.json").read_text()) == [
        "after" if change == "environment" else "before",
        os.getcwd(),
    ]


def test_a_run_that_fails_before_its_loop_leaves_no_writer_waiting(tmp_path, no_writer_ahead):
    """The writer a run forks ahead is that run's: when the run fails before its sinks start
    (here its task frame is no link of the arm), the writer is ended, not left to a later run
    with this one's environment."""
    from rlfj.errors import ScenarioError
    from rlfj.runner import run_scenario
    from rlfj.scenario.load import load_scenario

    process = no_writer_ahead
    scn = load_scenario(SCENARIOS / "planar2_circle.yaml", ["task.frame=nope"])
    with pytest.raises(ScenarioError, match="unknown link 'nope'"):
        run_scenario(scn, tmp_path / "run")
    assert process._ahead == []


def test_a_writer_ahead_no_run_took_ends_with_its_process():
    """A process that forked a writer ahead and exits without a run (a scenario error, exit
    2) exits at once, and so does its writer."""
    code = (
        "from rlfj.outputs.sinks import process\n"
        "assert process.fork_ahead()\n"
        "print(process._ahead[0].proc.pid, flush=True)\n"
        "raise SystemExit(2)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    pid = int(res.stdout.split()[0])
    with pytest.raises(ProcessLookupError):  # reaped by its parent before that exited
        os.kill(pid, 0)


def test_only_the_samples_a_stream_keeps_go_to_the_writer_and_each_stream_gets_its_own(
    tmp_path,
):
    """Streams thinned to every 6th and every 4th sample: the writer is sent every 2nd (their
    gcd) and each stream still gets exactly its samples, across batches of odd lengths."""
    from functools import partial

    from rlfj.outputs.sinks.decimate import Stream

    info = _info(tmp_path)
    streams = [
        Stream(partial(Recording, tmp_path / "six.json"), every=6),
        Stream(partial(Recording, tmp_path / "four.json"), every=4),
    ]
    sp = SinkProcess(streams)
    assert sp._stride == 2
    sp.start(info)
    n = 0
    for m in (5, 7, 3, 9, 1, 11):
        batch = _batch(info.layout, m)
        batch.t[:] = np.arange(n, n + m, dtype=float)
        batch.data["theta"][:, 0] = np.arange(n, n + m) * 10.0
        sp.write(batch)
        n += m
    sp.finish(RunOutcome("passed", True, {}))
    for name, every in (("six", 6), ("four", 4)):
        seen = json.loads((tmp_path / f"{name}.json").read_text())
        got_t = [v for s in seen if s[0] == "write" for v in s[1]]
        got_theta = [v for s in seen if s[0] == "write" for v in s[2]]
        want = np.arange(n)[np.arange(n) % every == 0]
        assert got_t == want.astype(float).tolist()
        assert got_theta == (want * 10.0).tolist()


def test_rlfj_run_forks_its_writer_before_it_builds_and_the_run_takes_it(
    tmp_path, monkeypatch, no_writer_ahead
):
    """`rlfj run` forks the writer as the command starts (before the scenario is loaded and the
    model built), and the run's sinks are written by that process."""
    from click.testing import CliRunner

    import rlfj.runner as runner
    from rlfj.cli import cli

    process = no_writer_ahead
    order: list[str] = []
    real_fork, real_take, real_build = process.fork_ahead, process._take_ahead, runner.build

    def fork_ahead(preloads=()):
        order.append("fork")
        return real_fork(preloads)

    def take(factories, width):
        got = real_take(factories, width)
        order.append("taken" if got is not None else "not taken")
        return got

    def build(scn):
        order.append("build")
        return real_build(scn)

    monkeypatch.setattr(process, "fork_ahead", fork_ahead)
    monkeypatch.setattr(process, "_take_ahead", take)
    import rlfj.scenario.single as single

    real_single = single.single_scenario

    def load(*args, **kwargs):
        order.append("load")
        return real_single(*args, **kwargs)

    monkeypatch.setattr(runner, "build", build)
    monkeypatch.setattr(single, "single_scenario", load)
    out = tmp_path / "run"
    res = CliRunner().invoke(
        cli, ["run", str(PLANAR), "--out", str(out), "--set", "simulation.duration=0.05", "-q"]
    )
    assert res.exit_code in (0, 1), res.output
    assert order[:2] == ["fork", "load"], order  # forked before the scenario is even read
    assert order.index("build") < order.index("taken"), order
    assert "not taken" not in order
    assert {p.name for p in out.iterdir()} >= {"run.mcap", "run.rrd", "report.html"}


def test_a_writer_forked_ahead_does_not_share_the_next_runs_record(tmp_path, no_writer_ahead):
    """In a warm process the next run's record is the matrix the last run left in the pool;
    a writer forked ahead of that run is forked without its pages, so the loop's writes to it
    copy nothing (each shared page written would be a copy-on-write fault: the whole record
    of a demo run, 55 MB, 40 ms of its loop), and a forked child never reuses it."""
    import resource

    from rlfj.loop.record import pooled_matrices
    from rlfj.runner import run_scenario
    from rlfj.scenario.load import load_scenario

    process = no_writer_ahead
    scn = load_scenario(SCENARIOS / "planar2_circle.yaml")
    run_scenario(scn, tmp_path / "first", report=False, overrides=["simulation.duration=2.0"])
    (matrix,) = pooled_matrices()
    pages = matrix.nbytes // 4096
    assert pages > 1000
    assert process.fork_ahead([])
    try:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        matrix[:] = 1.0  # every page of it written, as the loop does
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    finally:
        process.discard_ahead()
    assert faults < pages // 10, (faults, pages)
    pid = os.fork()
    if pid == 0:  # a forked child forgets the pool (it may not even map it)
        os._exit(0 if pooled_matrices() == [] else 1)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0
    assert pooled_matrices()[0] is matrix
