"""Overrides: set one dotted key of a scenario document (``--set key.path=value``, a sweep point).

An override's value keeps the YAML node it was written in, so a value that fails validation is
reported where it was written (the sweep's list item; ``--set`` for the command line). A part of
:mod:`rlfj.scenario.load`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import yaml

from rlfj.errors import ErrorItem, ScenarioError
from rlfj.scenario.yamlnodes import (
    Builder,
    Doc,
    ExpansionError,
    KeyPath,
    Loader,
    check_expansion,
    dotted,
    show,
    where_is,
)

__all__ = ["DROP", "Override", "apply_override", "parse_override", "put", "under"]

#: the value :func:`put` deletes its key with
DROP = object()

#: the "file" of an override given as a string (``load_scenario(path, overrides)``), in its
#: errors' ``FILE: key: message``: a name no file has
OVERRIDES = "<overrides>"


@dataclass(frozen=True)
class Override:
    """Set the dotted ``key`` (list items by index: ``criteria.0.radius``) to ``value``.

    ``node`` is where the value was written (an ``overrides`` string, a sweep's list item)
    and ``source`` the file it is in (:data:`OVERRIDES` for a string given to
    :func:`~rlfj.scenario.load.load_scenario`; the CLI words it as its flag, ``--set``):
    errors in the value point there.
    """

    key: str
    value: Any
    node: yaml.Node | None = None
    source: str = "<overrides>"

    @property
    def path(self) -> KeyPath:
        return tuple(int(p) if p.isdigit() else p for p in self.key.split("."))


_KEY_RE = re.compile(r"^[A-Za-z0-9_\-]+(\.[A-Za-z0-9_\-]+)*$")


def parse_override(text: str) -> Override:
    """``key.path=value`` (the value is read as YAML: ``1e3`` a number, ``[1, 2]`` a list)."""
    key, eq, raw = text.partition("=")
    key = key.strip()
    label = OVERRIDES
    if not eq or not _KEY_RE.match(key):
        raise ScenarioError(
            [ErrorItem(label, None, None, "", f"expected key.path=value, got {text!r}")]
        )
    if key == "extends" or key.startswith("extends."):
        raise ScenarioError([ErrorItem(label, None, None, key, "extends cannot be overridden")])
    if not raw.strip():
        return Override(key, None, None, label)
    tmp = Doc(file=label)
    try:
        loader = Loader(raw)
        node = loader.get_single_node()
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ScenarioError(
            [ErrorItem(label, None, None, key, f"cannot read the value {raw!r}: {problem}")]
        ) from None
    if node is None:
        return Override(key, None, None, label)
    try:
        check_expansion(node)
    except ExpansionError as exc:
        raise ScenarioError([ErrorItem(label, None, None, key, exc.message)]) from None
    value = Builder(label, tmp, loader).build(node, tuple(key.split(".")))
    loader.dispose()
    if tmp.errors:
        raise ScenarioError([ErrorItem(label, None, None, key, e.message) for e in tmp.errors])
    return Override(key, value, node, label)


def under(p: KeyPath, prefix: KeyPath) -> bool:
    """Whether key path ``p`` is ``prefix`` or below it."""
    return p[: len(prefix)] == prefix


def _graft(doc: Doc, path: KeyPath, node: yaml.Node, value: Any, source: str) -> None:
    """Record ``node`` (and the nodes of its items) as the nodes of the value at ``path``."""
    doc.nodes[path] = node
    if source != doc.file:
        doc.sources[id(node)] = source
    if isinstance(node, yaml.MappingNode) and isinstance(value, dict):
        for k_node, v_node in node.value:
            if isinstance(k_node, yaml.ScalarNode) and k_node.value in value:
                doc.keys[(*path, k_node.value)] = k_node
                if source != doc.file:
                    doc.sources[id(k_node)] = source
                _graft(doc, (*path, k_node.value), v_node, value[k_node.value], source)
    elif isinstance(node, yaml.SequenceNode) and isinstance(value, list):
        for i, (item, v) in enumerate(zip(node.value, value, strict=False)):
            _graft(doc, (*path, i), item, v, source)


def put(doc: Doc, path: KeyPath, value: Any, node: yaml.Node | None, source: str) -> str | None:
    """Set (or with ``DROP`` delete) the value at ``path``; None, or why it cannot be set."""
    holder = doc.data
    for i, part in enumerate(path[:-1]):
        if isinstance(holder, dict):
            if part not in holder or holder[part] is None:
                holder[part] = {}
            holder = holder[part]
        elif isinstance(holder, list) and isinstance(part, int):
            if not 0 <= part < len(holder):
                return f"{dotted(path[: i + 1])}: no item {part} (the list has {len(holder)})"
            holder = holder[part]
        else:
            return f"{dotted(path[:i]) or 'the top level'} is not a mapping"
        if not isinstance(holder, dict | list):
            return f"{dotted(path[: i + 1])} is {show(None, holder)}, not a mapping"
    last = path[-1]
    if isinstance(holder, list):
        if not isinstance(last, int) or not 0 <= last < len(holder):
            return f"{dotted(path[:-1])} is a list: give an item index below {len(holder)}"
    elif not isinstance(holder, dict):
        return f"{dotted(path[:-1])} is not a mapping"
    for table in (doc.nodes, doc.keys):
        for p in [p for p in table if under(p, path)]:
            del table[p]
    doc.bad -= {p for p in doc.bad if under(p, path)}
    if value is DROP:
        if isinstance(holder, dict):
            holder.pop(last, None)
        return None
    if isinstance(holder, dict):
        holder[last] = value
    else:
        holder[last] = value
    if node is not None:
        _graft(doc, path, node, value, source)
    return None


def apply_override(doc: Doc, ov: Override) -> None:
    """Set ``ov`` in ``doc``; a key that cannot be set becomes an error of ``doc``."""
    problem = put(doc, ov.path, ov.value, ov.node, ov.source)
    if problem is not None:
        where, line, col = where_is(doc, ov.node, ov.source)
        if ov.node is None and ov.source != OVERRIDES:
            where = ov.source
        doc.errors.append(ErrorItem(where, line, col, ov.key, f"cannot set: {problem}"))
