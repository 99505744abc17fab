"""numba's cache of rlfj's kernels: a warm-up leaves nothing to compile, and a read-only
install still caches (rlfj._accel.jit, rlfj.tools.warmup)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: the start of a script that lists in ``compiled`` each function numba compiles (cache loads
#: do not count)
COMPILE_LISTENER = """
import json, sys
from numba.core import event
compiled = []
class Listener(event.Listener):
    def on_start(self, ev):
        compiled.append(ev.data["dispatcher"].py_func.__qualname__)
    def on_end(self, ev):
        pass
event.register("numba:compile", Listener())
"""

#: a full run of a scenario (shortened; more overrides after the output folder) in a fresh
#: process; prints how many functions numba compiled and the run's status
_COUNT_COMPILES = (
    COMPILE_LISTENER
    + """
import os
from rlfj._accel.jit import cache_is_cold
from rlfj.model.kinematics_kernels import task_eval
from rlfj.runner import run_scenario
from rlfj.scenario.load import load_scenario
cold = cache_is_cold(task_eval)
scn = load_scenario(sys.argv[1], ["simulation.duration=0.3", *sys.argv[3:]])  # several batches
res = run_scenario(scn, sys.argv[2], report=False)
bare = run_scenario(scn, write_outputs=False)  # and without outputs
print(json.dumps({"compiled": compiled, "body": res.timing["loop_body"], "cold": cold,
                  "bare_body": bare.timing["loop_body"]}))
"""
)


def _env(cache: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT), **extra)
    return env


@pytest.mark.slow
def test_warmup_leaves_nothing_to_compile(tmp_path: Path) -> None:
    """After `rlfj warmup` (the built-in arms) into an empty cache, runs of the shipped planar
    and 7-DOF scenarios (and the planar arm on a figure eight) in new processes, with their
    outputs and then without them, compile no function: every
    kernel comes from the cache. Without the warm-up the same run compiles the
    loop body (the control)."""
    cache = tmp_path / "cache"
    env = _env(cache)
    probe = [sys.executable, "-c", _COUNT_COMPILES]
    planar = ROOT / "scenarios" / "planar2_circle.yaml"
    # the control (no warm-up, another empty cache) and the warm-up run side by side
    cold = subprocess.Popen(
        [*probe, str(planar), str(tmp_path / "cold")], env=_env(tmp_path / "other"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    warm = subprocess.run(
        [sys.executable, "-m", "rlfj.cli", "warmup"], env=env, capture_output=True, text=True
    )
    cold_stdout, cold_stderr = cold.communicate()
    assert cold.returncode == 0, cold_stderr
    cold_out = json.loads(cold_stdout.strip().splitlines()[-1])
    assert cold_out["body"] == "compiled"
    assert cold_out["compiled"], cold_out  # the loop body and its kernels
    assert cold_out["cold"]  # `rlfj run` says it will compile
    assert warm.returncode == 0, warm.stderr
    assert "warmup_planar2" in warm.stdout and "warmup_arm7" in warm.stdout
    assert str(cache) in warm.stdout  # it says where the cache is
    # the planar arm on a figure eight too: a trajectory type no warm-up scenario has
    eight = (
        "trajectory={type: figure_eight, center: [1.2, 0.6], width: 0.4, height: 0.3,"
        " axes: [x, y], angular_velocity: 1.0, ramp: 2.0}"
    )
    for k, (scenario, sets) in enumerate(
        (
            ("planar2_circle.yaml", []),
            ("iiwa14_waypoints_arm_angle.yaml", []),
            ("planar2_circle.yaml", [eight]),
        )
    ):
        out = subprocess.run(
            [*probe, str(ROOT / "scenarios" / scenario), str(tmp_path / f"run{k}"), *sets],
            env=env, capture_output=True, text=True, check=True,
        )  # fmt: skip
        res = json.loads(out.stdout.strip().splitlines()[-1])
        assert res["compiled"] == [], (scenario, res)
        assert not res["cold"]
        assert res["body"] == "compiled"
        assert res["bare_body"] == "compiled"


_WHERE = """
import sys
from rlfj._accel.jit import cache_location, FALLBACK_CACHE_DIR
# every module with kernels
import rlfj.runner, rlfj.loop.compiled, rlfj.outputs.sinks.protobuf_schema
import mod
print(cache_location(mod.twice))
print(FALLBACK_CACHE_DIR)
print(mod.twice(21.0))
"""


def test_read_only_install_falls_back_to_a_writable_cache(tmp_path: Path) -> None:
    """An rlfj whose folders have no writable __pycache__, with no NUMBA_CACHE_DIR and no
    writable user cache folder, imports (numba alone would refuse to define a cached kernel)
    and caches its kernels in rlfj's fallback folder."""
    pkg = tmp_path / "pkg"
    shutil.copytree(ROOT / "rlfj", pkg / "rlfj", ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "mod.py").write_text(
        "from rlfj._accel.jit import kernel\n\n@kernel\ndef twice(x):\n    return 2.0 * x\n"
    )
    home = tmp_path / "home"
    home.mkdir()
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    # no folder of numba's can be made (a file where each would be: this holds for root too,
    # whom permissions do not stop)
    for d in [pkg, *(p for p in pkg.rglob("*") if p.is_dir())]:
        (d / "__pycache__").write_text("")
    (home / ".cache").write_text("")
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(
        HOME=str(home), XDG_CACHE_HOME=str(home / ".cache"), TMPDIR=str(tmpdir),
        PYTHONPATH=str(pkg), PYTHONDONTWRITEBYTECODE="1",
    )  # fmt: skip
    out = subprocess.run(
        [sys.executable, "-c", _WHERE], env=env, capture_output=True, text=True, cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr
    where, fallback, value = out.stdout.split()
    assert float(value) == 42.0
    assert fallback.startswith(str(tmpdir))
    assert where.startswith(fallback), (where, fallback)
    assert any(Path(where).glob("mod.twice-*.nbi"))  # the index was written there


def test_a_kernels_cache_is_stale_once_any_kernel_source_changes(tmp_path):
    """numba compiles a kernel's callees into it, so its cache entry is keyed by every kernel
    module's (path, mtime, size), not only its own file's."""
    from rlfj._accel import jit
    from rlfj.loop.compiled import fused_step
    from rlfj.model.kinematics_kernels import task_eval

    for d in (task_eval, fused_step):
        own, everything = d._cache._cache_file._source_stamp
        assert everything == jit.kernel_sources_stamp()
    names = [p for p, _, _ in jit.kernel_sources_stamp()]
    assert "controllers/linalg.py" in names and "model/native.py" in names
    assert "cli.py" not in names  # no kernels there
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.py").write_text("@kernel\ndef f(x):\n    return x\n")
    (tmp_path / "sub" / "b.py").write_text("@intrinsic\ndef g(ctx, x):\n    pass\n")
    (tmp_path / "c.py").write_text("def h():\n    return 1  # @kernel in a comment only\n")
    first = jit.sources_stamp(str(tmp_path))
    assert [p for p, _, _ in first] == ["a.py", os.path.join("sub", "b.py")]
    os.utime(tmp_path / "sub" / "b.py", (1.0, 1.0))
    assert jit.sources_stamp(str(tmp_path)) != first
