"""The local pool's fork server: the process every local case is forked from, which imports the
simulator once (:data:`PRELOAD`, then :mod:`rlfj.tools.suite.warm`).

:func:`start` launches it and returns at once; it imports while the caller goes on. `rlfj suite`
calls it first, so that the server's imports (about a second and a half) overlap the command's
own (the schema) and the loading of the scenarios; :class:`rlfj.tools.suite.LocalExecutor`
uses the same server (multiprocessing keeps one per process). This module imports only the
standard library."""

from __future__ import annotations

import multiprocessing as mp
from multiprocessing.context import ForkServerContext

__all__ = ["PRELOAD", "context", "start"]

#: imported once by the fork server, so that each case's process starts warm: the simulator,
#: numba's target and what every case's writer imports (rlfj.tools.suite.warm)
PRELOAD = (
    "rlfj.tools.suite.nogc",  # (the collector off until warm, last, has frozen the heap)
    "rlfj.runner",
    "rlfj.outputs.report",
    "rlfj.outputs.sinks.decimate",
    "rlfj.controllers.colbaugh_gallegos",
    "rlfj.tools.suite.warm",
)


def context() -> ForkServerContext:
    """multiprocessing's fork-server context, its server's preload set to :data:`PRELOAD`."""
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(PRELOAD))
    return ctx


def start() -> None:
    """Start the fork server now if it is not running (it does not wait for its imports)."""
    from multiprocessing import forkserver

    context()
    forkserver.ensure_running()
