"""The ``rlfj`` command line: one thin command per library call.

Exit codes: 0 every criterion passed; 1 a criterion failed or the run diverged / was
interrupted / timed out; 2 a bad scenario, a bad file or bad usage; 3 an internal error (a bug:
one line, and the traceback with ``--debug`` or ``RLFJ_DEBUG=1``).

Every command takes ``-q/--quiet``, ``-v/--verbose`` and ``--debug`` (:func:`common_options`);
a command with ``--json`` prints its machine-readable result on stdout with
:func:`_emit_json` and its human text on stderr (:func:`_say`).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from functools import wraps
from pathlib import Path
from typing import Any, TypeVar

import click

from rlfj import __version__
from rlfj.errors import (
    ErrorItem,
    LogError,
    NoExampleConfigError,
    RlfjError,
    ScenarioError,
    SweepNotAllowedError,
    UsageError,
)

#: environment switches that options of the commands stand for (the library reads them)
SINK_PROCESS_ENV = "RLFJ_SINK_PROCESS"  # rlfj.outputs.sinks.process
NATIVE_DART_ENV = "RLFJ_NATIVE_DART"  # rlfj.model.native
CASE_TIMEOUT_ENV = "RLFJ_CASE_TIMEOUT_S"  # rlfj.tools.suite.executors

F = TypeVar("F", bound=Callable[..., Any])


def server_option(fn: F) -> F:
    """``--no-server``: run in this process even when a server is up (the console script
    reads it, :mod:`rlfj.tools.server`; the command itself ignores it)."""
    return click.option(
        "--no-server",
        is_flag=True,
        expose_value=False,
        help="Run in this process, not in rlfj's background server (also: RLFJ_SERVER=0; "
        "see 'rlfj server --help').",
    )(fn)


#: exit codes (pytest's convention: a failed check is 1, an internal error 3)
EXIT_PASSED, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERNAL = 0, 1, 2, 3
DEBUG_ENV = "RLFJ_DEBUG"
# keys of click's ``ctx.meta`` (shared by the group's context and the command's)
_VERBOSITY, _DEBUG, _JSON = "rlfj.verbosity", "rlfj.debug", "rlfj.json"


def _meta() -> dict[str, Any]:
    ctx = click.get_current_context(silent=True)
    return ctx.meta if ctx is not None else {}


def _debug_wanted(meta: dict[str, Any]) -> bool:
    return bool(meta.get(_DEBUG)) or os.environ.get(DEBUG_ENV, "") not in ("", "0")


def _set_meta(key: str, value: Callable[[Any], Any]) -> Callable[[click.Context, Any, Any], None]:
    def callback(ctx: click.Context, _param: click.Parameter, given: Any) -> None:
        if given:  # an option not given leaves what the group's option set
            ctx.meta[key] = value(given)

    return callback


def _verbose(count: int) -> int:
    if count >= 2:  # -vv: rlfj's log messages too
        import logging

        logging.basicConfig(level=logging.DEBUG, stream=sys.stderr, format="%(name)s: %(message)s")
    return 1 + count


def common_options(fn: F) -> F:
    """``-q/--quiet``, ``-v/--verbose`` and ``--debug``, on the group and on every command."""
    fn = click.option(
        "--debug",
        is_flag=True,
        expose_value=False,
        callback=_set_meta(_DEBUG, bool),
        help=f"Show the traceback of an internal error (also: {DEBUG_ENV}=1).",
    )(fn)
    fn = click.option(
        "-v",
        "--verbose",
        count=True,
        expose_value=False,
        callback=_set_meta(_VERBOSITY, _verbose),
        help="Say more (repeatable): -v adds details, -vv rlfj's log messages.",
    )(fn)
    fn = click.option(
        "-q",
        "--quiet",
        is_flag=True,
        expose_value=False,
        callback=_set_meta(_VERBOSITY, lambda _: 0),
        help="Print only errors (and the --json result); the exit code tells the outcome.",
    )(fn)
    return fn


def json_option(fn: F) -> F:
    """``--json``: the command's result as JSON on stdout, its human text on stderr."""
    return click.option(
        "--json",
        "as_json",
        is_flag=True,
        expose_value=False,
        callback=_set_meta(_JSON, bool),
        help="Print the machine-readable result as JSON on stdout (human text goes to stderr).",
    )(fn)


def _verbosity() -> int:
    return int(_meta().get(_VERBOSITY, 1))


def _say(message: str, *, level: int = 1, err: bool = False) -> None:
    """Human text: shown from verbosity ``level`` on (0 with -q, 1 by default, 2 with -v), on
    stderr when ``err`` or when the command prints its result as JSON."""
    if _verbosity() >= level:
        click.echo(message, err=err or bool(_meta().get(_JSON)))


def _json_wanted() -> bool:
    return bool(_meta().get(_JSON))


def _emit_json(obj: Any) -> None:
    """The command's machine-readable result on stdout: JSON, non-finite numbers as null
    (:func:`rlfj.outputs.jsonio.dumps`). Only with ``--json``; never silenced by -q."""
    from rlfj.outputs.jsonio import dumps

    click.echo(dumps(obj), nl=False)


def _start_pool() -> None:
    """Start the local pool's fork server now (:mod:`rlfj.tools.suite.pool`): it imports the
    simulator for the cases while this command does its own work."""
    from rlfj.tools.suite.pool import start

    start()


def _progress() -> Any:
    """A suite's progress display on stderr, or none with -q."""
    from rlfj.tools.suite.progress import Progress, make_progress

    return Progress() if _verbosity() < 1 else make_progress()


