"""``rlfj tune``: gains of the paper's controller that pass a scenario's criteria.

The analysis orders the candidates; the simulation decides.

1. **Screen.** The scenario is built once and linearised at its operating points
   (:mod:`rlfj.controllers.stability`); every candidate of a grid, the scale of beta
   (beta_1..3 together) against k_a, is classified over the path in milliseconds (stable,
   chattering, unstable; and its growth over the path).
2. **Escalate.** Grids are screened setting after setting (:func:`escalation`): the
   scenario's own, then gamma halved, the task gains k1, k2 scaled, the controller rate
   doubled (dt at most a period), dt halved, lambda and sigma scaled, then rates, task gains
   and gammas together.
3. **Short runs.** Of a grid with candidates predicted bounded, the robust stable ones (their
   grid neighbours stable too, the largest beta of each k_a first), then the other stable and
   chattering ones, are simulated for part of the scenario's duration, as suite cases on the
   suite's executors (local pool or Dask; ``--resume`` skips finished ones). After
   :data:`QUIET` grids in a row with nothing predicted bounded, the candidates predicted
   unstable are simulated too, the smallest growth over the path first. A short run's score
   is its largest ||e|| over its last 40 %; a run that diverged or broke a bound is out.
4. **Refine, full runs.** Around the best short run, beta and k_a times 0.6 and 1.6; the best
   by score run the whole scenario with its own criteria. The first passing full run ends the
   search; else it goes on to the next setting until the budget is spent. Then the tuned gains
   are those of the passing run with the smallest error ball, or (none passed) of the best
   failing one, and a note says what was tried and the best run.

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
#: without --max-rate, tune may raise the controller rate up to this many times the scenario's
RATE_ESCALATION = 4.0
#: settings screened in a row with no candidate predicted bounded before tune simulates the
#: most promising of what it screened (predicted unstable, by growth over the path): the
#: one-change-at-a-time settings of :func:`escalation` are all screened first (a screen costs
#: milliseconds per candidate, a simulation seconds)
QUIET = 16
LAMBDA_SCALES = (0.3, 3.0)
SIGMA_SCALES = (10.0, 0.1)


def escalation(
    rate0: float, max_rate: float, dt0: float, gamma0: float
) -> list[tuple[float, float, float, float, float, float]]:
    """The settings tune screens and simulates in turn, (rate, dt, k1/k2 scale, gamma,
    lambda scale, sigma scale), each a 9 x 9 grid of beta against k_a: the scenario's own; then
    one change at a time, gamma halved (twice), the task gains k1, k2 (and beta) scaled
    (:data:`OUTER_SCALES`), the controller rate doubled up to ``max_rate`` (dt no larger than a
    period), dt halved at the same rate, lambda and sigma scaled; then the rates with the gammas
    and task gains together. Duplicates dropped, the order kept."""
    rates = [rate0]
    while rates[-1] * 2 <= max_rate * (1 + 1e-9):
        rates.append(rates[-1] * 2)

    def at(rate: float, dt_div: float = 1.0) -> tuple[float, float]:
        return rate, min(dt0, 1.0 / rate) / dt_div

    out: list[tuple[float, float, float, float, float, float]] = []
    r0, d0 = at(rate0)
    out.append((r0, d0, 1.0, gamma0, 1.0, 1.0))
    out += [(r0, d0, 1.0, gamma0 * gf, 1.0, 1.0) for gf in GAMMA_FACTORS[1:]]
    out += [(r0, d0, o, gamma0, 1.0, 1.0) for o in OUTER_SCALES[1:]]
    out += [(*at(r), 1.0, gamma0, 1.0, 1.0) for r in rates[1:]]
    out += [(*at(rate0, 2.0), 1.0, gamma0, 1.0, 1.0)]
    out += [(r0, d0, 1.0, gamma0, ls, 1.0) for ls in LAMBDA_SCALES]
    out += [(r0, d0, 1.0, gamma0, 1.0, ss) for ss in SIGMA_SCALES]
    out += [
        (*at(r), o, gamma0 * gf, 1.0, 1.0)
        for r in rates
        for o in OUTER_SCALES
        for gf in GAMMA_FACTORS
    ]
    seen: set[tuple[float, ...]] = set()
    uniq = []
    for st in out:
        if st not in seen:
            seen.add(st)
            uniq.append(st)
    return uniq


@dataclass
class Candidate:
    """One point of the search: gains relative to the scenario's, the prediction, and its runs."""

    beta_scale: float
    ka: float
    gamma: float
    rate_hz: float
    dt: float
    outer: float = 1.0  # k1, k2 (and beta) times this
    lam_scale: float = 1.0  # lambda times this
    sigma_scale: float = 1.0  # sigma_1..3 times this
    level: str = ""
    rho: float = math.nan
    growth: float = math.nan  # the predicted average growth over the path [1/s]
    robust: bool = False
    short: dict[str, Any] | None = None  # status, score, case
    full: dict[str, Any] | None = None  # status, passed, error ball, case

    def overrides(self, base: Any) -> list[str]:
        beta = [float(b) * self.beta_scale * self.outer for b in _three(base.gains.beta)]
        extra = []
        if self.lam_scale != 1.0:
            extra.append(f"controller.gains.lambda={float(base.gains.lambda_) * self.lam_scale!r}")
        if self.sigma_scale != 1.0:
            sig = [float(v) * self.sigma_scale for v in _three(base.gains.sigma)]
            extra.append(f"controller.gains.sigma=[{', '.join(repr(v) for v in sig)}]")
        return extra + [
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
            f"-rate_{_fmt(self.rate_hz)}"
            + (f"-k_x{_fmt(self.outer)}" if self.outer != 1 else "")
            + (f"-dt_{_fmt(self.dt)}" if self.dt * self.rate_hz < 0.99 else "")
            + (f"-lambda_x{_fmt(self.lam_scale)}" if self.lam_scale != 1 else "")
            + (f"-sigma_x{_fmt(self.sigma_scale)}" if self.sigma_scale != 1 else "")
        )

    def setting(self) -> str:
        """What of the search this candidate changed besides beta and k_a, in words."""
        return (
            f"gamma {self.gamma:g}, {self.rate_hz:g} Hz, dt {self.dt:g} s"
            + (f", k1 k2 x {self.outer:g}" if self.outer != 1 else "")
            + (f", lambda x {self.lam_scale:g}" if self.lam_scale != 1 else "")
            + (f", sigma x {self.sigma_scale:g}" if self.sigma_scale != 1 else "")
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "beta_scale": self.beta_scale,
            "ka": self.ka,
            "gamma": self.gamma,
            "rate_hz": self.rate_hz,
            "dt": self.dt,
            "outer": self.outer,
            "lambda_scale": self.lam_scale,
            "sigma_scale": self.sigma_scale,
            "level": self.level,
            "rho": self.rho,
            "growth_per_s": self.growth,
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
    max_rate = max(rate0, float(max_rate_hz or RATE_ESCALATION * rate0))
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
    short_s = min(
        float(spec.simulation.duration), max(1.0, SHORT_FRACTION * spec.simulation.duration)
    )
    settings = escalation(rate0, max_rate, float(spec.simulation.dt), g0.gamma)
    grid: list[Candidate] = []
    shown: list[Candidate] = []  # the grid of the map: that of the best run
    tried: list[Candidate] = []
    finals: list[Candidate] = []
    seen: set[str] = set()
    pool: list[Candidate] = []  # candidates predicted unstable, not simulated yet
    n_settings = 0
    quiet = 0  # settings screened in a row with nothing predicted bounded

    def attempt(batch: list[Candidate], grid_of: list[Candidate]) -> bool:
        """Short runs of ``batch``; around the best surviving one, refinement; the best in
        full. True when a full run passed."""
        nonlocal shown
        batch = [c for c in batch if c.label() not in seen]
        if not batch:
            return False
        runner.short(batch, short_s)
        tried.extend(batch)
        seen.update(c.label() for c in batch)
        alive = [c for c in batch if c.short and math.isfinite(c.short["score"])]
        if not alive:
            return False
        shown = grid_of
        room = budget - runner.runs - 1
        if room > 0:  # around the best short run, the best predicted first
            near = [c for c in _around(scr, min(alive, key=_score)) if c.label() not in seen]
            near = near[: min(room, 2)]
            runner.short(near, short_s)
            tried.extend(near)
            seen.update(c.label() for c in near)
            alive += [c for c in near if c.short and math.isfinite(c.short["score"])]
        pool_full = sorted(alive, key=_score)[: max(0, min(n_full, budget - runner.runs))]
        pool_full = [c for c in pool_full if c.full is None]
        runner.full(pool_full)
        finals.extend(pool_full)
        return any(c.full and c.full["passed"] for c in pool_full)

    def room_for(k: int) -> int:
        left = budget - runner.runs
        return max(0, min(k, left - 1 if left >= 2 else left))  # one kept for a full run

    passed_at: Candidate | None = None
    for rate, dt, outer, gamma, lam, sig in settings:
        if runner.runs >= budget:
            break
        n_settings += 1
        grid = scr.grid(gamma, rate, outer, dt, lam, sig)
        if not shown:
            shown = grid
        ranked = [c for c in rank(grid, g0, rate0) if c.label() not in seen]
        bounded = [c for c in ranked if c.level != "unstable"]
        pool += [c for c in ranked if c.level == "unstable"]
        if bounded:
            quiet = 0
            k = max(2, (budget - n_full) // 3) if not tried else 2
            batch = bounded[: room_for(k)]
        else:
            # nothing predicted bounded here: after QUIET such settings, simulate the most
            # promising of all screened so far (the analysis orders, it does not veto)
            quiet += 1
            batch = []
            if quiet >= QUIET:
                pool.sort(key=_predicted)
                batch = [c for c in pool if c.label() not in seen][: room_for(2)]
        if batch and attempt(batch, grid):
            passed_at = next(c for c in finals if c.full and c.full["passed"])
            break
    while passed_at is None and runner.runs < budget:  # every setting screened: the rest
        pool.sort(key=_predicted)
        batch = [c for c in pool if c.label() not in seen][: room_for(2)]
        if not batch:
            break
        if attempt(batch, shown):
            passed_at = next(c for c in finals if c.full and c.full["passed"])
    if passed_at is not None and passed_at.setting() != _own_setting(rate0, spec, g0):
        notes.append(
            "the scenario's own gamma, rate, step, task gains, lambda and sigma gave no passing "
            f"run; found at {passed_at.setting()}"
        )
    grid = shown or grid
    passing = [c for c in finals if c.full and c.full["passed"]]
    pick = (
        min(passing, key=lambda c: c.full.get("ball") or 0.0)  # type: ignore[union-attr]
        if passing
        else (min(finals, key=_full_key) if finals else None)
    )
    if not passing:
        notes.append(_what_was_tried(tried, finals, n_settings, runner.runs, budget))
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
            lam=g0.lam * c.lam_scale,
            sigma=g0.sigma * c.sigma_scale,
        )

    def loop_for(self, c: Candidate) -> Any:
        from rlfj.controllers.stability import Loop

        dec = max(1, int(round(1.0 / (c.rate_hz * c.dt))))
        lp = self.loop0
        return Loop(c.dt, dec, 1.0 / c.rate_hz, lp.K, lp.D, lp.B)

    def one(self, c: Candidate) -> Candidate:
        from rlfj.controllers.stability import screen

        v = screen(self.points, self.gains_of(c), self.loop_for(c), suggest=False, cache=self.cache)
        c.level, c.rho, c.growth = v.level, v.rho, v.growth_path_per_s
        if not math.isfinite(c.growth):  # a single operating point: its own growth
            c.growth = v.growth_per_s
        return c

    def grid(
        self,
        gamma: float,
        rate: float,
        outer: float,
        dt: float | None = None,
        lam: float = 1.0,
        sigma: float = 1.0,
    ) -> list[Candidate]:
        """The 9 x 9 grid of beta scales against k_a at ``gamma``, ``rate``, ``outer``, ``dt``
        (default: the scenario's, at most a period) and the scales of lambda and sigma."""
        dt = min(self.dt, 1.0 / rate) if dt is None else dt
        ka0 = float(self.g0.ka)
        grid = [
            self.one(Candidate(sb, ka0 * sk, gamma, rate, dt, outer, lam, sigma))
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
    """The refinement: beta and k_a of ``best`` times 0.6 and 1.6, the best predicted first
    (:func:`_predicted`; the prediction orders them, it excludes none)."""
    near = []
    for fb, fk in ((1.6, 1.0), (0.6, 1.0), (1.0, 1.6), (1.0, 0.6)):
        c = scr.one(
            replace(best, beta_scale=best.beta_scale * fb, ka=best.ka * fk, short=None, full=None)
        )
        near.append(c)
    return sorted(near, key=_predicted)


_LEVELS = {"stable": 0, "chattering": 1, "unstable": 2}


def _predicted(c: Candidate) -> tuple[int, float]:
    """The prediction as a sort key: the class, then the growth over the path."""
    g = c.growth if math.isfinite(c.growth) else math.inf
    return (_LEVELS.get(c.level, 3), g)


def rank(grid: list[Candidate], g0: Any, rate0: float) -> list[Candidate]:
    """Every candidate of a grid, in the order tune simulates them: the robust stable ones
    (stable with their grid neighbours stable) as :func:`_first_batch` orders them, then the
    others by their prediction (stable, chattering, unstable; each by its growth over the
    path). The analysis orders the candidates; it excludes none."""
    robust = [c for c in grid if c.robust]
    first = _first_batch(grid, robust, g0, rate0) if robust else []
    rest = sorted((c for c in grid if c not in first), key=_predicted)
    return first + rest


def _own_setting(rate0: float, spec: Any, g0: Any) -> str:
    own = Candidate(
        1.0, float(g0.ka), float(g0.gamma), rate0, min(float(spec.simulation.dt), 1 / rate0)
    )
    return own.setting()


def _score(c: Candidate) -> float:
    return float((c.short or {}).get("score", math.inf))


def _full_key(c: Candidate) -> tuple[int, float]:
    """The best failing full run: a completed one before one that diverged, then its ball."""
    f = c.full or {}
    ball = f.get("ball")
    done = f.get("status") in COMPLETED_RUN
    return (0 if done else 1, ball if ball is not None and math.isfinite(ball) else math.inf)


def _what_was_tried(
    tried: list[Candidate], finals: list[Candidate], n_settings: int, runs: int, budget: int
) -> str:
    """The note of a tune whose budget ran out with no passing run."""
    settings = sorted({c.setting() for c in tried})
    head = (
        f"the budget of {budget} simulations ran out with no passing run: {runs} runs over "
        f"{n_settings} settings ({'; '.join(settings[:6])}{'; ...' if len(settings) > 6 else ''})"
    )
    if finals:
        b = min(finals, key=_full_key)
        f = b.full or {}
        ball = f.get("ball")
        return head + (
            f"; the best run: {b.label()}, full run {f.get('status')}"
            + (f", error ball {ball:.3g}" if ball is not None else "")
        )
    shorts = [c for c in tried if c.short]
    if shorts:
        b = min(shorts, key=lambda c: (_score(c), _predicted(c)))
        s = b.short or {}
        sc = s.get("score", math.inf)
        return head + (
            f"; the best run: {b.label()}, short run {s.get('status')}"
            + (
                f", late max ||e|| {sc:.3g}"
                if math.isfinite(sc)
                else " (out: diverged or broke a bound)"
            )
        )
    return head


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
    if best.lam_scale != 1.0:
        gains["lambda"] = float(f"{float(spec.controller.gains.lambda_) * best.lam_scale:.4g}")
    if best.sigma_scale != 1.0:
        gains["sigma"] = [
            float(f"{v * best.sigma_scale:.4g}") for v in _three(spec.controller.gains.sigma)
        ]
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
        f"(spectral radius {best.rho:.8g}, growth over the path {best.growth:.3g} 1/s); "
        f"the full run {full.get('status', '-')}"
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
