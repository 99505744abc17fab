"""The rerun recording of a run (``run.rrd``): the animated robot, the paths, the signals.

One :class:`RerunSink` writes one ``.rrd`` file through its own :class:`rerun.RecordingStream`
(no global recording, no viewer, no network). What it holds:

* the robot, logged from the URDF with :class:`rerun.urdf.UrdfTree` (visual meshes embedded,
  ``package://`` and relative mesh paths resolved against ``RunInfo.package_dirs``), animated by
  one :class:`rerun.Transform3D` per actuated joint, computed from the recorded link angles
  ``theta`` at the times of the recorded link poses (the loop's 3-D clock);
* the desired and the actual end-effector paths (groups ``p_d`` and ``p``) as 3-D line strips:
  one entity per path, one strip per batch logged at the batch's last sample, each starting
  at the previous one's last point; the blueprint gives both entities a visible time range
  from the start to the time cursor, so the path grows with the cursor (rerun's way of
  drawing trails);
* time series on the ``sim_time`` timeline: ``e_norm`` with the radius of every ``error_ball``
  criterion, ``u``, ``tau_J`` and ``E = T_d - T`` per joint, ``f_norm``, ``A_norm``, ``B_norm``;
* the run's events as lines of a text log (``events/log``): its start, every fault's start and
  end, a divergence or a singularity, and the verdict at the end; the loop's events are also
  markers (``events/markers/<kind>``) in every plot;
* the resolved scenario as a text document (``scenario``), world axes (``world/axes``) scaled to
  the arm, recording properties ``scenario`` (name, sha256) and, at finish, ``outcome``;
* a blueprint, sent at :meth:`RerunSink.finish` when the run's extent and events are known: the
  3-D view framed on the arm and both paths (:mod:`rlfj.outputs.sinks.view3d`), the event log and
  the
  scenario under it, the plots beside it (in two columns for arms of more than four joints, so
  that every joint's legend entry fits), their legends in the top right corner.

Every sample is written with :meth:`rerun.RecordingStream.send_columns`. The sink keeps copies of
the batches it is given until it holds ``buffer_rows`` samples (and at :meth:`RerunSink.finish`),
then sends them with one call per entity (one per path strip): rerun's cost is mostly per call,
and far fewer, larger chunks also leave its encoder threads less to do. :func:`view_run` opens a
run's recording in the rerun viewer.
"""

from __future__ import annotations

import json
import math
import os
import queue
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray
from rerun.urdf import UrdfJoint, UrdfTree

from rlfj.errors import ModelError, RlfjError, did_you_mean
from rlfj.loop.record import F64, Batch, Event
from rlfj.model.urdf import Element, parse_xml, resolve_mesh_uri, write_urdf
from rlfj.outputs.report.svgplot import CYCLE as PALETTE
from rlfj.outputs.sinks.base import RunInfo, RunOutcome, Sink, remove_earlier_output
from rlfj.outputs.sinks.view3d import Camera, Points, chain_reach, frame, up_from_gravity
from rlfj.verdicts.outcome import RunSummary, Status

RRD_NAME = "run.rrd"
APPLICATION_ID = "rlfj"
TIMELINE = "sim_time"

ROBOT_ROOT = "robot"  # the URDF tree is logged under robot/<robot name>/...
JOINTS_ROOT = "robot/joints"  # one entity of Transform3D rows per animated joint
PATHS_ROOT = "world/path"  # world/path/{desired,actual}: a strip per batch
AXES = "world/axes"  # the world axes at the root frame, scaled to the arm
SCENARIO = "scenario"  # the resolved scenario, a text document
PLOTS_ROOT = "plots"
EVENTS_LOG = "events/log"
EVENT_MARKERS = "events/markers"  # events/markers/<kind>: a SeriesPoints marker per event

# entity under plots/ -> the groups whose columns it plots, side by side
SERIES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("error/e_norm", ("e_norm",)),
    ("u", ("u",)),
    ("tau_J", ("tau_J",)),
    ("E", ("E",)),  # E = T_d - T
    ("adaptive", ("f_norm", "A_norm", "B_norm")),
)

# path entity under world/path/ -> group, color
PATHS = (("desired", "p_d", [60, 180, 75]), ("actual", "p", [230, 120, 20]))

_MARKERS = {
    "fault_start": rr.components.MarkerShape.Up,
    "fault_end": rr.components.MarkerShape.Down,
    "diverged": rr.components.MarkerShape.Cross,
}
_NOT_A_NAME = re.compile(r"[^A-Za-z0-9_\-]+")
BUFFER_ROWS = 10_000  # control samples held before they are sent to rerun
# the colour of joint k in every per-joint plot (u, tau_J, E): the report's palette (tab10)
JOINT_COLOURS = [tuple(int(c[i : i + 2], 16) for i in (1, 3, 5)) for c in PALETTE]
MARKER_COLOUR = (235, 235, 235)  # event markers: in no joint's colour (their shape tells them)
SINGLE_COLUMN_JOINTS = 4  # more joints: the plots take two columns (taller plots, whole legends)
F32 = NDArray[np.float32]


