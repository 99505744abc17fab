"""The MCAP writer: wire format, channels, metadata, lifecycle, and the rerun CLI's verdict."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from rlfj.loop.record import Event, Group, Recorder, standard_layout
from rlfj.outputs.sinks.base import RunInfo, RunOutcome
from rlfj.outputs.sinks.mcap_sink import McapSink
from rlfj.outputs.sinks.protobuf_schema import (
    FixedCodec,
    RowEncoder,
    all_double_file,
    descriptor_set,
    message_class,
    plan_channels,
)

URDF = Path(__file__).resolve().parents[1] / "robots" / "planar2.urdf"
RERUN = Path(sys.executable).parent / "rerun"
POSE_EVERY = 5  # a pose every 5 control samples


def make_recorder(n: int = 2000, joints=("j1", "j2"), coords=("x", "y"), seed: int = 0) -> Recorder:
    links = ("base", *(f"link{i + 1}" for i in range(len(joints))), "ee")
    extra = [Group("theta_meas", tuple(joints), "rad", "measured link angles")]
    layout = standard_layout(joints, coords, links, extra)
    n_pose = n // POSE_EVERY
    rec = Recorder(layout, n, n_pose)
    rng = np.random.default_rng(seed)
    rec.t[:] = np.arange(n) * 1e-3
    for i, g in enumerate(layout.groups):
        w = rec.data[g.name].shape[1]
        rec.data[g.name][:] = np.sin(rec.t[:, None] * (1 + np.arange(w)) + i) + rng.normal(
            size=(n, w)
        )
    rec.data["e"][:5] = 0.0  # explicit zeros
    rec.data["u"][7, 0] = -0.0
    rec.pose_t[:] = rec.t[::POSE_EVERY]
    rec.poses[:] = rng.normal(size=rec.poses.shape)
    rec.n, rec.n_pose = n, n_pose
    return rec


def run_info(rec: Recorder) -> RunInfo:
    yaml = "name: synthetic\n"
    return RunInfo(
        scenario_name="synthetic",
        scenario_yaml=yaml,
        scenario_sha256=hashlib.sha256(yaml.encode()).hexdigest(),
        layout=rec.layout,
        urdf_path=URDF,
        urdf_text=URDF.read_text(),
        package_dirs={},
        versions={"rlfj": "0.1.0", "numpy": np.__version__},
        criteria=[{"type": "error_ball", "radius": 0.01}],
        control_rate_hz=1000.0,
        duration_s=float(rec.n) * 1e-3,
    )


def write_log(
    path: Path,
    rec: Recorder,
    stop: int | None = None,
    batch: int = 500,
    events: tuple[Event, ...] = (),
    **kwargs,
) -> McapSink:
    """Feed ``rec`` to a sink like the loop does, up to sample ``stop``, then finish."""
    sink = McapSink(path, **kwargs)
    sink.start(run_info(rec))
    stop = rec.n if stop is None else stop
    pending = sorted(events, key=lambda e: e.t)
    for s in range(0, stop, batch):
        e = min(stop, s + batch)
        for ev in [ev for ev in pending if ev.t < rec.t[e - 1]]:
            sink.event(ev)
            pending.remove(ev)
        sink.write(rec.batch(s, e, -(-s // POSE_EVERY), -(-e // POSE_EVERY)))
    for ev in pending:
        sink.event(ev)
    sink.finish(RunOutcome("passed", True, {"e_max": 0.5, "nan": float("nan")}))
    return sink


def decoded(path: Path):
    """Every message of ``path`` decoded by the reference mcap + mcap-protobuf reader."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        out: dict[str, list] = {}
        for _schema, channel, message, proto in reader.iter_decoded_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message, proto))
    return out


# -- wire format ---------------------------------------------------------------------------------


