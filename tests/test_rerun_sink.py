"""The rerun recording: valid files, the values written read back, the robot with its meshes."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from rlfj.errors import ModelError, RlfjError
from rlfj.loop.record import Event, Recorder, standard_layout
from rlfj.outputs.sinks import rerun_sink
from rlfj.outputs.sinks.base import RunInfo, RunOutcome
from rlfj.outputs.sinks.rerun_sink import JointMotion, RerunSink, recording_id, view_run

PLANAR2 = Path(__file__).resolve().parents[1] / "robots" / "planar2.urdf"
SHA = "0123456789abcdef" * 4
RERUN = Path(sys.executable).parent / "rerun"
DT = 1e-3  # control period of the synthetic runs [s]
POSE_EVERY = 10


def make_recorder(n: int) -> Recorder:
    """Deterministic signals: column c of group number g is sin((g + 1) t + c) + 0.1 g."""
    layout = standard_layout(["j1", "j2"], ["x", "y"], ["base", "link1", "link2", "ee"])
    rec = Recorder(layout, n, n // POSE_EVERY + 1)
    rec.t[:] = np.arange(n) * DT
    for g, group in enumerate(layout.groups):
        cols = np.arange(group.width)
        rec.data[group.name][:] = np.sin((g + 1) * rec.t[:, None] + cols) + 0.1 * g
    rec.data["e_norm"][:, 0] = np.abs(rec.data["e_norm"][:, 0])
    rec.n = n
    poses = np.arange(0, n, POSE_EVERY)
    rec.pose_t[: len(poses)] = rec.t[poses]
    rec.n_pose = len(poses)
    return rec


def make_info(
    rec: Recorder, urdf: Path = PLANAR2, packages: dict[str, Path] | None = None
) -> RunInfo:
    return RunInfo(
        scenario_name="synthetic",
        scenario_yaml="name: synthetic\n",
        scenario_sha256=SHA,
        layout=rec.layout,
        urdf_path=urdf,
        urdf_text=urdf.read_text(),
        package_dirs=packages or {},
        versions={"rlfj": "test"},
        criteria=[
            {"type": "error_ball", "radius": 0.25, "after": 0.5, "before": None},
            {"type": "signal_bound", "signal": "u", "max_abs": 10.0},
        ],
        control_rate_hz=1.0 / DT,
        duration_s=rec.n * DT,
    )


def write_run(
    sink: RerunSink, rec: Recorder, batch: int, start: int = 0, stop: int | None = None
) -> None:
    """Feed rows start..stop to the sink in batches like the loop does (poses up to each batch)."""
    stop = rec.n if stop is None else stop
    poses = rec.pose_t[: rec.n_pose]
    k_pose = int(np.searchsorted(poses, rec.t[start - 1], side="right")) if start else 0
    for k in range(start, stop, batch):
        end = min(k + batch, stop)
        end_pose = int(np.searchsorted(poses, rec.t[end - 1], side="right"))
        sink.write(rec.batch(k, end, k_pose, end_pose))
        k_pose = end_pose


def verify(path: Path) -> None:
    done = subprocess.run(
        [str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stdout + done.stderr


def read_entities(path: Path) -> dict[str, list[rr.chunk.Chunk]]:
    chunks: dict[str, list] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        chunks.setdefault(chunk.entity_path, []).append(chunk)
    return chunks


def columns(chunks: list, name: str) -> tuple[np.ndarray, list]:
    """(sim_time in ns, values of component column ``name``) of temporal chunks, time-sorted."""
    times: list[int] = []
    values: list = []
    for chunk in chunks:
        if chunk.is_static:
            continue
        d = chunk.to_record_batch().to_pydict()
        times += [
            int(t.value) if hasattr(t, "value") else int(t / np.timedelta64(1, "ns"))
            for t in d["sim_time"]
        ]
        values += d[name]
    order = np.argsort(times, kind="stable")
    return np.asarray(times)[order], [values[i] for i in order]


def static_value(chunks: list, name: str):
    for chunk in chunks:
        d = chunk.to_record_batch().to_pydict()
        if chunk.is_static and name in d:
            return d[name][0]
    raise KeyError(name)


def ns(t: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t) * 1e9).astype(np.int64)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory) -> tuple[Path, Recorder, dict]:
    rec = make_recorder(2500)
    path = tmp_path_factory.mktemp("run") / "run.rrd"
    sink = RerunSink(path)
    sink.start(make_info(rec))
    write_run(sink, rec, batch=1000, stop=1200)
    sink.event(Event(1.2, "fault_start", "payload", "0.5 kg on ee"))
    write_run(sink, rec, batch=1000, start=1200)
    sink.event(Event(2.0, "fault_end", "payload"))
    sink.finish(RunOutcome("passed", True, {"e_max": 0.125}))
    return path, rec, read_entities(path)


def test_rrd_verify_passes(full_run):
    verify(full_run[0])


@pytest.mark.parametrize(
    ("entity", "groups"),
    [
        ("/plots/error/e_norm", ["e_norm"]),
        ("/plots/u", ["u"]),
        ("/plots/tau_J", ["tau_J"]),
        ("/plots/E", ["E"]),
        ("/plots/adaptive", ["f_norm", "A_norm", "B_norm"]),
    ],
)
def test_time_series_read_back_exactly(full_run, entity, groups):
    _, rec, entities = full_run
    times, values = columns(entities[entity], "Scalars:scalars")
    assert len(times) == rec.n
    np.testing.assert_array_equal(times, ns(rec.t[: rec.n]))
    expected = np.hstack([rec.data[g][: rec.n] for g in groups])
    np.testing.assert_array_equal(np.asarray(values, dtype=np.float64), expected)
    # columnar: one chunk per batch (4 batches here), never one per sample
    assert len([c for c in entities[entity] if not c.is_static]) <= 4


def test_series_are_named(full_run):
    entities = full_run[2]
    assert static_value(entities["/plots/u"], "SeriesLines:names") == ["j1", "j2"]
    names = static_value(entities["/plots/adaptive"], "SeriesLines:names")
    assert names == ["f_norm", "A_norm", "B_norm"]


def test_error_ball_is_a_constant_line_over_its_window(full_run):
    _, rec, entities = full_run
    times, values = columns(entities["/plots/error/ball_0"], "Scalars:scalars")
    assert np.asarray(values).ravel().tolist() == [0.25, 0.25]
    assert list(times) == [ns(0.5), ns(rec.n * DT)]  # from `after` to the end of the run
    assert "/plots/error/ball_1" not in entities  # signal_bound is not a ball


def test_events_are_markers_and_log_lines(full_run):
    """The log holds the run's start, its events and the verdict; the loop's events (not the
    start and the verdict) are also markers."""
    _, rec, entities = full_run
    times, text = columns(entities["/events/log"], "TextLog:text")
    t_last = rec.t[rec.n - 1]
    assert list(times) == [0, ns(1.2), ns(2.0), ns(t_last)]
    assert text[0][0].startswith("start synthetic: 2 joints, 2.5 s simulated")
    assert text[1:3] == [["fault_start payload: 0.5 kg on ee"], ["fault_end payload"]]
    assert text[3] == ["verdict passed"]
    assert sorted(k for k in entities if k.startswith("/events/markers/")) == [
        "/events/markers/fault_end",
        "/events/markers/fault_start",
    ]
    t_start, _ = columns(entities["/events/markers/fault_start"], "Scalars:scalars")
    t_end, _ = columns(entities["/events/markers/fault_end"], "Scalars:scalars")
    assert list(t_start) == [ns(1.2)] and list(t_end) == [ns(2.0)]


def test_paths_are_line_strips_that_join_up(full_run):
    """One entity per path: a strip per batch at the batch's last sample, each starting at
    the previous one's last point, in the root link's frame, drawn up to the time cursor."""
    path, rec, entities = full_run
    for name, group in (("desired", "p_d"), ("actual", "p")):
        assert not [k for k in entities if k.startswith(f"/world/path/{name}/")]
        chunks = entities[f"/world/path/{name}"]
        times, strips = columns(chunks, "LineStrips3D:strips")
        batch_ends = [1000, 1200, 2200, 2500]  # write_run's batches (the run is cut at 1200)
        np.testing.assert_array_equal(times, ns(rec.t[np.array(batch_ends) - 1]))
        points = []
        for i, row in enumerate(strips):
            assert len(row) == 1  # one strip per row
            strip = np.asarray(row[0])
            points.append(strip if i == 0 else strip[1:])  # each strip starts at the last point
        got = np.vstack(points)
        np.testing.assert_allclose(got, rec.data[group][: rec.n], rtol=0, atol=1e-6)  # float32
        assert static_value(chunks, "CoordinateFrame:frame") == ["base"]
        assert len(static_value(chunks, "LineStrips3D:colors")) == 1
    # the blueprint shows each path's strips from the start up to the time cursor
    reader = rr.chunk.RrdReader(path)
    (blueprint,) = reader.blueprints()
    trails = {}
    for chunk in reader.stream(store=blueprint):
        d = chunk.to_record_batch().to_pydict()
        if "VisibleTimeRanges:ranges" in d:
            trails[chunk.entity_path.split("/overrides/")[1]] = d["VisibleTimeRanges:ranges"][0]
    unbounded_to_cursor = [{"timeline": "sim_time", "range": {"start": None, "end": 0}}]
    assert trails == {
        "world/path/desired/visualizers": unbounded_to_cursor,
        "world/path/actual/visualizers": unbounded_to_cursor,
    }


def test_joints_animate_from_theta_at_the_pose_clock(full_run):
    _, rec, entities = full_run
    times, quats = columns(entities["/robot/joints/j2"], "Transform3D:quaternion")
    np.testing.assert_array_equal(times, ns(rec.pose_t[: rec.n_pose]))
    theta = rec.data["theta"][: rec.n : POSE_EVERY, 1]
    # j2 rotates about z with a zero origin rotation: q = (0, 0, sin θ/2, cos θ/2)
    expected = np.stack(
        [np.zeros_like(theta), np.zeros_like(theta), np.sin(theta / 2), np.cos(theta / 2)], axis=1
    )
    np.testing.assert_allclose(np.asarray(quats)[:, 0, :], expected, atol=1e-6)
    _, child = columns(entities["/robot/joints/j2"], "Transform3D:child_frame")
    assert child[0] == ["link2"]


def test_robot_properties_and_blueprint(full_run):
    path, _, entities = full_run
    reader = rr.chunk.RrdReader(path)
    (recording,) = reader.recordings()
    assert recording.application_id == "rlfj"
    assert recording.recording_id == recording_id(SHA)
    assert len(reader.blueprints()) == 1
    assert static_value(entities["/__properties"], "RecordingInfo:name") == ["synthetic"]
    assert static_value(entities["/__properties/scenario"], "sha256") == [SHA]
    assert static_value(entities["/__properties/outcome"], "status") == ["passed"]
    summary = static_value(entities["/__properties/outcome"], "summary")[0]
    assert json.loads(summary) == {"e_max": 0.125}
    assert any(k.startswith("/robot/planar2/visual_geometries/link1") for k in entities)


def blueprint_views(path: Path) -> dict[str, dict]:
    """The views of the recording's blueprint: id -> class, name, origin, query and the
    archetypes set on it (PlotLegend, EyeControls3D, ...) as {component: value}."""
    reader = rr.chunk.RrdReader(path)
    (blueprint,) = reader.blueprints()
    views: dict[str, dict] = {}
    for chunk in reader.stream(store=blueprint):
        parts = chunk.entity_path.strip("/").split("/")
        if parts[0] != "view" or "overrides" in parts:
            continue
        view = views.setdefault(parts[1], {})
        for key, value in chunk.to_record_batch().to_pydict().items():
            if ":" in key and not key.startswith("blueprint"):
                view[key] = value[0]
    return views


def test_blueprint_panels_legends_and_markers(full_run):
    """Every plot has its legend in the top-right corner and the event markers (the run had
    faults); the event log and the resolved scenario have panels; rerun's 1 m axes are off."""
    views = blueprint_views(full_run[0])
    by_class: dict[str, list[dict]] = {}
    for v in views.values():
        by_class.setdefault(v["ViewBlueprint:class_identifier"][0], []).append(v)
    plots = by_class["TimeSeries"]
    assert len(plots) == 5
    for v in plots:
        assert v["PlotLegend:corner"] == [2] and v["PlotLegend:visible"] == [True]  # RightTop
        assert v["ViewContents:query"] == ["$origin/**", "/events/markers/**"]
    (doc,) = by_class["TextDocument"]
    assert doc["ViewBlueprint:space_origin"] == ["/scenario"]
    (log,) = by_class["TextLog"]
    assert log["ViewBlueprint:space_origin"] == ["/events/log"]
    (view3d,) = by_class["3D"]
    assert view3d["SpatialInformation:show_axes"] == [False]
    assert "/world/axes" in view3d["ViewContents:query"]
    assert "EyeControls3D:position" in view3d and "EyeControls3D:look_target" in view3d


