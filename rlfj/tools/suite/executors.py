"""Run a suite's cases: a local process pool or a Dask distributed cluster.

Both run :func:`run_case` for each case: the scenario runs in the case's own folder and leaves
``summary.json``, the run's logs and report, and ``case.json`` (the case's name, key, status and
summary; ``running`` and the worker while it runs), written atomically. ``case.json`` is
what ``--resume`` reads: a case whose ``case.json`` has the same key and a finished status is not
run again.

- :class:`LocalExecutor`: at most ``jobs`` worker processes, one per case, forked from a server
  that has imported the simulator once (:mod:`rlfj.tools.suite.pool`). A worker that dies (a
  crash, a signal) or overruns the case's wall-clock limit makes that case an ``error``; the
  others go on.
- :class:`DaskExecutor`: one task per case on a cluster (``tcp://host:port``, or a LocalCluster
  of ``jobs`` workers). Workers write artifacts to the same folders (a shared filesystem) and
  ship ``case.json`` back; the scheduler re-runs the tasks of a worker that is lost.
"""

from __future__ import annotations

import gc
import json
import os
import signal
import socket
import sys
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rlfj.errors import UsageError
from rlfj.outputs.jsonio import write_json_atomic
from rlfj.tools.suite.expansion import Case
from rlfj.verdicts.outcome import NO_VERDICT, ErrorKind, RunSummary, Status

__all__ = [
    "CaseResult",
    "DaskExecutor",
    "Executor",
    "LocalExecutor",
    "bad_case_result",
    "default_case_limit_s",
    "load_done",
    "run_case",
]

#: statuses of a case that finished: ``--resume`` keeps these, re-runs the rest
FINISHED = (Status.PASSED, Status.FAILED, Status.DIVERGED, Status.TIMEOUT)
CASE_FILE = "case.json"


@dataclass
class CaseResult:
    """What a suite knows about one case after it ran (or could not)."""

    name: str
    key: str
    source: str
    status: str  # a Status: one of RUN_STATUSES, or error
    ok: bool  # the expected outcome (after baselines: and no regression)
    message: str = ""
    summary: dict[str, Any] | None = None
    values: dict[str, Any] = field(default_factory=dict)
    wall_time_s: float = 0.0
    out_dir: str | None = None
    worker: str = ""
    resumed: bool = False
    error_kind: str = ""  # an ErrorKind
    regressions: list[dict[str, Any]] = field(default_factory=list)
    baseline: str = ""  # compared | new | "" (no baseline)

    @property
    def is_error(self) -> bool:
        """The case could not give a verdict: a crash, a bad scenario, over its time limit."""
        return self.status in NO_VERDICT

    @property
    def run_summary(self) -> RunSummary:
        """The run's summary, typed (every key at its default when the case has none)."""
        return RunSummary.from_dict(self.summary or {})

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


Listener = Callable[[str, Case, "CaseResult | None"], None]  # ("start"|"done", case, result)


def default_case_limit_s(case: Case) -> float:
    """The per-case wall-clock limit when none is given: 60 s + 40x the simulated duration
    (``RLFJ_CASE_TIMEOUT_S`` in the environment overrides it)."""
    env = os.environ.get("RLFJ_CASE_TIMEOUT_S")
    if env:
        return float(env)
    duration = case.scenario.spec.simulation.duration if case.scenario is not None else 0.0
    return 60.0 + 40.0 * duration


def expected_steps(case: Case) -> float:
    """The case's physics steps (simulated duration / dt): what its run costs, to a factor of
    the arm's size (0 for a case without a scenario)."""
    if case.scenario is None:
        return 0.0
    sim = case.scenario.spec.simulation
    return sim.duration / sim.dt


def case_limit_s(case: Case, limit_s: float | Callable[[Case], float] | None) -> float:
    """The wall-clock limit of ``case``: ``limit_s`` (a number or a function of the case; None:
    :func:`default_case_limit_s`), or the scenario's own ``simulation.wall_timeout`` if lower."""
    if limit_s is None:
        limit = default_case_limit_s(case)
    else:
        limit = limit_s(case) if callable(limit_s) else float(limit_s)
    own = getattr(case.scenario.spec.simulation, "wall_timeout", None) if case.scenario else None
    return min(limit, float(own)) if own else limit


# --------------------------------------------------------------------------- one case


