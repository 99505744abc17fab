"""The fast path's figures: the first run, the whole loop per step, every shipped scenario's
real-time factor, and what faults cost.

- ``cold_start_ratio``: from a fresh clone's state (a copy of the package without bytecode
  or numba cache), imported from there, after ``rlfj warmup`` (what ``make`` runs after
  installing; its time is ``warmup_s``), the first ``rlfj run`` of the demo / the second,
  whole commands, each in a new process. ``cold_start_ratio_no_warmup`` is the same without
  the warm-up (the first run compiles the kernels itself), ``warm_run_s`` the second run's
  time; the ``_cpu`` ratios are the same with the processes' CPU time (user + system), which
  a busy host disturbs less.
- ``cold_start_ratio_pip``: the same ratio after a bare ``pip install -e .`` (a plain setuptools
  build: no warm-up) of a clean copy of the working tree (its tracked and untracked, not
  ignored, files) into a fresh venv, with the venv's own pip and the dependencies from pip's
  cache or the registry: the first run compiles the kernels it uses (and says so on stderr),
  the second loads them. ``pip_install_s`` is that install's time, ``pip_first_run_s`` and
  ``pip_warm_run_s`` the two runs' times.
- ``loop_step_ratio_7dof``: the 7-DOF scenario's whole loop (controller, outputs aside:
  ``write_outputs=False``) per physics step / a bare ``world.step()`` of the same skeleton.
- ``slowest_shipped_rtf``: the smallest real-time factor (the loop's, as ``rlfj run`` prints
  it, with all outputs) over every shipped scenario (every file under ``scenarios/``, a sweep
  by its first case), each scenario's the median of 3 runs (the smallest of 34 single runs
  picked the host's worst moment, not the slowest scenario); each one's is in ``shipped_rtf``.
- ``fault_overhead``: faults/noisy_encoders / the same scenario without its faults
  (``run_scenario(write_outputs=False)``, whole calls in one process after one call of each,
  median of 9 interleaved). Beside it ``fault_overhead_outputs``: the same with the default
  outputs (run.mcap, run.rrd; no report), as ``rlfj run`` writes them.
"""

from __future__ import annotations

import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import PLANAR, ROOT, SCENARIOS, SEVEN_DOF, interleaved_ratio, record
from rlfj.runner import build, run_scenario
from rlfj.scenario.load import load_scenario

NOISY = SCENARIOS / "faults" / "noisy_encoders.yaml"


def _fresh_env(tmp: Path) -> dict[str, str]:
    """A fresh clone's state: a copy of the package without its __pycache__ folders (no
    bytecode, no numba cache; numba caches into the copy's, as into a clone's), imported
    from there; the installed dependencies keep their bytecode, as after an install."""
    shutil.copytree(
        ROOT / "rlfj", tmp / "src" / "rlfj", ignore=shutil.ignore_patterns("__pycache__")
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.pop("PYTHONPYCACHEPREFIX", None)
    env["PYTHONPATH"] = str(tmp / "src")
    env["RLFJ_SERVER"] = "0"  # every run in its own process: what is compiled, and when
    return env


def _imports_copy(env: dict[str, str]) -> None:
    out = subprocess.run(
        [sys.executable, "-c", "import rlfj; print(rlfj.__file__)"],
        env=env, cwd=env["PYTHONPATH"], check=True, capture_output=True, text=True,
    )  # fmt: skip
    assert out.stdout.strip().startswith(env["PYTHONPATH"]), out.stdout


#: CPU seconds (user + system) of the finished child processes, for the last _timed command
_cpu: list[float] = []


def _timed(cmd: list[str], env: dict[str, str], cwd: Path | None = None) -> float:
    """Wall seconds of a command in a new process (its CPU seconds into :data:`_cpu`)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # not from the checkout's folder: `python -m` would import the checkout's rlfj first
    where = env["PYTHONPATH"] if cwd is None else cwd
    subprocess.run(cmd, env=env, cwd=where, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    _cpu.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return wall


def cold_start(repeats: int = 2) -> dict[str, float]:
    """Per repeat, two fresh states: (a) warm-up, first run, second run; (b) first run, second
    run. Medians of the ratios."""
    rlfj = [sys.executable, "-m", "rlfj.cli"]
    ratios, ratios_nw, warmups, firsts, seconds, firsts_nw = [], [], [], [], [], []
    cpu_ratios, cpu_ratios_nw = [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="rlfj-bench-cold-") as t:
            tmp = Path(t)
            env = _fresh_env(tmp / "a")
            _imports_copy(env)
            run = [*rlfj, "run", str(PLANAR), "--out", str(tmp / "run")]
            warmups.append(_timed([*rlfj, "warmup"], env))
            firsts.append(_timed(run, env))
            seconds.append(_timed(run, env))
            ratios.append(firsts[-1] / seconds[-1])
            cpu_ratios.append(_cpu[-2] / _cpu[-1])
            env = _fresh_env(tmp / "b")
            firsts_nw.append(_timed(run, env))
            ratios_nw.append(firsts_nw[-1] / _timed(run, env))
            cpu_ratios_nw.append(_cpu[-2] / _cpu[-1])
    med = statistics.median
    return {
        "cold_start_ratio": med(ratios),
        "cold_start_ratio_no_warmup": med(ratios_nw),
        "cold_start_ratio_cpu": med(cpu_ratios),
        "cold_start_ratio_no_warmup_cpu": med(cpu_ratios_nw),
        "warmup_s": med(warmups),
        "first_run_s": med(firsts),
        "warm_run_s": med(seconds),
        "first_run_no_warmup_s": med(firsts_nw),
    }


def _clean_copy(dest: Path) -> None:
    """The working tree's files (tracked and untracked, not ignored: no venv, no bytecode, no
    numba cache) copied into ``dest``, as a clone of it would have them."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT, check=True, capture_output=True, text=True,
    ).stdout  # fmt: skip
    for rel in filter(None, listed.split("\0")):
        if (ROOT / rel).is_file():  # not a deleted one
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, dest / rel)


