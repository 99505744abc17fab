"""Shared helpers of the benchmark scripts: interleaved timing, medians, the JSON output."""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"
ROBOTS = ROOT / "robots"
BENCH_JSON = ROOT / "reports" / "bench.json"
PLANAR = SCENARIOS / "planar2_circle.yaml"
SEVEN_DOF = SCENARIOS / "iiwa14_waypoints_arm_angle.yaml"


def per_call_us(fn: Callable[[], None], calls: int) -> float:
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls * 1e6


def interleaved_ratio(
    a: Callable[[], float], b: Callable[[], float], repeats: int = 7
) -> tuple[float, float, float]:
    """Median of a()/b() over interleaved repeats; returns (ratio, median a, median b)."""
    ra, rb, ratios = [], [], []
    for _ in range(repeats):
        x = a()
        y = b()
        ra.append(x)
        rb.append(y)
        ratios.append(x / y)
    return statistics.median(ratios), statistics.median(ra), statistics.median(rb)


def record(figures: dict[str, float | None], key: str, value: float | None, text: str) -> None:
    figures[key] = value
    shown = "n/a" if value is None else f"{value:.4g}"
    print(f"{key:28s} {shown:>10s}  {text}", flush=True)


def write_json(figures: dict[str, float | None], retired: tuple[str, ...] = ()) -> None:
    BENCH_JSON.parent.mkdir(parents=True, exist_ok=True)
    old: dict[str, float | None] = {}
    if BENCH_JSON.exists():
        try:
            old = json.loads(BENCH_JSON.read_text())
        except ValueError:
            old = {}
    old.update(figures)
    for key in retired:  # figures no longer measured
        old.pop(key, None)
    BENCH_JSON.write_text(json.dumps(old, indent=2) + "\n")
