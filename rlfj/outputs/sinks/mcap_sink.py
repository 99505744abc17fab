"""The MCAP log (``run.mcap``): the canonical record of a run, readable by Foxglove and ROS 2.

Two profiles (``profile``; the user docs, docs/guide/outputs.md, list every topic):

- ``foxglove`` (default): protobuf with Foxglove's schemas. ``/joint_states/link`` and
  ``/joint_states/motor`` are ``foxglove.JointStates`` (q, q̇, τ_J; θ, θ̇, u per joint),
  ``/tf`` the URDF's parent→child tree of the moving joints and ``/tf_static`` (once) the root
  and the fixed joints as ``foxglove.FrameTransforms``, ``/events`` ``foxglove.Log`` (start,
  faults, divergence, verdict), rlfj's other signals ``rlfj.log.<Name>`` all-double messages.
- ``ros2``: CDR with ROS 2 schemas (MCAP profile ``ros2``): ``sensor_msgs/msg/JointState`` on
  ``/joint_states`` and ``/joint_states/motor``, ``tf2_msgs/msg/TFMessage`` on ``/tf`` and
  ``/tf_static``, ``rcl_interfaces/msg/Log`` on ``/rosout``, ``rlfj_msgs/msg/<Name>`` signals.

Both have ``/robot_description`` (``std_msgs/msg/String``, CDR: what Foxglove's URDF layer and
RViz read). Every message is stamped with simulation time: log_time = publish_time = stamp = t.

Each signal channel's metadata ``rlfj.columns`` lists its columns (``theta.j1``, ...) in the
order of its doubles, ``rlfj.value_offsets`` where they are (the reader decodes in bulk); each
transform channel's ``rlfj.frames`` its (parent, child) pairs. Metadata records:
``rlfj.scenario`` {yaml, sha256, name}, ``rlfj.versions``, ``rlfj.layout`` {groups, joints,
coordinates, links} (JSON values), ``rlfj.criteria`` {criteria}, ``rlfj.run``
{control_rate_hz, duration_s}, ``rlfj.mcap`` {profile}, and at finish ``rlfj.outcome``
{status, passed, summary}. The URDF is also an attachment (``application/xml``).

The file is written to ``run.mcap.part`` and renamed to its final name by :meth:`McapSink.finish`,
so a final name never holds a half-written file; :meth:`McapSink.start` removes an earlier run's
``run.mcap`` in the same folder. Messages are encoded in bulk: every per-sample message has a
fixed layout (see :mod:`rlfj.outputs.sinks.wire`), so a whole batch of samples becomes one
numpy byte array in one compiled pass; chunks (zstd) and their message indexes are assembled the
same way, bypassing mcap's per-message ``Writer.add_message`` (a Python call per message).

:meth:`McapSink.write` encodes each batch's samples into a block of ``block_rows`` records; a
full block (and at :meth:`McapSink.finish` the last one) gets its transforms and events and is
cut into chunks, on the caller's thread: a worker thread's GIL hand-offs with the loop (which
releases the GIL at every physics step) would cost more CPU than the compression it moves.
Everything the sink was given is in the file after ``finish``; memory stays bounded by a block
and a chunk.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import zstandard
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap_protobuf.schema import build_file_descriptor_set
from numpy.typing import NDArray

from rlfj.loop.record import Batch, Event, Layout, batch_matrix
from rlfj.model.urdf import read_urdf
from rlfj.outputs.sinks import ros2_schema as ros2
from rlfj.outputs.sinks.base import RunInfo, RunOutcome, Sink, remove_earlier_output
from rlfj.outputs.sinks.protobuf_schema import (
    PACKAGE,
    all_double_file,
    descriptor_set,
    field_names,
    frame_transforms_payload,
    joint_states_payload,
    plan_channels,
    signal_payload,
)
from rlfj.outputs.sinks.wire import (
    F64,
    MESSAGE_RECORD_HEADER,
    CdrBuilder,
    FixedRecord,
    ProtoBuilder,
    SlotEncoder,
    T,
)

MAGIC = b"\x89MCAP0\r\n"
LIBRARY = "rlfj"
PROFILES = ("foxglove", "ros2")
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
ROBOT_DESCRIPTION_TOPIC = "/robot_description"
EVENTS_TOPIC = "/events"  # foxglove.Log (Foxglove's Log panel)
ROSOUT_TOPIC = "/rosout"  # rcl_interfaces/msg/Log (the ROS 2 profile)
LOGGER = "rlfj"
#: the joint-state topics of each profile: (link side, motor side)
JOINT_STATE_TOPICS = {
    "foxglove": ("/joint_states/link", "/joint_states/motor"),
    "ros2": ("/joint_states", "/joint_states/motor"),
}
_JOINT_STATE_GROUPS = (("theta", "theta_dot", "tau_J"), ("phi", "phi_dot", "u"))
_MSG_HEADER = struct.Struct("<BQHIQQ")
# opcode, length, message start and end time, uncompressed size and crc, length of "zstd"
_CHUNK_HEADER = struct.Struct("<BQQQQII")
_TF_SCHEMA = build_file_descriptor_set(FrameTransforms).SerializeToString()
_LOG_SCHEMA = build_file_descriptor_set(Log).SerializeToString()
_JOINT_STATES_SCHEMA = build_file_descriptor_set(JointStates).SerializeToString()
_LEVELS = {"fault_start": "warning", "diverged": "error", "interrupted": "warning"}
_FOXGLOVE_LEVEL = {k: Log.Level.Value(k.upper()) for k in ("debug", "info", "warning", "error")}
_ROS_LEVEL = {"debug": ros2.DEBUG, "info": ros2.INFO, "warning": ros2.WARN, "error": ros2.ERROR}


@dataclass(frozen=True)
class ChannelPlan:
    """One fixed-layout signal channel of a profile: topic, schema and the payload layout."""

    topic: str
    schema_name: str
    schema_encoding: str  # "protobuf" | "ros2msg"
    schema_data: bytes
    message_encoding: str  # "protobuf" | "cdr"
    payload: ProtoBuilder | CdrBuilder

    def metadata(self, layout: Layout) -> dict[str, str]:
        """``rlfj.columns``: the layout column of each float64 slot after ``t`` (in slot order);
        ``rlfj.fields``: ``t,columns`` when the first slot is ``t``, else ``columns`` (the time
        is then the stamp); ``rlfj.value_offsets``/``rlfj.payload_size``: where the doubles are
        in the payload (what :func:`rlfj.outputs.io.read_run` decodes in bulk)."""
        names = layout.columns
        doubles = [s for s in self.payload.slots if s.kind == F64]
        has_t = bool(doubles) and doubles[0].column == T
        record = FixedRecord(self.payload.buf, self.payload.slots, 0)
        return {
            "rlfj.columns": json.dumps([names[s.column] for s in doubles if s.column != T]),
            "rlfj.fields": "t,columns" if has_t else "columns",
            "rlfj.value_offsets": json.dumps(record.value_offsets),
            "rlfj.payload_size": str(record.payload_size),
        }


def plan_channels_for(layout: Layout, profile: str = "foxglove") -> list[ChannelPlan]:
    """The signal channels of ``profile``: the two joint-state topics (``foxglove.JointStates``
    or ``sensor_msgs/msg/JointState``), then rlfj's own messages (protobuf or ROS 2)."""
    cols = layout.slices()
    joints = list(layout.joints)
    plans: list[ChannelPlan] = []
    covered: set[str] = set()
    for topic, names in zip(JOINT_STATE_TOPICS[profile], _JOINT_STATE_GROUPS, strict=True):
        if not joints or not all(
            g in cols and cols[g].stop - cols[g].start == len(joints) for g in names
        ):
            continue
        p, v, e = ([cols[g].start + j for j in range(len(joints))] for g in names)
        covered.update(names)
        if profile == "ros2":
            plans.append(
                ChannelPlan(
                    topic,
                    ros2.JOINT_STATE,
                    "ros2msg",
                    ros2.JOINT_STATE_SCHEMA.encode(),
                    "cdr",
                    ros2.joint_state_payload(joints, p, v, e),
                )
            )
        else:
            plans.append(
                ChannelPlan(
                    topic,
                    "foxglove.JointStates",
                    "protobuf",
                    _JOINT_STATES_SCHEMA,
                    "protobuf",
                    joint_states_payload(joints, p, v, e),
                )
            )
    for spec in plan_channels(layout):
        groups = [g for g in spec.groups if g.name not in covered]
        if not groups:
            continue
        columns = [c for g in groups for c in range(cols[g.name].start, cols[g.name].stop)]
        fields = spec.fields if len(groups) == len(spec.groups) else field_names(groups)
        short = spec.message.rpartition(".")[2]
        if profile == "ros2":
            plans.append(
                ChannelPlan(
                    spec.topic,
                    f"{ros2.PACKAGE}/msg/{ros2.type_name(short)}",
                    "ros2msg",
                    ros2.signal_schema(
                        ros2.field_names([c for g in groups for c in g.columns])
                    ).encode(),
                    "cdr",
                    ros2.signal_payload(columns),
                )
            )
        else:
            file = all_double_file(f"{PACKAGE}.{short}", fields)
            plans.append(
                ChannelPlan(
                    spec.topic,
                    f"{PACKAGE}.{short}",
                    "protobuf",
                    descriptor_set(file),
                    "protobuf",
                    signal_payload(columns),
                )
            )
    return plans


