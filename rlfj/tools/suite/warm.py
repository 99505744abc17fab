"""What a suite's fork server does once, for the process of every case it forks: numba's CPU
target loaded (its registries, numpy's support and BLAS through scipy: about a third of a
second that each case's build would pay again) and the writer's imports warmed (mcap's
records, rerun's first conversions, the report's modules), so that every case's writer inherits
them; then the heap is frozen (``gc.freeze``), so that no case's collections walk, and so copy,
the pages it inherited. Imported for its effect (:data:`rlfj.tools.suite.pool.PRELOAD`)."""

from __future__ import annotations

import gc

from rlfj.outputs.sinks.kinds import PRELOADS


def load_numba_target() -> None:
    """Load numba's CPU target and its typing and lowering registries now (what numba does at
    the first kernel it compiles or loads from its cache)."""
    from numba.core.registry import cpu_target

    cpu_target.target_context.refresh()
    cpu_target.typing_context.refresh()


load_numba_target()
for _load in PRELOADS.values():
    _load()
# what is imported now stays: the cases' collections need not walk it (and so copy its pages);
# the collector back on (rlfj.tools.suite.nogc turned it off for the imports before this one)
gc.freeze()
gc.enable()
