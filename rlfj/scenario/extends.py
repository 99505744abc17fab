"""``extends: base.yaml``: a scenario on top of another, deep-merged, the child winning.

The nodes of the merged document remember the file they came from, so errors point into the base
where a value was written there; the base's relative paths are rebased onto the extending file's
directory. A part of :mod:`rlfj.scenario.load`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from rlfj.errors import ErrorItem, ScenarioError
from rlfj.scenario.overrides import DROP, put, under
from rlfj.scenario.reading import read_text
from rlfj.scenario.references import PATH_KEYS
from rlfj.scenario.yamlnodes import Doc, KeyPath, line_col, parse, show

__all__ = ["extend", "rebase"]


def extend(doc: Doc, p: Path, chain: tuple[Path, ...]) -> Doc:
    """Resolve ``extends: base.yaml`` (relative to the file): the base's own ``extends`` first,
    then a deep merge in which the child wins and lists are replaced. Cycles are errors."""
    if not isinstance(doc.data, dict) or "extends" not in doc.data:
        return doc
    ext = doc.data["extends"]
    node = doc.nodes[("extends",)]
    put(doc, ("extends",), DROP, None, doc.file)

    def fail(message: str) -> Doc:
        line, col = line_col(node)
        doc.errors.append(ErrorItem(doc.file, line, col, "extends", message))
        doc.fatal = True  # without its base the file is incomplete: no flood of missing keys
        return doc

    if not isinstance(ext, str) or not ext.strip():
        return fail(f"expected the path of a base scenario file, got {show(node, ext)}")
    base_path = (p.parent / ext).resolve()
    base_file = os.path.normpath(os.path.join(os.path.dirname(doc.file), ext))
    if base_path in chain:
        names = [str(c.name) for c in chain[chain.index(base_path) :]] + [base_path.name]
        return fail(f"extends cycle: {' -> '.join(names)}")
    try:
        text = read_text(base_path, base_file)
    except ScenarioError as exc:
        return fail(f"cannot extend '{ext}': {exc.items[0].message} ({base_path})")
    base = parse(text, base_file)
    if not base.fatal:
        base = extend(base, base_path, (*chain, base_path))
    if base.fatal:
        doc.errors += base.errors
        doc.fatal = True
        return doc
    if base_path.parent != p.parent:
        rebase(base.data, base_path.parent, p.parent)
    return _merge(base, doc)


def rebase(data: Any, from_dir: Path, to_dir: Path) -> None:
    """Rewrite the relative paths at ``PATH_KEYS`` from ``from_dir`` onto ``to_dir``."""

    def visit(value: Any, pattern: KeyPath) -> Any:
        if not pattern:
            if (
                isinstance(value, str)
                and value
                and not Path(value).is_absolute()
                and ("://" not in value)
            ):
                return os.path.relpath(from_dir / value, to_dir)
            return value
        head, rest = pattern[0], pattern[1:]
        if isinstance(value, dict):
            for k in list(value) if head == "*" else [head]:
                if k in value:
                    value[k] = visit(value[k], rest)
        return value

    for pattern in PATH_KEYS:
        visit(data, pattern)


def _merge(base: Doc, child: Doc) -> Doc:
    """``child`` deep-merged onto ``base``: mappings merge key by key, the child wins, anything
    else (lists included) is replaced. Nodes follow their values, with the file they came from."""
    out = Doc(
        errors=[*base.errors, *child.errors],
        bad=base.bad | child.bad,
        fatal=base.fatal or child.fatal,
        file=child.file,
        nodes=dict(base.nodes),
        keys=dict(base.keys),
    )
    for table in (base.nodes, base.keys):
        for n in table.values():
            out.sources[id(n)] = base.sources.get(id(n), base.file)
    out.sources.update(child.sources)

    def take(path: KeyPath) -> None:  # the child's subtree at ``path`` replaces the base's
        for table, src in ((out.nodes, child.nodes), (out.keys, child.keys)):
            for q in [q for q in table if under(q, path)]:
                del table[q]
            table.update({q: n for q, n in src.items() if under(q, path)})

    def merge(b: Any, c: Any, path: KeyPath) -> Any:
        if isinstance(b, dict) and isinstance(c, dict):
            out.nodes[path] = child.nodes[path]
            if path in child.keys:
                out.keys[path] = child.keys[path]
            merged = dict(b)
            for k, v in c.items():
                merged[k] = merge(b[k], v, (*path, k)) if k in b else v
                if k not in b:
                    take((*path, k))
            return merged
        take(path)
        return c

    out.data = merge(base.data, child.data, ())
    return out