@dataclass(frozen=True)
class TransformTree:
    """The URDF's parent→child frames of the recorded links, split into the moving ones
    (``/tf``) and the fixed ones (``/tf_static``: fixed joints, and ``world`` → the root).

    ``dynamic``/``static`` are (parent index, child index) into the layout's links; a parent
    index of -1 is the ``world`` frame (the identity).
    """

    dynamic_frames: list[tuple[str, str]]
    dynamic: tuple[NDArray[np.int64], NDArray[np.int64]]
    static_frames: list[tuple[str, str]]
    static: tuple[NDArray[np.int64], NDArray[np.int64]]

    @classmethod
    def of(cls, info: RunInfo, layout: Layout) -> TransformTree:
        urdf = (
            info.urdf if info.urdf is not None else read_urdf(Path(info.urdf_path), info.urdf_text)
        )
        parent_joint = {j.child: j for j in urdf.joints}
        index = {name: i for i, name in enumerate(layout.links)}
        dyn: list[tuple[str, str, int, int]] = []
        sta: list[tuple[str, str, int, int]] = []
        for i, link in enumerate(layout.links):
            joint = parent_joint.get(link)
            if joint is not None and joint.parent in index:
                entry = (joint.parent, link, index[joint.parent], i)
                (sta if joint.type == "fixed" else dyn).append(entry)
            else:  # the root, or a link whose parent is not recorded: from the world frame
                entry = ("world", link, -1, i)
                (sta if joint is None or joint.type == "fixed" else dyn).append(entry)

        def split(entries: list[tuple[str, str, int, int]]) -> Any:
            frames = [(p, c) for p, c, _, _ in entries]
            pairs = (
                np.array([e[2] for e in entries], dtype=np.int64),
                np.array([e[3] for e in entries], dtype=np.int64),
            )
            return frames, pairs

        dyn_frames, dyn_pairs = split(dyn)
        sta_frames, sta_pairs = split(sta)
        return cls(dyn_frames, dyn_pairs, sta_frames, sta_pairs)

    @staticmethod
    def relative(
        poses: NDArray[np.float64], pairs: tuple[NDArray[np.int64], NDArray[np.int64]]
    ) -> NDArray[np.float64]:
        """Child-in-parent poses (M, F, 7) from world poses (M, L, 7) (xyz, quaternion xyzw):
        ``p = R_pᵀ (p_c − p_p)``, ``q = q̄_p ⊗ q_c`` (the parent's pose ``(p_p, q_p)``; the
        world frame's is the identity)."""
        parents, children = pairs
        child = poses[:, children]
        if not len(parents):
            return child
        par = poses[:, np.maximum(parents, 0)].copy()
        world = parents < 0
        par[:, world] = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
        qp = par[..., 3:] / np.linalg.norm(par[..., 3:], axis=-1, keepdims=True)
        qp_conj = qp * np.array([-1.0, -1.0, -1.0, 1.0])
        out = np.empty_like(child)
        out[..., :3] = quat_rotate(qp_conj, child[..., :3] - par[..., :3])
        out[..., 3:] = quat_mul(qp_conj, child[..., 3:])
        return out


