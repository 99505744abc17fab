"""The ``rlfj`` command line: one thin command per library call.

Exit codes: 0 every criterion passed; 1 a criterion failed or the run diverged / was
interrupted / timed out; 2 a bad scenario, a bad file or bad usage.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable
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
from rlfj.verdicts.outcome import RunSummary

F = TypeVar("F", bound=Callable[..., Any])


def _errors_to_exit(fn: F) -> F:
    """Library errors become clean messages and exit code 2, never a traceback."""

    @wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except ScenarioError as exc:
            for item in exc.items:
                click.echo(_item_words(item), err=True)
            sys.exit(2)
        except UsageError as exc:  # the library names a parameter: say the flag
            click.echo(f"error: {_usage_words(exc)}", err=True)
            sys.exit(2)
        except LogError as exc:  # the library names the parameter that reads it anyway
            flag = f" (CLI: --{exc.option.replace('_', '-')})" if exc.option else ""
            click.echo(f"error: {exc}{flag}", err=True)
            sys.exit(2)
        except RlfjError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)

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


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rlfj")
def cli() -> None:
    """Simulate and regression-test controllers of rigid-link, flexible-joint robot arms.

    A scenario file (YAML) names a robot (URDF), its joint stiffness, damping and rotor
    inertia, a task space, a desired trajectory, a controller and pass/fail criteria.
    """


def format_verdict(summary: dict[str, Any]) -> str:
    """The short verdict table ``rlfj run`` prints."""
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
    "--set",
    "sets",
    multiple=True,
    metavar="KEY.PATH=VALUE",
    help="Override a scenario key (value read as YAML), e.g. controller.gains.beta=200;"
    " repeatable.",
)
@_errors_to_exit
def run(scenario: Path, out_dir: Path | None, no_report: bool, sets: tuple[str, ...]) -> None:
    """Simulate SCENARIO and write summary.json, run.mcap, run.rrd and the report. The theory
    findings (the stability prediction among them) are printed before the run starts."""
    from rlfj._accel.jit import cache_is_cold
    from rlfj.runner import run_scenario
    from rlfj.scenario.single import single_scenario

    scn = single_scenario(scenario, sets)
    if cache_is_cold():
        click.echo(
            "rlfj: compiling the numba kernels into their cache first (about 20 s, once; "
            "`rlfj warmup` does it ahead)",
            err=True,
        )
    result = run_scenario(
        scn,
        out_dir,
        report=not no_report,
        announce=click.echo,
        on_theory=lambda findings: click.echo(format_theory(findings)),
    )
    click.echo(format_verdict(result.summary))
    if result.out_dir is not None:
        click.echo(f"  outputs in {result.out_dir}")
    sys.exit(0 if result.passed else 1)


@cli.command()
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
@_errors_to_exit
def validate(files: tuple[Path, ...], sets: tuple[str, ...], schema_only: bool) -> None:
    """Check scenario FILES as `rlfj run` does before its first step, without simulating: the
    schema, every point of a sweep, the robot description, joint, task, trajectory, controller
    and fault keys, the initial IK, J_a at t = 0 and the integration step; an error_ball window
    shorter than one lap of a periodic trajectory is a warning. Every error is printed as
    FILE:LINE:COL: key: message (exit 2); warnings are printed and pass (exit 0)."""
    from rlfj.scenario.validate import validate_paths

    checks = validate_paths(list(files), sets, schema_only=schema_only)
    for fc in checks:
        for item in fc.errors:
            click.echo(_item_words(item), err=True)
    for fc in checks:
        for w in fc.warnings:
            click.echo(f"{fc.path}: warning: {w}")
        if fc.ok:
            click.echo(f"{fc.path}: ok")
    if not all(fc.ok for fc in checks):
        sys.exit(2)


@cli.command()
def schema() -> None:
    """Print the scenario JSON Schema (for editor completion)."""
    from rlfj.scenario.load import json_schema

    click.echo(json.dumps(json_schema(), indent=2))


@cli.command()
@click.argument("run_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--recover", is_flag=True, help="Render what precedes the damage of a damaged log, and say so."
)
@_errors_to_exit
def report(run_dir: Path, recover: bool) -> None:
    """Render RUN_DIR/report.html and report.md from RUN_DIR/run.mcap alone."""
    from rlfj.outputs.report import render_report

    html, md = render_report(run_dir, recover=recover)
    click.echo(f"wrote {html}\nwrote {md}")


@cli.command()
@click.argument("mcap", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--format", "fmt", type=click.Choice(["parquet", "csv"]), required=True, help="Output format."
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Output file (default: next to the log, run.parquet / run.csv).",
)
@click.option(
    "--recover",
    is_flag=True,
    help="From a damaged log, export the complete messages before the damage.",
)
@_errors_to_exit
def export(mcap: Path, fmt: str, out: Path | None, recover: bool) -> None:
    """Export a run log (MCAP) as one row per control sample, one column per signal."""
    import warnings

    from rlfj.outputs.io import export_run

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = export_run(mcap, fmt, out, recover=recover)  # type: ignore[arg-type]
    for w in caught:
        click.echo(f"warning: {w.message}", err=True)
    click.echo(f"wrote {path}")


@cli.command()
@click.argument("run_dir", type=click.Path(file_okay=False, path_type=Path))
@_errors_to_exit
def view(run_dir: Path) -> None:
    """Open RUN_DIR/run.rrd in the rerun viewer."""
    from rlfj.outputs.sinks.rerun_sink import view_run

    view_run(run_dir)


@cli.command()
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
@_errors_to_exit
def compare(
    paths: tuple[Path, ...],
    controllers: str | None,
    out_dir: Path | None,
    duration: float | None,
    no_timing: bool,
) -> None:
    """Compare runs side by side: a table of errors, effort and controller compute time, and
    an HTML page with overlaid ||e|| and u.

    \b
    rlfj compare SCENARIO --controller a,b,c   one scenario under each controller
    rlfj compare RUN_DIR_A RUN_DIR_B ...       finished runs (their run.mcap)
    rlfj compare SCENARIO_A SCENARIO_B ...     scenario files, each run as written
    """
    from rlfj.tools import compare as cmp
    from rlfj.errors import UsageError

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
    click.echo(result.table())
    click.echo(f"wrote {written['html']}")


@cli.command()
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
    help="A local process pool or a Dask distributed cluster.",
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
) -> None:
    """Run every scenario and sweep point in PATHS (files, directories, globs), each in its own
    folder under --out; write suite.json, suite.md and (with --junit) JUnit XML.

    Exit 0 only when every case met its expectation (an `expect: fail` scenario by failing)."""
    from rlfj.tools.suite import run_suite

    if update_baseline and baseline is None:
        raise UsageError("--update-baseline needs --baseline FILE")
    if scheduler and executor != "dask":
        raise UsageError("--scheduler needs --executor dask")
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
    )
    click.echo(result.suite_md.read_text().split("\n### ")[0].rstrip())
    click.echo(
        f"\nwrote {result.suite_json} and {result.suite_md}"
        + (f" and {result.junit}" if result.junit else "")
    )
    sys.exit(0 if result.passed else 1)


@cli.command()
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
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Tuned scenario to write (default: SCENARIO's name with .tuned.yaml).",
)
@click.option("--jobs", type=int, default=None, help="Worker processes (default: CPU count).")
@click.option(
    "--executor", type=click.Choice(["local", "dask"]), default="local", show_default=True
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
    when the tuned scenario passes, 1 when the budget ran out with no passing run."""
    from rlfj.tools.suite.progress import make_progress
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
        progress=make_progress(),
    )
    click.echo(format_table(result))
    click.echo(f"  report in {result.out_dir / 'tune.html'}")
    sys.exit(0 if result.passed else 1)