def test_without_loop_events_the_plots_query_no_markers(tmp_path):
    rec = make_recorder(500)
    path = tmp_path / "run.rrd"
    sink = RerunSink(path)
    sink.start(make_info(rec))
    write_run(sink, rec, batch=100)
    sink.finish(
        RunOutcome(
            "failed",
            False,
            {"criteria": [{"name": "tracking", "passed": False, "value": 0.5, "limit": 0.25}]},
        )
    )
    entities = read_entities(path)
    assert not [k for k in entities if k.startswith("/events/markers")]
    _, text = columns(entities["/events/log"], "TextLog:text")
    assert text[-1] == ["verdict failed; tracking FAILED (0.5 vs 0.25)"]
    _, levels = columns(entities["/events/log"], "TextLog:level")
    assert levels[-1] == ["WARN"]
    for v in blueprint_views(path).values():
        if v["ViewBlueprint:class_identifier"] == ["TimeSeries"]:
            assert v["ViewContents:query"] == ["$origin/**"]


def test_recording_id_is_derived_from_the_scenario_hash():
    assert recording_id(SHA) == recording_id(SHA)
    assert recording_id(SHA) != recording_id("f" * 64)


# --- joint transforms against rerun's own URDF joint model ----------------------------------------
# (unit axes: rerun uses an axis as written, rlfj normalizes it as DART does)

