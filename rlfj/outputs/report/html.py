"""report.html: one self-contained page (inline CSS and SVG; no scripts, fonts or network)."""

from __future__ import annotations

import html
from collections.abc import Sequence

from rlfj.outputs.report import text
from rlfj.outputs.report.data import ReportRun
from rlfj.outputs.report.plots import Plot
from rlfj.outputs.report.sections import Section

_CSS = """
:root { color-scheme: light; }
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0;
       color: #1d2330; background: #f6f7f9; }
main { max-width: 1100px; margin: 0 auto; padding: 1.2rem 1.5rem 3rem; }
h1 { font-size: 1.6rem; margin: 0.2rem 0; }
h2 { font-size: 1.15rem; margin: 1.8rem 0 0.6rem; border-bottom: 1px solid #d6d9df;
     padding-bottom: 0.2rem; }
header p { margin: 0.2rem 0; color: #4a5263; }
.badge { display: inline-block; padding: 0.15rem 0.6rem; border-radius: 0.3rem; color: #fff;
         font-weight: 700; letter-spacing: 0.04em; font-size: 0.95rem; vertical-align: middle; }
.passed { background: #1f8a4c; } .failed { background: #c0392b; }
.diverged { background: #7d2ae8; } .interrupted, .timeout { background: #b7791f; }
table { border-collapse: collapse; background: #fff; font-size: 0.92rem; }
th, td { border: 1px solid #d6d9df; padding: 0.3rem 0.6rem; text-align: left; }
th { background: #eef0f4; }
td.num { text-align: right; font-variant-numeric: tabular-nums; font-family: ui-monospace,
         "SFMono-Regular", Menlo, Consolas, monospace; }
tr.fail td.res { color: #c0392b; font-weight: 700; } tr.pass td.res { color: #1f8a4c; }
dl.meta { display: grid; grid-template-columns: max-content 1fr; gap: 0.15rem 1rem;
          margin: 0.6rem 0; font-size: 0.9rem; }
dl.meta dt { color: #4a5263; } dl.meta dd { margin: 0; font-family: ui-monospace, monospace;
          overflow-wrap: anywhere; }
.notice { background: #fff4d6; border-left: 4px solid #b7791f; padding: 0.5rem 0.8rem;
          margin: 0.4rem 0; }
.section-warn, .section-fail { border-left: 4px solid #c0392b; padding-left: 0.8rem; }
.section-ok { border-left: 4px solid #1f8a4c; padding-left: 0.8rem; }
figure { margin: 0.8rem 0 1.4rem; background: #fff; border: 1px solid #d6d9df;
         padding: 0.5rem; }
figure svg { width: 100%; height: auto; display: block; }
figure.path svg { max-width: 640px; margin: 0 auto; }
figcaption { font-size: 0.95rem; font-weight: 600; margin-bottom: 0.3rem; }
details pre { background: #fff; border: 1px solid #d6d9df; padding: 0.8rem; overflow-x: auto;
              font-size: 0.82rem; }
summary { cursor: pointer; font-weight: 600; }
"""


def _e(s: object) -> str:
    return html.escape(str(s), quote=True)


def _num_td(v: float | None, shown: str, cls: str = "num") -> str:
    exact = "" if v is None else f' data-value="{v!r}"'
    return f'<td class="{cls}"{exact}>{_e(shown)}</td>'


def _header(run: ReportRun) -> str:
    status = run.status
    description = run.scenario.get("description", "")
    n = run.t.size
    span = f"{text.seconds(run.t_end)} s" if n else "no samples"
    if run.duration_s is not None:
        span += f" of {run.duration_s:g} s planned"
    versions = ", ".join(f"{k} {v}" for k, v in run.versions.items()) or "unknown"
    rows = [
        ("scenario sha256", run.scenario_sha256 or "unknown"),
        ("controller", run.controller_type or "unknown"),
        ("samples", f"{n} control samples, t = 0 … {span}"),
        ("control rate", f"{run.control_rate_hz:g} Hz" if run.control_rate_hz else "unknown"),
        ("versions", versions),
        ("log", str(run.log_path)),
    ]
    meta = "".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in rows)
    notices = "".join(f'<p class="notice">{_e(n)}</p>' for n in run.notices)
    return (
        f'<header><h1>{_e(run.name)} <span class="badge {_e(status)}" id="status" '
        f'data-status="{_e(status)}">{_e(text.STATUS_LABEL.get(status, status))}</span></h1>'
        + (f"<p>{_e(description)}</p>" if description else "")
        + f'<dl class="meta">{meta}</dl>{notices}</header>'
    )