class _Group(click.Group):
    """The ``rlfj`` group: an exception no library error explains is an internal error, exit 3,
    one line (instead, the traceback with --debug or RLFJ_DEBUG=1)."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except (click.exceptions.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except Exception as exc:
            if _debug_wanted(ctx.meta):  # the traceback, and still exit 3
                import traceback

                click.echo(traceback.format_exc(), err=True, nl=False)
                ctx.exit(EXIT_INTERNAL)
            words = " ".join(str(exc).split())
            click.echo(
                f"rlfj: internal error: {type(exc).__name__}{': ' + words if words else ''} "
                f"(--debug or {DEBUG_ENV}=1 for the traceback)",
                err=True,
            )
            ctx.exit(EXIT_INTERNAL)


def _errors_to_exit(fn: F) -> F:
    """Library errors become clean messages and exit code 2, never a traceback."""

    @wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except ScenarioError as exc:
            for item in exc.items:
                click.echo(_item_words(item), err=True)
            sys.exit(EXIT_BAD_INPUT)
        except UsageError as exc:  # the library names a parameter: say the flag
            click.echo(f"error: {_usage_words(exc)}", err=True)
            sys.exit(EXIT_BAD_INPUT)
        except LogError as exc:  # the library names the parameter that reads it anyway
            flag = f" (CLI: --{exc.option.replace('_', '-')})" if exc.option else ""
            click.echo(f"error: {exc}{flag}", err=True)
            sys.exit(EXIT_BAD_INPUT)
        except RlfjError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(EXIT_BAD_INPUT)

    return wrapper  # type: ignore[return-value]


def _item_words(item: ErrorItem) -> str:
    """A scenario error in the command line's words: an override's is the ``--set`` flag's."""
    from rlfj.scenario.overrides import OVERRIDES

    if item.file == OVERRIDES:
        item = replace(item, file="--set")
    return item.format()


def _usage_words(exc: UsageError) -> str:
    """A library usage error in the command line's words: its flags and commands."""
    if isinstance(exc, SweepNotAllowedError):
        p = exc.path
        return (
            f"{p}: the scenario has a sweep of {exc.cases} cases; run them with `rlfj suite {p}` "
            f"(`rlfj resolve {p}` shows them)"
        )
    if isinstance(exc, NoExampleConfigError):
        c = exc.controller
        return (
            f"controller '{c}' has no example_config(); pass --controller {c}=FILE "
            "with a controller section"
        )
    flag = f"--{exc.option.replace('_', '-')}: " if exc.option else ""
    return f"{flag}{exc.reason}"


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rlfj")
@common_options
def cli() -> None:
    """Simulate and regression-test controllers of rigid-link, flexible-joint robot arms.

    A scenario file (YAML) names a robot (URDF), its joint stiffness, damping and rotor
    inertia, a task space, a desired trajectory, a controller and pass/fail criteria.

    \b
    Exit codes: 0 passed, 1 a criterion failed (or the run diverged, was interrupted or
    timed out), 2 bad input (scenario, file, usage), 3 an internal error.
    Shell completion: eval "$(_RLFJ_COMPLETE=bash_source rlfj)" (zsh_source, fish_source).
    """


