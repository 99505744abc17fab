"""Sinks in a process of their own, so that writing the outputs overlaps the simulation.

Encoding a run's MCAP log and rerun recording at the full control rate costs about as much CPU
as the compiled loop itself; in the loop's process it adds to the run's wall time. A
:class:`SinkProcess` forks a writer process at :meth:`~SinkProcess.start` that builds the real
sinks and receives what the loop hands them (copies of its batches, the events, the outcome)
over a pipe; on a machine with a spare core the two run side by side. In the writer each sink
has a thread of its own, so that what each still has to do when the loop ends overlaps the
other's, and one sink's failure does not keep the other from finishing its file. ``finish``
returns once the writer has finished every file under its final name (without waiting for the
process to exit), and raises when a sink failed.

What the sinks import (mcap, rerun: about a second) is imported by the writer, never by this
process for its first writer. :func:`fork_ahead` forks the writer before the run is loaded and
built (``rlfj run`` does so as the command starts, ``run_scenario`` before its build), so that
those imports overlap this process's own; the next :class:`SinkProcess` takes it over. From a
process's second writer on (a suite's cases, a sweep's, ``rlfj tune``'s), the ``preloads`` run
here once, before the fork, so that every later writer inherits them instead of importing them
again. When every sink is a :class:`~rlfj.outputs.sinks.decimate.Stream`, only the samples
some stream keeps are copied to the writer (every g-th, g the gcd of the streams' rates).

The writer is forked, so it needs nothing but what the parent already has; forking is only
safe from a single-threaded process, so :func:`can_fork_writer` says when to use it (the
runner falls back to writing in its own process, as in a Dask worker's thread).
``RLFJ_SINK_PROCESS=0`` turns it off.

The writer ignores SIGINT and SIGTERM: a stop request goes to the loop, which ends the run and
finishes the sinks. If the parent dies, the writer sees the pipe close, lets its sinks write
what they were given and exits without finishing (the ``.part`` files stay, as with in-process
sinks; ``rlfj export --recover``).
"""

from __future__ import annotations

import atexit
import ctypes
import gc
import math
import mmap
import multiprocessing as mp
import os
import queue
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any, NoReturn

import numpy as np

from rlfj.errors import RlfjError
from rlfj.loop.record import Batch, Event, batch_matrix, pooled_matrices
from rlfj.outputs.sinks.base import RunInfo, RunOutcome, Sink
from rlfj.outputs.sinks.decimate import Stream

SinkFactory = Callable[[], Sink]

#: how long ``finish`` waits for the writer to drain and finish its files
FINISH_TIMEOUT_S = 600.0
#: shared blocks between the loop and the writer, and samples per block
SLOTS = 4
SLOT_ROWS = 4096
#: the longest the kept samples wait in a slot before they are sent (wall seconds): several
#: batches go to the writer in one message (fewer messages, and wake-ups of the writer), and
#: a live view lags the loop at most this much more
SEND_EVERY_S = 0.02
#: the size of a block of a writer forked ahead (before the run's layout is known): memory
#: only as far as it is written (SLOT_ROWS rows of up to 512 columns; wider rows, fewer rows)
AHEAD_SLOT_BYTES = SLOT_ROWS * 512 * 8


#: writers that replied to ``finish`` and are exiting; joined by the next start (or at exit,
#: by multiprocessing, as daemon processes)
_exiting: list[Any] = []


def _reap() -> None:
    for proc in list(_exiting):
        proc.join(timeout=0)
        if not proc.is_alive():
            _exiting.remove(proc)


def can_fork_writer() -> bool:
    """True when a writer process may be forked here: the platform forks, this process runs
    one Python thread (as multiprocessing's own fork start method assumes; libraries' idle
    worker threads such as BLAS's are not counted) and is not a daemon, and
    ``RLFJ_SINK_PROCESS`` is not ``0``."""
    return os.environ.get("RLFJ_SINK_PROCESS", "1") != "0" and can_fork()


