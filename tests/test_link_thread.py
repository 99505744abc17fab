"""DART's link step on a thread of its own (rlfj.model.link_thread): the same states and
record as the loop that makes every step itself, when the thread keeps up, when it never
takes a step (the loop takes them back, then stops posting), when a fault makes the step a
constrained one, and when a run stops with a step made ahead; and when a run may use it."""

from __future__ import annotations

import threading
from pathlib import Path

import numba
import numpy as np
import pytest

from rlfj.loop import compiled as loop_kernel
from rlfj.loop.compiled import LINK_RETRIES
from rlfj.loop.record import Recorder
from rlfj.loop.sim import simulate
from rlfj.model import link_thread
from rlfj.runner import build, link_thread_allowed, run_scenario
from rlfj.scenario.load import load_scenario

from .same_run import assert_same_record, assert_same_run

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


@pytest.fixture(autouse=True)
def _prediction_in_process(monkeypatch):
    """(The link thread from the loop's start: see rlfj._accel.forked.computed_here.)"""
    monkeypatch.setenv("RLFJ_FORK_ANALYSIS", "0")


def _pair(scn, **kwargs):
    on = run_scenario(scn, write_outputs=False, link_thread=True, **kwargs)
    off = run_scenario(scn, write_outputs=False, link_thread=False, **kwargs)
    return on, off


@pytest.mark.parametrize(
    ("name", "sets"),
    [
        ("iiwa14_waypoints_arm_angle.yaml", ["simulation.duration=0.4"]),  # sigma_min here
        ("planar2_circle.yaml", ["simulation.duration=0.6"]),
        ("planar2_circle.yaml", ["simulation.duration=0.3", "controller.rate=2500.0"]),
        ("faults/payload_pickup.yaml", ["simulation.duration=1.2"]),  # a payload's edges
        ("faults/impulse_disturbance.yaml", ["simulation.duration=0.5"]),  # the fault terms
        ("faults/noisy_encoders.yaml", ["simulation.duration=0.4"]),  # measurement faults
    ],
    ids=lambda v: v if isinstance(v, str) else v[-1],
)
def test_steps_posted_to_the_thread_give_the_same_run(name, sets, pipelined, monkeypatch):
    scn = load_scenario(SCENARIOS / name, sets)
    started = []
    init = link_thread.LinkPipeline.__init__

    def counted(self, *args, **kwargs):
        started.append(1)
        init(self, *args, **kwargs)

    monkeypatch.setattr(link_thread.LinkPipeline, "__init__", counted)
    on, off = _pair(scn)
    # the pipelined thread wherever the plant has no fault terms (a disturbance has them)
    assert bool(started) == (pipelined and "disturbance" not in name)
    assert on.loop.body == "compiled"
    assert on.loop.link_thread_starts >= 1 and off.loop.link_thread_starts == 0
    # a thread that passed its probe (it runs on a core of its own) makes steps; one that did
    # not was ended at once and the loop made them (refused: how the machine schedules it)
    assert on.loop.link_thread_refused or on.timing["link_thread_steps"] > 0
    assert on.loop.link_thread_posts <= on.loop.physics_steps
    assert on.timing["link_thread_steps"] <= on.loop.link_thread_posts
    assert off.timing["link_thread_steps"] == off.loop.link_thread_posts == 0
    assert_same_record(on, off)
    assert on.summary["criteria"] == off.summary["criteria"]


def test_a_run_with_the_thread_records_the_python_loops_run():
    scn = load_scenario(SCENARIOS / "planar3_circle_elbow.yaml", ["simulation.duration=0.3"])
    on = run_scenario(scn, write_outputs=False, link_thread=True)
    ref = run_scenario(scn, write_outputs=False, compiled_body=False)
    assert on.loop.link_thread_starts >= 1
    assert on.loop.link_thread_refused or on.timing["link_thread_steps"] > 0
    assert_same_run(on, ref)


def test_link_friction_switched_on_ends_the_thread_at_that_edge():
    """A Coulomb link friction makes DART's step a constrained World::step, which the thread
    does not make: the thread ends at the fault's start and the loop makes the rest."""
    scn = load_scenario(
        SCENARIOS / "planar2_circle.yaml",
        [
            "simulation.duration=0.4",
            "faults=[{type: friction, side: link, viscous: 0.2, coulomb: 0.5, at: 0.2}]",
        ],
    )
    on, off = _pair(scn)
    posts = on.loop.link_thread_posts
    assert on.loop.link_thread_refused or 0 < posts
    assert posts <= on.loop.samples // 2 + 1  # (none after the fault's start)
    assert_same_record(on, off)


