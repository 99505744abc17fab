"""The report's plots, as inline SVG text rendered by matplotlib (no pyplot, no global state).

Every line is decimated to at most ``max_points`` points with a min/max envelope per bucket
(:func:`decimate`), so peaks survive and a 60,000-sample run renders in about a second.
Non-finite samples (a diverged run) are dropped from the lines, not plotted as jumps to infinity.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from io import StringIO
from typing import Any

import numpy as np
from matplotlib import rc_context
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import LogFormatter, NullLocator
from numpy.typing import NDArray

from rlfj.outputs.report.data import ReportRun

F64 = NDArray[np.float64]
MAX_POINTS = 2000
_RC: dict[str, Any] = {
    "svg.fonttype": "path",  # glyphs as paths: no fonts needed by the browser
    "svg.image_inline": True,
    "font.size": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "lines.linewidth": 1.1,
    "path.simplify": True,
}
#: matplotlib's settings are global: one plot is drawn at a time (a writer process draws the
#: report's plots on one thread while its warm-up may still draw on another)
_DRAWING = threading.Lock()
_EVENT_COLOURS = {"fault_start": "tab:orange", "fault_end": "tab:green", "diverged": "tab:red"}


@dataclass(frozen=True)
class Plot:
    """One rendered plot: a stable id (HTML anchor), a title and the SVG element text."""

    key: str
    title: str
    svg: str


def decimate(t: F64, y: F64, max_points: int = MAX_POINTS) -> tuple[F64, F64]:
    """At most ``max_points`` samples of (t, y) that keep each bucket's minimum and maximum.

    The N samples are split into ``max_points // 2`` contiguous buckets; each contributes its
    smallest and its largest finite value, in time order. Shorter inputs are returned as they are
    (with non-finite samples removed).
    """
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    ok = np.isfinite(y) & np.isfinite(t)
    if not ok.all():
        t, y = t[ok], y[ok]
    n = y.size
    if n <= max_points:
        return t, y
    buckets = max(1, max_points // 2)
    edges = np.linspace(0, n, buckets + 1).astype(np.int64)
    starts = edges[:-1]
    idx_min = np.empty(buckets, dtype=np.int64)
    idx_max = np.empty(buckets, dtype=np.int64)
    # reduceat gives the bucket minima/maxima; locate them with a second, vectorised pass
    mins = np.minimum.reduceat(y, starts)
    maxs = np.maximum.reduceat(y, starts)
    bucket_of = np.repeat(np.arange(buckets), np.diff(edges))
    is_min = y == mins[bucket_of]
    is_max = y == maxs[bucket_of]
    pos = np.arange(n)
    # first index per bucket where the condition holds
    big = n + 1
    idx_min[:] = np.minimum.reduceat(np.where(is_min, pos, big), starts)
    idx_max[:] = np.minimum.reduceat(np.where(is_max, pos, big), starts)
    idx = np.unique(np.concatenate([idx_min, idx_max]))
    return t[idx], y[idx]


def figure_svg(fig: Figure, key: str) -> str:
    """The figure as an ``<svg>`` element for inline use (no XML prolog, no metadata)."""
    buf = StringIO()
    with rc_context({"svg.hashsalt": f"rlfj-{key}"}):  # ids unique per plot, stable per run
        fig.savefig(buf, format="svg", metadata={"Date": None})
    text = buf.getvalue()
    start = text.find("<svg")
    text = text[start:] if start >= 0 else text
    text = re.sub(r"<metadata>.*?</metadata>\s*", "", text, flags=re.S)
    # scale with the page: keep the viewBox, drop the fixed size
    text = re.sub(r'(<svg[^>]*?)\swidth="[^"]*"\sheight="[^"]*"', r"\1", text, count=1)
    return text.replace("<svg ", f'<svg role="img" aria-label="{key}" ', 1)


# the figure's margins [in]: the axes keep their size, a legend's rows are added above them
_LEFT_IN, _RIGHT_IN, _BOTTOM_IN, _TOP_IN = 0.8, 0.2, 0.45, 0.35
_LEGEND_FONT_PT = 8.0
_LEGEND_ROW_IN = 0.19  # one row of legend entries (8 pt text, its handle and the spacing)


def new_figure(width_in: float = 8.0, height_in: float = 2.8) -> Figure:
    # fixed margins: a layout engine costs an extra full draw per figure
    fig = Figure(figsize=(width_in, height_in))
    _margins(fig, width_in, height_in, _TOP_IN)
    return fig


def _margins(fig: Figure, width_in: float, height_in: float, top_in: float) -> None:
    fig.subplots_adjust(
        left=_LEFT_IN / width_in,
        right=1 - _RIGHT_IN / width_in,
        bottom=_BOTTOM_IN / height_in,
        top=1 - top_in / height_in,
    )


def legend_columns(labels: Sequence[str], width_in: float) -> int:
    """How many legend entries fit side by side in ``width_in`` inches of axes: an entry is its
    handle (2 em), the gap to the text (0.8 em), the text (about 0.6 em a character, an upper
    bound for the sans-serif glyphs) and the column spacing (2 em), at 8 pt."""
    em_in = _LEGEND_FONT_PT / 72.0
    widest = max((len(label) for label in labels), default=1)
    entry_in = (2.0 + 0.8 + 0.6 * widest + 2.0) * em_in
    return max(1, min(len(labels), int(width_in // entry_in)))


def row_major(n: int, ncol: int) -> list[int]:
    """The order to hand ``n`` legend entries to matplotlib (which fills its ``ncol`` columns
    one after the other, the longer ones first) so that they read row by row."""
    rows = -(-n // ncol)
    return [r * ncol + c for c in range(ncol) for r in range(rows) if r * ncol + c < n]


def _legend(ax: Axes) -> None:
    """The legend in rows above the axes (never over the data): as many entries a row as fit
    the axes' width; the figure grows by the rows it needs, so no entry is cut off."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    fig = ax.get_figure()
    assert isinstance(fig, Figure)
    width_in, height_in = (float(x) for x in fig.get_size_inches())
    fit = legend_columns(labels, width_in - _LEFT_IN - _RIGHT_IN)
    rows = -(-len(labels) // fit)
    ncol = -(-len(labels) // rows)  # the rows balanced
    order = row_major(len(labels), ncol)  # matplotlib fills a column, then the next
    handles, labels = [handles[k] for k in order], [labels[k] for k in order]
    top_in = max(_TOP_IN, 0.1 + rows * _LEGEND_ROW_IN)
    if top_in > _TOP_IN:  # taller by the extra rows; the axes keep their height
        height_in += top_in - _TOP_IN
        fig.set_size_inches(width_in, height_in)
        _margins(fig, width_in, height_in, top_in)
    ax.legend(
        handles,
        labels,
        loc="lower left",
        bbox_to_anchor=(0.0, 1.0),
        ncol=ncol,
        frameon=False,
        fontsize=_LEGEND_FONT_PT,
        borderaxespad=0.2,
    )


def _mark_events(ax: Axes, run: ReportRun) -> None:
    for ev in run.events[:50]:
        ax.axvline(ev.t, color=_EVENT_COLOURS.get(ev.kind, "tab:gray"), lw=0.8, ls=":", alpha=0.9)


def _lines(ax: Axes, t: F64, y: F64, labels: Sequence[str], max_points: int) -> None:
    for k, label in enumerate(labels):
        tt, yy = decimate(t, y[:, k], max_points)
        ax.plot(tt, yy, label=label)


def _windows(run: ReportRun, signal: str) -> list[tuple[float, float, float | None]]:
    """(limit, after, before) of the criteria on ``signal``."""
    out = []
    for spec in run.criteria_specs:
        if spec.get("type") == "error_ball" and signal == "e_norm":
            out.append((float(spec["radius"]), float(spec.get("after") or 0.0), spec.get("before")))
        elif spec.get("type") == "signal_bound" and spec.get("signal") == signal:
            out.append(
                (float(spec["max_abs"]), float(spec.get("after") or 0.0), spec.get("before"))
            )
    return out


def _finite_any(y: F64 | None) -> bool:
    return y is not None and y.size > 0 and bool(np.isfinite(y).any())


def path_plot(run: ReportRun, max_points: int) -> Plot | None:
    """Desired vs actual end-effector path in the plane of the two most-moving coordinates."""
    p, p_d = run.signal("p"), run.signal("p_d")
    if not _finite_any(p) or not _finite_any(p_d):
        return None
    assert p is not None and p_d is not None
    both = np.vstack([p, p_d])
    both = np.where(np.isfinite(both), both, np.nan)
    with np.errstate(invalid="ignore"):
        spread = np.nan_to_num(np.nanmax(both, axis=0) - np.nanmin(both, axis=0), nan=-1.0)
    labels = list(run.layout.group("p").labels)
    i, j = sorted(np.argsort(-spread, kind="stable")[:2])
    fig = new_figure(5.5, 4.6)
    ax = fig.add_subplot()
    step = max(1, int(np.ceil(len(p) / max_points)))  # a path has no envelope: a uniform stride
    for arr, label, style in ((p_d, "desired p_d", "--"), (p, "actual p", "-")):
        sel = np.vstack([arr[::step], arr[-1:]])
        ax.plot(sel[:, i], sel[:, j], style, label=label)
    ax.plot([p[0, i]], [p[0, j]], "o", color="tab:gray", ms=4, label="start")
    ax.set_xlabel(f"{labels[i]} [m]")
    ax.set_ylabel(f"{labels[j]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    _legend(ax)
    return Plot("path", "Desired vs actual path", figure_svg(fig, "path"))


def error_plot(run: ReportRun, max_points: int) -> Plot | None:
    """||e|| on a log axis, with each error ball's radius and its window."""
    e = run.signal("e_norm")
    if not _finite_any(e):
        return None
    assert e is not None
    fig = new_figure()
    ax = fig.add_subplot()
    tt, yy = decimate(run.t, e[:, 0], max_points)
    positive = yy[yy > 0]
    floor = float(positive.min()) * 0.5 if positive.size else 1e-12
    ax.plot(tt, np.maximum(yy, floor), label="‖e‖", color="tab:blue")
    for k, (radius, after, before) in enumerate(_windows(run, "e_norm")):
        end = float(before) if before is not None else (run.t_end or after)
        ax.hlines(
            radius,
            after,
            end,
            colors="tab:red",
            linestyles="--",
            label="error ball" if k == 0 else "_nolegend_",
        )
        ax.axvline(
            after, color="tab:purple", lw=0.9, ls="-.", label="after" if k == 0 else "_nolegend_"
        )
        if before is not None:
            ax.axvline(float(before), color="tab:purple", lw=0.9, ls=":")
    _mark_events(ax, run)
    ax.set_yscale("log")
    # a run starts on the path (e = 0): show a few decades below the peak, not down to 1e-16
    radii = [r for r, _, _ in _windows(run, "e_norm") if r > 0]
    top = max([float(positive.max())] + radii) if positive.size else 1.0
    low = max(floor, 1e-5 * top)
    if radii:
        low = min(low, 0.2 * min(radii))
    ax.set_ylim(low * 0.8, top * 1.6)
    if top * 1.6 >= 100.0 * low * 0.8:
        # two decades or more: decades labelled as plain text (matplotlib's 10^k labels go
        # through mathtext, whose parser costs more than the rest of the plot) and no minor
        # ticks, half the plot's time; a narrower axis keeps matplotlib's labelled minor ticks
        ax.yaxis.set_major_formatter(LogFormatter(labelOnlyBase=True))
        ax.yaxis.set_minor_locator(NullLocator())
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖e‖")
    _legend(ax)
    return Plot("error", "Tracking error ‖e‖", figure_svg(fig, "error"))


def joint_plot(run: ReportRun, group: str, title: str, ylabel: str, max_points: int) -> Plot | None:
    """One line per joint of ``group`` with the bounds of the criteria on it."""
    y = run.signal(group)
    if not _finite_any(y):
        return None
    assert y is not None
    g = run.layout.group(group)
    fig = new_figure()
    ax = fig.add_subplot()
    _lines(ax, run.t, y, g.labels or (g.name,), max_points)
    for k, (bound, after, before) in enumerate(_windows(run, group)):
        end = float(before) if before is not None else (run.t_end or after)
        for sign in (1.0, -1.0):
            ax.hlines(
                sign * bound,
                after,
                end,
                colors="tab:red",
                linestyles="--",
                label="bound" if k == 0 and sign > 0 else "_nolegend_",
            )
    _mark_events(ax, run)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel + (f" [{g.unit}]" if g.unit else ""))
    _legend(ax)
    return Plot(group, title, figure_svg(fig, group))


def gains_plot(run: ReportRun, max_points: int) -> Plot | None:
    """The norms of the adaptive terms ‖f‖, ‖A‖_F, ‖B‖_F."""
    names = [
        (n, lbl)
        for n, lbl in (("f_norm", "‖f‖"), ("A_norm", "‖A‖"), ("B_norm", "‖B‖"))
        if _finite_any(run.signal(n))
    ]
    if not names:
        return None
    fig = new_figure()
    ax = fig.add_subplot()
    for name, label in names:
        y = run.signal(name)
        assert y is not None
        tt, yy = decimate(run.t, y[:, 0], max_points)
        ax.plot(tt, yy, label=label)
    _mark_events(ax, run)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("norm")
    _legend(ax)
    return Plot("gains", "Adaptive gains ‖f‖, ‖A‖, ‖B‖", figure_svg(fig, "gains"))


def _bound_plots(run: ReportRun, max_points: int) -> list[Plot]:
    """A plot for every signal_bound criterion on a signal other than u."""
    seen: set[str] = set()
    out = []
    for spec in run.criteria_specs:
        sig = spec.get("signal")
        if spec.get("type") != "signal_bound" or sig in ("u", None) or sig in seen:
            continue
        seen.add(str(sig))
        if str(sig) in run.data:
            plot = joint_plot(
                run, str(sig), f"{sig} (bounded by a criterion)", str(sig), max_points
            )
            if plot is not None:
                out.append(plot)
    return out


def warm_up() -> None:
    """Draw one small plot with the report's style, as the plots draw theirs: matplotlib loads
    its font and builds its SVG writer's caches here (a third of the first report's time), not
    when the run has ended."""
    with _DRAWING, rc_context(_RC):  # type: ignore[arg-type]
        fig = new_figure(2.0, 1.5)
        ax = fig.add_subplot()
        ax.plot([0.0, 1.0], [0.0, 1.0], label="‖e‖ [m]")
        ax.set_xlabel("t [s]")
        _legend(ax)
        figure_svg(fig, "warm-up")


def standard_plots(run: ReportRun, max_points: int = MAX_POINTS) -> list[Plot]:
    """The report's plots, in page order; signals the log lacks are skipped."""
    with _DRAWING, rc_context(_RC):  # type: ignore[arg-type]  # mpl types the keys as Literal
        candidates = [
            path_plot(run, max_points),
            error_plot(run, max_points),
            joint_plot(run, "u", "Motor torque command u", "u", max_points),
            joint_plot(run, "E", "Torque-loop error E = T_d − T", "E", max_points),
            gains_plot(run, max_points),
            *_bound_plots(run, max_points),
        ]
    return [p for p in candidates if p is not None]
