"""Reading recorded robot logs: joint signals from a robot's bag onto one time grid.

A recorded log holds, per actuated joint, some of four signals (the roles of a *log map*):

=============== =================================== ==========================================
role            symbol (Spong's model)              usual source
=============== =================================== ==========================================
``link``        q, the link-side position           ``/joint_states`` position
``motor``       θ, the motor-side position          a second encoder: ``/motor_states`` position
``torque``      u, the motor torque (command)       ``/motor_states`` effort
``joint_torque`` τ_J, a measured joint torque        a torque sensor's topic, effort
=============== =================================== ==========================================

(rlfj's own plant calls the link angle ``theta`` and the motor angle ``phi``; this module speaks
of roles, never of those names.)

Formats read by :func:`read_recorded`:

- an MCAP with ROS 2 ``sensor_msgs/msg/JointState`` (CDR, decoded by ``mcap-ros2-support``);
- a ROS 2 bag directory (``metadata.yaml`` and its sqlite3 or MCAP storage, read by ``rosbags``);
- an MCAP with Foxglove ``foxglove.JointStates`` (JSON or protobuf) or
  ``foxglove_msgs/msg/JointStates``;
- rlfj's own ``run.mcap`` (or a run folder holding one): link ``theta``, motor ``phi``, torque
  ``u``, joint torque ``tau_J``, the map is implied;
- CSV or Parquet with a column map (``columns: "q_{joint}"``, a ``time`` column).

Alignment (:func:`align`), each step written into :attr:`RecordedLog.steps`:

1. each message's time is its header stamp (ROS) or ``timestamp`` (Foxglove), else its log time;
2. a stamp earlier than the one before it is an error (a non-monotonic clock);
3. repeated stamps keep the last message;
4. an interval longer than ``gap_factor`` times the stream's median interval is a gap: grid
   points inside it are not valid;
5. the grid is uniform at ``rate_hz`` (default: the link stream's median rate) over the span every
   stream covers;
6. each stream is interpolated onto it by a cubic spline through its own samples (not-a-knot),
   which leaves jittered samples exact at their own stamps.

Every defect of a log raises :class:`RecordedLogError`: one line naming the file, the topic or
column and the joint (the CLI prints it and exits 2).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from rlfj.errors import LogError, did_you_mean

F64 = NDArray[np.float64]
ROLES = ("link", "motor", "torque", "joint_torque")
ROLE_WORDS = {
    "link": "link positions q",
    "motor": "motor positions θ",
    "torque": "motor torques u",
    "joint_torque": "joint torques τ_J",
}
FIELDS = ("position", "velocity", "effort")
#: the roles of rlfj's own run log, by its signal groups
RUN_GROUPS = {"link": "theta", "motor": "phi", "torque": "u", "joint_torque": "tau_J"}
#: fewest valid grid samples a log must give
MIN_SAMPLES = 50


class RecordedLogError(LogError):
    """A recorded log cannot be used: one line naming the file, topic or column, and joint."""


# --------------------------------------------------------------------------- the log map


@dataclass(frozen=True)
class Source:
    """Where one role's signal is in a log: a topic and field (ROS 2 / Foxglove), or a column
    template (CSV / Parquet: ``"q_{joint}"``, ``{joint}`` replaced by the joint's log name).
    ``suffix`` is added to each log name (a motor encoder named ``j1_motor``), ``scale``
    multiplies the values (a gear ratio, a unit change)."""

    topic: str | None = None
    field: str = "position"
    columns: str | None = None
    suffix: str = ""
    scale: float = 1.0

    def where(self) -> str:
        if self.columns is not None:
            return f"columns '{self.columns}'"
        return f"topic '{self.topic}' field '{self.field}'"


@dataclass(frozen=True)
class LogMap:
    """Which topic or columns hold each role, and the joint names: ``names`` maps a scenario
    joint to its name in the log (a joint not named is looked up by its own name). ``time``
    is the CSV/Parquet time column and ``time_unit`` its unit (s, ms, us, ns); ``stamp``
    chooses the message time of a topic (``header``: the header stamp, else the log time;
    ``log``: always the log time)."""

    link: Source | None = None
    motor: Source | None = None
    torque: Source | None = None
    joint_torque: Source | None = None
    names: Mapping[str, str] = field(default_factory=dict)
    time: str = "t"
    time_unit: str = "s"
    stamp: str = "header"
    file: str = ""

    def source(self, role: str) -> Source | None:
        return getattr(self, role)

    def roles(self) -> tuple[str, ...]:
        return tuple(r for r in ROLES if self.source(r) is not None)

    def log_name(self, joint: str, src: Source) -> str:
        return f"{self.names.get(joint, joint)}{src.suffix}"


#: the map of the issue's example, used when a ROS log comes without one
DEFAULT_MAP = LogMap(
    link=Source("/joint_states", "position"),
    motor=Source("/motor_states", "position"),
    torque=Source("/motor_states", "effort"),
)
_TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


def _map_error(file: str, line: int | None, key: str, message: str) -> RecordedLogError:
    where = f"{file}:{line}" if line is not None else file
    return RecordedLogError(f"{where}: {key}: {message}")


def load_log_map(path: str | Path) -> LogMap:
    """Read a log map YAML file (see :class:`LogMap`); an unknown or bad key is one error line
    naming the file, line and key."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise RecordedLogError(f"{p}: cannot read the log map: {exc.strerror}") from None
    try:
        node = yaml.compose(text)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        raise _map_error(str(p), line, "(yaml)", str(getattr(exc, "problem", exc))) from None
    lines: dict[str, int] = {}
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            lines[str(k.value)] = k.start_mark.line + 1
            if isinstance(v, yaml.MappingNode):
                for k2, _ in v.value:
                    lines[f"{k.value}.{k2.value}"] = k2.start_mark.line + 1
    return log_map_from(data if data is not None else {}, str(p), lines)


def log_map_from(
    data: Mapping[str, Any], file: str = "<map>", lines: Mapping[str, int] | None = None
) -> LogMap:
    """A :class:`LogMap` from a mapping (the YAML file's content, or a scenario's section)."""
    lines = lines or {}
    if not isinstance(data, Mapping):
        raise _map_error(file, None, "(top)", "a log map is a mapping of roles to sources")
    keys = (*ROLES, "names", "time", "time_unit", "stamp")
    kw: dict[str, Any] = {"file": file}
    for k, v in data.items():
        if k not in keys:
            raise _map_error(file, lines.get(k), k, f"unknown key{did_you_mean(k, keys)}")
        if k in ROLES:
            if not isinstance(v, Mapping):
                raise _map_error(
                    file, lines.get(k), k, "give {topic: ..., field: ...} or {columns: ...}"
                )
            skeys = ("topic", "field", "columns", "suffix", "scale")
            for sk in v:
                if sk not in skeys:
                    raise _map_error(
                        file,
                        lines.get(f"{k}.{sk}"),
                        f"{k}.{sk}",
                        f"unknown key{did_you_mean(sk, skeys)}",
                    )
            if ("topic" in v) == ("columns" in v):
                raise _map_error(file, lines.get(k), k, "give either 'topic' or 'columns'")
            fld = str(v.get("field", "position"))
            if fld not in FIELDS:
                raise _map_error(
                    file,
                    lines.get(f"{k}.field"),
                    f"{k}.field",
                    f"'{fld}' is not a field{did_you_mean(fld, FIELDS)}",
                )
            try:
                scale = float(v.get("scale", 1.0))
            except (TypeError, ValueError):
                raise _map_error(
                    file, lines.get(f"{k}.scale"), f"{k}.scale", "must be a number"
                ) from None
            kw[k] = Source(
                None if v.get("topic") is None else str(v["topic"]),
                fld,
                None if v.get("columns") is None else str(v["columns"]),
                str(v.get("suffix", "")),
                scale,
            )
        elif k == "names":
            if not isinstance(v, Mapping):
                raise _map_error(file, lines.get(k), k, "give {scenario joint: name in the log}")
            kw["names"] = {str(a): str(b) for a, b in v.items()}
        elif k == "time_unit":
            if v not in _TIME_UNITS:
                raise _map_error(
                    file, lines.get(k), k, f"'{v}' is not a unit (valid: s, ms, us, ns)"
                )
            kw[k] = v
        elif k == "stamp":
            if v not in ("header", "log"):
                raise _map_error(file, lines.get(k), k, f"'{v}' is not 'header' or 'log'")
            kw[k] = v
        else:
            kw[k] = str(v)
    return LogMap(**kw)


# --------------------------------------------------------------------------- raw streams


@dataclass
class Stream:
    """One role's raw samples: stamps [ns] (M,) and values (M, n), as read."""

    role: str
    where: str  # "topic '/x' field 'position'" or "columns 'q_{joint}'"
    t_ns: NDArray[np.int64]
    values: F64


@dataclass
class RecordedLog:
    """A recorded log aligned onto one uniform grid.

    ``t`` [s] from the grid's start (``t0_s`` is that start in the log's own clock); ``signals``
    maps each role present to an (N, n) array in the order of ``joints``; ``valid`` (N,) is
    False inside gaps. ``steps`` says, in words, every step taken from the file to the grid."""

    path: Path
    format: str
    joints: tuple[str, ...]
    t: F64
    signals: dict[str, F64]
    valid: NDArray[np.bool_]
    steps: list[str]
    t0_s: float = 0.0
    rate_hz: float = 0.0

    def has(self, role: str) -> bool:
        return role in self.signals

    def signal(self, role: str, joint: str) -> F64:
        return self.signals[role][:, self.joints.index(joint)]


def detect_format(path: Path) -> str:
    """``rosbag2`` (a bag directory), ``rlfj`` (run.mcap or a run folder), ``mcap``, ``csv``,
    ``parquet``."""
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "rosbag2"
        if (path / "run.mcap").is_file():
            return "rlfj"
        raise RecordedLogError(
            f"{path}: a folder that is neither a ROS 2 bag (no metadata.yaml) nor a run (no "
            "run.mcap)"
        )
    if not path.exists():
        raise RecordedLogError(f"{path}: no such file or directory")
    suf = path.suffix.lower()
    if suf == ".csv":
        return "csv"
    if suf in (".parquet", ".pq"):
        return "parquet"
    if suf == ".db3":
        raise RecordedLogError(
            f"{path}: give the bag's folder (with metadata.yaml), not its .db3 file"
        )
    with path.open("rb") as f:
        head = f.read(8)
    if head != b"\x89MCAP0\r\n":
        raise RecordedLogError(f"{path}: not an MCAP, a bag folder, CSV or Parquet file")
    return "rlfj" if _is_rlfj_mcap(path) else "mcap"


def _is_rlfj_mcap(path: Path) -> bool:
    from mcap.reader import make_reader

    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is not None:
                return any(ch.topic.startswith("/rlfj") for ch in summary.channels.values()) or any(
                    s.name.startswith("rlfj") for s in summary.schemas.values()
                )
            header = reader.get_header()
            return "rlfj" in (header.library or "") or header.profile == "rlfj"
    except Exception:  # a damaged file: let the general reader report it
        return False


def _get(obj: Any, name: str) -> Any:
    if isinstance(obj, Mapping):
        return obj.get(name)
    return getattr(obj, name, None)


def _stamp_ns(msg: Any) -> int | None:
    """The header stamp (ROS JointState) or the ``timestamp`` (Foxglove) in ns, None if unset."""
    header = _get(msg, "header")
    st = _get(header, "stamp") if header is not None else _get(msg, "timestamp")
    if st is None:
        return None
    sec = _get(st, "sec")
    nsec = _get(st, "nanosec")
    if nsec is None:
        nsec = _get(st, "nsec")
    if sec is None:
        return None
    ns = int(sec) * 1_000_000_000 + int(nsec or 0)
    return ns if ns > 0 else None


def _joint_arrays(msg: Any) -> tuple[list[str], dict[str, list[float]]]:
    """Names and field arrays of a JointState (ROS) or JointStates (Foxglove) message."""
    joints = _get(msg, "joints")
    if joints is not None:  # foxglove.JointStates: a list of JointState
        names = [str(_get(j, "name")) for j in joints]
        fields = {
            f: [float(_get(j, f) if _get(j, f) is not None else np.nan) for j in joints]
            for f in FIELDS
        }
        return names, fields
    raw = _get(msg, "name")
    names = [] if raw is None else [str(n) for n in raw]
    fields = {}
    for f in FIELDS:
        v = _get(msg, f)
        fields[f] = [] if v is None else list(v)
    return names, fields


class _Collector:
    """Gathers, per topic, each message's time, names and field values."""

    def __init__(self, path: Path, lmap: LogMap, joints: Sequence[str]):
        self.path, self.lmap, self.joints = path, lmap, tuple(joints)
        self.topics = {s.topic for r in lmap.roles() if (s := lmap.source(r)) and s.topic}
        self.data: dict[str, list[tuple[int, list[str], dict[str, list[float]]]]] = {
            t: [] for t in self.topics
        }
        self.seen: dict[str, str] = {}  # every topic in the file -> its type
        self.header_stamps = 0
        self.log_stamps = 0

    def add(self, topic: str, log_time_ns: int, msg: Any) -> None:
        names, fields = _joint_arrays(msg)
        st = _stamp_ns(msg) if self.lmap.stamp == "header" else None
        if st is None:
            st = int(log_time_ns)
            self.log_stamps += 1
        else:
            self.header_stamps += 1
        self.data[topic].append((st, names, fields))

    def streams(self) -> list[Stream]:
        out = []
        for role in self.lmap.roles():
            src = self.lmap.source(role)
            assert src is not None and src.topic is not None
            msgs = self.data.get(src.topic, [])
            if src.topic not in self.seen:
                known = ", ".join(sorted(self.seen)) or "none"
                raise RecordedLogError(
                    f"{self.path}: no topic '{src.topic}' for the {ROLE_WORDS[role]} "
                    f"(map key {role}.topic){did_you_mean(src.topic, self.seen)}; topics: {known}"
                )
            if not msgs:
                raise RecordedLogError(
                    f"{self.path}: topic '{src.topic}' ({self.seen[src.topic]}) has no "
                    "joint-state messages"
                )
            t = np.array([m[0] for m in msgs], dtype=np.int64)
            vals = np.full((len(msgs), len(self.joints)), np.nan)
            cols = [self.lmap.log_name(j, src) for j in self.joints]
            index: dict[tuple[str, ...], list[int | None]] = {}
            for i, (_, names, fields) in enumerate(msgs):
                key = tuple(names)
                idx = index.get(key)
                if idx is None:
                    idx = [names.index(c) if c in names else None for c in cols]
                    index[key] = idx
                arr = fields[src.field]
                for k, pos in enumerate(idx):
                    if pos is not None and pos < len(arr):
                        vals[i, k] = arr[pos]
            for k, j in enumerate(self.joints):
                if np.all(np.isnan(vals[:, k])):
                    names_here = sorted({n for key in index for n in key})
                    shown = ", ".join(names_here[:12]) or "none"
                    lname = cols[k]
                    has_name = any(lname in key for key in index)
                    what = (
                        f"has joint '{lname}' but an empty '{src.field}' field"
                        if has_name
                        else f"has no joint '{lname}'{did_you_mean(lname, names_here)} (names: "
                        f"{shown})"
                    )
                    alias = f" for joint '{j}'" if lname != j else ""
                    raise RecordedLogError(
                        f"{self.path}: topic '{src.topic}' {what}{alias} ({ROLE_WORDS[role]})"
                    )
            out.append(Stream(role, src.where(), t, vals * src.scale))
        return out


def _read_mcap(path: Path, lmap: LogMap, joints: Sequence[str]) -> tuple[list[Stream], str]:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
    from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

    col = _Collector(path, lmap, joints)
    kinds: set[str] = set()
    try:
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[Ros2Decoders(), ProtobufDecoders()])
            summary = reader.get_summary()
            if summary is not None:
                for ch in summary.channels.values():
                    sc = summary.schemas.get(ch.schema_id)
                    col.seen[ch.topic] = sc.name if sc is not None else "no schema"
            f.seek(0)
            reader = make_reader(f, decoder_factories=[Ros2Decoders(), ProtobufDecoders()])
            for schema, channel, message in reader.iter_messages(topics=list(col.topics)):
                col.seen.setdefault(channel.topic, schema.name if schema else "no schema")
                name = schema.name if schema is not None else ""
                if not (name.endswith("JointState") or name.endswith("JointStates")):
                    raise RecordedLogError(
                        f"{path}: topic '{channel.topic}' holds {name or 'schemaless'} messages, "
                        "not sensor_msgs/msg/JointState or foxglove.JointStates"
                    )
                kinds.add(name)
                if channel.message_encoding == "json":
                    msg = json.loads(message.data)
                else:
                    msg = _decode(reader, schema, channel, message)
                col.add(channel.topic, message.log_time, msg)
    except RecordedLogError:
        raise
    except (McapError, OSError, ValueError, EOFError) as exc:
        raise RecordedLogError(f"{path}: cannot read the MCAP: {exc}") from None
    kind = "foxglove" if any("oxglove" in k for k in kinds) else "ros2"
    return col.streams(), f"MCAP ({', '.join(sorted(kinds)) or kind})"


