"""Long runs keep a bounded record in memory; the results and the log are the same."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from rlfj.errors import RlfjError
from rlfj.io import read_run
from rlfj.runner import run_scenario
from rlfj.scenario.load import load_scenario_text

from .conftest import SCENARIOS


def test_bounded_record_gives_the_same_verdict_metrics_and_log(tmp_path):
    data = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
    data["simulation"]["duration"] = 0.35
    data["criteria"] = [
        {"name": "tracking", "type": "error_ball", "radius": 0.05, "after": 0.1},
        {"name": "tau", "type": "signal_bound", "signal": "tau_J", "max_abs": 100.0},
    ]
    scn = load_scenario_text(yaml.safe_dump(data), SCENARIOS / "m.yaml")
    full = run_scenario(scn, tmp_path / "full", report=False)
    small = run_scenario(
        scn, tmp_path / "small", report=False, memory_limit_mb=1e-3, batch_size=200
    )
    assert full.recorder.keeps_everything and not small.recorder.keeps_everything
    assert small.recorder.matrix.shape[0] == 201  # the live block, not the 3500 samples
    assert small.summary["criteria"] == full.summary["criteria"]
    assert small.summary["metrics"] == full.summary["metrics"]
    for g in ("e_norm", "u", "sigma_min", "tau_J"):
        np.testing.assert_array_equal(small.signal(g), full.signal(g))
    with pytest.raises(RlfjError, match="not kept in memory"):
        small.signal("theta")
    a = read_run(tmp_path / "full" / "run.mcap")
    b = read_run(tmp_path / "small" / "run.mcap")
    assert len(a) == 3500
    np.testing.assert_array_equal(a.to_numpy(), b.to_numpy())
    np.testing.assert_array_equal(a.index.to_numpy(), b.index.to_numpy())
