"""Load a scenario file: YAML -> validated :class:`ScenarioSpec` with file positions in errors.

The steps, one module each:

1. :mod:`~rlfj.scenario.reading` reads the file's text (bounded, decoded) and
   :mod:`~rlfj.scenario.yamlnodes` parses it with a restricted YAML loader into plain data that
   keeps every value's node (line, column); duplicate keys, tags, alias bombs are errors;
2. :mod:`~rlfj.scenario.extends`: ``extends: base.yaml`` merged in (the child wins);
3. :mod:`~rlfj.scenario.overrides`: ``--set key.path=value`` overrides (and sweep points) set;
4. the schema (:class:`ScenarioSpec`), its errors placed by :mod:`~rlfj.scenario.positions` as
   ``FILE:LINE:COL: dotted.key.path: message`` items;
5. :mod:`~rlfj.scenario.references`: the files the scenario names must exist.

All problems of a file are raised at once, sorted by position, as one :class:`ScenarioError`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from rlfj.errors import ErrorItem, ScenarioError
from rlfj.scenario.extends import extend
from rlfj.scenario.overrides import DROP, Override, apply_override, parse_override, put
from rlfj.scenario.positions import schema_errors
from rlfj.scenario.reading import MAX_FILE_BYTES, read_text
from rlfj.scenario.references import PATH_KEYS, file_errors
from rlfj.scenario.schema import ScenarioSpec
from rlfj.scenario.yamlnodes import (
    MAX_ALIAS_NODES,
    MAX_DEPTH,
    Doc,
    KeyPath,
    copy_doc,
    dotted,
    line_col,
    parse,
)

__all__ = [
    "MAX_ALIAS_NODES",
    "MAX_DEPTH",
    "MAX_FILE_BYTES",
    "PATH_KEYS",
    "Override",
    "Scenario",
    "apply_overrides",
    "json_schema",
    "load_scenario",
    "load_scenario_text",
    "node_of",
    "parse_override",
    "parse_yaml",
    "spec_sha256",
    "validate_files",
]

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


@dataclass(frozen=True)
class Scenario:
    """A validated scenario and where it came from."""

    spec: ScenarioSpec
    path: Path  # the scenario file (absolute)
    text: str  # the YAML text as read
    sha256: str  # of the fully resolved scenario (canonical JSON of the spec)
    #: (line, col) of every key path's value in the file, dotted ("robot.joints.j2")
    positions: dict[str, tuple[int, int]] = field(default_factory=dict, compare=False, repr=False)
    #: the merged YAML document (data, nodes, their files) that ``apply_overrides`` re-validates
    doc: Doc | None = field(default=None, compare=False, repr=False)

    def position(self, key: str) -> tuple[int | None, int | None]:
        """(line, col) of ``key`` or of its nearest ancestor that is in the file."""
        parts = key.split(".")
        while parts:
            pos = self.positions.get(".".join(parts))
            if pos is not None:
                return pos
            parts.pop()
        return (None, None)

    def error(self, key: str, message: str) -> ScenarioError:
        """A :class:`ScenarioError` at ``key``'s position in this scenario's file."""
        line, col = self.position(key)
        return ScenarioError([ErrorItem(str(self.path), line, col, key, message)])

    @property
    def base_dir(self) -> Path:
        return self.path.parent

    def resolve_path(self, p: str) -> Path:
        """Paths in a scenario are relative to the scenario file."""
        q = Path(p)
        return q if q.is_absolute() else (self.base_dir / q).resolve()

    def resolved_yaml(self) -> str:
        """The fully resolved scenario as YAML text (defaults filled in)."""
        data = self.spec.model_dump(mode="json", by_alias=True)
        return yaml.safe_dump(data, sort_keys=False)


def spec_sha256(spec: ScenarioSpec) -> str:
    """The hash of the fully resolved ``spec`` (its canonical JSON)."""
    return hashlib.sha256(spec.model_dump_json(by_alias=True).encode()).hexdigest()


# --------------------------------------------------------------------------- public entry points


def load_scenario(path: str | Path, overrides: Iterable[str | Override] = ()) -> Scenario:
    """Read, parse and validate a scenario file; raise :class:`ScenarioError` with every problem.

    Besides the schema, the files a scenario references (``robot.urdf``, ``robot.packages``) must
    exist, relative to the scenario file's directory. ``extends: base.yaml`` is merged in first
    (see :func:`~rlfj.scenario.extends.extend`), then ``overrides`` (``--set key.path=value``
    strings) are applied.
    """
    return load_scenario_text(read_text(Path(path), str(path)), path, overrides)


def load_scenario_text(
    text: str, path: str | Path = "<string>", overrides: Iterable[str | Override] = ()
) -> Scenario:
    """Parse and validate scenario ``text`` as if read from ``path`` (used in messages and as the
    base of relative paths; the file itself is not read)."""
    file = str(path)
    p = Path(path).resolve()
    ovs = [parse_override(o) if isinstance(o, str) else o for o in overrides]
    doc = parse(text, file)
    if not doc.fatal:
        doc = extend(doc, p, (p,))
    return _validated(doc, text, p, ovs)


def apply_overrides(
    scn: Scenario, overrides: Iterable[Override], drop: Iterable[str] = ()
) -> Scenario:
    """``scn`` with ``overrides`` applied and the top-level keys ``drop`` removed, validated again
    (errors point at each override's own node: a sweep value, a ``--set`` option)."""
    if scn.doc is None:
        raise ValueError("this Scenario was not made by the loader; it has no document")
    doc = copy_doc(scn.doc)
    for key in drop:
        put(doc, (key,), DROP, None, doc.file)
    return _validated(doc, scn.text, scn.path, list(overrides))


def _validated(doc: Doc, text: str, p: Path, overrides: list[Override]) -> Scenario:
    """``doc`` with ``overrides`` applied, validated; every problem raised at once."""
    file = doc.file
    if not doc.fatal:
        doc = copy_doc(doc) if overrides else doc
        for ov in overrides:
            apply_override(doc, ov)
    spec: ScenarioSpec | None = None
    items = list(doc.errors)
    if not doc.fatal:
        try:
            spec = ScenarioSpec.model_validate(doc.data)
        except ValidationError as exc:
            items += schema_errors(exc, doc, file)
        items += file_errors(doc, file, p.parent, items)
    if items or spec is None:
        raise ScenarioError(_sorted(items))
    positions = {
        dotted(k): line_col(n)
        for k, n in doc.nodes.items()
        if k and doc.sources.get(id(n), file) == file
    }
    return Scenario(
        spec=spec, path=p, text=text, sha256=spec_sha256(spec), positions=positions, doc=doc
    )


def parse_yaml(text: str, file: str = "<string>") -> Any:
    """The plain data of YAML ``text`` read the way scenario files are read (no schema): raise
    :class:`ScenarioError` for syntax errors, duplicate keys, tags, alias bombs, a top level that is
    not a mapping."""
    doc = parse(text, file)
    if doc.errors:
        raise ScenarioError(_sorted(doc.errors))
    return doc.data


def validate_files(
    paths: Iterable[str | Path], overrides: Iterable[str | Override] = ()
) -> list[ErrorItem]:
    """Check scenario files; return every problem of every file (an empty list: all are valid)."""
    items: list[ErrorItem] = []
    overrides = list(overrides)
    for path in paths:
        try:
            load_scenario(path, overrides)
        except ScenarioError as exc:
            items += exc.items
    return items


def json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of scenario files, for editors' completion and checks."""
    body = ScenarioSpec.model_json_schema(by_alias=True)
    body.pop("title", None)
    return {"$schema": JSON_SCHEMA_DIALECT, "title": "rlfj scenario", **body}


def node_of(scn: Scenario, path: KeyPath) -> tuple[yaml.Node | None, str]:
    """The YAML node at key ``path`` of ``scn``'s merged document and the file it is in."""
    if scn.doc is None:
        return None, str(scn.path)
    node = scn.doc.nodes.get(tuple(path))
    return node, (scn.doc.sources.get(id(node), scn.doc.file) if node else scn.doc.file)


def _sorted(items: list[ErrorItem]) -> list[ErrorItem]:
    unique = list(dict.fromkeys(items))
    return sorted(unique, key=lambda i: (i.line or 0, i.col or 0, i.path))
