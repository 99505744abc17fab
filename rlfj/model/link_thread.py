"""DART's link step on a thread of its own, beside the control sample.

In Spong's reduced model as rlfj integrates it, the link step from k to k + 1 needs only the
joint torque tau_J at k, which the rotor step of k has formed before the control sample k is
computed. So once tau_J is known, the loop hands the link step to this thread (it *posts* it)
and computes the sample (the law, the task signals, the record) while DART steps the links on
the other core; the next step's rotor update waits for the new link state. The same calls are
made in the same order on the same data, so the states are those of the sequential loop, bit
for bit.

The hand-over is a word of shared memory the loop and the thread read with acquire loads and
write with release stores, each on a cache line of its own, polled without pause or yield: a
step takes microseconds, and anything slower than a spin loses what the overlap gains (on a
KVM guest, a loop of x86 ``pause`` makes the hypervisor take the vCPU away). A step
posted is *taken* with a compare-and-swap, by the thread or, when the loop has finished its
sample and the thread has not taken it yet (it has lost its core), by the loop itself, which
then makes the step as the sequential loop does. A loop that takes more than half of its
steps in a window of :data:`WINDOW` (the machine has no core to spare) stops posting, and the
thread is ended (:meth:`LinkThread.stop`; the loop may start another later,
:data:`rlfj.loop.compiled.LINK_RETRIES`).

For a plant without fault terms (no disturbance or friction: the rotor equation is the plain
one) the thread goes further, as :class:`LinkPipeline` (the *pipelined* link thread): it makes
the rotors' steps too, so that it holds the whole plant and steps it to the next control
sample's state, which it publishes; the loop takes that state, computes the sample and posts
its command, which the thread needs only once it has made the next link step. Neither side's
path then holds a hand-over of the other's: per step the thread waits only for a command
posted while it stepped DART, and the loop computes the sample (and then sigma_min) in the
time of DART's step. A sample at which a fault starts or ends (which Python fires) is one the
thread publishes and stops at; a run that stops, or a loop that ends the thread, puts DART's
links back at the loop's last sample (the thread is a link step ahead of it, or more). A
thread that does not publish the next state within :data:`LONG_WAIT` spins (it lost its core
for milliseconds, or ended) is ended, and the loop makes the steps itself from its last sample
(and may start it again later, as above). The states are those of the sequential loop, bit
for bit: the same calls on the same data in the same order.

Either thread is checked before the loop hands it anything (:meth:`_Served.probe`): it must
enter its kernel and hand a word there and back :data:`PROBE_ROUNDS` times within
:data:`PROBE_SPINS` spins. Two threads on two cores do that in microseconds; on a machine
whose second core does not run beside the first (a VM whose two vCPUs the host schedules
on one CPU, a core another process holds) each hand-over waits for a time slice, and the
thread is ended at once: the loop keeps the steps, and starts no link thread again in that
run. A thread started again after it fell behind is checked again.

Only the plant modules call DART; this one drives :func:`rlfj.model.native.link_step`."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from rlfj._accel.jit import kernel
from rlfj.model.native import NativeLinks, link_step
from rlfj.model.plant import plant_kernel

F64 = np.ndarray
I64 = np.ndarray

#: the hand-over words (int64 indices into the sync array, 128 bytes apart): POSTED holds
#: 2 s + 1 while step s waits to be taken and 2 s + 2 once taken; DONE the taken value of the
#: last step the thread finished; STOP 1 when the thread is to end
POSTED, DONE, STOP = 0, 16, 32

#: posts per window of the loop's check that the thread keeps up (see the module docstring)
WINDOW = 512

#: the pipelined thread's words (:class:`LinkPipeline`): STATE the step of the last state it
#: published, U the samples whose command the loop has posted, EXITED 1 once its kernel has
#: returned (STOP as above)
STATE, U, EXITED = POSTED, DONE, 40

#: the word of the check that the thread has a core of its own (:meth:`_Served.probe`), on a
#: line of its own: 1 once the thread has entered its kernel, then 2 r from the loop and
#: 2 r + 1 from the thread for each round r
PROBE = 48
SYNC_LEN = 64
#: rounds of that check: each a hand-over of one word there and back
PROBE_ROUNDS = 64
#: spins the loop grants all the rounds together: two threads on two cores take a few hundred
#: nanoseconds a round (a few hundred spins), while a thread that must wait for its turn on
#: the other's core takes a time slice, milliseconds (2^18 spins is a few tenths of one)
PROBE_SPINS = 1 << 18
#: spins the loop waits for the thread to enter its kernel before the rounds (the thread is
#: running when it is started, but the interpreter's lock passes between the two first; a
#: refusal costs the run its link thread, a wait for nothing costs this once)
PROBE_ARRIVAL = 1 << 23

#: spins per physics step between two control samples that a loop waits for the pipelined
#: thread's next state before it takes the steps back (a thread that lost its core for
#: milliseconds, or that has ended; a step takes microseconds, a spin nanoseconds; the first
#: state also waits for the thread to enter its kernel, a fraction of a millisecond; 2^18
#: gave up at that first state in a slow phase of this VM)
LONG_WAIT = 1 << 21


def _opaque(builder: Any) -> None:
    """An empty ``asm volatile`` that may touch any memory: the compiler moves no memory
    access across it (a hand-over another thread must see is made where it is written)."""
    fnty = ir.FunctionType(ir.VoidType(), [])
    builder.asm(fnty, "", "~{memory}", [], side_effect=True)


@intrinsic
def acquire(typingctx: Any, address: Any) -> Any:
    """The int64 at ``address``, loaded with acquire ordering."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        ptr = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
        return builder.load_atomic(ptr, "acquire", 8)

    return types.int64(types.int64), codegen