def rrd_path(run_dir: Path) -> Path:
    """Where a run directory keeps its rerun recording."""
    return Path(run_dir) / RRD_NAME


def recording_id(scenario_sha256: str) -> str:
    """The recording id of a scenario: a UUID made of the first 128 bits of its SHA-256."""
    return str(uuid.UUID(hex=scenario_sha256[:32]))


def _nanos(t_s: F64) -> F64:
    """Seconds to integer nanoseconds (rounded, not truncated), as ``timedelta64[ns]``."""
    return (
        np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64).astype("timedelta64[ns]")
    )


# --- joint transforms -------------------------------------------------------------------------


def _quat_mul(a: F64, b: F64) -> F64:
    """Hamilton product ``a ⊗ b`` of quaternions stored ``xyzw`` (broadcast over leading axes)."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b), -1, 0)
    return np.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        axis=-1,
    )


def _quat_rpy(rpy: tuple[float, float, float]) -> F64:
    """URDF ``rpy`` (fixed axes x, then y, then z: R = Rz(yaw) Ry(pitch) Rx(roll)) as ``xyzw``."""
    r, p, y = rpy
    qx = np.array([math.sin(r / 2), 0.0, 0.0, math.cos(r / 2)])
    qy = np.array([0.0, math.sin(p / 2), 0.0, math.cos(p / 2)])
    qz = np.array([0.0, 0.0, math.sin(y / 2), math.cos(y / 2)])
    return _quat_mul(qz, _quat_mul(qy, qx))


def _rotate(q: F64, v: F64) -> F64:
    """Rotate the vector ``v`` by the unit quaternion ``q`` (``xyzw``)."""
    u, w = q[:3], q[3]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


@dataclass(frozen=True)
class JointMotion:
    """The parent→child transform of one URDF joint as a function of its value ``q``.

    With the joint origin ``(xyz, R_o)`` and unit axis ``a`` (normalized, as DART does):
    revolute and continuous ``T(q) = (xyz, R_o · Rot(a, q))``;
    prismatic ``T(q) = (xyz + R_o a q, R_o)``.
    """

    joint: str
    parent_frame: str
    child_frame: str
    kind: str  # "revolute" | "prismatic"
    origin_xyz: F64
    origin_quat: F64  # xyzw
    axis: F64  # unit vector, joint frame

    @classmethod
    def from_urdf(cls, joint: UrdfJoint, frame_prefix: str = "") -> JointMotion:
        kind = "revolute" if joint.joint_type in ("revolute", "continuous") else joint.joint_type
        if kind not in ("revolute", "prismatic"):
            raise ModelError(
                f"joint '{joint.name}' is {joint.joint_type}:"
                " only revolute, continuous and prismatic joints move"
            )
        axis = np.asarray(joint.axis, dtype=np.float64)
        norm = float(np.linalg.norm(axis))
        if norm == 0.0:
            raise ModelError(f"joint '{joint.name}' has a zero axis")
        return cls(
            joint=joint.name,
            parent_frame=frame_prefix + joint.parent_link,
            child_frame=frame_prefix + joint.child_link,
            kind=kind,
            origin_xyz=np.asarray(joint.origin_xyz, dtype=np.float64),
            origin_quat=_quat_rpy(joint.origin_rpy),
            axis=axis / norm,
        )

    def transforms(self, q: F64) -> tuple[F64, F64]:
        """Translations (N, 3) and quaternions (N, 4; xyzw) of the child in the parent frame."""
        q = np.asarray(q, dtype=np.float64)
        n = q.shape[0]
        if self.kind == "revolute":
            half = 0.5 * q
            q_axis = np.empty((n, 4))
            q_axis[:, :3] = np.sin(half)[:, None] * self.axis
            q_axis[:, 3] = np.cos(half)
            return np.broadcast_to(self.origin_xyz, (n, 3)), _quat_mul(self.origin_quat, q_axis)
        shift = _rotate(self.origin_quat, self.axis)
        return self.origin_xyz + q[:, None] * shift, np.broadcast_to(self.origin_quat, (n, 4))

    def columns(self, q: F64) -> rr.ComponentColumnList:
        translation, quaternion = self.transforms(q)
        n = len(q)
        return rr.Transform3D.columns(
            translation=np.ascontiguousarray(translation),
            quaternion=np.ascontiguousarray(quaternion),
            parent_frame=pa.repeat(self.parent_frame, n),
            child_frame=pa.repeat(self.child_frame, n),
        )


# --- URDF with resolvable mesh paths ------------------------------------------------------------


def _mesh_file(uri: str, urdf_dir: Path, package_dirs: dict[str, Path]) -> Path:
    """The file of a mesh URI (:func:`rlfj.model.urdf.resolve_mesh_uri`), which must exist."""
    path = resolve_mesh_uri(uri, urdf_dir, package_dirs)
    if not path.is_file():
        raise ModelError(f"mesh '{uri}': no such file {path}")
    return path


def urdf_with_absolute_meshes(
    urdf_text: str,
    urdf_dir: Path,
    package_dirs: dict[str, Path],
    root: Element | None = None,
) -> str:
    """The URDF text with every mesh filename replaced by the absolute path of its file
    (``root``: the text's parsed tree, :attr:`rlfj.model.urdf.UrdfInfo.root`, when the caller
    has it; else the text is parsed here, by the same parser)."""
    if root is None:
        root = parse_xml(urdf_text, "URDF")
    return write_urdf(root, mesh_file=lambda uri: str(_mesh_file(uri, urdf_dir, package_dirs)))


def load_urdf_tree(info: RunInfo) -> UrdfTree:
    """Parse ``info.urdf_text`` into a rerun UrdfTree whose meshes rerun can open."""
    text = urdf_with_absolute_meshes(
        info.urdf_text,
        Path(info.urdf_path).parent,
        dict(info.package_dirs),
        info.urdf.root if info.urdf is not None else None,
    )
    with tempfile.TemporaryDirectory(prefix="rlfj-urdf-") as tmp:
        path = Path(tmp) / Path(info.urdf_path).name
        path.write_text(text)
        try:
            return UrdfTree.from_file_path(path, ROBOT_ROOT)
        except Exception as exc:  # the bindings raise plain exceptions
            raise ModelError(f"{info.urdf_path}: rerun cannot load the URDF: {exc}") from exc


# --- the sink -----------------------------------------------------------------------------------


def _entity_name(text: str) -> str:
    return _NOT_A_NAME.sub("_", text).strip("_") or "event"


def _first_conversion() -> None:
    """pyarrow's first conversion, without pandas: pyarrow then asks once whether pandas is
    there (importing it, 0.4 s, for a writer that never uses it); told no, it imports pandas
    only when something asks it for pandas later."""
    if "pandas" in sys.modules:
        pa.array(np.zeros(1))
        pa.scalar(0.0)
        return
    no_pandas = _NoPandas()
    sys.meta_path.insert(0, no_pandas)  # `import pandas` fails meanwhile
    try:
        pa.array(np.zeros(1))
        pa.scalar(0.0)  # (rerun's AnyValues convert scalars: a path of its own)
    finally:
        sys.meta_path.remove(no_pandas)


class _NoPandas:
    """A finder that says pandas is not there (a ``sys.meta_path`` entry)."""

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> None:
        if name == "pandas" or name.startswith("pandas."):
            raise ImportError("pandas is not imported here")


class _Arrow:
    """A ready pyarrow array as a rerun component batch (rerun's ``ComponentBatchLike``)."""

    def __init__(self, array: pa.Array) -> None:
        self.array = array

    def as_arrow_array(self) -> pa.Array:
        return self.array


class _StripColumn:
    """``LineStrips3D:strips`` with one strip per row, built straight from their points
    (rerun's own conversion costs several times more per call)."""

    _template: Any = None  # rerun's own column of one strip, made once per process

    def __init__(self) -> None:
        template = _StripColumn.template()
        self.descriptor = template.descriptor
        self.strip_type = template.component_batch.as_arrow_array().type
        self.point_type = self.strip_type.value_type

    @classmethod
    def template(cls) -> Any:
        """rerun's column of one strip (its first conversion costs half a second; the
        writer's preload pays it while the run builds)."""
        if cls._template is None:
            (cls._template,) = rr.LineStrips3D.columns(strips=np.zeros((1, 2, 3), np.float32))
        return cls._template

    def __call__(self, strips: list[F32]) -> rr.ComponentColumn:
        flat = pa.array(np.concatenate([np.asarray(p, dtype=np.float32) for p in strips]).ravel())
        offsets = np.concatenate([[0], np.cumsum([len(p) for p in strips])]).astype(np.int32)
        rows = pa.ListArray.from_arrays(
            pa.array(offsets),
            pa.FixedSizeListArray.from_arrays(flat, type=self.point_type),
            type=self.strip_type,
        )
        return rr.ComponentColumn(self.descriptor, _Arrow(rows))


@dataclass
class _Pending:
    """Copies of what the sink was given since it last sent to rerun."""

    t: list[F64] = field(default_factory=list)  # sample times, one array per batch
    series: dict[str, list[F64]] = field(default_factory=dict)  # entity -> (n, k) blocks
    # path name -> (time, points) of its strip of each batch
    strips: dict[str, list[tuple[float, F32]]] = field(default_factory=dict)
    pose_t: list[F64] = field(default_factory=list)
    theta: list[F64] = field(default_factory=list)  # theta at the pose times
    rows: int = 0


@dataclass(frozen=True)
class _Ball:
    entity: str
    radius: float
    after: float
    before: float


class RerunSink(Sink):
    """Writes a run's rerun recording to ``path`` (normally ``RUN_DIR/run.rrd``).

    Lifecycle as for every :class:`Sink`: ``start`` once, ``write`` per batch, ``event`` per event,
    ``finish`` once (a second call does nothing). After ``finish`` the file is complete (it passes
    ``rerun rrd verify``), whatever was written before. Until then the recording is
    ``run.rrd.part``; ``finish`` renames it, so a final name never holds a half-written file.
    Batches are sent to rerun once ``buffer_rows`` samples have arrived, and at ``finish``.
    """

    def __init__(
        self, path: Path, buffer_rows: int = BUFFER_ROWS, live: LiveView | None = None
    ) -> None:
        self.path = Path(path)
        self.live = live
        self.buffer_rows = buffer_rows
        self.part_path = self.path.with_name(self.path.name + ".part")  # renamed by finish()
        self._rec: rr.RecordingStream | None = None
        self._file_rec: rr.RecordingStream | None = None  # what writes run.rrd
        self._live: _LiveStream | None = None
        self._finished = False
        self._ending_sent = False  # the error balls, camera and blueprint (flush or finish)
        self._motions: list[tuple[int, JointMotion]] = []  # (column of theta, motion)
        self._balls: list[_Ball] = []
        self._series: list[tuple[str, tuple[str, ...]]] = []  # (entity, groups in the layout)
        self._root_frame = ""
        self._last_p: dict[str, F64] = {}  # last point of each path, to join the strips
        self._event_kinds: set[str] = set()
        self._pending = _Pending()
        self._strip_column = _StripColumn()
        self._robot_name: str | None = None  # set once the URDF is logged
        self._n_joints = 0
        self._up = up_from_gravity((0.0, 0.0, -9.81))
        self._arm = Points(per_call=64)  # link origins of 4 poses a batch
        self._path = Points()  # both paths' points
        self._base: F64 | None = None  # the first link's origin at the first pose
        self._reach = math.inf  # link origins and path points farther from the base are ignored
        self._t_last = 0.0
        self._duration_s = 0.0

    @classmethod
    def preload(cls) -> None:
        _first_conversion()
        _StripColumn.template()

    # lifecycle

    def start(self, info: RunInfo) -> None:
        if self._rec is not None:
            raise RlfjError(f"{self.path}: RerunSink.start called twice")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        rec = rr.RecordingStream(
            APPLICATION_ID,
            recording_id=recording_id(info.scenario_sha256),
            send_properties=False,  # no wall-clock start time: same scenario, same recording
        )
        remove_earlier_output(self.path)
        rec.save(self.part_path)  # first, so that finish() leaves a valid file even if start fails
        self._file_rec = rec
        if self.live is not None:  # every call repeated to the viewer, by a queue that drops
            self._live = _LiveStream(self.live, recording_id(info.scenario_sha256))
            rec = _Tee(rec, self._live)  # type: ignore[assignment]
        self._rec = rec
        tree = load_urdf_tree(info)
        self._root_frame = tree.root_link().name
        self._up = up_from_gravity(info.gravity)
        self._n_joints = len(info.layout.joints)
        for name, _, color in PATHS:  # each path's frame and style, once
            rec.send_columns(
                f"{PATHS_ROOT}/{name}",
                indexes=[],
                columns=[
                    *rr.CoordinateFrame.columns(frame=[self._root_frame]),
                    *rr.LineStrips3D.columns(colors=[color], radii=[-1.5]),  # 1.5 UI points
                ],
            )
        self._motions = self._joint_motions(tree, info)
        self._balls = self._error_balls(info)
        present = {g.name for g in info.layout.groups}
        for entity, groups in SERIES:
            kept = tuple(g for g in groups if g in present)
            if kept:
                self._series.append((f"{PLOTS_ROOT}/{entity}", kept))

        rec.send_recording_name(info.scenario_name)
        rec.send_property(
            "scenario",
            rr.AnyValues(
                name=info.scenario_name, sha256=info.scenario_sha256, urdf=str(info.urdf_path)
            ),
        )
        if info.versions:
            versions: dict[str, Any] = {k: str(v) for k, v in info.versions.items()}
            rec.send_property("versions", rr.AnyValues(**versions))
        rec.log(SCENARIO, rr.TextDocument(info.scenario_yaml, media_type="text/plain"), static=True)
        tree.log_urdf_to_recording(self._file_rec)
        if self._live is not None:
            self._live.put(tree.log_urdf_to_recording)
        self._robot_name = tree.name
        self._log_series_styles(info)
        # the error balls span the run: written at finish, so that the timeline of a viewer
        # watching live ends at the latest sample (its cursor follows the run), not at the end
        self._duration_s = info.duration_s
        self._log_text(
            0.0,
            f"start {info.scenario_name}: {self._n_joints} joints, {info.duration_s:g} s"
            f" simulated, control at {info.control_rate_hz:g} Hz",
            "INFO",
        )

    def write(self, batch: Batch) -> None:
        rec = self._stream()
        n = len(batch.t)
        if n == 0:
            return
        pending = self._pending
        pending.t.append(batch.t.copy())
        for entity, groups in self._series:
            block = np.hstack([batch.data[g] for g in groups])  # a copy
            pending.series.setdefault(entity, []).append(block)
        self._keep_paths(batch)
        self._keep_joints(batch)
        self._keep_extent(batch)
        self._t_last = float(batch.t[-1])
        pending.rows += n
        if pending.rows >= self.buffer_rows:
            self._send(rec)

    def event(self, ev: Event) -> None:
        rec = self._stream()
        t = rr.TimeColumn(TIMELINE, duration=_nanos(np.array([ev.t])))
        text = f"{ev.kind} {ev.name}" + (f": {ev.detail}" if ev.detail else "")
        level = "WARN" if ev.kind in ("diverged", "singular") else "INFO"
        self._log_text(ev.t, text, level)
        kind = _entity_name(ev.kind)
        entity = f"{EVENT_MARKERS}/{kind}"
        if kind not in self._event_kinds:
            self._event_kinds.add(kind)
            marker = _MARKERS.get(ev.kind, rr.components.MarkerShape.Diamond)
            rec.log(
                entity,
                rr.SeriesPoints(
                    names=ev.kind, markers=marker, marker_sizes=6.0, colors=MARKER_COLOUR
                ),
                static=True,
            )
        rec.send_columns(entity, indexes=[t], columns=rr.Scalars.columns(scalars=np.zeros(1)))

    def flush(self) -> None:
        """Send the samples held back (see ``buffer_rows``). The runner flushes once, when the
        loop is over: the records of the recording's end that do not need the outcome (the
        error balls, the camera, the blueprint) are sent then, while the run is evaluated."""
        if self._rec is not None and not self._finished:
            self._send(self._rec)
            self._send_ending()

    def _send_ending(self) -> None:
        rec = self._rec
        if rec is None or self._ending_sent:
            return
        self._ending_sent = True
        self._write_balls(0.0, self._duration_s)
        if self._robot_name is not None:
            camera = self._camera()
            self._log_axes(camera)
            rec.send_blueprint(self._blueprint(self._robot_name, camera))

    def finish(self, outcome: RunOutcome) -> None:
        if self._finished:
            return
        self._finished = True
        rec = self._rec
        if rec is None:
            return
        try:
            self._send(rec)
            passed = outcome.passed
            level = "INFO" if passed else "ERROR" if outcome.status == Status.DIVERGED else "WARN"
            self._log_text(self._t_last, verdict_text(outcome), level)
            self._send_ending()
            rec.send_property(
                "outcome",
                rr.AnyValues(
                    status=outcome.status,
                    passed=outcome.passed,
                    summary=json.dumps(outcome.summary, sort_keys=True, default=str),
                ),
            )
        finally:
            assert self._file_rec is not None
            self._file_rec.flush()
            self._file_rec.disconnect()  # finalizes the file: footer and manifest
            if self._live is not None:
                self._live.close()
        os.replace(self.part_path, self.path)  # a final name never holds a half-written file

    # helpers

    def _stream(self) -> rr.RecordingStream:
        if self._rec is None or self._finished:
            state = "finished" if self._finished else "not started"
            raise RlfjError(f"{self.path}: the rerun sink is {state}")
        return self._rec

    def _log_text(self, t: float, text: str, level: str) -> None:
        assert self._rec is not None
        self._rec.send_columns(
            EVENTS_LOG,
            indexes=[rr.TimeColumn(TIMELINE, duration=_nanos(np.array([t])))],
            columns=rr.TextLog.columns(text=[text], level=[level]),
        )

    def _camera(self) -> Camera:
        base = self._base if self._base is not None else np.zeros(3)
        return frame(self._arm, self._path, base, self._up)

    def _log_axes(self, camera: Camera) -> None:
        """The world axes at the root frame, as long as the camera says (not rerun's 1 m)."""
        assert self._rec is not None
        self._rec.send_columns(
            AXES,
            indexes=[],
            columns=[
                *rr.CoordinateFrame.columns(frame=[self._root_frame]),
                *rr.TransformAxes3D.columns(axis_length=[camera.axis_length_m]),
            ],
        )

    @staticmethod
    def _joint_motions(tree: UrdfTree, info: RunInfo) -> list[tuple[int, JointMotion]]:
        names = list(info.layout.group("theta").labels)
        urdf_joints = [j.name for j in tree.joints()]
        motions = []
        for col, name in enumerate(names):
            joint = tree.get_joint_by_name(name)
            if joint is None:
                raise ModelError(
                    f"{info.urdf_path}: no joint '{name}' in the URDF"
                    + did_you_mean(name, urdf_joints)
                )
            motions.append((col, JointMotion.from_urdf(joint)))
        return motions

    @staticmethod
    def _error_balls(info: RunInfo) -> list[_Ball]:
        balls = []
        for i, c in enumerate(info.criteria):
            if c.get("type") != "error_ball" or c.get("radius") is None:
                continue
            after = c.get("after")
            before = c.get("before")
            balls.append(
                _Ball(
                    entity=f"{PLOTS_ROOT}/error/ball_{i}",
                    radius=float(c["radius"]),
                    after=-math.inf if after is None else float(after),
                    before=math.inf if before is None else float(before),
                )
            )
        return balls

    def _log_series_styles(self, info: RunInfo) -> None:
        rec = self._stream()
        joints = tuple(info.layout.joints)
        for entity, groups in self._series:
            names = [c for g in groups for c in info.layout.group(g).columns]
            labels = info.layout.group(groups[0]).labels
            if len(groups) == 1 and labels:
                names = legend_names(labels)  # u.j1 -> j1; shoulder_pan_joint -> shoulder_pan
            if len(groups) == 1 and tuple(labels) == joints:  # a joint keeps its colour
                colors = [JOINT_COLOURS[k % len(JOINT_COLOURS)] for k in range(len(joints))]
                rec.log(entity, rr.SeriesLines(names=names, colors=colors), static=True)
            else:
                rec.log(entity, rr.SeriesLines(names=names), static=True)
        for ball in self._balls:
            rec.log(
                ball.entity,
                rr.SeriesLines(names=f"ball r={ball.radius:g}", colors=[200, 60, 60], widths=1.0),
                static=True,
            )

    def _write_balls(self, t0: float, t1: float) -> None:
        """Each error ball as a constant line over its window within [t0, t1]."""
        rec = self._rec
        assert rec is not None
        for ball in self._balls:
            lo, hi = max(t0, ball.after), min(t1, ball.before)
            if lo > hi:
                continue
            times = np.array([lo, hi]) if hi > lo else np.array([lo])
            rec.send_columns(
                ball.entity,
                indexes=[rr.TimeColumn(TIMELINE, duration=_nanos(times))],
                columns=rr.Scalars.columns(scalars=np.full(len(times), ball.radius)),
            )

    def _keep_paths(self, batch: Batch) -> None:
        """One strip per batch for each path, starting at the previous batch's last point."""
        t_last = float(batch.t[-1])
        for name, group, _ in PATHS:
            points = batch.data.get(group)
            if points is None:
                continue
            last = self._last_p.get(group)
            strip = points if last is None else np.vstack((last, points))
            self._last_p[group] = points[-1:].copy()
            self._pending.strips.setdefault(name, []).append((t_last, strip.astype(np.float32)))

    def _keep_extent(self, batch: Batch) -> None:
        """Grow the boxes of the arm (link origins) and of the paths, for the camera."""
        if len(batch.pose_t) and batch.poses.shape[1] > 0:
            origins = batch.poses[:, :, :3]  # (M, L, 3)
            if self._base is None:  # the first pose: the run's initial configuration
                first = origins[0]
                if np.all(np.isfinite(first[0])):
                    self._base = first[0].copy()
                    self._reach = 2.0 * chain_reach(first) + 1.0
            for k in np.unique(np.linspace(0, len(origins) - 1, 4).round().astype(int)):
                self._arm.add(origins[k], self._base, self._reach)  # 4 poses a batch
        for _, group, _ in PATHS:
            points = batch.data.get(group)
            if points is not None:
                self._path.add(points, self._base, self._reach)

    def _keep_joints(self, batch: Batch) -> None:
        """theta of the latest sample at each pose time (the joint transforms' clock)."""
        if len(batch.pose_t) == 0 or not self._motions:
            return
        idx = np.searchsorted(batch.t, batch.pose_t, side="right") - 1
        idx = np.clip(idx, 0, len(batch.t) - 1)
        self._pending.pose_t.append(batch.pose_t.copy())
        self._pending.theta.append(batch.data["theta"][idx])  # fancy indexing copies

    def _send(self, rec: rr.RecordingStream) -> None:
        """Send everything pending: one call per entity (and per path strip)."""
        pending, self._pending = self._pending, _Pending()
        if pending.t:
            t = rr.TimeColumn(TIMELINE, duration=_nanos(np.concatenate(pending.t)))
            for entity, blocks in pending.series.items():
                values = np.concatenate(blocks)
                rec.send_columns(entity, indexes=[t], columns=rr.Scalars.columns(scalars=values))
        for name, strips in pending.strips.items():  # one call per path: a row per strip
            rec.send_columns(
                f"{PATHS_ROOT}/{name}",
                indexes=[
                    rr.TimeColumn(TIMELINE, duration=_nanos(np.array([t for t, _ in strips])))
                ],
                columns=[self._strip_column([p for _, p in strips])],
            )
        if pending.pose_t:
            t = rr.TimeColumn(TIMELINE, duration=_nanos(np.concatenate(pending.pose_t)))
            theta = np.concatenate(pending.theta)
            for col, motion in self._motions:
                rec.send_columns(
                    f"{JOINTS_ROOT}/{motion.joint}",
                    indexes=[t],
                    columns=motion.columns(theta[:, col]),
                )

    def _blueprint(self, robot_name: str, camera: Camera) -> rrb.Blueprint:
        legend = rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=True)
        contents = ["$origin/**"]
        if self._event_kinds:  # a marker per loop event (faults, divergence) in every plot
            contents.append(f"/{EVENT_MARKERS}/**")

        def plot(name: str, entity: str) -> rrb.TimeSeriesView:
            return rrb.TimeSeriesView(
                name=name, origin=f"/{PLOTS_ROOT}/{entity}", contents=contents, plot_legend=legend
            )

        per_joint = [
            plot("motor torque u [N m]", "u"),
            plot("joint torque τ_J [N m]", "tau_J"),
            plot("torque error T_d − T [N m]", "E"),
        ]
        error = plot("tracking error ‖e‖", "error")
        adaptive = plot("‖f‖, ‖A‖, ‖B‖", "adaptive")
        if self._n_joints <= SINGLE_COLUMN_JOINTS:
            plots: list[rrb.Container] = [rrb.Vertical(error, *per_joint, adaptive)]
        else:  # at most three plots a column: tall enough for a legend entry per joint
            plots = [rrb.Vertical(error, *per_joint[:2]), rrb.Vertical(per_joint[2], adaptive)]

        robot = f"/{ROBOT_ROOT}/{robot_name}"
        # the paths show every strip up to the time cursor (the robot, its latest pose)
        trail = rrb.VisibleTimeRanges(
            timeline=TIMELINE,
            start=rrb.TimeRangeBoundary.infinite(),
            end=rrb.TimeRangeBoundary.cursor_relative(),
        )
        view3d = rrb.Spatial3DView(
            name="robot",
            origin="/",
            contents=[f"/{ROBOT_ROOT}/**", f"/{PATHS_ROOT}/**", f"/{AXES}"],
            spatial_information=rrb.SpatialInformation(
                target_frame=self._root_frame,
                show_axes=False,  # rerun's are 1 m whatever the arm: world/axes instead
                axes=getattr(rr.ViewCoordinates, camera.up_axis),
            ),
            eye_controls=rrb.EyeControls3D(
                kind=rrb.Eye3DKind.Orbital,
                position=camera.position,
                look_target=camera.target,
                eye_up=camera.up,
            ),
            line_grid=rrb.LineGrid3D(visible=True, spacing=camera.grid_spacing_m),
            overrides={
                f"{robot}/collision_geometries": rrb.EntityBehavior(visible=False),
                **{f"/{PATHS_ROOT}/{name}": trail for name, _, _ in PATHS},
            },
        )
        below = rrb.Horizontal(
            rrb.TextLogView(
                name="events",
                origin=f"/{EVENTS_LOG}",
                columns=rrb.TextLogColumns(  # one entity: its path says nothing
                    text_log_columns=[
                        rrb.encodings.TextLogColumn(rrb.encodings.TextLogColumnKind.LogLevel),
                        rrb.encodings.TextLogColumn(rrb.encodings.TextLogColumnKind.Body),
                    ]
                ),
            ),
            rrb.TextDocumentView(name="scenario", origin=f"/{SCENARIO}"),
            column_shares=[3, 2],
        )
        left = rrb.Vertical(view3d, below, row_shares=[3, 1])
        return rrb.Blueprint(
            rrb.Horizontal(left, *plots, column_shares=[len(plots) + 1, *[1.25] * len(plots)]),
            collapse_panels=True,
        )


