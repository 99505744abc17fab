"""Fixed-layout MCAP message records: a template of constant bytes plus typed value slots.

A message whose field set never changes between samples (rlfj's all-double signals, a
``foxglove.JointStates`` or ``sensor_msgs/msg/JointState`` of the same joints, a transform tree of
the same frames) has the same bytes in every record but for a few numbers at fixed places.
:class:`FixedRecord` holds such a record's constant bytes and those places (*slots*);
:class:`SlotEncoder` fills a whole block of samples' records (several channels side by side in
one row of bytes) in one compiled pass, which is what keeps the MCAP writer fast in either profile.

Slots hold a float64 (a layout column, or the sample time ``t`` [s]) or the sample's stamp:
CDR ``builtin_interfaces/Time`` (``int32 sec``, ``uint32 nanosec``) or protobuf
``google.protobuf.Timestamp`` (``seconds``, ``nanos``). A protobuf varint has a variable length,
so a Timestamp's two varints are written with a fixed width of 5 bytes each: the value's 7-bit
groups with the continuation bit set on all but the last byte, the upper groups zero. That is a
valid (non-minimal) varint, which every protobuf parser reads as the same number (the tests decode
them with Google's protobuf and with mcap's readers).

:class:`ProtoBuilder` and :class:`CdrBuilder` lay out a protobuf or CDR (XCDR1 little-endian,
as ROS 2 writes it) message field by field and record where the slots are.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rlfj._accel.jit import kernel

MESSAGE_RECORD_HEADER = 31  # opcode u8, length u64, channel u16, sequence u32, log u64, publish u64
SEQUENCE_OFFSET = 11
LOG_TIME_OFFSET = 15
PUBLISH_TIME_OFFSET = 23

#: slot kinds: a float64; CDR int32 seconds / uint32 nanoseconds of the stamp; protobuf
#: 5-byte varints of the stamp's seconds / nanos
F64, CDR_SEC, CDR_NSEC, PB_SEC, PB_NSEC = 0, 1, 2, 3, 4
SLOT_SIZE = {F64: 8, CDR_SEC: 4, CDR_NSEC: 4, PB_SEC: 5, PB_NSEC: 5}
T = -1  #: slot column: the sample time t [s] (a F64 slot) or its stamp (the time kinds)


def varint(value: int) -> bytes:
    """``value`` (>= 0) as a protobuf base-128 varint."""
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


@dataclass(frozen=True)
class Slot:
    offset: int  # byte offset inside the payload (builders) or the record (FixedRecord)
    kind: int
    column: int  # layout column (F64), or T


class ProtoBuilder:
    """A protobuf message with a fixed wire layout, built field by field."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.slots: list[Slot] = []

    def double(self, number: int, column: int) -> ProtoBuilder:
        self.buf += varint((number << 3) | 1)
        self.slots.append(Slot(len(self.buf), F64, column))
        self.buf += bytes(8)
        return self

    def enum(self, number: int, value: int) -> ProtoBuilder:
        self.buf += varint(number << 3) + varint(value)
        return self

    def string(self, number: int, text: str) -> ProtoBuilder:
        data = text.encode()
        self.buf += varint((number << 3) | 2) + varint(len(data)) + data
        return self

    def message(self, number: int, sub: ProtoBuilder) -> ProtoBuilder:
        self.buf += varint((number << 3) | 2) + varint(len(sub.buf))
        base = len(self.buf)
        self.buf += sub.buf
        self.slots.extend(Slot(base + s.offset, s.kind, s.column) for s in sub.slots)
        return self

    def stamp(self, number: int) -> ProtoBuilder:
        """A ``google.protobuf.Timestamp`` of the sample's time (fixed-width varints)."""
        ts = ProtoBuilder()
        ts.buf += b"\x08"
        ts.slots.append(Slot(len(ts.buf), PB_SEC, T))
        ts.buf += bytes(5)
        ts.buf += b"\x10"
        ts.slots.append(Slot(len(ts.buf), PB_NSEC, T))
        ts.buf += bytes(5)
        return self.message(number, ts)


