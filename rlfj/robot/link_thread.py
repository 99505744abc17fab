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
:data:`rlfj.loop_kernel.LINK_RETRIES`).

Only the plant modules call DART; this one drives :func:`rlfj.robot.native.link_step`."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from rlfj.jit import kernel
from rlfj.robot.native import NativeLinks, link_step

F64 = np.ndarray
I64 = np.ndarray

#: the hand-over words (int64 indices into the sync array, 128 bytes apart): POSTED holds
#: 2 s + 1 while step s waits to be taken and 2 s + 2 once taken; DONE the taken value of the
#: last step the thread finished; STOP 1 when the thread is to end
POSTED, DONE, STOP, SYNC_LEN = 0, 16, 32, 48

#: posts per window of the loop's check that the thread keeps up (see the module docstring)
WINDOW = 512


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
def serve(fns, skel, world, dofs, bare, force, pos, vel, dt, kept, sync):  # pragma: no cover
    """The thread's loop: each step posted and taken here made, until STOP; returns how many
    it made."""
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


class LinkThread:
    """The thread that makes the link steps a loop posts (module docstring). ``force``,
    ``pos``, ``vel`` are the loop's arrays: the step's joint force, and the new link state."""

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
        self._serving = threading.Event()
        self._thread = threading.Thread(
            target=self._serve, args=(self.sync,), name="rlfj-link-step", daemon=True
        )
        self._thread.start()  # (RuntimeError when no thread can be started)
        self._serving.wait()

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
