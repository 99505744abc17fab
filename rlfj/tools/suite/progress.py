"""Progress of a suite: a rich live display on a terminal (cases done, running, failed, ETA),
one plain line per finished case otherwise (CI logs)."""

from __future__ import annotations

import sys
import time
from typing import IO, Any

from rlfj.tools.suite.executors import CaseResult
from rlfj.tools.suite.expansion import Case

__all__ = ["PlainProgress", "Progress", "RichProgress", "make_progress"]


class Progress:
    """Receives the executor's events; ``begin`` before the first, ``end`` after the last."""

    def begin(self, total: int, resumed: int = 0) -> None: ...

    def __call__(self, event: str, case: Case, result: CaseResult | None) -> None: ...

    def end(self) -> None: ...


def _word(r: CaseResult) -> str:
    if r.is_error:
        return "ERROR"
    return "ok" if r.ok else "FAIL"


class PlainProgress(Progress):
    def __init__(self, stream: IO[str] | None = None):
        self.stream = stream or sys.stderr
        self.total = self.done = 0

    def begin(self, total: int, resumed: int = 0) -> None:
        self.total, self.done = total, resumed
        note = f" ({resumed} resumed)" if resumed else ""
        print(f"rlfj suite: {total} cases{note}", file=self.stream, flush=True)

    def __call__(self, event: str, case: Case, result: CaseResult | None) -> None:
        if event != "done" or result is None:
            return
        self.done += 1
        width = len(str(self.total))
        extra = (
            f": {result.message.splitlines()[0]}" if result.is_error and (result.message) else ""
        )
        print(
            f"[{self.done:>{width}}/{self.total}] {_word(result):<5} {result.status:<9} "
            f"{case.name} ({result.wall_time_s:.1f} s){extra}",
            file=self.stream,
            flush=True,
        )


class RichProgress(Progress):
    def __init__(self, stream: IO[str] | None = None):
        from rich.console import Console

        self.console = Console(file=stream or sys.stderr)
        self.running: set[str] = set()
        self.failed = 0
        self._progress: Any = None
        self._task: Any = None
        self.t0 = time.monotonic()

    def begin(self, total: int, resumed: int = 0) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )
        from rich.progress import Progress as RichBar

        self._progress = RichBar(
            TextColumn("[bold]rlfj suite"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[status]}"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=self.console,
            transient=False,
        )
        self._progress.start()
        self._task = self._progress.add_task(
            "suite", total=total, completed=resumed, status=self._status()
        )

    def _status(self) -> str:
        fail = f"[red]{self.failed} failed[/red]" if self.failed else "0 failed"
        return f"running {len(self.running)}, {fail}"

    def __call__(self, event: str, case: Case, result: CaseResult | None) -> None:
        if self._progress is None:
            return
        if event == "start":
            self.running.add(case.name)
        elif event == "done" and result is not None:
            self.running.discard(case.name)
            if not result.ok:
                self.failed += 1
                self._progress.console.print(
                    f"[red]{_word(result)}[/red] {case.name} ({result.status})"
                )
            self._progress.advance(self._task)
        self._progress.update(self._task, status=self._status())

    def end(self) -> None:
        if self._progress is not None:
            self._progress.stop()


def make_progress(stream: IO[str] | None = None, rich: bool | None = None) -> Progress:
    """Rich on a terminal, plain lines otherwise (``rich`` forces either)."""
    s = stream or sys.stderr
    if rich is None:
        rich = bool(getattr(s, "isatty", lambda: False)())
    return RichProgress(s) if rich else PlainProgress(s)