JOINTS_URDF = """<?xml version="1.0"?>
<robot name="tilted">
  <link name="a"/><link name="b"/><link name="c"/>
  <joint name="rev" type="revolute">
    <parent link="a"/><child link="b"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.3 -0.7 1.1"/>
    <axis xyz="0.48 0.6 -0.64"/>
    <limit lower="-10" upper="10" effort="1" velocity="1"/>
  </joint>
  <joint name="pri" type="prismatic">
    <parent link="b"/><child link="c"/>
    <origin xyz="0.5 0 0" rpy="-0.4 0.2 0.9"/>
    <axis xyz="0.6 0 0.8"/>
    <limit lower="-10" upper="10" effort="1" velocity="1"/>
  </joint>
</robot>
"""


@pytest.mark.parametrize("name", ["rev", "pri"])
def test_joint_motion_matches_rerun_compute_transform(tmp_path, name):
    urdf = tmp_path / "tilted.urdf"
    urdf.write_text(JOINTS_URDF)
    joint = rr.urdf.UrdfTree.from_file_path(urdf).get_joint_by_name(name)
    motion = JointMotion.from_urdf(joint)
    q = np.array([-2.0, -0.3, 0.0, 0.4, 1.7])
    translation, quaternion = motion.transforms(q)
    for i, value in enumerate(q):
        ref = joint.compute_transform(float(value), clamp=False)
        ref_t = np.asarray(ref.translation.as_arrow_array().to_pylist()[0])
        ref_q = np.asarray(ref.quaternion.as_arrow_array().to_pylist()[0])
        np.testing.assert_allclose(translation[i], ref_t, atol=1e-6)
        sign = 1.0 if np.dot(quaternion[i], ref_q) >= 0 else -1.0  # q and -q are one rotation
        np.testing.assert_allclose(sign * quaternion[i], ref_q, atol=1e-6)


