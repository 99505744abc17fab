"""Line charts as inline SVG text, drawn directly (no plotting library).

A report draws a handful of line charts for every run; a general plotting library spends most
of that time creating and measuring tick and text objects (a third of a second per report,
the largest cost of writing a run's outputs). The charts here are what the reports need and
nothing more: stacked panels of lines, horizontal and vertical rules and points on linear or
logarithmic axes, with ticks at round numbers, grid lines, axis labels and a legend in rows
above each panel (never over the data). Text is SVG text in a sans-serif font; its width is
estimated from its length (0.6 em a character, an upper bound for sans-serif glyphs), which is
what the legend's layout uses to keep every entry inside the figure.

Sizes are in inches, as the figure's; the SVG's user unit is the point (72 per inch) and the
figure scales with the page (a viewBox, no fixed size).
"""

from __future__ import annotations

import html
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

#: matplotlib's "tab10" palette, by the names the plots use
COLOURS = {
    "tab:blue": "#1f77b4",
    "tab:orange": "#ff7f0e",
    "tab:green": "#2ca02c",
    "tab:red": "#d62728",
    "tab:purple": "#9467bd",
    "tab:brown": "#8c564b",
    "tab:pink": "#e377c2",
    "tab:gray": "#7f7f7f",
    "tab:olive": "#bcbd22",
    "tab:cyan": "#17becf",
}
CYCLE = tuple(COLOURS.values())
#: dash patterns, in line widths
DASHES = {"-": None, "--": (3.7, 1.6), ":": (1.0, 1.65), "-.": (6.4, 1.6, 1.0, 1.6)}

FONT = "DejaVu Sans, Bitstream Vera Sans, Helvetica, Arial, sans-serif"
FONT_PT = 9.0
LEGEND_FONT_PT = 8.0
EM_PER_CHAR = 0.6  # an upper bound of a sans-serif glyph's advance, in em
MARGINS_IN = (0.8, 0.2, 0.45, 0.35)  # left, right, bottom, top of a panel without a legend
LEGEND_ROW_IN = 0.19  # one row of legend entries (8 pt text, its handle and the spacing)
PANEL_GAP_IN = 0.45  # between stacked panels (their x labels)
TICK_PT = 3.5


def text_width_pt(text: str, size_pt: float) -> float:
    """An upper bound of ``text``'s width at ``size_pt`` (0.6 em a character)."""
    return EM_PER_CHAR * size_pt * len(text)


