"""Run one scenario end to end, in a straight line: load the scenario, build it
(:func:`rlfj.model.build.build`: the model, plant, task space, trajectory, controller, faults and
initial state), run the loop into the sinks with a stop on signals, conclude
(:func:`rlfj.verdicts.summary.conclude`: the criteria, the status and the summary), and write
``summary.json`` and the report."""

from __future__ import annotations

import math
import platform
import signal
import threading
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from rlfj import __version__
from rlfj.errors import ErrorItem, ScenarioError, did_you_mean
from rlfj.loop.record import Layout, Recorder
from rlfj.loop.sim import Interrupted, LoopResult, simulate
from rlfj.model.build import Built, build, dartpy_version, integration_warnings, reset_controller
from rlfj.outputs.jsonio import write_json_atomic
from rlfj.outputs.sinks.base import RunInfo, RunOutcome, Sink
from rlfj.outputs.sinks.kinds import (
    OUTPUT_KINDS,
    PRELOADS,
    mcap_sink,
    report_sink,
    requested_kinds,
    rrd_sink,
)
from rlfj.outputs.sinks.process import SinkProcess, discard_ahead
from rlfj.scenario.load import Scenario, load_scenario
from rlfj.scenario.schema import ScenarioSpec
from rlfj.verdicts.outcome import CriterionResult, Status
from rlfj.verdicts.summary import Conclusion, conclude, theory_findings
from rlfj.verdicts.windows import lap_coverage_warnings


@dataclass
class RunResult:
    """The outcome of one run: verdict, metrics, timing and the recorded signals."""

    scenario: Scenario
    status: Status  # one of RUN_STATUSES
    passed: bool
    message: str
    criteria: list[CriterionResult]
    metrics: dict[str, float | None]
    timing: dict[str, Any]  # numbers, and loop_body
    layout: Layout
    recorder: Recorder
    loop: LoopResult
    out_dir: Path | None = None
    summary: dict[str, Any] = field(default_factory=dict)

    def to_pandas(self):  # -> pandas.DataFrame
        return self.recorder.columns_frame()

    @property
    def t(self) -> np.ndarray:
        return self.recorder.t[: self.recorder.n]

    def signal(self, group: str) -> np.ndarray:
        return self.recorder.signal(group)