def legend_names(labels: Sequence[str]) -> list[str]:
    """Shorter legend entries: a suffix or prefix every label shares, cut at a separator
    (``_joint`` of ``shoulder_pan_joint``, ``elbow_joint``, ...), is left out; labels that
    would become empty, or a single label, are kept whole."""
    names = list(labels)
    if len(names) < 2:
        return names
    prefix = os.path.commonprefix(names)
    suffix = os.path.commonprefix([n[::-1] for n in names])[::-1]
    cut_p = max(prefix.rfind(c) for c in "_-./") + 1
    cut_s = min((i for i in (suffix.find(c) for c in "_-./") if i >= 0), default=len(suffix))
    start, stop = cut_p, len(suffix) - cut_s
    short = [n[start : len(n) - stop] for n in names]
    return short if all(short) and len(set(short)) == len(short) else names


def verdict_text(outcome: RunOutcome) -> str:
    """The last line of the event log: the status, each criterion's value against its limit,
    and the run's message (why it stopped), if any."""
    summary = RunSummary.from_dict(outcome.summary)
    parts = [f"verdict {outcome.status}"]
    for c in summary.criteria or []:
        value, limit = c.get("value"), c.get("limit")
        mark = "ok" if c.get("passed") else "FAILED"
        if isinstance(value, (int, float)) and isinstance(limit, (int, float)):
            parts.append(f"{c.get('name', c.get('type', '?'))} {mark} ({value:.4g} vs {limit:.4g})")
        else:
            parts.append(f"{c.get('name', c.get('type', '?'))} {mark}")
    if summary.expects_failure:
        met = summary.expected_outcome_met
        parts.append(f"expected to fail: {'met' if met else 'not met'}")
    text = "; ".join(parts)
    message = summary.message
    return f"{text}: {message}" if message else text