def format_verdict(summary: dict[str, Any]) -> str:
    """The short verdict table ``rlfj run`` prints."""
    from rlfj.verdicts.outcome import RunSummary

    s = RunSummary.from_dict(summary)
    lines = [f"scenario {s.scenario}: {s.status.upper()}"]
    if s.message:
        lines.append(f"  {s.message}")
    lines += [f"  warning: {w}" for w in s.warnings]  # again, with the verdict
    rows = [("criterion", "type", "value", "limit", "margin", "result")]
    for c in s.criteria:
        v = "-" if c["value"] is None else f"{c['value']:.4g}"
        m = "-" if c.get("margin") is None else f"{c['margin']:+.4g}"
        rows.append(
            (c["name"], c["type"], v, f"{c['limit']:.4g}", m, "pass" if c["passed"] else "FAIL")
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        lines.append("  " + "  ".join(s.ljust(w) for s, w in zip(r, widths, strict=True)).rstrip())
    met = s.metrics
    tim = s.timing

    def f(v: Any) -> str:
        return "-" if v is None else f"{v:.4g}"

    lines.append(
        f"  rms error {f(met['rms_error'])}, max error {f(met['max_error'])}, final error "
        f"{f(met['final_error'])}, max |u| {f(met['max_abs_u'])}"
    )
    lines.append(
        f"  {tim['sim_time_s']:.3g} s simulated in {tim['wall_time_s']:.3g} s "
        f"({tim['realtime_factor']:.3g}x real time, {tim['physics_steps']} physics steps)"
    )
    return "\n".join(lines)


def format_theory(findings: list[dict[str, Any]]) -> str:
    """The theory findings (the closed-loop prediction among them) ``rlfj run`` prints before
    the run starts; empty for controllers without any."""
    return "\n".join(f"theory {f['check']}: {f['level']}: {f['message']}" for f in findings)


@cli.command()
@common_options
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Run folder (default: reports/<scenario name>/).",
)
@click.option("--no-report", is_flag=True, help="Skip rendering report.html / report.md.")
@click.option(
    "--outputs",
    "outputs",
    default=None,
    metavar="mcap,rrd,report|none",
    help="Which files to write besides summary.json (any of mcap, rrd, report, comma-"
    "separated, or none; default: what the scenario's outputs: section says). Rates and "
    "signals: outputs.mcap.rate_hz, outputs.rrd.rate_hz, outputs.signals (use --set).",
)
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="KEY.PATH=VALUE",
    help="Override a scenario key (value read as YAML), e.g. controller.gains.beta=200;"
    " repeatable.",
)
@click.option(
    "--writer",
    type=click.Choice(["process", "inline"]),
    default=None,
    help="Who writes run.mcap and run.rrd: a forked writer process beside the loop (the "
    "default where forking is safe) or the loop's own process (also: "
    f"{SINK_PROCESS_ENV}=0).",
)
@click.option(
    "--dart-calls",
    type=click.Choice(["native", "dartpy"]),
    default=None,
    help="How the compiled loop calls DART's link step: DART's C++ functions directly (the "
    f"default where available) or through dartpy's bindings (also: {NATIVE_DART_ENV}=0); "
    "the states are the same, bit for bit.",
)
@click.option(
    "--mcap-profile",
    type=click.Choice(["foxglove", "ros2"]),
    default=None,
    help="run.mcap's messages: foxglove (protobuf, opens as a robot in Foxglove) or ros2 (CDR, "
    "for ros2 bag play); default: the scenario's outputs.mcap.profile (foxglove).",
)
@click.option(
    "--view", is_flag=True, help="Open the rerun viewer and watch the run live (run.rrd too)."
)
@click.option(
    "--connect",
    "connect",
    default=None,
    metavar="ADDR",
    help="Stream the run live to a rerun viewer already open at ADDR (HOST:PORT, PORT or "
    "rerun+http://HOST:PORT/proxy).",
)
@click.option(
    "--serve-web",
    is_flag=True,
    help="Serve rerun's web viewer (http://localhost:9090) and stream the run live to it.",
)
@click.option(
    "--realtime",
    type=click.FloatRange(min=0.0, min_open=True),
    default=None,
    metavar="FACTOR",
    help="Run at most FACTOR times real time (1: real time), to watch it live; default: as "
    "fast as it goes. The verdict is the same.",
)
@json_option
@server_option
@_errors_to_exit
def run(
    scenario: Path,
    out_dir: Path | None,
    no_report: bool,
    sets: tuple[str, ...],
    outputs: str | None,
    writer: str | None,
    dart_calls: str | None,
    mcap_profile: str | None,
    view: bool,
    connect: str | None,
    serve_web: bool,
    realtime: float | None,
) -> None:
    """Simulate SCENARIO and write summary.json, run.mcap, run.rrd and the report (as the
    scenario's outputs: section and --outputs say). The theory findings (the stability
    prediction among them) are printed before the run starts. With --json, summary.json's
    content is printed on stdout."""
    kinds = _output_kinds(outputs)
    if sum([view, connect is not None, serve_web]) > 1:
        raise click.UsageError("--view, --connect and --serve-web exclude each other")
    live_wanted = view or serve_web or connect is not None
    if writer != "inline" and not live_wanted:
        # the writer process first: it imports mcap and rerun while this process
        # imports the simulation's modules and builds the run
        from rlfj.outputs.sinks.kinds import PRELOADS, requested_kinds
        from rlfj.outputs.sinks.process import fork_ahead

        chosen = requested_kinds(kinds, report=not no_report)
        if chosen:
            fork_ahead([PRELOADS[k] for k in chosen])
    from rlfj._accel.jit import compile_notice
    from rlfj.runner import run_scenario
    from rlfj.scenario.single import single_scenario

    if mcap_profile is not None:
        sets = (*sets, f"outputs.mcap.profile={mcap_profile}")
    scn = single_scenario(scenario, sets)
    live = None
    if live_wanted:
        from rlfj.outputs.sinks.rerun_sink import LiveView, live_url, start_viewer

        live = LiveView(live_url(connect)) if connect is not None else start_viewer(serve_web)
        _say(f"rlfj: streaming the run live to {live.url}", err=True)
        if serve_web:
            from urllib.parse import quote

            _say(
                f"rlfj: rerun's web viewer: http://localhost:9090/?url={quote(live.url, safe='')}"
                f" (it stays up after the run: process {live.process.pid})",
                err=True,
            )
    switches = ((SINK_PROCESS_ENV, writer, "inline"), (NATIVE_DART_ENV, dart_calls, "dartpy"))
    # a cold cache (a bare pip install): it says that it compiles, and how long that took
    with _switches(*switches), compile_notice():
        result = run_scenario(
            scn,
            out_dir,
            report=not no_report,
            outputs=kinds,
            # the command reads the summary alone: the run keeps in memory only what its
            # criteria and metrics read (the files get their streams as the loop runs)
            memory_limit_mb=0.0,
            announce=_say,
            on_theory=lambda findings: _say(format_theory(findings)),
            live_view=live,
            realtime=realtime,
        )
    _say(format_verdict(result.summary))
    timing = result.summary.get("timing", {})
    _say(
        f"  loop body {timing.get('loop_body', '-')}, DART calls {timing.get('dart_calls', '-')}",
        level=2,
    )
    if result.out_dir is not None:
        _say(f"  outputs in {result.out_dir}")
    if _json_wanted():
        _emit_json(result.summary)
    sys.exit(EXIT_PASSED if result.passed else EXIT_FAILED)


def _output_kinds(value: str | None) -> list[str] | None:
    """``--outputs``: None (the scenario's), [] for ``none``, else the named kinds."""
    if value is None:
        return None
    from rlfj.outputs.sinks.kinds import OUTPUT_KINDS

    words = [w.strip() for w in value.split(",") if w.strip()]
    if words == ["none"]:
        return []
    bad = [w for w in words if w not in OUTPUT_KINDS]
    if bad or not words:
        raise click.BadParameter(
            f"{', '.join(bad) or repr(value)}: expected a comma-separated subset of "
            f"{', '.join(OUTPUT_KINDS)}, or none",
            param_hint="--outputs",
        )
    return list(dict.fromkeys(words))


