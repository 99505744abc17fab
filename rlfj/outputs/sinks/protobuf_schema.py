"""Protobuf schemas for the MCAP log, made at run time from a :class:`~rlfj.loop.record.Layout`.

Every signal channel carries one message type whose fields are all ``double``: field 1 is
``t`` (simulation time [s]), fields 2.. are the scalar columns of the channel's groups, one field
each (``theta_j1``, ``e_x``, ``A_x_y``, ``e_norm``), so Foxglove plots each as its own line.

Because every field is a ``double`` and the writer always writes every field (explicit zeros
included, which proto3 parsers accept), the wire format of such a message is fixed: per field a
varint tag ``(number << 3) | 1`` (1 byte for numbers < 16, 2 below 2048) and 8 little-endian bytes.
:class:`FixedCodec` exploits that to encode and decode thousands of MCAP message records at once
with numpy instead of building one protobuf object per sample. The writer lays its records out
with :class:`~rlfj.outputs.sinks.wire.ProtoBuilder` (:func:`signal_payload`) and fills them with
the compiled :class:`~rlfj.outputs.sinks.wire.SlotEncoder`; ``FixedCodec.encode_into`` is the
readable numpy reference it is tested against, and ``FixedCodec.decode`` reads rlfj's logs.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from numpy.typing import NDArray

from rlfj.loop.record import Group, Layout
from rlfj.outputs.sinks.wire import ProtoBuilder, T, varint

PACKAGE = "rlfj.log"
MESSAGE_RECORD_HEADER = 31  # opcode u8, length u64, channel u16, sequence u32, log u64, publish u64
LOG_TIME_OFFSET = 15
PUBLISH_TIME_OFFSET = 23
SEQUENCE_OFFSET = 11

# (topic, message name, groups) of the fixed channels; groups the layout lacks are skipped.
STANDARD_CHANNELS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("/joint_states/link", "LinkJointStates", ("theta", "theta_dot", "tau_J")),
    ("/joint_states/motor", "MotorJointStates", ("phi", "phi_dot", "u")),
    ("/task/actual", "TaskActual", ("x", "x_dot", "p")),
    ("/task/desired", "TaskDesired", ("x_d", "x_d_dot", "x_d_ddot", "p_d")),
    ("/tracking_error", "TrackingError", ("e", "e_dot", "e_norm", "sigma_min")),
    ("/torque_loop", "TorqueLoop", ("T", "T_d", "E", "s")),
    (
        "/controller_state",
        "ControllerState",
        ("w", "f", "A", "B", "w_norm", "f_norm", "A_norm", "B_norm"),
    ),
)
SIGNALS_PREFIX = "/signals/"  # one channel per group the standard channels do not cover


def identifier(text: str) -> str:
    """A protobuf identifier for ``text`` (non-word characters become ``_``)."""
    out = re.sub(r"[^A-Za-z0-9_]", "_", text)
    if not out or out[0].isdigit():
        out = "_" + out
    return out


def field_names(groups: Sequence[Group]) -> list[str]:
    """``t`` then one unique field name per column: ``theta_j1``, ``A_x_y``, ``e_norm``."""
    names = ["t"]
    seen = {"t"}
    for g in groups:
        for col in g.columns:
            base = identifier(col.replace(".", "_"))
            name, k = base, 2
            # proto3 also rejects names whose JSON names collide (a_b vs aB)
            while name.lower().replace("_", "") in seen:
                name, k = f"{base}_{k}", k + 1
            seen.add(name.lower().replace("_", ""))
            names.append(name)
    return names


@dataclass(frozen=True)
class ChannelSpec:
    """One signal channel: its topic, message type, groups and column names (in field order)."""

    topic: str
    message: str  # fully qualified message name
    groups: tuple[Group, ...]

    @property
    def columns(self) -> list[str]:
        return [c for g in self.groups for c in g.columns]

    @cached_property
    def fields(self) -> list[str]:
        return field_names(self.groups)

    def file_descriptor(self) -> descriptor_pb2.FileDescriptorProto:
        return all_double_file(self.message, self.fields)

    def channel_metadata(self) -> dict[str, str]:
        return {"rlfj.columns": json.dumps(self.columns), "rlfj.fields": "t,columns"}


def plan_channels(layout: Layout) -> list[ChannelSpec]:
    """The signal channels for ``layout``: the standard ones, then ``/signals/<group>``."""
    present = {g.name: g for g in layout.groups}
    used: set[str] = set()
    specs: list[ChannelSpec] = []
    for topic, name, group_names in STANDARD_CHANNELS:
        groups = tuple(present[g] for g in group_names if g in present)
        if groups:
            specs.append(ChannelSpec(topic, f"{PACKAGE}.{name}", groups))
            used.update(g.name for g in groups)
    for g in layout.groups:
        if g.name not in used:
            ident = identifier(g.name)
            specs.append(ChannelSpec(SIGNALS_PREFIX + g.name, f"{PACKAGE}.Signal_{ident}", (g,)))
    return specs


def all_double_file(full_name: str, fields: Sequence[str]) -> descriptor_pb2.FileDescriptorProto:
    package, _, short = full_name.rpartition(".")
    fdp = descriptor_pb2.FileDescriptorProto(
        name=full_name.replace(".", "/") + ".proto", package=package, syntax="proto3"
    )
    msg = fdp.message_type.add(name=short)
    for number, fname in enumerate(fields, start=1):
        msg.field.add(
            name=fname,
            number=number,
            type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
            label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL,
        )
    return fdp


def event_file() -> descriptor_pb2.FileDescriptorProto:
    """``rlfj.log.Event {double t; string kind; string name; string detail}``."""
    fdp = descriptor_pb2.FileDescriptorProto(
        name="rlfj/log/Event.proto", package=PACKAGE, syntax="proto3"
    )
    msg = fdp.message_type.add(name="Event")
    fdt = descriptor_pb2.FieldDescriptorProto
    msg.field.add(name="t", number=1, type=fdt.TYPE_DOUBLE, label=fdt.LABEL_OPTIONAL)
    for number, fname in enumerate(("kind", "name", "detail"), start=2):
        msg.field.add(name=fname, number=number, type=fdt.TYPE_STRING, label=fdt.LABEL_OPTIONAL)
    return fdp


EVENT_MESSAGE = f"{PACKAGE}.Event"


def descriptor_set(*files: descriptor_pb2.FileDescriptorProto) -> bytes:
    return descriptor_pb2.FileDescriptorSet(file=list(files)).SerializeToString()


def message_class(schema_data: bytes, full_name: str) -> Any:
    """The message class named ``full_name`` from a serialized FileDescriptorSet (own pool)."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    # add files in dependency order
    added: set[str] = set()
    while pending:
        progress = False
        for f in list(pending):
            if all(d in added for d in f.dependency):
                pool.Add(f)
                added.add(f.name)
                pending.remove(f)
                progress = True
        if not progress:
            for f in pending:  # let the pool report the missing dependency
                pool.Add(f)
            break
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(full_name))


