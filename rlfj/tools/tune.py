"""``rlfj tune``: gains of the paper's controller that pass a scenario's criteria.

1. **Screen.** The scenario is built once and linearised at its operating points
   (:mod:`rlfj.controllers.stability`); every candidate of a grid, the scale of beta (beta_1..3
   together) against k_a, is classified in milliseconds (stable, chattering, unstable). When no
   candidate of the grid is stable the filter gain gamma is halved (up to twice) and, within
   ``max_rate_hz``, the controller rate doubled, and the grid screened again. The last grid is
   the stability map of the report.
2. **Short runs.** The robust stable candidates (stable, with their neighbours on the grid
   stable too), the largest beta of each k_a first (the paper's error ball shrinks as beta
   grows), are simulated for part of the scenario's duration, as suite cases on the suite's
   executors (local pool or Dask; ``--resume`` skips finished ones). A short run's score is
   its largest ||e|| over its last 40 %; a diverged run is out.
3. **Refine.** Around the best short run, beta and k_a times 0.6 and 1.6 (when stable).
4. **Full runs.** The best few by score run the whole scenario with its own criteria; the
   tuned gains are those of the passing run with the smallest error ball (or, when none
   passes, of the best failing one).

Outputs: the tuned scenario (the file's own keys with ``controller.gains`` and ``rate`` set and a
comment header on what was searched and found), and in the tune folder ``tune.json``,
``tune.md``, ``tune.html`` with ``stability_map.png`` (beta against k_a, coloured by class,
the error ball of the simulated candidates written on them), and each case's folder.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rlfj.errors import ModelError, UsageError
from rlfj.outputs.jsonio import write_json_atomic
from rlfj.scenario import schema
from rlfj.scenario.load import Scenario, apply_overrides, load_scenario, parse_override
from rlfj.verdicts.outcome import COMPLETED_RUN, Status

SCALES_BETA = tuple(float(v) for v in np.geomspace(1.0 / 30.0, 30.0, 9))
SCALES_KA = tuple(float(v) for v in np.geomspace(0.1, 10.0, 9))
GAMMA_FACTORS = (1.0, 0.5, 0.25)
#: scales of the task-space gains k1, k2 (and beta with them: F_d scales as a whole), tried in
#: turn when no gamma gives a short run that keeps its bounds (an arm much lighter or heavier
#: than the gains were made for)
OUTER_SCALES = (1.0, 3.0, 0.3, 10.0, 0.1, 0.03, 0.01)
SHORT_FRACTION = 0.3


@dataclass
class Candidate:
    """One point of the search: gains relative to the scenario's, the prediction, and its runs."""

    beta_scale: float
    ka: float
    gamma: float
    rate_hz: float
    dt: float
    outer: float = 1.0  # k1, k2 (and beta) times this
    level: str = ""
    rho: float = math.nan
    robust: bool = False
    short: dict[str, Any] | None = None  # status, score, case
    full: dict[str, Any] | None = None  # status, passed, error ball, case

    def overrides(self, base: Any) -> list[str]:
        beta = [float(b) * self.beta_scale * self.outer for b in _three(base.gains.beta)]
        return [
            f"controller.gains.k1={float(base.gains.k1) * self.outer!r}",
            f"controller.gains.k2={float(base.gains.k2) * self.outer!r}",
            f"controller.gains.beta=[{', '.join(repr(b) for b in beta)}]",
            f"controller.gains.ka={self.ka!r}",
            f"controller.gains.gamma={self.gamma!r}",
            f"controller.rate={self.rate_hz!r}",
            f"simulation.dt={self.dt!r}",
        ]

    def label(self) -> str:
        return (
            f"beta_x{_fmt(self.beta_scale)}-ka_{_fmt(self.ka)}-gamma_{_fmt(self.gamma)}"
            f"-rate_{_fmt(self.rate_hz)}" + (f"-k_x{_fmt(self.outer)}" if self.outer != 1 else "")
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "beta_scale": self.beta_scale,
            "ka": self.ka,
            "gamma": self.gamma,
            "rate_hz": self.rate_hz,
            "dt": self.dt,
            "outer": self.outer,
            "level": self.level,
            "rho": self.rho,
            "robust": self.robust,
            "short": self.short,
            "full": self.full,
        }