@pytest.fixture(params=[True, False], ids=["pipelined", "posted"])
def pipelined(request, monkeypatch):
    """Each test with both link threads: the one that steps the rotors too (the default for a
    plant without fault terms) and the one the loop posts each link step to."""
    monkeypatch.setattr(loop_kernel, "PIPELINED", request.param)
    return request.param


def _dead_server(monkeypatch) -> None:
    """The thread's kernel is never entered: the probe gets no answer."""
    monkeypatch.setattr(link_thread, "serve", lambda *args: 0)
    monkeypatch.setattr(link_thread, "serve_pipelined", lambda *args: 0)


def _idle_server(monkeypatch) -> None:
    """The thread answers the probe, then its loop returns at once: every step posted is the
    loop's to take back, and the pipelined thread publishes no state."""
    monkeypatch.setattr(link_thread, "serve", lambda *args: 0 * link_thread.answer_probe(args[10]))
    monkeypatch.setattr(
        link_thread, "serve_pipelined", lambda *args: 0 * link_thread.answer_probe(args[9])
    )


def _counted_stops(monkeypatch) -> list[object]:
    ended: list[object] = []
    for cls in (link_thread.LinkThread, link_thread.LinkPipeline):
        stop = cls.stop

        def counted(self, stop=stop):
            ended.append(self)  # (kept: an address is reused once freed)
            stop(self)

        monkeypatch.setattr(cls, "stop", counted)
    return ended


def test_steps_the_thread_does_not_make_are_made_by_the_loop_which_ends_it(pipelined, monkeypatch):
    scn = load_scenario(SCENARIOS / "iiwa14_waypoints_arm_angle.yaml", ["simulation.duration=0.3"])
    off = run_scenario(scn, write_outputs=False, link_thread=False)
    _idle_server(monkeypatch)
    ended = _counted_stops(monkeypatch)
    on = run_scenario(scn, write_outputs=False, link_thread=True)
    assert on.timing["link_thread_steps"] == 0
    assert on.loop.link_thread_refused == 0  # (it answered the probe)
    # once the loop took back a window's steps or saw that no state came (not at the run's end)
    assert len({id(x) for x in ended}) == 1
    assert_same_record(on, off)
    # a longer run starts the thread again a few times, LINK_RETRY_SAMPLES apart (each start
    # passing the probe)
    ended.clear()
    scn = load_scenario(SCENARIOS / "iiwa14_waypoints_arm_angle.yaml", ["simulation.duration=5"])
    on = run_scenario(scn, write_outputs=False, link_thread=True)
    assert on.timing["link_thread_steps"] == 0
    assert on.loop.link_thread_starts == len({id(x) for x in ended}) == 1 + LINK_RETRIES
    assert on.loop.link_thread_refused == 0
    assert_same_record(on, run_scenario(scn, write_outputs=False, link_thread=False))


def test_a_pipelined_thread_that_loses_its_core_is_ended_and_the_loop_goes_on(monkeypatch):
    """The pipelined thread, started, passes its probe and then does not run for 0.3 s (as
    when the machine gives its core to another process): the loop stops waiting for its state
    (LONG_WAIT), ends it, and makes the steps itself from its last sample on, until it starts
    a thread again (LINK_RETRY_SAMPLES later); the record is the one of the loop without the
    thread."""
    import time

    scn = load_scenario(SCENARIOS / "planar2_circle.yaml", ["simulation.duration=1.0"])
    off = run_scenario(scn, write_outputs=False, link_thread=False)
    serve = link_thread.serve_pipelined
    calls = []

    def late(*args):
        calls.append(1)
        if len(calls) != 2:  # (1: the warm-up call in LinkPipeline.__init__; 3 on: later ones)
            return serve(*args)
        if not link_thread.answer_probe(args[9]):
            return 0
        time.sleep(0.3)
        return link_thread.pipelined_steps(*args)

    monkeypatch.setattr(link_thread, "serve_pipelined", late)
    # (the probe waits for as long as it takes: it passes however the machine schedules)
    monkeypatch.setattr(link_thread, "PROBE_ARRIVAL", 1 << 40)
    monkeypatch.setattr(link_thread, "PROBE_SPINS", 1 << 40)
    ended = _counted_stops(monkeypatch)
    on = run_scenario(scn, write_outputs=False, link_thread=True)
    # the first ended (it saw STOP before its first step), the next started LINK_RETRY_SAMPLES
    # later (of the 10 000 samples), and more if the machine takes their core too
    assert on.loop.link_thread_starts == len({id(x) for x in ended}) >= 2
    assert {type(x).__name__ for x in ended} == {"LinkPipeline"}
    assert on.loop.link_thread_refused == 0
    assert_same_record(on, off)


