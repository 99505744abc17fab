"""The numba decorator of rlfj's per-step kernels.

The kernels of the loop (plant, kinematics, controller law, the loop body, the MCAP record
encoder) run tens of thousands of times a run on a few numbers each. They are compiled
without numba's runtime (NRT): numba then keeps no reference count on arrays, so a view or a
slice inside a kernel and an array passed in from Python cost no atomic increment and
decrement. With NRT, ``perf`` showed those counts (``NRT_incref`` and ``NRT_decref``) costing
the planar demo more than the controller's arithmetic. Without NRT a
kernel cannot allocate or return an array: numba refuses to compile either, so "allocation
free" is checked at compile time as well as by the tests.

The compiled kernels are cached on disk (numba's ``cache=True``: keyed by the argument types,
numba's version and the CPU, and stale when the function's file or, here, any of rlfj's kernel
files changed: :func:`kernel_sources_stamp`), so a process loads them in well
under a second instead of compiling them for tens of seconds. numba writes the cache into
``NUMBA_CACHE_DIR`` when that is set, else into the package's ``__pycache__``, or when that
is not writable (an installed, read-only package) into the user's cache folder
(``~/.cache/numba``); when none of those is writable, rlfj's kernels use a folder of their
own in the temporary directory (:data:`FALLBACK_CACHE_DIR`), so that importing rlfj never
fails for want of a cache.
``rlfj warmup`` (:mod:`rlfj.tools.warmup`) fills the cache ahead (``make`` runs it after
installing); after a bare ``pip install`` the first run compiles what it uses, and says so on
stderr (:func:`compile_notice`: that it compiles, a progress line, how long it took).
"""

from __future__ import annotations

import functools
import os
import re
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import IO, Any

import llvmlite
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import caching
from numba.core.cpu import CPUTargetOptions
from numba.extending import intrinsic

#: numba's own (underscored) option; a numba without it compiles the kernels with its runtime
NO_RUNTIME: dict[str, Any] = {"_nrt": False} if hasattr(CPUTargetOptions, "_nrt") else {}


#: the cache folder of rlfj's kernels when numba finds no writable one of its own
FALLBACK_CACHE_DIR = os.path.join(tempfile.gettempdir(), f"rlfj-numba-cache-{os.getuid()}")


class _FallbackLocator(caching.UserWideCacheLocator):
    """numba's user-wide locator, rooted at :data:`FALLBACK_CACHE_DIR`."""

    def __init__(self, py_func: Any, py_file: str) -> None:
        super().__init__(py_func, py_file)
        self._cache_path = os.path.join(
            FALLBACK_CACHE_DIR, self.get_suitable_cache_subpath(py_file)
        )


class _CacheImpl(caching.CompileResultCacheImpl):
    _locator_classes = [*caching.CompileResultCacheImpl._locator_classes, _FallbackLocator]


class _FunctionCache(caching.FunctionCache):
    """numba's function cache, with :class:`_FallbackLocator` after numba's own locators, and
    stale when any of rlfj's kernel sources changed (:func:`kernel_sources_stamp`), not only
    the function's own file: numba compiles a kernel's callees (the kinematics, the small
    solver, DART's native calls, ...) into it, so an edit of one of those must recompile its
    callers too. Stale as well under another numpy or llvmlite than the one it was compiled
    with (:data:`DEPENDENCY_VERSIONS`; numba's index is keyed on numba's version alone, and
    numba types and lowers numpy's operations by numpy's version): a cache filled in another
    environment (``pip install -e .``'s build environment) is then unused, never wrong."""

    _impl_class = _CacheImpl

    def __init__(self, py_func: Any) -> None:
        super().__init__(py_func)
        own = (self._impl.locator.get_source_stamp(), DEPENDENCY_VERSIONS)
        stamp = (own, kernel_sources_stamp())
        self._cache_file = caching.IndexDataCacheFile(
            cache_path=self._cache_path,
            filename_base=self._impl.filename_base,
            source_stamp=stamp,
        )


#: the versions a compiled kernel depends on beside numba's own (which numba's index keys on)
DEPENDENCY_VERSIONS = (("numpy", np.__version__), ("llvmlite", llvmlite.__version__))


def sources_stamp(root: str) -> tuple[tuple[str, float, int], ...]:
    """(path, mtime, size) of every Python file under ``root`` that defines kernels (a line
    that starts with ``@kernel`` or ``@intrinsic``), in path order."""
    out = []
    for folder, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for name in sorted(files):
            if not name.endswith(".py"):
                continue
            path = os.path.join(folder, name)
            try:
                with open(path, encoding="utf-8") as f:
                    text = f.read()
                st = os.stat(path)
            except (OSError, UnicodeDecodeError):
                continue
            if re.search(r"^@(kernel|intrinsic)\b", text, re.M):
                out.append((os.path.relpath(path, root), st.st_mtime, st.st_size))
    return tuple(out)