@pytest.mark.parametrize("n_fields", [3, 15, 16, 40, 300])
def test_fixed_encoding_is_what_protobuf_decodes(n_fields):
    names = [f"f{i}" for i in range(n_fields)]
    cls = message_class(descriptor_set(all_double_file("rlfj.test.M", names)), "rlfj.test.M")
    codec = FixedCodec(n_fields, channel_id=3)
    rng = np.random.default_rng(1)
    values = rng.normal(size=(6, n_fields)) * 10.0 ** rng.integers(-300, 300, size=(6, n_fields))
    values[0] = 0.0  # explicit zeros, which a protobuf serializer would omit
    values[1, :3] = [np.nan, np.inf, -np.inf][: min(3, n_fields)]
    values[2, 0] = -0.0
    values[3, -1] = 5e-324  # subnormal
    rows = np.zeros((6, codec.record_size + 4), dtype=np.uint8)
    rows[:, 2 : 2 + codec.record_size] = codec.template
    t_ns = np.arange(6, dtype=np.uint64) * 1000
    codec.encode_into(rows, 2, [values[:, :1], values[:, 1:]], t_ns, np.arange(6, dtype=np.uint32))
    for i in range(6):
        record = rows[i, 2 : 2 + codec.record_size].tobytes()
        assert record[0] == 0x05
        assert int.from_bytes(record[1:9], "little") == codec.record_size - 9
        assert int.from_bytes(record[9:11], "little") == 3
        assert int.from_bytes(record[15:23], "little") == t_ns[i]
        msg = cls.FromString(record[31:])
        got = np.array([getattr(msg, name) for name in names])
        assert got.tobytes() == values[i].tobytes()  # bit-exact, NaN and -0.0 included
        # our bytes equal protobuf's own encoding when no field is zero
        if i >= 3 and np.all(values[i] != 0):
            assert record[31:] == msg.SerializeToString()
    # and decode() inverts encode_into()
    chunk = rows.reshape(-1)
    offsets = np.arange(6) * rows.shape[1] + 2
    back, ok = codec.decode(chunk, offsets)
    assert ok.all() and back.tobytes() == values.tobytes()


def test_the_compiled_row_encoder_writes_the_reference_bytes():
    """RowEncoder (one compiled pass over a block in layout order) against FixedCodec's numpy
    encode_into (the reference), and protobuf decoding its records, for the channels of a
    3-joint layout: columns gathered out of order, t first, sequence numbers wrapping at 2**32."""
    layout = standard_layout(["j1", "j2", "j3"], ["x", "y", "z"], ["l1", "l2"])
    specs = plan_channels(layout)
    codecs = [FixedCodec(len(spec.fields), channel_id=i + 1) for i, spec in enumerate(specs)]
    offsets = np.cumsum([0] + [c.record_size for c in codecs])
    widths = [g.width for g in layout.groups]
    start = dict(zip([g.name for g in layout.groups], np.cumsum([0, *widths[:-1]]), strict=True))
    columns = [[int(start[g.name]) + c for g in s.groups for c in range(g.width)] for s in specs]
    rng = np.random.default_rng(7)
    n, width = 37, sum(g.width for g in layout.groups)
    block = rng.normal(size=(n, width)) * 10.0 ** rng.integers(-200, 200, size=(n, width))
    block[3, :4] = [np.nan, np.inf, -0.0, 5e-324]
    t = np.arange(n) * 1e-4
    t_ns = np.arange(n, dtype=np.uint64) * 100_000 + 123
    first = 2**32 - 5  # the sequence wraps inside the block
    template = np.concatenate([c.template for c in codecs])
    fast = np.empty((n, offsets[-1]), dtype=np.uint8)
    fast[:] = template
    ref = fast.copy()
    RowEncoder(codecs, offsets, columns).encode(fast, block, t, t_ns, first)
    seq = ((first + np.arange(n)) % 2**32).astype(np.uint32)
    for codec, off, cols in zip(codecs, offsets, columns, strict=False):
        codec.encode_into(ref, int(off), [t[:, None], block[:, cols]], t_ns, seq)
    assert fast.tobytes() == ref.tobytes()
    # and protobuf reads them: the first channel's record of sample 3 (NaN, inf, -0.0, subnormal)
    spec = specs[0]
    cls = message_class(descriptor_set(spec.file_descriptor()), spec.message)
    msg = cls.FromString(fast[3, 31 : codecs[0].record_size].tobytes())
    got = np.array([getattr(msg, f) for f in spec.fields])
    want = np.concatenate([[t[3]], block[3, columns[0]]])
    assert got.tobytes() == want.tobytes()
    assert int.from_bytes(fast[3, 11:15].tobytes(), "little") == (first + 3) % 2**32