def _decode(reader: Any, schema: Any, channel: Any, message: Any) -> Any:
    cache = reader.__dict__.setdefault("_rlfj_decoders", {})
    key = (channel.message_encoding, schema.id)
    dec = cache.get(key)
    if dec is None:
        for factory in reader._decoder_factories:
            dec = factory.decoder_for(channel.message_encoding, schema)
            if dec is not None:
                break
        if dec is None:
            raise RecordedLogError(
                f"topic '{channel.topic}': no decoder for {channel.message_encoding} / "
                f"{schema.encoding}"
            )
        cache[key] = dec
    return dec(message.data)


def _read_rosbag2(path: Path, lmap: LogMap, joints: Sequence[str]) -> tuple[list[Stream], str]:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    col = _Collector(path, lmap, joints)
    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            for c in reader.connections:
                col.seen[c.topic] = c.msgtype
            conns = [c for c in reader.connections if c.topic in col.topics]
            for c in conns:
                if not (c.msgtype.endswith("JointState") or c.msgtype.endswith("JointStates")):
                    raise RecordedLogError(
                        f"{path}: topic '{c.topic}' holds {c.msgtype} messages, not "
                        "sensor_msgs/msg/JointState"
                    )
            for c, timestamp, raw in reader.messages(connections=conns):
                col.add(c.topic, timestamp, reader.deserialize(raw, c.msgtype))
    except RecordedLogError:
        raise
    except Exception as exc:  # rosbags' own errors: a damaged or unknown bag
        raise RecordedLogError(f"{path}: cannot read the ROS 2 bag: {exc}") from None
    return col.streams(), "ROS 2 bag (rosbags)"


