"""The report's section on the robot's description: the mass properties rlfj computed from
the geometry of links without ``<inertial>`` (``robot.inertia_from_meshes``), read from the
run's recorded summary (``computed_inertia``)."""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from typing import Any

from rlfj.outputs.report.data import ReportRun
from rlfj.outputs.report.sections import Section


def computed_inertia(run: ReportRun) -> list[dict[str, Any]]:
    """The ``computed_inertia`` entries of the run's recorded summary (none: [])."""
    rec = run.recorded_outcome or {}
    summary = rec.get("summary")
    if isinstance(summary, str):
        try:
            summary = json.loads(summary)
        except ValueError:
            return []
    if not isinstance(summary, dict):
        return []
    items = summary.get("computed_inertia") or []
    return [c for c in items if isinstance(c, dict)]


def computed_inertia_sections(run: ReportRun) -> Sequence[Section]:
    """One section listing each link's computed mass, centre of mass and inertia."""
    items = computed_inertia(run)
    if not items:
        return []
    density = (run.scenario.get("robot", {}).get("inertia_from_meshes") or {}).get("density")
    head = "link | mass [kg] | com [m] | ixx iyy izz ixy ixz iyz [kg m^2] | from"
    rows = []
    for c in items:
        inertia = c.get("inertia") or [[0.0] * 3] * 3
        six = [inertia[0][0], inertia[1][1], inertia[2][2], inertia[0][1], inertia[0][2],
               inertia[1][2]]  # fmt: skip
        rows.append(
            [
                str(c.get("link", "")),
                f"{float(c.get('mass', 0.0)):.4g}",
                ", ".join(f"{float(v):.4g}" for v in c.get("com", [])),
                " ".join(f"{float(v):.4g}" for v in six),
                f"{c.get('parts', '?')} {c.get('source', '')} geometries",
            ]
        )
    title = "Inertia computed from the geometry" + (
        f" ({float(density):g} kg/m^3)" if density is not None else ""
    )
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(x)}</td>" for x in r) + "</tr>" for r in rows
    )
    th = "".join(f"<th>{html.escape(h.strip())}</th>" for h in head.split("|"))
    md = [f"| {head} |", "|---|---|---|---|---|"] + [f"| {' | '.join(r)} |" for r in rows]
    return [
        Section(
            title,
            f"<p>Links without &lt;inertial&gt; (robot.inertia_from_meshes):</p>"
            f"<table><tr>{th}</tr>{body}</table>",
            "\n".join(md),
            "info",
        )
    ]
