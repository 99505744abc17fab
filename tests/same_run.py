"""Two runs of one scenario, compiled loop body and Python loop, compared bit for bit."""

from __future__ import annotations

import numpy as np

from rlfj.runner import RunResult, run_scenario
from rlfj.scenario.load import Scenario


def both_bodies(scn: Scenario, **kwargs) -> tuple[RunResult, RunResult]:
    """The compiled body's run and the Python loop's."""
    fast = run_scenario(scn, write_outputs=False, **kwargs)
    ref = run_scenario(scn, write_outputs=False, compiled_body=False, **kwargs)
    return fast, ref


def assert_same_run(fast: RunResult, ref: RunResult, body: str = "compiled") -> None:
    """The status, the message, the events, the sample times and every recorded signal agree
    bit for bit; the link poses (DART's in the Python loop, the compiled chain's in the
    compiled body) to rounding."""
    assert fast.loop.body == body
    assert ref.loop.body == "python"
    assert (fast.status, fast.loop.message) == (ref.status, ref.loop.message)
    assert fast.loop.samples == ref.loop.samples
    assert fast.loop.physics_steps == ref.loop.physics_steps
    assert [(e.t, e.kind, e.name) for e in fast.loop.events] == [
        (e.t, e.kind, e.name) for e in ref.loop.events
    ]
    n = ref.loop.samples
    np.testing.assert_array_equal(fast.recorder.t[:n], ref.recorder.t[:n])
    for g in ref.layout.groups:
        np.testing.assert_array_equal(fast.signal(g.name), ref.signal(g.name), err_msg=g.name)
    rf, rr = fast.recorder, ref.recorder
    assert rf.n_pose == rr.n_pose
    np.testing.assert_allclose(rf.poses[: rf.n_pose], rr.poses[: rr.n_pose], atol=1e-9)
