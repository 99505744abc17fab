"""The MCAP log (``run.mcap``): the canonical record of a run, readable by Foxglove and rerun.

Channels (message encoding ``protobuf``, schemas are FileDescriptorSets generated from the run's
:class:`~rlfj.loop.record.Layout`, all stamped with simulation time: log_time = publish_time = t in ns):

=========================  ===========================  =========================================
topic                      message                      fields (besides ``double t``)
=========================  ===========================  =========================================
``/joint_states/link``     ``rlfj.log.LinkJointStates``   θ, θ̇, τ_J per joint: ``theta_j1``,
                                                        ``theta_dot_j1``, ``tau_J_j1``
``/joint_states/motor``    ``rlfj.log.MotorJointStates``  φ, φ̇, u per joint: ``phi_j1``, ...
``/task/actual``           ``rlfj.log.TaskActual``        x, ẋ per coordinate, p (world xyz)
``/task/desired``          ``rlfj.log.TaskDesired``       x_d, ẋ_d, ẍ_d, p_d
``/tracking_error``        ``rlfj.log.TrackingError``     e, ė, ‖e‖ (``e_norm``), ``sigma_min``
``/torque_loop``           ``rlfj.log.TorqueLoop``        T, T_d, E, s per joint
``/controller_state``      ``rlfj.log.ControllerState``   w, f, A, B (``A_x_y``) and their norms
``/signals/<group>``       ``rlfj.log.Signal_<group>``    any other group of the layout (faults'
                                                        measured signals, controller diagnostics)
``/events``                ``rlfj.log.Event``             t, kind, name, detail
``/tf``                    ``foxglove.FrameTransforms``   world -> link pose of every recorded link
=========================  ===========================  =========================================

Each signal channel's metadata ``rlfj.columns`` lists its columns (``theta.j1``, ...) in field
order. Metadata records: ``rlfj.scenario`` {yaml, sha256, name}, ``rlfj.versions``,
``rlfj.layout`` {groups, joints, coordinates, links} (JSON values), ``rlfj.verdicts.criteria`` {criteria},
``rlfj.run`` {control_rate_hz, duration_s}, and at finish ``rlfj.verdicts.outcome`` {status, passed,
summary}. The URDF is an attachment (``application/xml``).

The file is written to ``run.mcap.part`` and renamed to its final name by :meth:`McapSink.finish`,
so a final name never holds a half-written file; :meth:`McapSink.start` removes an earlier run's
``run.mcap`` in the same folder. Messages are encoded in bulk: the fixed wire
format of the all-double messages (see :mod:`rlfj.outputs.sinks.protobuf_schema`) lets a whole batch of
samples become one numpy byte array; chunks (zstd) and their message indexes are assembled the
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
from pathlib import Path
from typing import IO, Any

import numpy as np
import zstandard
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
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
from rlfj.outputs.sinks.base import RunInfo, RunOutcome, Sink, remove_earlier_output
from rlfj.outputs.sinks.protobuf_schema import (
    EVENT_MESSAGE,
    MESSAGE_RECORD_HEADER,
    FixedCodec,
    RowEncoder,
    descriptor_set,
    event_file,
    message_class,
    plan_channels,
    varint,
)

MAGIC = b"\x89MCAP0\r\n"
PROFILE = ""
LIBRARY = "rlfj"
TF_TOPIC = "/tf"
EVENTS_TOPIC = "/events"
_MSG_HEADER = struct.Struct("<BQHIQQ")
# opcode, length, message start and end time, uncompressed size and crc, length of "zstd"
_CHUNK_HEADER = struct.Struct("<BQQQQII")


def _string_field(number: int, text: str) -> bytes:
    data = text.encode()
    return varint((number << 3) | 2) + varint(len(data)) + data


def _tf_body() -> tuple[NDArray[np.uint8], list[int]]:
    """Bytes of ``translation = 4`` (Vector3 x,y,z) and ``rotation = 5`` (Quaternion x,y,z,w)."""
    body = bytearray(b"\x22\x1b")  # field 4, length 27
    offsets = []
    for number in (1, 2, 3):
        body.append((number << 3) | 1)
        offsets.append(len(body))
        body += bytes(8)
    body += b"\x2a\x24"  # field 5, length 36
    for number in (1, 2, 3, 4):
        body.append((number << 3) | 1)
        offsets.append(len(body))
        body += bytes(8)
    return np.frombuffer(bytes(body), dtype=np.uint8), offsets


_TF_BODY, _TF_VALUE_OFFSETS = _tf_body()
_ONE_SAMPLE = (np.zeros(1), np.zeros(1, np.uint64))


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

    def start(self) -> None:
        self._write(MAGIC)
        self._record(Header(profile=PROFILE, library=LIBRARY))

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._record(schema)
        return schema.id

    def channel(self, topic: str, schema_id: int, metadata: dict[str, str]) -> int:
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding="protobuf",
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
    ):
        self.path = Path(path)
        self.part_path = self.path.with_name(self.path.name + ".part")
        self.transforms_rate_hz = transforms_rate_hz
        self.block_rows = max(1, block_rows)
        self._chunk_size = chunk_size
        self._zstd_level = zstd_level
        self._stream: IO[bytes] | None = None
        self._file: _ChunkedFile | None = None
        self._finished = False
        self._pending_events: list[Event] = []
        self._sample = 0
        self._tf_sequence = 0
        self._event_sequence = 0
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
        RowEncoder([FixedCodec(1, 1)], [0], [[]]).encode(
            np.zeros((1, MESSAGE_RECORD_HEADER + 9), np.uint8), np.zeros((1, 0)), *_ONE_SAMPLE, 0
        )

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
        f.start()

        self._specs = plan_channels(layout)
        self._codecs: list[FixedCodec] = []
        for spec in self._specs:
            sid = f.schema(spec.message, "protobuf", descriptor_set(spec.file_descriptor()))
            cid = f.channel(spec.topic, sid, spec.channel_metadata())
            self._codecs.append(FixedCodec(len(spec.fields), cid))
        event_schema = descriptor_set(event_file())
        self._event_cls = message_class(event_schema, EVENT_MESSAGE)
        self._event_cid = f.channel(
            EVENTS_TOPIC, f.schema(EVENT_MESSAGE, "protobuf", event_schema), {}
        )
        tf_schema = build_file_descriptor_set(FrameTransforms).SerializeToString()
        tf_sid = f.schema(FrameTransforms.DESCRIPTOR.full_name, "protobuf", tf_schema)
        self._tf_cid = f.channel(TF_TOPIC, tf_sid, {}) if layout.links else 0
        self._tf_link_fields = [
            _string_field(2, "world") + _string_field(3, link) for link in layout.links
        ]

        # per-sample row: the records of every signal channel, side by side
        self._row_offsets = np.cumsum([0] + [c.record_size for c in self._codecs])
        self._row_size = int(self._row_offsets[-1])
        self._row_template = np.concatenate([c.template for c in self._codecs])
        cols = layout.slices()
        columns = [
            [c for g in spec.groups for c in range(cols[g.name].start, cols[g.name].stop)]
            for spec in self._specs
        ]
        self._encoder = RowEncoder(self._codecs, self._row_offsets, columns)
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
        f.metadata("rlfj.verdicts.criteria", {"criteria": to_json(info.criteria)})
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
        if len(batch.pose_t):  # copies: the batch is a view of the recorder's live block
            self._pose_t.append(np.array(batch.pose_t, dtype=np.float64))
            self._poses.append(np.array(batch.poses, dtype=np.float64))
        if self._n >= self.block_rows:
            self._write_block(final=False)

    def event(self, ev: Event) -> None:
        self._require_open()
        self._pending_events.append(ev)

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
            self._write_block(final=True)
            f.flush_chunk()
            f.metadata(
                "rlfj.verdicts.outcome",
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
        self._rows = np.empty((rows, self._row_size), dtype=np.uint8)
        self._rows[:] = self._row_template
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
        extras = self._tf_records(pose_t, poses) + self._take_events(until)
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

    def _tf_records(
        self, pose_t: NDArray[np.float64], poses: NDArray[np.float64]
    ) -> list[tuple[float, int, bytes]]:
        """``foxglove.FrameTransforms`` records of the poses due at ``transforms_rate_hz``.

        Encoded by hand: per link ``FrameTransform{timestamp, "world", link, translation,
        rotation}`` with every double written (fixed 67 bytes, filled by numpy for all poses
        at once); only the timestamp's varints differ between messages.
        """
        if not self._tf_cid or len(pose_t) == 0:
            return []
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
            return []
        sel = poses[keep]  # (K, L, 7)
        k, n_links = sel.shape[0], sel.shape[1]
        body = np.empty((k, n_links, 67), dtype=np.uint8)
        body[:] = _TF_BODY
        for i, off in enumerate(_TF_VALUE_OFFSETS):
            body[:, :, off : off + 8] = sel[:, :, i : i + 1].astype("<f8").view(np.uint8)
        t_ns = seconds_to_ns(pose_t[keep])
        ts_fields = []
        for ns in t_ns.tolist():
            sec, nsec = divmod(ns, 1_000_000_000)
            ts = b"\x08" + varint(sec) + b"\x10" + varint(nsec)
            ts_fields.append(b"\x0a" + varint(len(ts)) + ts)
        out: list[tuple[float, int, bytes]] = []
        # messages whose timestamps encode to the same length share one byte layout
        lengths = np.array([len(x) for x in ts_fields])
        for ts_len in np.unique(lengths).tolist():
            sel_j = np.flatnonzero(lengths == ts_len)
            ts_arr = np.frombuffer(b"".join(ts_fields[j] for j in sel_j), np.uint8)
            ts_arr = ts_arr.reshape(len(sel_j), ts_len)
            template = bytearray(MESSAGE_RECORD_HEADER)
            segments = []  # (offset of ts, offset of body) per link
            for link_fields in self._tf_link_fields:
                tlen = ts_len + len(link_fields) + 67
                template += b"\x0a" + varint(tlen)
                segments.append((len(template), len(template) + ts_len + len(link_fields)))
                template += bytes(ts_len) + link_fields + bytes(67)
            template[0] = Opcode.MESSAGE
            template[1:9] = (len(template) - 9).to_bytes(8, "little")
            template[9:11] = self._tf_cid.to_bytes(2, "little")
            rec = np.empty((len(sel_j), len(template)), dtype=np.uint8)
            rec[:] = np.frombuffer(bytes(template), np.uint8)
            for link, (ts_off, body_off) in enumerate(segments):
                rec[:, ts_off : ts_off + ts_len] = ts_arr
                rec[:, body_off : body_off + 67] = body[sel_j, link]
            seq = (self._tf_sequence + sel_j).astype("<u4")
            rec[:, 11:15] = seq.view(np.uint8).reshape(-1, 4)
            times = t_ns[sel_j].astype("<u8").view(np.uint8).reshape(-1, 8)
            rec[:, 15:23] = times
            rec[:, 23:31] = times
            for row, j in zip(rec, sel_j.tolist(), strict=True):
                out.append((float(pose_t[keep[j]]), int(t_ns[j]), row.tobytes()))
        self._tf_sequence += len(keep)
        out.sort(key=lambda e: e[0])
        return out

    def _take_events(self, until: float) -> list[tuple[float, int, bytes]]:
        take = [ev for ev in self._pending_events if ev.t <= until]
        if not take:
            return []
        self._pending_events = [ev for ev in self._pending_events if ev.t > until]
        out = []
        for ev in sorted(take, key=lambda e: e.t):
            msg = self._event_cls(t=float(ev.t), kind=ev.kind, name=ev.name, detail=ev.detail)
            ns = int(seconds_to_ns(np.array([ev.t]))[0])
            out.append(
                (ev.t, ns, self._record_bytes(self._event_cid, self._event_sequence, ns, msg))
            )
            self._event_sequence += 1
        return out

    @staticmethod
    def _record_bytes(cid: int, seq: int, ns: int, msg: Any) -> bytes:
        payload = msg.SerializeToString()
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
                for codec, off in zip(self._codecs, self._row_offsets, strict=False):
                    index[codec.channel_id] = ([t_ns], [row_start + int(off)])
            prev = 0
            pos = 0
            for (_, ns, rec), p in zip(ex, ex_pos.tolist(), strict=True):
                if p > prev:
                    pieces.append(rows[start + prev : start + p].data)  # type: ignore[index]
                    pos += (p - prev) * size
                    prev = p
                cid = int.from_bytes(rec[9:11], "little")
                ts, offs = index.setdefault(cid, ([], []))
                ts.append(np.array([ns], dtype=np.uint64))
                offs.append(np.array([pos], dtype=np.int64))
                pieces.append(rec)
                pos += len(rec)
            if m > prev:
                pieces.append(rows[start + prev : stop].data)  # type: ignore[index]
                pos += (m - prev) * size
            merged = {
                cid: (np.concatenate(ts).astype(np.uint64), np.concatenate(offs))
                for cid, (ts, offs) in index.items()
            }
            f.add(pieces, pos, merged)
            start, k = stop, k_stop