# --- viewing ------------------------------------------------------------------------------------


def rerun_executable() -> Path:
    """The ``rerun`` CLI of the running environment (the virtualenv's, else the one on PATH)."""
    exe = Path(sys.executable).parent / "rerun"
    if exe.is_file():
        return exe
    found = shutil.which("rerun")
    if found is None:
        raise RlfjError("the rerun viewer is not installed (no 'rerun' next to python or on PATH)")
    return Path(found)


LIVE_FLUSH_TIMEOUT_S = 10.0
LIVE_QUEUE_CALLS = 512  # calls held for a viewer that lags; more are dropped (for it alone)
LIVE_START_TIMEOUT_S = 30.0


@dataclass(frozen=True)
class LiveView:
    """A viewer a run streams its recording to while it goes (``url``: its gRPC address,
    ``rerun+http://HOST:PORT/proxy``), besides writing run.rrd.

    The recording is written in the sinks' writer process, not in the loop's, and the rerun
    SDK sends it from a thread of its own: the loop never waits on a slow viewer (a viewer that
    lags only lets the writer's send buffer grow; run.rrd is written in full either way).
    """

    url: str
    process: Any = field(default=None, compare=False)  # the viewer rlfj started, if it did
    #: how long the end of the run waits for a viewer to take what it has not yet taken
    flush_timeout_s: float = LIVE_FLUSH_TIMEOUT_S