def _pip_install(tmp: Path) -> tuple[Path, dict[str, str], float, str]:
    """A fresh venv in ``tmp`` and a clean copy installed into it with ``pip install -e .``:
    (venv's bin, env, seconds, pip's version)."""
    src = tmp / "src"
    _clean_copy(src)
    subprocess.run([sys.executable, "-m", "venv", str(tmp / "venv")], check=True)
    bin_ = tmp / "venv" / "bin"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "RLFJ_"))}
    env["RLFJ_SERVER"] = "0"  # every run in its own process: what is compiled, and when
    for k in ("PYTHONPATH", "PYTHONPYCACHEPREFIX", "VIRTUAL_ENV"):
        env.pop(k, None)
    env["PATH"] = os.pathsep.join([str(bin_), env.get("PATH", "")])
    pip = subprocess.run(
        [str(bin_ / "python"), "-m", "pip", "--version"], check=True, capture_output=True,
        text=True, env=env,
    ).stdout.split()[1]  # fmt: skip
    seconds = _timed([str(bin_ / "python"), "-m", "pip", "install", "-e", "."], env, cwd=src)
    return bin_, env, seconds, pip


def cold_start_pip() -> dict[str, float | str]:
    """A bare ``pip install -e .`` into a fresh venv, then the first (compiling) and the second
    ``rlfj run`` of the demo."""
    with tempfile.TemporaryDirectory(prefix="rlfj-bench-pip-") as t:
        tmp = Path(t)
        bin_, env, install_s, pip = _pip_install(tmp / "bare")
        run = [str(bin_ / "rlfj"), "run", str(tmp / "bare" / "src" / PLANAR.relative_to(ROOT))]
        first = _timed([*run, "--out", str(tmp / "run1")], env, cwd=tmp)
        second = _timed([*run, "--out", str(tmp / "run2")], env, cwd=tmp)
    return {
        "cold_start_ratio_pip": first / second,
        "cold_start_ratio_pip_cpu": _cpu[-2] / _cpu[-1],
        "pip_install_s": install_s,
        "pip_first_run_s": first,
        "pip_warm_run_s": second,
        "pip_version": pip,
    }


def loop_step_ratio(path: Path, repeats: int = 5) -> tuple[float, float, float]:
    """(ratio, loop us per physics step, bare world.step us)."""
    import dartpy as dart

    b = build(load_scenario(path))
    world = dart.simulation.World()
    world.setGravity(b.plant.gravity)
    world.setTimeStep(b.plant.dt)
    skel = b.plant.skeleton.clone()
    world.addSkeleton(skel)
    calls = 20000

    def loop() -> float:
        res = run_scenario(path, write_outputs=False)
        return res.timing["wall_time_s"] / res.timing["physics_steps"] * 1e6

    def bare() -> float:
        skel.setPositions(b.theta0)
        skel.setVelocities(np.zeros(b.plant.n))
        t0 = time.perf_counter()
        for _ in range(calls):
            world.step()
        return (time.perf_counter() - t0) / calls * 1e6

    loop()  # the kernels loaded from numba's cache once
    return interleaved_ratio(loop, bare, repeats=repeats)


def shipped_scenarios() -> list[Path]:
    """Every scenario file under scenarios/ (a sweep stands for its first case)."""
    return sorted(SCENARIOS.rglob("*.yaml"))