def test_field_names_one_scalar_each():
    layout = standard_layout(["j1", "j-2"], ["x", "y"], ["ee"])
    specs = {s.topic: s for s in plan_channels(layout)}
    assert specs["/joint_states/link"].fields[:4] == ["t", "theta_j1", "theta_j_2", "theta_dot_j1"]
    assert specs["/controller_state"].fields[5:9] == ["A_x_x", "A_x_y", "A_y_x", "A_y_y"]
    assert "e_norm" in specs["/tracking_error"].fields
    covered = [c for s in specs.values() for c in s.columns]
    assert sorted(covered) == sorted(layout.columns)  # every column, once


# -- the file ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    rec = make_recorder()
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    events = (Event(0.3, "fault_start", "payload", "mass=0.5"), Event(1.2, "fault_end", "payload"))
    write_log(path, rec, events=events, chunk_size=64 * 1024)
    return rec, path, decoded(path)


def test_topics_and_schemas(written):
    rec, path, msgs = written
    assert set(msgs) == {
        "/joint_states/link",
        "/joint_states/motor",
        "/task/actual",
        "/task/desired",
        "/tracking_error",
        "/torque_loop",
        "/controller_state",
        "/signals/theta_meas",
        "/events",
        "/tf",
    }
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert len(summary.chunk_indexes) > 3  # incremental, several zstd chunks
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert {s.encoding for s in summary.schemas.values()} == {"protobuf"}
    names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert names["/tf"] == "foxglove.FrameTransforms"
    assert names["/tracking_error"] == "rlfj.log.TrackingError"
    counts = {
        summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()
    }
    assert counts["/torque_loop"] == rec.n


def test_signal_values_decode_exactly(written):
    rec, _, msgs = written
    for topic, checks in {
        "/joint_states/link": [("theta_j1", "theta", 0), ("tau_J_j2", "tau_J", 1)],
        "/joint_states/motor": [("u_j1", "u", 0), ("phi_dot_j2", "phi_dot", 1)],
        "/task/desired": [("x_d_ddot_y", "x_d_ddot", 1), ("p_d_z", "p_d", 2)],
        "/tracking_error": [("e_x", "e", 0), ("e_norm", "e_norm", 0)],
        "/controller_state": [("A_x_y", "A", 1), ("B_norm", "B_norm", 0)],
        "/signals/theta_meas": [("theta_meas_j2", "theta_meas", 1)],
    }.items():
        items = msgs[topic]
        assert [m.log_time for m, _ in items] == list(np.rint(rec.t[: rec.n] * 1e9).astype(int))
        assert all(m.publish_time == m.log_time for m, _ in items)
        t = np.array([p.t for _, p in items])
        assert t.tobytes() == rec.t[: rec.n].tobytes()
        for field, group, col in checks:
            got = np.array([getattr(p, field) for _, p in items])
            assert got.tobytes() == rec.data[group][: rec.n, col].tobytes(), (topic, field)


def test_transforms_and_events(written):
    rec, _, msgs = written
    tf = msgs["/tf"]
    assert len(tf) == 200  # 2 s of poses at 100 Hz
    for k in (0, 37, 199):
        message, proto = tf[k]
        m = k * 2  # poses every 5 ms, transforms every 10 ms
        assert message.log_time == round(rec.pose_t[m] * 1e9)
        assert [tr.child_frame_id for tr in proto.transforms] == list(rec.layout.links)
        for tr, pose in zip(proto.transforms, rec.poses[m], strict=True):
            assert tr.parent_frame_id == "world"
            assert tr.timestamp.ToNanoseconds() == message.log_time
            v, q = tr.translation, tr.rotation
            assert [v.x, v.y, v.z, q.x, q.y, q.z, q.w] == pose.tolist()
    ev = [(m.log_time, p.t, p.kind, p.name, p.detail) for m, p in msgs["/events"]]
    assert ev == [
        (300_000_000, 0.3, "fault_start", "payload", "mass=0.5"),
        (1_200_000_000, 1.2, "fault_end", "payload", ""),
    ]


