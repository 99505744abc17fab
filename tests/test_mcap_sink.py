"""The MCAP writer: wire format, channels, metadata, lifecycle, and the rerun CLI's verdict."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
from rosbags.highlevel import AnyReader

from rlfj.loop.record import Event, Group, Recorder, standard_layout
from rlfj.outputs.sinks.base import RunInfo, RunOutcome
from rlfj.outputs.sinks.mcap_sink import McapSink
from rlfj.outputs.sinks.protobuf_schema import (
    FixedCodec,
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
    rec.poses[..., 3:] /= np.linalg.norm(rec.poses[..., 3:], axis=-1, keepdims=True)
    # as a real arm: the base bolted down, the tip ("ee") fixed to the last link
    rec.poses[:, 0] = rec.poses[0, 0]
    last = rec.poses[:, -2]
    offset, q_offset = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, np.sin(0.3), np.cos(0.3)])
    rec.poses[:, -1, :3] = last[:, :3] + rotate(last[:, 3:], offset)
    rec.poses[:, -1, 3:] = quat_product(last[:, 3:], q_offset)
    rec.n, rec.n_pose = n, n_pose
    return rec


def quat_product(a, b):
    """Hamilton product, xyzw, written out independently of the sink's."""
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    for i in np.ndindex(out.shape[:-1]):
        (x1, y1, z1, w1), (x2, y2, z2, w2) = a[i], b[i]
        out[i] = [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ]
    return out


def rotate(q, v):
    """``v`` rotated by the unit quaternions ``q`` (xyzw): the rotation matrix times v."""
    q = np.atleast_2d(q)
    out = np.empty((len(q), 3))
    for k, (x, y, z, w) in enumerate(q):
        r = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        out[k] = r @ np.broadcast_to(v, (len(q), 3))[k]
    return out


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
        reader = make_reader(f, decoder_factories=[DecoderFactory(), Ros2DecoderFactory()])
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


def test_the_compiled_slot_encoder_writes_the_reference_bytes():
    """SlotEncoder (one compiled pass over a block) against FixedCodec's numpy encode_into (the
    reference), and protobuf decoding its records, for rlfj's signal channels of a 3-joint
    layout: columns gathered out of order, t first, sequence numbers wrapping at 2**32."""
    from rlfj.outputs.sinks.protobuf_schema import signal_payload
    from rlfj.outputs.sinks.wire import FixedRecord, SlotEncoder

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
    encoder = SlotEncoder(
        [FixedRecord.of(signal_payload(cols), i + 1) for i, cols in enumerate(columns)]
    )
    fast = encoder.new_rows(n)
    ref = np.empty_like(fast)
    ref[:] = np.concatenate([c.template for c in codecs])
    encoder.encode(fast, block, t, t_ns, first)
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


@pytest.mark.parametrize(
    "stamp_ns", [0, 1, 999_999_999, 1_000_000_000, 86_400 * 10**9 + 7, 2**34 * 10**9 + 999_999_999]
)
def test_stamps_decode_with_the_official_schemas(stamp_ns):
    """The fixed-width stamps: 5-byte varints in a protobuf Timestamp (foxglove.JointStates),
    int32 sec + uint32 nanosec in CDR (sensor_msgs/msg/JointState), read by Google's protobuf and
    by rosbags' own JointState definition."""
    from rosbags.typesys import Stores, get_typestore

    from rlfj.outputs.sinks import ros2_schema
    from rlfj.outputs.sinks.protobuf_schema import joint_states_payload
    from rlfj.outputs.sinks.wire import FixedRecord, SlotEncoder

    joints = ["a", "bb", "ccc"]
    block = np.arange(9, dtype=float).reshape(1, 9) - 4.5
    cols = ([0, 1, 2], [3, 4, 5], [6, 7, 8])
    t = np.array([stamp_ns / 1e9])
    t_ns = np.array([stamp_ns], dtype=np.uint64)
    fox = SlotEncoder([FixedRecord.of(joint_states_payload(joints, *cols), 1)])
    rows = fox.new_rows(1)
    fox.encode(rows, block, t, t_ns, 0)
    msg = JointStates.FromString(rows[0, 31:].tobytes())
    assert msg.timestamp.ToNanoseconds() == stamp_ns
    assert [(j.name, j.position, j.velocity, j.effort) for j in msg.joints] == [
        (name, block[0, c0], block[0, c1], block[0, c2])
        for name, c0, c1, c2 in zip(joints, *cols, strict=True)
    ]
    if stamp_ns >= 2**31 * 10**9:
        return  # past builtin_interfaces/Time's int32 seconds
    cdr = SlotEncoder([FixedRecord.of(ros2_schema.joint_state_payload(joints, *cols), 1)])
    rows = cdr.new_rows(1)
    cdr.encode(rows, block, t, t_ns, 0)
    store = get_typestore(Stores.ROS2_HUMBLE)
    m = store.deserialize_cdr(rows[0, 31:].tobytes(), "sensor_msgs/msg/JointState")
    assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == stamp_ns
    assert list(m.name) == joints
    assert m.position.tolist() == block[0, cols[0]].tolist()
    assert m.effort.tolist() == block[0, cols[2]].tolist()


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
        "/tf_static",
        "/robot_description",
    }
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert len(summary.chunk_indexes) > 3  # incremental, several zstd chunks
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert names["/tf"] == names["/tf_static"] == "foxglove.FrameTransforms"
    assert names["/joint_states/link"] == names["/joint_states/motor"] == "foxglove.JointStates"
    assert names["/events"] == "foxglove.Log"
    assert names["/tracking_error"] == "rlfj.log.TrackingError"
    # the URDF layer of Foxglove's 3D panel reads a std_msgs String on */robot_description
    assert names["/robot_description"] == "std_msgs/msg/String"
    encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
    assert encodings.pop("/robot_description") == "cdr"
    assert set(encodings.values()) == {"protobuf"}
    counts = {
        summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()
    }
    assert counts["/torque_loop"] == rec.n


