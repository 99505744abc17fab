"""ROS 2 message definitions (``ros2msg`` schemas) and CDR layouts of the MCAP ``ros2`` profile.

The schemas are the ``.msg`` texts with every type they use appended after a line of 80 ``=``
and ``MSG: package/Name`` (the form ``ros2 bag record`` writes into MCAP, which
``mcap-ros2-support`` and ``rosbags`` parse). rlfj's own signal messages are
``rlfj_msgs/msg/<Name>`` of ``float64`` fields (``t`` first), with their definitions embedded
the same way, so a ROS 2 tool needs no rlfj package to decode them.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from rlfj.outputs.sinks.wire import CdrBuilder

SEPARATOR = "=" * 80
PACKAGE = "rlfj_msgs"

TIME = "int32 sec\nuint32 nanosec\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
QUATERNION = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
TRANSFORM = "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
TRANSFORM_STAMPED = (
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"
)


def _schema(main: str, deps: Sequence[tuple[str, str]]) -> str:
    parts = [main]
    for name, text in deps:
        parts.append(f"{SEPARATOR}\nMSG: {name}\n{text}")
    return "\n".join(parts)


JOINT_STATE = "sensor_msgs/msg/JointState"
JOINT_STATE_SCHEMA = _schema(
    "std_msgs/Header header\n\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
    "float64[] effort\n",
    [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME)],
)
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_MESSAGE_SCHEMA = _schema(
    "geometry_msgs/TransformStamped[] transforms\n",
    [
        ("geometry_msgs/TransformStamped", TRANSFORM_STAMPED),
        ("geometry_msgs/Transform", TRANSFORM),
        ("geometry_msgs/Quaternion", QUATERNION),
        ("geometry_msgs/Vector3", VECTOR3),
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
    ],
)
STRING = "std_msgs/msg/String"
STRING_SCHEMA = "string data\n"
LOG = "rcl_interfaces/msg/Log"
LOG_SCHEMA = _schema(
    "byte DEBUG=10\nbyte INFO=20\nbyte WARN=30\nbyte ERROR=40\nbyte FATAL=50\n\n"
    "builtin_interfaces/Time stamp\nuint8 level\nstring name\nstring msg\nstring file\n"
    "string function\nuint32 line\n",
    [("builtin_interfaces/Time", TIME)],
)
#: rcl_interfaces/msg/Log levels
DEBUG, INFO, WARN, ERROR, FATAL = 10, 20, 30, 40, 50


def field_names(columns: Sequence[str]) -> list[str]:
    """ROS 2 field names (``[a-z][a-z0-9_]*``, no ``__``, no trailing ``_``): ``t``, then one
    per column (``theta.j1`` -> ``theta_j1``, ``T_d.j1`` -> ``t_d_j1``), made unique."""
    names, seen = [], set()
    for col in ["t", *columns]:
        base = re.sub(r"[^a-z0-9]+", "_", col.lower()).strip("_") or "value"
        if not base[0].isalpha():
            base = "v_" + base
        name, k = base, 2
        while name in seen:
            name, k = f"{base}_{k}", k + 1
        seen.add(name)
        names.append(name)
    return names


def type_name(text: str) -> str:
    """A ROS 2 message type name (``[A-Z][A-Za-z0-9]*``): ``Signal_theta_meas`` ->
    ``SignalThetaMeas``."""
    parts = re.split(r"[^A-Za-z0-9]+", text)
    name = "".join(p[:1].upper() + p[1:] for p in parts if p)
    return name if name[:1].isalpha() else "Msg" + name


def signal_schema(fields: Sequence[str]) -> str:
    """The ``.msg`` text of an rlfj signal message: one ``float64`` per field."""
    return "".join(f"float64 {f}\n" for f in fields)


def signal_payload(columns: Sequence[int]) -> CdrBuilder:
    """``float64 t`` then one float64 per layout column."""
    b = CdrBuilder().f64(-1)
    for c in columns:
        b.f64(c)
    return b


def joint_state_payload(
    joints: Sequence[str], position: Sequence[int], velocity: Sequence[int], effort: Sequence[int]
) -> CdrBuilder:
    """A ``sensor_msgs/msg/JointState`` stamped with the sample time, its values the layout
    columns ``position``/``velocity``/``effort`` (one per joint)."""
    b = CdrBuilder().stamp().string("")
    b.u32(len(joints))
    for name in joints:
        b.string(name)
    for cols in (position, velocity, effort):
        b.u32(len(cols))
        for c in cols:
            b.f64(c)
    return b


def tf_payload(frames: Sequence[tuple[str, str]], stamp_ns: int | None = None) -> CdrBuilder:
    """A ``tf2_msgs/msg/TFMessage`` of ``frames`` (parent, child); the pose of transform ``i``
    is columns ``7 i .. 7 i + 6`` (x y z, quaternion x y z w). Stamped with the sample time,
    or with ``stamp_ns`` (a constant)."""
    b = CdrBuilder()
    b.u32(len(frames))
    for i, (parent, child) in enumerate(frames):
        if stamp_ns is None:
            b.stamp()
        else:
            b.time(stamp_ns)
        b.string(parent).string(child)
        for k in range(7):
            b.f64(7 * i + k)
    return b


def string_payload(text: str) -> bytes:
    return bytes(CdrBuilder().string(text).buf)


def log_payload(stamp_ns: int, level: int, name: str, msg: str) -> bytes:
    b = CdrBuilder().time(stamp_ns).u8(level).string(name).string(msg).string("").string("")
    b.u32(0)
    return bytes(b.buf)
