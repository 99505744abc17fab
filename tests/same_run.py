"""Two runs of one scenario, compiled loop body and Python loop, compared bit for bit."""

from __future__ import annotations

import numpy as np

from rlfj._accel.forked import computed_here
from rlfj.runner import RunResult, run_scenario
from rlfj.scenario.load import Scenario


def both_bodies(scn: Scenario, **kwargs) -> tuple[RunResult, RunResult]:
    """The compiled body's run (DART's link steps on their own thread: it records what the
    compiled body records without it, checked here) and the Python loop's."""
    with computed_here():  # (the link thread from the loop's start, not once a child ends)
        fast = run_scenario(scn, write_outputs=False, link_thread=True, **kwargs)
    plain = run_scenario(scn, write_outputs=False, link_thread=False, **kwargs)
    assert plain.timing["link_thread_steps"] == 0
    assert_same_record(fast, plain)
    ref = run_scenario(scn, write_outputs=False, compiled_body=False, **kwargs)
    return fast, ref


def assert_same_record(a: RunResult, b: RunResult) -> None:
    """Two runs of one loop body: the same status, steps, events and record, bit for bit."""
    assert (a.status, a.loop.message) == (b.status, b.loop.message)
    assert (a.loop.samples, a.loop.physics_steps) == (b.loop.samples, b.loop.physics_steps)
    assert [(e.t, e.kind, e.name) for e in a.loop.events] == [
        (e.t, e.kind, e.name) for e in b.loop.events
    ]
    for g in b.layout.groups:
        np.testing.assert_array_equal(a.signal(g.name), b.signal(g.name), err_msg=g.name)
    n = a.recorder.n_pose
    assert n == b.recorder.n_pose
    np.testing.assert_array_equal(a.recorder.poses[:n], b.recorder.poses[:n])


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