@intrinsic
def release(typingctx: Any, address: Any, value: Any) -> Any:
    """``value`` stored at ``address`` with release ordering."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        ptr = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
        builder.store_atomic(args[1], ptr, "release", 8)
        _opaque(builder)  # the store made here, not merged with what follows
        return context.get_dummy_value()

    return types.void(types.int64, types.int64), codegen


@intrinsic
def take(typingctx: Any, address: Any, expected: Any, new: Any) -> Any:
    """Compare-and-swap of the int64 at ``address`` from ``expected`` to ``new`` (acquire and
    release); True when this call made the swap."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        ptr = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
        pair = builder.cmpxchg(ptr, args[1], args[2], "acq_rel", "acquire")
        return builder.extract_value(pair, 1)

    return types.boolean(types.int64, types.int64, types.int64), codegen


@kernel
def step_keeping(fns, skel, world, dofs, bare, force, pos, vel, dt, kept):  # pragma: no cover
    """:func:`link_step`, keeping the force DART held before it (``kept[0]``) and the one it
    applies (``kept[1]``): what a loop that stops with a step made ahead puts back."""
    for i in range(dofs.size):
        kept[0, i] = kept[1, i]
        kept[1, i] = force[i]
    link_step(fns, skel, world, dofs, bare, force, pos, vel, dt)


@kernel
def answer_probe(sync):  # pragma: no cover - compiled
    """The thread's side of :func:`probe`: arrived, then each round's word answered; False
    when STOP comes first (the loop gave up, or the kernel is only being loaded)."""
    pw = sync + 8 * PROBE
    release(pw, 1)
    r = 1
    while True:
        w = acquire(pw)
        if w == 2 * r:
            release(pw, w + 1)
            if r == PROBE_ROUNDS:
                return True
            r += 1
        elif acquire(sync + 8 * STOP) != 0:
            return False


@kernel
def probe(sync, arrival, budget):  # pragma: no cover - compiled
    """The loop's side of the check that the thread runs beside it: wait (at most ``arrival``
    spins) for the thread to enter its kernel, then hand the word over :data:`PROBE_ROUNDS`
    times there and back within ``budget`` spins in all. Returns the spins the rounds took,
    or -1 when the thread did not arrive, ended, or was too slow."""
    pw = sync + 8 * PROBE
    spins = 0
    while acquire(pw) != 1:
        spins += 1
        if spins > arrival or acquire(sync + 8 * EXITED) != 0:
            return -1
    spins = 0
    for r in range(1, PROBE_ROUNDS + 1):
        release(pw, 2 * r)
        while acquire(pw) != 2 * r + 1:
            spins += 1
            if spins > budget:
                return -1
    return spins