# --- meshes ---------------------------------------------------------------------------------------


def write_stl(path: Path) -> bytes:
    """A binary STL tetrahedron; returns the file's bytes."""
    v = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)]
    faces = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
    data = b"rlfj test tetrahedron".ljust(80, b"\0") + struct.pack("<I", len(faces))
    for f in faces:
        data += struct.pack("<3f", 0.0, 0.0, 0.0)
        for i in f:
            data += struct.pack("<3f", *v[i])
        data += b"\0\0"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return data


def mesh_urdf(tmp_path: Path, link1_mesh: str, link2_mesh: str) -> Path:
    text = PLANAR2.read_text()
    text = text.replace(
        '<geometry><box size="1.0 0.06 0.06"/></geometry>',
        f'<geometry><mesh filename="{link1_mesh}" scale="1 0.06 0.06"/></geometry>',
    ).replace(
        '<geometry><box size="1.0 0.05 0.05"/></geometry>',
        f'<geometry><mesh filename="{link2_mesh}"/></geometry>',
    )
    urdf = tmp_path / "desc" / "urdf" / "arm.urdf"
    urdf.parent.mkdir(parents=True, exist_ok=True)
    urdf.write_text(text)
    return urdf


def test_package_and_relative_stl_meshes_render_into_the_recording(tmp_path):
    pkg = tmp_path / "arm_description"
    link1 = write_stl(pkg / "meshes" / "link1.stl")
    urdf = mesh_urdf(tmp_path, "package://arm_description/meshes/link1.stl", "../meshes/link2.stl")
    link2 = write_stl(urdf.parent.parent / "meshes" / "link2.stl")
    rec = make_recorder(300)
    path = tmp_path / "run.rrd"
    sink = RerunSink(path)
    sink.start(make_info(rec, urdf, {"arm_description": pkg}))
    write_run(sink, rec, batch=100)
    sink.finish(RunOutcome("passed", True))
    verify(path)
    entities = read_entities(path)
    for link, data in (("link1", link1), ("link2", link2)):
        entity = f"/robot/planar2/visual_geometries/{link}/visual_0"
        assert static_value(entities[entity], "Asset3D:media_type") == ["model/stl"]
        assert bytes(static_value(entities[entity], "Asset3D:blob")[0]) == data
        assert static_value(entities[entity], "CoordinateFrame:frame") == [link]


