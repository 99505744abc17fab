"""What a report shows, computed from a run log alone.

:func:`load_report_run` reads ``run.mcap`` (:func:`rlfj.outputs.io.read_log`), re-evaluates the
scenario's criteria on the logged signals (:func:`rlfj.verdicts.criteria.evaluate_criteria`),
computes the run metrics and decides the status shown in the header. Nothing comes from
``summary.json`` or from the process that ran the simulation, so a report can be rebuilt from
any log. A log of every k-th control sample (``outputs.mcap.rate_hz``; the ``rlfj.run``
record's ``log_rate_hz`` below its ``control_rate_hz``) of a finished run shows the criteria and
metrics its outcome record holds (the run's own, on every control sample) and plots the log's
samples. :func:`report_run_from` builds the same from samples in memory (the report sink's).

Status: a run that finished (``rlfj.outcome`` record present) keeps a stopping status
(``diverged``, ``interrupted``, ``timeout``); a completed run's ``passed``/``failed`` is decided by
the re-evaluated criteria, and a disagreement with the recorded outcome is reported as a notice.
A log without an outcome record (the writer never finished) is ``diverged`` when it holds a
divergence event and ``interrupted`` otherwise.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from numpy.typing import NDArray

from rlfj.errors import LogError
from rlfj.loop.record import Event, Layout
from rlfj.verdicts.outcome import COMPLETED_RUN, RUN_STATUSES, CriterionResult, Status

if TYPE_CHECKING:  # pandas and the log reader only for a report read from run.mcap
    import pandas as pd

    from rlfj.outputs.io import RunLog

F64 = NDArray[np.float64]

STATUSES = RUN_STATUSES


@dataclass(frozen=True)
class ReportRun:
    """One run as the report sees it: signals, verdict and context, all from the log."""

    log_path: Path
    name: str
    status: Status  # one of STATUSES
    passed: bool
    criteria: tuple[CriterionResult, ...]
    criteria_specs: tuple[dict[str, Any], ...]
    metrics: dict[str, float | None]
    events: tuple[Event, ...]
    notices: tuple[str, ...]  # things the reader must know (incomplete log, mismatches, ...)
    scenario_yaml: str
    scenario_sha256: str
    scenario: dict[str, Any]  # the resolved scenario, parsed (for per-controller sections)
    versions: dict[str, str]
    layout: Layout
    t: F64  # (N,) control sample times [s]
    data: dict[str, F64]  # group name -> (N, width)
    duration_s: float | None  # planned duration (``rlfj.run`` record)
    control_rate_hz: float | None
    recorded_outcome: dict[str, Any] | None  # the ``rlfj.outcome`` record, if any

    @property
    def controller_type(self) -> str:
        ctrl = self.scenario.get("controller")
        return str(ctrl.get("type", "")) if isinstance(ctrl, Mapping) else ""

    @property
    def t_end(self) -> float | None:
        return float(self.t[-1]) if self.t.size else None

    def signal(self, group: str) -> F64 | None:
        """The (N, width) samples of a group, or None when the log does not hold it."""
        return self.data.get(group)


def _float(v: str | None) -> float | None:
    try:
        f = float(v) if v is not None else None
    except ValueError:
        return None
    return f if f is not None and math.isfinite(f) else None


def group_data(frame: pd.DataFrame, layout: Layout) -> dict[str, F64]:
    """Group name -> (N, width) float64 array, from the frame's columns in layout order."""
    values = frame.to_numpy(dtype=np.float64, copy=False)
    where = {c: i for i, c in enumerate(frame.columns)}
    out: dict[str, F64] = {}
    for g in layout.groups:
        idx = [where.get(c) for c in g.columns]
        if any(i is None for i in idx):
            continue
        out[g.name] = values[:, idx]  # type: ignore[index]
    return out


def _criteria_specs(path: Path, metadata: Mapping[str, Mapping[str, str]]) -> list[dict[str, Any]]:
    rec = metadata.get("rlfj.criteria")
    if rec is None:
        return []
    try:
        specs = json.loads(rec.get("criteria", "[]"))
    except ValueError as e:
        raise LogError(f"{path}: the 'rlfj.criteria' metadata record is invalid ({e})") from e
    if not isinstance(specs, list) or not all(isinstance(s, dict) for s in specs):
        raise LogError(f"{path}: the 'rlfj.criteria' metadata record is not a list of criteria")
    return specs