def _versions() -> dict[str, str]:
    return {
        "rlfj": __version__,
        "dartpy": dartpy_version(),
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


SinkFactory = Callable[[Path], Sink]


def written_kinds(outputs: Any = None, kinds: Sequence[str] | None = None) -> list[str]:
    """The files (of :data:`OUTPUT_KINDS`, in that order) a run writes: ``kinds`` (None: all)
    as the scenario's ``outputs:`` section (a :class:`rlfj.scenario.schema.Outputs`; None: its
    defaults) narrows them."""
    from rlfj.scenario.schema import Outputs

    o = outputs if outputs is not None else Outputs()
    chosen = set(OUTPUT_KINDS if kinds is None else kinds)
    enabled = {"mcap": o.mcap.enabled, "rrd": o.rrd.enabled, "report": bool(o.report)}
    return [k for k in OUTPUT_KINDS if k in chosen and enabled[k]]


def fork_writer_ahead(outputs: Any = None, kinds: Sequence[str] | None = None) -> bool:
    """Fork the writer process of the next run now (see
    :func:`rlfj.outputs.sinks.process.fork_ahead`), importing what the files ``kinds`` (as
    :func:`written_kinds` narrows them) are written with while the run loads and builds; the
    run's :func:`default_sinks` take it over. False (nothing forked) when it writes none of
    them or no writer process may be forked here."""
    from rlfj.outputs.sinks.process import fork_ahead

    chosen = written_kinds(outputs, kinds)
    return bool(chosen) and fork_ahead([PRELOADS[k] for k in chosen])


def default_sinks(
    out_dir: Path,
    outputs: Any = None,
    *,
    control_rate_hz: float | None = None,
    pose_every: int = 1,
    kinds: Sequence[str] | None = None,
    live_view: Any = None,
) -> list[Sink]:
    """The outputs a run writes: run.mcap, run.rrd and the report (``kinds``, default all of
    :data:`OUTPUT_KINDS`, narrowed by the scenario's ``outputs:`` section, a
    :class:`rlfj.scenario.schema.Outputs`; None: its defaults). Each file gets its own stream,
    every k-th control sample (``outputs.<file>.rate_hz`` against ``control_rate_hz``; without
    ``control_rate_hz``, every sample), and ``outputs.signals``' groups; the report is rendered
    from run.mcap's stream. They are written by a writer process when this process may fork
    one (:mod:`rlfj.outputs.sinks.process`), which imports what they use (mcap, rerun,
    the report) while the loop runs; this process never does. run.mcap is written in the
    scenario's ``outputs.mcap.profile``; run.rrd is streamed to ``live_view`` (a
    :class:`~rlfj.outputs.sinks.rerun_sink.LiveView`) too when given."""
    from rlfj.outputs.sinks.decimate import Stream, decimation_for
    from rlfj.outputs.sinks.process import can_fork_writer
    from rlfj.scenario.schema import Outputs

    o = outputs if outputs is not None else Outputs()
    chosen = set(written_kinds(o, kinds))

    def every(rate_hz: float | None) -> int:
        return 1 if control_rate_hz is None else decimation_for(control_rate_hz, rate_hz)

    signals = None if o.signals is None else tuple(o.signals)
    made: list[tuple[str, Stream]] = []
    if "mcap" in chosen:
        make = partial(mcap_sink, out_dir / "run.mcap", o.mcap.profile)
        made.append(("mcap", Stream(make, every(o.mcap.rate_hz), pose_every, signals)))
    if "rrd" in chosen:
        groups = None if signals is None else tuple(dict.fromkeys(["theta", *signals]))
        make = partial(rrd_sink, out_dir / "run.rrd", live_view)
        made.append(("rrd", Stream(make, every(o.rrd.rate_hz), pose_every, groups)))
    if "report" in chosen:  # run.mcap's stream, every group
        make = partial(report_sink, out_dir)
        made.append(("report", Stream(make, every(o.mcap.rate_hz), pose_every)))
    if not made:
        return []
    if can_fork_writer():  # written in a process of their own, beside the loop
        return [
            SinkProcess(
                [make for _, make in made],
                kinds=[kind for kind, _ in made],
                preloads=[PRELOADS[kind] for kind, _ in made],
            )
        ]
    return [make() for _, make in made]


def output_signal_errors(scn: Scenario, layout: Layout) -> list[ErrorItem]:
    """``outputs.signals`` entries that name no group of the run's layout."""
    signals = scn.spec.outputs.signals or []
    names = [g.name for g in layout.groups]
    out = []
    for i, name in enumerate(signals):
        if name not in names:
            key = f"outputs.signals.{i}"
            line, col = scn.position(key)
            out.append(
                ErrorItem(
                    str(scn.path),
                    line,
                    col,
                    key,
                    f"'{name}' is not a signal group of this run{did_you_mean(name, names)} "
                    f"(groups: {', '.join(names)})",
                )
            )
    return out


class _StopRequest:
    """What SIGINT / SIGTERM do while a run is in progress (see :func:`_stop_on_signals`)."""

    def __init__(self) -> None:
        self.flag = [False]  # polled by the loop after control samples
        self.finishing = False  # the loop is over: the files are being finished

    def __call__(self, signum: int, frame: Any) -> None:  # noqa: ARG002
        if self.flag[0] and not self.finishing:  # a second signal: stop at once
            raise KeyboardInterrupt() if signum == signal.SIGINT else Interrupted()
        self.flag[0] = True


@contextmanager
def _stop_on_signals():
    """While a run is in progress (main thread only), SIGINT and SIGTERM ask the loop to stop:
    it ends at the next control sample with status ``interrupted`` and the sinks finish their
    files. A second signal before the loop is over raises at once; a signal while the files
    are being finished does not cut them short (the run returns as it ended). An ignored
    SIGINT (a suite's worker: Ctrl-C goes to the coordinator) stays ignored."""

    req = _StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield req
        return
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) is not signal.SIG_IGN:
            old[sig] = signal.signal(sig, req)
    try:
        yield req
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def run_scenario(
    scenario: str | Path | Scenario,
    out_dir: str | Path | None = None,
    *,
    sinks: Sequence[Sink] | None = None,
    write_outputs: bool = True,
    report: bool = True,
    outputs: Sequence[str] | None = None,
    wall_budget_s: float | None = None,
    realtime: float | None = None,
    pose_rate_hz: float = 100.0,
    batch_size: int = 1000,
    memory_limit_mb: float = 256.0,
    compiled_body: bool = True,
    overrides: Sequence[str] = (),
    announce: Callable[[str], None] | None = None,
    on_theory: Callable[[list[dict[str, Any]]], None] | None = None,
    live_view: Any = None,
) -> RunResult:
    """Run a scenario. With ``write_outputs`` (default) the run's folder gets summary.json,
    run.mcap, run.rrd and the report, as the scenario's ``outputs:`` section says (each file
    at its own sample rate; the criteria and metrics always see every control sample);
    ``outputs`` narrows them to a subset of :data:`OUTPUT_KINDS` (``rlfj run --outputs``; an
    empty one writes summary.json alone), ``report=False`` drops the report; ``sinks``
    replaces the default writers.

    A run whose full record would exceed ``memory_limit_mb`` keeps in memory only what its
    criteria and metrics need (``RunResult.signal`` of another group then says so): memory
    stays flat in simulated time, and run.mcap is the complete record. ``compiled_body=False``
    runs the Python loop instead of the compiled loop body (see :func:`rlfj.loop.sim.simulate`).

    ``overrides`` are ``key.path=value`` strings (the value read as YAML), applied as
    ``rlfj run --set`` applies them: ``overrides=["controller.gains.beta=200"]``.
    ``announce`` gets each line that should be seen before the loop starts (the integration
    warnings); ``on_theory`` gets the theory findings (the closed-loop prediction among them)
    before the loop starts (``rlfj run`` prints both). ``realtime``: run at most that many
    times real time (the loop sleeps at each batch until the wall clock catches up), for a
    run watched live. ``live_view``
    (:class:`~rlfj.outputs.sinks.rerun_sink.LiveView`): a viewer the recording streams to while
    the run goes, besides run.rrd."""
    scn = _scenario_with(scenario, overrides)  # load
    spec = scn.spec
    kinds = requested_kinds(outputs, report)
    ahead = (
        write_outputs
        and sinks is None
        and live_view is None
        and fork_writer_ahead(spec.outputs, kinds)  # it imports what it writes with as we build
    )
    try:
        b = build(scn)  # build
        out: Path | None = None
        if write_outputs:
            out = Path(out_dir) if out_dir is not None else Path("reports") / spec.name
            out.mkdir(parents=True, exist_ok=True)
        pose_every = max(1, int(round(spec.controller.rate / pose_rate_hz)))
        bad = output_signal_errors(scn, b.layout)
        if bad:
            raise ScenarioError(bad)
        active = _sinks_for(spec, out, sinks, kinds, pose_every, live_view)
        rec = _recorder(spec, b, pose_every, batch_size, memory_limit_mb)
        reset_controller(b)
        budgets = [v for v in (wall_budget_s, spec.simulation.wall_timeout) if v is not None]
        warnings = integration_warnings(b.plant, b.model.joint_names)  # at the initial state
        warnings += [f"window: {k}: {m}" for k, m in lap_coverage_warnings(spec)]
        if announce is not None:
            for w in warnings:
                announce(f"warning: {w}")
        verdict = _closed_loop(scn, b)  # the prediction, before the run
        if on_theory is not None:
            on_theory(theory_findings(scn, b, verdict))
        info = _run_info(scn, b, active)
        loop_options = {
            "pose_every": pose_every,
            "batch_size": batch_size,
            "wall_budget_s": min(budgets) if budgets else None,
            "realtime": realtime,
            "compiled_body": compiled_body,
        }
        # run, then conclude
        result = _run_loop(scn, b, rec, active, info, out, warnings, verdict, loop_options)
    except BaseException:
        if ahead:  # a writer no run took: not left waiting for a later run, with this one's state
            discard_ahead()
        raise
    if out is not None:  # write
        _write_outputs(out, result, active, report and sinks is not None)
    return result