def run_case(
    case: Case, case_dir: str | Path, limit_s: float | None, report: bool = True
) -> dict[str, Any]:
    """Run one case into ``case_dir`` and return (and write) its ``case.json`` record."""
    from rlfj.runner import run_scenario

    out = Path(case_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    record: dict[str, Any] = {
        "name": case.name,
        "key": case.key,
        "source": case.source,
        "values": case.values,
        "worker": _worker_name(),
    }
    assert case.scenario is not None
    write_json_atomic(out / CASE_FILE, {**record, "status": Status.RUNNING})  # who runs it, for now
    try:
        result = run_scenario(case.scenario, out, wall_budget_s=limit_s, report=report)
        record.update(status=result.status, message=result.message, summary=result.summary)
    except Exception as exc:  # noqa: BLE001 - a case's failure must not end the suite
        from rlfj.errors import ScenarioError

        kind = ErrorKind.BAD_SCENARIO if isinstance(exc, ScenarioError) else ErrorKind.EXCEPTION
        record.update(
            status=Status.ERROR,
            error_kind=kind,
            summary=None,
            message=str(exc) if kind == ErrorKind.BAD_SCENARIO else f"{type(exc).__name__}: {exc}",
        )
    record["wall_time_s"] = time.perf_counter() - t0
    write_json_atomic(out / CASE_FILE, record)
    return record


def _worker_name() -> str:
    """The Dask worker's address in a Dask worker (which has imported distributed: importing
    it elsewhere costs a local case a fifth of a second), else host:pid."""
    if "distributed" in sys.modules:
        try:
            from distributed import get_worker

            return get_worker().address
        except (ImportError, ValueError):
            pass
    return f"{socket.gethostname()}:{os.getpid()}"


def result_from_record(case: Case, record: dict[str, Any], out_dir: Path) -> CaseResult:
    """A :class:`CaseResult` from a ``case.json`` record; a timeout counts as an error."""
    status = Status.of(record.get("status", Status.ERROR))
    summary = record.get("summary")
    kind = record.get("error_kind", "")
    message = record.get("message", "") or ""
    if status == Status.TIMEOUT:
        kind = kind or ErrorKind.TIMEOUT
        message = message or "exceeded the per-case wall-clock limit"
    if status == Status.INTERRUPTED:
        kind = kind or ErrorKind.INTERRUPTED
    ok = summary is not None and RunSummary.from_dict(summary).met and status not in NO_VERDICT
    return CaseResult(
        name=case.name,
        key=case.key,
        source=case.source,
        status=status,
        ok=ok,
        message=message,
        summary=summary,
        values=case.values,
        wall_time_s=float(record.get("wall_time_s", 0.0)),
        out_dir=str(out_dir),
        worker=str(record.get("worker", "")),
        error_kind=kind,
    )


def bad_case_result(case: Case) -> CaseResult:
    message = "\n".join(e.format() for e in case.errors) or "the scenario could not be loaded"
    return CaseResult(
        case.name,
        "",
        case.source,
        Status.ERROR,
        False,
        message,
        None,
        case.values,
        error_kind=ErrorKind.BAD_SCENARIO,
    )


def error_result(case: Case, out_dir: Path, kind: str, message: str, wall: float) -> CaseResult:
    return CaseResult(
        case.name,
        case.key,
        case.source,
        Status.ERROR,
        False,
        message,
        None,
        case.values,
        wall,
        str(out_dir),
        error_kind=kind,
    )


def load_done(case: Case, out_dir: Path) -> CaseResult | None:
    """The finished result of ``case`` in ``out_dir`` if it has the same key (for --resume)."""
    try:
        record = json.loads((out_dir / CASE_FILE).read_text())
    except (OSError, ValueError):
        return None
    if record.get("key") != case.key or record.get("status") not in FINISHED:
        return None
    res = result_from_record(case, record, out_dir)
    res.resumed = True
    return res


# --------------------------------------------------------------------------- executors


class Executor(ABC):
    """Runs cases that are ready (loaded, not resumed) and reports each as it starts and ends."""

    @abstractmethod
    def run(
        self, cases: Sequence[Case], out_root: Path, listener: Listener
    ) -> dict[str, CaseResult]: ...


class LocalExecutor(Executor):
    """A pool of ``jobs`` processes on this machine, one process per case, the cases with the
    most physics steps first (:func:`expected_steps`)."""

    def __init__(
        self,
        jobs: int | None = None,
        limit_s: float | Callable[[Case], float] | None = None,
        report: bool = True,
        grace_s: float = 30.0,
    ):
        self.jobs = max(1, jobs or os.cpu_count() or 1)
        self.limit_s = limit_s
        self.report = report
        self.grace_s = grace_s

    def _limit(self, case: Case) -> float:
        return case_limit_s(case, self.limit_s)

    def run(
        self, cases: Sequence[Case], out_root: Path, listener: Listener
    ) -> dict[str, CaseResult]:
        from multiprocessing.connection import wait

        from rlfj.tools.suite.pool import context

        ctx = context()
        # the longest first, so that the last cases to end are short ones and no process waits
        # long for another's (the results keep the suite's order; ties keep it too)
        todo = sorted(cases, key=expected_steps, reverse=True)
        running: dict[int, tuple[Any, Case, float, float]] = {}  # sentinel -> (proc, case, ...)
        results: dict[str, CaseResult] = {}
        try:
            while todo or running:
                while todo and len(running) < self.jobs:
                    case = todo.pop(0)
                    limit = self._limit(case)
                    case_dir = out_root / case.name
                    case_dir.mkdir(parents=True, exist_ok=True)
                    (case_dir / CASE_FILE).unlink(missing_ok=True)
                    proc = ctx.Process(
                        target=_process_main,
                        args=(case, str(case_dir), limit, self.report),
                        name=f"rlfj-case-{case.name}",
                    )
                    proc.start()
                    running[proc.sentinel] = (proc, case, time.monotonic(), limit)
                    listener("start", case, None)
                now = time.monotonic()
                deadline = min(t0 + lim + self.grace_s for _, _, t0, lim in running.values())
                ready = wait(list(running), timeout=max(0.05, deadline - now))
                now = time.monotonic()
                for sentinel in list(running):
                    proc, case, t0, limit = running[sentinel]
                    if sentinel not in ready and now < t0 + limit + self.grace_s:
                        continue
                    if sentinel not in ready:  # hung past its budget: kill it
                        proc.kill()
                    proc.join()
                    del running[sentinel]
                    res = self._collect(
                        case,
                        out_root / case.name,
                        proc.exitcode,
                        now - t0,
                        limit,
                        sentinel not in ready,
                    )
                    results[case.name] = res
                    listener("done", case, res)
        finally:
            for proc, _, _, _ in running.values():  # Ctrl-C: stop the workers, keep the rest
                proc.terminate()
            for proc, _, _, _ in running.values():
                proc.join(5)
                if proc.is_alive():
                    proc.kill()
        return results

    def _collect(
        self,
        case: Case,
        case_dir: Path,
        exitcode: int | None,
        wall: float,
        limit: float,
        killed: bool,
    ) -> CaseResult:
        try:
            record = json.loads((case_dir / CASE_FILE).read_text())
        except (OSError, ValueError):
            record = None
        if (
            record is not None
            and record.get("key") == case.key
            and record.get("status") != Status.RUNNING
        ):
            return result_from_record(case, record, case_dir)
        if killed:
            return error_result(
                case,
                case_dir,
                ErrorKind.TIMEOUT,
                f"exceeded the per-case wall-clock limit of {limit:g} s (the worker was killed)",
                wall,
            )
        return error_result(
            case, case_dir, ErrorKind.CRASH, f"the worker crashed ({_exit_text(exitcode)})", wall
        )


def _exit_text(code: int | None) -> str:
    if code is None:
        return "no exit code"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def _process_main(case: Case, case_dir: str, limit_s: float, report: bool) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the coordinator, which stops us
    gc.enable()  # (the fork server's warm-up turns it back on; were that import to fail, not)
    run_case(case, case_dir, limit_s, report)


def require_dask() -> None:
    """Raise a :class:`~rlfj.errors.UsageError` that says how to install dask when
    ``distributed`` cannot be imported (dask is the ``rlfj[dask]`` extra)."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise UsageError(
            "the dask executor needs dask[distributed], which is not installed: "
            "pip install 'rlfj[dask]'",
            option="executor",
        ) from None


class DaskExecutor(Executor):
    """One task per case on a Dask distributed cluster.

    ``scheduler``: an address (``tcp://127.0.0.1:8786``); None starts a LocalCluster of ``jobs``
    single-threaded worker processes. Tasks of a lost worker are re-run by the scheduler (up to
    its ``allowed-failures``); a case whose task keeps killing workers becomes an error.
    """

    def __init__(
        self,
        scheduler: str | None = None,
        jobs: int | None = None,
        limit_s: float | Callable[[Case], float] | None = None,
        report: bool = True,
    ):
        require_dask()
        self.scheduler = scheduler
        self.jobs = max(1, jobs or os.cpu_count() or 1)
        self.limit_s = limit_s
        self.report = report

    def _limit(self, case: Case) -> float:
        return case_limit_s(case, self.limit_s)

    def run(
        self, cases: Sequence[Case], out_root: Path, listener: Listener
    ) -> dict[str, CaseResult]:
        from distributed import Client, LocalCluster, as_completed

        cluster = None
        if self.scheduler is None:
            cluster = LocalCluster(
                n_workers=self.jobs, threads_per_worker=1, processes=True, dashboard_address=None
            )
            client = Client(cluster)
        else:
            client = Client(self.scheduler, timeout=30)
        results: dict[str, CaseResult] = {}
        try:
            by_key: dict[Any, tuple[Case, float]] = {}
            futures = []
            for case in cases:
                limit = self._limit(case)
                case_dir = out_root.resolve() / case.name
                fut = client.submit(
                    run_case,
                    case,
                    str(case_dir),
                    limit,
                    self.report,
                    key=f"rlfj-case-{case.name}-{case.key[:12]}",
                    pure=False,
                )
                by_key[fut.key] = (case, time.monotonic())
                futures.append(fut)
                listener("start", case, None)
            for fut in as_completed(futures):
                case, t0 = by_key[fut.key]
                case_dir = out_root / case.name
                try:
                    record = fut.result()
                    res = result_from_record(case, record, case_dir)
                except Exception as exc:  # noqa: BLE001 - KilledWorker and the like
                    res = error_result(
                        case,
                        case_dir,
                        ErrorKind.CRASH,
                        f"the task failed on the cluster: {type(exc).__name__}: {exc}",
                        time.monotonic() - t0,
                    )
                results[case.name] = res
                listener("done", case, res)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return results
