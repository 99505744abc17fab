"""Side-by-side comparison of runs: one scenario under several controllers, several scenarios,
or finished run folders.

Each entry of a :class:`Comparison` is one run reduced to the figures that matter when choosing a
controller, computed from its recorded signals:

* ``rms_error``, ``max_error``, ``final_error``: of ||e(t)|| over the run (as in summary.json);
* ``error_ball``: the value of the scenario's first ``error_ball`` criterion (max ||e|| in its
  window); without one, max ||e|| over the last quarter of the run;
* ``max_abs_u``: max |u_i| over joints and samples; ``effort``: the control effort
  integral of ||u||^2 dt (exact for the held command: sum of ||u_k||^2 / rate);
* ``update_us`` / ``update_us_p95``: the controller's own compute time per ``update`` call,
  median and 95th percentile [microseconds] (the median ignores a JIT compile on the first call
  and the odd scheduler hiccup). It is measured in a separate replay pass (the recorded
  measurements fed again to a fresh controller), so the simulation loop itself is never timed
  or slowed down; the replay also checks that the controller reproduces its recorded commands.

:func:`compare_controllers` runs one scenario under each controller, :func:`compare_scenarios`
runs scenario files, :func:`compare_run_dirs` reads finished runs (their ``run.mcap``).
:func:`write_comparison` writes ``compare.json``, ``compare.md`` and a self-contained
``compare.html`` with overlaid ||e|| and u plots.
"""

from __future__ import annotations

import html
import io
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from rlfj.errors import NoExampleConfigError, RlfjError, UsageError
from rlfj.outputs.jsonio import write_json_atomic, write_text_atomic
from rlfj.verdicts.outcome import Expect, RunSummary, expected_outcome_met

F64 = NDArray[np.float64]

METRICS = (
    "rms_error",
    "max_error",
    "final_error",
    "error_ball",
    "max_abs_u",
    "effort",
    "update_us",
)
_HEADERS = {
    "rms_error": "rms ||e||",
    "max_error": "max ||e||",
    "final_error": "final ||e||",
    "error_ball": "error ball",
    "max_abs_u": "max |u|",
    "effort": "∫u² dt",
    "update_us": "µs/update",
}


@dataclass
class Entry:
    """One run of a comparison: its figures and the traces to plot."""

    label: str
    controller: str
    scenario: str
    status: str
    passed: bool
    expect: str
    metrics: dict[str, float | None]
    t: F64 = field(repr=False)
    e_norm: F64 = field(repr=False)
    u: F64 = field(repr=False)  # (N, n)
    joints: tuple[str, ...] = ()
    message: str = ""

    @property
    def as_expected(self) -> bool:
        return expected_outcome_met(self.expect, self.status)

    @property
    def status_text(self) -> str:
        """The status, marked ``(expected)`` for an ``expect: fail`` run that failed and
        ``(!)`` for a run that did not do what its scenario expects."""
        if not self.as_expected:
            return f"{self.status} (!)"
        return f"{self.status} (expected)" if self.expect == Expect.FAIL else self.status

    def to_dict(self) -> dict[str, Any]:
        return {
            "label": self.label,
            "controller": self.controller,
            "scenario": self.scenario,
            "status": self.status,
            "passed": self.passed,
            "expect": self.expect,
            "as_expected": self.as_expected,
            "message": self.message,
            "metrics": self.metrics,
        }


