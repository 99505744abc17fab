"""The first run after a bare `pip install` says on stderr that it compiles, with a progress
line and how long it took (rlfj._accel.jit.compile_notice); a run whose kernels load from the
cache says nothing. Checked on a small kernel set (the criteria's) in a fresh NUMBA_CACHE_DIR."""

from __future__ import annotations

import os
import subprocess
import sys

CODE = """
import numpy as np
from rlfj._accel.jit import compile_notice
from rlfj.verdicts.criteria import evaluate_criteria
spec = [{"name": "b", "type": "signal_bound", "signal": "u", "max_abs": 1.0}]
with compile_notice():
    (r,) = evaluate_criteria(spec, np.arange(4.0), {"u": np.full((4, 2), 0.5)})
assert r.passed and r.value == 0.5
"""


def _stderr(cache_dir: str) -> str:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
    res = subprocess.run(
        [sys.executable, "-c", CODE], capture_output=True, text=True, timeout=600, env=env
    )
    assert res.returncode == 0, res.stderr
    return res.stderr


def test_a_cold_cache_is_announced_and_a_warm_one_is_not(tmp_path):
    cold = _stderr(str(tmp_path))
    lines = cold.strip().splitlines()
    assert lines[0].startswith("rlfj: compiling numba kernels into the cache"), cold
    assert "rlfj warmup" in lines[0]
    assert lines[1].startswith("rlfj: compiling kernel 1 (") and lines[1].endswith(" s")
    assert lines[-1].startswith("rlfj: compiled ") and " kernel" in lines[-1], cold
    took = float(lines[-1].split(" in ")[1].split(" s ")[0])
    assert took > 0
    assert any(os.scandir(tmp_path))  # the kernels went to the cache it names
    assert _stderr(str(tmp_path)) == ""  # loaded from the cache: nothing to say
