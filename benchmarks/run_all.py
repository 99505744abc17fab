"""``make bench``: every benchmark figure, one line each, and reports/bench.json.

Arguments name the benchmarks to run (``fast_path mujoco``: those two); ``fast_path:pip`` runs
one part of a benchmark that has parts (``bench_fast_path.main``'s ``only``).

These are scripts, not tests: nothing here asserts on time.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import (  # noqa: E402
    bench_commands,
    bench_controller,
    bench_end_to_end,
    bench_fast_path,
    bench_mujoco,
    bench_peer,
    bench_plant,
    bench_prediction,
    bench_stability,
)
from benchmarks.common import BENCH_JSON, write_json  # noqa: E402


def main() -> None:
    figures: dict = {}
    only = {arg.partition(":")[0]: arg.partition(":")[2] for arg in sys.argv[1:]}
    for name, mod in (
        ("plant", bench_plant),
        ("controller", bench_controller),
        ("peer", bench_peer),
        ("mujoco", bench_mujoco),
        ("end_to_end", bench_end_to_end),
        ("stability", bench_stability),
        ("prediction", bench_prediction),
        ("fast_path", bench_fast_path),
        ("commands", bench_commands),
    ):
        if only and name not in only:
            continue
        if only.get(name):
            mod.main(figures, only[name])
        else:
            mod.main(figures)
        write_json(figures)
    figures.pop("mujoco_peer_ratio_7dof", None)  # retired (issue 29)
    write_json(figures, retired=("mujoco_peer_ratio_7dof", "mujoco_peer_error_ball_rel_diff_7dof"))
    print(f"wrote {BENCH_JSON}")


if __name__ == "__main__":
    main()
