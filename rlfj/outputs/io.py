"""Reading run logs back: ``run.mcap`` -> pandas, and exporting it to Parquet, CSV or a ROS 2 bag.

:func:`read_run` gives one row per control sample, indexed by ``t`` [s] (the exact recorded
float64 times), one float64 column per scalar signal named like
:attr:`rlfj.loop.record.Layout.columns` (``theta.j1``, ``e.x``, ``A.x.y``, ``e_norm``) in layout
order, from a log of either profile (``foxglove``: protobuf, ``ros2``: CDR) or of rlfj's earlier
writer. :func:`read_log` also returns the layout, metadata, events, link poses (world frame,
composed along the URDF tree from ``/tf`` and ``/tf_static``) and attachments (what the report
needs).

The file is scanned record by record (no seeking, no summary needed), so a damaged file can still
yield what precedes the damage: without ``recover`` damage raises :class:`~rlfj.errors.LogError`
naming the file; with ``recover=True`` the complete chunks before it are returned with a warning.
The fixed-layout messages (their channels' ``rlfj.value_offsets``, see
:mod:`rlfj.outputs.sinks.wire`) are decoded vectorised through the chunks' message indexes;
rlfj's earlier all-double records that do not match fall back to protobuf parsing.
"""

from __future__ import annotations

import json
import struct
import warnings
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, Metadata, Schema
from numpy.typing import NDArray

from rlfj.errors import LogError
from rlfj.loop.record import Event, Group, Layout
from rlfj.outputs.sinks.protobuf_schema import EVENT_MESSAGE, FixedCodec, message_class
from rlfj.outputs.sinks.wire import decode_doubles

F64 = NDArray[np.float64]
MAGIC = b"\x89MCAP0\r\n"
_OP_NAMES = {
    0x01: "header",
    0x02: "footer",
    0x03: "schema",
    0x04: "channel",
    0x05: "message",
    0x06: "chunk",
    0x07: "message index",
    0x08: "chunk index",
    0x09: "attachment",
    0x0A: "attachment index",
    0x0B: "statistics",
    0x0C: "metadata",
    0x0D: "metadata index",
    0x0E: "summary offset",
    0x0F: "data end",
}


LOG_SCHEMAS = ("foxglove.Log", "rcl_interfaces/msg/Log")
#: events the MCAP writer adds to the log (the run's start and verdict), not in RunLog.events
SYNTHETIC_EVENTS = ("start", "verdict")


class LogRecoveryWarning(UserWarning):
    """A damaged log was read with ``recover=True``: only part of it came back."""


@dataclass
class RunLog:
    """Everything in a run log, decoded."""

    path: Path
    frame: pd.DataFrame  # one row per control sample, index "t"
    layout: Layout
    metadata: dict[str, dict[str, str]]  # record name -> raw (string) values
    events: list[Event]
    pose_t: F64  # (M,) times of the /tf messages (from their ns stamps, within 0.5 ns)
    poses: F64  # (M, L, 7) xyz + quaternion xyzw of layout.links, world frame
    attachments: dict[str, bytes]
    complete: bool = True  # False: recovered from a damaged file
    damage: str = ""  # what was wrong, when not complete

    @property
    def outcome(self) -> dict[str, Any] | None:
        """``{status, passed, summary}`` from the ``rlfj.outcome`` record, if the run
        finished."""
        rec = self.metadata.get("rlfj.outcome")
        if rec is None:
            return None
        return {
            "status": rec.get("status", ""),
            "passed": rec.get("passed") == "true",
            "summary": json.loads(rec.get("summary", "{}")),
        }


class _Damage(Exception):
    pass


def layout_from_metadata(record: dict[str, str]) -> Layout:
    groups = tuple(
        Group(g["name"], tuple(g["labels"]), g.get("unit", ""), g.get("doc", ""))
        for g in json.loads(record["groups"])
    )
    return Layout(
        groups,
        tuple(json.loads(record["joints"])),
        tuple(json.loads(record["coordinates"])),
        tuple(json.loads(record["links"])),
    )


