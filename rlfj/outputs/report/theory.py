"""The report section of the paper's controller: its theory check, from the log.

The findings come from the run's outcome record in ``run.mcap`` (``summary["theory"]``, written
by :func:`rlfj.controllers.theory.theory_check` when the run was built, and after the run by
:mod:`rlfj.controllers.robust_bound`): the sufficient conditions the paper states that can be
checked from the gains, the prediction of the linearised sampled closed loop
(:mod:`rlfj.controllers.stability`), and the robust gain b against the f_m estimated from the log.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from typing import Any

from rlfj.outputs.report.data import ReportRun
from rlfj.outputs.report.sections import Section


def colbaugh_gallegos_sections(run: ReportRun) -> Sequence[Section]:
    outcome = run.recorded_outcome or {}
    findings: list[dict[str, Any]] = list((outcome.get("summary") or {}).get("theory") or [])
    if not findings:
        return [
            Section(
                "Theory check",
                "<p>The log holds no theory check (the run did not finish).</p>",
                "",
                "info",
            )
        ]
    worst = "ok"
    for f in findings:
        if f.get("level") == "warning":
            worst = "warn"
    rows = "".join(
        f"<tr><td>{html.escape(str(f.get('check', '')))}</td>"
        f"<td>{html.escape(str(f.get('level', '')))}</td>"
        f"<td>{html.escape(str(f.get('message', '')))}</td></tr>"
        for f in findings
    )
    body = (
        "<p>Conditions of the paper's theorem that can be checked from the gains (those that "
        "cannot be checked before the run are <em>unverified</em>), the prediction of the "
        "linearised sampled closed loop (arm, joints, controller, zero-order hold) made before "
        "the run (stable, bounded chattering, or growing), and (after the run) the robust gain "
        "b against (f_m - f_0)^2, f_m estimated from the log.</p>"
        f"<table><thead><tr><th>check</th><th>level</th><th>finding</th></tr></thead>"
        f"<tbody>{rows}</tbody></table>"
    )
    warnings = [f for f in findings if f.get("level") == "warning"]
    unverified = [str(f.get("check", "")) for f in findings if f.get("level") == "unverified"]
    md = "; ".join(str(f.get("message", "")) for f in warnings) or (
        "all checked conditions hold"
        + (f" (unverified: {', '.join(unverified)})" if unverified else "")
    )
    return [Section("Theory check", body, md, "warn" if worst == "warn" else "ok")]
