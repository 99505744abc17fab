"""State layouts: one declaration of the fields of a flat float64 array (an *arena*).

A compiled controller law keeps all its arrays in one arena, so a kernel takes few arguments
(numba's dispatcher pays for every array argument of every call) and reads its fields at fixed
offsets. The layout is declared once, as an :class:`ArenaLayout` of ``(name, kind)`` fields,
kind ``"v"`` (n values), ``"m"`` (n x n, row-major) or an int (that many values), and every
use derives from it:

* Python gets views by name (:meth:`ArenaLayout.views`), offsets and sizes;
* compiled code gets each field's offset as a polynomial in n: ``off = a n^2 + b n + c``.
  :meth:`ArenaLayout.coeffs` gives the (a, b, c) of a field as a tuple of ints; stored in a
  module-level constant, numba freezes it, and :func:`at` folds it at compile time, so a field
  read costs what a hand-written offset does;
* the recorder's groups a law feeds are named by field (the loop's gather map);
* a kernel takes an (r, c) field as :func:`mat` ``(a, offset, r, c)``, a view made without
  numba's reshape (which calls into numba's helper library each time).

The constants of a law (gains, ...) follow its fields in the same array; :meth:`size` is the
length of the fields only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numpy.typing import NDArray

from rlfj._accel.jit import kernel

F64 = NDArray[np.float64]
Kind = str | int


def _coeffs(kind: Kind) -> tuple[int, int, int]:
    if kind == "v":
        return (0, 1, 0)
    if kind == "m":
        return (1, 0, 0)
    if isinstance(kind, int) and kind > 0:
        return (0, 0, kind)
    raise ValueError(f"field kind must be 'v', 'm' or a positive int, not {kind!r}")


class ArenaLayout:
    """The fields of an arena, in order (see the module docstring)."""

    def __init__(self, *fields: tuple[str, Kind]):
        names = [name for name, _ in fields]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate field names in {names}")
        self.fields: tuple[tuple[str, Kind], ...] = tuple(fields)
        self._index = {name: i for i, name in enumerate(names)}
        start = (0, 0, 0)
        self._start: list[tuple[int, int, int]] = []
        for _, kind in fields:
            self._start.append(start)
            c = _coeffs(kind)
            start = (start[0] + c[0], start[1] + c[1], start[2] + c[2])
        self._end = start

    def __contains__(self, name: object) -> bool:
        return name in self._index

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.fields)

    def kind(self, name: str) -> Kind:
        return self.fields[self._index[name]][1]

    def coeffs(self, name: str) -> tuple[int, int, int]:
        """(a, b, c) of the field's offset a n^2 + b n + c (for :func:`at` in compiled code)."""
        return self._start[self._index[name]]

    def end_coeffs(self) -> tuple[int, int, int]:
        """(a, b, c) of :meth:`size` (where a law's constants start)."""
        return self._end

    def offset(self, name: str, n: int) -> int:
        a, b, c = self.coeffs(name)
        return a * n * n + b * n + c

    def width(self, name: str, n: int) -> int:
        a, b, c = _coeffs(self.kind(name))
        return a * n * n + b * n + c

    def size(self, n: int) -> int:
        a, b, c = self._end
        return a * n * n + b * n + c

    def offsets(self, n: int) -> dict[str, int]:
        return {name: self.offset(name, n) for name in self.names}

    def views(self, arena: F64, n: int) -> dict[str, F64]:
        """Every field as a view of ``arena`` (matrices shaped (n, n))."""
        out: dict[str, F64] = {}
        for name, kind in self.fields:
            o = self.offset(name, n)
            v = arena[o : o + self.width(name, n)]
            out[name] = v.reshape(n, n) if kind == "m" else v
        return out

    def slots(self, n: int, names: Sequence[str]) -> list[tuple[int, int]]:
        """(offset, width) of each named field."""
        return [(self.offset(a, n), self.width(a, n)) for a in names]


@kernel(inline="always")
def at(c, n):  # pragma: no cover - compiled
    """The offset a n^2 + b n + c of a field whose :meth:`ArenaLayout.coeffs` are ``c``."""
    return c[0] * n * n + c[1] * n + c[2]


@intrinsic
def mat(typingctx, a, start, rows, cols):  # noqa: ARG001
    """``a[start : start + rows * cols].reshape((rows, cols))`` of a 1-D C-contiguous array,
    without the slice's clamping and reshape's checks (a call into numba's helper library
    each, tens of ns: the loop takes such views several times a sample). The caller keeps
    the block inside ``a``; nothing checks it."""
    if not (isinstance(a, types.Array) and a.ndim == 1 and a.layout == "C"):
        return None
    ret = types.Array(a.dtype, 2, "C")

    def codegen(context, builder, sig, args):
        src = context.make_array(sig.args[0])(context, builder, value=args[0])
        out = context.make_array(ret)(context, builder)
        i64 = ir.IntType(64)
        r = builder.sext(args[2], i64) if args[2].type.width < 64 else args[2]
        c = builder.sext(args[3], i64) if args[3].type.width < 64 else args[3]
        s = builder.sext(args[1], i64) if args[1].type.width < 64 else args[1]
        size = context.get_abi_sizeof(context.get_data_type(a.dtype))
        item = context.get_constant(types.intp, size)
        data = builder.gep(src.data, [s])
        context.populate_array(
            out,
            data=data,
            shape=cgutils.pack_array(builder, [r, c]),
            strides=cgutils.pack_array(builder, [builder.mul(c, item), item]),
            itemsize=item,
            meminfo=None,
        )
        return out._getvalue()

    return ret(a, start, rows, cols), codegen
