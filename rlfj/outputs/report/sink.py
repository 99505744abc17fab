"""The report as a sink: rendered from the (decimated) stream it is given, beside the files.

A :class:`ReportSink` keeps the samples it is handed (the runner gives it run.mcap's stream,
:class:`rlfj.outputs.sinks.decimate.Decimated`), and at :meth:`~ReportSink.finish` renders
``report.html`` and ``report.md`` from them and the run's outcome: what ``rlfj report`` would
render from run.mcap, without reading the file back. In the writer process it draws the plots
when the samples end (:meth:`flush`), while the other sinks finish their files;
the criteria and metrics it shows are the run's own (every control sample, the summary's).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rlfj.loop.record import Batch, Event, batch_matrix
from rlfj.outputs.sinks.base import RunInfo, RunOutcome, Sink


class ReportSink(Sink):
    """Render ``out_dir/report.html`` and ``report.md`` at finish."""

    def __init__(self, out_dir: str | Path, sections: Sequence[object] = ()) -> None:
        self.out_dir = Path(out_dir)
        self.sections = tuple(sections)
        self._t: list[np.ndarray] = []
        self._rows: list[np.ndarray] = []
        self._events: list[Event] = []
        self._info: RunInfo | None = None
        self._plots: list[object] | None = None

    @classmethod
    def preload(cls) -> None:
        import rlfj.outputs.report.html  # noqa: F401 - the page and its plots

    def start(self, info: RunInfo) -> None:
        self._info = info

    def write(self, batch: Batch) -> None:
        assert self._info is not None
        self._t.append(np.array(batch.t, dtype=np.float64))
        self._rows.append(np.array(batch_matrix(batch, self._info.layout), dtype=np.float64))

    def event(self, ev: Event) -> None:
        self._events.append(ev)

    def flush(self) -> None:
        from rlfj.outputs.report.plots import standard_plots

        # the plots need the samples, the events and the criteria's windows, not the verdict
        self._plots = list(standard_plots(self._report_run(None, plots_only=True)))

    def finish(self, outcome: RunOutcome) -> None:
        from rlfj.outputs.report import write_report
        from rlfj.outputs.sinks.mcap_sink import to_json

        recorded = {
            "status": str(outcome.status),
            "passed": bool(outcome.passed),
            "summary": json.loads(to_json(outcome.summary)),
        }
        run = self._report_run(recorded)
        write_report(run, self.out_dir, sections=self.sections, plots=self._plots)  # type: ignore[arg-type]

    def _report_run(self, recorded: dict[str, object] | None, plots_only: bool = False):
        from rlfj.outputs.report.data import report_run_from
        from rlfj.outputs.sinks.mcap_sink import layout_to_json, to_json

        info = self._info
        assert info is not None
        width = info.layout.width
        t = np.concatenate(self._t) if self._t else np.zeros(0)
        rows = np.concatenate(self._rows) if self._rows else np.zeros((0, width))
        self._t, self._rows = [t], [rows]
        data = {name: rows[:, s] for name, s in info.layout.slices().items()}
        rate = info.control_rate_hz
        metadata = {  # the records run.mcap holds (rlfj.outputs.sinks.mcap_sink)
            "rlfj.scenario": {
                "yaml": info.scenario_yaml,
                "sha256": info.scenario_sha256,
                "name": info.scenario_name,
            },
            "rlfj.versions": dict(info.versions),
            "rlfj.layout": layout_to_json(info.layout),
            "rlfj.criteria": {"criteria": to_json(info.criteria)},
            "rlfj.run": {
                "control_rate_hz": repr(float(rate)),
                "duration_s": repr(float(info.duration_s)),
                "log_rate_hz": repr(float(info.sample_rate_hz or rate)),
            },
        }
        return report_run_from(
            self.out_dir / "run.mcap",
            info.layout,
            t,
            data,
            metadata,
            self._events,
            recorded,
            plots_only=plots_only,
        )