@dataclass
class TuneResult:
    """What :func:`tune` found: ``best`` (None when no candidate survived), whether its full
    run passed the criteria, the tuned file and the outputs."""

    scenario: Scenario
    candidates: list[Candidate]
    grid: list[Candidate]
    best: Candidate | None
    passed: bool
    tuned_path: Path | None
    out_dir: Path
    runs: int
    notes: list[str] = field(default_factory=list)
    resumed: int = 0


def _three(v: Any) -> list[float]:
    return [float(x) for x in v] if isinstance(v, list) else [float(v)] * 3


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def tune(
    scenario: str | Path,
    *,
    out: str | Path | None = None,
    out_dir: str | Path | None = None,
    jobs: int | None = None,
    executor: str = "local",
    scheduler: str | None = None,
    budget: int = 24,
    max_rate_hz: float | None = None,
    resume: bool = False,
    progress: Any = None,
) -> TuneResult:
    """Tune the gains of the scenario at ``scenario`` (see the module docstring)."""
    from rlfj.controllers.stability import Gains, loop_of, operating_points
    from rlfj.model.build import build

    if executor == "dask":  # before any work: dask is an extra
        from rlfj.tools.suite.executors import require_dask

        require_dask()
    path = Path(scenario)
    scn = load_scenario(path)
    spec = scn.spec
    if not isinstance(spec.controller, schema.ColbaughGallegos):
        raise UsageError(
            f"{path}: tune searches the gains of colbaugh_gallegos; this scenario's controller "
            f"is {spec.controller.type}"
        )
    if spec.sweep is not None:
        raise UsageError(f"{path}: tune takes one scenario; this file has a sweep")
    if budget < 2:
        raise UsageError("at least 2 runs (one short, one full)", option="budget")
    rate0 = float(spec.controller.rate)
    max_rate = max(rate0, float(max_rate_hz or rate0))
    built = build(scn)
    notes: list[str] = []
    try:
        points = operating_points(built)
    except ModelError as exc:  # the IK along the path failed at a later point: t = 0 alone
        points = operating_points(built, times=[0.0])
        notes.append(f"screened at t = 0 only: {exc}")
    g0 = Gains.from_spec(spec.controller, built.plant.n)
    loop0 = loop_of(built)

    scr = _Screen(points, g0, loop0, float(spec.simulation.dt))

    out_root = Path(out_dir) if out_dir is not None else Path("reports") / "tune" / spec.name
    out_root.mkdir(parents=True, exist_ok=True)
    tuned_path = Path(out) if out is not None else path.with_name(f"{path.stem}.tuned.yaml")
    runner = _Runner(scn, out_root, jobs, executor, scheduler, resume, progress)
    n_full = min(3, max(1, budget // 6))
    n_short = max(1, budget - n_full)
    short_s = min(
        float(spec.simulation.duration), max(1.0, SHORT_FRACTION * spec.simulation.duration)
    )
    rates = [rate0]
    while rates[-1] * 2 <= max_rate:
        rates.append(rates[-1] * 2)
    settings = [(r, o, g0.gamma * gf) for r in rates for o in OUTER_SCALES for gf in GAMMA_FACTORS]
    grid: list[Candidate] = []
    shown: list[Candidate] = []  # the grid of the map: the last one screened with a survivor
    tried: list[Candidate] = []
    alive: list[Candidate] = []
    for rate, outer, gamma in settings:
        if runner.runs >= n_short:
            break
        grid = scr.grid(gamma, rate, outer)
        robust = [c for c in grid if c.robust]
        if not robust:
            continue
        shown = grid
        first = _first_batch(grid, robust, g0, rate0)
        first = first[
            : max(1, min(n_short - runner.runs, max(2, n_short // 3) if not tried else 2))
        ]
        runner.short(first, short_s)
        tried += first
        alive = [c for c in first if c.short and math.isfinite(c.short["score"])]
        if alive:
            if (rate, outer, gamma) != (rate0, 1.0, g0.gamma):
                notes.append(
                    f"the scenario's k1, k2, gamma and rate gave no short run that kept its "
                    f"bounds; searched at gamma = {gamma:g}, {rate:g} Hz, k1 and k2 (and beta) "
                    f"x {outer:g}"
                )
            break
    grid = shown or grid
    if not tried:
        notes.append("no candidate of the grid is predicted stable with a margin")
        result = TuneResult(scn, [], grid, None, False, None, out_root, 0, notes)
        _write_outputs(result, g0)
        return result
    if alive and runner.runs < n_short:
        near = _around(scr, min(alive, key=lambda c: c.short["score"]))  # type: ignore[index]
        near = near[: max(0, n_short - runner.runs)]
        runner.short(near, short_s)
        tried += near
        alive += [c for c in near if c.short and math.isfinite(c.short["score"])]
    ranked = sorted(alive, key=lambda c: c.short["score"])  # type: ignore[index]
    finals = ranked[: max(1, min(n_full, budget - runner.runs))] if ranked else []
    runner.full(finals)
    passing = [c for c in finals if c.full and c.full["passed"]]
    pick = (
        min(passing, key=lambda c: c.full.get("ball") or 0.0)  # type: ignore[union-attr]
        if passing
        else (finals[0] if finals else None)
    )
    passed = bool(pick is not None and pick.full and pick.full["passed"])
    result = TuneResult(
        scn,
        tried,
        grid,
        pick,
        passed,
        tuned_path if pick else None,
        out_root,
        runner.runs,
        notes,
        runner.resumed,
    )
    if pick is not None:
        write_tuned(path, tuned_path, pick, spec, result, g0)
    _write_outputs(result, g0)
    return result


class _Screen:
    """Candidates classified by the linearised closed loop
    (:func:`rlfj.controllers.stability.screen`) on the scenario's operating points, with their
    gains relative to the scenario's ``g0``."""

    def __init__(self, points: Any, g0: Any, loop0: Any, dt: float) -> None:
        from rlfj.controllers.stability import ScreenCache

        self.points, self.g0, self.loop0, self.dt = points, g0, loop0, dt
        # a grid's candidates share the plant's held-command map and, per beta, the law
        self.cache = ScreenCache()

    def gains_of(self, c: Candidate) -> Any:
        g0 = self.g0
        return replace(
            g0,
            beta=g0.beta * c.beta_scale * c.outer,
            ka=c.ka,
            gamma=c.gamma,
            k1=g0.k1 * c.outer,
            k2=g0.k2 * c.outer,
        )

    def loop_for(self, c: Candidate) -> Any:
        from rlfj.controllers.stability import Loop

        dec = max(1, int(round(1.0 / (c.rate_hz * c.dt))))
        lp = self.loop0
        return Loop(c.dt, dec, 1.0 / c.rate_hz, lp.K, lp.D, lp.B)

    def one(self, c: Candidate) -> Candidate:
        from rlfj.controllers.stability import screen

        v = screen(self.points, self.gains_of(c), self.loop_for(c), suggest=False, cache=self.cache)
        c.level, c.rho = v.level, v.rho
        return c

    def grid(self, gamma: float, rate: float, outer: float) -> list[Candidate]:
        """The 9 x 9 grid of beta scales against k_a at ``gamma``, ``rate`` and ``outer``."""
        dt = min(self.dt, 1.0 / rate)
        ka0 = float(self.g0.ka)
        grid = [
            self.one(Candidate(sb, ka0 * sk, gamma, rate, dt, outer))
            for sb in SCALES_BETA
            for sk in SCALES_KA
        ]
        _mark_robust(grid)
        return grid


def _first_batch(grid: list[Candidate], robust: list[Candidate], g0: Any, rate0: float):
    """The first short runs of a grid: the largest robust beta of each k_a column, largest
    first, behind the scenario's own gains when they are predicted bounded."""
    ka0 = float(g0.ka)
    by_ka: dict[float, Candidate] = {}
    for c in robust:
        if c.ka not in by_ka or c.beta_scale > by_ka[c.ka].beta_scale:
            by_ka[c.ka] = c
    first = sorted(by_ka.values(), key=lambda c: (-c.beta_scale, abs(math.log(c.ka / ka0))))
    own = next(
        (
            c
            for c in grid
            if c.level in ("stable", "chattering")
            and math.isclose(c.beta_scale, 1.0)
            and math.isclose(c.ka, ka0)
            and math.isclose(c.gamma, g0.gamma)
            and math.isclose(c.rate_hz, rate0)
            and c.outer == 1.0
        ),
        None,
    )
    return [own, *[c for c in first if c is not own]] if own is not None else first


def _around(scr: _Screen, best: Candidate) -> list[Candidate]:
    """The refinement: beta and k_a of ``best`` times 0.6 and 1.6, those predicted stable."""
    near = []
    for fb, fk in ((1.6, 1.0), (0.6, 1.0), (1.0, 1.6), (1.0, 0.6)):
        c = scr.one(replace(best, beta_scale=best.beta_scale * fb, ka=best.ka * fk, short=None))
        if c.level == "stable":
            near.append(c)
    return near


def _mark_robust(grid: list[Candidate]) -> None:
    """A stable candidate is robust when its neighbours on the grid (beta one step up and
    down, k_a one step either way) are stable too: it is not at the edge of the region."""
    nb, nk = len(SCALES_BETA), len(SCALES_KA)
    level = {(i, j): grid[i * nk + j].level for i in range(nb) for j in range(nk)}
    for i in range(nb):
        for j in range(nk):
            c = grid[i * nk + j]
            near = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))]
            c.robust = c.level == "stable" and all(level.get(p, "stable") == "stable" for p in near)


class _Runner:
    """Runs candidates as suite cases: short runs and full runs, counted against the budget."""

    def __init__(self, scn, out_root, jobs, executor, scheduler, resume, progress) -> None:
        self.scn = scn
        self.out_root = out_root
        self.jobs = jobs
        self.executor = executor
        self.scheduler = scheduler
        self.resume = resume
        self.progress = progress
        self.runs = 0
        self.resumed = 0  # of the runs, those --resume found finished

    def _run(self, named: list[tuple[str, Candidate, list[str]]]) -> dict[str, Any]:
        from rlfj.tools.suite.expansion import Case, case_key
        from rlfj.tools.suite.run import make_executor, run_cases

        if not named:
            return {}
        cases = []
        for name, cand, extra in named:
            ovs = [parse_override(o) for o in [*cand.overrides(self.scn.spec.controller), *extra]]
            scn = apply_overrides(self.scn, ovs)
            values = {"beta_scale": cand.beta_scale, "ka": cand.ka, "gamma": cand.gamma}
            cases.append(Case(name, str(self.scn.path), scn, case_key(scn), values))
        ex = make_executor(self.executor, self.jobs, self.scheduler, report=False)  # type: ignore[arg-type]
        res = run_cases(cases, self.out_root, ex, resume=self.resume, progress=self.progress)
        self.runs += len(cases)
        self.resumed += sum(r.resumed for r in res.results)
        return {r.name: r for r in res.results}

    def short(self, cands: Sequence[Candidate], duration: float) -> None:
        spec = self.scn.spec
        radii = [c.radius for c in spec.criteria if c.type == "error_ball"]
        limit = min(radii) if radii else 1.0
        bounds = [c.model_dump() for c in spec.criteria if c.type == "signal_bound"]
        crit = [
            {"name": "late", "type": "error_ball", "after": 0.6 * duration, "radius": limit},
            *[{k: v for k, v in b.items() if v is not None} for b in bounds],
        ]
        extra = [f"simulation.duration={duration!r}", f"criteria={json.dumps(crit)}"]
        named = [(f"short-{c.label()}", c, extra) for c in cands]
        results = self._run(named)
        for name, c, _ in named:
            r = results[name]
            score = math.inf
            if r.status in COMPLETED_RUN and r.summary:
                crit = r.run_summary.criteria
                late = next(x for x in crit if x["name"] == "late")
                bounds_ok = all(x["passed"] for x in crit if x["name"] != "late")
                if bounds_ok and late["value"] is not None:  # a signal bound broken: out
                    score = float(late["value"])
            c.short = {"status": r.status, "score": score, "case": name}

    def full(self, cands: Sequence[Candidate]) -> None:
        named: list[tuple[str, Candidate, list[str]]] = [
            (f"full-{c.label()}", c, []) for c in cands
        ]
        results = self._run(named)
        for name, c, _ in named:
            r = results[name]
            ball = None
            if r.summary:
                balls = [
                    x["value"]
                    for x in r.run_summary.criteria
                    if x["type"] == "error_ball" and x["value"] is not None
                ]
                ball = max(balls) if balls else None
            c.full = {
                "status": r.status,
                "passed": r.status == Status.PASSED,
                "ball": ball,
                "case": name,
            }


def write_tuned(
    source: Path, target: Path, best: Candidate, spec: Any, result: TuneResult, g0: Any
) -> None:
    """The scenario file's own keys, with the tuned gains, rate and step, and a header."""
    from rlfj.scenario.extends import rebase

    text = source.read_text()
    data = yaml.safe_load(text) or {}
    lead = []  # the file's own opening comments (rlfj init's header) are kept
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        if not line.startswith(("# Tuned by", "# Searched:", "# Found:", "# Note:")):
            lead.append(line)  # (not those of an earlier tune)
    rebase(data, source.resolve().parent, target.resolve().parent)
    ctrl = data.setdefault("controller", {})
    gains = dict(ctrl.get("gains") or {})
    gains["beta"] = [
        float(f"{b * best.beta_scale * best.outer:.4g}") for b in _three(spec.controller.gains.beta)
    ]
    gains["k1"] = float(f"{float(spec.controller.gains.k1) * best.outer:.4g}")
    gains["k2"] = float(f"{float(spec.controller.gains.k2) * best.outer:.4g}")
    gains["ka"] = float(f"{best.ka:.4g}")
    gains["gamma"] = float(f"{best.gamma:.4g}")
    ctrl["gains"] = gains
    ctrl["rate"] = float(best.rate_hz)
    data.setdefault("simulation", {})["dt"] = float(best.dt)
    n_stable = sum(c.level == "stable" for c in result.grid)
    full = best.full or {}
    ball = full.get("ball")
    head = [
        f"# Tuned by `rlfj tune` from {source.name}.",
        f"# Searched: beta x {SCALES_BETA[0]:.3g}..{SCALES_BETA[-1]:.3g} against ka "
        f"{g0.ka * SCALES_KA[0]:.3g}..{g0.ka * SCALES_KA[-1]:.3g} (9 x 9, screened by the "
        f"linearised closed loop: {n_stable} stable) at gamma = {best.gamma:g}, "
        f"{best.rate_hz:g} Hz; {result.runs} simulations.",
        f"# Found: beta x {best.beta_scale * best.outer:.3g}, ka = {best.ka:.4g}"
        + (f", k1 and k2 x {best.outer:g}" if best.outer != 1 else "")
        + f": predicted {best.level} "
        f"(spectral radius {best.rho:.8g}); the full run {full.get('status', '-')}"
        + (f", error ball {ball:.3g}" if ball is not None else "")
        + ".",
        *[f"# Note: {n}" for n in result.notes],
    ]
    body = yaml.safe_dump(data, sort_keys=False, width=100)
    target.write_text("\n".join(head + lead) + "\n" + body)


def _write_outputs(result: TuneResult, g0: Any) -> None:
    out = Path(result.out_dir)
    doc = {
        "rlfj_tune": 1,
        "scenario": result.scenario.spec.name,
        "scenario_file": str(result.scenario.path),
        "passed": result.passed,
        "tuned_file": str(result.tuned_path) if result.tuned_path else None,
        "runs": result.runs,
        "best": result.best.to_dict() if result.best else None,
        "base_gains": {"beta": list(map(float, g0.beta)), "ka": float(g0.ka), "gamma": g0.gamma},
        "grid": [c.to_dict() for c in result.grid],
        "candidates": [c.to_dict() for c in result.candidates],
        "notes": result.notes,
    }
    write_json_atomic(out / "tune.json", doc)
    (out / "tune.md").write_text(format_table(result) + "\n")
    _stability_map(result, out / "stability_map.png")
    _html(result, out / "tune.html")


def format_table(result: TuneResult) -> str:
    """The candidates that ran, as a Markdown table (also what ``rlfj tune`` prints)."""
    lines = [
        f"# tune {result.scenario.spec.name}: {'PASSED' if result.passed else 'FAILED'}",
        "",
        "| beta x | ka | gamma | rate [Hz] | predicted | short run | late max ||e|| | full run "
        "| error ball |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in result.candidates + [c for c in [result.best] if c and c not in result.candidates]:
        s = c.short or {}
        f = c.full or {}
        score = s.get("score")
        lines.append(
            f"| {c.beta_scale:.3g} | {c.ka:.4g} | {c.gamma:g} | {c.rate_hz:g} | {c.level} | "
            f"{s.get('status', '-')} | "
            f"{'-' if score is None or not math.isfinite(score) else f'{score:.3g}'} | "
            f"{f.get('status', '-')} | "
            f"{'-' if f.get('ball') is None else format(f['ball'], '.3g')} |"
        )
    if result.best is not None:
        lines += ["", f"tuned: {result.tuned_path} ({result.runs} simulations)"]
    lines += [f"note: {n}" for n in result.notes]
    return "\n".join(lines)


def _stability_map(result: TuneResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    nb, nk = len(SCALES_BETA), len(SCALES_KA)
    codes = {"stable": 0, "chattering": 1, "unstable": 2}
    img = np.full((nb, nk), 2.0)
    for i in range(nb):
        for j in range(nk):
            if result.grid:
                img[i, j] = codes.get(result.grid[i * nk + j].level, 2)
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    cmap = ListedColormap(["#4caf50", "#ffb300", "#e53935"])
    ax.imshow(img, origin="lower", cmap=cmap, vmin=0, vmax=2, aspect="auto")
    ax.set_xticks(range(nk), [f"{result.grid[j].ka:.2g}" for j in range(nk)] if result.grid else [])
    ax.set_yticks(range(nb), [f"{s:.2g}" for s in SCALES_BETA])
    ax.set_xlabel("k_a")
    ax.set_ylabel("beta / scenario's beta")
    gamma = result.grid[0].gamma if result.grid else float("nan")
    rate = result.grid[0].rate_hz if result.grid else float("nan")
    ax.set_title(
        f"{result.scenario.spec.name}: green stable, amber chattering, red unstable\n"
        f"(gamma = {gamma:g}, {rate:g} Hz; numbers: error ball of the runs)",
        fontsize=9,
    )
    for c in result.candidates:
        f = c.full or {}
        s = c.short or {}
        val = f.get("ball") if f.get("ball") is not None else s.get("score")
        try:
            i = min(range(nb), key=lambda k: abs(math.log(SCALES_BETA[k] / c.beta_scale)))
            j = min(range(nk), key=lambda k: abs(math.log(result.grid[k].ka / c.ka)))
        except (ValueError, IndexError):
            continue
        txt = "x" if val is None or not math.isfinite(val) else f"{val:.2g}"
        ax.text(
            j,
            i,
            txt,
            ha="center",
            va="center",
            fontsize=7,
            fontweight="bold" if c is result.best else "normal",
        )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _html(result: TuneResult, path: Path) -> None:
    import html

    rows = format_table(result).splitlines()
    table = "\n".join(html.escape(r) for r in rows)
    path.write_text(
        "<!doctype html><meta charset='utf-8'><title>rlfj tune</title>"
        f"<h1>tune {html.escape(result.scenario.spec.name)}</h1>"
        "<img src='stability_map.png' alt='stability map'>"
        f"<pre>{table}</pre>\n"
    )
