"""What users run, measured whole: ``rlfj run``, ``rlfj suite --jobs 2``, ``rlfj init`` with
tune, ``rlfj validate --schema-only`` and ``rlfj --help``, each in a fresh process as a user
starts it (the console script, default outputs unless said otherwise).

Every figure is printed with its target (issue 29); nothing here asserts on time.

- ``run_overhead_ratio``: the demo's ``rlfj run`` wall time (process start to exit) over its
  loop's wall time (summary.json ``timing.wall_time_s``), as a user runs it again: served by
  the background server the first run started (``rlfj.tools.server``).
  ``run_overhead_ratio_cold``: the same in its own process (``RLFJ_SERVER=0``, a machine's
  first command); ``run_overhead_ratio_first``: the run that starts the server.
- ``peak_rss_mb_demo``: the largest resident set of that command's processes in its own
  process (``/usr/bin/time``'s maximum resident set size: the larger of the run's process and
  its writer's).
- ``outputs_mb_demo``: the size of the run's folder (run.mcap, run.rrd, report, summary.json).
- ``suite_efficiency``: ``rlfj suite scenarios/ --jobs 2``: the cases' loop times summed, over
  (the suite's wall time x 2): the share of the two cores spent simulating.
- ``tune_s_6dof``: ``rlfj init`` (tune on, its defaults) on the UR5 of example-robot-data.
- ``validate_schema_only_s``, ``help_s``: medians of 5 runs, each in its own process
  (``RLFJ_SERVER=0``: what a pre-commit hook pays on a machine where no server runs);
  ``validate_schema_only_s_served``: the same validate served by the server of the demo's runs
  (what it pays after an ``rlfj run`` in the last 15 minutes).
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import PLANAR, ROOT, SCENARIOS, record

TARGETS = {  # figure: (target, aim, "<=" or ">=")
    "run_overhead_ratio": (2.5, 1.5, "<="),
    "peak_rss_mb_demo": (300.0, 200.0, "<="),
    "outputs_mb_demo": (15.0, 5.0, "<="),
    "suite_efficiency": (0.5, 0.75, ">="),
    "tune_s_6dof": (30.0, 10.0, "<="),
    "validate_schema_only_s": (0.3, 0.15, "<="),
    "help_s": (0.2, 0.1, "<="),
    "mujoco_peer_ratio_planar": (None, None, ">="),
}


def target_text(key: str, value: float | None) -> str:
    """' [target <= 2.5, aim 1.5: met]' for a figure with a target."""
    target, aim, op = TARGETS.get(key, (None, None, ""))
    if target is None or value is None:
        return ""
    met = value <= target if op == "<=" else value >= target
    return f" [target {op} {target:g}, aim {aim:g}: {'met' if met else 'NOT met'}]"


def rlfj_command() -> list[str]:
    """The console script beside this interpreter (as a user runs it), else ``-m rlfj.cli``."""
    script = Path(sys.executable).with_name("rlfj")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "rlfj.cli"]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def timed(
    args: list[str], cwd: Path | None = None, env: dict[str, str] | None = None
) -> tuple[float, float | None]:
    """(wall seconds, peak RSS MB or None) of a command, under /usr/bin/time when it exists."""
    gnu_time = Path("/usr/bin/time").is_file()
    with tempfile.NamedTemporaryFile(mode="r", suffix=".time") as tf:
        prefix = ["/usr/bin/time", "-o", tf.name, "-f", "%M"] if gnu_time else []
        t0 = time.perf_counter()
        res = subprocess.run(
            prefix + args, capture_output=True, text=True, cwd=cwd or ROOT, env=env or _env()
        )
        wall = time.perf_counter() - t0
        rss = None
        if gnu_time:
            try:
                rss = int(Path(tf.name).read_text().split()[-1]) / 1024
            except (ValueError, IndexError):
                rss = None
    if res.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(args)} failed ({res.returncode}):\n{res.stderr}")
    return wall, rss


def folder_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 1e6


def _demo_once(out: Path, env: dict[str, str] | None = None) -> tuple[float, float, float | None]:
    """(wall, loop, peak RSS MB) of one ``rlfj run`` of the demo into ``out``."""
    wall, peak = timed([*rlfj_command(), "run", str(PLANAR), "--out", str(out)], env=env)
    loop = json.loads((out / "summary.json").read_text())["timing"]["wall_time_s"]
    return wall, loop, peak


def demo_run(repeats: int = 3) -> dict[str, float]:
    """The demo's ``rlfj run`` with default outputs, as a user runs it again and again: the
    first run starts rlfj's background server (its own, in a folder of its own), the next
    ``repeats`` are served (median of their ratios). The same command in its own process
    (``RLFJ_SERVER=0``: what a machine's first command costs) gives the cold ratio, the peak
    RSS (/usr/bin/time sees the whole run's processes only then; a served run's are the
    server's children) and the outputs."""
    with tempfile.TemporaryDirectory(prefix="rlfj-bench-") as tmp:
        root = Path(tmp)
        own = {**_env(), "RLFJ_SERVER": "0"}
        _demo_once(root / "warm", own)  # the kernels' cache into the page cache
        cold_wall, cold_loop, rss = _demo_once(root / "cold", own)
        mb = folder_mb(root / "cold")
        env = {**_env(), "RLFJ_SERVER": "1", "RLFJ_SERVER_DIR": str(root / "server")}
        first_wall, first_loop, _ = _demo_once(root / "first", env)  # starts the server
        timed([*rlfj_command(), "server", "start"], env=env)  # returns once it serves
        ratios, walls, loops = [], [], []
        for i in range(repeats):
            wall, loop, _ = _demo_once(root / f"served{i}", env)
            ratios.append(wall / loop)
            walls.append(wall)
            loops.append(loop)
        validate_served = small_command(VALIDATE, env=env)
        timed([*rlfj_command(), "server", "stop"], env=env)
    return {
        "ratio": statistics.median(ratios),
        "wall": statistics.median(walls),
        "loop": statistics.median(loops),
        "cold_ratio": cold_wall / cold_loop,
        "cold_wall": cold_wall,
        "cold_loop": cold_loop,
        "first_ratio": first_wall / first_loop,
        "first_wall": first_wall,
        "rss": rss if rss is not None else float("nan"),
        "mb": mb,
        "validate_served": validate_served,
    }


def suite_efficiency() -> tuple[float, float, float, int]:
    """(efficiency, sum of loop times, suite wall, cases) of ``rlfj suite scenarios/ --jobs 2``."""
    with tempfile.TemporaryDirectory(prefix="rlfj-bench-") as tmp:
        out = Path(tmp) / "suite"
        wall, _ = timed(
            [*rlfj_command(), "suite", str(SCENARIOS), "--jobs", "2", "--out", str(out)]
        )
        loops = [
            json.loads(p.read_text())["timing"]["wall_time_s"] for p in out.rglob("summary.json")
        ]
    total = float(sum(loops))
    return total / (wall * 2), total, wall, len(loops)


def ur5() -> tuple[Path, Path]:
    """The UR5 of example-robot-data (a 6-joint corpus arm) and the package folder."""
    share = Path(
        importlib.metadata.distribution("example-robot-data").locate_file(
            "cmeel.prefix/share/example-robot-data"
        )
    )
    return share / "robots/ur_description/urdf/ur5_robot.urdf", share


def tune_6dof() -> float:
    urdf, share = ur5()
    with tempfile.TemporaryDirectory(prefix="rlfj-bench-") as tmp:
        wall, _ = timed(
            [
                *rlfj_command(),
                "init",
                str(urdf),
                "--package",
                f"example-robot-data={share}",
                "--out",
                str(Path(tmp) / "ur5_start.yaml"),
            ],
            cwd=Path(tmp),
        )
    return wall


def small_command(args: list[str], repeats: int = 5, env: dict[str, str] | None = None) -> float:
    """The median wall time of a command; in its own process unless ``env`` says otherwise."""
    env = env or {**_env(), "RLFJ_SERVER": "0"}
    timed([*rlfj_command(), *args], env=env)  # the files in the page cache
    return statistics.median(timed([*rlfj_command(), *args], env=env)[0] for _ in range(repeats))


VALIDATE = ["validate", "--schema-only", str(PLANAR)]


def main(figures: dict) -> None:
    def put(key: str, value: float | None, text: str) -> None:
        record(figures, key, value, text + target_text(key, value))

    put("help_s", small_command(["--help"]), "rlfj --help, wall s (median of 5)")
    put(
        "validate_schema_only_s",
        small_command(VALIDATE),
        "rlfj validate --schema-only planar2_circle.yaml in its own process (RLFJ_SERVER=0: no "
        "server running), wall s (median of 5)",
    )
    demo = demo_run()
    put(
        "run_overhead_ratio",
        demo["ratio"],
        f"rlfj run planar2_circle.yaml (default outputs, served) {demo['wall']:.2f} s / its "
        f"loop {demo['loop']:.2f} s (median of 3 ratios)",
    )
    put(
        "run_overhead_ratio_cold",
        demo["cold_ratio"],
        f"the same with RLFJ_SERVER=0 (in its own process): {demo['cold_wall']:.2f} s / "
        f"{demo['cold_loop']:.2f} s",
    )
    put(
        "run_overhead_ratio_first",
        demo["first_ratio"],
        f"the run that starts the server: {demo['first_wall']:.2f} s whole",
    )
    put(
        "peak_rss_mb_demo",
        demo["rss"],
        "the run in its own process: its largest process, MB (/usr/bin/time)",
    )
    put("outputs_mb_demo", demo["mb"], "that run's folder, MB (run.mcap, run.rrd, report)")
    put(
        "validate_schema_only_s_served",
        demo["validate_served"],
        "the same validate served by the background server a run started, wall s (median of 5)",
    )
    eff, loops, wall, n = suite_efficiency()
    put(
        "suite_efficiency",
        eff,
        f"rlfj suite scenarios/ --jobs 2: {n} cases' loops {loops:.1f} s / (suite {wall:.1f} s "
        "x 2 cores)",
    )
    put("tune_s_6dof", tune_6dof(), "rlfj init (tune on) of example-robot-data's UR5, wall s")


if __name__ == "__main__":
    main({})