@functools.cache
def kernel_sources_stamp() -> tuple[tuple[str, float, int], ...]:
    """:func:`sources_stamp` of the rlfj package, every subpackage's kernels (once per
    process)."""
    return sources_stamp(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _cached(dispatcher: Any) -> Any:
    dispatcher._cache = _FunctionCache(dispatcher.py_func)  # numba's enable_caching, ours
    return dispatcher


def kernel(fn: Callable[..., Any] | None = None, *, runtime: bool = False, **options: Any) -> Any:
    """``njit(cache=True, nogil=True, _nrt=False, **options)``, bare or with options (the
    cache in the first writable folder, see the module's docstring). ``runtime=True`` keeps
    numba's runtime, for a function that returns arrays (called once, not per step)."""
    decorate = njit(**{"nogil": True, **({} if runtime else NO_RUNTIME), **options})

    def wrap(f: Callable[..., Any]) -> Any:
        return _cached(decorate(f))

    return wrap if fn is None else wrap(fn)


def cache_location(dispatcher: Any) -> str:
    """The folder numba caches a kernel in (the CLI asks for the task kinematics', which every
    run calls: :func:`rlfj.model.kinematics_kernels.task_eval`)."""
    return str(dispatcher._cache._cache_path)


def cache_is_cold(dispatcher: Any) -> bool:
    """Whether numba has cached nothing yet for a kernel (the CLI asks for the task kinematics
    that every run calls): a run would compile rlfj's kernels first."""
    return not os.path.exists(dispatcher._cache._cache_file._index_path)


# -- saying that the kernels compile ---------------------------------------------------------------


class _CompileNotice:
    """A listener of numba's ``numba:compile`` event (broadcast for a kernel that is not in the
    cache, not for a cache load): the first one says that rlfj compiles, then a progress line
    (rewritten in place on a terminal; elsewhere the first kernel's and then a line every
    :attr:`EVERY_S` seconds), and
    :meth:`close` how long it took. Only in the process that installed it (a forked writer's
    compiles are its own)."""

    EVERY_S = 10.0

    def __init__(self, stream: IO[str]) -> None:
        self.stream = stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.pid = os.getpid()
        self.count = 0  # kernels compiled (a kernel's callees count too)
        self.depth = 0
        self.t0: float | None = None
        self.last = 0.0
        self.lock = threading.Lock()
        self.where: str | None = None  # the cache folder of the first kernel compiled

    def _say(self, text: str, end: str = "\n") -> None:
        try:
            self.stream.write(text + end)
            self.stream.flush()
        except (OSError, ValueError):
            pass

    def on_start(self, event: Any) -> None:
        if os.getpid() != self.pid:
            return
        with self.lock:
            now = time.perf_counter()
            if self.t0 is None:
                self.t0 = self.last = now
                self._say(
                    "rlfj: compiling numba kernels into the cache (the first run after an "
                    "install or an upgrade; later runs load them; `rlfj warmup` compiles "
                    "them ahead)"
                )
            self.count += 1
            self.depth += 1
            dispatcher = event.data.get("dispatcher")
            if self.where is None and hasattr(getattr(dispatcher, "_cache", None), "_cache_path"):
                self.where = cache_location(dispatcher)
            name = getattr(getattr(dispatcher, "py_func", None), "__name__", "?")
            line = f"rlfj: compiling kernel {self.count} ({name}), {now - self.t0:.0f} s"
            if self.tty:
                self._say("\r\033[K" + line, end="")
            elif self.count == 1 or now - self.last >= self.EVERY_S:
                self.last = now
                self._say(line)

    def on_end(self, event: Any) -> None:  # noqa: ARG002
        if os.getpid() == self.pid:
            with self.lock:
                self.depth -= 1

    def close(self) -> None:
        if self.t0 is None or os.getpid() != self.pid:
            return
        took = time.perf_counter() - self.t0
        n = self.count
        self._say(
            ("\r\033[K" if self.tty else "")
            + f"rlfj: compiled {n} kernel{'s' if n != 1 else ''} in {took:.1f} s"
            + (f" (cached in {self.where})" if self.where else "")
        )


@contextmanager
def compile_notice(stream: IO[str] | None = None) -> Iterator[_CompileNotice]:
    """Within it, rlfj's kernels that compile (a cold cache: a fresh install, another numba,
    an edited kernel) are announced on ``stream`` (default stderr): that they compile, a
    progress line, and at the end how long it took. Silent when everything loads from the
    cache."""
    from numba.core import event as numba_event

    notice = _CompileNotice(sys.stderr if stream is None else stream)

    class _Listener(numba_event.Listener):
        def on_start(self, event: Any) -> None:
            notice.on_start(event)

        def on_end(self, event: Any) -> None:
            notice.on_end(event)

    listener = _Listener()
    numba_event.register("numba:compile", listener)
    try:
        yield notice
    finally:
        numba_event.unregister("numba:compile", listener)
        notice.close()


# -- prefetching the rows of a strided pass ------------------------------------------------------


@intrinsic
def _prefetch(typingctx: Any, address: Any) -> Any:
    """LLVM's ``prefetch`` (a read, kept in every cache level) of the byte at ``address``: a
    hint, never a fault, whatever the address."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = builder.module.declare_intrinsic("llvm.prefetch", [i8p], fnty=fnty)
        builder.call(fn, [builder.inttoptr(args[0], i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return types.void(types.int64), codegen


#: rows ahead of a pass that :func:`prefetch_ahead` asks for (a row of the record is a
#: couple of kilobytes: each row a cache miss the hardware does not see coming)
PREFETCH_ROWS = 16


@kernel
def prefetch_ahead(a, k):  # pragma: no cover - compiled
    """The cache lines of row ``k`` + :data:`PREFETCH_ROWS` of the 2-D array ``a`` (its first
    and last element's) asked for ahead of a pass that reads ``a`` row by row. A pass over a
    few columns of the record reads each row's columns in an inner loop: the CPU's stride
    prefetcher, which follows one load's address, misses every row (the bound pass of a 5 s
    7-DOF run took 3.5 ms on such views, 0.5 ms on contiguous copies)."""
    r = k + PREFETCH_ROWS
    if r < a.shape[0] and a.shape[1] > 0:
        row = a.ctypes.data + r * a.strides[0]
        _prefetch(row)
        _prefetch(row + (a.shape[1] - 1) * a.strides[1])