#: writers this process has started (the preloads run from the second on)
_started = [0]
#: preloads run in this process
_preloaded: set[Callable[[], None]] = set()


def _preload_here(preloads: Sequence[Callable[[], None]]) -> None:
    """From this process's second writer on, run ``preloads`` here (once each), so that every
    later writer inherits what they import instead of importing it again."""
    _started[0] += 1
    if _started[0] > 1:
        for load in preloads:
            if load not in _preloaded:
                load()
                _preloaded.add(load)


class _Ahead:
    """A writer process forked before its run is built (:func:`fork_ahead`): it imports what
    the sinks use while this process loads and builds the run, then waits to be handed its
    sinks by the next :meth:`SinkProcess.start`."""

    def __init__(self, preloads: Sequence[Callable[[], None]]) -> None:
        ctx = mp.get_context("fork")
        self.shm = mmap.mmap(-1, SLOTS * AHEAD_SLOT_BYTES)
        self.free = ctx.Semaphore(SLOTS)
        parent, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_serve_ahead,
            args=(child, parent, tuple(preloads), self.shm, self.free),
            daemon=True,
        )
        with not_inherited(pooled_matrices()):  # the next run's record: the loop writes it
            self.proc.start()
        child.close()
        self.conn: Connection = parent
        #: what it inherited that its sinks read (a package path, the folder): a run started
        #: where either has changed since is not given this writer
        self.env, self.cwd = dict(os.environ), _cwd()

    def discard(self) -> None:
        """End the writer unused: it sees its pipe close and exits at once."""
        self.conn.close()
        self.proc.join(timeout=10)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()


#: the writer forked ahead, if any, for the next SinkProcess to start
_ahead: list[_Ahead] = []
#: whether discard_ahead is registered to run at exit
_atexit_registered: list[bool] = []


def fork_ahead(preloads: Sequence[Callable[[], None]] = ()) -> bool:
    """Fork the next run's writer process now, before the run is loaded and built, so that
    its imports (``preloads``: mcap, rerun and their warm-ups, a second) overlap
    this process's own instead of the loop's end waiting for them. The next
    :meth:`SinkProcess.start` in this process takes it over; one left unused is ended when
    this process exits (or by :func:`discard_ahead`). Does nothing, and says False, when a
    writer is already waiting, or where no writer process may be forked
    (:func:`can_fork_writer`)."""
    if _ahead:
        return _ahead[0].proc.is_alive()
    if not can_fork_writer():
        return False
    _reap()
    _preload_here(preloads)
    if not _atexit_registered:
        atexit.register(discard_ahead)  # before multiprocessing's own exit joins its children
        _atexit_registered.append(True)
    _ahead.append(_Ahead([p for p in preloads if p not in _preloaded]))
    return True


def discard_ahead() -> None:
    """End the writer forked ahead that no run took over."""
    while _ahead:
        _ahead.pop().discard()


def _take_ahead(factories: Sequence[SinkFactory], width: int) -> _Ahead | None:
    """The writer forked ahead, handed ``factories`` for rows of ``width`` columns; None when
    there is none (or it died, or this process's environment or folder changed since it was
    forked, or the factories cannot be sent: then it is ended)."""
    if not _ahead:
        return None
    ahead = _ahead.pop()
    try:
        if not ahead.proc.is_alive():
            raise OSError("the writer forked ahead is gone")
        if dict(os.environ) != ahead.env or _cwd() != ahead.cwd:
            raise OSError("the environment or the folder changed since the writer was forked")
        ahead.conn.send(("adopt", (list(factories), width)))
    except Exception:  # not picklable (a lambda, a live viewer's process), or a dead writer
        ahead.discard()
        return None
    return ahead


def _cwd() -> str | None:
    try:
        return os.getcwd()
    except OSError:  # the folder was removed
        return None