def test_metadata_and_attachment(written):
    rec, path, _ = written
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        atts = list(reader.iter_attachments())
    info = run_info(rec)
    assert meta["rlfj.scenario"] == {
        "yaml": info.scenario_yaml,
        "sha256": info.scenario_sha256,
        "name": "synthetic",
    }
    assert meta["rlfj.versions"] == info.versions
    assert json.loads(meta["rlfj.layout"]["joints"]) == ["j1", "j2"]
    groups = json.loads(meta["rlfj.layout"]["groups"])
    assert [g["name"] for g in groups] == [g.name for g in rec.layout.groups]
    assert json.loads(meta["rlfj.verdicts.criteria"]["criteria"]) == info.criteria
    assert meta["rlfj.run"] == {
        "control_rate_hz": "1000.0",
        "duration_s": "2.0",
        "log_rate_hz": "1000.0",  # every control sample
    }
    assert meta["rlfj.verdicts.outcome"]["status"] == "passed"
    assert meta["rlfj.verdicts.outcome"]["passed"] == "true"
    assert json.loads(meta["rlfj.verdicts.outcome"]["summary"])["e_max"] == 0.5
    assert [(a.name, a.media_type) for a in atts] == [("planar2.urdf", "application/xml")]
    assert atts[0].data == URDF.read_bytes()


def test_every_pose_when_rate_is_none(tmp_path):
    rec = make_recorder(600)
    write_log(tmp_path / "run.mcap", rec, transforms_rate_hz=None)
    tf = decoded(tmp_path / "run.mcap")["/tf"]
    assert [m.log_time for m, _ in tf] == list(np.rint(rec.pose_t * 1e9).astype(int))


def test_deterministic_bytes(tmp_path):
    rec = make_recorder(800)
    write_log(tmp_path / "a.mcap", rec)
    write_log(tmp_path / "b.mcap", rec)
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


# -- lifecycle -----------------------------------------------------------------------------------


def test_part_file_until_finish_and_idempotent(tmp_path):
    rec = make_recorder(600)
    path = tmp_path / "out" / "run.mcap"
    sink = McapSink(path)
    sink.start(run_info(rec))
    sink.write(rec.batch(0, 300, 0, 60))
    assert not path.exists() and sink.part_path.exists()
    outcome = RunOutcome("interrupted", False, {})
    sink.finish(outcome)
    size = path.stat().st_size
    sink.finish(outcome)  # a second finish changes nothing
    assert path.stat().st_size == size and not sink.part_path.exists()
    with pytest.raises(RuntimeError):
        sink.write(rec.batch(300, 600, 60, 120))
    assert len(decoded(path)["/joint_states/link"]) == 300