def _sinks_for(
    spec: ScenarioSpec,
    out: Path | None,
    sinks: Sequence[Sink] | None,
    kinds: Sequence[str],
    pose_every: int,
    live_view: Any,
) -> list[Sink]:
    """The run's sinks: ``sinks`` when given, else the default outputs into ``out`` (none
    without a folder)."""
    if sinks is not None:
        return list(sinks)
    if out is None:
        return []
    return default_sinks(
        out,
        spec.outputs,
        control_rate_hz=spec.controller.rate,
        pose_every=pose_every,
        kinds=kinds,
        live_view=live_view,
    )


def _run_loop(
    scn: Scenario,
    b: Built,
    rec: Recorder,
    active: Sequence[Sink],
    info: RunInfo,
    out: Path | None,
    warnings: Sequence[str],
    verdict: Any,
    options: dict[str, Any],
) -> RunResult:
    """The loop with the sinks started around it and a stop on signals, then the run's
    conclusion (:func:`rlfj.verdicts.summary.conclude`, with the closed-loop prediction
    ``verdict`` made before the loop), which the sinks finish with."""
    spec = scn.spec
    with _stop_on_signals() as stop:
        started: list[Sink] = []
        try:
            for s in active:
                if isinstance(s, SinkProcess):  # the writer reads batches, never the record
                    s.private_arrays = (rec.matrix, rec.t, rec.poses)
                s.start(info)
                started.append(s)
            loop = _simulate(b, rec, active, stop=stop.flag, **options)
        except (KeyboardInterrupt, Interrupted):
            loop = LoopResult(
                Status.INTERRUPTED,
                "interrupted",
                rec.n,
                b.plant.steps,
                b.plant.steps * spec.simulation.dt,
            )
        stop.finishing = True
        for s in started:  # the sinks write out what they hold while the run is evaluated
            s.flush()
        theory = theory_findings(scn, b, verdict)
        stability = None if verdict is None or isinstance(verdict, str) else verdict.to_dict()
        concluded = conclude(scn, b, rec, loop, theory, warnings, stability)
        result = _result(scn, b, rec, loop, out, concluded)
        outcome = RunOutcome(result.status, result.passed, result.summary)
        for s in started:
            s.finish(outcome)
    return result