@dataclass
class Comparison:
    """The entries of a comparison, in order (the first is the reference for deltas)."""

    title: str
    entries: list[Entry]

    def deltas(self) -> list[dict[str, Any]]:
        """Per metric: each entry's value minus the first entry's (and the ratio)."""
        if len(self.entries) < 2:
            return []
        ref = self.entries[0]
        out = []
        for m in METRICS:
            a = ref.metrics.get(m)
            row: dict[str, Any] = {"metric": m, "reference": a, "others": []}
            for e in self.entries[1:]:
                b = e.metrics.get(m)
                d = None if a is None or b is None else b - a
                r = None if a in (None, 0) or b is None else b / a  # type: ignore[operator]
                row["others"].append({"label": e.label, "value": b, "delta": d, "ratio": r})
            out.append(row)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "title": self.title,
            "entries": [e.to_dict() for e in self.entries],
            "deltas": self.deltas(),
        }

    def table(self) -> str:
        """A plain-text table, one row per entry."""
        rows = [["run", "controller", "status", *(_HEADERS[m] for m in METRICS)]]
        for e in self.entries:
            rows.append(
                [
                    e.label,
                    e.controller,
                    e.status_text,
                    *(_fmt(e.metrics.get(m)) for m in METRICS),
                ]
            )
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = [
            "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows
        ]
        if len(self.entries) == 2:
            lines.append("")
            lines.append(f"change {self.entries[1].label} vs {self.entries[0].label}:")
            for d in self.deltas():
                o = d["others"][0]
                if o["delta"] is None:
                    continue
                ratio = "" if o["ratio"] is None else f" (x{o['ratio']:.3g})"
                lines.append(
                    f"  {_HEADERS[d['metric']]:<12} {_fmt(d['reference'])} -> "
                    f"{_fmt(o['value'])}  {o['delta']:+.4g}{ratio}"
                )
        return "\n".join(lines)

    def markdown(self) -> str:
        head = ["run", "controller", "status", *(_HEADERS[m] for m in METRICS)]
        lines = [f"# {self.title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for e in self.entries:
            lines.append(
                "| "
                + " | ".join(
                    [
                        e.label,
                        e.controller,
                        e.status_text,
                        *(_fmt(e.metrics.get(m)) for m in METRICS),
                    ]
                )
                + " |"
            )
        return "\n".join(lines) + "\n"

    def html(self) -> str:
        """A self-contained page: the table and inline SVG plots of ||e|| and u."""
        head = ["run", "controller", "status", *(_HEADERS[m] for m in METRICS)]
        rows = []
        for e in self.entries:
            cls = "ok" if e.as_expected else "bad"
            cells = [e.label, e.controller, e.status_text]
            cells += [_fmt(e.metrics.get(m)) for m in METRICS]
            rows.append(
                f'<tr class="{cls}">'
                + "".join(f"<td>{html.escape(c)}</td>" for c in cells)
                + "</tr>"
            )
        table = (
            "<table><thead><tr>"
            + "".join(f"<th>{html.escape(h)}</th>" for h in head)
            + "</tr></thead><tbody>"
            + "".join(rows)
            + "</tbody></table>"
        )
        notes = "".join(
            f"<li><b>{html.escape(e.label)}</b>: {html.escape(e.message)}</li>"
            for e in self.entries
            if e.message
        )
        return _PAGE.format(
            title=html.escape(self.title),
            table=table,
            notes=f"<ul>{notes}</ul>" if notes else "",
            error_svg=_error_svg(self.entries),
            u_svg=_u_svg(self.entries),
            legend=html.escape(
                "error ball: the scenario's first error_ball criterion (max ||e|| in its window); "
                "effort: ∫||u||² dt; µs/update: the controller's own compute time per update "
                "(median, timed in a replay of the recorded measurements)"
            ),
        )


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; color: #222; }}
table {{ border-collapse: collapse; font-variant-numeric: tabular-nums; font-size: 0.85em; }}
th, td {{ border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }}
th:nth-child(-n+3), td:nth-child(-n+3) {{ text-align: left; }}
tr.bad td:nth-child(3) {{ color: #b00020; font-weight: bold; }}
figure {{ margin: 1.5em 0; }} svg {{ max-width: 100%; height: auto; }}
</style></head><body>
<h1>{title}</h1>
{table}
<p><small>{legend}</small></p>
{notes}
<figure><figcaption>tracking error ||e(t)||</figcaption>{error_svg}</figure>
<figure><figcaption>motor torque u(t)</figcaption>{u_svg}</figure>
</body></html>
"""


def _fmt(v: float | None) -> str:
    if v is None:
        return "-"
    if not math.isfinite(v):
        return str(v)
    return f"{v:.4g}"


def _stride(n: int, most: int = 2000) -> int:
    return max(1, int(math.ceil(n / most)))


def _svg(fig: Any) -> str:
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight", metadata={"Date": None})
    import matplotlib.pyplot as plt

    plt.close(fig)
    text = buf.getvalue()
    return text[text.find("<svg") :]


def _error_svg(entries: Sequence[Entry]) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 3.5))
    floor = []
    for e in entries:
        k = _stride(len(e.t))
        y = np.where(np.isfinite(e.e_norm), e.e_norm, np.nan)[::k]
        ax.semilogy(e.t[::k], np.maximum(y, 1e-15), label=e.label, linewidth=1.2)
        late = y[len(y) // 20 :]  # the run starts on the path: skip the first 5% (e ~ 0)
        late = late[np.isfinite(late) & (late > 0)]
        if late.size:
            floor.append(float(np.min(late)))
    if floor:
        ax.set_ylim(bottom=0.3 * min(floor))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("||e||")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _svg(fig)


def _u_svg(entries: Sequence[Entry]) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max((e.u.shape[1] for e in entries), default=1)
    # a diverged run would flatten every other trace: clip the axes to the bounded ones
    peaks = sorted(
        float(np.nanmax(np.abs(np.where(np.isfinite(e.u), e.u, 0.0)), initial=0.0)) for e in entries
    )
    limit = None
    if len(peaks) >= 2 and peaks[-1] > 100.0 * max(peaks[-2], 1e-12):
        limit = 1.2 * peaks[-2]
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.0 * n + 0.5), sharex=True, squeeze=False)
    for j in range(n):
        ax = axes[j, 0]
        for e in entries:
            if j >= e.u.shape[1]:
                continue
            k = _stride(len(e.t))
            ax.plot(e.t[::k], e.u[::k, j], label=e.label, linewidth=1.0)
        name = next((e.joints[j] for e in entries if j < len(e.joints)), str(j))
        if limit is not None:
            ax.set_ylim(-limit, limit)
        ax.set_ylabel(f"u.{name} [N m]")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    return _svg(fig)


# --------------------------------------------------------------------------- figures of a run


def _ball(criteria: Sequence[dict[str, Any]], t: F64, e_norm: F64) -> float | None:
    for c in criteria:
        if c.get("type") == "error_ball":
            v = c.get("value")
            return None if v is None else float(v)
    if t.size == 0:
        return None
    sel = e_norm[t >= t[0] + 0.75 * (t[-1] - t[0])]
    return float(np.max(sel)) if sel.size else None


def figures(
    t: F64,
    e_norm: F64,
    u: F64,
    criteria: Sequence[dict[str, Any]],
    update_us: tuple[float, float] | None = None,
) -> dict[str, float | None]:
    """The comparison's figures of one run from its recorded ||e||, u and criteria results."""
    if t.size == 0:
        base: dict[str, float | None] = {m: None for m in METRICS}
        base["update_us_p95"] = None
        return base
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    return {
        "rms_error": float(np.sqrt(np.mean(e_norm * e_norm))),
        "max_error": float(np.max(e_norm)),
        "final_error": float(e_norm[-1]),
        "error_ball": _ball(criteria, t, e_norm),
        "max_abs_u": float(np.max(np.abs(u))) if u.size else 0.0,
        "effort": float(np.sum(u * u) * period),
        "update_us": None if update_us is None else update_us[0],
        "update_us_p95": None if update_us is None else update_us[1],
    }


def time_updates(scn: Any, t: F64, data: dict[str, F64]) -> tuple[float, float, float]:
    """Replay the recorded measurements through a fresh controller of ``scn`` and time each
    ``update``: (median µs, 95th percentile µs, max |u_replay - u_recorded|)."""
    from rlfj.controllers.base import Measurement, Reference
    from rlfj.model.build import build

    b = build(scn)
    ctrl = b.controller
    ctrl.reset(scn.spec.controller, np.random.default_rng(scn.spec.simulation.seed))
    th, thd = data["theta"], data["theta_dot"]
    ph, phd = data["phi"], data["phi_dot"]
    u_rec = data["u"]
    n = len(t)
    ns = np.zeros(n)
    worst = 0.0
    perf = time.perf_counter_ns
    ref = Reference(b.desired.derivs)
    for k in range(n):
        b.desired.evaluate(float(t[k]))
        meas = Measurement(th[k].copy(), thd[k].copy(), ph[k].copy(), phd[k].copy())
        t0 = perf()
        cmd = ctrl.update(float(t[k]), meas, ref)
        ns[k] = perf() - t0
        d = float(np.max(np.abs(cmd.u - u_rec[k]))) if np.all(np.isfinite(u_rec[k])) else 0.0
        worst = max(worst, d) if math.isfinite(d) else worst
    us = ns / 1000.0
    return float(np.median(us)), float(np.percentile(us, 95)), worst


# --------------------------------------------------------------------------- building comparisons


def _entry_from_result(label: str, result: Any, timing: bool) -> Entry:
    t = result.t.copy()
    data = {
        k: result.signal(k).copy() for k in ("e_norm", "u", "theta", "theta_dot", "phi", "phi_dot")
    }
    upd = None
    msg = result.message
    if timing and t.size:
        median, p95, worst = time_updates(result.scenario, t, data)
        upd = (median, p95)
        if worst > 1e-9 * max(1.0, float(np.max(np.abs(data["u"])))):
            msg = (msg + "; " if msg else "") + (
                f"replay differs from the recorded command by {worst:.3g}"
            )
    spec = result.scenario.spec
    return Entry(
        label=label,
        controller=spec.controller.type,
        scenario=spec.name,
        status=result.status,
        passed=result.passed,
        expect=spec.expect,
        metrics=figures(
            t, data["e_norm"][:, 0], data["u"], result.summary.get("criteria", []), upd
        ),
        t=t,
        e_norm=data["e_norm"][:, 0],
        u=data["u"],
        joints=tuple(result.layout.joints),
        message=msg,
    )


def _with_controller(scn: Any, section: dict[str, Any]) -> Any:
    """The scenario with its ``controller`` section replaced (validated like a file)."""
    from rlfj.scenario.load import load_scenario_text

    data = scn.spec.model_dump(mode="json", by_alias=True, exclude_unset=True)
    data["controller"] = section
    return load_scenario_text(yaml.safe_dump(data, sort_keys=False), scn.path)


def controller_section(scn: Any, ref: str) -> tuple[str, dict[str, Any]]:
    """(label, controller section) for one ``--controller`` item.

    ``ref`` is a controller type or ``type=FILE`` / ``FILE`` (a YAML file holding a
    ``controller`` section, or a scenario whose section is taken). A bare type uses the
    scenario's own section when it is of that type, else the controller's ``example_config()``
    (at its own rate, or the scenario's when that does not divide the physics rate) with the
    scenario's ``controller.model`` when both take one."""
    from rlfj.controllers.base import controller_factory

    own = scn.spec.controller.model_dump(mode="json", by_alias=True, exclude_unset=True)
    label, _, file = ref.partition("=")
    path = Path(file or label)
    if file or (path.suffix in (".yaml", ".yml") and path.is_file()):
        p = Path(file) if file else path
        if not p.is_file():
            raise UsageError(f"{ref}: file not found: {p}", option="controller")
        data = yaml.safe_load(p.read_text())
        section = data.get("controller", data) if isinstance(data, dict) else None
        if not isinstance(section, dict) or "type" not in section:
            raise UsageError(f"{ref}: {p} holds no controller section", option="controller")
        return (label if file else p.stem), section
    if own.get("type") == label:
        return label, own
    cls = controller_factory(label)
    section = cls.example_config()
    if section is None:
        raise NoExampleConfigError(label)
    section = dict(section)
    if cls.needs_model and "model" in own:
        section["model"] = own["model"]
    ratio = 1.0 / (float(section["rate"]) * scn.spec.simulation.dt)
    if ratio < 1.0 or abs(ratio - round(ratio)) > 1e-6:
        section["rate"] = own["rate"]  # the example's rate does not fit this physics step
    return label, section


def compare_controllers(
    scenario: str | Path | Any,
    controllers: Sequence[str],
    *,
    duration: float | None = None,
    timing: bool = True,
) -> Comparison:
    """Run one scenario under each controller (see :func:`controller_section`); ``all`` stands
    for the scenario's own controller and then every registered one (a sweep over
    ``controller.type``)."""
    from rlfj.controllers.base import registered_controllers
    from rlfj.runner import run_scenario
    from rlfj.scenario.load import Scenario, load_scenario

    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if duration is not None:
        scn = _with_duration(scn, duration)
    refs: list[str] = []
    for ref in controllers:
        if ref == "all":
            own = scn.spec.controller.type
            refs += [own, *(n for n in sorted(registered_controllers()) if n != own)]
        else:
            refs.append(ref)
    entries = []
    for ref in dict.fromkeys(refs):
        label, section = controller_section(scn, ref)
        variant = _with_controller(scn, section)
        result = run_scenario(variant, write_outputs=False)
        entries.append(_entry_from_result(label, result, timing))
    return Comparison(f"{scn.spec.name}: controllers compared", entries)


def compare_scenarios(
    scenarios: Sequence[str | Path], *, duration: float | None = None, timing: bool = True
) -> Comparison:
    """Run each scenario file (typically the same arm and path under different controllers)."""
    from rlfj.runner import run_scenario
    from rlfj.scenario.load import load_scenario

    entries = []
    for p in scenarios:
        scn = load_scenario(p)
        if duration is not None:
            scn = _with_duration(scn, duration)
        result = run_scenario(scn, write_outputs=False)
        entries.append(_entry_from_result(scn.spec.name, result, timing))
    return Comparison("scenarios compared", entries)


def compare_run_dirs(run_dirs: Sequence[str | Path]) -> Comparison:
    """Compare finished runs from their folders (``run.mcap`` and ``summary.json``)."""
    from rlfj.outputs.io import read_log

    entries = []
    for d in run_dirs:
        d = Path(d)
        mcap = d / "run.mcap"
        if not mcap.is_file():
            raise RlfjError(f"{d}: no run.mcap (not a run folder)")
        log = read_log(mcap)
        summary = RunSummary()
        if (d / "summary.json").is_file():
            summary = RunSummary.from_dict(json.loads((d / "summary.json").read_text()))
        elif log.outcome is not None:
            summary = RunSummary.from_dict(log.outcome["summary"])
        frame = log.frame
        t = frame.index.to_numpy(dtype=float)
        e = frame["e_norm"].to_numpy(dtype=float)
        ucols = [c for c in frame.columns if c.startswith("u.")]
        u = frame[ucols].to_numpy(dtype=float)
        try:
            ctype = str(yaml.safe_load(log.metadata["rlfj.scenario"]["yaml"])["controller"]["type"])
        except (KeyError, TypeError, yaml.YAMLError):
            ctype = ""  # the label is cosmetic
        entries.append(
            Entry(
                label=d.name,
                controller=ctype,
                scenario=str(summary.scenario or d.name),
                status=summary.status or "unknown",
                passed=bool(summary.passed),
                expect=str(summary.expect),
                metrics=figures(t, e, u, summary.criteria),
                t=t,
                e_norm=e,
                u=u,
                joints=tuple(c[2:] for c in ucols),
                message=str(summary.message),
            )
        )
    return Comparison(" vs ".join(e.label for e in entries), entries)


def _with_duration(scn: Any, duration: float) -> Any:
    from rlfj.scenario.load import load_scenario_text

    data = scn.spec.model_dump(mode="json", by_alias=True, exclude_unset=True)
    data["simulation"]["duration"] = float(duration)
    crit = []
    for c in data.get("criteria", []):
        if c.get("after", 0.0) >= duration:
            c = dict(c, after=0.75 * duration)
        if c.get("before") is not None and c["before"] > duration:
            c.pop("before")
        crit.append(c)
    data["criteria"] = crit
    return load_scenario_text(yaml.safe_dump(data, sort_keys=False), scn.path)


def write_comparison(cmp: Any, out_dir: str | Path) -> dict[str, Path]:
    """Write compare.json, compare.md and compare.html into ``out_dir`` (``cmp``: a
    :class:`Comparison`, or anything with its ``to_dict``, ``markdown`` and ``html``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "compare.json", "md": out / "compare.md", "html": out / "compare.html"}
    write_json_atomic(paths["json"], cmp.to_dict())
    write_text_atomic(paths["md"], cmp.markdown())
    write_text_atomic(paths["html"], cmp.html())
    return paths


__all__ = [
    "Comparison",
    "Entry",
    "METRICS",
    "compare_controllers",
    "compare_run_dirs",
    "compare_scenarios",
    "controller_section",
    "figures",
    "time_updates",
    "write_comparison",
]