@kernel
def serve(fns, skel, world, dofs, bare, force, pos, vel, dt, kept, sync):  # pragma: no cover
    """The posted thread's kernel: the probe answered, then :func:`posted_steps`."""
    if not answer_probe(sync):
        return 0
    return posted_steps(fns, skel, world, dofs, bare, force, pos, vel, dt, kept, sync)


@kernel
def posted_steps(fns, skel, world, dofs, bare, force, pos, vel, dt, kept, sync):  # noqa: E501  # pragma: no cover
    """The posted thread's loop: each step posted and taken here made, until STOP; returns how
    many it made."""
    made = 0
    posted = sync + 8 * POSTED
    while True:
        w = acquire(posted)
        if w & 1 == 1:
            if take(posted, w, w + 1):
                step_keeping(fns, skel, world, dofs, bare, force, pos, vel, dt, kept)
                release(sync + 8 * DONE, w + 1)
                made += 1
        elif acquire(sync + 8 * STOP) != 0:
            return made


@kernel
def post(sync, w):  # pragma: no cover - compiled
    """Post the step whose word is ``w`` (odd)."""
    release(sync + 8 * POSTED, w)


@kernel
def finish(sync, w, fns, skel, world, dofs, bare, force, pos, vel, dt, kept):  # pragma: no cover
    """The step posted as ``w``, done: taken and made here when the thread has not taken it
    yet, else waited for. Returns 1 when it was made here, 0 when the thread made it."""
    if take(sync + 8 * POSTED, w, w + 1):
        step_keeping(fns, skel, world, dofs, bare, force, pos, vel, dt, kept)
        return 1
    done = sync + 8 * DONE
    while acquire(done) != w + 1:
        pass
    return 0


@kernel
def withdraw(sync, w):  # pragma: no cover - compiled
    """The step posted as ``w`` withdrawn if the thread has not taken it (returns 1: DART
    has not moved), else waited for (returns 0: DART holds the step's result)."""
    if take(sync + 8 * POSTED, w, w + 1):
        return 1
    done = sync + 8 * DONE
    while acquire(done) != w + 1:
        pass
    return 0


@kernel
def serve_pipelined(
    fns, skel, world, dofs, bare, pos, vel, dt, kept, sync, pst, u, snap, s0, n_steps, dec, edge
):  # pragma: no cover
    """The pipelined thread's kernel: the probe answered, then :func:`pipelined_steps`."""
    if not answer_probe(sync):
        return 0
    return pipelined_steps(
        fns, skel, world, dofs, bare, pos, vel, dt, kept, sync, pst, u, snap, s0, n_steps, dec, edge
    )


@kernel
def pipelined_steps(
    fns, skel, world, dofs, bare, pos, vel, dt, kept, sync, pst, u, snap, s0, n_steps, dec, edge
):  # pragma: no cover
    """The pipelined thread's loop (:class:`LinkPipeline`) from step ``s0``, whose state is in
    ``pst`` (the loop's plant-state rows): DART's link step, then, once the loop has posted the
    command held over it (``u``), the rotors' step (:func:`plant_kernel`); at each control
    sample's step the state published (``snap``: rows theta ... tau_J, then the force DART
    holds), until STOP, the last step, or the sample ``edge`` (a fault's, which Python fires:
    its state published, no step made past it). Returns the link steps it made."""
    n = dofs.size
    s = s0
    made = 0
    uw, stop = sync + 8 * U, sync + 8 * STOP
    while True:
        if acquire(stop) != 0:
            return made
        step_keeping(fns, skel, world, dofs, bare, pst[4], pos, vel, dt, kept)
        made += 1
        need = s // dec + 1  # the command of this step's sample
        while acquire(uw) < need:
            if acquire(stop) != 0:
                return made
        plant_kernel(pos, vel, u, pst, dt)
        s += 1
        if s >= n_steps or s % dec == 0:
            for r in range(5):
                for i in range(n):
                    snap[r, i] = pst[r, i]
            for i in range(n):
                snap[5, i] = kept[1, i]
            release(sync + 8 * STATE, s)
            if s >= n_steps or s // dec == edge:
                return made