def test_interrupted_run_passes_rerun_check_and_converts(tmp_path):
    rec = make_recorder(2000)
    path = tmp_path / "run.mcap"
    write_log(path, rec, stop=1300, events=(Event(0.5, "diverged", "theta.j1"),))
    check = subprocess.run([RERUN, "mcap", "check", path], capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr
    rrd = tmp_path / "run.rrd"
    conv = subprocess.run(
        [RERUN, "mcap", "convert", path, "-o", rrd], capture_output=True, text=True
    )
    assert conv.returncode == 0, conv.stdout + conv.stderr
    assert rrd.stat().st_size > 0
    verify = subprocess.run([RERUN, "rrd", "verify", rrd], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    assert len(decoded(path)["/tracking_error"]) == 1300


# -- blocks --------------------------------------------------------------------------------------


def messages(path: Path) -> dict[str, list[tuple[int, int, int, bytes]]]:
    """topic -> (log_time, publish_time, sequence, data) of every message, in log-time order."""
    with open(path, "rb") as f:
        out: dict[str, list] = {}
        for _s, channel, m in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append(
                (m.log_time, m.publish_time, m.sequence, m.data)
            )
    return out


@pytest.mark.parametrize(("block_rows", "batch"), [(1, 500), (300, 137), (4096, 1000)])
def test_blocks_do_not_change_the_messages(tmp_path, block_rows, batch):
    rec = make_recorder(1500)
    events = (Event(0.3, "fault_start", "payload", "mass=0.5"), Event(1.2, "fault_end", "x"))
    write_log(tmp_path / "ref.mcap", rec, events=events, block_rows=1, batch=250)
    write_log(tmp_path / "run.mcap", rec, events=events, block_rows=block_rows, batch=batch)
    assert messages(tmp_path / "run.mcap") == messages(tmp_path / "ref.mcap")


def test_records_parse_front_to_back_with_their_crcs(tmp_path):
    """Read as a stream (no summary, no index): every record's length and every chunk's CRC."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader

    rec = make_recorder(1200)
    write_log(tmp_path / "run.mcap", rec, chunk_size=32 * 1024, block_rows=700)
    with open(tmp_path / "run.mcap", "rb") as f:
        records = list(StreamReader(f, validate_crcs=True).records)
    assert sum(isinstance(r, Message) for r in records) == 8 * rec.n + 120  # + /tf at 100 Hz
    with open(tmp_path / "run.mcap", "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) > 10 and all(c.uncompressed_crc != 0 for c in chunks)
    # a strict reader skips each record by its length field: it must land on the footer
    data = (tmp_path / "run.mcap").read_bytes()
    pos, opcodes = 8, []
    while data[pos] != Opcode.FOOTER:
        opcodes.append(data[pos])
        pos += 9 + int.from_bytes(data[pos + 1 : pos + 9], "little")
    assert pos + 9 + 20 + 8 == len(data) and data[-8:] == data[:8]
    assert opcodes.count(Opcode.CHUNK) == len(chunks)


def test_full_blocks_are_written_before_finish(tmp_path):
    """The sink holds at most a block of samples (and a chunk): the rest is in the file."""
    rec = make_recorder(2000)
    sink = McapSink(tmp_path / "run.mcap", block_rows=400, chunk_size=16 * 1024)
    sink.start(run_info(rec))
    sizes = [sink.part_path.stat().st_size]
    for s in range(0, 2000, 250):
        sink.write(rec.batch(s, s + 250, s // POSE_EVERY, (s + 250) // POSE_EVERY))
        sizes.append(sink.part_path.stat().st_size)
    assert sizes[1] == sizes[0]  # 250 samples: less than a block, nothing written yet
    # every second batch completes a block (500, 1000, ... samples), which reaches the file
    assert all(sizes[k] > sizes[k - 2] for k in range(2, len(sizes), 2))
    sink.finish(RunOutcome("interrupted", False, {}))
    assert len(decoded(tmp_path / "run.mcap")["/torque_loop"]) == 2000


def test_flush_writes_what_the_sink_holds_and_changes_no_message(tmp_path):
    """flush() (the loop has ended) puts every sample, pose and event so far in the file; the
    finished log has the same messages as one written without it."""
    rec = make_recorder(1300)
    events = (Event(0.4, "fault_start", "payload"), Event(1.29, "fault_end", "payload"))
    write_log(tmp_path / "ref.mcap", rec, events=events)
    sink = McapSink(tmp_path / "run.mcap")
    sink.start(run_info(rec))
    for s in range(0, 1300, 500):
        e = min(1300, s + 500)
        sink.write(rec.batch(s, e, -(-s // POSE_EVERY), -(-e // POSE_EVERY)))
    for ev in events:
        sink.event(ev)
    before = sink.part_path.stat().st_size
    sink.flush()
    flushed = sink.part_path.stat().st_size
    assert flushed > before  # the open block (1300 < 4096 samples) reached the file
    sink.finish(RunOutcome("passed", True, {"e_max": 0.5, "nan": float("nan")}))
    assert messages(tmp_path / "run.mcap") == messages(tmp_path / "ref.mcap")
    # after flush, finish wrote only the outcome, the summary and the footer
    assert (tmp_path / "run.mcap").stat().st_size - flushed < 20_000


def test_start_removes_an_earlier_runs_log(tmp_path):
    """A run into a folder that holds an earlier run's run.mcap removes it as it starts (the
    rename at finish then replaces nothing) and leaves its own."""
    path = tmp_path / "run.mcap"
    write_log(path, make_recorder(900, seed=1))
    old = messages(path)
    sink = McapSink(path)
    rec = make_recorder(600, seed=2)
    sink.start(run_info(rec))
    assert not path.exists() and sink.part_path.exists()
    sink.write(rec.batch(0, 600, 0, 120))
    sink.finish(RunOutcome("passed", True, {}))
    new = messages(path)
    assert len(new["/tracking_error"]) == 600 != len(old["/tracking_error"])
    assert not sink.part_path.exists()