def test_unknown_package_is_named_with_a_suggestion(tmp_path):
    pkg = tmp_path / "arm_description"
    write_stl(pkg / "meshes" / "link1.stl")
    urdf = mesh_urdf(
        tmp_path,
        "package://arm_descripton/meshes/link1.stl",
        "package://arm_description/meshes/link1.stl",
    )
    rec = make_recorder(10)
    sink = RerunSink(tmp_path / "run.rrd")
    with pytest.raises(ModelError, match="arm_descripton.*did you mean 'arm_description'"):
        sink.start(make_info(rec, urdf, {"arm_description": pkg}))
    sink.finish(RunOutcome("failed", False))
    verify(tmp_path / "run.rrd")  # still a complete (empty) recording


@pytest.mark.parametrize(
    ("uri", "message"),
    [
        ("package://arm_description/meshes/missing.stl", "no such file"),
        ("package://arm_description/../../outside.stl", "leaves the directory of package"),
    ],
)
def test_bad_mesh_uris_are_clear_errors(tmp_path, uri, message):
    pkg = tmp_path / "arm_description"
    write_stl(pkg / "meshes" / "link1.stl")
    write_stl(tmp_path / "outside.stl")
    urdf = mesh_urdf(tmp_path, uri, "package://arm_description/meshes/link1.stl")
    with pytest.raises(ModelError, match=message):
        RerunSink(tmp_path / "run.rrd").start(
            make_info(make_recorder(10), urdf, {"arm_description": pkg})
        )