@cli.command()
@common_options
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="KEY.PATH=VALUE",
    help="Override a scenario key (value read as YAML), e.g. controller.gains.beta=200;"
    " repeatable.",
)
@click.option(
    "--schema-only",
    is_flag=True,
    help="Check the files alone (schema, references, sweep values), without building the "
    "robot: fast, for editors and pre-commit hooks.",
)
@json_option
@server_option
@_errors_to_exit
def validate(files: tuple[Path, ...], sets: tuple[str, ...], schema_only: bool) -> None:
    """Check scenario FILES as `rlfj run` does before its first step, without simulating: the
    schema, every point of a sweep, the robot description, joint, task, trajectory, controller
    and fault keys, the initial IK, J_a at t = 0 and the integration step; an error_ball window
    shorter than one lap of a periodic trajectory is a warning. Every error is printed as
    FILE:LINE:COL: key: message (exit 2); warnings are printed and pass (exit 0). With --json,
    one object per file on stdout: path, ok, errors (file, line, col, key, message), warnings."""
    from rlfj.scenario.validate import validate_paths

    checks = validate_paths(list(files), sets, schema_only=schema_only)
    for fc in checks:
        for item in fc.errors:
            click.echo(_item_words(item), err=True)
    for fc in checks:
        for w in fc.warnings:
            _say(f"{fc.path}: warning: {w}")
        if fc.ok:
            _say(f"{fc.path}: ok")
    _say(f"{len(checks)} file(s) checked, {sum(not fc.ok for fc in checks)} with errors", level=2)
    if _json_wanted():
        _emit_json([_check_dict(fc) for fc in checks])
    if not all(fc.ok for fc in checks):
        sys.exit(EXIT_BAD_INPUT)


def _check_dict(fc: Any) -> dict[str, Any]:
    """``rlfj validate --json``'s record of one file."""
    errors = []
    for item in fc.errors:
        words = _item_words(item)
        errors.append(
            {
                "file": "--set" if words.startswith("--set") else item.file,
                "line": item.line,
                "col": item.col,
                "key": item.path,
                "message": item.message,
                "text": words,
            }
        )
    return {"path": fc.path, "ok": fc.ok, "errors": errors, "warnings": list(fc.warnings)}


@cli.command()
@common_options
def schema() -> None:
    """Print the scenario JSON Schema (for editor completion)."""
    from rlfj.scenario.load import json_schema

    click.echo(json.dumps(json_schema(), indent=2))


@cli.command()
@common_options
@click.argument("run_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--recover", is_flag=True, help="Render what precedes the damage of a damaged log, and say so."
)
@_errors_to_exit
def report(run_dir: Path, recover: bool) -> None:
    """Render RUN_DIR/report.html and report.md from RUN_DIR/run.mcap alone."""
    from rlfj.outputs.report import render_report

    html, md = render_report(run_dir, recover=recover)
    _say(f"wrote {html}\nwrote {md}")


@cli.command()
@common_options
@click.argument("mcap", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["parquet", "csv", "ros2bag"]),
    required=True,
    help="Output format: a table (parquet, csv) or, from a ros2-profile log, a ROS 2 bag "
    "directory (ros2bag, for ros2 bag play).",
)
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="Output file or bag folder (default: next to the log, run.parquet / run.csv / run_bag).",
)
@click.option(
    "--recover",
    is_flag=True,
    help="From a damaged log, export the complete messages before the damage.",
)
@_errors_to_exit
def export(mcap: Path, fmt: str, out: Path | None, recover: bool) -> None:
    """Export a run log (MCAP) as one row per logged sample (outputs.mcap.rate_hz), one column
    per signal, or as a ROS 2 bag."""
    import warnings

    from rlfj.outputs.io import export_run

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = export_run(mcap, fmt, out, recover=recover)  # type: ignore[arg-type]
    for w in caught:
        _say(f"warning: {w.message}", err=True)
    _say(f"wrote {path}")


@cli.command()
@common_options
@click.argument("run_dir", type=click.Path(file_okay=False, path_type=Path))
@_errors_to_exit
def view(run_dir: Path) -> None:
    """Open RUN_DIR/run.rrd in the rerun viewer."""
    from rlfj.outputs.sinks.rerun_sink import view_run

    view_run(run_dir)


