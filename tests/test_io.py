"""Reading logs back: read_run / read_log, export round trips, damaged files."""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mcap.writer import Writer

from rlfj.errors import LogError
from rlfj.loop.record import Event, Group, Recorder, standard_layout
from rlfj.outputs.io import LogRecoveryWarning, export_run, read_log, read_run
from rlfj.outputs.sinks.base import RunInfo, RunOutcome
from rlfj.outputs.sinks.mcap_sink import McapSink, layout_to_json
from rlfj.outputs.sinks.protobuf_schema import descriptor_set, message_class, plan_channels
from tests.test_mcap_sink import quat_product, rotate

URDF = Path(__file__).resolve().parents[1] / "robots" / "planar2.urdf"
N = 3000
POSE_EVERY = 10


def make_recorder(n: int = N, joints=("j1", "j2"), coords=("x", "y")) -> Recorder:
    links = ("base", *(f"link{i + 1}" for i in range(len(joints))), "ee")
    layout = standard_layout(joints, coords, links, [Group("phi_meas", tuple(joints), "rad")])
    rec = Recorder(layout, n, n // POSE_EVERY)
    rng = np.random.default_rng(7)
    rec.t[:] = np.arange(n) / 1000.0
    for g in layout.groups:
        rec.data[g.name][:] = rng.normal(size=rec.data[g.name].shape) * 1e3
    rec.data["e"][100:110] = 0.0
    rec.data["sigma_min"][200] = np.inf
    rec.data["A"][300, 1] = np.nan
    rec.pose_t[:] = rec.t[::POSE_EVERY]
    rec.poses[:] = rng.normal(size=rec.poses.shape)
    arm_poses(rec.poses)
    rec.n, rec.n_pose = n, n // POSE_EVERY
    return rec


def arm_poses(poses: np.ndarray) -> None:
    """Random link poses made those of an arm (as planar2.urdf's tree has them): unit
    quaternions, the base bolted down, the tip ("ee") fixed to the last link."""
    poses[..., 3:] /= np.linalg.norm(poses[..., 3:], axis=-1, keepdims=True)
    poses[:, 0] = poses[0, 0]
    last = poses[:, -2]
    poses[:, -1, :3] = last[:, :3] + rotate(last[:, 3:], [1.0, 0.0, 0.0])
    poses[:, -1, 3:] = quat_product(last[:, 3:], [0.0, 0.0, np.sin(0.3), np.cos(0.3)])


def write(path: Path, rec: Recorder, batch: int = 1000, **kwargs) -> Path:
    yaml = "name: io\n"
    info = RunInfo(
        "io",
        yaml,
        hashlib.sha256(yaml.encode()).hexdigest(),
        rec.layout,
        URDF,
        URDF.read_text(),
        {},
        {"rlfj": "0.1.0"},
        [],
        1000.0,
        rec.n / 1000.0,
    )
    sink = McapSink(path, **kwargs)
    sink.start(info)
    sink.event(Event(0.25, "fault_start", "stiffness", "scale=0.5"))
    for s in range(0, rec.n, batch):
        e = min(rec.n, s + batch)
        sink.write(rec.batch(s, e, s // POSE_EVERY, e // POSE_EVERY))
    sink.event(Event(rec.t[rec.n - 1], "diverged", "theta.j1", "non-finite"))
    sink.finish(RunOutcome("failed", False, {"metrics": {"e_max": 1.5}}))
    return path


def assert_frame_exact(got: pd.DataFrame, rec: Recorder, rows: int | None = None) -> None:
    want = rec.columns_frame()
    if rows is not None:
        want = want.iloc[:rows]
    assert got.index.name == "t"
    assert got.index.dtype == np.float64
    assert list(got.columns) == rec.layout.columns
    assert (got.dtypes == np.float64).all()
    assert got.index.to_numpy().tobytes() == want.index.to_numpy().tobytes()
    assert got.to_numpy().tobytes() == want.to_numpy().tobytes()  # bit-exact, NaN included


@pytest.fixture(scope="module")
def log_path(tmp_path_factory) -> tuple[Recorder, Path]:
    rec = make_recorder()
    path = write(tmp_path_factory.mktemp("io") / "run.mcap", rec, chunk_size=32 * 1024)
    return rec, path


def test_read_run_round_trip(log_path):
    rec, path = log_path
    frame = read_run(path)
    assert_frame_exact(frame, rec)
    assert {"theta.j1", "e.x", "A.x.y", "e_norm", "phi_meas.j2"} <= set(frame.columns)


def test_read_log(log_path):
    rec, path = log_path
    log = read_log(path)
    assert log.complete and log.damage == ""
    assert log.layout == rec.layout  # rebuilt Layout equals the original
    assert_frame_exact(log.frame, rec)
    assert log.events == [
        Event(0.25, "fault_start", "stiffness", "scale=0.5"),
        Event(rec.t[rec.n - 1], "diverged", "theta.j1", "non-finite"),
    ]
    # /tf at 100 Hz: every pose (10 ms apart)
    np.testing.assert_allclose(log.pose_t, rec.pose_t, rtol=0, atol=1e-9)
    # composed along the URDF tree from /tf and /tf_static
    np.testing.assert_allclose(log.poses, rec.poses, rtol=0, atol=1e-9)
    assert log.attachments == {"planar2.urdf": URDF.read_bytes()}
    assert log.outcome == {
        "status": "failed",
        "passed": False,
        "summary": {"metrics": {"e_max": 1.5}},
    }
    assert log.metadata["rlfj.scenario"]["name"] == "io"


def test_seven_joint_layout_round_trip(tmp_path):
    joints = tuple(f"j{i}" for i in range(1, 8))
    coords = ("x", "y", "z", "a", "b", "c", "psi")  # 49-entry gains: field numbers past 15
    rec = make_recorder(700, joints, coords)
    frame = read_run(write(tmp_path / "run.mcap", rec, batch=256))
    assert_frame_exact(frame, rec)
    assert "B.psi.psi" in frame.columns


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_export_round_trip(log_path, tmp_path, fmt):
    rec, path = log_path
    out = export_run(path, fmt, tmp_path / f"signals.{fmt}")
    assert out == tmp_path / f"signals.{fmt}"
    if fmt == "parquet":
        back = pd.read_parquet(out)
    else:
        back = pd.read_csv(out, index_col="t")
    assert_frame_exact(back, rec)


def test_export_default_path(log_path, tmp_path):
    rec, path = log_path
    copy = tmp_path / "copy.mcap"
    copy.write_bytes(path.read_bytes())
    assert export_run(copy, "csv") == tmp_path / "run.csv"
    with pytest.raises(LogError, match="xlsx"):
        export_run(copy, "xlsx")  # type: ignore[arg-type]


def test_fallback_decoder_for_protobuf_encoded_messages(tmp_path):
    """A file written message by message with protobuf (zero fields omitted) reads the same."""
    layout = standard_layout(["j1"], ["x"], [])
    rng = np.random.default_rng(3)
    t = np.arange(50) / 100.0
    data = {g.name: rng.normal(size=(50, g.width)) for g in layout.groups}
    data["theta"][::3] = 0.0
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("rlfj.layout", layout_to_json(layout))
        for spec in plan_channels(layout):
            schema = descriptor_set(spec.file_descriptor())
            cls = message_class(schema, spec.message)
            sid = w.register_schema(spec.message, "protobuf", schema)
            cid = w.register_channel(spec.topic, "protobuf", sid, spec.channel_metadata())
            block = np.hstack([data[g.name] for g in spec.groups])
            for i in range(50):
                msg = cls(**dict(zip(spec.fields, [t[i], *block[i]], strict=True)))
                ns = round(t[i] * 1e9)
                w.add_message(cid, ns, msg.SerializeToString(), ns)
        w.finish()
    frame = read_run(path)
    want = np.hstack([data[g.name] for g in layout.groups])
    assert frame.index.to_numpy().tobytes() == t.tobytes()
    assert frame.to_numpy().tobytes() == want.tobytes()


# -- damaged files --------------------------------------------------------------------------------


def _cut(path: Path, size: int, tmp_path: Path) -> Path:
    out = tmp_path / f"cut_{size}.mcap"
    out.write_bytes(path.read_bytes()[:size])
    return out


@pytest.mark.parametrize("fraction", [0.1, 0.5, 0.9])
def test_truncated_file(log_path, tmp_path, fraction):
    rec, path = log_path
    cut = _cut(path, int(path.stat().st_size * fraction), tmp_path)
    with pytest.raises(LogError) as err:
        read_run(cut)
    assert str(cut) in str(err.value) and "truncated" in str(err.value)
    assert "recover" in str(err.value)
    with pytest.warns(LogRecoveryWarning, match="recovered") as warned:
        frame = read_run(cut, recover=True)
    assert str(cut) in str(warned[0].message)
    assert len(frame) < rec.n
    if fraction > 0.1:
        assert len(frame) > 0
    assert_frame_exact(frame, rec, rows=len(frame))  # exactly the samples before the damage


def test_truncated_recovery_grows_with_the_cut(log_path, tmp_path):
    rec, path = log_path
    size = path.stat().st_size
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogRecoveryWarning)
        rows = [
            len(read_run(_cut(path, int(size * f), tmp_path), recover=True))
            for f in (0.3, 0.6, 0.9)
        ]
    assert rows == sorted(rows) and rows[0] > 0 and rows[-1] < rec.n


def test_cut_just_inside_the_footer(log_path, tmp_path):
    rec, path = log_path
    cut = _cut(path, path.stat().st_size - 12, tmp_path)
    with pytest.raises(LogError, match=str(cut).replace(".", r"\.")):
        read_log(cut)
    with pytest.warns(LogRecoveryWarning, match="all .* messages recovered"):
        log = read_log(cut, recover=True)
    assert not log.complete and log.damage
    assert_frame_exact(log.frame, rec)  # all data precedes the footer
    assert len(log.events) == 2 and log.outcome is not None


@pytest.mark.parametrize("size", [0, 4, 8])
def test_cut_inside_the_magic(log_path, tmp_path, size):
    _, path = log_path
    cut = _cut(path, size, tmp_path)
    for recover in (False, True):
        with pytest.raises(LogError) as err:
            read_run(cut, recover=recover)
        assert str(cut) in str(err.value)


def test_flipped_byte_in_a_chunk(log_path, tmp_path):
    rec, path = log_path
    data = bytearray(path.read_bytes())
    # find the third chunk record (opcode 0x06) by walking the top-level records
    pos, chunks = 8, []
    while len(chunks) < 3:
        op, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if op == 0x06:
            chunks.append((pos, length))
        pos += 9 + length
    start, length = chunks[2]
    data[start + 9 + length // 2] ^= 0xFF  # inside the compressed data
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(LogError, match="corrupt") as err:
        read_run(bad)
    assert str(bad) in str(err.value)
    with pytest.warns(LogRecoveryWarning):
        frame = read_run(bad, recover=True)
    assert 0 < len(frame) < rec.n
    assert_frame_exact(frame, rec, rows=len(frame))


def test_missing_file_and_not_a_run_log(tmp_path):
    with pytest.raises(LogError, match="cannot read"):
        read_run(tmp_path / "nope.mcap")
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    with pytest.raises(LogError, match="not an rlfj run log"):
        read_run(other)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(json.dumps({"a": 1}).encode())
    with pytest.raises(LogError, match="not an MCAP file"):
        read_run(garbage)


@pytest.mark.parametrize("profile", ["foxglove", "ros2"])
def test_both_profiles_read_and_export_the_same_table(tmp_path, profile):
    rec = make_recorder(1200)
    path = write(tmp_path / f"{profile}.mcap", rec, profile=profile)
    log = read_log(path)
    assert log.events == [
        Event(0.25, "fault_start", "stiffness", "scale=0.5"),
        Event(rec.t[rec.n - 1], "diverged", "theta.j1", "non-finite"),
    ]
    np.testing.assert_allclose(log.poses, rec.poses, rtol=0, atol=1e-9)
    out = export_run(path, "parquet", tmp_path / f"{profile}.parquet")
    assert_frame_exact(pd.read_parquet(out), rec)


def test_the_two_profiles_export_identical_parquet_tables(tmp_path):
    rec = make_recorder(900)
    tables = []
    for profile in ("foxglove", "ros2"):
        path = write(tmp_path / f"{profile}.mcap", rec, profile=profile)
        tables.append(pd.read_parquet(export_run(path, "parquet", tmp_path / f"{profile}.pq")))
    pd.testing.assert_frame_equal(tables[0], tables[1], check_exact=True)


def test_export_ros2bag(tmp_path):
    from rosbags.highlevel import AnyReader

    rec = make_recorder(600)
    path = write(tmp_path / "run.mcap", rec, profile="ros2")
    bag = export_run(path, "ros2bag")
    assert bag == tmp_path / "run_bag" and (bag / "metadata.yaml").is_file()
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        positions = [
            reader.deserialize(raw, c.msgtype).position for c, _, raw in reader.messages(conns)
        ]
        topics = {c.topic for c in reader.connections}
    assert np.array(positions).tobytes() == rec.data["theta"][: rec.n].tobytes()
    assert {"/tf", "/tf_static", "/robot_description", "/rosout", "/tracking_error"} <= topics
    with pytest.raises(LogError, match="already exists"):
        export_run(path, "ros2bag", bag)
    foxglove = write(tmp_path / "fox.mcap", rec)
    with pytest.raises(LogError, match="not a ros2-profile log"):
        export_run(foxglove, "ros2bag", tmp_path / "bag2")


def test_cli_export_ros2bag_and_the_profile_key(tmp_path):
    from click.testing import CliRunner

    from rlfj.cli import cli

    rec = make_recorder(400)
    path = write(tmp_path / "run.mcap", rec, profile="ros2")
    runner = CliRunner()
    done = runner.invoke(cli, ["export", str(path), "--format", "ros2bag"])
    assert done.exit_code == 0, done.output
    assert done.output.strip() == f"wrote {tmp_path / 'run_bag'}"
    again = runner.invoke(cli, ["export", str(path), "--format", "ros2bag"])
    assert again.exit_code == 2 and "already exists" in again.output
    # outputs.mcap.profile is checked with the scenario: file, line and key, the valid values
    root = Path(__file__).resolve().parents[1]
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "planar2.urdf").write_bytes(URDF.read_bytes())
    (tmp_path / "scenarios").mkdir()
    text = (root / "scenarios" / "planar2_circle.yaml").read_text()
    bad = tmp_path / "scenarios" / "bad_profile.yaml"
    bad.write_text(text + "outputs:\n  mcap:\n    profile: ros3\n")
    done = runner.invoke(cli, ["validate", "--schema-only", str(bad)])
    line = len(text.splitlines()) + 3
    assert done.exit_code == 2
    assert f"{bad}:{line}:14: outputs.mcap.profile: unknown value 'ros3'" in done.output