def test_a_thread_that_does_not_answer_the_probe_is_refused_and_none_is_started_again(
    pipelined, monkeypatch
):
    """A thread that never enters its kernel (as on a machine whose second core does not run
    beside the first) fails the probe: it is ended before any step is posted to it, the loop
    makes every step, and no link thread is started again in the run (not even the posted
    one, which retries after falling behind); the record is the loop's without a thread."""
    scn = load_scenario(SCENARIOS / "iiwa14_waypoints_arm_angle.yaml", ["simulation.duration=2"])
    off = run_scenario(scn, write_outputs=False, link_thread=False)
    _dead_server(monkeypatch)
    ended = _counted_stops(monkeypatch)
    on = run_scenario(scn, write_outputs=False, link_thread=True)
    assert on.loop.link_thread_starts == on.loop.link_thread_refused == 1
    assert len({id(x) for x in ended}) == 1
    assert on.timing["link_thread_steps"] == on.loop.link_thread_posts == 0
    assert_same_record(on, off)


def _sync() -> tuple[np.ndarray, int]:
    sync = link_thread._on_lines(link_thread.SYNC_LEN, np.int64)
    return sync, int(sync.ctypes.data)


def test_the_probe_passes_a_thread_that_answers_and_fails_one_that_is_slow_or_absent():
    import time

    rounds = link_thread.PROBE_ROUNDS
    # a compiled thread answering every round (a budget no scheduler exhausts)
    sync, a = _sync()
    th = threading.Thread(target=link_thread.answer_probe, args=(a,))
    th.start()
    assert link_thread.probe(a, 1 << 40, 1 << 40) >= 0
    th.join()
    assert sync[link_thread.PROBE] == 2 * rounds + 1
    # nobody: the arrival times out
    sync, a = _sync()
    t0 = time.perf_counter()
    assert link_thread.probe(a, 1 << 16, link_thread.PROBE_SPINS) == -1
    assert time.perf_counter() - t0 < 1.0
    # a thread that ended without arriving (EXITED): -1 at once, whatever the arrival budget
    sync[link_thread.EXITED] = 1
    assert link_thread.probe(a, 1 << 62, link_thread.PROBE_SPINS) == -1
    # a thread that answers a round a millisecond late (a time slice on a shared core):
    # the rounds' budget runs out in the first round, and STOP ends the answering side
    sync, a = _sync()

    def slow() -> None:
        sync[link_thread.PROBE] = 1
        r = 1
        while not sync[link_thread.STOP] and r <= rounds:
            if sync[link_thread.PROBE] == 2 * r:
                time.sleep(0.001)
                sync[link_thread.PROBE] = 2 * r + 1
                r += 1
        answered.append(r - 1)

    answered: list[int] = []
    th = threading.Thread(target=slow)
    th.start()
    assert link_thread.probe(a, 1 << 40, link_thread.PROBE_SPINS) == -1
    sync[link_thread.STOP] = 1
    th.join()
    assert answered[0] < rounds
    # the compiled side stops answering at STOP
    sync, a = _sync()
    sync[link_thread.STOP] = 1
    assert link_thread.answer_probe(a) is False and sync[link_thread.PROBE] == 1


