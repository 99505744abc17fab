"""report.md: a short summary for a CI job (e.g. ``cat report.md >> $GITHUB_STEP_SUMMARY``).

A verdict line, the notices, the criteria table, the metrics, the events count and the
one-liners of extra sections. No images, no HTML.
"""

from __future__ import annotations

from collections.abc import Sequence

from rlfj.outputs.report import text
from rlfj.outputs.report.data import ReportRun
from rlfj.outputs.report.sections import Section


def _cell(s: str) -> str:
    return s.replace("|", "\\|").replace("\n", " ")


def render_markdown(run: ReportRun, sections: Sequence[Section] = ()) -> str:
    status = run.status
    icon = text.STATUS_ICON.get(status, "")
    span = f"{text.seconds(run.t_end)} s" if run.t.size else "no samples"
    if run.duration_s is not None:
        span += f" of {run.duration_s:g} s"
    sha = run.scenario_sha256[:12] if run.scenario_sha256 else "unknown"
    rlfj_version = run.versions.get("rlfj", "?")
    lines = [
        f"### {icon} {run.name}: {text.STATUS_LABEL.get(status, status)}".replace("  ", " "),
        "",
        f"Scenario `{sha}` · controller `{run.controller_type or '?'}` · {span} simulated · "
        f"rlfj {rlfj_version}",
        "",
    ]
    lines += [f"> **Note:** {n}" for n in run.notices]
    if run.notices:
        lines.append("")
    if run.criteria:
        lines += [
            "| criterion | type | window | value | limit | margin | worst at t [s] | result |",
            "|---|---|---|--:|--:|--:|--:|---|",
        ]
        for c in run.criteria:
            cells = [
                c.name,
                c.type if c.type == "error_ball" else f"{c.type} ({c.signal})",
                text.window(c),
                text.num(c.value),
                text.num(c.limit),
                text.signed(c.margin),
                text.seconds(c.worst_time),
                text.result(c),
            ]
            lines.append("| " + " | ".join(_cell(x) for x in cells) + " |")
    else:
        lines.append("No criteria.")
    lines.append("")
    lines.append(
        "**Metrics:** "
        + ", ".join(
            f"{label} {text.num(run.metrics.get(key))}" for key, label in text.METRIC_LABELS
        )
    )
    kinds: dict[str, int] = {}
    for ev in run.events:
        kinds[ev.kind] = kinds.get(ev.kind, 0) + 1
    detail = ", ".join(f"{k} {n}" for k, n in kinds.items())
    lines.append("")
    lines.append(f"**Events:** {len(run.events)}" + (f" ({detail})" if detail else ""))
    for s in sections:
        if s.markdown:
            lines += ["", f"**{s.title}:** {s.markdown.strip()}"]
    return "\n".join(lines) + "\n"
