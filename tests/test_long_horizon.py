"""The shipped long run (scenarios/planar2_long_horizon.yaml: the demo for ten laps, 64 s) run
in full: the adaptive terms f, A, B stay bounded, their course repeats lap after lap (they
settle), and the error ball of the first laps holds in the last ones. The run keeps only what
its criteria read (it is past the memory limit), so the checks read those signals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlfj.runner import run_scenario

from .conftest import SCENARIOS

# every test here reads the one 64 s run of the module's fixture
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def long_run():
    return run_scenario(SCENARIOS / "planar2_long_horizon.yaml", write_outputs=False)


def _per_lap_max(result, name):
    t, x = result.t, result.signal(name)[:, 0]
    lap = 2.0 * math.pi  # omega = 1 rad/s after the 2 s ramp
    edges = 2.0 + lap * np.arange(11)
    return np.array(
        [x[(t >= a) & (t < b)].max() for a, b in zip(edges[:-1], edges[1:], strict=False)]
    )


def test_the_long_run_passes_for_64_s(long_run):
    r = long_run
    assert r.status == "passed", [c.to_dict() for c in r.criteria]
    assert r.t[-1] == pytest.approx(64.0, abs=1e-3)
    assert r.scenario.spec.simulation.duration >= 60.0
    assert not r.recorder.keeps_everything  # the long-run memory path


@pytest.mark.parametrize("name", ["f_norm", "A_norm", "B_norm", "e_norm"])
def test_the_adaptive_terms_and_the_error_settle_into_the_same_lap(long_run, name):
    peaks = _per_lap_max(long_run, name)
    assert np.all(np.isfinite(peaks))
    # measured: ||A|| and ||B|| peak 1.8 in lap 1, 2.75 in lap 5, then creep down to 2.73
    # (the leakage sigma = 0.1 acts over 1/sigma = 10 s); the last four laps (t > 39.7 s) repeat
    # each other's peak within 1 % and the last two within 0.2 %: nothing drifts
    late = peaks[6:]
    assert late.max() <= 1.01 * late.min(), peaks
    assert abs(peaks[-1] - peaks[-2]) <= 2e-3 * peaks[-1], peaks