def _read_rlfj(
    path: Path, joints: Sequence[str], lmap: LogMap | None, roles: Sequence[str] = ROLES
) -> tuple[list[Stream], str]:
    from rlfj.outputs.io import read_run

    p = path / "run.mcap" if path.is_dir() else path
    frame = read_run(p)
    t_ns = np.round(frame.index.to_numpy(dtype=float) * 1e9).astype(np.int64)
    out = []
    for role, group in RUN_GROUPS.items():
        if role not in roles:
            continue
        src = lmap.source(role) if lmap is not None else None
        grp = group if src is None or src.topic is None else src.topic
        cols = []
        for j in joints:
            name = f"{grp}.{lmap.names.get(j, j) if lmap else j}"
            if name not in frame.columns:
                known = sorted(
                    {c.split(".", 1)[1] for c in frame.columns if c.startswith(grp + ".")}
                )
                raise RecordedLogError(
                    f"{p}: no column '{name}' for joint "
                    f"'{j}'{did_you_mean(name.split('.', 1)[1], known)}"
                )
            cols.append(name)
        out.append(Stream(role, f"rlfj signal '{grp}'", t_ns, frame[cols].to_numpy(dtype=float)))
    return out, "rlfj run.mcap"


def _read_table(
    path: Path, fmt: str, lmap: LogMap, joints: Sequence[str]
) -> tuple[list[Stream], str]:
    import pandas as pd

    try:
        df = pd.read_csv(path) if fmt == "csv" else pd.read_parquet(path)
    except Exception as exc:
        raise RecordedLogError(f"{path}: cannot read the {fmt.upper()} table: {exc}") from None
    df.columns = [str(c).strip() for c in df.columns]
    if lmap.time not in df.columns:
        raise RecordedLogError(
            f"{path}: no time column '{lmap.time}' (map key "
            f"time){did_you_mean(lmap.time, df.columns)}"
        )
    t = df[lmap.time].to_numpy(dtype=float) * _TIME_UNITS[lmap.time_unit]
    t_ns = np.round(t * 1e9).astype(np.int64)
    out = []
    for role in lmap.roles():
        src = lmap.source(role)
        assert src is not None
        if src.columns is None:
            raise RecordedLogError(
                f"{lmap.file or path}: {role}: a {fmt.upper()} table needs 'columns' (e.g. "
                f'"q_{{joint}}"), not a topic'
            )
        cols = []
        for j in joints:
            c = src.columns.replace("{joint}", lmap.log_name(j, src))
            if c not in df.columns:
                raise RecordedLogError(
                    f"{path}: no column '{c}' for joint '{j}' "
                    f"({ROLE_WORDS[role]}){did_you_mean(c, df.columns)}"
                )
            cols.append(c)
        out.append(Stream(role, src.where(), t_ns, df[cols].to_numpy(dtype=float) * src.scale))
    return out, fmt.upper()