@kernel
def await_state(sync, step, steps):  # pragma: no cover - compiled
    """Wait for the pipelined thread's state of ``step``, ``steps`` physics steps after the
    last; False when it has not come within ``steps`` :data:`LONG_WAIT` spins or the thread
    has ended without it."""
    sw = sync + 8 * STATE
    spins = 0
    limit = LONG_WAIT * steps
    while acquire(sw) < step:
        spins += 1
        if spins > limit or acquire(sync + 8 * EXITED) != 0:
            return acquire(sw) >= step
    return True


@kernel
def post_command(sync, u, src, k):  # pragma: no cover - compiled
    """The command of sample ``k`` (``src``) posted to the pipelined thread."""
    for i in range(src.size):
        u[i] = src[i]
    release(sync + 8 * U, k + 1)


class _Served:
    """What the two link threads share: a thread on ``_serve`` (which sets ``_serving`` before
    it enters its kernel), started once that kernel is loaded."""

    sync: I64
    address: int
    probe_spins: int = -1
    _serving: threading.Event
    _thread: threading.Thread

    def _serve(self, sync: I64) -> None:  # pragma: no cover - each class has its own
        raise NotImplementedError

    def _start(self, name: str) -> None:
        probe(int(np.zeros(SYNC_LEN, dtype=np.int64).ctypes.data), 0, 0)  # (loaded here too)
        self._serving = threading.Event()
        self._thread = threading.Thread(
            target=self._serve, args=(self.sync,), name=name, daemon=True
        )
        self._thread.start()  # (RuntimeError when no thread can be started)
        self._serving.wait()

    def probe(self) -> bool:
        """Whether the thread runs beside the loop, on a core of its own (:func:`probe`: it
        enters its kernel within :data:`PROBE_ARRIVAL` spins and hands a word there and back
        :data:`PROBE_ROUNDS` times within :data:`PROBE_SPINS`); the spins the rounds took
        are kept (``probe_spins``, -1: failed). A thread that failed must be stopped: it makes
        no step."""
        self.probe_spins = int(probe(self.address, PROBE_ARRIVAL, PROBE_SPINS))
        return self.probe_spins >= 0


#: bytes of a cache line (x86-64 and most ARM cores; a larger line only costs a little)
LINE = 64


def _on_lines(size: int, dtype: Any = np.float64) -> np.ndarray:
    """A zeroed array of ``size`` elements that starts on a cache line and leaves the rest
    of its last line unused."""
    item = np.dtype(dtype).itemsize
    per_line = LINE // item
    raw = np.zeros(size + 2 * per_line, dtype=dtype)
    skip = (-raw.ctypes.data % LINE) // item
    return raw[skip : skip + size]