def _slot_views(shm: mmap.mmap, width: int, slot_bytes: int) -> np.ndarray:
    """The SLOTS blocks of ``shm`` as (SLOTS, rows, width) float64, the rows that fit."""
    cols = max(width, 1)
    rows = max(1, min(SLOT_ROWS, slot_bytes // (8 * cols)))
    flat = np.frombuffer(shm, dtype=np.float64, count=SLOTS * slot_bytes // 8)
    return flat.reshape(SLOTS, slot_bytes // 8)[:, : rows * cols].reshape(SLOTS, rows, cols)


@dataclass
class _Held:
    """A slot being filled with the kept samples of one or more batches, not yet sent."""

    slot: int
    i0: int  # the control-sample index of its first row
    since: float  # when its first samples came (time.monotonic)
    rows: int = 0
    t: list[np.ndarray] = field(default_factory=list)
    pose_t: list[np.ndarray] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)


class SinkProcess(Sink):
    """The sinks ``factories`` build, run in a forked writer process; ``sink_types`` names
    their classes (preloaded before every fork), ``kinds`` what they write ("mcap", ...) and
    ``preloads`` what to import here once, from this process's second writer on."""

    def __init__(
        self,
        factories: Sequence[SinkFactory],
        sink_types: Sequence[type] = (),
        *,
        kinds: Sequence[str] = (),
        preloads: Sequence[Callable[[], None]] = (),
    ):
        self._factories = list(factories)
        # every sink a Stream: only the samples some stream keeps (every g-th, g the streams'
        # gcd) go to the writer, which thins each stream from those
        everys = [f.every for f in self._factories if isinstance(f, Stream)]
        self._stride = math.gcd(*everys) if everys and len(everys) == len(self._factories) else 1
        self._seen = 0  # control samples handed to write
        self.sink_types = tuple(sink_types)
        self.kinds = tuple(kinds)
        self._preloads = tuple(preloads)
        self._conn: Connection | None = None
        self._proc: Any = None
        #: large arrays of this process that the writer never reads (the recorder's): not
        #: inherited by the fork, so that the loop's writes to them cost no copy-on-write
        self.private_arrays: Sequence[np.ndarray] = ()

    def start(self, info: RunInfo) -> None:
        _reap()
        for kind in self.sink_types:
            if issubclass(kind, Sink):
                kind.preload()
        self._layout = info.layout
        width = info.layout.width
        self._next = 0
        self._held: _Held | None = None
        ahead = _take_ahead(self._factories, width)
        if ahead is not None:  # forked before the build: it has imported what the sinks use
            self._shm, self._free, self._proc, self._conn = (
                ahead.shm,
                ahead.free,
                ahead.proc,
                ahead.conn,
            )
            self._slots = _slot_views(ahead.shm, width, AHEAD_SLOT_BYTES)
            self._send(("start", info))
            return
        _preload_here(self._preloads)
        ctx = mp.get_context("fork")
        # SLOTS blocks of shared memory the fork inherits: a batch is copied into a free slot
        # and only its number goes over the pipe; the writer frees the slot when its sinks
        # have the batch (they copy or encode what they keep)
        slot_bytes = SLOT_ROWS * max(width, 1) * 8
        self._shm = mmap.mmap(-1, SLOTS * slot_bytes)
        self._slots = _slot_views(self._shm, width, slot_bytes)
        self._free = ctx.Semaphore(SLOTS)
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve,
            args=(child, parent, self._factories, self._slots, self._free),
            daemon=True,
        )
        with not_inherited(self.private_arrays):
            self._proc.start()
        child.close()
        self._conn = parent
        self._send(("start", info))

    def write(self, batch: Batch) -> None:
        # the loop recycles its blocks: the kept samples are copied, in layout order, into a
        # shared slot (or, for a batch larger than a slot, sent over the pipe); the samples of
        # several batches share a slot and a message, sent once the slot is full or
        # SEND_EVERY_S after its first samples
        g, n = self._stride, len(batch.t)
        first = (-self._seen) % g  # the batch's first sample whose index is a multiple of g
        i0 = self._seen + first
        self._seen += n
        block = batch_matrix(batch, self._layout)  # the recorder's rows: a view
        t = batch.t
        if g > 1:
            block, t = block[first::g], t[first::g]
        m = len(t)
        rows = self._slots.shape[1]
        if m > rows:  # larger than a slot: on its own, over the pipe
            self._send_held()
            block = np.ascontiguousarray(block)
            self._send(("write", (t.copy(), m, batch.pose_t.copy(), batch.poses.copy(), -1, i0, g)))
            assert self._conn is not None
            try:
                self._conn.send_bytes(block.data)  # C-contiguous: the raw float64 bytes
            except (BrokenPipeError, OSError):
                self._fail("the writer process ended")
            return
        held = self._held
        if held is not None and held.rows + m > rows:
            self._send_held()
            held = None
        if held is None:
            if not self._free.acquire(timeout=FINISH_TIMEOUT_S):  # the writer is SLOTS behind
                self._fail(f"the writer process freed no slot in {FINISH_TIMEOUT_S:g} s")
            held = self._held = _Held(self._next, i0, time.monotonic())
            self._next = (self._next + 1) % SLOTS
        self._slots[held.slot, held.rows : held.rows + m, : block.shape[1]] = block
        held.rows += m
        held.t.append(t.copy())
        held.pose_t.append(batch.pose_t.copy())
        held.poses.append(batch.poses.copy())
        if held.rows == rows or time.monotonic() - held.since >= SEND_EVERY_S:
            self._send_held()

    def _send_held(self) -> None:
        """Send the slot that holds samples not yet sent, if any."""
        held, self._held = self._held, None
        if held is None:
            return
        self._send(
            (
                "write",
                (
                    np.concatenate(held.t),
                    held.rows,
                    np.concatenate(held.pose_t),
                    np.concatenate(held.poses),
                    held.slot,
                    held.i0,
                    self._stride,
                ),
            )
        )

    def event(self, ev: Event) -> None:
        self._send_held()  # after the samples before it
        self._send(("event", ev))

    def flush(self) -> None:
        # the writer flushes its sinks while this process evaluates the run
        self._send_held()
        self._send(("flush", None))

    def finish(self, outcome: RunOutcome) -> None:
        if self._conn is None:
            return
        reply: tuple[str, str] = ("error", "the writer process ended")
        try:
            self._send_held()
            self._send(("finish", outcome))
            # the writer drains what it was sent, then replies; a writer that never does is
            # stopped rather than waited for forever
            reply = (
                self._conn.recv()
                if self._conn.poll(FINISH_TIMEOUT_S)
                else ("error", f"the writer process did not finish in {FINISH_TIMEOUT_S:g} s")
            )
        except (EOFError, OSError):
            reply = ("error", "the writer process ended before finishing the outputs")
        finally:
            self._conn.close()
            self._conn = None
            if reply[0] == "ok":
                # its files are final; it exits by itself, reaped by the next start
                _exiting.append(self._proc)
            else:
                self._proc.join(timeout=10)
                if self._proc.is_alive():
                    self._proc.kill()
                    self._proc.join()
        if reply[0] != "ok":
            raise RlfjError(f"writing the run's outputs failed: {reply[1]}")

    def _send(self, msg: tuple[str, Any]) -> None:
        assert self._conn is not None
        try:
            self._conn.send(msg)
        except (BrokenPipeError, OSError):
            self._fail("the writer process ended")

    def _fail(self, reason: str) -> NoReturn:
        """Raise for a writer that cannot take more: its own error, if it sent one, else
        ``reason``."""
        err = reason
        if self._conn is not None and self._conn.poll(0):
            try:
                err = self._conn.recv()[1]
            except (EOFError, OSError):
                pass
        raise RlfjError(f"writing the run's outputs failed: {err}") from None


class _SinkWorker:
    """One sink of the writer process, fed in order from a queue by a thread of its own: the
    sinks work side by side, so what each still has to do when the loop ends (its last chunks,
    its footer) overlaps the other's, on the loop's core, free by then (zstd and rerun's
    encoders release the GIL). A sink that failed is given nothing more, and the others still
    finish their files."""

    def __init__(self, make: SinkFactory, done: Callable[[int], None]):
        self._make = make
        self._done = done  # called with the slot of each batch this sink is through with
        self.error: str | None = None
        self._queue: queue.Queue[Any] = queue.Queue()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def put(self, kind: str, obj: Any) -> None:
        self._queue.put((kind, obj))

    def join(self) -> None:
        self._thread.join()

    def _run(self) -> None:
        sink: Sink | None = None
        while True:
            kind, obj = self._queue.get()
            try:
                if self.error is not None:
                    pass
                elif kind == "start":
                    sink = self._make()
                    sink.start(obj)
                elif sink is None:
                    pass
                elif kind == "write":
                    sink.write(obj[0])
                elif kind == "event":
                    sink.event(obj)
                elif kind == "flush":
                    sink.flush()
                elif kind == "finish":
                    sink.finish(obj)
            except Exception as exc:  # reported to the parent at finish
                self.error = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}"
            finally:
                if kind == "write":
                    self._done(obj[1])
            if kind in ("finish", "gone"):
                return


def _serve_ahead(  # pragma: no cover - runs in the writer process
    conn: Connection,
    parent_end: Connection,
    preloads: Sequence[Callable[[], None]],
    shm: mmap.mmap,
    free: Any,
) -> None:
    """A writer forked ahead: import what the sinks use, wait for them (``adopt``: the
    factories and the rows' width), then serve as any writer; exit quietly if the parent
    closes the pipe first (its run wrote nothing, or failed before it started)."""
    parent_end.close()
    gc.freeze()  # what it inherited: its collections never walk (and so copy) those pages
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # the imports on a thread of their own: the run's first batches are taken off the pipe
    # (and its slots freed) while they go on
    threading.Thread(target=_load_all, args=(preloads,), daemon=True).start()
    try:
        kind, obj = conn.recv()
    except (EOFError, OSError):
        os._exit(0)
    if kind != "adopt":
        os._exit(1)
    factories, width = obj
    _serve(conn, None, factories, _slot_views(shm, width, AHEAD_SLOT_BYTES), free)


def _load_all(preloads: Sequence[Callable[[], None]]) -> None:  # pragma: no cover - writer
    try:
        for load in preloads:
            load()
    except Exception:  # noqa: S110 - the sink that needs it fails, and says why, as it starts
        pass


def _serve(  # pragma: no cover - runs in the writer process
    conn: Connection,
    parent_end: Connection | None,
    factories: Sequence[SinkFactory],
    slots: np.ndarray,
    free: Any,
) -> None:
    """The writer process: build the sinks, feed them, finish them, say how it went. A reader
    takes the messages off the pipe as they come (so the loop's sends never wait for the
    sinks' work) and hands each to every sink's worker; a shared slot is freed once every
    sink is through with its batch."""
    if parent_end is not None:  # the fork copied it: closed here, the parent's exit closes it
        parent_end.close()
        gc.freeze()  # what it inherited: its collections never walk (and so copy) those pages
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    pending = [0] * len(slots)  # per slot: sinks that still read it
    lock = threading.Lock()

    def through(k: int) -> None:
        if k < 0:
            return
        with lock:
            pending[k] -= 1
            last = pending[k] == 0
        if last:
            free.release()

    # a Stream's samples are thinned here, as they come off the pipe (a copy: the slot is free
    # at once, even while that sink's thread still imports what it needs)
    thinnings = [f.thinning() if isinstance(f, Stream) else None for f in factories]
    thinnings = [None if t is None or t.passthrough else t for t in thinnings]
    workers = [
        _SinkWorker(f.make if isinstance(f, Stream) and th is not None else f, through)
        for f, th in zip(factories, thinnings, strict=True)
    ]
    readers = sum(th is None for th in thinnings)  # sinks that read a slot themselves
    columns: dict[str, slice] = {}
    try:
        while True:
            kind, obj = conn.recv()
            if kind == "start":
                columns = obj.layout.slices()
                for w, th in zip(workers, thinnings, strict=True):
                    w.put(kind, obj if th is None else th.start(obj))
                continue
            if kind == "write":
                t, m, pose_t, poses, k, i0, stride = obj
                if k < 0:  # a batch larger than a slot
                    raw = conn.recv_bytes()
                    block = np.frombuffer(raw, dtype=np.float64).reshape(m, -1)
                else:
                    block = slots[k, :m]
                data = {name: block[:, s] for name, s in columns.items()}
                batch = Batch(t=t, data=data, pose_t=pose_t, poses=poses, matrix=block)
                if k >= 0:
                    pending[k] = readers
                for w, th in zip(workers, thinnings, strict=True):
                    if th is None:
                        w.put(kind, (batch, k))
                    else:
                        thin = th.batch(batch, i0, stride)
                        if thin is not None:
                            w.put(kind, (thin, -1))
                if k >= 0 and readers == 0:
                    free.release()
                continue
            for w in workers:
                w.put(kind, obj)
            if kind == "finish":
                break
    except (EOFError, OSError):  # the parent is gone: what came is written, the .part files stay
        for w in workers:
            w.put("gone", None)
            w.join()
        os._exit(1)
    for w in workers:
        w.join()
    errors = [w.error for w in workers if w.error is not None]
    conn.send(("ok", "") if not errors else ("error", errors[0]))
    conn.close()
    os._exit(0)


# -- forking safely, and without the record's pages ---------------------------------------------


def can_fork() -> bool:
    """True when this process may fork a child that runs Python: the platform forks, this
    process runs one Python thread (libraries' idle worker threads such as BLAS's are not
    counted; they are re-made after a fork) and is not a daemon."""
    if "fork" not in mp.get_all_start_methods():
        return False
    if threading.active_count() != 1 or threading.current_thread() is not threading.main_thread():
        return False
    return not mp.current_process().daemon


_MADV_DONTFORK, _MADV_DOFORK = 10, 11  # <sys/mman.h>, Linux
_PAGE = mmap.PAGESIZE


def _page_ranges(arrays: Sequence[np.ndarray]) -> list[tuple[int, int]]:
    """(address, length) of the whole pages inside each C-contiguous array's buffer."""
    out = []
    for a in arrays:
        if not a.flags.c_contiguous or a.nbytes < 16 * _PAGE:
            continue
        start = a.ctypes.data
        lo = -(-start // _PAGE) * _PAGE
        hi = (start + a.nbytes) // _PAGE * _PAGE
        if hi > lo:
            out.append((lo, hi - lo))
    return out


@contextmanager
def not_inherited(arrays: Sequence[np.ndarray]) -> Iterator[None]:
    """Fork inside this block without ``arrays``' pages: ``madvise(MADV_DONTFORK)`` on them,
    undone after. A page a fork shares is copied at the parent's next write to it (for a large
    record, several times the cost of writing it); the child has a hole there instead, so it
    must never read them. No-op where madvise is not available."""
    ranges = _page_ranges(arrays)
    madvise = _libc_madvise() if ranges else None
    if madvise is None:
        yield
        return
    done = [r for r in ranges if madvise(r[0], r[1], _MADV_DONTFORK) == 0]
    try:
        yield
    finally:
        for addr, length in done:
            madvise(addr, length, _MADV_DOFORK)


def _libc_madvise() -> Any:
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).madvise
    except (OSError, AttributeError):
        return None
    fn.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
    fn.restype = ctypes.c_int
    return fn