@cli.command()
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
    from rlfj.model.xacro import parse_xacro_args
    from rlfj.tools.suite.progress import make_progress

    if density is not None and not density > 0:
        raise UsageError(f"{density!r} is not a positive density", option="inertia_from_meshes")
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
        progress=make_progress(),
        **jk,
    )
    click.echo(f"wrote {path} ({sc.model.ndof} joints, tip {sc.tip})")
    for note in sc.notes:
        click.echo(f"  note: {note}")
    if sc.user_joints:
        click.echo(f"  joints: yours from {joints_file}, kept as given")
    else:
        click.echo(f"  note: {PLACEHOLDER_NOTE}")
    if result is None:
        return
    if result.best is None:
        click.echo(f"tune found no gains whose full run completed; {path} keeps the starting gains")
    for note in result.notes:
        click.echo(f"  tune: {note}")
    click.echo(
        f"tuned {path}: {'passes' if result.passed else 'does not pass'} its criteria "
        f"({result.runs} simulations; report in {result.out_dir / 'tune.html'})"
    )
    sys.exit(0 if result.passed else 1)


@cli.command()
@click.argument("scenarios", nargs=-1, type=click.Path(dir_okay=False, path_type=Path))
@_errors_to_exit
def warmup(scenarios: tuple[Path, ...]) -> None:
    """Compile rlfj's kernels into numba's cache, so that the first run is as fast as the
    next: run each of SCENARIOS (none: two built-in arms, planar and 7-joint) for a few control
    samples.
    `pip install -e .` does this while it builds, `make` after installing."""
    from rlfj._accel.jit import cache_location
    from rlfj.tools.warmup import warm_up

    for name, seconds in warm_up(scenarios):
        click.echo(f"{name}: {seconds:.1f} s")
    click.echo(f"numba cache: {cache_location()}")


def main() -> None:
    try:
        cli(prog_name="rlfj")
    except KeyboardInterrupt:  # pragma: no cover
        click.echo("interrupted", err=True)
        sys.exit(130)
    except Exception as exc:  # noqa: BLE001 - never a traceback for a user
        if os.environ.get("RLFJ_DEBUG"):
            raise
        click.echo(
            f"rlfj: internal error: {type(exc).__name__}: {exc} (set RLFJ_DEBUG=1 for a traceback)",
            err=True,
        )
        sys.exit(1)


if __name__ == "__main__":  # pragma: no cover
    main()
