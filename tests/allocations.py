"""Counting numba's heap allocations, for the tests that kernels allocate nothing per call."""

from __future__ import annotations

from collections.abc import Callable


def allocations_grow_with_calls(repeat: Callable[..., object], args: tuple) -> tuple[int, int]:
    """(allocations of ``repeat(1, *args)``, of ``repeat(100, *args)``), from numba's runtime
    statistics; ``repeat`` is an njit function calling the kernel ``count`` times. Equal numbers
    mean the kernel allocates nothing per call (the call's own argument wrappers count once).
    A missing numba runtime module fails the test that uses this."""
    from numba.core.runtime import _nrt_python as nrt
    from numba.core.runtime import rtsys

    repeat(1, *args)  # compile

    def allocations(count: int) -> int:
        before = rtsys.get_allocation_stats().alloc
        repeat(count, *args)
        return rtsys.get_allocation_stats().alloc - before

    nrt.memsys_enable_stats()
    try:
        return allocations(1), allocations(100)
    finally:
        nrt.memsys_disable_stats()