@cli.command()
@common_options
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--controller",
    "controllers",
    default=None,
    metavar="A,B,...",
    help="Run the one SCENARIO under each controller: a type (its example gains, or "
    "the scenario's own section), or LABEL=FILE with a controller section; "
    "'all': the scenario's controller and every registered one.",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Where to write compare.json/.md/.html (default: reports/compare/<name>/).",
)
@click.option(
    "--duration",
    type=float,
    default=None,
    help="Override simulation.duration [s] of every run (criteria windows follow).",
)
@click.option(
    "--no-timing", is_flag=True, help="Skip the replay pass that times the controller's updates."
)
@click.option(
    "--recorded",
    type=click.Path(path_type=Path),
    default=None,
    metavar="LOG",
    help="Compare one RUN_DIR against a recorded log (ROS 2 bag or MCAP, run.mcap, CSV): per "
    "joint rms, max and lag, overlaid plots in compare.html.",
)
@click.option(
    "--map",
    "log_map",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="With --recorded: the log map YAML (topics or columns, joint names).",
)
@click.option(
    "--time-offset",
    type=float,
    default=0.0,
    show_default=True,
    help="With --recorded: the recording's time [s] at the run's t = 0.",
)
@_errors_to_exit
def compare(
    paths: tuple[Path, ...],
    controllers: str | None,
    out_dir: Path | None,
    duration: float | None,
    no_timing: bool,
    recorded: Path | None = None,
    log_map: Path | None = None,
    time_offset: float = 0.0,
) -> None:
    """Compare runs side by side: a table of errors, effort and controller compute time, and
    an HTML page with overlaid ||e|| and u.

    \b
    rlfj compare SCENARIO --controller a,b,c   one scenario under each controller
    rlfj compare RUN_DIR_A RUN_DIR_B ...       finished runs (their run.mcap)
    rlfj compare SCENARIO_A SCENARIO_B ...     scenario files, each run as written
    rlfj compare RUN_DIR --recorded LOG        a run against a robot's recorded log
    """
    from rlfj.errors import UsageError
    from rlfj.tools import compare as cmp

    if recorded is not None:  # issue 28: a run against a robot's log
        from rlfj.tools.compare_recorded import compare_recorded, write_recorded_comparison

        if len(paths) != 1 or not paths[0].is_dir():
            raise UsageError("--recorded takes exactly one RUN_DIR")
        rc = compare_recorded(paths[0], recorded, log_map, time_offset=time_offset)
        out = out_dir or Path("reports") / "compare" / f"{paths[0].name}_vs_recorded"
        written = write_recorded_comparison(rc, out)
        click.echo(rc.table())
        click.echo(f"wrote {written['html']}")
        return
    if controllers is not None:
        if len(paths) != 1 or not paths[0].is_file():
            raise UsageError("--controller takes exactly one SCENARIO file")
        names = [c.strip() for c in controllers.split(",") if c.strip()]
        if not names:
            raise UsageError("--controller: give at least one controller")
        result = cmp.compare_controllers(paths[0], names, duration=duration, timing=not no_timing)
        default_name = result.entries[0].scenario if result.entries else "compare"
    else:
        if len(paths) < 2:
            raise UsageError(
                "give two or more run folders or scenario files, "
                "or one SCENARIO with --controller a,b,c"
            )
        for p in paths:
            if not p.exists():
                raise UsageError(f"{p}: no such file or directory")
        if all(p.is_dir() for p in paths):
            result = cmp.compare_run_dirs(list(paths))
        elif all(p.is_file() for p in paths):
            result = cmp.compare_scenarios(list(paths), duration=duration, timing=not no_timing)
        else:
            raise UsageError("give either run folders or scenario files, not both")
        default_name = "_vs_".join(e.label for e in result.entries)[:80]
    out = out_dir if out_dir is not None else Path("reports") / "compare" / default_name
    written = cmp.write_comparison(result, out)
    _say(result.table())
    _say(f"wrote {written['html']}")


@cli.command()
@common_options
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--jobs",
    "-j",
    type=click.IntRange(min=1),
    default=None,
    help="Cases run at once (default: the CPU count).",
)
@click.option(
    "--junit",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write JUnit XML here (one testcase per case).",
)
@click.option(
    "--baseline",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Compare each case's metrics with this baseline file.",
)
@click.option(
    "--update-baseline", is_flag=True, help="Rewrite the baseline file with this run's metrics."
)
@click.option(
    "--executor",
    type=click.Choice(["local", "dask"]),
    default="local",
    show_default=True,
    help="A local process pool or a Dask distributed cluster (the rlfj[dask] extra).",
)
@click.option(
    "--scheduler",
    metavar="ADDRESS",
    default=None,
    help="Dask scheduler (tcp://host:port); without it, a LocalCluster.",
)
@click.option(
    "--resume", is_flag=True, help="Skip cases whose results exist under --out with the same hash."
)
@click.option(
    "--shard",
    metavar="I/N",
    default=None,
    help="Run only the I-th of N interleaved shares of the cases (1-based).",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("reports"),
    show_default=True,
    help="Output root: one folder per case, suite.json and suite.md.",
)
@click.option(
    "--case-timeout",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    metavar="SECONDS",
    help="Wall-clock limit of each case (default: 60 s + 40x its simulated duration, or "
    f"{CASE_TIMEOUT_ENV}); a case past it is an error.",
)
@json_option
@_errors_to_exit
def suite(
    paths: tuple[Path, ...],
    jobs: int | None,
    junit: Path | None,
    baseline: Path | None,
    update_baseline: bool,
    executor: str,
    scheduler: str | None,
    resume: bool,
    shard: str | None,
    out_dir: Path,
    case_timeout: float | None,
) -> None:
    """Run every scenario and sweep point in PATHS (files, directories, globs), each in its own
    folder under --out; write suite.json, suite.md and (with --junit) JUnit XML. With --json,
    suite.json's content is printed on stdout.

    Exit 0 only when every case met its expectation (an `expect: fail` scenario by failing)."""
    if update_baseline and baseline is None:
        raise UsageError("--update-baseline needs --baseline FILE")
    if scheduler and executor != "dask":
        raise UsageError("--scheduler needs --executor dask")
    if executor == "local":  # the pool's server imports the simulator while the cases load
        _start_pool()
    from rlfj.tools.suite import run_suite

    result = run_suite(
        paths,
        out_dir=out_dir,
        jobs=jobs,
        junit=junit,
        baseline=baseline,
        update_baseline=update_baseline,
        executor=executor,  # type: ignore[arg-type]
        scheduler=scheduler,
        resume=resume,
        shard=shard,
        progress=_progress(),
        case_limit_s=case_timeout,
    )
    md = result.suite_md.read_text(encoding="utf-8")
    _say(md.split("\n### ")[0].rstrip())
    details = md.partition("\n### ")[2]
    if details:  # -v: the problems, regressions and sweep tables too
        _say("\n### " + details.rstrip(), level=2)
    _say(
        f"\nwrote {result.suite_json} and {result.suite_md}"
        + (f" and {result.junit}" if result.junit else "")
    )
    if _json_wanted():
        _emit_json(json.loads(result.suite_json.read_text(encoding="utf-8")))
    sys.exit(EXIT_PASSED if result.passed else EXIT_FAILED)