def only_roles(lmap: LogMap, roles: Iterable[str]) -> LogMap:
    """``lmap`` without the sources of the roles not in ``roles``."""
    keep = set(roles)
    return replace(
        lmap,
        link=lmap.link if "link" in keep else None,
        motor=lmap.motor if "motor" in keep else None,
        torque=lmap.torque if "torque" in keep else None,
        joint_torque=lmap.joint_torque if "joint_torque" in keep else None,
    )


def read_streams(
    path: str | Path,
    joints: Sequence[str],
    lmap: LogMap | None = None,
    roles: Sequence[str] | None = None,
) -> tuple[list[Stream], str, str]:
    """The raw streams of every role the map names (of ``roles`` only, when given): (streams,
    format, words for the format)."""
    p = Path(path)
    fmt = detect_format(p)
    if roles is not None and lmap is not None:
        lmap = only_roles(lmap, roles)
    if fmt == "rlfj":
        streams, words = _read_rlfj(p, joints, lmap, ROLES if roles is None else roles)
    elif fmt in ("csv", "parquet"):
        if lmap is None:
            raise RecordedLogError(
                f"{p}: a {fmt.upper()} log needs a log map with 'columns' (--map FILE)"
            )
        streams, words = _read_table(p, fmt, lmap, joints)
    else:
        m = lmap if lmap is not None else DEFAULT_MAP
        if roles is not None:
            m = only_roles(m, roles)
        streams, words = (_read_rosbag2 if fmt == "rosbag2" else _read_mcap)(p, m, joints)
    return streams, fmt, words


