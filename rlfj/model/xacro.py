"""xacro descriptions expanded without ROS (xacrodoc), for ``robot.urdf`` and ``rlfj init``.

``package://`` URIs are left as written: rlfj resolves them itself (``robot.packages`` first,
then ``ROS_PACKAGE_PATH`` and ``AMENT_PREFIX_PATH``, :func:`rlfj.model.urdf.resolve_mesh_uri`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rlfj.errors import ModelError

XACRO_SUFFIXES = (".xacro",)


def is_xacro(path: str | Path) -> bool:
    """Whether ``path`` names a xacro file (``.xacro``, ``.urdf.xacro``)."""
    return str(path).endswith(XACRO_SUFFIXES)


def parse_xacro_args(items: Any) -> dict[str, str]:
    """``NAME:=VALUE`` strings (the command line's) into a mapping; a mapping is taken as it
    is, its values as strings (YAML may read them as numbers or booleans)."""
    if isinstance(items, Mapping):
        return {str(k): _text(v) for k, v in items.items()}
    out: dict[str, str] = {}
    for item in items or ():
        name, sep, value = str(item).partition(":=")
        if not sep or not name:
            raise ModelError(f"xacro argument {item!r}: expected NAME:=VALUE", key="xacro_args")
        out[name] = value
    return out


def _text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def expand_xacro(path: str | Path, args: Mapping[str, Any] | None = None) -> str:
    """The URDF text of the xacro file at ``path`` with the arguments ``args`` (the values of
    its ``<xacro:arg>``; equivalent to ``NAME:=VALUE`` on xacro's command line). An error
    names the xacro file and, where it can be told, the line."""
    from xacrodoc import XacroDoc

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ModelError(f"{path}: cannot read: {exc.strerror}", key="robot.urdf") from None
    import contextlib
    import io

    try:
        with contextlib.redirect_stderr(io.StringIO()):  # xacro's own warnings
            doc = XacroDoc.from_file(
                str(path), subargs=parse_xacro_args(args or {}), resolve_packages=False
            )
            return str(doc.to_urdf_string())
    except ModelError:
        raise
    except Exception as exc:  # noqa: BLE001 - xacro raises many kinds; each becomes one line
        line = _line_of(exc, text)
        msg = " ".join(str(exc).split()) or type(exc).__name__
        where = f"{path}:{line}" if line else str(path)
        raise ModelError(f"{where}: xacro: {msg}", key="robot.urdf") from None


def _line_of(exc: Exception, text: str) -> int | None:
    """The line of ``text`` an xacro error is about: the XML parser's own, else the first line
    holding a name the message quotes (an undefined property or argument, a macro)."""
    lineno = getattr(exc, "lineno", None)
    if isinstance(lineno, int) and lineno > 0:
        return lineno
    msg = str(exc)
    for name in re.findall(r"['\"]([A-Za-z_][\w.:-]*)['\"]", msg) + re.findall(
        r"\$\{([^}]*)\}", msg
    ):
        for i, ln in enumerate(text.splitlines(), 1):
            if name in ln and ("${" in ln or "$(" in ln or "xacro:" in ln):
                return i
    return None