class _LiveStream:
    """The recording's calls repeated to a viewer: a RecordingStream of its own, connected to
    ``live.url``, fed by a thread from a bounded queue. A call that finds the queue full is
    dropped (``dropped`` counts them), so a viewer that lags never holds back the sink, nor the
    file, nor the loop."""

    def __init__(self, live: LiveView, rec_id: str) -> None:
        self.live = live
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=rec_id, send_properties=False)
        self.rec.set_sinks(rr.GrpcSink(live.url))
        self.queue: queue.Queue[Any] = queue.Queue(maxsize=LIVE_QUEUE_CALLS)
        self.dropped = 0
        self.thread = threading.Thread(target=self._run, name="rlfj-live-view", daemon=True)
        self.thread.start()

    def put(self, call: Any) -> None:
        """Queue ``call(recording_stream)`` for the viewer, or drop it when the queue is full."""
        try:
            self.queue.put_nowait(call)
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            call = self.queue.get()
            if call is None:
                return
            try:
                call(self.rec)
            except Exception:  # the viewer's copy only; run.rrd is written apart
                self.dropped += 1

    def close(self) -> None:
        """Give the viewer ``live.flush_timeout_s`` to take what is queued, then disconnect."""
        deadline = time.monotonic() + self.live.flush_timeout_s
        while True:  # the end marker, even into a full queue
            try:
                self.queue.put(None, timeout=max(0.01, deadline - time.monotonic()))
                break
            except queue.Full:
                if time.monotonic() > deadline:
                    self._drain()
        self.thread.join(timeout=max(0.0, deadline - time.monotonic()))
        if self.thread.is_alive():
            return  # a viewer that does not answer: leave the daemon thread behind
        try:
            self.rec.flush(timeout_sec=max(0.1, deadline - time.monotonic()))
        except RuntimeError:  # not all messages reached the viewer in time
            pass
        self.rec.disconnect()

    def _drain(self) -> None:
        while True:
            try:
                self.queue.get_nowait()
                self.dropped += 1
            except queue.Empty:
                return


