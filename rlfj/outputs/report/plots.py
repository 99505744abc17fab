"""The report's plots, as inline SVG text (:mod:`rlfj.outputs.report.svgplot`: drawn directly,
a few milliseconds a plot).

Every line is decimated to at most ``max_points`` points with a min/max envelope per bucket
(:func:`decimate`), so peaks survive however long the run. Non-finite samples (a diverged run)
are dropped from the lines, not plotted as jumps to infinity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rlfj.outputs.report.data import ReportRun
from rlfj.outputs.report.svgplot import Axes, Figure, legend_columns

__all__ = ["MAX_POINTS", "Plot", "decimate", "legend_columns", "standard_plots"]

F64 = NDArray[np.float64]
MAX_POINTS = 2000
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


def _mark_events(ax: Axes, run: ReportRun) -> None:
    for ev in run.events[:50]:
        ax.vline(ev.t, _EVENT_COLOURS.get(ev.kind, "tab:gray"), ":", 0.8, opacity=0.9)


def _lines(ax: Axes, t: F64, y: F64, labels: Sequence[str], max_points: int) -> None:
    for k, label in enumerate(labels):
        tt, yy = decimate(t, y[:, k], max_points)
        ax.line(tt, yy, label=label)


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
    fig = Figure(5.5, 4.6)
    ax = fig.axes[0]
    ax.equal = True
    step = max(1, int(np.ceil(len(p) / max_points)))  # a path has no envelope: a uniform stride
    for arr, label, style in ((p_d, "desired p_d", "--"), (p, "actual p", "-")):
        sel = np.vstack([arr[::step], arr[-1:]])
        ax.line(sel[:, i], sel[:, j], label=label, style=style)
    ax.point(float(p[0, i]), float(p[0, j]), "tab:gray", 4.0, label="start")
    ax.xlabel = f"{labels[i]} [m]"
    ax.ylabel = f"{labels[j]} [m]"
    return Plot("path", "Desired vs actual path", fig.svg("path"))


def error_plot(run: ReportRun, max_points: int) -> Plot | None:
    """||e|| on a log axis, with each error ball's radius and its window."""
    e = run.signal("e_norm")
    if not _finite_any(e):
        return None
    assert e is not None
    fig = Figure()
    ax = fig.axes[0]
    ax.log_y = True
    tt, yy = decimate(run.t, e[:, 0], max_points)
    positive = yy[yy > 0]
    floor = float(positive.min()) * 0.5 if positive.size else 1e-12
    ax.line(tt, np.maximum(yy, floor), label="‖e‖", colour="tab:blue")
    for k, (radius, after, before) in enumerate(_windows(run, "e_norm")):
        end = float(before) if before is not None else (run.t_end or after)
        ax.hline(radius, after, end, "tab:red", "--", label="error ball" if k == 0 else None)
        ax.vline(after, "tab:purple", "-.", 0.9, label="after" if k == 0 else None)
        if before is not None:
            ax.vline(float(before), "tab:purple", ":", 0.9)
    _mark_events(ax, run)
    # a run starts on the path (e = 0): show a few decades below the peak, not down to 1e-16
    radii = [r for r, _, _ in _windows(run, "e_norm") if r > 0]
    top = max([float(positive.max())] + radii) if positive.size else 1.0
    low = max(floor, 1e-5 * top)
    if radii:
        low = min(low, 0.2 * min(radii))
    ax.ylim = (low * 0.8, top * 1.6)
    ax.xlabel = "t [s]"
    ax.ylabel = "‖e‖"
    return Plot("error", "Tracking error ‖e‖", fig.svg("error"))


def joint_plot(run: ReportRun, group: str, title: str, ylabel: str, max_points: int) -> Plot | None:
    """One line per joint of ``group`` with the bounds of the criteria on it."""
    y = run.signal(group)
    if not _finite_any(y):
        return None
    assert y is not None
    g = run.layout.group(group)
    fig = Figure()
    ax = fig.axes[0]
    _lines(ax, run.t, y, g.labels or (g.name,), max_points)
    for k, (bound, after, before) in enumerate(_windows(run, group)):
        end = float(before) if before is not None else (run.t_end or after)
        for sign in (1.0, -1.0):
            label = "bound" if k == 0 and sign > 0 else None
            ax.hline(sign * bound, after, end, "tab:red", "--", label=label)
    _mark_events(ax, run)
    ax.xlabel = "t [s]"
    ax.ylabel = ylabel + (f" [{g.unit}]" if g.unit else "")
    return Plot(group, title, fig.svg(group))


def gains_plot(run: ReportRun, max_points: int) -> Plot | None:
    """The norms of the adaptive terms ‖f‖, ‖A‖_F, ‖B‖_F."""
    names = [
        (n, lbl)
        for n, lbl in (("f_norm", "‖f‖"), ("A_norm", "‖A‖"), ("B_norm", "‖B‖"))
        if _finite_any(run.signal(n))
    ]
    if not names:
        return None
    fig = Figure()
    ax = fig.axes[0]
    for name, label in names:
        y = run.signal(name)
        assert y is not None
        tt, yy = decimate(run.t, y[:, 0], max_points)
        ax.line(tt, yy, label=label)
    _mark_events(ax, run)
    ax.xlabel = "t [s]"
    ax.ylabel = "norm"
    return Plot("gains", "Adaptive gains ‖f‖, ‖A‖, ‖B‖", fig.svg("gains"))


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


def standard_plots(run: ReportRun, max_points: int = MAX_POINTS) -> list[Plot]:
    """The report's plots, in page order; signals the log lacks are skipped."""
    candidates = [
        path_plot(run, max_points),
        error_plot(run, max_points),
        joint_plot(run, "u", "Motor torque command u", "u", max_points),
        joint_plot(run, "E", "Torque-loop error E = T_d − T", "E", max_points),
        gains_plot(run, max_points),
        *_bound_plots(run, max_points),
    ]
    return [p for p in candidates if p is not None]
