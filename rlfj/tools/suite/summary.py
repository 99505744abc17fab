"""The suite's own outputs: ``suite.json`` (everything, machine-readable) and ``suite.md`` (short
enough for a CI job summary: counts, a table of cases, regressions, one table per sweep with the
swept values beside the error-ball value and the metrics)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rlfj import __version__
from rlfj.outputs.jsonio import write_json_atomic, write_text_atomic
from rlfj.tools.suite.executors import CaseResult
from rlfj.tools.suite.junit import failure_message
from rlfj.verdicts.outcome import RunSummary

__all__ = ["counts", "suite_json", "suite_markdown", "write_summaries"]

METRICS = ("rms_error", "max_error", "final_error", "max_abs_u")


def counts(results: Sequence[CaseResult]) -> dict[str, int]:
    return {
        "total": len(results),
        "ok": sum(r.ok for r in results),
        "failed": sum(1 for r in results if not r.ok and not r.is_error),
        "errors": sum(1 for r in results if r.is_error),
        "regressions": sum(1 for r in results if r.regressions),
        "resumed": sum(r.resumed for r in results),
    }


def suite_json(
    results: Sequence[CaseResult], wall_time_s: float, extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    c = counts(results)
    return {
        "rlfj": __version__,
        "passed": c["ok"] == c["total"],
        "counts": c,
        "wall_time_s": wall_time_s,
        **(extra or {}),
        "cases": [_case_entry(r) for r in results],
    }


def _case_entry(r: CaseResult) -> dict[str, Any]:
    s = r.run_summary
    return {
        "name": r.name,
        "source": r.source,
        "key": r.key,
        "values": r.values,
        "status": r.status,
        "ok": r.ok,
        "expect": s.expect,
        "message": r.message if r.is_error else (failure_message(r) if not r.ok else ""),
        "error_kind": r.error_kind,
        "criteria": s.criteria,
        "metrics": s.metrics,
        "regressions": r.regressions,
        "baseline": r.baseline,
        "wall_time_s": r.wall_time_s,
        "out_dir": r.out_dir,
        "worker": r.worker,
        "resumed": r.resumed,
    }


def _n(v: Any) -> str:
    """A table cell: whole numbers as written (20000, not 2e+04), others to 4 digits."""
    if v is None:
        return "-"
    if isinstance(v, float):
        if v.is_integer() and abs(v) < 1e15:
            return str(int(v))
        return f"{v:.4g}"
    return str(v)


def _ball(s: RunSummary) -> Any:
    """The value of the first error_ball criterion (the tracking error the paper bounds)."""
    return next((c.get("value") for c in s.criteria if c.get("type") == "error_ball"), None)


def _verdict(r: CaseResult) -> str:
    if r.is_error:
        return "ERROR"
    if not r.ok:
        return "REGRESSED" if r.regressions and r.run_summary.met else "FAIL"
    return "ok (expected fail)" if r.run_summary.expects_failure else "ok"


def suite_markdown(results: Sequence[CaseResult], wall_time_s: float) -> str:
    c = counts(results)
    head = "PASSED" if c["ok"] == c["total"] else "FAILED"
    lines = [
        f"## rlfj suite: {head}",
        "",
        f"{c['ok']}/{c['total']} cases ok, {c['failed']} failed, {c['errors']} errors, "
        f"{c['regressions']} with regressions"
        + (f", {c['resumed']} resumed" if c["resumed"] else "")
        + f" ({wall_time_s:.1f} s)",
        "",
        "| case | result | status | error ball | rms error | max \\|u\\| | wall [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        s = r.run_summary
        m = s.metrics
        lines.append(
            f"| {r.name} | {_verdict(r)} | {r.status} | {_n(_ball(s))} | "
            f"{_n(m.get('rms_error'))} | {_n(m.get('max_abs_u'))} | "
            f"{r.wall_time_s:.1f} |"
        )
    bad = [r for r in results if not r.ok]
    if bad:
        lines += ["", "### Problems", ""]
        for r in bad:
            why = r.message if r.is_error else failure_message(r)
            lines.append(f"- **{r.name}**: {_md_line(why)}")
    regs = [r for r in results if r.regressions]
    if regs:
        lines += [
            "",
            "### Regressions against the baseline",
            "",
            "| case | metric | old | new | change |",
            "|---|---|---|---|---|",
        ]
        for r in regs:
            for g in r.regressions:
                rel = g.get("relative")
                ch = (
                    "-"
                    if g.get("change") is None
                    else f"{g['change']:+.4g}"
                    + (f" ({rel:+.1%})" if isinstance(rel, float) else "")
                )
                lines.append(
                    f"| {r.name} | {g['metric']} | {_n(g.get('old'))} | {_n(g.get('new'))} | {ch} |"
                )
    lines += _sweep_tables(results)
    return "\n".join(lines) + "\n"


def _md_line(text: str) -> str:
    return " / ".join(x.strip() for x in text.strip().splitlines()).replace("|", "\\|")


def _sweep_tables(results: Sequence[CaseResult]) -> list[str]:
    """For each scenario file with swept cases: the values beside the error ball and metrics."""
    by_source: dict[str, list[CaseResult]] = {}
    for r in results:
        if r.values:
            by_source.setdefault(r.source, []).append(r)
    out: list[str] = []
    for source, rs in by_source.items():
        keys = list(dict.fromkeys(k for r in rs for k in r.values))
        out += [
            "",
            f"### Sweep {source}",
            "",
            "| " + " | ".join([*keys, "status", "error ball", *METRICS]) + " |",
            "|" + "---|" * (len(keys) + 2 + len(METRICS)),
        ]
        for r in rs:
            s = r.run_summary
            m = s.metrics
            cells = (
                [_n(r.values.get(k)) for k in keys]
                + [r.status, _n(_ball(s))]
                + [_n(m.get(k)) for k in METRICS]
            )
            out.append("| " + " | ".join(cells) + " |")
    return out


def write_summaries(
    results: Sequence[CaseResult],
    out_root: Path,
    wall_time_s: float,
    extra: dict[str, Any] | None = None,
) -> tuple[Path, Path]:
    out_root.mkdir(parents=True, exist_ok=True)
    js, md = out_root / "suite.json", out_root / "suite.md"
    write_json_atomic(js, suite_json(results, wall_time_s, extra))
    write_text_atomic(md, suite_markdown(results, wall_time_s))
    return js, md