def quat_mul(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Hamilton product of quaternions (…, 4) in xyzw order."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_rotate(q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``v`` (…, 3) rotated by the unit quaternions ``q`` (…, 4; xyzw): v + 2u×(u×v + w v)."""
    u, w = q[..., :3], q[..., 3:]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def _start_detail(info: RunInfo) -> str:
    return (
        f"robot {Path(info.urdf_path).name}, {info.duration_s:g} s at {info.control_rate_hz:g} Hz"
    )


def layout_to_json(layout: Layout) -> dict[str, str]:
    """The ``rlfj.layout`` metadata record (values JSON-encoded)."""
    groups = [
        {"name": g.name, "labels": list(g.labels), "unit": g.unit, "doc": g.doc}
        for g in layout.groups
    ]
    return {
        "groups": json.dumps(groups),
        "joints": json.dumps(list(layout.joints)),
        "coordinates": json.dumps(list(layout.coordinates)),
        "links": json.dumps(list(layout.links)),
    }


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic | np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    return repr(obj)


def to_json(obj: Any) -> str:
    return json.dumps(obj, default=_json_default, sort_keys=False)


def seconds_to_ns(t: NDArray[np.float64]) -> NDArray[np.uint64]:
    """Simulation time [s] -> MCAP timestamp [ns] (rounded, clipped at 0, non-finite -> 0)."""
    ns = np.rint(np.nan_to_num(np.asarray(t, dtype=np.float64), nan=0.0, posinf=0.0) * 1e9)
    return np.clip(ns, 0, 2**63 - 1).astype(np.uint64)


class _ChunkedFile:
    """A minimal MCAP writer whose messages arrive as pre-built record bytes, in bulk.

    Records other than messages (header, schemas, channels, metadata, attachments, chunks,
    indexes, summary, footer) are serialised with :mod:`mcap.records`; the layout of the file
    matches what ``mcap.writer.Writer`` produces (schemas and channels in the data section).
    """

    def __init__(self, stream: IO[bytes], chunk_size: int, level: int = 1):
        self._stream = stream
        self._chunk_size = chunk_size
        self._zstd = zstandard.ZstdCompressor(level=level)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._stats: dict[str, Any] = dict(message_count=0, chunk_count=0, start=None, end=0)
        self._pieces: list[Any] = []
        self._size = 0
        self._index: dict[int, list[tuple[NDArray[np.uint64], NDArray[np.int64]]]] = {}
        self._pos = 0

    # -- plain records -------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._pos += len(data)

    def _record(self, record: Any) -> int:
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        self._write(data)
        return len(data)

    def start(self, profile: str = "") -> None:
        self._write(MAGIC)
        self._record(Header(profile=profile, library=LIBRARY))

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._record(schema)
        return schema.id

    def channel(
        self,
        topic: str,
        schema_id: int,
        metadata: dict[str, str],
        message_encoding: str = "protobuf",
    ) -> int:
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=metadata,
        )
        self._channels.append(channel)
        self._counts[channel.id] = 0
        self._record(channel)
        return channel.id

    def metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._pos
        length = self._record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def attachment(self, name: str, media_type: str, data: bytes) -> None:
        offset = self._pos
        att = Attachment(create_time=0, log_time=0, name=name, media_type=media_type, data=data)
        length = self._record(att)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=length,
                create_time=0,
                log_time=0,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )

    # -- messages ------------------------------------------------------------------------------
    @property
    def chunk_room(self) -> int:
        return self._chunk_size - self._size

    def add(
        self,
        pieces: list[Any],
        nbytes: int,
        index: dict[int, tuple[NDArray[np.uint64], NDArray[np.int64]]],
    ) -> None:
        """Append message records (``pieces``: bytes-likes, ``nbytes`` in all, borrowed until the
        chunk is written or :meth:`own_pieces`); ``index`` offsets are relative to the first."""
        self._pieces.extend(pieces)
        for cid, (t_ns, offsets) in index.items():
            self._index.setdefault(cid, []).append((t_ns, offsets + self._size))
        self._size += nbytes
        if self._size >= self._chunk_size:
            self.flush_chunk()

    def own_pieces(self) -> None:
        """Copy what the open chunk still borrows (views of a caller's buffer), so that the
        caller may reuse the buffer."""
        if len(self._pieces) > 1 or any(not isinstance(p, bytes) for p in self._pieces):
            self._pieces = [b"".join(self._pieces)]

    def flush_chunk(self) -> None:
        """Close the open chunk: compress it and write it with its message indexes."""
        if not self._index:
            self._pieces, self._size = [], 0
            return
        pieces = self._pieces
        self._pieces, self._size = [], 0
        index = {}
        for cid in sorted(self._index):
            parts = self._index[cid]
            t_ns = np.concatenate([p[0] for p in parts])
            offs = np.concatenate([p[1] for p in parts])
            if len(t_ns) > 1 and (np.diff(t_ns.astype(np.int64)) < 0).any():
                order = np.lexsort((offs, t_ns))  # offsets increase: only times can be unsorted
                t_ns, offs = t_ns[order], offs[order]
            index[cid] = (t_ns, offs)
        self._index = {}
        raw = b"".join(pieces)
        self._write_chunk(self._zstd.compress(raw), len(raw), zlib.crc32(raw), index)

    def _write_chunk(
        self,
        compressed: bytes,
        size: int,
        crc: int,
        index: dict[int, tuple[NDArray[np.uint64], NDArray[np.int64]]],
    ) -> None:
        t_min, t_max, count = None, 0, 0
        for cid, (t_ns, _) in index.items():
            if len(t_ns):
                lo, hi = int(t_ns[0]), int(t_ns[-1])
                t_min = lo if t_min is None else min(t_min, lo)
                t_max = max(t_max, hi)
            count += len(t_ns)
            self._counts[cid] += len(t_ns)
        start = t_min or 0
        chunk_start = self._pos
        # the Chunk record, its data written as it is (mcap's RecordBuilder would copy it twice)
        header = _CHUNK_HEADER.pack(
            Opcode.CHUNK, _CHUNK_HEADER.size - 9 + 12 + len(compressed), start, t_max, size, crc, 4
        )  # + "zstd" + u64 length of the data
        self._write(header + b"zstd" + len(compressed).to_bytes(8, "little"))
        self._write(compressed)
        chunk_length = self._pos - chunk_start
        offsets: dict[int, int] = {}
        index_start = pos = self._pos
        parts_out = []
        for cid, (t_ns, offs) in index.items():
            entries = np.empty((len(t_ns), 2), dtype="<u8")
            entries[:, 0] = t_ns
            entries[:, 1] = offs
            body = entries.tobytes()
            rec = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 6 + len(body), cid, len(body)) + body
            offsets[cid] = pos
            pos += len(rec)
            parts_out.append(rec)
        self._write(b"".join(parts_out))
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start,
                message_end_time=t_max,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=pos - index_start,
                compression="zstd",
                compressed_size=len(compressed),
                uncompressed_size=size,
            )
        )
        st = self._stats
        st["message_count"] += count
        st["chunk_count"] += 1
        st["start"] = start if st["start"] is None else min(st["start"], start)
        st["end"] = max(st["end"], t_max)
        self._stream.flush()

    # -- end -----------------------------------------------------------------------------------
    def finish(self) -> None:
        """Flush the open chunk and write data end, summary (with offsets), footer and magic."""
        self.flush_chunk()
        self._record(DataEnd(data_section_crc=0))
        summary_start = self._pos
        builder = RecordBuilder()
        groups: list[SummaryOffset] = []

        def group(opcode: int, records: list[Any]) -> None:
            if not records:
                return
            start = builder.count
            for r in records:
                r.write(builder)
            groups.append(SummaryOffset(opcode, summary_start + start, builder.count - start))

        st = self._stats
        stats = Statistics(
            message_count=st["message_count"],
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes),
            chunk_count=st["chunk_count"],
            message_start_time=st["start"] or 0,
            message_end_time=st["end"],
            channel_message_counts=dict(self._counts),
        )
        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + builder.count
        for g in groups:
            g.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc
        )
        self._write(summary)
        self._record(Footer(summary_start, summary_offset_start, crc))
        self._write(MAGIC)
        self._stream.flush()