class LinkPipeline(_Served):
    """DART's link steps *and* the rotors' steps on a thread of their own (the pipelined
    link thread), for a plant without fault terms: the thread steps the whole plant ahead to
    the next control sample's state, the loop computes that sample from it and posts its
    command, which the thread needs only after it has made the next link step. The sample and
    DART's step then overlap without a hand-over between them in either's path: per step the
    thread waits only for a command posted a step before (module docstring).

    ``pstate`` is the loop's plant state (the kernel's rows: theta, theta_dot, phi, phi_dot,
    tau_J, K, D, dt/B) at the last sample's step ``step``, ``u`` that sample's command (posted
    at once). The loop takes each state published into its own ``pstate``
    (:func:`await_state`); :meth:`stop` ends the thread and puts DART's links back where that
    state has them (a thread is a step ahead of the loop's last sample, or more)."""

    pipelined = True

    def __init__(
        self,
        native: NativeLinks,
        skeleton: Any,
        pstate: F64,
        u: F64,
        k: int,
        step: int,
        n_steps: int,
        decimation: int,
        edge: int,
        dt: float,
    ):
        if not native.bare:
            raise ValueError("the link thread makes the unconstrained step only")
        self.native, self.skeleton, self.pstate, self.dt = native, skeleton, pstate, dt
        n = native.dofs.size
        # every array on cache lines of its own: what one side writes shares no line with
        # what the other reads or writes
        self.sync = _on_lines(SYNC_LEN, np.int64)
        self.address = int(self.sync.ctypes.data)
        self.pst = _on_lines(pstate.size).reshape(pstate.shape)
        self.pst[...] = pstate
        self.u = _on_lines(n)
        self.u[:] = u
        self.snap = _on_lines(6 * n).reshape(6, n)
        self.held = _on_lines(n)
        self.held[:] = skeleton.getForces()  # what DART holds
        self.kept = _on_lines(2 * n).reshape(2, n)
        self.kept[1] = self.held
        self.pos, self.vel = _on_lines(n), _on_lines(n)
        self.made = 0
        self._args = (step, n_steps, decimation, edge)
        self.sync[U] = k  # (the command of sample k - 1 is posted)
        idle = np.zeros(SYNC_LEN, dtype=np.int64)
        idle[STOP] = 1
        self._serve(idle)  # loaded (or compiled) here, not while the loop waits
        self._stopped = False
        self._start("rlfj-link-pipeline")

    def _serve(self, sync: I64) -> None:
        nl = self.native
        if sync is self.sync:
            self._serving.set()
        try:
            made = serve_pipelined(
                nl.fns,
                nl.skeleton,
                nl.world,
                nl.dofs,
                nl.bare,
                self.pos,
                self.vel,
                self.dt,
                self.kept,
                int(sync.ctypes.data),
                self.pst,
                self.u,
                self.snap,
                *self._args,
            )
        finally:
            sync[EXITED] = 1
        if sync is self.sync:
            self.made = made

    def stop(self) -> None:
        """End the thread, and DART's links where the loop's state has them: the positions
        and velocities of its last sample's state, the force of the step that led there."""
        if self._stopped:
            return
        self._stopped = True
        self.sync[STOP] = 1
        self._thread.join()
        self.skeleton.setPositions(self.pstate[0])
        self.skeleton.setVelocities(self.pstate[1])
        self.skeleton.setForces(self.held)

    def settle(self, w: int, theta: F64, theta_dot: F64) -> None:
        """(:meth:`LinkThread.settle`: here the thread ends, :meth:`stop`.)"""
        self.stop()


class LinkThread(_Served):
    """The thread that makes the link steps a loop posts (module docstring). ``force``,
    ``pos``, ``vel`` are the loop's arrays: the step's joint force, and the new link state."""

    pipelined = False

    def __init__(
        self, native: NativeLinks, skeleton: Any, force: F64, pos: F64, vel: F64, dt: float
    ):
        if not native.bare:
            raise ValueError("the link thread makes the unconstrained step only")
        self.native, self.skeleton = native, skeleton
        self.force, self.pos, self.vel, self.dt = force, pos, vel, dt
        self.sync = np.zeros(SYNC_LEN, dtype=np.int64)
        self.address = int(self.sync.ctypes.data)
        n = native.dofs.size
        self.kept = np.zeros((2, n))
        self.kept[1] = skeleton.getForces()  # what DART holds now
        self.made = 0
        idle = np.zeros(SYNC_LEN, dtype=np.int64)
        idle[STOP] = 1
        self._serve(idle)  # loaded (or compiled) here, not while the loop posts
        idle[POSTED] = 1
        withdraw(int(idle.ctypes.data), 1)  # (and what a stop may call)
        self._start("rlfj-link-step")

    def _serve(self, sync: I64) -> None:
        nl = self.native
        if sync is self.sync:
            self._serving.set()
        self.made = serve(
            nl.fns,
            nl.skeleton,
            nl.world,
            nl.dofs,
            nl.bare,
            self.force,
            self.pos,
            self.vel,
            self.dt,
            self.kept,
            int(sync.ctypes.data),
        )

    def settle(self, w: int, theta: F64, theta_dot: F64) -> None:
        """A loop that ends with the step ``w`` posted (0: none): the step withdrawn, or made
        and undone, so that DART holds what the sequential loop leaves: the links at
        ``theta``, ``theta_dot`` under the force of the last step made."""
        if w == 0 or withdraw(self.address, w):
            return
        self.skeleton.setPositions(theta)
        self.skeleton.setVelocities(theta_dot)
        self.skeleton.setForces(self.kept[0])

    def stop(self) -> None:
        """End the thread (nothing may be posted and not finished)."""
        self.sync[STOP] = 1
        self._thread.join()
