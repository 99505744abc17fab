"""Long runs keep a bounded record in memory; the results and the log are the same."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from rlfj.errors import RlfjError
from rlfj.outputs.io import read_run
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
    data["outputs"] = {"mcap": {"rate_hz": None}}  # every control sample in run.mcap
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


def _planar(*sets: str):
    return run_scenario(
        SCENARIOS / "planar2_circle.yaml",
        write_outputs=False,
        overrides=["simulation.duration=0.5", *sets],
    )


def test_a_record_matrix_is_reused_only_once_nothing_references_it():
    """The next run of the same record shape takes the matrix of a run whose result is gone
    (rlfj.loop.record's pool), never one a result or a signal's view still holds: that view keeps
    its values."""

    def address(*sets: str) -> int:
        return _planar(*sets).recorder.matrix.ctypes.data

    first = address()
    assert address("controller.gains.k1=0.2") == first  # (the first result is gone)
    held = _planar()
    e = held.signal("e")
    e_before = e.copy()
    del held  # (its view e still holds the matrix)
    other = _planar("controller.gains.k1=0.2")
    assert other.recorder.matrix.ctypes.data != e.base.ctypes.data
    np.testing.assert_array_equal(e, e_before)
    assert not np.array_equal(other.signal("e"), e_before)  # (another run: other values)


def test_a_faulted_run_is_freed_when_its_result_is_dropped():
    """With the garbage collector off: a run with measurement faults leaves nothing that holds
    its record once its result is gone (the faults once held the run in a reference cycle,
    whose 60 MB record only a collection freed), so the next run takes its matrix."""
    import gc
    import weakref

    sets = [
        "faults=[{type: quantization, signal: theta, resolution: 1.0e-4},"
        " {type: sensor_noise, signal: phi, std: 1.0e-5}]"
    ]
    gc.collect()
    gc.disable()
    try:
        res = _planar(*sets)
        assert [e.kind for e in res.loop.events] == ["fault_start", "fault_start"]
        rec = weakref.ref(res.recorder)
        address = res.recorder.matrix.ctypes.data
        del res
        assert rec() is None
        assert _planar(*sets).recorder.matrix.ctypes.data == address
    finally:
        gc.enable()


def test_a_run_on_a_reused_matrix_records_what_a_run_on_a_new_one_does():
    """A run that diverges after 69 samples, on the matrix of a full run (whose rows past 69
    it does not write) and on a new matrix: the same record, verdict and metrics."""
    bad = "controller.gains.beta=1.0e8"

    def on_reused():
        full = _planar()
        address = full.recorder.matrix.ctypes.data
        del full
        run = _planar(bad)
        assert run.recorder.matrix.ctypes.data == address
        return run

    reused = on_reused()
    fresh = _planar(bad)  # (the reused run's result holds its matrix: this one gets a new one)
    assert fresh.recorder.matrix.ctypes.data != reused.recorder.matrix.ctypes.data
    assert reused.status == fresh.status == "diverged"
    assert reused.loop.samples == fresh.loop.samples
    for g in fresh.layout.groups:
        np.testing.assert_array_equal(reused.signal(g.name), fresh.signal(g.name), err_msg=g.name)
    assert reused.summary["metrics"] == fresh.summary["metrics"]
    assert reused.summary["criteria"] == fresh.summary["criteria"]