# --------------------------------------------------------------------------- alignment


def _clean(s: Stream, path: Path, joints: Sequence[str], steps: list[str]) -> tuple[F64, F64]:
    """Times [s] and values of one stream with repeated stamps merged, after the checks."""
    t = s.t_ns
    if len(t) < 2:
        raise RecordedLogError(f"{path}: {s.where} has {len(t)} sample(s): the log is too short")
    d = np.diff(t)
    back = np.flatnonzero(d < 0)
    if back.size:
        i = int(back[0]) + 1
        raise RecordedLogError(
            f"{path}: {s.where}: the clock goes backwards at sample {i} "
            f"({t[i - 1] * 1e-9:.9f} s -> {t[i] * 1e-9:.9f} s; {back.size} time(s) in all): "
            "a non-monotonic clock"
        )
    keep = np.ones(len(t), dtype=bool)
    keep[:-1] = d != 0  # of equal stamps, the last one stays
    dup = int((~keep).sum())
    vals = s.values[keep]
    ts = t[keep]
    bad = ~np.isfinite(vals)
    if bad.any():
        k = int(np.flatnonzero(bad.any(axis=0))[0])
        if bad[:, k].all():
            raise RecordedLogError(f"{path}: {s.where}: joint '{joints[k]}' has no finite value")
        steps.append(
            f"{s.role}: {int(bad.sum())} missing or non-finite value(s) filled from their "
            "neighbours"
        )
        for k in range(vals.shape[1]):
            b = bad[:, k]
            if b.any():
                good = np.flatnonzero(~b)
                vals[b, k] = np.interp(np.flatnonzero(b), good, vals[good, k])
    if dup:
        steps.append(
            f"{s.role}: {dup} repeated stamp(s) on {s.where}: kept the last message of each"
        )
    return (ts - ts[0]).astype(float) * 1e-9 + ts[0] * 1e-9, vals