def legend_columns(labels: Sequence[str], width_in: float) -> int:
    """How many legend entries fit side by side in ``width_in`` inches of axes: an entry is its
    handle (2 em), the gap to the text (0.8 em), the text (about 0.6 em a character, an upper
    bound for the sans-serif glyphs) and the column spacing (2 em), at 8 pt."""
    em_in = LEGEND_FONT_PT / 72.0
    widest = max((len(label) for label in labels), default=1)
    entry_in = (2.0 + 0.8 + EM_PER_CHAR * widest + 2.0) * em_in
    return max(1, min(len(labels), int(width_in // entry_in)))


def nice_ticks(lo: float, hi: float, most: int) -> list[float]:
    """At most ``most`` + 1 ticks at multiples of 1, 2, 2.5 or 5 times a power of ten that
    cover [lo, hi] from inside (the first and last within the interval)."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    raw = (hi - lo) / max(1, most)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(power * m for m in (1.0, 2.0, 2.5, 5.0, 10.0) if power * m >= raw * (1 - 1e-9))
    first = math.ceil(lo / step - 1e-9)
    last = math.floor(hi / step + 1e-9)
    return [k * step for k in range(first, last + 1)]


def tick_label(value: float, step: float) -> str:
    """``value`` with as many decimals as the ticks' ``step`` needs; a minus sign, not a
    hyphen."""
    if value == 0:
        return "0"
    big = max(abs(value), abs(step))
    if big >= 1e5 or big < 1e-4:
        text = f"{value:.3g}"
    else:
        decimals = max(0, -math.floor(math.log10(abs(step)) + 1e-9))
        if round(step / 10.0**-decimals, 6) % 1:  # 2.5 x 10^k: one more
            decimals += 1
        text = f"{value:.{decimals}f}"
    return text.replace("-", "\u2212")


@dataclass
class _Item:
    kind: str  # "line", "hline", "vline", "point"
    x: F64
    y: F64
    colour: str
    style: str = "-"
    width: float = 1.1
    label: str | None = None
    opacity: float = 1.0
    size: float = 4.0


@dataclass
class Axes:
    """One panel: what it draws, its axis labels and limits."""

    log_y: bool = False
    equal: bool = False  # one data unit as long on both axes (the x or y range widened)
    xlabel: str = ""
    ylabel: str = ""
    ylim: tuple[float, float] | None = None
    items: list[_Item] = field(default_factory=list)
    _cycle: int = 0

    def _colour(self, colour: str | None) -> str:
        if colour is None:
            colour = CYCLE[self._cycle % len(CYCLE)]
            self._cycle += 1
        return COLOURS.get(colour, colour)

    def line(
        self,
        x: Sequence[float] | F64,
        y: Sequence[float] | F64,
        label: str | None = None,
        colour: str | None = None,
        style: str = "-",
        width: float = 1.1,
    ) -> None:
        """A line through (x, y) (non-finite points dropped); the next palette colour unless
        ``colour`` is given."""
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        ok = np.isfinite(x) & np.isfinite(y)
        if self.log_y:
            ok &= y > 0
        self.items.append(_Item("line", x[ok], y[ok], self._colour(colour), style, width, label))

    def point(self, x: float, y: float, colour: str, size: float = 4.0, label: str | None = None):
        self.items.append(
            _Item(
                "point", np.array([x]), np.array([y]), self._colour(colour), label=label, size=size
            )
        )

    def hline(
        self,
        y: float,
        x0: float,
        x1: float,
        colour: str,
        style: str = "--",
        label: str | None = None,
    ) -> None:
        """A horizontal rule at ``y`` from ``x0`` to ``x1``."""
        self.items.append(
            _Item(
                "hline",
                np.array([x0, x1]),
                np.array([y, y]),
                self._colour(colour),
                style,
                1.5,
                label,
            )
        )

    def vline(
        self,
        x: float,
        colour: str,
        style: str = "-",
        width: float = 1.0,
        label: str | None = None,
        opacity: float = 1.0,
    ) -> None:
        """A vertical rule at ``x`` across the panel."""
        self.items.append(
            _Item(
                "vline",
                np.array([x]),
                np.zeros(0),
                self._colour(colour),
                style,
                width,
                label,
                opacity,
            )
        )

    def labels(self) -> list[str]:
        return [i.label for i in self.items if i.label]


class Figure:
    """``rows`` panels stacked, ``width_in`` wide, each ``panel_height_in`` tall with its
    margins (plus the rows its legend needs)."""

    def __init__(self, width_in: float = 8.0, height_in: float = 2.8, rows: int = 1):
        self.width_in = width_in
        self.panel_height_in = height_in / rows
        self.axes = [Axes() for _ in range(rows)]

    def svg(self, key: str) -> str:
        """The figure as an ``<svg>`` element (ids prefixed by ``key``, unique on a page)."""
        uid = re.sub(r"[^A-Za-z0-9_-]", "_", key)  # the ids (a joint's name may hold spaces)
        left, right, bottom, top = (m * 72.0 for m in MARGINS_IN)
        width = self.width_in * 72.0
        inner_w = width - left - right
        parts: list[str] = []
        y = 0.0
        legends = []
        for k, ax in enumerate(self.axes):
            labels = ax.labels()
            ncol, rows = _legend_shape(labels, inner_w / 72.0)
            top_k = max(top, (0.1 + rows * LEGEND_ROW_IN) * 72.0) if labels else top
            plot_h = self.panel_height_in * 72.0 - top - bottom
            box = (left, y + top_k, inner_w, plot_h)
            parts.append(_panel(ax, box, f"{uid}-{k}", k + 1, f"#{uid}-tick"))
            if labels:
                legends.append(_legend(ax, labels, ncol, box, k + 1))
            y += top_k + plot_h + bottom + (PANEL_GAP_IN * 72.0 if k + 1 < len(self.axes) else 0)
        height = y
        marker = (
            f'<defs><path id="{uid}-tick" d="M 0 0 L 0 {TICK_PT}" '
            'style="stroke: #000000; stroke-width: 0.8"/></defs>'
        )
        body = "".join(parts) + "".join(legends)
        return (
            f'<svg role="img" aria-label="{html.escape(key)}" xmlns="http://www.w3.org/2000/svg" '
            f'xmlns:xlink="http://www.w3.org/1999/xlink" viewBox="0 0 {width:.2f} {height:.2f}" '
            f'version="1.1" font-family="{FONT}">{marker}<g id="figure_1">'
            f'<rect x="0" y="0" width="{width:.2f}" height="{height:.2f}" style="fill: #ffffff"/>'
            f"{body}</g></svg>"
        )


def _legend_shape(labels: Sequence[str], width_in: float) -> tuple[int, int]:
    """(columns, rows) of a legend of ``labels``: as many entries a row as fit, the rows
    balanced."""
    if not labels:
        return 0, 0
    fit = legend_columns(labels, width_in)
    rows = -(-len(labels) // fit)
    return -(-len(labels) // rows), rows


def _limits(ax: Axes, box_w: float, box_h: float) -> tuple[float, float, float, float]:
    """The panel's data limits: the items' extent with 5 % margins (in log10 for a log y),
    ``ylim`` where set, widened for ``equal``."""
    xs = [i.x for i in ax.items if i.x.size]
    ys = [i.y for i in ax.items if i.kind != "vline" and i.y.size]
    x = np.concatenate(xs) if xs else np.zeros(1)
    yy = np.concatenate(ys) if ys else np.ones(1)
    if ax.log_y:
        yy = np.log10(yy[yy > 0]) if np.any(yy > 0) else np.zeros(1)

    def span(v: F64) -> tuple[float, float]:
        lo, hi = float(np.min(v)), float(np.max(v))
        if hi - lo <= 1e-300 * max(1.0, abs(lo)):
            pad = abs(lo) * 0.05 if lo else 1.0
            return lo - pad, hi + pad
        pad = 0.05 * (hi - lo)
        return lo - pad, hi + pad

    x0, x1 = span(x)
    y0, y1 = span(yy)
    if ax.ylim is not None:
        y0, y1 = (math.log10(v) for v in ax.ylim) if ax.log_y else ax.ylim
    if ax.equal:  # the data's units as long on both axes: widen the narrower range
        per_x, per_y = (x1 - x0) / box_w, (y1 - y0) / box_h
        if per_x > per_y:
            mid, half = 0.5 * (y0 + y1), 0.5 * per_x * box_h
            y0, y1 = mid - half, mid + half
        else:
            mid, half = 0.5 * (x0 + x1), 0.5 * per_y * box_w
            x0, x1 = mid - half, mid + half
    return x0, x1, y0, y1


def _stroke(colour: str, style: str, width: float, opacity: float = 1.0) -> str:
    dash = DASHES.get(style)
    css = f"fill: none; stroke: {colour}; stroke-width: {width:g}; stroke-linecap: square"
    if dash is not None:
        css += "; stroke-dasharray: " + ",".join(f"{d * width:.2f}" for d in dash)
        css = css.replace("square", "butt")
    if opacity < 1:
        css += f"; stroke-opacity: {opacity:g}"
    return css


def _path(px: F64, py: F64) -> str:
    if len(px) == 0:
        return ""
    # one %-format of every coordinate (in C; a quarter of the time of a format per point)
    flat = np.column_stack([px, py]).ravel().tolist()
    return "M " + " L ".join(["%.2f %.2f"] * len(px)) % tuple(flat)


def _y_ticks(ax: Axes, y0: float, y1: float, bh: float) -> list[tuple[float, str]]:
    """(value on the axis: log10 of it for a log axis, label) of the panel's y ticks: round
    numbers, or decades (1, 2 and 5 of each across less than two of them)."""
    if not ax.log_y:
        yt = [t for t in nice_ticks(y0, y1, max(3, min(8, int(bh / 30)))) if y0 <= t <= y1]
        step = yt[1] - yt[0] if len(yt) > 1 else 1.0
        return [(t, tick_label(t, step)) for t in yt]
    yt = [float(d) for d in range(math.ceil(y0 - 1e-9), math.floor(y1 + 1e-9) + 1)]
    if len(yt) < 2:
        yt = [
            math.log10(m * 10.0**d)
            for d in range(math.floor(y0), math.ceil(y1) + 1)
            for m in (1, 2, 5)
            if y0 <= math.log10(m * 10.0**d) <= y1
        ]
    out = []
    for t in yt:
        dec = math.floor(t + 1e-9)
        mant = 10.0**t / 10.0**dec
        lead = "" if abs(mant - 1) < 1e-6 else f"{mant:.0f}\u00d7"
        sign = "\u2212" if dec < 0 else ""
        exponent = f'<tspan dy="-3" font-size="{FONT_PT * 0.7:g}">{sign}{abs(dec)}</tspan>'
        out.append((t, f"{lead}10{exponent}"))
    return out


def _items(ax: Axes, sx: Any, sy: Any, by: float, bh: float) -> list[str]:
    """The SVG elements of the panel's lines, rules and points."""
    out = []
    for it in ax.items:
        if it.kind == "point":
            X, Y = float(sx(it.x[0])), float(sy(it.y[0]))
            out.append(
                f'<circle cx="{X:.2f}" cy="{Y:.2f}" r="{it.size / 2:g}" style="fill: {it.colour}; '
                f'stroke: {it.colour}"/>'
            )
            continue
        if it.kind == "vline":
            X = float(sx(it.x[0]))
            d = f"M {X:.2f} {by:.2f} L {X:.2f} {by + bh:.2f}"
        else:
            d = _path(sx(it.x), sy(it.y))
        if d:
            out.append(
                f'<path d="{d}" style="{_stroke(it.colour, it.style, it.width, it.opacity)}"/>'
            )
    return out


def _panel(
    ax: Axes, box: tuple[float, float, float, float], uid: str, n: int, tick_ref: str
) -> str:
    """One panel's SVG: background, grid, items (clipped to the panel), frame, ticks (the tick
    mark ``tick_ref``) and labels."""
    bx, by, bw, bh = box
    x0, x1, y0, y1 = _limits(ax, bw, bh)

    def sx(v: F64 | float) -> F64:
        return bx + (np.asarray(v, dtype=np.float64) - x0) / (x1 - x0) * bw

    def sy(v: F64 | float) -> F64:
        v = np.asarray(v, dtype=np.float64)
        if ax.log_y:
            v = np.log10(np.where(v > 0, v, np.nan))
        return by + bh - (v - y0) / (y1 - y0) * bh

    ticks, grid = [], []
    xt = [t for t in nice_ticks(x0, x1, max(3, min(9, int(bw / 55)))) if x0 <= t <= x1]
    step_x = xt[1] - xt[0] if len(xt) > 1 else 1.0
    for t in xt:
        X = float(sx(t))
        grid.append(f"M {X:.2f} {by:.2f} L {X:.2f} {by + bh:.2f}")
        ticks.append(
            f'<use xlink:href="{tick_ref}" x="{X:.2f}" y="{by + bh:.2f}" '
            'style="stroke: #000000; stroke-width: 0.8"/>'
            f'<text x="{X:.2f}" y="{by + bh + TICK_PT + FONT_PT + 1:.2f}" font-size="{FONT_PT:g}" '
            f'text-anchor="middle">{tick_label(t, step_x)}</text>'
        )
    ylabels = _y_ticks(ax, y0, y1, bh)
    for t, text in ylabels:
        Y = by + bh - (t - y0) / (y1 - y0) * bh
        grid.append(f"M {bx:.2f} {Y:.2f} L {bx + bw:.2f} {Y:.2f}")
        ticks.append(
            f'<path d="M {bx - TICK_PT:.2f} {Y:.2f} L {bx:.2f} {Y:.2f}" '
            'style="stroke: #000000; stroke-width: 0.8"/>'
            f'<text x="{bx - TICK_PT - 2:.2f}" y="{Y + FONT_PT * 0.35:.2f}" '
            f'font-size="{FONT_PT:g}" text-anchor="end">{text}</text>'
        )
    corners = f"M {bx:.2f} {by + bh:.2f} L {bx + bw:.2f} {by + bh:.2f} L {bx + bw:.2f} {by:.2f} "
    corners += f"L {bx:.2f} {by:.2f} z"
    clip = f"clip-{uid}"
    out = [
        f'<g id="axes_{n}"><g id="patch_{2 * n}"><path d="{corners}" style="fill: #ffffff"/></g>',
        f'<path d="{" ".join(grid)}" style="fill: none; stroke: #b0b0b0; stroke-opacity: 0.3; '
        'stroke-width: 0.8"/>',
        *ticks,
        f'<defs><clipPath id="{clip}"><rect x="{bx:.2f}" y="{by:.2f}" width="{bw:.2f}" '
        f'height="{bh:.2f}"/></clipPath></defs><g clip-path="url(#{clip})">',
        *_items(ax, sx, sy, by, bh),
        "</g>",
        f'<g id="patch_{2 * n + 1}"><path d="{corners}" style="fill: none; stroke: #000000; '
        'stroke-width: 0.8; stroke-linejoin: miter"/></g>',
    ]
    if ax.xlabel:
        out.append(
            f'<text x="{bx + bw / 2:.2f}" y="{by + bh + TICK_PT + 2 * FONT_PT + 5:.2f}" '
            f'font-size="{FONT_PT:g}" text-anchor="middle">{html.escape(ax.xlabel)}</text>'
        )
    if ax.ylabel:
        widest = max((len(t) for _, t in ylabels if "<" not in t), default=4)
        X = bx - TICK_PT - 4 - text_width_pt("0" * widest, FONT_PT) * 0.85 - FONT_PT * 0.6
        out.append(
            f'<text transform="translate({max(X, FONT_PT):.2f} {by + bh / 2:.2f}) rotate(-90)" '
            f'font-size="{FONT_PT:g}" text-anchor="middle">{html.escape(ax.ylabel)}</text>'
        )
    out.append("</g>")
    return "".join(out)


def _legend(
    ax: Axes, labels: Sequence[str], ncol: int, box: tuple[float, float, float, float], n: int
) -> str:
    """The legend of ``ax`` in rows above its panel, entries read row by row."""
    bx, by, _, _ = box
    em = LEGEND_FONT_PT
    items = [i for i in ax.items if i.label]
    rows = -(-len(items) // ncol)
    widths = [0.0] * ncol
    for k, it in enumerate(items):
        c = k % ncol
        widths[c] = max(widths[c], (2.0 + 0.8) * em + text_width_pt(it.label or "", em))
    lefts = [bx + 0.2 * em + sum(widths[:c]) + 2.0 * em * c for c in range(ncol)]
    row_h = LEGEND_ROW_IN * 72.0
    base = by - 0.2 * em - rows * row_h
    out = [f'<g id="legend_{n}">']
    for k, it in enumerate(items):
        r, c = divmod(k, ncol)
        X, Y = lefts[c], base + (r + 0.5) * row_h
        if it.kind == "point":
            out.append(
                f'<circle cx="{X + em:.2f}" cy="{Y:.2f}" r="{it.size / 2:g}" '
                f'style="fill: {it.colour}; stroke: {it.colour}"/>'
            )
        else:
            out.append(
                f'<path d="M {X:.2f} {Y:.2f} L {X + 2 * em:.2f} {Y:.2f}" '
                f'style="{_stroke(it.colour, it.style, min(it.width, 1.5), it.opacity)}"/>'
            )
        out.append(
            f'<g id="text_{k + 1}"><text x="{X + 2.8 * em:.2f}" y="{Y + em * 0.35:.2f}" '
            f'font-size="{em:g}">{html.escape(it.label or "")}</text></g>'
        )
    out.append("</g>")
    return "".join(out)
