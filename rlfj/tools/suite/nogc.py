"""Imported first by the fork server of the local pool (:data:`rlfj.tools.suite.pool.PRELOAD`)
and by the background server's preload: Python's garbage collector is off while the server
imports the simulator. Each collection during those imports walks every object made so far
(numba's, rerun's, pydantic's): measured, three full collections and 0.2–0.4 s of the server's
start, which a suite's first cases wait for. :mod:`rlfj.tools.suite.warm`, imported last,
freezes what was imported and turns the collector back on."""

from __future__ import annotations

import gc

gc.disable()