class _Tee:
    """A RecordingStream's calls, made on the file's stream and queued for the viewer's."""

    def __init__(self, rec: rr.RecordingStream, live: _LiveStream) -> None:
        self._file = rec
        self._live = live

    def __getattr__(self, name: str) -> Any:
        method = getattr(self._file, name)

        def call(*args: Any, **kwargs: Any) -> Any:
            out = method(*args, **kwargs)
            self._live.put(lambda r: getattr(r, name)(*args, **kwargs))
            return out

        return call


def live_url(addr: str) -> str:
    """``rerun+http://HOST:PORT/proxy`` for ``addr`` (``HOST:PORT``, ``PORT``, or a URL)."""
    if "://" in addr:
        return addr
    host, _, port = addr.rpartition(":")
    return f"rerun+http://{host or '127.0.0.1'}:{port}/proxy"


def start_viewer(web: bool = False, port: int | None = None) -> LiveView:
    """Start the rerun viewer (native, or with ``web`` its web viewer served over HTTP) on a
    free port (or ``port``) and wait until it listens; a run then streams to it."""
    import socket

    if port is None:
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = int(sock.getsockname()[1])
    cmd = [str(rerun_executable()), "--port", str(port)]
    if web:
        cmd.append("--serve-web")
    proc = subprocess.Popen(cmd, start_new_session=True)
    deadline = time.monotonic() + LIVE_START_TIMEOUT_S
    while True:
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                break
        if proc.poll() is not None:
            raise RlfjError(f"the rerun viewer exited at start (code {proc.returncode})")
        if time.monotonic() > deadline:
            proc.terminate()
            raise RlfjError(f"the rerun viewer did not listen on port {port} within 30 s")
        time.sleep(0.1)
    return LiveView(live_url(str(port)), proc)


def view_run(run_dir: Path) -> None:
    """Open ``run_dir/run.rrd`` in the rerun viewer (a separate process; returns once started)."""
    path = rrd_path(run_dir)
    if not path.is_file():
        what = "no such directory" if not Path(run_dir).is_dir() else f"it has no {RRD_NAME}"
        raise RlfjError(f"{run_dir}: no rerun recording to view ({what}; `rlfj run` writes {path})")
    subprocess.Popen([str(rerun_executable()), str(path)], start_new_session=True)
