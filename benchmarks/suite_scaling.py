"""Suite scaling: 8 equal cases with 2 jobs against 1 job, on the local process pool.

    .venv/bin/python benchmarks/suite_scaling.py [--duration 1.0] [--cases 8] [--no-report]

Prints both wall times and their ratio (the issue's target on a 2-core machine: at most 0.6),
with the load average, since other work on the machine moves the figure. A script, not a test.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rlfj.tools.suite import run_suite  # noqa: E402
from rlfj.tools.suite.progress import PlainProgress  # noqa: E402


def suite_file(dir_: Path, n: int, duration: float) -> Path:
    """n cases that differ only in simulation.seed (which no part of this scenario draws from)."""
    p = dir_ / "scaling.yaml"
    p.write_text(
        f"extends: {ROOT / 'scenarios' / 'planar2_circle.yaml'}\nname: scaling\n"
        f"simulation: {{duration: {duration}}}\n"
        "criteria:\n  - {name: tracking, type: error_ball, radius: 0.05}\n"
        f"sweep:\n  grid:\n    simulation.seed: {list(range(n))}\n"
    )
    return p


def timed(path: Path, out: Path, jobs: int, report: bool) -> float:
    t0 = time.perf_counter()
    res = run_suite(
        [path], out_dir=out, jobs=jobs, report=report, progress=PlainProgress(open(os.devnull, "w"))
    )  # noqa: SIM115
    wall = time.perf_counter() - t0
    if not res.passed:
        raise SystemExit(f"the scaling suite failed: {[r.status for r in res.results]}")
    return wall


def main(figures: dict[str, Any] | None = None, argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1.0, help="simulated seconds per case")
    ap.add_argument("--cases", type=int, default=8)
    ap.add_argument("--no-report", action="store_true", help="skip report.html per case")
    args = ap.parse_args(argv if argv is not None else [])
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        path = suite_file(d, args.cases, args.duration)
        timed(path, d / "warm", 2, False)  # start the fork server, warm the caches
        load0 = os.getloadavg()[0]
        one = timed(path, d / "one", 1, not args.no_report)
        two = timed(path, d / "two", 2, not args.no_report)
        load1 = os.getloadavg()[0]
    ratio = two / one
    print(
        f"suite scaling: {args.cases} cases x {args.duration:g} s simulated, "
        f"{os.cpu_count()} CPUs, load average {load0:.1f} -> {load1:.1f}"
    )
    print(f"  1 job : {one:6.1f} s wall")
    print(f"  2 jobs: {two:6.1f} s wall")
    print(f"  ratio 2 jobs / 1 job: {ratio:.2f} (target <= 0.6)")
    if figures is not None:
        figures["suite_scaling"] = {
            "cases": args.cases,
            "duration_s": args.duration,
            "jobs1_wall_s": one,
            "jobs2_wall_s": two,
            "ratio": ratio,
            "load_average": [load0, load1],
        }


if __name__ == "__main__":
    main(argv=sys.argv[1:])
