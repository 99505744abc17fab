"""Run reports, rendered from a run's MCAP log alone.

``render_report(run_dir)`` reads ``run_dir/run.mcap`` and writes ``report.html`` (a self-contained
page: inline CSS and SVG plots, no scripts, no network) and ``report.md`` (a short summary for a
CI job). The data flow is::

    run.mcap --read_log--> RunLog --report_run--> ReportRun --+--> standard_plots --> html
                                  (criteria re-evaluated)     +--> collect_sections (hook)
                                                              +--> render_markdown

Extra sections (per controller, or passed in) are described in :mod:`rlfj.outputs.report.sections`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rlfj.errors import LogError
from rlfj.outputs.jsonio import write_text_atomic
from rlfj.outputs.report.data import ReportRun, load_report_run, report_run
from rlfj.outputs.report.sections import Section, SectionProvider, collect_sections

__all__ = [
    "ReportRun",
    "Section",
    "SectionProvider",
    "load_report_run",
    "render_report",
    "report_run",
    "write_report",
]

LOG_NAME = "run.mcap"


def render_report(
    run_dir: str | Path,
    *,
    sections: Sequence[SectionProvider] = (),
    recover: bool = False,
    max_points: int | None = None,
) -> tuple[Path, Path]:
    """Render ``run_dir/report.html`` and ``run_dir/report.md`` from ``run_dir/run.mcap``.

    ``run_dir`` may also be the path of the ``.mcap`` file itself (the reports go beside it).
    ``sections`` adds section providers after the controller's own; ``recover`` renders what
    precedes the damage of a damaged log (and says so in the report); ``max_points`` caps the
    points per plotted line (default :data:`rlfj.outputs.report.plots.MAX_POINTS`).
    Raises :class:`~rlfj.errors.LogError` when the log is missing or damaged.
    Returns the paths of the HTML and Markdown files.
    """
    run_dir = Path(run_dir)
    log_path = run_dir if run_dir.suffix == ".mcap" else run_dir / LOG_NAME
    if not log_path.is_file():
        raise LogError(f"{log_path}: no run log (expected {LOG_NAME} written by 'rlfj run')")
    run = load_report_run(log_path, recover=recover)
    return write_report(run, log_path.parent, sections=sections, max_points=max_points)


def write_report(
    run: ReportRun,
    out_dir: Path,
    *,
    sections: Sequence[SectionProvider] = (),
    max_points: int | None = None,
    plots: Sequence[Any] | None = None,
) -> tuple[Path, Path]:
    """Write ``out_dir/report.html`` and ``report.md`` of ``run`` (from a log, or from the
    stream a :class:`rlfj.outputs.report.sink.ReportSink` was given); ``plots``, when given,
    are ``run``'s :func:`~rlfj.outputs.report.plots.standard_plots`, rendered ahead."""
    from rlfj.outputs.report.html import render_html
    from rlfj.outputs.report.markdown import render_markdown
    from rlfj.outputs.report.plots import MAX_POINTS, standard_plots

    if plots is None:
        plots = standard_plots(run, max_points or MAX_POINTS)
    extra = collect_sections(run, sections)
    html_path, md_path = out_dir / "report.html", out_dir / "report.md"
    write_text_atomic(html_path, render_html(run, plots, extra))
    write_text_atomic(md_path, render_markdown(run, extra))
    return html_path, md_path