def shipped_rtf(runs: int = 3) -> dict[str, float]:
    from rlfj.tools.suite.expansion import expand

    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="rlfj-bench-") as tmp:
        for k, path in enumerate(shipped_scenarios()):
            scn = load_scenario(path)
            if scn.spec.sweep is not None:
                scn = expand(scn)[0].scenario
            rtf = [
                run_scenario(scn, Path(tmp) / f"run{k}", report=False).timing["realtime_factor"]
                for _ in range(runs)
            ]
            out[str(path.relative_to(SCENARIOS))] = statistics.median(rtf)
    return out


def fault_overhead(repeats: int = 9, outputs: bool = False) -> tuple[float, float, float]:
    with_faults = load_scenario(NOISY)
    without = load_scenario(NOISY, ["faults=[]"])
    with tempfile.TemporaryDirectory(prefix="rlfj-bench-") as tmp:

        def timed(scn) -> float:
            t0 = time.perf_counter()
            if outputs:
                run_scenario(scn, Path(tmp) / "run", report=False)
            else:
                run_scenario(scn, write_outputs=False)
            return time.perf_counter() - t0

        timed(with_faults)  # both warm: each one's kernels loaded from numba's cache once
        timed(without)
        return interleaved_ratio(lambda: timed(with_faults), lambda: timed(without), repeats)


def main(figures: dict, only: str = "") -> None:
    """All figures; ``only`` = "cold": the first run alone (after a warm-up, without one and
    after ``pip install -e .``), "pip": after ``pip install -e .`` alone, "rest": all but the
    first run."""
    if only in ("", "cold"):
        _cold_start_figures(figures)
    if only in ("", "cold", "pip"):
        _pip_figures(figures)
    if only in ("", "rest"):
        _other_figures(figures)


def _cold_start_figures(figures: dict) -> None:
    cold = cold_start()
    record(
        figures,
        "cold_start_ratio",
        cold["cold_start_ratio"],
        f"first / second `rlfj run` of the demo after `rlfj warmup` from a fresh state "
        f"({cold['first_run_s']:.2f} s / {cold['warm_run_s']:.2f} s; the warm-up "
        f"{cold['warmup_s']:.1f} s; without it {cold['cold_start_ratio_no_warmup']:.2f}, "
        f"first run {cold['first_run_no_warmup_s']:.1f} s; in CPU time "
        f"{cold['cold_start_ratio_cpu']:.2f} and {cold['cold_start_ratio_no_warmup_cpu']:.2f})",
    )
    figures.update({k: v for k, v in cold.items() if k != "cold_start_ratio"})


def _pip_figures(figures: dict) -> None:
    pip = cold_start_pip()
    record(
        figures,
        "cold_start_ratio_pip",
        float(pip["cold_start_ratio_pip"]),
        f"the same after a bare `pip install -e .` into a fresh venv, no `rlfj warmup`: the "
        f"first run compiles (pip {pip['pip_version']}; {pip['pip_first_run_s']:.2f} s / "
        f"{pip['pip_warm_run_s']:.2f} s; in CPU time {pip['cold_start_ratio_pip_cpu']:.2f}; the "
        f"install {pip['pip_install_s']:.0f} s)",
    )
    figures.update({k: v for k, v in pip.items() if k != "cold_start_ratio_pip"})


def _other_figures(figures: dict) -> None:
    ratio, loop_us, bare_us = loop_step_ratio(SEVEN_DOF)
    record(
        figures,
        "loop_step_ratio_7dof",
        ratio,
        f"whole loop {loop_us:.2f} us per physics step / bare world.step {bare_us:.2f} us "
        f"({SEVEN_DOF.name}, write_outputs=False)",
    )
    rtf = shipped_rtf()
    slowest = min(rtf, key=lambda k: rtf[k])
    record(
        figures,
        "slowest_shipped_rtf",
        rtf[slowest],
        f"{slowest}, the slowest of {len(rtf)} shipped scenarios (the loop's real-time "
        "factor with all outputs, median of 3 runs each)",
    )
    for name, v in sorted(rtf.items(), key=lambda kv: kv[1]):
        print(f"    {name:45s} {v:7.3g}", flush=True)
    figures["shipped_rtf"] = rtf
    ratio, a, b = fault_overhead()
    record(
        figures,
        "fault_overhead",
        ratio,
        f"faults/noisy_encoders {a:.2f} s / without its faults {b:.2f} s "
        "(run_scenario(write_outputs=False), both warm, median of 9 interleaved)",
    )
    ratio, a, b = fault_overhead(outputs=True)
    record(
        figures,
        "fault_overhead_outputs",
        ratio,
        f"the same with the default outputs, as rlfj run writes them (no report): "
        f"{a:.2f} s / {b:.2f} s",
    )


if __name__ == "__main__":
    from benchmarks.common import write_json

    figs: dict = {}
    main(figs, *sys.argv[1:2])
    write_json(figs)
