"""The report's charts (rlfj.outputs.report.svgplot): a line is drawn where its data are, read
back against the axis ticks the same SVG labels; ticks are round and cover the range; equal
axes are equal; a log axis spaces its decades evenly; the legend has every labelled item."""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from rlfj.outputs.report.svgplot import Figure, nice_ticks, tick_label

NS = {"s": "http://www.w3.org/2000/svg"}


def _number(text: str) -> float:
    return float(text.replace("\u2212", "-"))


def _ticks(root: ET.Element) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """(x pixel, value) of the x tick labels and (y pixel, value) of the y tick labels."""
    xs, ys = [], []
    for t in root.iter("{http://www.w3.org/2000/svg}text"):
        if t.get("transform") or not t.text:
            continue
        try:
            value = _number(t.text)
        except ValueError:
            continue
        if t.get("text-anchor") == "middle":
            xs.append((float(t.get("x", "nan")), value))
        elif t.get("text-anchor") == "end":
            ys.append((float(t.get("y", "nan")) - 9 * 0.35, value))
    return xs, ys


def _line_points(root: ET.Element, colour: str) -> np.ndarray:
    for p in root.iter("{http://www.w3.org/2000/svg}path"):
        if f"stroke: {colour}" in (p.get("style") or "") and p.get("d", "").count("L") > 3:
            nums = [float(v) for v in re.findall(r"-?\d+\.?\d*", p.get("d", ""))]
            return np.array(nums).reshape(-1, 2)
    raise AssertionError(f"no line of colour {colour}")


def _fit(pairs: list[tuple[float, float]]) -> tuple[float, float]:
    """pixel = a * value + b, by least squares over the labelled ticks."""
    v = np.array([b for _, b in pairs])
    px = np.array([a for a, _ in pairs])
    a, b = np.polyfit(v, px, 1)
    assert np.max(np.abs(a * v + b - px)) < 0.02  # the labelled ticks are on one straight axis
    return a, b


def test_a_line_is_drawn_where_its_data_are_against_the_labelled_ticks():
    t = np.linspace(0.0, 11.5, 400)
    y = 3.0 * np.sin(t) - 1.2
    fig = Figure()
    ax = fig.axes[0]
    ax.line(t, y, label="q")
    root = ET.fromstring(fig.svg("q"))
    xs, ys = _ticks(root)
    ax_, bx_ = _fit(xs)
    ay_, by_ = _fit(ys)
    pts = _line_points(root, "#1f77b4")
    assert len(pts) == len(t)
    np.testing.assert_allclose(pts[:, 0], ax_ * t + bx_, atol=0.011)
    np.testing.assert_allclose(pts[:, 1], ay_ * y + by_, atol=0.011)
    assert ay_ < 0  # y grows upwards
    # the ticks cover the data with 5 % margins either side
    assert min(v for _, v in xs) <= 0.6 and max(v for _, v in xs) >= 10.9


def test_equal_axes_give_a_data_unit_the_same_length_both_ways():
    a = np.linspace(0, 2 * np.pi, 200)
    fig = Figure(5.5, 4.6)
    ax = fig.axes[0]
    ax.equal = True
    ax.line(1.2 + 0.3 * np.cos(a), 0.6 + 0.05 * np.sin(a))  # a flat ellipse
    root = ET.fromstring(fig.svg("path"))
    xs, ys = _ticks(root)
    assert abs(_fit(xs)[0]) == pytest.approx(abs(_fit(ys)[0]), rel=1e-3)


def test_a_log_axis_spaces_its_decades_evenly():
    fig = Figure()
    ax = fig.axes[0]
    ax.log_y = True
    t = np.linspace(0, 1, 50)
    ax.line(t, 10.0 ** (-6 + 5 * t))
    ax.ylim = (1e-6, 1e-1)
    svg = fig.svg("error")
    exps = [int(e.replace("\u2212", "-")) for e in re.findall(r'">(\u2212?\d+)</tspan>', svg)]
    assert exps == list(range(-6, 0))
    root = ET.fromstring(svg)
    heights = [
        float(t.get("y", "nan"))
        for t in root.iter("{http://www.w3.org/2000/svg}text")
        if t.get("text-anchor") == "end"
    ]
    np.testing.assert_allclose(np.diff(heights), np.diff(heights)[0], atol=0.02)
    pts = _line_points(root, "#1f77b4")
    # the line is straight on a log axis: y = 10^(-6 + 5t)
    slope = np.polyfit(pts[:, 0], pts[:, 1], 1)
    assert np.max(np.abs(np.polyval(slope, pts[:, 0]) - pts[:, 1])) < 0.02


@pytest.mark.parametrize(
    "lo, hi, most", [(0.0, 11.5, 8), (-1017.0, 1013.0, 6), (0.2998, 0.9001, 6), (1e-7, 3e-7, 5)]
)
def test_ticks_are_round_and_cover_the_range(lo, hi, most):
    ticks = nice_ticks(lo, hi, most)
    assert 2 <= len(ticks) <= most + 1
    assert lo - 1e-12 <= ticks[0] and ticks[-1] <= hi + 1e-12
    step = ticks[1] - ticks[0]
    np.testing.assert_allclose(np.diff(ticks), step, rtol=1e-9)
    mantissa = step / 10.0 ** math.floor(math.log10(step))
    assert min(abs(mantissa - m) for m in (1.0, 2.0, 2.5, 5.0, 10.0)) < 1e-6
    assert ticks[0] - step < lo and ticks[-1] + step > hi  # none left out


def test_tick_labels():
    assert [tick_label(v, 0.25) for v in (0.0, 0.25, -0.5)] == ["0", "0.25", "\u22120.50"]
    assert [tick_label(v, 2.0) for v in (2.0, 10.0)] == ["2", "10"]
    assert tick_label(0.3, 0.1) == "0.3"


def test_every_labelled_item_has_a_legend_entry_above_its_panel():
    fig = Figure(8.0, 3.8, rows=2)
    top, below = fig.axes
    top.line([0, 1], [0, 1], label="run")
    top.line([0, 1], [1, 0], label="recorded", style="--")
    top.hline(0.5, 0, 1, "tab:red", label="bound")
    top.vline(0.5, "tab:purple", ":")
    below.line([0, 1], [0, 0.1], colour="tab:red")
    root = ET.fromstring(fig.svg("two"))
    legends = [
        g for g in root.iter("{http://www.w3.org/2000/svg}g") if g.get("id", "") == "legend_1"
    ]
    assert len(legends) == 1
    texts = [t.text for t in legends[0].iter("{http://www.w3.org/2000/svg}text")]
    assert texts == ["run", "recorded", "bound"]
    assert (
        len(
            [
                g
                for g in root.iter("{http://www.w3.org/2000/svg}g")
                if g.get("id", "").startswith("axes_")
            ]
        )
        == 2
    )


def test_ids_are_valid_whatever_the_key():
    """A plot's key may be a joint's name with spaces or slashes: its ids (the clip path, the
    tick mark) stay valid references."""
    fig = Figure()
    fig.axes[0].line([0, 1, 2], [0, 1, 4], label="q")
    svg = fig.svg("theta-left arm/joint 1")
    ids = re.findall(r'id="([^"]+)"', svg)
    refs = re.findall(r'(?:url\(#|href="#)([^")]+)', svg)
    assert refs and all(re.fullmatch(r"[A-Za-z0-9_-]+", i) for i in ids)
    assert set(refs) <= set(ids)
    assert 'aria-label="theta-left arm/joint 1"' in svg
