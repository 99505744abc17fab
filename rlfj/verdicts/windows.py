"""Error-ball windows against a periodic trajectory's lap, read from the scenario alone.

Plain Python on the spec (no numba, no model): ``rlfj validate --schema-only`` runs it, and it
must stay as cheap as loading the file.
"""

from __future__ import annotations

import math
from typing import Any


def phase_angle(t: float, angular_velocity: float, ramp: float, start_angle: float) -> float:
    """The phase a(t) of the circle and figure-eight paths
    (:class:`rlfj.model.trajectories.AngleProfile`, its value alone): with u = t/T,

        a = a0 + omega T (5/2 u^4 - 3 u^5 + u^6)    for 0 <= t < T,
        a = a0 + omega T / 2 + omega (t - T)        for t >= T (and for every t when T = 0).
    """
    w, T = float(angular_velocity), float(ramp)
    if T > 0.0 and t < T:
        u = t / T
        u4 = u**4
        return start_angle + w * T * (2.5 * u4 - 3.0 * u4 * u + u4 * u * u)
    return start_angle + 0.5 * w * T + w * (t - T)


def lap_coverage_warnings(spec: Any) -> list[tuple[str, str]]:
    """``(key path, message)`` for every ``error_ball`` window of ``spec`` (a ScenarioSpec) that
    covers less than one lap of a periodic trajectory (``circle``, ``figure_eight``).

    The trajectory's phase a(t) (the ramp included) must advance by 2 pi over the window
    ``[after, min(before, duration))``: a shorter window measures the ball over part of the path
    only, and a verdict from it may not hold over the next lap (the path's hardest stretch may
    lie outside the window)."""
    tr = getattr(spec, "trajectory", None)
    if tr is None or getattr(tr, "type", None) not in ("circle", "figure_eight"):
        return []
    if not tr.angular_velocity:
        return []

    def phase(t: float) -> float:
        return phase_angle(t, tr.angular_velocity, tr.ramp, tr.start_angle)

    duration = float(spec.simulation.duration)
    lap = 2.0 * math.pi
    period = lap / abs(tr.angular_velocity)
    out = []
    for i, c in enumerate(spec.criteria):
        if getattr(c, "type", None) != "error_ball":
            continue
        start = float(c.after)
        end = duration if c.before is None else min(float(c.before), duration)
        if end <= start:
            continue  # the window holds no samples: the criterion fails and says so
        swept = abs(phase(end) - phase(start))
        if swept >= lap * (1.0 - 1e-9):
            continue
        # the end of a window from `start` that covers one lap (past the ramp: start + period)
        lo, hi = start, max(start, tr.ramp) + period
        a0 = phase(start)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if abs(phase(mid) - a0) < lap else (lo, mid)
        out.append(
            (
                f"criteria.{i}",
                f"error_ball '{c.name}': the window [{start:g}, {end:g}) s covers "
                f"{swept / lap:.0%} of one lap of the {tr.type} trajectory (period "
                f"{period:.4g} s), so its ball holds over part of the path only; a window "
                f"[{start:g}, {hi:.4g}) covers a lap",
            )
        )
    return out