def _verdict(run: ReportRun) -> str:
    if not run.criteria:
        return "<h2>Verdict</h2><p>The scenario states no criteria.</p>"
    head = (
        "<tr><th>criterion</th><th>type</th><th>window</th><th>subject</th><th>value</th>"
        "<th>limit</th><th>margin</th><th>worst at t [s]</th><th>result</th></tr>"
    )
    body = []
    for c in run.criteria:
        cls = "pass" if c.passed else "fail"
        body.append(
            f'<tr class="{cls}" data-criterion="{_e(c.name)}"><td>{_e(c.name)}</td>'
            f"<td>{_e(c.type)}</td><td>{_e(text.window(c))}</td><td>{_e(text.subject(c))}</td>"
            + _num_td(c.value, text.num(c.value))
            + _num_td(c.limit, text.num(c.limit))
            + _num_td(c.margin, text.signed(c.margin))
            + _num_td(c.worst_time, text.seconds(c.worst_time))
            + f'<td class="res">{_e(text.result(c))}</td></tr>'
        )
    return (
        '<h2 id="verdict">Verdict</h2><table class="criteria">'
        + head
        + "".join(body)
        + "</table><p>Margin: how far the value is inside its limit (negative: violated by "
        "that much). Evaluated on the logged signals.</p>"
    )


def _metrics(run: ReportRun) -> str:
    rows = "".join(
        f'<tr data-metric="{_e(key)}"><th>{_e(label)}</th>'
        + _num_td(run.metrics.get(key), text.num(run.metrics.get(key)))
        + "</tr>"
        for key, label in text.METRIC_LABELS
    )
    return f'<h2 id="metrics">Metrics</h2><table class="metrics">{rows}</table>'


def _plots(plots: Sequence[Plot]) -> str:
    if not plots:
        return "<h2>Plots</h2><p>The log holds no samples to plot.</p>"
    figs = "".join(
        f'<figure class="{_e(p.key)}" id="plot-{_e(p.key)}">'
        f"<figcaption>{_e(p.title)}</figcaption>{p.svg}</figure>"
        for p in plots
    )
    return f'<h2 id="plots">Plots</h2>{figs}'


def _events(run: ReportRun) -> str:
    if not run.events:
        return '<h2 id="events">Events</h2><p>No events.</p>'
    rows = "".join(
        f'<tr data-kind="{_e(ev.kind)}">'
        + _num_td(ev.t, text.seconds(ev.t))
        + f"<td>{_e(ev.kind)}</td><td>{_e(ev.name)}</td><td>{_e(ev.detail)}</td></tr>"
        for ev in run.events
    )
    return (
        f'<h2 id="events">Events ({len(run.events)})</h2><table class="events">'
        f"<tr><th>t [s]</th><th>kind</th><th>name</th><th>detail</th></tr>{rows}</table>"
    )


def _sections(sections: Sequence[Section]) -> str:
    return "".join(
        f'<section class="extra section-{_e(s.status)}"><h2>{_e(s.title)}</h2>{s.html}</section>'
        for s in sections
    )


def render_html(run: ReportRun, plots: Sequence[Plot], sections: Sequence[Section] = ()) -> str:
    """The complete page."""
    title = f"{run.name}: {text.STATUS_LABEL.get(run.status, run.status)}"
    yaml_block = (
        "<h2>Scenario</h2><details><summary>Resolved scenario YAML</summary>"
        f"<pre>{_e(run.scenario_yaml)}</pre></details>"
        if run.scenario_yaml
        else "<h2>Scenario</h2><p>The log holds no scenario record.</p>"
    )
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        '<link rel="icon" href="data:,">'
        f"<title>{_e(title)}</title><style>{_CSS}</style></head><body><main>"
        + _header(run)
        + _verdict(run)
        + _metrics(run)
        + _plots(plots)
        + _events(run)
        + _sections(sections)
        + yaml_block
        + "</main></body></html>\n"
    )
