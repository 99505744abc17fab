"""Fixed-layout MCAP message records: a template of constant bytes plus typed value slots.

A message whose field set never changes between samples (rlfj's all-double signals, a
``foxglove.JointStates`` or ``sensor_msgs/msg/JointState`` of the same joints, a transform tree of
the same frames) has the same bytes in every record but for a few numbers at fixed places.
:class:`FixedRecord` holds such a record's constant bytes and those places (*slots*);
:class:`SlotEncoder` fills a whole block of samples' records (several channels side by side in
one row of bytes) with two gathers of bytes a block, which is what keeps the MCAP writer fast in
either profile.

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
    one row of bytes (``row_size``), written from a block of samples by two gathers of bytes."""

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
        # where each slot's bytes go in a row, and where they come from
        f64 = self.kinds == F64
        self._f64_columns = self.columns[f64]
        self._f64_of_t = np.flatnonzero(self._f64_columns < 0)
        self._f64_of_block = np.flatnonzero(self._f64_columns >= 0)
        self._f64_at = (self.positions[f64][:, None] + np.arange(8)).ravel()
        at: list[NDArray[np.int64]] = []
        src: list[NDArray[np.int64]] = []

        def put(dest: Any, start: int, size: int) -> None:
            dest = np.asarray(dest, dtype=np.int64)
            at.append((dest[:, None] + np.arange(size)).ravel())
            src.append(np.tile(np.arange(start, start + size), len(dest)))

        put(self.record_offsets + SEQUENCE_OFFSET, _SEQ, 4)
        put(self.record_offsets + LOG_TIME_OFFSET, _NS, 8)
        put(self.record_offsets + PUBLISH_TIME_OFFSET, _NS, 8)
        for k, start, size in (
            (CDR_SEC, _SEC4, 4),
            (CDR_NSEC, _NSEC4, 4),
            (PB_SEC, _SEC5, 5),
            (PB_NSEC, _NSEC5, 5),
        ):
            put(self.positions[self.kinds == k], start, size)
        self._stamp_at = np.concatenate(at)
        self._stamp_from = np.concatenate(src)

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
        ``first_sequence`` (mod 2**32). Two gathers a block: the float64 slots' bytes from the
        values, the stamps' from the times."""
        n = len(t)
        if rows.shape[0] != n or block.shape[0] != n or not rows.flags.c_contiguous:
            raise ValueError("rows, block and t must have the same length; rows C-contiguous")
        if n == 0:
            return
        values = np.empty((n, len(self._f64_columns)), dtype="<f8")
        values[:, self._f64_of_t] = np.asarray(t, dtype=np.float64)[:, None]
        values[:, self._f64_of_block] = block[:, self._f64_columns[self._f64_of_block]]
        rows[:, self._f64_at] = values.view(np.uint8).reshape(n, -1)
        rows[:, self._stamp_at] = _stamp_bytes(np.asarray(t_ns, dtype=np.uint64), first_sequence)[
            :, self._stamp_from
        ]


#: the bytes of a sample's stamps, side by side (:func:`_stamp_bytes`): where each starts
_SEQ, _NS, _SEC4, _NSEC4, _SEC5, _NSEC5, _STAMP_BYTES = 0, 4, 12, 16, 20, 25, 30


def _stamp_bytes(t_ns: NDArray[np.uint64], first_sequence: int) -> NDArray[np.uint8]:
    """(n, 30) bytes per sample: its sequence number (uint32), stamp [ns] (uint64), seconds
    and nanoseconds (uint32 each) and the same two as 5-byte varints, all little-endian."""
    n = len(t_ns)
    out = np.empty((n, _STAMP_BYTES), dtype=np.uint8)
    seq = (np.arange(n, dtype=np.uint64) + np.uint64(first_sequence & 0xFFFFFFFF)) & np.uint64(
        0xFFFFFFFF
    )
    sec = t_ns // np.uint64(1_000_000_000)
    nsec = t_ns - sec * np.uint64(1_000_000_000)
    out[:, _SEQ:_NS] = seq.astype("<u4").view(np.uint8).reshape(n, 4)
    out[:, _NS:_SEC4] = t_ns.astype("<u8").view(np.uint8).reshape(n, 8)
    out[:, _SEC4:_NSEC4] = (sec & np.uint64(0xFFFFFFFF)).astype("<u4").view(np.uint8).reshape(n, 4)
    out[:, _NSEC4:_SEC5] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
    shifts = np.uint64(7) * np.arange(5, dtype=np.uint64)
    more = np.array([0x80, 0x80, 0x80, 0x80, 0], dtype=np.uint64)  # continuation bits
    for start, v in ((_SEC5, sec), (_NSEC5, nsec)):
        out[:, start : start + 5] = ((v[:, None] >> shifts) & np.uint64(0x7F)) | more
    return out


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