@dataclass
class _ChannelData:
    channel: Channel
    schema: Schema | None
    columns: list[str] | None  # signal channel: its columns in field order
    codec: FixedCodec | None = None
    cls: Any = None
    values: list[F64] = field(default_factory=list)  # signal blocks (n, 1 + k)
    payloads: list[bytes] = field(default_factory=list)  # other channels
    count: int = 0
    # a fixed-layout channel (rlfj.value_offsets): its doubles and their log times [ns]
    value_offsets: list[int] | None = None
    payload_size: int = 0
    has_t: bool = True  # its first double is t (else the time is the stamp)
    frames: list[tuple[str, str]] | None = None  # a transform channel: (parent, child) each
    ns: list[NDArray[np.int64]] = field(default_factory=list)

    def message_class(self) -> Any:
        if self.cls is None:
            if self.schema is None or self.schema.encoding != "protobuf":
                raise _Damage(f"channel {self.channel.topic!r} has no protobuf schema")
            self.cls = message_class(self.schema.data, self.schema.name)
        return self.cls


class _Scanner:
    """Walks the records of an MCAP file held in memory."""

    def __init__(self, data: bytes, path: Path):
        self.data = data
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, _ChannelData] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.chunk: NDArray[np.uint8] | None = None
        self.chunk_index: dict[int, NDArray[np.int64]] = {}
        self.chunk_index_ok = True
        self.messages = 0
        self.chunks = 0
        self.data_end = False
        self.complete = False

    def run(self) -> str:
        """Scan to the footer; return "" or a description of the damage where the scan stopped."""
        data, n = self.data, len(self.data)
        if n < 8 or data[:8] != MAGIC:
            return "not an MCAP file (missing or wrong magic bytes at its start)"
        pos = 8
        while True:
            if pos + 9 > n:
                self._end_chunk()
                return f"truncated at byte {n}: ends inside a record header (offset {pos})"
            op, length = struct.unpack_from("<BQ", data, pos)
            what = _OP_NAMES.get(op, f"opcode 0x{op:02x}")
            end = pos + 9 + length
            if end > n:
                self._end_chunk()
                return (
                    f"truncated at byte {n}: inside a {what} record (offset {pos}, {length} bytes)"
                )
            if op != 0x07:
                self._end_chunk()
            try:
                self._record(
                    op, data[pos + 9 : end] if op != 0x06 else memoryview(data)[pos + 9 : end]
                )
            except _Damage as e:
                return f"{what} record at offset {pos}: {e}"
            except Exception as e:  # a malformed body: mcap's parsers raise many types
                return f"{what} record at offset {pos} is malformed ({type(e).__name__}: {e})"
            pos = end
            if op == 0x02:
                if data[pos : pos + 8] != MAGIC:
                    return "the closing magic bytes after the footer are missing or wrong"
                self.complete = True
                return ""

    def _record(self, op: int, body: Any) -> None:
        if op == 0x03:
            s = Schema.read(ReadDataStream(BytesIO(body)))
            self.schemas[s.id] = s
        elif op == 0x04:
            c = Channel.read(ReadDataStream(BytesIO(body)))
            if c.id not in self.channels:
                cols = c.metadata.get("rlfj.columns")
                ch = _ChannelData(
                    c, self.schemas.get(c.schema_id), json.loads(cols) if cols else None
                )
                if "rlfj.value_offsets" in c.metadata:
                    ch.value_offsets = json.loads(c.metadata["rlfj.value_offsets"])
                    ch.payload_size = int(c.metadata.get("rlfj.payload_size", "0"))
                    ch.has_t = c.metadata.get("rlfj.fields", "t,columns").startswith("t,")
                if "rlfj.frames" in c.metadata:
                    ch.frames = [tuple(fr) for fr in json.loads(c.metadata["rlfj.frames"])]
                self.channels[c.id] = ch
        elif op == 0x06:
            self._start_chunk(body)
        elif op == 0x07:
            if self.chunk is not None and len(body) >= 6:
                cid, size = struct.unpack_from("<HI", body, 0)
                if 6 + size > len(body) or size % 16:
                    self.chunk_index_ok = False
                    return
                entries = np.frombuffer(body, dtype="<u8", count=size // 8, offset=6).reshape(-1, 2)
                self.chunk_index[cid] = entries[:, 1].astype(np.int64)
        elif op == 0x05:  # a message outside chunks
            buf = np.frombuffer(bytes([0x05]) + len(body).to_bytes(8, "little") + body, np.uint8)
            self.chunk, self.chunk_index, self.chunk_index_ok = buf, {}, False
            self._end_chunk()
        elif op == 0x09:
            a = Attachment.read(ReadDataStream(BytesIO(body)))
            self.attachments[a.name] = a.data
        elif op == 0x0C:
            m = Metadata.read(ReadDataStream(BytesIO(body)))
            self.metadata[m.name] = dict(m.metadata)
        elif op == 0x0F:
            self.data_end = True

    def _start_chunk(self, body: memoryview) -> None:
        # Chunk.read copies the data; parse the header by hand to stay zero-copy
        _start, _end, size, crc = struct.unpack_from("<QQQI", body, 0)
        (clen,) = struct.unpack_from("<I", body, 28)
        compression = bytes(body[32 : 32 + clen]).decode()
        (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
        payload = body[40 + clen : 40 + clen + dlen]
        if 40 + clen + dlen > len(body):
            raise _Damage("chunk data runs past its record")
        if compression == "zstd":
            try:
                raw = zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
            except zstandard.ZstdError as e:
                raise _Damage(f"chunk data is corrupt (zstd: {e})") from e
        elif compression == "":
            raw = bytes(payload)
        elif compression == "lz4":
            import lz4.frame

            raw = lz4.frame.decompress(bytes(payload))
        else:
            raise _Damage(f"unsupported chunk compression {compression!r}")
        if len(raw) != size:
            raise _Damage(f"chunk decompresses to {len(raw)} bytes, expected {size}")
        if crc and zlib.crc32(raw) != crc:
            raise _Damage("chunk is corrupt (CRC mismatch)")
        self.chunk = np.frombuffer(raw, dtype=np.uint8)
        self.chunk_index, self.chunk_index_ok = {}, True

    def _end_chunk(self) -> None:
        """Decode the messages of the current chunk (via its message indexes, or by scanning)."""
        buf = self.chunk
        if buf is None:
            return
        self.chunk = None
        index = self.chunk_index
        if not index or not self.chunk_index_ok or any(c not in self.channels for c in index):
            index = _scan_chunk(buf, self)
        self.chunks += 1
        for cid, offsets in index.items():
            offsets = np.sort(offsets)
            ch = self.channels.get(cid)
            if ch is None:
                continue
            self.messages += len(offsets)
            ch.count += len(offsets)
            if ch.value_offsets is not None:
                values, ok = decode_doubles(buf, offsets, ch.payload_size, ch.value_offsets)
                if not ok.all():
                    raise _Damage(
                        f"a message of channel {ch.channel.topic!r} does not have the fixed "
                        f"layout its channel declares (chunk offset {int(offsets[~ok][0])})"
                    )
                at = offsets[:, None] + np.arange(15, 23)[None, :]
                ch.ns.append(buf[at].copy().view("<u8")[:, 0].astype(np.int64))
                ch.values.append(values)
            elif ch.columns is not None:
                if ch.codec is None:
                    ch.codec = FixedCodec(1 + len(ch.columns), cid)
                values, ok = ch.codec.decode(buf, offsets)
                if not ok.all():
                    for i in np.flatnonzero(~ok):
                        values[i] = _decode_signal(ch, _payload(buf, int(offsets[i])))
                ch.values.append(values)
            else:
                ch.payloads.extend(_payload(buf, int(o)) for o in offsets)


def _payload(buf: NDArray[np.uint8], offset: int) -> bytes:
    if offset + 31 > len(buf) or buf[offset] != 0x05:
        raise _Damage(f"message index points at a non-message (offset {offset})")
    length = int(buf[offset + 1 : offset + 9].view("<u8")[0])
    if offset + 9 + length > len(buf) or length < 22:
        raise _Damage(f"message at chunk offset {offset} runs past its chunk")
    return buf[offset + 31 : offset + 9 + length].tobytes()


def _decode_signal(ch: _ChannelData, payload: bytes) -> F64:
    msg = ch.message_class().FromString(payload)
    fields = msg.DESCRIPTOR.fields_by_number
    n = 1 + len(ch.columns or [])
    return np.array(
        [getattr(msg, fields[i].name) if i in fields else np.nan for i in range(1, n + 1)]
    )


def _scan_chunk(buf: NDArray[np.uint8], sc: _Scanner) -> dict[int, NDArray[np.int64]]:
    """Message offsets per channel found by walking the records of a chunk."""
    data = buf.tobytes()
    pos, n = 0, len(data)
    found: dict[int, list[int]] = {}
    while pos + 9 <= n:
        op, length = struct.unpack_from("<BQ", data, pos)
        end = pos + 9 + length
        if end > n:
            raise _Damage(f"record at chunk offset {pos} runs past its chunk")
        if op == 0x05:
            (cid,) = struct.unpack_from("<H", data, pos + 9)
            found.setdefault(cid, []).append(pos)
        elif op in (0x03, 0x04):
            sc._record(op, data[pos + 9 : end])
        pos = end
    return {cid: np.array(v, dtype=np.int64) for cid, v in found.items()}


def _scan(path: Path, recover: bool) -> tuple[_Scanner, str]:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise LogError(f"{path}: cannot read the run log ({e.strerror or e})") from e
    sc = _Scanner(data, path)
    damage = sc.run()
    if damage:
        if not recover:
            if sc.messages == 0 and "magic" in damage:
                raise LogError(f"{path}: damaged MCAP log: {damage}")
            raise LogError(
                f"{path}: damaged MCAP log: {damage}; {sc.messages} complete messages precede "
                "the damage, read them with recover=True",
                option="recover",
            )
        if "rlfj.layout" not in sc.metadata:
            raise LogError(f"{path}: damaged MCAP log, nothing to recover: {damage}")
        if sc.data_end:
            msg = f"all {sc.messages} messages recovered; the index/footer is damaged ({damage})"
        else:
            msg = (
                f"recovered {sc.messages} messages in {sc.chunks} complete chunks "
                f"({len(data)} bytes read); the rest is lost: {damage}"
            )
        warnings.warn(f"{path}: {msg}", LogRecoveryWarning, stacklevel=3)
    elif "rlfj.layout" not in sc.metadata:
        raise LogError(f"{path}: not an rlfj run log (no 'rlfj.layout' metadata record)")
    return sc, damage


_Block = tuple[list[str], NDArray[np.int64], F64 | None, F64]


def _signal_blocks(sc: _Scanner) -> list[_Block]:
    """Per signal channel: (columns, log times [ns], exact times t [s] or None, values)."""
    out: list[_Block] = []
    for ch in sc.channels.values():
        if ch.columns is None:
            continue
        k = len(ch.columns)
        if ch.value_offsets is not None:
            width = k + (1 if ch.has_t else 0)
            v = np.concatenate(ch.values) if ch.values else np.zeros((0, width))
            ns = np.concatenate(ch.ns) if ch.ns else np.zeros(0, np.int64)
            if ch.has_t:
                out.append((ch.columns, ns, v[:, 0], v[:, 1:]))
            else:
                out.append((ch.columns, ns, None, v))
        else:  # rlfj's earlier protobuf signals: t, then the columns
            v = np.concatenate(ch.values) if ch.values else np.zeros((0, 1 + k))
            ns = np.rint(np.nan_to_num(v[:, 0]) * 1e9).astype(np.int64)
            out.append((ch.columns, ns, v[:, 0], v[:, 1:]))
    return out


def _frame(sc: _Scanner, layout: Layout) -> pd.DataFrame:
    """One row per control sample: the channels' rows lined up by their log times (every
    channel's message of a sample has the same stamp); the index is the exact float64 ``t``
    of a channel that carries it (else the stamps in seconds)."""
    columns = layout.columns
    where = {c: i for i, c in enumerate(columns)}
    blocks = _signal_blocks(sc)
    if not blocks:
        return pd.DataFrame(
            np.zeros((0, len(columns))),
            index=pd.Index(np.zeros(0), name="t", dtype=np.float64),
            columns=columns,
        )
    ref = next((b for b in blocks if b[2] is not None), blocks[0])
    same = all(len(b[1]) == len(ref[1]) and np.array_equal(b[1], ref[1]) for b in blocks)
    if same:
        ns = ref[1]
        rows = [np.arange(len(ns))] * len(blocks)
    else:  # channels disagree (a partial or foreign writer): the samples every channel has
        ns = ref[1]
        for b in blocks:
            ns = np.intersect1d(ns, b[1])
        rows = [_rows_of(b[1], ns) for b in blocks]
    t_ref = ref[2][_rows_of(ref[1], ns)] if ref[2] is not None else ns / 1e9
    out = np.full((len(ns), len(columns)), np.nan)
    for (cols, _, _, v), r in zip(blocks, rows, strict=True):
        idx = [where[c] for c in cols if c in where]
        keep = [k for k, c in enumerate(cols) if c in where]
        out[:, idx] = v[r][:, keep]
    return pd.DataFrame(out, index=pd.Index(t_ref, name="t", dtype=np.float64), columns=columns)


def _rows_of(ns: NDArray[np.int64], wanted: NDArray[np.int64]) -> NDArray[np.int64]:
    """The row of each of ``wanted`` in ``ns`` (the first with that stamp)."""
    if len(wanted) == len(ns) and np.array_equal(wanted, ns):
        return np.arange(len(ns))
    order = np.argsort(ns, kind="stable")
    return order[np.searchsorted(ns[order], wanted)]


def read_log(path: str | Path, recover: bool = False) -> RunLog:
    """Decode a run log completely (see the module docstring for ``recover``)."""
    path = Path(path)
    sc, damage = _scan(path, recover)
    try:
        layout = layout_from_metadata(sc.metadata["rlfj.layout"])
    except (KeyError, ValueError, TypeError) as e:
        raise LogError(f"{path}: the 'rlfj.layout' metadata record is invalid ({e})") from e
    frame = _frame(sc, layout)
    events: list[Event] = []
    pose_t: list[float] = []
    poses: list[list[list[float]]] = []
    links = {name: i for i, name in enumerate(layout.links)}
    transforms = [ch for ch in sc.channels.values() if ch.frames is not None]
    for ch in sc.channels.values():
        if ch.columns is not None or ch.frames is not None or not ch.payloads:
            continue
        try:
            name = ch.schema.name if ch.schema else ""
            if name in LOG_SCHEMAS:
                decode = _decoder(ch)
                for p in ch.payloads:
                    ev = event_from_log(decode(p))
                    if ev is not None and ev.kind not in SYNTHETIC_EVENTS:
                        events.append(ev)
            elif name == EVENT_MESSAGE:
                cls = ch.message_class()
                for p in ch.payloads:
                    m = cls.FromString(p)
                    events.append(Event(m.t, m.kind, m.name, m.detail))
            elif name == "foxglove.FrameTransforms":  # rlfj's earlier world -> link transforms
                cls = ch.message_class()
                for p in ch.payloads:
                    m = cls.FromString(p)
                    pose = [[np.nan] * 7 for _ in links]
                    ts = None
                    for tr in m.transforms:
                        i = links.get(tr.child_frame_id)
                        if i is None:
                            continue
                        v, q = tr.translation, tr.rotation
                        pose[i] = [v.x, v.y, v.z, q.x, q.y, q.z, q.w]
                        ts = (tr.timestamp.seconds * 1_000_000_000 + tr.timestamp.nanos) / 1e9
                    pose_t.append(np.nan if ts is None else ts)
                    poses.append(pose)
        except Exception as e:
            raise LogError(f"{path}: cannot decode channel {ch.channel.topic!r} ({e})") from e
    pose_t_arr = np.array(pose_t, dtype=np.float64)
    poses_arr = np.array(poses, dtype=np.float64).reshape(len(poses), len(layout.links), 7)
    if transforms:
        pose_t_arr, poses_arr = _world_poses(transforms, layout.links)
    events.sort(key=lambda e: e.t)
    return RunLog(
        path=path,
        frame=frame,
        layout=layout,
        metadata=sc.metadata,
        events=events,
        pose_t=pose_t_arr,
        poses=poses_arr,
        attachments=sc.attachments,
        complete=not damage,
        damage=damage,
    )


def _decoder(ch: _ChannelData) -> Any:
    """A function decoding one payload of ``ch`` (protobuf or CDR) to a message object."""
    if ch.channel.message_encoding == "cdr":
        from mcap_ros2.decoder import DecoderFactory

        decode = DecoderFactory().decoder_for("cdr", ch.schema)
        if decode is None:
            raise _Damage(f"channel {ch.channel.topic!r}: cannot decode its CDR schema")
        return decode
    return ch.message_class().FromString


def event_from_log(msg: Any) -> Event | None:
    """The :class:`Event` of an rlfj log message (``foxglove.Log`` or ``rcl_interfaces/msg/Log``
    with logger ``rlfj/<kind>/<name>`` and text ``<kind> <name>[: <detail>]``), or None."""
    logger = msg.name
    if not logger.startswith("rlfj/"):
        return None
    kind, _, name = logger[len("rlfj/") :].partition("/")
    text = msg.message if hasattr(msg, "message") else msg.msg
    stamp = msg.timestamp if hasattr(msg, "timestamp") else msg.stamp
    if hasattr(stamp, "seconds"):
        ns = stamp.seconds * 1_000_000_000 + stamp.nanos
    else:
        ns = stamp.sec * 1_000_000_000 + stamp.nanosec
    prefix = f"{kind} {name}: "
    detail = text[len(prefix) :] if text.startswith(prefix) else ""
    return Event(ns / 1e9, kind, name, detail)


def _world_poses(transforms: list[_ChannelData], links: tuple[str, ...]) -> tuple[F64, F64]:
    """World poses (M, L, 7) of ``links`` at the times of the ``/tf`` messages, composed along
    the tree from the parent→child transforms (``/tf_static``'s hold throughout):
    ``p_c = p_p + R_p p``, ``q_c = q_p ⊗ q``."""
    from rlfj.outputs.sinks.mcap_sink import quat_mul, quat_rotate

    rel: dict[str, tuple[str, F64]] = {}
    times: F64 | None = None
    for ch in transforms:
        v = np.concatenate(ch.values) if ch.values else np.zeros((0, 7 * len(ch.frames or [])))
        ns = np.concatenate(ch.ns) if ch.ns else np.zeros(0, np.int64)
        static = ch.channel.topic.endswith("_static")
        if static:
            v = v[-1:]  # the latest static transforms
        elif times is None or len(ns) > len(times):
            times = ns / 1e9
        for i, (parent, child) in enumerate(ch.frames or []):
            rel[child] = (parent, v[:, 7 * i : 7 * i + 7])
    if times is None:
        times = np.zeros(min((len(r[1]) for r in rel.values()), default=0))
    m = len(times)
    world: dict[str, F64] = {"world": np.tile([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (m, 1))}

    def pose(frame: str, depth: int = 0) -> F64:
        if frame in world:
            return world[frame]
        if frame not in rel or depth > len(rel):
            return np.full((m, 7), np.nan)
        parent, r = rel[frame]
        pp = pose(parent, depth + 1)
        r = np.broadcast_to(r, (m, 7)) if len(r) in (0, 1) and m else r[:m]
        if len(r) != m:
            return np.full((m, 7), np.nan)
        out = np.empty((m, 7))
        out[:, :3] = pp[:, :3] + quat_rotate(pp[:, 3:], r[:, :3])
        out[:, 3:] = quat_mul(pp[:, 3:], r[:, 3:])
        world[frame] = out
        return out

    poses = np.stack([pose(link) for link in links], axis=1) if links else np.zeros((m, 0, 7))
    return times, poses


def read_run(path: str | Path, recover: bool = False) -> pd.DataFrame:
    """The signals of a run log: one row per control sample, index ``t``, one column a signal."""
    path = Path(path)
    sc, _ = _scan(path, recover)
    try:
        layout = layout_from_metadata(sc.metadata["rlfj.layout"])
    except (KeyError, ValueError, TypeError) as e:
        raise LogError(f"{path}: the 'rlfj.layout' metadata record is invalid ({e})") from e
    return _frame(sc, layout)


EXPORT_FORMATS = ("parquet", "csv", "ros2bag")


def export_run(
    mcap_path: str | Path,
    fmt: Literal["parquet", "csv", "ros2bag"] = "parquet",
    out: Path | None = None,
    recover: bool = False,
) -> Path:
    """Write the signals of ``mcap_path`` as Parquet or CSV (default: ``run.<fmt>`` beside it),
    or a ros2-profile log as a ROS 2 bag directory (``ros2bag``; default ``run_bag`` beside it).

    Both tables round-trip float64 exactly: Parquet stores doubles, CSV uses 17 significant
    digits. The bag holds every message of the log as it is (CDR), in log-time order, in
    rosbag2's sqlite3 storage, which ``ros2 bag play`` replays.
    """
    if fmt not in EXPORT_FORMATS:
        raise LogError(f"unknown export format {fmt!r} (valid: {', '.join(EXPORT_FORMATS)})")
    mcap_path = Path(mcap_path)
    if fmt == "ros2bag":
        out = Path(out) if out is not None else mcap_path.with_name("run_bag")
        return export_ros2bag(mcap_path, out)
    frame = read_run(mcap_path, recover=recover)
    out = Path(out) if out is not None else mcap_path.with_name(f"run.{fmt}")
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "parquet":
        frame.to_parquet(out)
    else:
        frame.to_csv(out, float_format="%.17g")
    return out


def export_ros2bag(mcap_path: Path, out: Path) -> Path:
    """Copy the messages of a ros2-profile log into a rosbag2 directory ``out`` (rosbags'
    writer; the message definitions come from the log's schemas)."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    _scan(mcap_path, recover=False)  # a clear error for a damaged or foreign file
    if out.exists():
        raise LogError(f"{out}: already exists (a ROS 2 bag is written into a new folder)")
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            raise LogError(f"{mcap_path}: the log has no summary")
        if any(c.message_encoding != "cdr" for c in summary.channels.values()):
            raise LogError(
                f"{mcap_path}: not a ros2-profile log (its messages are not all CDR); write one "
                "with `rlfj run --mcap-profile ros2` or outputs.mcap.profile: ros2"
            )
        store = get_typestore(Stores.ROS2_HUMBLE)
        for schema in summary.schemas.values():
            if schema.name not in store.fielddefs:
                store.register(get_types_from_msg(schema.data.decode(), schema.name))
        out.parent.mkdir(parents=True, exist_ok=True)
        with Writer(out, version=9) as writer:
            conns = {
                cid: writer.add_connection(
                    ch.topic, summary.schemas[ch.schema_id].name, typestore=store
                )
                for cid, ch in sorted(summary.channels.items())
            }
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                writer.write(conns[channel.id], message.log_time, message.data)
    return out
