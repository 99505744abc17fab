"""The files a scenario references: which keys hold paths, and whether those files exist.

Paths are relative to the file that gives them (a base of ``extends`` included: see
:func:`rlfj.scenario.extends.rebase`). A part of :mod:`rlfj.scenario.load`.
"""

from __future__ import annotations

from pathlib import Path

from rlfj.errors import ErrorItem
from rlfj.scenario.yamlnodes import Doc, KeyPath, dotted, value_at, where_is

__all__ = ["PATH_KEYS", "file_errors"]

#: key paths whose values are file or directory paths: relative to the file that gives them, so
#: a base's values are rebased onto the extending file's directory ("*": any key)
PATH_KEYS: tuple[KeyPath, ...] = (
    ("robot", "urdf"),
    ("robot", "packages", "*"),
    ("controller", "model", "urdf"),
    ("controller", "table", "file"),
)


def file_errors(doc: Doc, file: str, base_dir: Path, items: list[ErrorItem]) -> list[ErrorItem]:
    """``robot.urdf`` must be a file and each ``robot.packages`` value a directory (relative to
    the scenario's directory). Values that already have an error are not checked."""
    flagged = {i.path for i in items}
    out: list[ErrorItem] = []

    def check(path: KeyPath, want_dir: bool) -> None:
        value = value_at(doc, path)
        node = doc.nodes.get(path)
        if not isinstance(value, str) or node is None or dotted(path) in flagged:
            return
        p = Path(value)
        resolved = (p if p.is_absolute() else base_dir / p).resolve()
        if not resolved.exists():
            message = f"{'directory' if want_dir else 'file'} not found: {resolved}"
        elif want_dir and not resolved.is_dir():
            message = f"not a directory: {resolved}"
        elif not want_dir and not resolved.is_file():
            message = f"not a file: {resolved}"
        else:
            return
        where, line, col = where_is(doc, node, file)
        out.append(ErrorItem(where, line, col, dotted(path), message))

    check(("robot", "urdf"), want_dir=False)
    packages = value_at(doc, ("robot", "packages"))
    if isinstance(packages, dict):
        for name in packages:
            check(("robot", "packages", name), want_dir=True)
    return out
