"""A function computed in a forked child while this process goes on (the run's loop).

The closed-loop analysis of a run (:mod:`rlfj.controllers.stability`) needs nothing the loop makes,
and
the loop needs nothing from it until the run is evaluated; most of it is Python, so a thread
would hold the interpreter lock the loop needs between its compiled stretches. A child forked
after the build has everything already (the scenario, the models, the compiled kernels): it
computes the value on the other core and sends it back pickled over a pipe, and the parent
reads it when it needs it (:meth:`Forked.result`).

Forking is only safe from a single-threaded process (:func:`can_fork`, as for the sinks'
writer process); elsewhere (a Dask worker's thread, a process with threads of its own)
:func:`start` computes the value at once, in this process. The child ignores SIGINT (a
Ctrl-C is the parent's to handle) and leaves with ``os._exit``, running no exit handlers.
"""

from __future__ import annotations

import ctypes
import mmap
import multiprocessing as mp
import os
import pickle
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

#: the environment variable that turns the forked computations off ("0")
ENV = "RLFJ_FORK_ANALYSIS"


@contextmanager
def computed_here() -> Iterator[None]:
    """Inside the block, :meth:`Forked.start` computes in this process (:data:`ENV` "0"):
    for runs that need the second core from their start (DART's link thread)."""
    old = os.environ.get(ENV)
    os.environ[ENV] = "0"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(ENV, None)
        else:
            os.environ[ENV] = old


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


class Forked:
    """``fn(*args)``, computed in a forked child (or, when that cannot be, here at once)."""

    def __init__(self) -> None:
        self._pid = 0
        self._fd = -1
        self._value: Any = None
        self._error: str | None = None
        self._done = False
        self._status: int | None = None  # how the child ended, once busy() reaped it

    @classmethod
    def start(
        cls, fn: Callable[..., Any], *args: Any, private_arrays: Sequence[np.ndarray] = ()
    ) -> Forked:
        """Start ``fn(*args)``. ``private_arrays`` (large arrays the child never reads, such
        as the run's record) are not inherited, so that the parent's writes to them cost no
        copy-on-write."""
        job = cls()
        if os.environ.get(ENV, "1") == "0" or not can_fork():
            job._finish_here(fn, args)
            return job
        try:
            r, w = os.pipe()
        except OSError:  # no file descriptors left: computed here
            job._finish_here(fn, args)
            return job
        try:
            with not_inherited(private_arrays):
                pid = os.fork()
        except OSError:  # no process or memory for a child (EAGAIN, ENOMEM): computed here
            os.close(r)
            os.close(w)
            job._finish_here(fn, args)
            return job
        if pid == 0:  # the child
            os.close(r)
            _child(w, fn, args)  # never returns
        os.close(w)
        job._pid, job._fd = pid, r
        return job

    def _finish_here(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        self._value = fn(*args)
        self._done = True

    def busy(self) -> bool:
        """Whether the child still runs (once it has ended it is reaped here, and
        :meth:`result` reads what it sent). A child whose result fills the pipe waits for
        :meth:`result` to read it: it stays busy until then."""
        if self._done or not self._pid or self._status is not None:
            return False
        try:
            pid, status = os.waitpid(self._pid, os.WNOHANG)
        except ChildProcessError:
            pid, status = self._pid, 0
        if pid == 0:
            return True
        self._status = status
        return False

    def result(self) -> Any:
        """The value (waiting for the child); a child that failed raises :class:`ChildError`
        with its traceback or how it ended."""
        if not self._done:
            data = self._read_all()
            status = self._reap()
            self._done = True
            try:
                ok, payload = pickle.loads(data)
            except Exception:  # noqa: BLE001 - nothing (or not all) was sent
                self._error = f"its process ended ({_how(status)}) before sending a result"
            else:
                if ok:
                    self._value = payload
                else:
                    self._error = payload
        if self._error is not None:
            raise ChildError(self._error)
        return self._value

    def cancel(self) -> None:
        """Stop the child (if it still runs) and reap it; :meth:`result` then raises."""
        if self._done or not self._pid:
            return
        if self._status is None:  # (not reaped yet: its pid is still its own)
            try:
                os.kill(self._pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        os.close(self._fd)
        self._reap()
        self._done = True
        self._error = "cancelled"

    def _read_all(self) -> bytes:
        chunks = []
        with os.fdopen(self._fd, "rb") as f:
            while chunk := f.read(1 << 16):
                chunks.append(chunk)
        return b"".join(chunks)

    def _reap(self) -> int:
        if self._status is not None:  # (reaped by busy())
            return self._status
        while True:
            try:
                return os.waitpid(self._pid, 0)[1]
            except InterruptedError:
                continue
            except ChildProcessError:
                return 0


class ChildError(RuntimeError):
    """What a forked computation raised (its traceback), or how its process ended."""


def _how(status: int) -> str:
    if os.WIFSIGNALED(status):
        return f"signal {os.WTERMSIG(status)}"
    return f"exit code {os.waitstatus_to_exitcode(status)}"


def _child(fd: int, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    """In the forked child: compute, send (ok, value or traceback), leave."""
    code = 0
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        try:
            msg = (True, fn(*args))
            data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        except BaseException:  # noqa: BLE001 - reported to the parent
            data = pickle.dumps((False, traceback.format_exc()))
        with os.fdopen(fd, "wb") as f:
            f.write(data)
    except BaseException:  # noqa: BLE001 - the pipe is gone: the parent has stopped
        code = 1
    finally:
        os._exit(code)