def test_signal_values_decode_exactly(written):
    rec, _, msgs = written
    for topic, groups in {
        "/joint_states/link": ("theta", "theta_dot", "tau_J"),
        "/joint_states/motor": ("phi", "phi_dot", "u"),
    }.items():
        items = msgs[topic]
        assert [m.log_time for m, _ in items] == list(np.rint(rec.t[: rec.n] * 1e9).astype(int))
        for (m, p), k in zip(items, range(rec.n), strict=True):
            # decoded by the official schema, every joint in order
            p = JointStates.FromString(p.SerializeToString())
            assert p.timestamp.ToNanoseconds() == m.log_time
            assert [j.name for j in p.joints] == list(rec.layout.joints)
            got = [[j.position, j.velocity, j.effort] for j in p.joints]
            want = [[rec.data[g][k, i] for g in groups] for i in range(len(rec.layout.joints))]
            assert got == want
    for topic, checks in {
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
    ((static_message, static),) = msgs["/tf_static"]  # once: the root and the fixed joint
    assert static_message.log_time == 0
    assert [(tr.parent_frame_id, tr.child_frame_id) for tr in static.transforms] == [
        ("world", "base"),
        ("link2", "ee"),
    ]
    world = {"world": (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))}
    links = list(rec.layout.links)
    for k in (0, 37, 199):
        message, proto = tf[k]
        m = k * 2  # poses every 5 ms, transforms every 10 ms
        assert message.log_time == round(rec.pose_t[m] * 1e9)
        # the URDF's parent -> child tree of the moving joints
        frames = [(tr.parent_frame_id, tr.child_frame_id) for tr in proto.transforms]
        assert frames == [("base", "link1"), ("link1", "link2")]
        tree = {
            tr.child_frame_id: tr
            for tr in [
                *FrameTransforms.FromString(proto.SerializeToString()).transforms,
                *static.transforms,
            ]
        }
        # composing the tree from world gives every link's recorded world pose
        poses = dict(world)
        for link in ("base", "link1", "link2", "ee"):
            tr = tree[link]
            if tr is not None and link not in static_links(static):
                assert tr.timestamp.ToNanoseconds() == message.log_time
            p_parent, q_parent = poses[tr.parent_frame_id]
            v, q = tr.translation, tr.rotation
            poses[link] = (
                p_parent + rotate(q_parent, [v.x, v.y, v.z])[0],
                quat_product(q_parent, [q.x, q.y, q.z, q.w]),
            )
            i = links.index(link)
            np.testing.assert_allclose(poses[link][0], rec.poses[m, i, :3], atol=1e-12)
            np.testing.assert_allclose(
                np.sign(poses[link][1] @ rec.poses[m, i, 3:]) * poses[link][1],
                rec.poses[m, i, 3:],
                atol=1e-12,
            )
    ev = []
    for m, p in msgs["/events"]:
        p = Log.FromString(p.SerializeToString())
        assert p.timestamp.ToNanoseconds() == m.log_time
        ev.append((m.log_time, Log.Level.Name(p.level), p.name, p.message))
    assert ev == [
        (0, "INFO", "rlfj/start/synthetic", "start synthetic: robot planar2.urdf, 2 s at 1000 Hz"),
        (300_000_000, "WARNING", "rlfj/fault_start/payload", "fault_start payload: mass=0.5"),
        (1_200_000_000, "INFO", "rlfj/fault_end/payload", "fault_end payload"),
        (1_999_000_000, "INFO", "rlfj/verdict/passed", "verdict passed: passed"),
    ]
    ((_, description),) = msgs["/robot_description"]
    assert description.data == URDF.read_text()


def static_links(static):
    return {tr.child_frame_id for tr in static.transforms}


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
    assert json.loads(meta["rlfj.criteria"]["criteria"]) == info.criteria
    assert meta["rlfj.run"] == {
        "control_rate_hz": "1000.0",
        "duration_s": "2.0",
        "log_rate_hz": "1000.0",  # every control sample
    }
    assert meta["rlfj.outcome"]["status"] == "passed"
    assert meta["rlfj.outcome"]["passed"] == "true"
    assert json.loads(meta["rlfj.outcome"]["summary"])["e_max"] == 0.5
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
    # 8 signal channels per sample, /tf at 100 Hz, /tf_static, /robot_description, start+verdict
    assert sum(isinstance(r, Message) for r in records) == 8 * rec.n + 120 + 1 + 1 + 2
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