def align(
    streams: Sequence[Stream],
    joints: Sequence[str],
    path: Path,
    rate_hz: float | None = None,
    gap_factor: float = 5.0,
    fmt: str = "",
    words: str = "",
) -> RecordedLog:
    """The streams on one uniform grid (the module docstring lists the steps)."""
    from scipy.interpolate import CubicSpline

    steps: list[str] = [
        f"read {words or fmt} from {path.name}: "
        + "; ".join(f"{s.role} <- {s.where}, {len(s.t_ns)} messages" for s in streams)
    ]
    cleaned = {s.role: (*_clean(s, path, joints, steps), s) for s in streams}
    t0 = max(v[0][0] for v in cleaned.values())
    t1 = min(v[0][-1] for v in cleaned.values())
    first = cleaned.get("link", next(iter(cleaned.values())))
    med = float(np.median(np.diff(first[0])))
    rate = float(rate_hz) if rate_hz else round(1.0 / med, 6)
    if not t1 > t0:
        raise RecordedLogError(f"{path}: the streams do not overlap in time: the log is too short")
    n = int(np.floor((t1 - t0) * rate + 1e-9)) + 1
    if n < MIN_SAMPLES:
        raise RecordedLogError(
            f"{path}: {t1 - t0:.3f} s of data ({n} samples at {rate:g} Hz); at least {MIN_SAMPLES} "
            "are needed: the log is too short"
        )
    grid = t0 + np.arange(n) / rate
    valid = np.ones(n, dtype=bool)
    signals: dict[str, F64] = {}
    for role, (ts, vals, _) in cleaned.items():
        dt = np.diff(ts)
        m = float(np.median(dt))
        jitter = float(np.std(dt) / m) if m > 0 else 0.0
        steps.append(
            f"{role}: median interval {m * 1e3:.4g} ms ({1 / m:.5g} Hz), jitter "
            f"{jitter * 100:.3g} % rms"
        )
        gaps = np.flatnonzero(dt > gap_factor * m)
        for g in gaps:
            a, b = ts[g], ts[g + 1]
            valid &= ~((grid > a) & (grid < b))
        if gaps.size:
            longest = float(dt[gaps].max())
            steps.append(
                f"{role}: {gaps.size} gap(s) longer than {gap_factor:g} median intervals "
                f"(longest {longest * 1e3:.4g} ms): grid samples inside them are not used"
            )
        signals[role] = CubicSpline(ts, vals, axis=0)(grid)
    steps.append(
        f"grid: {n} samples at {rate:g} Hz over {t0 - first[0][0]:.4g} .. {t1 - first[0][0]:.4g} s "
        "(the span every stream covers); each stream interpolated by a not-a-knot cubic spline "
        "through its own stamps"
    )
    if valid.sum() < MIN_SAMPLES:
        raise RecordedLogError(
            f"{path}: only {int(valid.sum())} samples outside gaps; at least {MIN_SAMPLES} are "
            "needed: the log is too short"
        )
    return RecordedLog(path, fmt, tuple(joints), grid - t0, signals, valid, steps, t0, rate)