def _criterion_from_row(c: Mapping[str, Any], limit: float | None = None) -> CriterionResult:
    """One criterion of summary.json's ``criteria`` (``limit``: when the row has none)."""
    w = c.get("window") or {}
    return CriterionResult(
        str(c["name"]),
        str(c["type"]),
        bool(c["passed"]),
        c.get("value"),
        float(c["limit"] if limit is None else c.get("limit", limit)),
        c.get("margin"),
        c.get("worst_time"),
        c.get("signal"),
        (float(w.get("after") or 0.0), w.get("before")),
    )


def _recorded_criteria(summary: Mapping[str, Any]) -> list[CriterionResult] | None:
    """The criteria as the run evaluated them on every control sample (summary.json's)."""
    try:
        return [_criterion_from_row(c) for c in summary["criteria"]]
    except (KeyError, TypeError, ValueError):
        return None


def _evaluate(
    spec: dict[str, Any], t: F64, data: Mapping[str, F64], notices: list[str]
) -> CriterionResult:
    """One criterion on the logged signals; one the log cannot answer fails with no value."""
    try:
        from rlfj.verdicts.criteria import evaluate_criteria  # compiled: only for a log

        (result,) = evaluate_criteria([spec], t, data)
        return result
    except KeyError as e:
        why = f"the log has no signal {e.args[0]!r}"
    except (ValueError, TypeError) as e:
        why = str(e)
    notices.append(f"Criterion {spec.get('name')!r} cannot be evaluated: {why}.")
    limit = next((spec[k] for k in ("radius", "max_abs", "min") if k in spec), math.nan)
    return CriterionResult(
        str(spec.get("name", "?")),
        str(spec.get("type", "?")),
        False,
        None,
        float(limit),
        None,
        None,
        spec.get("signal"),
        (float(spec.get("after") or 0.0), spec.get("before")),
    )


def _recorded_verdict(
    spec: dict[str, Any], outcome: dict[str, Any] | None
) -> CriterionResult | None:
    """A ``matches_recording`` criterion as the run evaluated it (its recording is a file beside
    the scenario, which the log does not locate): from the outcome record, None without one."""
    if spec.get("type") != "matches_recording":
        return None
    rows = (outcome or {}).get("summary", {}).get("criteria", [])
    for r in rows:
        if isinstance(r, dict) and r.get("name") == spec.get("name"):
            try:
                row = {"type": "matches_recording", "passed": False, **r}
                return _criterion_from_row(row, float(spec.get("tolerance", math.nan)))
            except (KeyError, TypeError, ValueError):
                return None
    return None


def report_run(log: RunLog) -> ReportRun:
    """Evaluate what a report shows from a decoded log."""
    t = log.frame.index.to_numpy(dtype=np.float64)
    return report_run_from(
        log.path,
        log.layout,
        t,
        group_data(log.frame, log.layout),
        log.metadata,
        log.events,
        log.outcome,
        None if log.complete else log.damage,
    )