def _recorder(
    spec: Any, b: Built, pose_every: int, batch_size: int, memory_limit_mb: float
) -> Recorder:
    """The run's recorder: the whole record, or for a run whose record would pass
    ``memory_limit_mb`` a live block for the sinks and, for the whole run, only what the
    criteria and metrics read (and s, for the post-run f_m estimate of the theory check);
    run.mcap (when written) holds everything."""
    n_samples = int(math.ceil(round(spec.simulation.duration / spec.simulation.dt) / b.decimation))
    if n_samples * b.layout.width * 8 <= memory_limit_mb * 2**20:
        return Recorder(b.layout, n_samples, n_samples // pose_every + 2)
    keep = {"e_norm", "u", "sigma_min", "s"}
    keep |= {str(getattr(c, "signal", "")) for c in spec.criteria}
    return Recorder(
        b.layout,
        n_samples,
        n_samples // pose_every + 2,
        live_rows=batch_size + 1,
        retain=frozenset(keep),
    )


def _run_info(scn: Scenario, b: Built, active: Sequence[Sink]) -> RunInfo:
    """What the sinks are told as they start."""
    spec = scn.spec
    return RunInfo(
        scenario_name=spec.name,
        scenario_yaml=scn.resolved_yaml() if active else "",  # for the sinks only
        scenario_sha256=scn.sha256,
        layout=b.layout,
        urdf_path=b.model.urdf_path,
        urdf_text=b.model.urdf_text,
        urdf=b.model.info,
        package_dirs=b.model.package_dirs,
        versions=_versions(),
        criteria=[c.model_dump() for c in spec.criteria],
        control_rate_hz=spec.controller.rate,
        duration_s=spec.simulation.duration,
        gravity=spec.robot.gravity,
    )


def _simulate(b: Built, rec: Recorder, sinks: Sequence[Sink], **options: Any) -> LoopResult:
    """:func:`rlfj.loop.sim.simulate` of a built scenario (its clocks, faults, p_d axes and every
    link's pose)."""
    spec = b.scenario.spec
    frame_pos = [(("xyz".index(c)), i) for i, c in enumerate(spec.task.coordinates) if c in "xyz"]
    return simulate(
        b.plant,
        b.controller,
        b.desired,
        b.task_true,
        rec,
        sinks,
        duration=spec.simulation.duration,
        decimation=b.decimation,
        singularity_threshold=spec.task.singularity_threshold,
        pose_links=list(range(len(b.model.link_names))),
        ee_axes=frame_pos,
        faults=b.faults,
        **options,
    )


def _write_outputs(out: Path, result: RunResult, active: Sequence[Sink], report: bool) -> None:
    """summary.json, and for the caller's own ``sinks`` (``report``) the report, when one of
    them wrote the MCAP log it is rendered from (the default sinks render it themselves)."""
    write_json_atomic(out / "summary.json", result.summary)
    if not report:
        return
    from rlfj.outputs.sinks.decimate import Decimated
    from rlfj.outputs.sinks.mcap_sink import McapSink

    def writes_mcap(s: Sink) -> bool:
        inner = s.sink if isinstance(s, Decimated) else s
        return isinstance(inner, McapSink) or McapSink in getattr(s, "sink_types", ())

    if any(writes_mcap(s) for s in active):
        from rlfj.outputs.report import render_report

        render_report(out)


def _scenario_with(scenario: str | Path | Scenario, overrides: Sequence[str]) -> Scenario:
    """The scenario to run: loaded from a path, or given, with ``overrides`` applied."""
    if not isinstance(scenario, Scenario):
        return load_scenario(scenario, overrides)
    if not overrides:
        return scenario
    from rlfj.scenario.load import apply_overrides, parse_override

    return apply_overrides(scenario, [parse_override(o) for o in overrides])


def _result(
    scn: Scenario, b: Built, rec: Recorder, loop: LoopResult, out: Path | None, c: Conclusion
) -> RunResult:
    """The run's result: its conclusion with the record it was drawn from."""
    return RunResult(
        scenario=scn,
        status=c.status,
        passed=c.passed,
        message=loop.message,
        criteria=c.criteria,
        metrics=c.metrics,
        timing=c.timing,
        layout=b.layout,
        recorder=rec,
        loop=loop,
        out_dir=out,
        summary=c.summary,
    )


def _closed_loop(scn: Scenario, b: Built) -> Any:
    """The linearised sampled closed loop's verdict (rlfj.controllers.stability) for a
    controller with that analysis (its class's ``closed_loop_analysis``: the paper's
    controller), at the built state (which it leaves as it was); a string when it cannot be
    formed; None for other controllers."""
    try:
        return type(b.controller).closed_loop_analysis(b)
    except Exception as exc:  # noqa: BLE001 - a prediction that fails must not stop the run
        return f"the closed-loop analysis could not run: {type(exc).__name__}: {exc}"
