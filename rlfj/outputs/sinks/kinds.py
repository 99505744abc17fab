"""The files a run writes besides summary.json, by kind: how to make each one's sink and what
to import for it ahead of time. A light module (it imports no sink), so that a writer process
can be handed these factories, and told what to preload, before the run is built."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rlfj.outputs.sinks.base import Sink

#: what a run can write besides summary.json (``rlfj run --outputs``)
OUTPUT_KINDS = ("mcap", "rrd", "report")


def requested_kinds(outputs: Sequence[str] | None = None, report: bool = True) -> list[str]:
    """The kinds asked for: ``outputs`` (None: all of :data:`OUTPUT_KINDS`), without the report
    when ``report`` is false (``rlfj run --outputs``, ``--no-report``)."""
    return [k for k in (OUTPUT_KINDS if outputs is None else outputs) if report or k != "report"]


def mcap_sink(path: Path, profile: str = "foxglove") -> Sink:
    from rlfj.outputs.sinks.mcap_sink import McapSink

    return McapSink(path, profile=profile)


def rrd_sink(path: Path, live: Any = None) -> Sink:
    from rlfj.outputs.sinks.rerun_sink import RerunSink

    return RerunSink(path, live=live)


def report_sink(out_dir: Path) -> Sink:
    from rlfj.outputs.report.sink import ReportSink

    return ReportSink(out_dir)


def preload_mcap() -> None:
    """mcap and run.mcap's record encoder (a compiled kernel)."""
    from rlfj.outputs.sinks.mcap_sink import McapSink

    McapSink.preload()


def preload_rrd() -> None:
    """rerun, pyarrow and rerun's first conversions."""
    from rlfj.outputs.sinks.rerun_sink import RerunSink

    RerunSink.preload()


def preload_report() -> None:
    """The report's page and plots."""
    from rlfj.outputs.report.sink import ReportSink

    ReportSink.preload()


#: what to import ahead of time for each kind (stable functions: a process runs each once)
PRELOADS = {"mcap": preload_mcap, "rrd": preload_rrd, "report": preload_report}