class CdrBuilder:
    """A CDR (XCDR1, little-endian) message with a fixed layout; alignment is counted from the
    end of the 4-byte encapsulation header, as ROS 2's serializer does."""

    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")
        self.slots: list[Slot] = []

    def _align(self, n: int) -> None:
        while (len(self.buf) - 4) % n:
            self.buf.append(0)

    def f64(self, column: int) -> CdrBuilder:
        self._align(8)
        self.slots.append(Slot(len(self.buf), F64, column))
        self.buf += bytes(8)
        return self

    def f64_const(self, value: float) -> CdrBuilder:
        self._align(8)
        self.buf += np.float64(value).astype("<f8").tobytes()
        return self

    def u32(self, value: int) -> CdrBuilder:
        self._align(4)
        self.buf += int(value).to_bytes(4, "little")
        return self

    def u8(self, value: int) -> CdrBuilder:
        self.buf.append(value & 0xFF)
        return self

    def string(self, text: str) -> CdrBuilder:
        data = text.encode() + b"\x00"
        self.u32(len(data))
        self.buf += data
        return self

    def stamp(self) -> CdrBuilder:
        """A ``builtin_interfaces/Time`` of the sample's time."""
        self._align(4)
        self.slots.append(Slot(len(self.buf), CDR_SEC, T))
        self.buf += bytes(4)
        self.slots.append(Slot(len(self.buf), CDR_NSEC, T))
        self.buf += bytes(4)
        return self

    def time(self, ns: int) -> CdrBuilder:
        """A constant ``builtin_interfaces/Time`` of ``ns`` nanoseconds."""
        sec, nsec = divmod(int(ns), 1_000_000_000)
        self.u32(sec & 0xFFFFFFFF)
        self.u32(nsec)
        return self


class FixedRecord:
    """An MCAP message record of channel ``channel_id`` whose payload is ``payload`` (a builder's
    bytes) with ``slots`` (payload offsets) to fill per sample."""

    def __init__(self, payload: bytes | bytearray, slots: Sequence[Slot], channel_id: int):
        self.channel_id = channel_id
        self.payload_size = len(payload)
        self.record_size = MESSAGE_RECORD_HEADER + len(payload)
        header = bytearray(MESSAGE_RECORD_HEADER)
        header[0] = 0x05
        header[1:9] = (self.record_size - 9).to_bytes(8, "little")
        header[9:11] = channel_id.to_bytes(2, "little")
        self.template = np.frombuffer(bytes(header) + bytes(payload), dtype=np.uint8)
        self.slots = [Slot(MESSAGE_RECORD_HEADER + s.offset, s.kind, s.column) for s in slots]

    @classmethod
    def of(cls, builder: ProtoBuilder | CdrBuilder, channel_id: int) -> FixedRecord:
        return cls(builder.buf, builder.slots, channel_id)

    @property
    def value_offsets(self) -> list[int]:
        """Payload offsets of the float64 slots, in order (the reader's ``rlfj.value_offsets``)."""
        return [s.offset - MESSAGE_RECORD_HEADER for s in self.slots if s.kind == F64]