# --- lifecycle ------------------------------------------------------------------------------------


def test_interrupted_run_leaves_a_complete_file_and_finish_is_idempotent(tmp_path):
    rec = make_recorder(3000)
    path = tmp_path / "run.rrd"
    sink = RerunSink(path)
    sink.start(make_info(rec))
    write_run(sink, rec, batch=1000, stop=1500)  # a run stopped half-way
    sink.event(Event(1.5, "interrupted", "SIGINT"))
    sink.finish(RunOutcome("interrupted", False))
    sink.finish(RunOutcome("passed", True))  # ignored
    verify(path)
    entities = read_entities(path)
    times, values = columns(entities["/plots/u"], "Scalars:scalars")
    assert len(times) == 1500
    np.testing.assert_array_equal(np.asarray(values), rec.data["u"][:1500])
    assert static_value(entities["/__properties/outcome"], "status") == ["interrupted"]
    with pytest.raises(RlfjError, match="finished"):
        sink.write(rec.batch(1500, 1600, 0, 0))


def test_start_removes_an_earlier_runs_recording(tmp_path):
    path = tmp_path / "run.rrd"
    path.write_bytes(b"an earlier run's recording")
    rec = make_recorder(300)
    sink = RerunSink(path)
    sink.start(make_info(rec))
    assert not path.exists()  # removed as the run starts: finish's rename replaces nothing
    write_run(sink, rec, batch=100)
    sink.finish(RunOutcome("passed", True))
    verify(path)
    assert len(columns(read_entities(path)["/plots/u"], "Scalars:scalars")[0]) == 300


def test_finish_without_start_is_harmless(tmp_path):
    RerunSink(tmp_path / "run.rrd").finish(RunOutcome("failed", False))
    with pytest.raises(RlfjError, match="not started"):
        RerunSink(tmp_path / "other.rrd").event(Event(0.0, "fault_start", "x"))


# --- viewing --------------------------------------------------------------------------------------


def test_view_run_without_recording_is_a_clear_error(tmp_path):
    with pytest.raises(RlfjError, match=r"no rerun recording.*run\.rrd"):
        view_run(tmp_path)
    with pytest.raises(RlfjError, match="no such directory"):
        view_run(tmp_path / "missing")


def test_view_run_spawns_the_viewer_on_the_file(tmp_path, monkeypatch):
    (tmp_path / "run.rrd").write_bytes(b"")
    calls = []

    class FakePopen:
        def __init__(self, args, **kwargs):
            calls.append(args)

    monkeypatch.setattr(rerun_sink.subprocess, "Popen", FakePopen)
    view_run(tmp_path)
    assert calls == [[str(RERUN), str(tmp_path / "run.rrd")]]


# --- buffering ------------------------------------------------------------------------------------


def recording_content(path: Path) -> dict[str, list]:
    """Per temporal entity: its (time, component values) rows, time-sorted."""
    out: dict[str, list] = {}
    for entity, chunks in read_entities(path).items():
        rows: list = []
        for chunk in chunks:
            if chunk.is_static:
                continue
            d = chunk.to_record_batch().to_pydict()
            names = sorted(k for k in d if ":" in k)
            for i, t in enumerate(d["sim_time"]):
                rows.append((t, [d[k][i] for k in names]))
        if rows:
            out[entity] = sorted(rows, key=lambda r: r[0])
    return out