def _state_after(scn, thread: bool) -> tuple[np.ndarray, ...]:
    b = build(scn)
    b.controller.reset(scn.spec.controller, np.random.default_rng(scn.spec.simulation.seed))
    n_samples = int(round(scn.spec.simulation.duration / scn.spec.simulation.dt)) // b.decimation
    rec = Recorder(b.layout, n_samples + 1, n_samples // 10 + 2)
    loop = simulate(
        b.plant, b.controller, b.desired, b.task_true, rec, [],
        duration=scn.spec.simulation.duration, decimation=b.decimation, pose_every=10,
        pose_links=list(range(len(b.layout.links))),
        singularity_threshold=1000.0,  # (above every sigma_min)
        link_thread=(lambda: True) if thread else None,
        batch_size=100,
    )  # fmt: skip
    skel = b.plant.skeleton
    return (
        loop.status,
        loop.samples,
        loop.link_thread_starts,
        skel.getPositions(),
        skel.getVelocities(),
        skel.getForces(),
        b.plant.theta.copy(),
        b.plant.phi.copy(),
        rec.matrix[: rec.n].copy(),
    )


@pytest.mark.parametrize("dead", [False, True], ids=["made_ahead", "never_taken"])
def test_a_run_that_stops_with_a_step_posted_leaves_dart_as_the_loop_without_it(
    dead, pipelined, monkeypatch
):
    """planar3 with a singularity threshold above every sigma_min: the first flush (of 100
    samples) stops the run, after the last sample posted the next step (or its command, to
    the pipelined thread, which then makes the next sample's state and a link step past it).
    DART's links (positions, velocities, forces) are then where the loop without the thread
    leaves them, whether the thread made those steps (undone) or had not taken them
    (withdrawn; a dead pipelined thread is ended at the first sample)."""
    scn = load_scenario(SCENARIOS / "planar3_circle_elbow.yaml", ["simulation.duration=0.3"])
    ref = _state_after(scn, False)
    if dead:
        _idle_server(monkeypatch)
    got = _state_after(scn, True)
    assert ref[0] == got[0] == "failed"
    assert ref[1] == got[1] == 1  # (the first sample kept; 100 were made)
    assert ref[2] == 0 and got[2] >= 1  # (started; made the steps unless it is dead)
    for a, b in zip(got[3:], ref[3:], strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_default_uses_the_thread_only_where_the_run_has_two_cores_to_itself(monkeypatch):
    from rlfj.outputs.sinks.process import SinkProcess

    class Writer(SinkProcess):
        def __init__(self):  # (never started)
            pass

    monkeypatch.setattr("rlfj.runner._cpus", lambda: 2)
    assert link_thread_allowed([]) is True
    assert link_thread_allowed([Writer()]) is False  # a writer process needs the core
    assert link_thread_allowed([Writer()], True) is True
    assert link_thread_allowed([], False) is False
    seen = []
    th = threading.Thread(target=lambda: seen.append(link_thread_allowed([])))
    th.start()
    th.join()
    assert seen == [False]  # a process with threads of its own (a Dask worker's)
    monkeypatch.setattr("rlfj.runner._cpus", lambda: 1)
    assert link_thread_allowed([]) is False
    monkeypatch.setattr("rlfj.runner._cpus", lambda: 2)
    monkeypatch.setenv("RLFJ_LINK_THREAD", "0")
    assert link_thread_allowed([]) is False


@numba.njit(cache=False)
def _take(address, expected, new):
    return link_thread.take(address, expected, new)


@numba.njit(cache=False)
def _release(address, value):
    link_thread.release(address, value)


@numba.njit(cache=False)
def _acquire(address):
    return link_thread.acquire(address)


def test_the_hand_over_words_take_a_step_once():
    """take() swaps only from the expected word: of a thread and the loop racing for a post,
    exactly one makes the step; a step taken is waited for, one not taken is withdrawn."""
    sync = np.zeros(link_thread.SYNC_LEN, dtype=np.int64)
    a = int(sync.ctypes.data)
    link_thread.post(a, 5)
    assert _acquire(a) == 5 == sync[link_thread.POSTED]
    assert _take(a, 5, 6) is True
    assert _take(a, 5, 6) is False
    assert sync[link_thread.POSTED] == 6
    _release(a + 8 * link_thread.DONE, 6)
    assert link_thread.withdraw(a, 5) == 0  # taken and done: waited for, not withdrawn
    link_thread.post(a, 7)
    assert link_thread.withdraw(a, 7) == 1
    assert sync[link_thread.POSTED] == 8


def test_two_threads_racing_for_posts_take_each_once():
    """The loop posts words 1, 3, ... and at once tries to take each back while a thread
    takes what it can: every post is taken by exactly one of them."""
    sync = np.zeros(link_thread.SYNC_LEN, dtype=np.int64)
    a = int(sync.ctypes.data)
    n = 20000
    mine = np.zeros(n, dtype=np.int64)
    theirs = np.zeros(n, dtype=np.int64)
    t = threading.Thread(target=_taker, args=(a, theirs))
    t.start()
    _poster(a, mine)
    t.join()
    assert np.all(mine + theirs == 1)
    assert theirs.sum() > 0 or mine.sum() == n


@numba.njit(nogil=True, cache=False)
def _poster(address, mine):
    for s in range(mine.size):
        w = 2 * s + 1
        link_thread.release(address, w)
        for _ in range(s % 50):  # a little work, sometimes none
            pass
        if link_thread.take(address, w, w + 1):
            mine[s] = 1
        else:
            while link_thread.acquire(address + 8 * link_thread.DONE) != w + 1:
                pass
    link_thread.release(address + 8 * link_thread.STOP, 1)


@numba.njit(nogil=True, cache=False)
def _taker(address, theirs):
    while True:
        w = link_thread.acquire(address)
        if w & 1 == 1:
            if link_thread.take(address, w, w + 1):
                theirs[(w - 1) // 2] += 1
                link_thread.release(address + 8 * link_thread.DONE, w + 1)
        elif link_thread.acquire(address + 8 * link_thread.STOP) != 0:
            return