class SlotEncoder:
    """The records of several :class:`FixedRecord` channels for each sample, side by side in
    one row of bytes (``row_size``), written from a block of samples by one compiled call."""

    def __init__(self, records: Sequence[FixedRecord]):
        self.records = list(records)
        offsets = np.cumsum([0] + [r.record_size for r in self.records])
        self.record_offsets = offsets[:-1].astype(np.int64)
        self.row_size = int(offsets[-1])
        self.template = (
            np.concatenate([r.template for r in self.records])
            if self.records
            else np.zeros(0, np.uint8)
        )
        pos, kind, col = [], [], []
        for r, off in zip(self.records, self.record_offsets.tolist(), strict=True):
            for s in r.slots:
                pos.append(off + s.offset)
                kind.append(s.kind)
                col.append(s.column)
        self.positions = np.array(pos, dtype=np.int64)
        self.kinds = np.array(kind, dtype=np.int64)
        self.columns = np.array(col, dtype=np.int64)

    def new_rows(self, n: int) -> NDArray[np.uint8]:
        rows = np.empty((n, self.row_size), dtype=np.uint8)
        rows[:] = self.template
        return rows

    def encode(
        self,
        rows: NDArray[np.uint8],
        block: NDArray[np.float64],
        t: NDArray[np.float64],
        t_ns: NDArray[np.uint64],
        first_sequence: int,
    ) -> None:
        """Fill ``rows`` (n, row_size; templates already there) from ``block`` (n, columns),
        sample times ``t`` [s] and stamps ``t_ns`` [ns]; sequence numbers count up from
        ``first_sequence`` (mod 2**32)."""
        n = len(t)
        if rows.shape[0] != n or block.shape[0] != n or not rows.flags.c_contiguous:
            raise ValueError("rows, block and t must have the same length; rows C-contiguous")
        _encode_slots(
            rows,
            np.ascontiguousarray(block, dtype=np.float64).view(np.uint64),
            np.ascontiguousarray(t, dtype=np.float64).view(np.uint64),
            np.ascontiguousarray(t_ns, dtype=np.uint64),
            first_sequence & 0xFFFFFFFF,
            self.record_offsets,
            self.positions,
            self.kinds,
            self.columns,
        )


def decode_doubles(
    chunk: NDArray[np.uint8], offsets: NDArray[np.int64], payload_size: int, value_offsets: Any
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The float64 slots of the fixed records at ``offsets`` of ``chunk``: (values, ok). A record
    whose payload is not ``payload_size`` bytes long is not ok (decode it another way)."""
    n = len(offsets)
    vo = np.asarray(value_offsets, dtype=np.int64)
    out = np.full((n, len(vo)), np.nan)
    ok = (offsets >= 0) & (offsets + MESSAGE_RECORD_HEADER + payload_size <= len(chunk))
    if not ok.any() or len(chunk) < 8:
        return out, ok
    good = offsets[ok]
    lengths = chunk[good[:, None] + np.arange(1, 9)[None, :]].copy().view("<u8")[:, 0]
    match = lengths == MESSAGE_RECORD_HEADER - 9 + payload_size
    ok[np.flatnonzero(ok)[~match]] = False
    good = offsets[ok]
    at_byte = np.ndarray((len(chunk) - 7,), dtype="<f8", buffer=chunk, strides=(1,))
    out[ok] = at_byte[good[:, None] + MESSAGE_RECORD_HEADER + vo[None, :]]
    return out, ok


@kernel
def _put(row: Any, at: int, value: Any, size: int) -> None:  # pragma: no cover - compiled
    for k in range(size):
        row[at + k] = (value >> np.uint64(8 * k)) & np.uint64(0xFF)


@kernel
def _put_varint5(row: Any, at: int, value: Any) -> None:  # pragma: no cover - compiled
    for k in range(5):
        byte = (value >> np.uint64(7 * k)) & np.uint64(0x7F)
        if k < 4:
            byte |= np.uint64(0x80)
        row[at + k] = byte


@kernel
def _encode_slots(
    rows, block, t, t_ns, seq0, records, positions, kinds, columns
):  # pragma: no cover
    """Bytes of the records' sequence numbers, times and slots (little-endian), row by row;
    ``block`` and ``t`` are the float64 values' bits."""
    billion = np.uint64(1_000_000_000)
    for r in range(rows.shape[0]):
        row = rows[r]
        seq = np.uint64((seq0 + r) & 0xFFFFFFFF)
        ns = t_ns[r]
        sec = ns // billion
        nsec = ns - sec * billion
        for off in records:
            _put(row, off + SEQUENCE_OFFSET, seq, 4)
            _put(row, off + LOG_TIME_OFFSET, ns, 8)
            _put(row, off + PUBLISH_TIME_OFFSET, ns, 8)
        for j in range(len(positions)):
            k = kinds[j]
            at = positions[j]
            if k == 0:
                c = columns[j]
                _put(row, at, t[r] if c < 0 else block[r, c], 8)
            elif k == 1:
                _put(row, at, sec, 4)
            elif k == 2:
                _put(row, at, nsec, 4)
            elif k == 3:
                _put_varint5(row, at, sec)
            else:
                _put_varint5(row, at, nsec)