def report_run_from(
    log_path: Path,
    layout: Layout,
    t: F64,
    data: dict[str, F64],
    metadata: Mapping[str, Mapping[str, str]],
    events: Sequence[Event],
    outcome: dict[str, Any] | None,
    damage: str | None = None,
    *,
    plots_only: bool = False,
) -> ReportRun:
    """What a report shows, from a run's samples (all, or a decimated stream: the
    ``rlfj.run`` record's ``log_rate_hz`` below its ``control_rate_hz``), its metadata records
    (as run.mcap holds them), events and outcome (``{status, passed, summary}``, None for a run
    that did not finish). The criteria are evaluated on the samples, except for a decimated
    stream of a finished run: the criteria and metrics are then the run's own, evaluated on
    every control sample (the summary's), and the plots show the stream. ``plots_only``: what
    the plots draw (the samples, events and criteria's windows), no criteria evaluated."""
    log_path = Path(log_path)
    specs = _criteria_specs(log_path, metadata)
    notices: list[str] = []
    if damage is not None:
        notices.append(f"The log is damaged; only part of it was recovered: {damage}")

    run_rec = metadata.get("rlfj.run", {})
    rate = _float(run_rec.get("control_rate_hz"))
    log_rate = _float(run_rec.get("log_rate_hz"))
    decimated = rate is not None and log_rate is not None and log_rate < rate * (1 - 1e-9)
    recorded = _recorded_criteria(outcome["summary"]) if decimated and outcome is not None else None
    metrics: dict[str, float | None]
    if plots_only:
        criteria, metrics = [], {}
    elif recorded is not None:
        criteria = recorded
        assert outcome is not None
        metrics = dict(outcome["summary"].get("metrics") or {})
        notices.append(
            f"The plots show the log's {log_rate:g} Hz samples; the criteria and metrics are "
            f"the run's own, evaluated on every control sample ({rate:g} Hz)."
        )
    else:
        if decimated:
            notices.append(
                f"The log holds {log_rate:g} Hz samples of a {rate:g} Hz run: the criteria "
                "are evaluated on those samples."
            )
        criteria = [
            _recorded_verdict(spec, outcome) or _evaluate(spec, t, data, notices) for spec in specs
        ]
        if "e_norm" in data and "u" in data:
            from rlfj.verdicts.criteria import run_metrics

            metrics = run_metrics(t, data)
        else:
            metrics = {
                "rms_error": None,
                "max_error": None,
                "final_error": None,
                "max_abs_u": None,
            }

    scn_rec = metadata.get("rlfj.scenario", {})
    scenario_yaml = scn_rec.get("yaml", "")
    try:
        # libyaml's loader where PyYAML has it (the same objects, a tenth of the time)
        loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
        parsed = yaml.load(scenario_yaml, Loader=loader) if scenario_yaml else {}  # noqa: S506
    except yaml.YAMLError:
        parsed = {}
        notices.append("The scenario YAML stored in the log cannot be parsed.")
    scenario = parsed if isinstance(parsed, dict) else {}
    name = scn_rec.get("name") or str(scenario.get("name", "")) or log_path.parent.name

    duration = _float(run_rec.get("duration_s"))

    all_pass = all(c.passed for c in criteria)
    events = tuple(events)
    if outcome is None:
        diverged = any(e.kind == "diverged" for e in events)
        status = Status.DIVERGED if diverged else Status.INTERRUPTED
        notices.append(
            "The log has no outcome record: the run did not finish"
            + (" (it diverged)." if diverged else " (interrupted or killed).")
        )
    else:
        recorded_status = str(outcome["status"])
        if recorded_status in COMPLETED_RUN:
            status = Status.PASSED if all_pass else Status.FAILED
            if status != recorded_status:
                notices.append(
                    f"The recorded outcome was {recorded_status!r}, but the criteria evaluated "
                    f"on the logged signals give {str(status)!r}."
                )
        elif recorded_status in STATUSES:
            status = Status(recorded_status)
        else:
            status = Status.FAILED
            notices.append(f"Unknown recorded status {recorded_status!r}; shown as failed.")
    if status not in COMPLETED_RUN:
        message = ""
        if outcome is not None:
            message = str(outcome["summary"].get("message", "") or "")
        stop = f"t = {t[-1]:.6g} s" if t.size else "before the first sample"
        planned = f" of {duration:.6g} s" if duration is not None else ""
        notices.append(
            f"The run stopped early ({status}) at {stop}{planned}"
            + (f": {message}" if message else ".")
            + " Criteria are evaluated on the samples the log holds."
        )
    elif (
        duration is not None
        and t.size
        and t[-1] + 1.5 / (log_rate or rate or 1e9) < duration - 1e-9
    ):
        notices.append(f"The log ends at t = {t[-1]:.6g} s of a planned {duration:.6g} s.")

    return ReportRun(
        log_path=log_path,
        name=name,
        status=status,
        passed=status == Status.PASSED,
        criteria=tuple(criteria),
        criteria_specs=tuple(specs),
        metrics=metrics,
        events=events,
        notices=tuple(notices),
        scenario_yaml=scenario_yaml,
        scenario_sha256=scn_rec.get("sha256", ""),
        scenario=scenario,
        versions=dict(metadata.get("rlfj.versions", {})),
        layout=layout,
        t=t,
        data=data,
        duration_s=duration,
        control_rate_hz=rate,
        recorded_outcome=outcome,
    )


def load_report_run(mcap_path: str | Path, recover: bool = False) -> ReportRun:
    """Read a run log and evaluate what its report shows (raises :class:`LogError`)."""
    from rlfj.outputs.io import read_log

    return report_run(read_log(mcap_path, recover=recover))
