"""``run_suite``: collect and expand the cases, run them (skipping resumed ones), compare with a
baseline, write ``suite.json``, ``suite.md`` and JUnit XML."""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from rlfj.errors import UsageError
from rlfj.tools.suite.baselines import Baseline
from rlfj.tools.suite.executors import (
    CaseResult,
    DaskExecutor,
    Executor,
    LocalExecutor,
    bad_case_result,
    load_done,
)
from rlfj.tools.suite.expansion import Case, collect, select_shard
from rlfj.tools.suite.junit import write_junit
from rlfj.tools.suite.progress import Progress, make_progress
from rlfj.tools.suite.summary import counts, write_summaries
from rlfj.verdicts.outcome import COMPLETED_RUN, ErrorKind, Status

__all__ = ["SuiteResult", "make_executor", "run_cases", "run_suite"]


@dataclass
class SuiteResult:
    results: list[CaseResult]
    out_dir: Path
    suite_json: Path
    suite_md: Path
    junit: Path | None
    baseline: Path | None
    wall_time_s: float

    @property
    def passed(self) -> bool:
        return all(r.ok for r in self.results)

    def counts(self) -> dict[str, int]:
        return counts(self.results)

    def result(self, name: str) -> CaseResult:
        return next(r for r in self.results if r.name == name)


def make_executor(
    executor: Literal["local", "dask"] = "local",
    jobs: int | None = None,
    scheduler: str | None = None,
    case_limit_s: float | None = None,
    report: bool = True,
) -> Executor:
    if executor == "local":
        if scheduler:
            raise UsageError("a scheduler address needs the dask executor", option="scheduler")
        return LocalExecutor(jobs, case_limit_s, report)
    if executor == "dask":
        return DaskExecutor(scheduler, jobs, case_limit_s, report)
    raise UsageError(f"unknown executor {executor!r} (valid: local, dask)")


def run_suite(
    paths: Iterable[str | Path],
    *,
    out_dir: str | Path = "reports",
    jobs: int | None = None,
    junit: str | Path | None = None,
    baseline: str | Path | None = None,
    update_baseline: bool = False,
    executor: Literal["local", "dask"] | Executor = "local",
    scheduler: str | None = None,
    resume: bool = False,
    shard: str | None = None,
    overrides: Sequence[str] = (),
    progress: Progress | None = None,
    case_limit_s: float | None = None,
    report: bool = True,
) -> SuiteResult:
    """Run every case of the scenarios named by ``paths`` (files, directories, globs), each in
    ``out_dir/<case name>/``; see the module docstrings of :mod:`rlfj.tools.suite` for the
    details."""
    if update_baseline and baseline is None:
        raise UsageError("updating the baseline needs a baseline file", option="update_baseline")
    cases = select_shard(collect(paths, overrides), shard)
    if not cases:
        raise UsageError("no cases to run" + (f" in shard {shard}" if shard else ""))
    ex = (
        executor
        if isinstance(executor, Executor)
        else make_executor(executor, jobs, scheduler, case_limit_s, report)
    )
    return run_cases(
        cases,
        Path(out_dir),
        ex,
        junit=junit,
        baseline=baseline,
        update_baseline=update_baseline,
        resume=resume,
        progress=progress,
    )


def run_cases(
    cases: Sequence[Case],
    out_root: Path,
    executor: Executor,
    *,
    junit: str | Path | None = None,
    baseline: str | Path | None = None,
    update_baseline: bool = False,
    resume: bool = False,
    progress: Progress | None = None,
) -> SuiteResult:
    t0 = time.monotonic()
    bl = Baseline.load(baseline, missing_ok=update_baseline) if baseline is not None else None
    prog = progress if progress is not None else make_progress()
    done: dict[str, CaseResult] = {}
    todo: list[Case] = []
    for case in cases:
        if case.bad:
            done[case.name] = bad_case_result(case)
        elif resume and (r := load_done(case, out_root / case.name)) is not None:
            done[case.name] = r
        else:
            todo.append(case)
    prog.begin(len(cases), sum(r.resumed for r in done.values()))
    for case in cases:
        if case.bad:
            prog("done", case, done[case.name])

    def listen(event: str, case: Case, result: CaseResult | None) -> None:
        if event == "done" and result is not None:
            done[case.name] = result
        prog(event, case, result)

    interrupted = False
    try:
        if todo:
            done.update(executor.run(todo, out_root, listen))
    except KeyboardInterrupt:  # Ctrl-C: the finished cases are reported, the rest interrupted
        interrupted = True
    finally:
        prog.end()
    for case in todo:
        if case.name not in done:
            done[case.name] = CaseResult(
                case.name,
                case.key,
                case.source,
                Status.INTERRUPTED,
                False,
                "the suite was interrupted",
                values=case.values,
                out_dir=str(out_root / case.name),
                error_kind=ErrorKind.INTERRUPTED,
            )
    results = [done[c.name] for c in cases]
    if bl is not None:
        _compare(results, bl, fail=not update_baseline)
        if update_baseline and not interrupted:
            bl.update(r for r in results if r.status in (*COMPLETED_RUN, Status.DIVERGED))
            bl.save()
    wall = time.monotonic() - t0
    extra = {
        "baseline": str(baseline) if baseline is not None else None,
        "baseline_updated": bool(update_baseline),
    }
    js, md = write_summaries(results, out_root, wall, extra)
    jx = write_junit(results, junit) if junit is not None else None
    if interrupted:
        raise KeyboardInterrupt
    return SuiteResult(results, out_root, js, md, jx, Path(baseline) if baseline else None, wall)


def _compare(results: list[CaseResult], bl: Baseline, fail: bool) -> None:
    for r in results:
        if r.summary is None or not r.key:
            continue
        regs = bl.compare(r.key, r.run_summary.metrics or {})
        if regs is None:
            r.baseline = "new"
            continue
        r.baseline = "compared"
        r.regressions = [g.to_dict() for g in regs]
        if regs and fail:
            r.ok = False