class FixedCodec:
    """Vectorised encode/decode of MCAP message records of an all-``double`` message.

    A record is ``[31-byte MCAP message header][tag, 8 bytes] * n_fields``; ``template`` holds the
    constant bytes (opcode, record length, channel id and the tags), ``value_offsets`` the byte
    offset of each double inside the record.
    """

    def __init__(self, n_fields: int, channel_id: int):
        self.n_fields = n_fields
        self.channel_id = channel_id
        payload = bytearray()
        offsets: list[int] = []
        tag_lengths: list[int] = []
        for number in range(1, n_fields + 1):
            tag = varint((number << 3) | 1)
            payload += tag
            offsets.append(MESSAGE_RECORD_HEADER + len(payload))
            tag_lengths.append(len(tag))
            payload += bytes(8)
        self.payload_size = len(payload)
        self.record_size = MESSAGE_RECORD_HEADER + self.payload_size
        header = bytearray(MESSAGE_RECORD_HEADER)
        header[0] = 0x05
        header[1:9] = (self.record_size - 9).to_bytes(8, "little")
        header[9:11] = channel_id.to_bytes(2, "little")
        self.template = np.frombuffer(bytes(header) + bytes(payload), dtype=np.uint8)
        self.value_offsets = np.array(offsets, dtype=np.int64)
        # bytes that must match the template when decoding: everything but seq/times/values
        constant = np.ones(self.record_size, dtype=bool)
        constant[SEQUENCE_OFFSET:MESSAGE_RECORD_HEADER] = False
        for off in offsets:
            constant[off : off + 8] = False
        self.constant_positions = np.flatnonzero(constant)
        # runs of fields with the same stride (tag length), for strided writes
        self.runs: list[tuple[int, int, int, int]] = []  # (first field, stop, offset, stride)
        start = 0
        for i in range(1, n_fields + 1):
            if i == n_fields or tag_lengths[i] != tag_lengths[start]:
                self.runs.append((start, i, offsets[start], tag_lengths[start] + 8))
                start = i

    def encode_into(
        self,
        rows: NDArray[np.uint8],
        offset: int,
        values: Sequence[NDArray[np.float64]],
        t_ns: NDArray[np.uint64],
        sequence: NDArray[np.uint32],
    ) -> None:
        """Write the records into ``rows[:, offset:offset+record_size]`` (template pre-filled).

        ``values`` are 2-D (N, k) blocks whose columns, concatenated, are the fields in order.
        """
        n, stride = rows.shape
        buf = rows.data if rows.flags.c_contiguous else None
        if buf is None:
            raise ValueError("rows must be C-contiguous")

        def view(byte_offset: int, dtype: str, shape: tuple[int, ...], strides: tuple[int, ...]):
            return np.ndarray(shape, dtype=dtype, buffer=buf, offset=byte_offset, strides=strides)

        view(offset + SEQUENCE_OFFSET, "<u4", (n,), (stride,))[:] = sequence
        view(offset + LOG_TIME_OFFSET, "<u8", (n,), (stride,))[:] = t_ns
        view(offset + PUBLISH_TIME_OFFSET, "<u8", (n,), (stride,))[:] = t_ns
        # map each field to (block, column)
        block_of: list[tuple[int, int]] = []
        for b, block in enumerate(values):
            block_of.extend((b, c) for c in range(block.shape[1]))
        if len(block_of) != self.n_fields:
            raise ValueError(f"expected {self.n_fields} fields, got {len(block_of)}")
        for first, stop, off, fstride in self.runs:
            i = first
            while i < stop:  # split a run where it crosses a block boundary
                b, c = block_of[i]
                k = min(stop - i, values[b].shape[1] - c)
                dst = view(offset + off + (i - first) * fstride, "<f8", (n, k), (stride, fstride))
                dst[...] = values[b][:, c : c + k]
                i += k

    def decode(
        self, chunk: NDArray[np.uint8], offsets: NDArray[np.int64]
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Decode the records at ``offsets`` of ``chunk``: (values (n, n_fields), ok (n,)).

        Rows that do not match the fixed layout (``ok`` False) must be decoded another way.
        """
        n = len(offsets)
        out = np.full((n, self.n_fields), np.nan)
        ok = (offsets >= 0) & (offsets + self.record_size <= len(chunk))
        if not ok.any() or len(chunk) < 8:
            return out, ok
        good = offsets[ok]
        const = chunk[good[:, None] + self.constant_positions[None, :]]
        match = (const == self.template[self.constant_positions][None, :]).all(axis=1)
        ok[np.flatnonzero(ok)[~match]] = False
        good = offsets[ok]
        # a float64 view starting at every byte (stride 1): one gather per value, no byte copies
        at_byte = np.ndarray((len(chunk) - 7,), dtype="<f8", buffer=chunk, strides=(1,))
        out[ok] = at_byte[good[:, None] + self.value_offsets[None, :]]
        return out, ok


# -- the Foxglove profile's fixed-layout payloads (see rlfj.outputs.sinks.wire) -----------------


def signal_payload(columns: Sequence[int]) -> ProtoBuilder:
    """An rlfj all-double signal message: ``t`` (field 1) then one field per layout column."""
    b = ProtoBuilder().double(1, T)
    for number, c in enumerate(columns, start=2):
        b.double(number, c)
    return b


def joint_states_payload(
    joints: Sequence[str], position: Sequence[int], velocity: Sequence[int], effort: Sequence[int]
) -> ProtoBuilder:
    """A ``foxglove.JointStates`` stamped with the sample time: per joint a ``foxglove.JointState``
    {name = 1, position = 2, velocity = 3, effort = 5} from those layout columns."""
    b = ProtoBuilder().stamp(1)
    for name, p, v, e in zip(joints, position, velocity, effort, strict=True):
        b.message(2, ProtoBuilder().string(1, name).double(2, p).double(3, v).double(5, e))
    return b


def frame_transforms_payload(frames: Sequence[tuple[str, str]]) -> ProtoBuilder:
    """A ``foxglove.FrameTransforms`` of ``frames`` (parent, child), each stamped with the sample
    time; transform ``i`` is layout columns ``7 i .. 7 i + 6`` (x y z, quaternion x y z w)."""
    b = ProtoBuilder()
    for i, (parent, child) in enumerate(frames):
        v = ProtoBuilder().double(1, 7 * i).double(2, 7 * i + 1).double(3, 7 * i + 2)
        q = ProtoBuilder()
        for k in range(4):
            q.double(k + 1, 7 * i + 3 + k)
        tr = ProtoBuilder().stamp(1).string(2, parent).string(3, child)
        b.message(1, tr.message(4, v).message(5, q))
    return b
