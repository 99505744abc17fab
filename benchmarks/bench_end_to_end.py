"""End to end: realtime factors, logging overhead, peak RSS of a long 7-DOF run."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from benchmarks.common import PLANAR, ROOT, SEVEN_DOF, interleaved_ratio, record
from rlfj.runner import run_scenario
from rlfj.scenario.load import Scenario, load_scenario, load_scenario_text


def scenario_with(path: Path, **overrides) -> object:
    """The scenario at ``path`` with dotted-key overrides (e.g. simulation.duration=2.0)."""
    data = yaml.safe_load(path.read_text())
    for key, value in overrides.items():
        node = data
        parts = key.split(".")
        for p in parts[:-1]:
            node = node[p]
        node[parts[-1]] = value
    return load_scenario_text(yaml.safe_dump(data, sort_keys=False), path)


def logging_overhead() -> tuple[float, float, float]:
    """The demo as shipped (10 kHz control, ~60 signals) with its default MCAP and rerun
    outputs (500 Hz and 100 Hz streams, docs/guide/outputs-config.md) / without outputs; the
    report is not rendered in either."""
    scn = load_scenario(PLANAR)
    with tempfile.TemporaryDirectory(prefix="rlfj-bench-") as tmp:
        return _logging_overhead(scn, Path(tmp))


def _logging_overhead(scn: Scenario, tmp: Path) -> tuple[float, float, float]:
    def with_logs() -> float:
        t0 = time.perf_counter()
        run_scenario(scn, tmp / "logged", report=False)
        return time.perf_counter() - t0

    def without() -> float:
        t0 = time.perf_counter()
        run_scenario(scn, write_outputs=False)
        return time.perf_counter() - t0

    # as in a suite's worker: the compiled kernels loaded once, and the writer's imports (the
    # first writer imports them itself, the second has this process import them for the rest)
    without()
    with_logs()
    with_logs()
    return interleaved_ratio(with_logs, without, repeats=15)


def realtime_factor(path: Path) -> tuple[float, float]:
    with tempfile.TemporaryDirectory(prefix="rlfj-bench-") as tmp:
        t0 = time.perf_counter()
        res = run_scenario(path, Path(tmp) / "run")
        wall = time.perf_counter() - t0
    return res.timing["sim_time_s"] / wall, res.timing["realtime_factor"]


# The child's own peak: VmHWM of /proc/self/status. (getrusage's ru_maxrss would do elsewhere,
# but on Linux it keeps the parent's RSS at the fork that started the child, so it would report
# the benchmark process's size, not the run's.)
RSS_SCRIPT = """
import json, resource, sys, tempfile
from pathlib import Path
sys.path.insert(0, {root!r})
from benchmarks.bench_end_to_end import holding_scenario
from rlfj.runner import run_scenario
scn = holding_scenario(Path({path!r}), {duration!r})
with tempfile.TemporaryDirectory() as tmp:
    res = run_scenario(scn, Path(tmp) / "run", report=False)
try:
    hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM:")][0]
    peak_mb = int(hwm.split()[1]) / 1024
except (OSError, IndexError):
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({{"rss_mb": peak_mb,
                  "status": res.status, "sim_time_s": res.timing["sim_time_s"],
                  "wall_time_s": res.timing["wall_time_s"]}}))
"""


def holding_scenario(path: Path, duration: float) -> object:
    """The 7-DOF scenario for ``duration`` s with a 1 kHz open-loop controller that holds the
    arm against gravity (u = g(theta_0)): the memory figure needs a run that lasts, and the
    paper's controller is unstable at 1 kHz on this arm (see the theory check)."""
    from rlfj.runner import build

    b = build(scenario_with(path))
    g = b.plant.gravity_torques()
    signals = [
        {"joint": j, "shape": "constant", "offset": float(v)}
        for j, v in zip(b.model.joint_names, g, strict=True)
    ]
    return scenario_with(
        path,
        **{
            "simulation.duration": duration,
            "simulation.dt": 2.0e-4,
            "controller": {"type": "open_loop", "rate": 1000.0, "signals": signals},
            "criteria": [],
        },
    )


def peak_rss(duration: float) -> dict:
    code = RSS_SCRIPT.format(root=str(ROOT), path=str(SEVEN_DOF), duration=duration)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(figures: dict) -> None:
    ratio, a, b = logging_overhead()
    record(
        figures,
        "logging_overhead",
        ratio - 1.0,
        f"extra wall time with the default MCAP + rerun outputs ({a:.2f} s vs {b:.2f} s, "
        "planar2_circle as shipped, median of 15 interleaved) [target <= 0.25, aim 0.1]",
    )
    for key, path in (("planar", PLANAR), ("7dof", SEVEN_DOF)):
        rtf, loop_rtf = realtime_factor(path)
        record(
            figures,
            f"realtime_factor_{key}",
            rtf,
            f"{path.name}: simulated / wall time incl. build, outputs and report "
            f"(loop alone {loop_rtf:.3g})",
        )
    short = peak_rss(75.0)
    full = peak_rss(300.0)
    record(
        figures,
        "peak_rss_mb_300s",
        full["rss_mb"],
        f"7-DOF held open-loop, 300 s at 1 kHz control: status {full['status']}, "
        f"simulated {full['sim_time_s']:.0f} s in {full['wall_time_s']:.0f} s; "
        f"75 s run: {short['rss_mb']:.0f} MB",
    )
    figures["peak_rss_mb_75s"] = short["rss_mb"]


if __name__ == "__main__":
    main({})