@cli.command()
@common_options
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="KEY.PATH=VALUE",
    help="Override a scenario key (value read as YAML), e.g. controller.gains.beta=200;"
    " repeatable.",
)
@_errors_to_exit
def resolve(file: Path, sets: tuple[str, ...]) -> None:
    """Print the fully expanded, frozen cases of FILE (extends merged, sweep applied, defaults
    filled in) as YAML documents."""
    from rlfj.scenario.single import resolve_text

    click.echo(resolve_text(file, sets), nl=False)


@cli.command()
@common_options
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Tuned scenario to write (default: SCENARIO's name with .tuned.yaml).",
)
@click.option("--jobs", type=int, default=None, help="Worker processes (default: CPU count).")
@click.option(
    "--executor",
    type=click.Choice(["local", "dask"]),
    default="local",
    show_default=True,
    help="Where the candidates' runs go: a local process pool or a Dask cluster (rlfj[dask]).",
)
@click.option("--scheduler", default=None, metavar="ADDRESS", help="Dask scheduler address.")
@click.option(
    "--budget", type=int, default=24, show_default=True, help="Simulations at most (short + full)."
)
@click.option(
    "--max-rate",
    type=float,
    default=None,
    metavar="HZ",
    help="Highest controller rate tune may choose (default: 4 x the scenario's rate).",
)
@click.option("--resume", is_flag=True, help="Skip candidates whose runs are finished.")
@click.option(
    "--report-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Where tune.json, tune.md, tune.html and the runs go (default: reports/tune/<name>/).",
)
@json_option
@_errors_to_exit
def tune(
    scenario: Path,
    out: Path | None,
    jobs: int | None,
    executor: str,
    scheduler: str | None,
    budget: int,
    max_rate: float | None,
    resume: bool,
    report_dir: Path | None,
) -> None:
    """Find gains of the paper's controller that pass SCENARIO's criteria: screen grids of
    beta against k_a with the linearised closed loop, simulate the most promising in short runs
    (as suite cases; the analysis orders them, it excludes none), refine, run the best in full,
    escalating through rate and dt, task gains, gamma, lambda and sigma until a run passes or
    the budget is spent; write the tuned scenario and a report with the stability map. Exit 0
    when the tuned scenario passes, 1 when the budget ran out with no passing run. With
    --json, tune.json's content is printed on stdout."""
    if executor == "local":  # the pool's server imports while tune loads and screens
        _start_pool()
    from rlfj.tools.tune import format_table
    from rlfj.tools.tune import tune as run_tune

    result = run_tune(
        scenario,
        out=out,
        out_dir=report_dir,
        jobs=jobs,
        executor=executor,
        scheduler=scheduler,
        budget=budget,
        max_rate_hz=max_rate,
        resume=resume,
        progress=_progress(),
    )
    _say(format_table(result))
    _say(f"  report in {result.out_dir / 'tune.html'}")
    if _json_wanted():
        _emit_json(json.loads((result.out_dir / "tune.json").read_text(encoding="utf-8")))
    sys.exit(EXIT_PASSED if result.passed else EXIT_FAILED)