# -- the ROS 2 profile ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def written_ros2(tmp_path_factory):
    rec = make_recorder(900)
    path = tmp_path_factory.mktemp("ros2") / "run.mcap"
    events = (Event(0.3, "fault_start", "payload", "mass=0.5"),)
    write_log(path, rec, events=events, profile="ros2", transforms_rate_hz=None)
    return rec, path


def test_ros2_profile_decodes_with_rosbags(written_ros2):
    rec, path = written_ros2
    joints = list(rec.layout.joints)
    seen: dict[str, list] = {}
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, stamp, raw in reader.messages():
            seen.setdefault(conn.topic, []).append((stamp, reader.deserialize(raw, conn.msgtype)))
    assert types["/joint_states"] == types["/joint_states/motor"] == "sensor_msgs/msg/JointState"
    assert types["/tf"] == types["/tf_static"] == "tf2_msgs/msg/TFMessage"
    assert types["/robot_description"] == "std_msgs/msg/String"
    assert types["/rosout"] == "rcl_interfaces/msg/Log"
    assert types["/tracking_error"] == "rlfj_msgs/msg/TrackingError"
    for topic, groups in {
        "/joint_states": ("theta", "theta_dot", "tau_J"),
        "/joint_states/motor": ("phi", "phi_dot", "u"),
    }.items():
        msgs = seen[topic]
        assert len(msgs) == rec.n
        for k, (stamp, m) in enumerate(msgs):
            assert stamp == round(rec.t[k] * 1e9)
            assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == stamp
            assert list(m.name) == joints
            for arr, g in zip((m.position, m.velocity, m.effort), groups, strict=True):
                assert np.asarray(arr).tobytes() == rec.data[g][k].tobytes()
    te = seen["/tracking_error"]
    assert np.array([m.t for _, m in te]).tobytes() == rec.t[: rec.n].tobytes()
    assert np.array([m.e_norm for _, m in te]).tobytes() == rec.data["e_norm"][:, 0].tobytes()
    ((_, description),) = seen["/robot_description"]
    assert description.data == URDF.read_text()
    ((_, static),) = seen["/tf_static"]
    assert [(t.header.frame_id, t.child_frame_id) for t in static.transforms] == [
        ("world", "base"),
        ("link2", "ee"),
    ]
    assert len(seen["/tf"]) == rec.n_pose
    for k in (0, 57):
        _, tf = seen["/tf"][k]
        assert [(t.header.frame_id, t.child_frame_id) for t in tf.transforms] == [
            ("base", "link1"),
            ("link1", "link2"),
        ]
        # link2 in link1's frame, from the recorded world poses: R1ᵀ (p2 - p1)
        t2 = tf.transforms[1].transform
        q1 = rec.poses[k, 1, 3:] * [-1, -1, -1, 1]
        want = rotate(q1, rec.poses[k, 2, :3] - rec.poses[k, 1, :3])[0]
        got = [t2.translation.x, t2.translation.y, t2.translation.z]
        np.testing.assert_allclose(got, want, atol=1e-12)
    logs = [(m.level, m.name, m.msg) for _, m in seen["/rosout"]]
    assert logs == [
        (20, "rlfj/start/synthetic", "start synthetic: robot planar2.urdf, 0.9 s at 1000 Hz"),
        (30, "rlfj/fault_start/payload", "fault_start payload: mass=0.5"),
        (20, "rlfj/verdict/passed", "verdict passed: passed"),
    ]


def test_ros2_profile_decodes_with_mcap_ros2_support(written_ros2):
    rec, path = written_ros2
    msgs = decoded(path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    link = msgs["/joint_states"]
    position = np.array([list(p.position) for _, p in link])
    effort = np.array([list(p.effort) for _, p in link])
    assert position.tobytes() == rec.data["theta"][: rec.n].tobytes()
    assert effort.tobytes() == rec.data["tau_J"][: rec.n].tobytes()
    motor = msgs["/joint_states/motor"]
    assert np.array([list(p.velocity) for _, p in motor]).tobytes() == rec.data["phi_dot"].tobytes()
    meas = msgs["/signals/theta_meas"]
    got = np.array([[p.theta_meas_j1, p.theta_meas_j2] for _, p in meas])
    assert got.tobytes() == rec.data["theta_meas"].tobytes()


@pytest.mark.parametrize("profile", ["foxglove", "ros2"])
def test_rerun_mcap_check_accepts_the_profile(tmp_path, profile):
    path = tmp_path / "run.mcap"
    write_log(path, make_recorder(400), profile=profile)
    check = subprocess.run([RERUN, "mcap", "check", path], capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr
    assert "/robot_description" in check.stdout + check.stderr


def test_unknown_profile():
    with pytest.raises(ValueError, match="valid: foxglove, ros2"):
        McapSink(Path("run.mcap"), profile="ros1")