def read_recorded(
    path: str | Path,
    joints: Sequence[str],
    log_map: LogMap | str | Path | None = None,
    rate_hz: float | None = None,
    require: Iterable[str] = (),
    gap_factor: float = 5.0,
    roles: Sequence[str] | None = None,
) -> RecordedLog:
    """Read a recorded log (any format of the module docstring) for the scenario ``joints`` and
    align it onto one grid. ``require``: roles that must be in the map (an error names the
    first one missing); ``roles``: read only these (default: every role the map names)."""
    p = Path(path)
    lmap = load_log_map(log_map) if isinstance(log_map, (str, Path)) else log_map
    streams, fmt, words = read_streams(p, joints, lmap, roles)
    have = {s.role for s in streams}
    for role in require:
        if role not in have:
            raise RecordedLogError(
                f"{p}: the log map gives no {ROLE_WORDS[role]} (map key '{role}')"
            )
    return align(streams, joints, p, rate_hz, gap_factor, fmt, words)


def read_task_signal(
    path: str | Path,
    axes: Sequence[str],
    columns: str = "{axis}",
    group: str = "x",
    time: str = "t",
    time_unit: str = "s",
) -> tuple[F64, F64]:
    """(t [s] (M,), x (M, k)) of a recorded task signal: CSV/Parquet columns ``columns`` with
    ``{axis}`` replaced, or the ``group`` of an rlfj run (``x.x``, ``x_d.y``, ...); repeated
    stamps keep the last sample, a stamp that goes backwards is an error."""
    import pandas as pd

    p = Path(path)
    fmt = detect_format(p)
    if fmt == "rlfj":
        from rlfj.outputs.io import read_run

        frame = read_run(p / "run.mcap" if p.is_dir() else p)
        cols = [f"{group}.{a}" for a in axes]
        t = frame.index.to_numpy(dtype=float)
    elif fmt in ("csv", "parquet"):
        try:
            frame = pd.read_csv(p) if fmt == "csv" else pd.read_parquet(p)
        except Exception as exc:
            raise RecordedLogError(f"{p}: cannot read the {fmt.upper()} table: {exc}") from None
        frame.columns = [str(c).strip() for c in frame.columns]
        if time not in frame.columns:
            raise RecordedLogError(
                f"{p}: no time column '{time}'{did_you_mean(time, frame.columns)}"
            )
        t = frame[time].to_numpy(dtype=float) * _TIME_UNITS[time_unit]
        cols = [columns.replace("{axis}", a) for a in axes]
    else:
        raise RecordedLogError(
            f"{p}: a recorded trajectory reads a run.mcap, CSV or Parquet ({fmt})"
        )
    for c in cols:
        if c not in frame.columns:
            raise RecordedLogError(f"{p}: no column '{c}'{did_you_mean(c, frame.columns)}")
    x = frame[cols].to_numpy(dtype=float)
    d = np.diff(t)
    if np.any(d < 0):
        i = int(np.flatnonzero(d < 0)[0]) + 1
        raise RecordedLogError(
            f"{p}: the clock goes backwards at sample {i}: a non-monotonic clock"
        )
    keep = np.ones(len(t), dtype=bool)
    keep[:-1] = d != 0
    t, x = t[keep], x[keep]
    if len(t) < MIN_SAMPLES:
        raise RecordedLogError(
            f"{p}: {len(t)} samples; at least {MIN_SAMPLES} are needed: the log is too short"
        )
    return t, x