@cli.command()
@common_options
@click.argument("urdf", type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option(
    "--package",
    "packages",
    multiple=True,
    metavar="NAME=DIR",
    help="Resolve package://NAME/ to DIR (repeatable).",
)
@click.option("--frame", default=None, metavar="LINK", help="Task frame (default: the tip).")
@click.option(
    "--base",
    default=None,
    metavar="LINK",
    help="With --frame: only the joints of the chain from LINK to the frame are flexible and "
    "actuated, every other joint locked (default: the chain from the root to --frame).",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Scenario file to write (default: <robot name>_start.yaml in the current folder).",
)
@click.option(
    "--tune/--no-tune",
    "do_tune",
    default=True,
    show_default=True,
    help="Tune the gains (rlfj tune) on the written scenario.",
)
@click.option(
    "--budget", type=int, default=12, show_default=True, help="tune's simulations at most."
)
@click.option("--jobs", type=int, default=None, help="tune's worker processes.")
@click.option(
    "--identification",
    is_flag=True,
    help="Write an excitation experiment for `rlfj identify` instead (multi-sines per joint "
    "within the joint limits and a torque bound; default file <robot>_identification.yaml).",
)
@click.option(
    "--torque-bound",
    type=float,
    default=None,
    metavar="NM",
    help="With --identification: |u| at most [N m] on every joint.",
)
@click.option(
    "--guess",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    default=None,
    metavar="SCENARIO",
    help="With --identification: design around this scenario's robot.joints and start.",
)
@click.option(
    "--joints",
    "joints_file",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    default=None,
    metavar="FILE",
    help="Your joints: a YAML file with the keys of robot.joints (default and per joint "
    "stiffness, damping, rotor_inertia). They are kept; rate, dt and gains follow from them. "
    "Without it the joints are invented placeholders.",
)
@click.option(
    "--xacro-arg",
    "xacro_args",
    multiple=True,
    metavar="NAME:=VALUE",
    help="An argument of a .xacro description (repeatable).",
)
@click.option(
    "--inertia-from-meshes",
    "density",
    type=float,
    default=None,
    metavar="DENSITY",
    help="Links without <inertial> get mass, centre of mass and inertia from their collision "
    "(else visual) geometry at DENSITY kg/m^3.",
)
@_errors_to_exit
def init(
    urdf: Path,
    packages: tuple[str, ...],
    frame: str | None,
    base: str | None,
    out: Path | None,
    do_tune: bool,
    budget: int,
    jobs: int | None,
    joints_file: Path | None,
    xacro_args: tuple[str, ...],
    density: float | None,
    identification: bool = False,
    torque_bound: float | None = None,
    guess: Path | None = None,
) -> None:
    """Write a commented starting scenario for the arm of URDF: actuated joints (grippers
    locked), a tip frame and task, joint stiffness, damping and rotor inertia for the arm's
    size, a step, a trajectory inside the reach, the controller, criteria, and gains from
    `rlfj tune`. Exit 0 when the written scenario passes its criteria (or with --no-tune)."""
    from rlfj.errors import UsageError
    from rlfj.scenario.init import PLACEHOLDER_NOTE, initialize, read_joints, scaffold

    pk: dict[str, str] = {}
    for item in packages:
        name, sep, directory = item.partition("=")
        if not sep or not name or not directory:
            raise UsageError(f"--package {item!r}: expected NAME=DIR")
        pk[name] = str(Path(directory).resolve())
    if identification:  # issue 28: the excitation experiment
        from rlfj.tools.excitation import experiment_yaml_text, identification_experiment

        data = identification_experiment(
            urdf.resolve(), pk, frame=frame, torque_bound=torque_bound, guess=guess
        )
        path = out if out is not None else Path(f"{data['name']}.yaml")
        path.write_text(experiment_yaml_text(data, urdf))
        _say(
            f"wrote {path} ({len(data['robot']['joints']) - 1} joints): run it with "
            f"`rlfj run {path}`, then on the robot; identify with `rlfj identify`"
        )
        return
    from rlfj.model.xacro import parse_xacro_args

    if density is not None and not density > 0:
        raise UsageError(f"{density!r} is not a positive density", option="inertia_from_meshes")
    if do_tune:  # tune's cases run on the local pool: its server imports while the arm loads
        _start_pool()
    jk: dict[str, Any] = {
        "base": base,
        "xacro_args": parse_xacro_args(xacro_args),
        "inertia_from_meshes": density,
    }
    if joints_file is not None:
        jk.update(joints=read_joints(joints_file), joints_source=str(joints_file))
    name = scaffold(urdf.resolve(), pk, frame=frame, **jk).data["name"] if out is None else ""
    path = out if out is not None else Path(f"{name}.yaml")
    sc, result = initialize(
        urdf.resolve(),
        path,
        pk,
        frame,
        tune=do_tune,
        budget=budget,
        jobs=jobs,
        progress=_progress(),
        **jk,
    )
    _say(f"wrote {path} ({sc.model.ndof} joints, tip {sc.tip})")
    for note in sc.notes:
        _say(f"  note: {note}")
    if sc.user_joints:
        _say(f"  joints: yours from {joints_file}, kept as given")
    else:
        _say(f"  note: {PLACEHOLDER_NOTE}")
    if result is None:
        return
    if result.best is None:
        _say(f"tune found no gains whose full run completed; {path} keeps the starting gains")
    for note in result.notes:
        _say(f"  tune: {note}")
    _say(
        f"tuned {path}: {'passes' if result.passed else 'does not pass'} its criteria "
        f"({result.runs} simulations; report in {result.out_dir / 'tune.html'})"
    )
    sys.exit(EXIT_PASSED if result.passed else EXIT_FAILED)


@cli.command()
@common_options
@click.argument("scenarios", nargs=-1, type=click.Path(dir_okay=False, path_type=Path))
@_errors_to_exit
def warmup(scenarios: tuple[Path, ...]) -> None:
    """Compile rlfj's kernels into numba's cache and its modules to bytecode, so that the
    first run is as fast as the next: run each of SCENARIOS (none: two built-in arms, planar
    and 7-joint) for a few control samples.
    `make` does this after installing."""
    from rlfj._accel.jit import cache_location
    from rlfj.model.kinematics_kernels import task_eval
    from rlfj.tools.warmup import warm_up

    for name, seconds in warm_up(scenarios):
        _say(f"{name}: {seconds:.1f} s")
    _say(f"numba cache: {cache_location(task_eval)}")


@cli.group()
@common_options
def server() -> None:
    """rlfj's background server: it keeps rlfj's libraries loaded (numpy, numba and its
    kernels' target, DART, the schema, the writer's mcap and rerun) so that `rlfj run` and
    `rlfj validate` start at once instead of after a second and a half. The first `rlfj run`
    starts one; it serves this installation as it is (edit rlfj, install a package or change
    NUMBA_*/RLFJ_* variables and the next command starts a new one), only this user, and exits
    after RLFJ_SERVER_IDLE_S seconds idle (default 900). RLFJ_SERVER=0 or --no-server: never
    use or start one."""


@server.command("start")
@common_options
@json_option
def server_start() -> None:
    """Start the server for this installation (unless it is up) and wait until it serves."""
    from rlfj.tools.server.client import start

    path, status = start()
    if status is None:
        raise click.ClickException(f"the server did not start (socket {path})")
    _server_says(path, status)


@server.command("status")
@common_options
@json_option
def server_status() -> None:
    """The servers up for this user: pid, commands served, running, idle timeout."""
    from rlfj.tools.server.client import request, servers

    found = [(p, request(p, "status")) for p in servers()]
    up = [(p, st) for p, st in found if st is not None]
    if _json_wanted():
        _emit_json([{**st, "socket": str(p)} for p, st in up])
        return
    if not up:
        _say("no rlfj server is up")
    for path, status in up:
        _server_says(path, status)


@server.command("stop")
@common_options
@json_option
def server_stop() -> None:
    """Stop this user's servers (each ends when the commands it runs have ended)."""
    from rlfj.tools.server.client import request, servers

    stopped = [(p, st) for p in servers() if (st := request(p, "stop")) is not None]
    if _json_wanted():
        _emit_json([{**st, "socket": str(p)} for p, st in stopped])
        return
    _say(f"stopped {len(stopped)} rlfj server{'s' if len(stopped) != 1 else ''}")


def _server_says(path: Path, status: dict[str, Any]) -> None:
    if _json_wanted():
        _emit_json({**status, "socket": str(path)})
        return
    _say(
        f"rlfj server pid {status['pid']}: {status['served']} commands served, "
        f"{status['running']} running, exits after {status['idle_s']:g} s idle ({path})"
    )


@contextmanager
def _switches(*switches: tuple[str, str | None, str]) -> Iterator[None]:
    """Options that stand for environment switches, each ``(env, choice, off)``: ``off`` sets
    ``env`` to 0 for this command (and the processes it starts), another choice to 1, None
    leaves it alone; the environment is as it was afterwards."""
    old = {env: os.environ.get(env) for env, choice, _ in switches if choice is not None}
    for env, choice, off in switches:
        if choice is not None:
            os.environ[env] = "0" if choice == off else "1"
    try:
        yield
    finally:
        for env, value in old.items():
            if value is None:
                os.environ.pop(env, None)
            else:
                os.environ[env] = value


# --------------------------------------------------------------------------- identify (issue 28)


@cli.command()
@common_options
@click.argument("log", type=click.Path(path_type=Path))
@click.option(
    "--scenario",
    "scenario",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="The scenario whose robot.joints are identified (its URDF names the joints).",
)
@click.option(
    "--map",
    "log_map",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Log map YAML: which topic/columns hold link q, motor θ, torque u (and τ_J), and the "
    "joint names (default: /joint_states, /motor_states).",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write SCENARIO with robot.joints replaced by the identified values.",
)
@click.option(
    "--report-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Where identify.json and identify.html go (default: reports/identify/<name>/).",
)
@click.option(
    "--friction",
    type=click.Choice(["none", "viscous", "coulomb", "both"]),
    default="none",
    show_default=True,
    help="Rotor friction regressors to add to the rotor equation.",
)
@click.option("--cutoff", type=float, default=None, metavar="HZ", help="The filter's f_c.")
@click.option("--rate", type=float, default=None, metavar="HZ", help="The grid's rate.")
@json_option
@_errors_to_exit
def identify(
    log: Path,
    scenario: Path,
    log_map: Path | None,
    out: Path | None,
    report_dir: Path | None,
    friction: str,
    cutoff: float | None,
    rate: float | None,
) -> None:
    """Identify each joint's stiffness K, damping D and rotor inertia B from a recorded LOG
    (a ROS 2 bag folder, an MCAP with sensor_msgs/msg/JointState or foxglove.JointStates,
    a run.mcap, or CSV/Parquet with --map): least squares on B θ̈ + D(θ̇ − q̇) + K(θ − q) = u.
    Writes identify.json and identify.html, and with --out the scenario with the identified
    joints. Exit 0 when every joint is identified, 1 when the log is refused (it does not
    excite a parameter), 2 for a bad log or bad usage."""
    from rlfj.tools.identify import IdentificationRefused, IdentifyOptions, format_table
    from rlfj.tools.identify import identify as run_identify

    options = IdentifyOptions(cutoff_hz=cutoff, friction=friction)
    try:
        result = run_identify(log, scenario, log_map, out, report_dir, options, rate_hz=rate)
    except IdentificationRefused as exc:
        res = exc.result  # type: ignore[attr-defined]
        if _json_wanted():
            _emit_json(json.loads(res.json_path.read_text()))
        _say(format_table(res.identification), err=True)
        _say(f"wrote {res.json_path} and {res.report_path}", err=True)
        sys.exit(EXIT_FAILED)
    if _json_wanted():
        _emit_json(json.loads(result.json_path.read_text()))
    _say(format_table(result.identification))
    if result.scenario_out is not None:
        _say(f"wrote {result.scenario_out}")
    _say(f"wrote {result.json_path} and {result.report_path}")


def main() -> None:
    """The ``rlfj`` console script: ``run`` and ``validate`` in rlfj's background server when
    one is up (:mod:`rlfj.tools.server`), else here."""
    args = sys.argv[1:]
    if any(a in ("run", "validate") for a in args):  # else no server: skip its client's imports
        from rlfj.tools.server.client import run_served

        code = run_served(args)
        if code is not None:
            sys.exit(code)
    run_command_line(args)


def run_command_line(args: list[str]) -> None:
    """The command line ``rlfj ARGS`` in this process (internal errors exit 3 in
    :class:`_Group`)."""
    try:
        cli(args=args, prog_name="rlfj")
    except KeyboardInterrupt:  # pragma: no cover
        click.echo("interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