BLOCK_ROWS = 4096  # samples encoded before a block is cut into chunks
# fast: on these doubles level 1 is barely smaller, at a multiple of the cost; below -5 the
# files grow quickly (`make bench` measures the logging overhead)
ZSTD_LEVEL = -5


class McapSink(Sink):
    """Write ``path`` (``run.mcap``) incrementally; see the module docstring for its contents.

    ``transforms_rate_hz`` decimates the ``/tf`` messages (None: one per recorded pose).
    Samples are encoded as they arrive and written out in blocks of ``block_rows`` (see the
    module docstring); ``finish`` writes the last block.
    """

    def __init__(
        self,
        path: Path,
        transforms_rate_hz: float | None = 100.0,
        chunk_size: int = 1024 * 1024,
        zstd_level: int = ZSTD_LEVEL,
        block_rows: int = BLOCK_ROWS,
        profile: str = "foxglove",
    ):
        if profile not in PROFILES:
            raise ValueError(f"unknown MCAP profile {profile!r} (valid: {', '.join(PROFILES)})")
        self.profile = profile
        self.path = Path(path)
        self.part_path = self.path.with_name(self.path.name + ".part")
        self.transforms_rate_hz = transforms_rate_hz
        self.block_rows = max(1, block_rows)
        self._chunk_size = chunk_size
        self._zstd_level = zstd_level
        self._stream: IO[bytes] | None = None
        self._file: _ChunkedFile | None = None
        self._finished = False
        self._pending: list[tuple[float, int, bytes]] = []  # records not yet due: (t, ns, bytes)
        self._records: list[FixedRecord] = []
        self._sequences: dict[int, int] = {}
        self._last_t = 0.0
        self._sample = 0
        self._tf_sequence = 0
        self._next_tf_t = -np.inf  # next /tf slot (in periods)
        # the open block: encoded records and times of its samples, copies of its poses
        self._rows = np.empty((0, 0), dtype=np.uint8)
        self._t = np.empty(0)
        self._n = 0
        self._pose_t: list[NDArray[np.float64]] = []
        self._poses: list[NDArray[np.float64]] = []

    @classmethod
    def preload(cls) -> None:
        # the compiled record encoder, loaded (or compiled) once per process
        enc = SlotEncoder([FixedRecord.of(ProtoBuilder().stamp(1).double(2, T), 1)])
        enc.encode(enc.new_rows(1), np.zeros((1, 0)), np.zeros(1), np.zeros(1, np.uint64), 0)

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self, info: RunInfo) -> None:
        if self._file is not None:
            raise RuntimeError("McapSink.start called twice")
        layout = info.layout
        self._layout = layout
        self.path.parent.mkdir(parents=True, exist_ok=True)
        remove_earlier_output(self.path)
        self._stream = open(self.part_path, "wb")  # noqa: SIM115 - closed in finish()
        f = self._file = _ChunkedFile(self._stream, self._chunk_size, self._zstd_level)
        f.start("ros2" if self.profile == "ros2" else "")

        for plan in plan_channels_for(layout, self.profile):
            sid = f.schema(plan.schema_name, plan.schema_encoding, plan.schema_data)
            cid = f.channel(plan.topic, sid, plan.metadata(layout), plan.message_encoding)
            self._records.append(FixedRecord.of(plan.payload, cid))
        self._encoder = SlotEncoder(self._records)
        self._row_size = self._encoder.row_size
        self._log_cid = self._add_log_channel(f)
        self._tree = TransformTree.of(info, layout)
        self._tf_encoder = self._static_tf = None
        if self._tree.dynamic:
            self._tf_encoder = self._transform_channel(f, TF_TOPIC, self._tree.dynamic_frames)
        if self._tree.static:
            self._static_tf = self._transform_channel(f, TF_STATIC_TOPIC, self._tree.static_frames)
        sid = f.schema(ros2.STRING, "ros2msg", ros2.STRING_SCHEMA.encode())
        description_cid = f.channel(ROBOT_DESCRIPTION_TOPIC, sid, {}, "cdr")
        self._pending.append(
            (0.0, 0, self._record_bytes(description_cid, 0, 0, ros2.string_payload(info.urdf_text)))
        )
        self._log(0.0, "start", info.scenario_name, _start_detail(info))
        self._new_block(self.block_rows)

        f.metadata(
            "rlfj.scenario",
            {
                "yaml": info.scenario_yaml,
                "sha256": info.scenario_sha256,
                "name": info.scenario_name,
            },
        )
        f.metadata("rlfj.versions", {str(k): str(v) for k, v in info.versions.items()})
        f.metadata("rlfj.layout", layout_to_json(layout))
        f.metadata("rlfj.mcap", {"profile": self.profile})
        f.metadata("rlfj.criteria", {"criteria": to_json(info.criteria)})
        f.metadata(
            "rlfj.run",
            {
                "control_rate_hz": repr(float(info.control_rate_hz)),
                "duration_s": repr(float(info.duration_s)),
                # the rate of the logged samples (every k-th control sample)
                "log_rate_hz": repr(float(info.sample_rate_hz or info.control_rate_hz)),
            },
        )
        f.attachment(Path(info.urdf_path).name, "application/xml", info.urdf_text.encode())

    def write(self, batch: Batch) -> None:
        self._require_open()
        n = len(batch.t)
        if n:
            if self._n + n > len(self._t):
                self._write_block(final=False)
                if n > len(self._t):
                    self._new_block(n)
            self._encode_rows(batch, self._rows[self._n : self._n + n])
            self._t[self._n : self._n + n] = batch.t
            self._n += n
            self._last_t = float(batch.t[-1])
        if len(batch.pose_t):  # copies: the batch is a view of the recorder's live block
            self._pose_t.append(np.array(batch.pose_t, dtype=np.float64))
            self._poses.append(np.array(batch.poses, dtype=np.float64))
        if self._n >= self.block_rows:
            self._write_block(final=False)

    def event(self, ev: Event) -> None:
        self._require_open()
        self._log(ev.t, ev.kind, ev.name, ev.detail)

    def flush(self) -> None:
        """Write the open block, its transforms and the events so far, and close the chunk."""
        if self._finished or self._file is None:
            return
        self._write_block(final=True)
        self._file.flush_chunk()

    def finish(self, outcome: RunOutcome) -> None:
        """Write the outcome, indexes, summary and footer; rename to the final name. Idempotent."""
        if self._finished or self._file is None:
            self._finished = True
            return
        self._finished = True
        f, stream = self._file, self._stream
        assert stream is not None
        try:
            self._log(
                self._last_t,
                "verdict",
                str(outcome.status),
                "passed" if outcome.passed else "failed",
                level="info" if outcome.passed else "error",
            )
            self._write_block(final=True)
            f.flush_chunk()
            f.metadata(
                "rlfj.outcome",
                {
                    "status": str(outcome.status),
                    "passed": "true" if outcome.passed else "false",
                    "summary": to_json(outcome.summary),
                },
            )
            f.finish()
        finally:
            stream.close()
        os.replace(self.part_path, self.path)

    # -- blocks --------------------------------------------------------------------------------
    def _new_block(self, rows: int) -> None:
        """Buffers for a block of ``rows`` samples, reused for every block. The records' constant
        bytes (opcodes, lengths, channel ids, field tags) are written once, here."""
        self._rows = self._encoder.new_rows(rows)
        self._t = np.empty(rows)
        self._n = 0

    def _write_block(self, final: bool) -> None:
        """Write the open block's records with their transforms and the events up to its last
        sample (``final``: every event), in time order, cut into chunks."""
        n = self._n
        t = self._t[:n]
        pose_t = np.concatenate(self._pose_t) if self._pose_t else np.zeros(0)
        poses = np.concatenate(self._poses) if self._poses else np.zeros((0, 0, 7))
        self._pose_t, self._poses = [], []
        until = np.inf if final else (float(t[-1]) if n else -np.inf)
        extras = self._tf_records(pose_t, poses) + self._take_pending(until)
        if n or extras:
            self._append(self._rows[:n] if n else None, t, extras)
            assert self._file is not None
            self._file.own_pieces()  # the open chunk's share of the block, before its reuse
        self._n = 0

    # -- encoding ------------------------------------------------------------------------------
    def _require_open(self) -> _ChunkedFile:
        if self._file is None:
            raise RuntimeError("McapSink.start was not called")
        if self._finished:
            raise RuntimeError("McapSink is finished")
        return self._file

    def _encode_rows(self, batch: Batch, rows: NDArray[np.uint8]) -> None:
        """The records of every signal channel for each sample of ``batch``, into ``rows`` (which
        hold the records' constant bytes already)."""
        block = batch_matrix(batch, self._layout)
        self._encoder.encode(rows, block, batch.t, seconds_to_ns(batch.t), self._sample)
        self._sample += len(batch.t)

    def _transform_channel(
        self, f: _ChunkedFile, topic: str, frames: list[tuple[str, str]]
    ) -> SlotEncoder:
        """The channel of a transform message of ``frames`` (parent, child), and its encoder."""
        if self.profile == "ros2":
            sid = f.schema(ros2.TF_MESSAGE, "ros2msg", ros2.TF_MESSAGE_SCHEMA.encode())
            payload: Any = ros2.tf_payload(frames)
            encoding = "cdr"
        else:
            sid = f.schema(FrameTransforms.DESCRIPTOR.full_name, "protobuf", _TF_SCHEMA)
            payload = frame_transforms_payload(frames)
            encoding = "protobuf"
        record = FixedRecord(payload.buf, payload.slots, 0)
        meta = {
            "rlfj.frames": json.dumps([list(fr) for fr in frames]),
            "rlfj.value_offsets": json.dumps(record.value_offsets),
            "rlfj.payload_size": str(record.payload_size),
        }
        cid = f.channel(topic, sid, meta, encoding)
        return SlotEncoder([FixedRecord(payload.buf, payload.slots, cid)])

    def _tf_records(
        self, pose_t: NDArray[np.float64], poses: NDArray[np.float64]
    ) -> list[tuple[float, int, bytes]]:
        """The ``/tf`` records of the poses due at ``transforms_rate_hz`` (and, with the first
        pose, the one ``/tf_static`` record): each joint's parent→child transform, computed
        from the recorded world poses (:meth:`TransformTree.relative`)."""
        if len(pose_t) == 0:
            return []
        out: list[tuple[float, int, bytes]] = []
        if self._static_tf is not None:
            static, self._static_tf = self._static_tf, None
            rel = self._tree.relative(poses[:1], self._tree.static)
            out += self._encode_transforms(static, pose_t[:1], rel, 0)
        if self._tf_encoder is None:
            return out
        period = 1.0 / self.transforms_rate_hz if self.transforms_rate_hz else 0.0
        keep: list[int] = []
        next_t = self._next_tf_t
        for m, tp in enumerate(pose_t.tolist()):
            if period:
                # slot k of the rate grid starts at k * period; tolerate rounding of tp
                slot = tp / period + 1e-6
                if slot < next_t:
                    continue
                next_t = float(np.floor(slot)) + 1.0
            keep.append(m)
        self._next_tf_t = next_t
        if not keep:
            return out
        rel = self._tree.relative(poses[keep], self._tree.dynamic)
        out += self._encode_transforms(self._tf_encoder, pose_t[keep], rel, self._tf_sequence)
        self._tf_sequence += len(keep)
        return out

    @staticmethod
    def _encode_transforms(
        encoder: SlotEncoder, t: NDArray[np.float64], rel: NDArray[np.float64], seq: int
    ) -> list[tuple[float, int, bytes]]:
        t_ns = seconds_to_ns(t)
        rows = encoder.new_rows(len(t))
        encoder.encode(rows, rel.reshape(len(t), -1), t, t_ns, seq)
        return [
            (tp, ns, row.tobytes())
            for tp, ns, row in zip(t.tolist(), t_ns.tolist(), rows, strict=True)
        ]

    def _add_log_channel(self, f: _ChunkedFile) -> int:
        if self.profile == "ros2":
            sid = f.schema(ros2.LOG, "ros2msg", ros2.LOG_SCHEMA.encode())
            return f.channel(ROSOUT_TOPIC, sid, {}, "cdr")
        sid = f.schema(Log.DESCRIPTOR.full_name, "protobuf", _LOG_SCHEMA)
        return f.channel(EVENTS_TOPIC, sid, {}, "protobuf")

    def _log(self, t: float, kind: str, name: str, detail: str = "", level: str = "") -> None:
        """An event as a log message: ``name`` = ``rlfj/<kind>/<name>``, ``message`` =
        ``<kind> <name>[: <detail>]`` (:func:`event_from_log` reads it back)."""
        level = level or _LEVELS.get(kind, "info")
        ns = int(seconds_to_ns(np.array([t]))[0])
        logger = f"{LOGGER}/{kind}/{name}"
        text = f"{kind} {name}" + (f": {detail}" if detail else "")
        if self.profile == "ros2":
            payload = ros2.log_payload(ns, _ROS_LEVEL[level], logger, text)
        else:
            sec, nsec = divmod(ns, 1_000_000_000)
            msg = Log(level=_FOXGLOVE_LEVEL[level], message=text, name=logger)
            msg.timestamp.seconds, msg.timestamp.nanos = sec, nsec
            payload = msg.SerializeToString()
        seq = self._sequences.get(self._log_cid, 0)
        self._sequences[self._log_cid] = seq + 1
        self._pending.append((float(t), ns, self._record_bytes(self._log_cid, seq, ns, payload)))

    def _take_pending(self, until: float) -> list[tuple[float, int, bytes]]:
        take = [r for r in self._pending if r[0] <= until]
        if take:
            self._pending = [r for r in self._pending if r[0] > until]
        return sorted(take, key=lambda r: r[0])

    @staticmethod
    def _record_bytes(cid: int, seq: int, ns: int, payload: bytes) -> bytes:
        header = _MSG_HEADER.pack(
            Opcode.MESSAGE, MESSAGE_RECORD_HEADER - 9 + len(payload), cid, seq & 0xFFFFFFFF, ns, ns
        )
        return header + payload

    def _append(
        self,
        rows: NDArray[np.uint8] | None,
        t: NDArray[np.float64],
        extras: list[tuple[float, int, bytes]],
    ) -> None:
        """Interleave ``rows`` (one per sample) and ``extras`` by time; cut into chunks."""
        f = self._file
        assert f is not None
        n = 0 if rows is None else len(rows)
        extras.sort(key=lambda e: e[0])
        ext_pos: NDArray[np.int64] = np.asarray(
            np.searchsorted(t, [e[0] for e in extras], side="right") if extras else [],
            dtype=np.int64,
        )
        size = self._row_size
        start, k = 0, 0
        while start < n or k < len(extras):
            rows_here = max(1, f.chunk_room // size) if n else 0
            stop = min(n, start + rows_here)
            if stop == n:
                k_stop = len(extras)
            else:
                k_stop = int(np.searchsorted(ext_pos, stop, side="left"))
            pieces: list[Any] = []
            index: dict[int, tuple[list[Any], list[Any]]] = {}
            # byte offset of each row inside this piece: rows plus extras inserted before them
            ex = extras[k:k_stop]
            ex_pos = ext_pos[k:k_stop] - start
            ex_len = np.array([len(e[2]) for e in ex], dtype=np.int64)
            m = stop - start
            if m:
                before = np.searchsorted(ex_pos, np.arange(m), side="right")
                cum = np.concatenate([[0], np.cumsum(ex_len)])
                row_start = np.arange(m, dtype=np.int64) * size + cum[before]
                t_ns = seconds_to_ns(t[start:stop])
                for rec, off in zip(self._records, self._encoder.record_offsets, strict=True):
                    index[rec.channel_id] = ([t_ns], [row_start + int(off)])
            prev = 0
            pos = 0
            for (_, ns, record), p in zip(ex, ex_pos.tolist(), strict=True):
                if p > prev:
                    pieces.append(rows[start + prev : start + p].data)  # type: ignore[index]
                    pos += (p - prev) * size
                    prev = p
                cid = int.from_bytes(record[9:11], "little")
                ts, offs = index.setdefault(cid, ([], []))
                ts.append(np.array([ns], dtype=np.uint64))
                offs.append(np.array([pos], dtype=np.int64))
                pieces.append(record)
                pos += len(record)
            if m > prev:
                pieces.append(rows[start + prev : stop].data)  # type: ignore[index]
                pos += (m - prev) * size
            merged = {
                cid: (np.concatenate(ts).astype(np.uint64), np.concatenate(offs))
                for cid, (ts, offs) in index.items()
            }
            f.add(pieces, pos, merged)
            start, k = stop, k_stop