def test_buffering_sends_everything_once_whatever_the_buffer(tmp_path):
    rec = make_recorder(2500)
    paths = {}
    for buffer_rows in (1, 1500, rerun_sink.BUFFER_ROWS):
        path = paths[buffer_rows] = tmp_path / f"b{buffer_rows}" / "run.rrd"
        sink = RerunSink(path, buffer_rows=buffer_rows)
        sink.start(make_info(rec))
        held = 0
        for k, end in ((0, 1000), (1000, 1200), (1200, 2200), (2200, 2500)):
            pose0, pose1 = -(-k // POSE_EVERY), -(-end // POSE_EVERY)
            sink.write(rec.batch(k, end, pose0, pose1))
            # batches are held until buffer_rows samples have arrived, then sent at once
            held = 0 if held + end - k >= buffer_rows else held + end - k
            assert sink._pending.rows == held
        sink.event(Event(1.2, "fault_start", "payload"))
        sink.flush()  # the loop has ended: what is held is sent
        assert sink._pending.rows == 0
        sink.finish(RunOutcome("passed", True))
    reference = recording_content(paths[1])
    assert len(reference["/world/path/actual"]) == 4  # a strip per batch
    for buffer_rows in (1500, rerun_sink.BUFFER_ROWS):
        assert recording_content(paths[buffer_rows]) == reference


def test_legend_names_drop_what_every_joint_shares():
    from rlfj.outputs.sinks.rerun_sink import legend_names

    ur = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint"]
    assert legend_names(ur) == ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1"]
    assert legend_names(["panda_joint1", "panda_joint2"]) == ["joint1", "joint2"]
    assert legend_names(["joint1", "joint2"]) == ["joint1", "joint2"]  # no separator to cut at
    assert legend_names(["elbow_joint"]) == ["elbow_joint"]
    assert legend_names(["a_joint", "a_joint"]) == ["a_joint", "a_joint"]  # would be empty


def test_a_joint_has_one_colour_in_every_per_joint_plot(full_run):
    entities = full_run[2]
    colours = [static_value(entities[f"/plots/{e}"], "SeriesLines:colors") for e in ("u", "E")]
    assert colours[0] == colours[1] and len(set(colours[0])) == 2


@pytest.mark.slow  # rerun's gRPC client waits seconds for a viewer that is not there
def test_a_live_run_writes_the_same_recording_when_no_viewer_answers(tmp_path):
    """Streaming live (to an address where no viewer listens) changes nothing in run.rrd: the
    file gets every sample, as without a viewer."""
    import socket

    from rlfj.outputs.sinks.rerun_sink import LiveView, live_url

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert live_url(str(port)) == f"rerun+http://127.0.0.1:{port}/proxy"
    assert live_url("host:9876") == "rerun+http://host:9876/proxy"
    rec = make_recorder(2500)
    paths = {}
    for name, live in (
        ("plain", None),
        ("live", LiveView(live_url(str(port)), flush_timeout_s=0.5)),
    ):
        path = paths[name] = tmp_path / name / "run.rrd"
        sink = RerunSink(path, buffer_rows=700, live=live)
        sink.start(make_info(rec))
        write_run(sink, rec, batch=500)
        sink.event(Event(1.2, "fault_start", "payload"))
        sink.finish(RunOutcome("passed", True))
        verify(path)
    assert recording_content(paths["live"]) == recording_content(paths["plain"])


@pytest.mark.slow  # rerun's gRPC client waits seconds for a viewer that is not there
def test_the_live_queue_drops_for_the_viewer_and_never_blocks(monkeypatch):
    """While the viewer's thread is stuck (a viewer that does not keep up), further calls are
    dropped, not waited for; the thread takes the queued ones once it can."""
    import threading

    from rlfj.outputs.sinks.rerun_sink import LiveView, _LiveStream

    monkeypatch.setattr(rerun_sink, "LIVE_QUEUE_CALLS", 2)
    live = _LiveStream(LiveView("rerun+http://127.0.0.1:9/proxy", flush_timeout_s=0.5), "id")
    stuck, done = threading.Event(), []
    live.put(lambda _rec: stuck.wait())  # the thread takes it and waits
    while not live.queue.empty():  # until the thread has taken the first call
        threading.Event().wait(0.01)
    for k in range(6):
        live.put(lambda _rec, k=k: done.append(k))
    assert live.dropped == 4 and live.queue.qsize() == 2
    stuck.set()
    live.close()
    assert done == [0, 1]
