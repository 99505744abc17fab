"""The numba decorator of rlfj's per-step kernels.

The kernels of the loop (plant, kinematics, controller law, the loop body, the MCAP record
encoder) run tens of thousands of times a run on a few numbers each. They are compiled
without numba's runtime (NRT): numba then keeps no reference count on arrays, so a view or a
slice inside a kernel and an array passed in from Python cost no atomic increment and
decrement. With NRT, those counts were about 12 % of the planar demo's run time (``perf``:
``NRT_incref`` and ``NRT_decref``), more than the controller's arithmetic. Without NRT a
kernel cannot allocate or return an array: numba refuses to compile either, so "allocation
free" is checked at compile time as well as by the tests.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from numba import njit
from numba.core.cpu import CPUTargetOptions

#: numba's own (underscored) option; a numba without it compiles the kernels with its runtime
NO_RUNTIME: dict[str, Any] = {"_nrt": False} if hasattr(CPUTargetOptions, "_nrt") else {}


def kernel(fn: Callable[..., Any] | None = None, **options: Any) -> Any:
    """``njit(cache=True, nogil=True, _nrt=False, **options)``, bare or with options."""
    decorate = njit(**{"cache": True, "nogil": True, **NO_RUNTIME, **options})
    return decorate if fn is None else decorate(fn)
