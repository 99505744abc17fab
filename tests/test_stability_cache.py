"""rlfj.controllers.stability.ScreenCache: a screen that reuses what it computed gives the verdict
computed
afresh, bit for bit (each point's class, every radius and every suggestion's value and note)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from rlfj.controllers import stability as st
from rlfj.runner import build
from rlfj.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "scenarios" / "planar2_circle.yaml"
IIWA = ROOT / "scenarios" / "iiwa14_waypoints_arm_angle.yaml"


class Fresh(st.ScreenCache):
    """Keeps nothing: every class and radius from the public functions, as the screen computed
    them before it had a cache (each classification whole, each Phi built anew)."""

    def rho(self, pt, gains, loop, slope):
        return st.spectral_radius(st.closed_loop_map(pt, gains, loop, slope=slope))

    def classify(self, pt, gains, loop):
        return st.classify_point(pt, gains, loop)

    def at_most(self, pt, gains, loop, level):
        order = {"stable": 0, "chattering": 1, "unstable": 2}
        return order[st.classify_point(pt, gains, loop)[0]] <= order[level]


def same(a: Any, b: Any) -> bool:
    """Equal, floats bit for bit (NaN equal to NaN)."""
    if isinstance(a, float) and isinstance(b, float):
        return a.hex() == b.hex() if not (math.isnan(a) and math.isnan(b)) else True
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def setup(path: Path, *overrides: str):
    scn = load_scenario(path, list(overrides))
    b = build(scn)
    pts = st.operating_points(b)
    return pts, st.Gains.from_spec(scn.spec.controller, b.plant.n), st.loop_of(b)


CASES = [
    (IIWA, (), "chattering"),
    (DEMO, ("controller.rate=1000",), "unstable"),
    (DEMO, ("controller.gains.ka=30", "controller.rate=2000"), "unstable"),
    (DEMO, ("controller.gains.b=50", "controller.gains.epsilon=0.05"), "chattering"),
    (DEMO, ("controller.gains.epsilon=0.01",), "chattering"),
    (DEMO, ("controller.gains.ka=100",), "unstable"),  # no single change: searched for bounded
    (DEMO, (), "stable"),
]


@pytest.mark.parametrize(("path", "overrides", "level"), CASES)
def test_a_cached_screen_gives_the_verdict_computed_afresh(path, overrides, level):
    pts, g, lp = setup(path, *overrides)
    v = st.screen(pts, g, lp)
    assert v.level == level
    ref = st.screen(pts, g, lp, cache=Fresh())
    assert same(v.to_dict(), ref.to_dict()) and v.message() == ref.message()
    none = st.screen(pts, g, lp, cache=st.ScreenCache(max_maps=0, max_values=0))
    assert same(v.to_dict(), none.to_dict())
    # each point's class computed on its own, and the radii at the worst point
    per = [st.classify_point(p, g, lp) for p in pts]
    assert same([(p.t, r, a) for p, (_, r, a) in zip(pts, per, strict=True)], v.per_point)
    k = [p.t for p in pts].index(v.t_worst)
    assert per[k][0] == v.level
    assert same(st.radius([pts[k]], g, lp, "inside")[0], v.rho_inside)
    assert same(st.radius([pts[k]], g, lp, "ka")[0], v.rho_ka)
    assert len(v.suggestions) == (0 if level == "stable" else 5)


def test_screens_sharing_a_cache_give_each_its_own_verdict():
    """As rlfj.tools.tune screens its grid: one cache over candidates of other gains and timing."""
    pts, g, lp = setup(DEMO)
    shared = st.ScreenCache(max_maps=8, max_values=64)  # small: entries are dropped on the way
    for beta in (0.1, 1.0, 10.0):
        for ka in (0.3, 1.0, 10.0):
            for rate in (10000.0, 2000.0):
                lp2 = replace(lp, decimation=max(1, round(1.0 / (rate * lp.dt))), Tc=1.0 / rate)
                g2 = replace(g, beta=g.beta * beta, ka=ka)
                a = st.screen(pts, g2, lp2, suggest=False, cache=shared)
                b = st.screen(pts, g2, lp2, suggest=False, cache=Fresh())
                assert same(a.to_dict(), b.to_dict())


def test_an_unstable_loop_no_single_change_stabilises_says_what_the_fixes_reach():
    """When no single change makes the loop stable, the search asks for bounded (chattering)
    instead, and the verdict and its message say so."""
    pts, g, lp = setup(DEMO, "controller.gains.ka=100")
    v = st.screen(pts, g, lp)
    assert v.level == "unstable" and v.suggestion_target == "chattering"
    assert "bounded (chattering)" in v.message()
    assert v.to_dict()["suggestion_target"] == "chattering"
    stable = st.screen(*setup(DEMO, "controller.rate=1000"))
    assert stable.suggestion_target == "stable" and "; stable with" in stable.message()


def test_points_equal_but_for_their_time_share_their_values_and_others_do_not(monkeypatch):
    """A path at rest at two times (the iiwa's waypoint it returns to) gives two equal points:
    the second one's class costs no spectral radius; one bit of theta apart, it does."""
    import numpy as np

    pts, g, lp = setup(DEMO, "controller.gains.epsilon=0.01")
    calls: list[int] = []
    real = st.spectral_radius
    monkeypatch.setattr(st, "spectral_radius", lambda M: calls.append(1) or real(M))
    memo = st.ScreenCache()
    first = memo.classify(pts[1], g, lp)
    n_first = len(calls)
    assert n_first > 0
    twin = replace(pts[1], t=pts[1].t + 1.0, theta=pts[1].theta.copy())
    assert same(memo.classify(twin, g, lp), first) and len(calls) == n_first
    theta = pts[1].theta.copy()
    theta[0] = np.nextafter(theta[0], np.inf)
    memo.classify(replace(pts[1], theta=theta), g, lp)
    assert len(calls) > n_first
    points = [*pts, twin]
    v = st.screen(points, g, lp)
    assert same(v.to_dict(), st.screen(points, g, lp, cache=Fresh()).to_dict())
