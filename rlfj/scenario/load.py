"""Load a scenario file: YAML -> validated :class:`ScenarioSpec` with file positions in errors.

The YAML text is *composed* (not constructed) with a restricted :class:`yaml.SafeLoader`, so every
mapping key, mapping value and sequence item keeps its (line, column). The loader then builds the
plain Python data itself, which lets it

- reject duplicate keys (PyYAML silently keeps the last one), every tag outside plain YAML
  (``!!python/...``, ``!custom``, ``!!binary``, ...), non-string keys and recursive aliases;
- bound the nesting depth and the growth that aliases may cause ("billion laughs");
- read ``1e3``/``1E-4`` as floats (YAML 1.1 needs a dot and a signed exponent) and leave dates as
  strings.

Every pydantic error is mapped back onto the node tree: its ``loc`` tuple is walked alongside the
schema types (so the tags pydantic inserts for union members are skipped) and becomes a
``FILE:LINE:COL: dotted.key.path: message`` :class:`ErrorItem`. All problems of a file are raised at
once, sorted by position, as one :class:`ScenarioError`.
"""

from __future__ import annotations

import hashlib
import os
import re
import types
import typing
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Union

import yaml
from pydantic import BaseModel, Discriminator, Tag, ValidationError
from pydantic.fields import FieldInfo

from rlfj.errors import ErrorItem, ScenarioError, did_you_mean
from rlfj.scenario import schema
from rlfj.scenario.schema import ScenarioSpec

__all__ = [
    "MAX_ALIAS_NODES",
    "MAX_DEPTH",
    "MAX_FILE_BYTES",
    "Override",
    "Scenario",
    "apply_overrides",
    "json_schema",
    "load_scenario",
    "load_scenario_text",
    "parse_override",
    "parse_yaml",
    "spec_sha256",
    "validate_files",
]

MAX_FILE_BYTES = 2 * 1024 * 1024
"""Scenario files larger than this are rejected before parsing."""
MAX_ALIAS_NODES = 100_000
"""How many nodes aliases may add to the document when expanded (bounds "billion laughs")."""
MAX_DEPTH = 50
"""Deepest nesting of mappings and lists, aliases included."""

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

Key = str | int
KeyPath = tuple[Key, ...]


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
    doc: _Doc | None = field(default=None, compare=False, repr=False)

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
    return hashlib.sha256(spec.model_dump_json(by_alias=True).encode()).hexdigest()


# --------------------------------------------------------------------------- public entry points


def load_scenario(path: str | Path, overrides: Iterable[str | Override] = ()) -> Scenario:
    """Read, parse and validate a scenario file; raise :class:`ScenarioError` with every problem.

    Besides the schema, the files a scenario references (``robot.urdf``, ``robot.packages``) must
    exist, relative to the scenario file's directory. ``extends: base.yaml`` is merged in first
    (see :func:`_extend`), then ``overrides`` (``--set key.path=value`` strings) are applied.
    """
    return load_scenario_text(_read_text(Path(path), str(path)), path, overrides)


def load_scenario_text(
    text: str, path: str | Path = "<string>", overrides: Iterable[str | Override] = ()
) -> Scenario:
    """Parse and validate scenario ``text`` as if read from ``path`` (used in messages and as the
    base of relative paths; the file itself is not read)."""
    file = str(path)
    p = Path(path).resolve()
    ovs = [parse_override(o) if isinstance(o, str) else o for o in overrides]
    doc = _parse(text, file)
    if not doc.fatal:
        doc = _extend(doc, p, (p,))
    return _validated(doc, text, p, ovs)


def apply_overrides(
    scn: Scenario, overrides: Iterable[Override], drop: Iterable[str] = ()
) -> Scenario:
    """``scn`` with ``overrides`` applied and the top-level keys ``drop`` removed, validated again
    (errors point at each override's own node: a sweep value, a ``--set`` option)."""
    if scn.doc is None:
        raise ValueError("this Scenario was not made by the loader; it has no document")
    doc = _copy_doc(scn.doc)
    for key in drop:
        _put(doc, (key,), _DROP, None, doc.file)
    return _validated(doc, scn.text, scn.path, list(overrides))


def _validated(doc: _Doc, text: str, p: Path, overrides: list[Override]) -> Scenario:
    file = doc.file
    if not doc.fatal:
        doc = _copy_doc(doc) if overrides else doc
        for ov in overrides:
            _apply_override(doc, ov)
    spec: ScenarioSpec | None = None
    items = list(doc.errors)
    if not doc.fatal:
        try:
            spec = ScenarioSpec.model_validate(doc.data)
        except ValidationError as exc:
            items += _schema_errors(exc, doc, file)
        items += _file_errors(doc, file, p.parent, items)
    if items or spec is None:
        raise ScenarioError(_sorted(items))
    positions = {
        _dotted(k): _line_col(n)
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
    doc = _parse(text, file)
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


# --------------------------------------------------------------------------- reading


def _read_text(p: Path, file: str) -> str:
    def fail(message: str, line: int | None = None) -> ScenarioError:
        return ScenarioError([ErrorItem(file, line, None, "", message)])

    try:
        size = p.stat().st_size
        if p.is_dir():
            raise fail("is a directory, not a scenario file")
        if size > MAX_FILE_BYTES:
            raise fail(f"file is too large ({size} bytes; the limit is {_mib(MAX_FILE_BYTES)})")
        with p.open("rb") as f:  # FIFOs and devices report no size: read one byte past the cap
            raw = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise fail("file not found") from None
    except OSError as exc:
        raise fail(f"cannot read the file: {exc.strerror or exc}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise fail(f"file is too large (more than {_mib(MAX_FILE_BYTES)})")
    try:
        if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
            return raw.decode("utf-16")
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise fail(
            f"not UTF-8 text (byte 0x{raw[exc.start]:02x} cannot be decoded)", line
        ) from None


def _mib(n: int) -> str:
    return f"{n / 2**20:g} MiB"


# --------------------------------------------------------------------------- YAML


_T = "tag:yaml.org,2002:"
MAP_TAG, SEQ_TAG, STR_TAG, NULL_TAG = _T + "map", _T + "seq", _T + "str", _T + "null"
BOOL_TAG, INT_TAG, FLOAT_TAG = _T + "bool", _T + "int", _T + "float"
MERGE_TAG, VALUE_TAG, TIMESTAMP_TAG = _T + "merge", _T + "value", _T + "timestamp"
SCALAR_TAGS = {STR_TAG, NULL_TAG, BOOL_TAG, INT_TAG, FLOAT_TAG}

# A float with an exponent and no dot (1e3, -2E-4, +5e+2), or a dot and an unsigned exponent
# (1.0e3, .5e3): YAML 1.1's float needs a dot and a signed exponent, so PyYAML reads these as text.
_EXP_FLOAT = re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$")


class _Loader(yaml.SafeLoader):
    """SafeLoader that composes with a nesting bound; see the module docstring for the resolvers."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self._depth >= MAX_DEPTH:
            mark = self.peek_event().start_mark
            raise yaml.composer.ComposerError(
                None, None, f"nesting is deeper than {MAX_DEPTH} levels", mark
            )
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag not in (TIMESTAMP_TAG, VALUE_TAG)]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(FLOAT_TAG, _EXP_FLOAT, list("-+0123456789."))


@dataclass
class _Doc:
    """The data of a YAML document and, for every key path, its value node and key node."""

    data: Any = None
    nodes: dict[KeyPath, yaml.Node] = field(default_factory=dict)
    keys: dict[KeyPath, yaml.Node] = field(default_factory=dict)
    errors: list[ErrorItem] = field(default_factory=list)
    bad: set[KeyPath] = field(default_factory=set)  # values replaced by None after an error
    fatal: bool = False  # nothing to validate
    file: str = "<string>"  # the file the document was read from (as named by the caller)
    #: id(node) -> the file a node came from, when not ``file`` (a base of ``extends``, ``--set``)
    sources: dict[int, str] = field(default_factory=dict)

    def get(self, path: KeyPath) -> Any:
        value = self.data
        for part in path:
            value = value[part]
        return value


def _line_col(node: yaml.Node) -> tuple[int, int]:
    return node.start_mark.line + 1, node.start_mark.column + 1


def _dotted(path: KeyPath) -> str:
    return ".".join(str(p) for p in path)


def _short_tag(tag: str) -> str:
    return "!!" + tag[len(_T) :] if tag.startswith(_T) else tag


def _parse(text: str, file: str) -> _Doc:
    doc = _Doc(file=file)

    def fatal(line: int | None, col: int | None, message: str) -> _Doc:
        doc.errors.append(ErrorItem(file, line, col, "", message))
        doc.fatal = True
        return doc

    try:
        loader = _Loader(text)
        root = loader.get_single_node()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        problem = exc.problem or exc.context or "invalid YAML"
        context, cmark = exc.context, exc.context_mark
        if context and exc.problem:
            if not context.startswith("while"):
                problem = f"{context}, {problem}"
            elif cmark is not None and mark is not None and cmark.line != mark.line:
                problem += f" ({context} started on line {cmark.line + 1})"
        if isinstance(exc, yaml.scanner.ScannerError | yaml.parser.ParserError):
            problem = f"YAML syntax error: {problem}"
        if mark is None:
            return fatal(None, None, problem)
        return fatal(mark.line + 1, mark.column + 1, problem)
    except yaml.reader.ReaderError as exc:
        before = text[: exc.position]
        line, col = before.count("\n") + 1, len(before) - (before.rfind("\n") + 1) + 1
        return fatal(line, col, f"character #x{exc.character:04x} is not allowed in YAML text")
    except RecursionError:
        return fatal(None, None, f"nesting is deeper than {MAX_DEPTH} levels")

    if root is None:
        return fatal(None, None, "the file is empty: expected a mapping of scenario keys")
    try:
        _check_expansion(root)
    except _ExpansionError as exc:
        line, col = _line_col(exc.node)
        return fatal(line, col, exc.message)
    if not isinstance(root, yaml.MappingNode):
        line, col = _line_col(root)
        what = "a list" if isinstance(root, yaml.SequenceNode) else f"the value {root.value!r}"
        return fatal(line, col, f"the top level must be a mapping of scenario keys, got {what}")
    doc.nodes[()] = root
    doc.data = _Builder(file, doc, loader).build(root, ())
    loader.dispose()
    return doc


class _ExpansionError(Exception):
    def __init__(self, node: yaml.Node, message: str):
        super().__init__(message)
        self.node, self.message = node, message


def _check_expansion(root: yaml.Node) -> None:
    """Reject recursive aliases, nesting deeper than MAX_DEPTH, and aliases that would add more
    than MAX_ALIAS_NODES nodes: sizes are memoised per node, so this costs one pass over the
    composed nodes however large the expansion would be."""
    sizes: dict[int, int] = {}
    active: set[int] = set()
    worst: list[Any] = [0, None]  # the biggest re-used (aliased) node

    def size(node: yaml.Node, depth: int) -> int:
        key = id(node)
        if key in sizes:
            if sizes[key] > worst[0]:
                worst[:] = [sizes[key], node]
            return sizes[key]
        if key in active:
            raise _ExpansionError(node, "recursive alias: this anchor contains itself")
        if depth > MAX_DEPTH:
            raise _ExpansionError(node, f"nesting (through aliases) is deeper than {MAX_DEPTH}")
        active.add(key)
        total = 1
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                total += size(k, depth + 1) + size(v, depth + 1)
        elif isinstance(node, yaml.SequenceNode):
            for item in node.value:
                total += size(item, depth + 1)
        active.discard(key)
        sizes[key] = total
        return total

    expanded = size(root, 1)
    if expanded - len(sizes) > MAX_ALIAS_NODES:
        raise _ExpansionError(
            worst[1],
            f"aliases expand the document by more than {MAX_ALIAS_NODES} nodes (to {expanded}); "
            "is this a 'billion laughs' bomb? The anchor expanded most is defined here",
        )


class _Builder:
    """Turns composed nodes into dicts, lists and scalars, recording nodes and problems."""

    def __init__(self, file: str, doc: _Doc, loader: _Loader):
        self.file, self.doc, self.loader = file, doc, loader

    def error(self, node: yaml.Node, path: KeyPath, message: str) -> None:
        line, col = _line_col(node)
        self.doc.errors.append(ErrorItem(self.file, line, col, _dotted(path), message))

    def build(self, node: yaml.Node, path: KeyPath) -> Any:
        if isinstance(node, yaml.MappingNode):
            if node.tag != MAP_TAG:
                return self.bad_tag(node, path)
            out: dict[str, Any] = {}
            for key, key_node, value_node in self.entries(node, path):
                sub = (*path, key)
                self.doc.nodes[sub], self.doc.keys[sub] = value_node, key_node
                out[key] = self.build(value_node, sub)
            return out
        if isinstance(node, yaml.SequenceNode):
            if node.tag != SEQ_TAG:
                return self.bad_tag(node, path)
            items = []
            for i, item in enumerate(node.value):
                self.doc.nodes[(*path, i)] = item
                items.append(self.build(item, (*path, i)))
            return items
        if node.tag in (MERGE_TAG, VALUE_TAG):  # '<<' or '=' as a value: plain text
            return node.value
        if node.tag not in SCALAR_TAGS:
            return self.bad_tag(node, path)
        try:
            return self.loader.construct_object(node)
        except (yaml.YAMLError, ValueError, TypeError):
            self.doc.bad.add(path)
            self.error(node, path, f"cannot read '{_clip(node.value)}' as {_short_tag(node.tag)}")
            return None

    def bad_tag(self, node: yaml.Node, path: KeyPath) -> None:
        self.doc.bad.add(path)
        tag = _short_tag(node.tag)
        why = " (python tags could run code)" if tag.startswith("!!python/") else ""
        self.error(
            node,
            path,
            f"YAML tag {tag} is not allowed{why}; a scenario holds only plain mappings, lists, "
            "strings, numbers, booleans and null",
        )
        return None

    def entries(
        self, node: yaml.MappingNode, path: KeyPath
    ) -> Iterator[tuple[str, yaml.Node, yaml.Node]]:
        """The (key, key node, value node) of a mapping: its own keys (duplicates are errors),
        then those merged in with ``<<: *anchor`` that it does not override."""
        own: dict[str, yaml.Node] = {}
        pairs: dict[str, tuple[yaml.Node, yaml.Node]] = {}
        merged: list[tuple[str, yaml.Node, yaml.Node]] = []
        for key_node, value_node in node.value:
            if key_node.tag == MERGE_TAG:
                merged += self.merge_sources(value_node, path)
                continue
            key = self.key(key_node, path)
            if key is None:
                continue
            if key in own:
                first, again = own[key].start_mark.line + 1, key_node.start_mark.line + 1
                where = f"lines {first} and {again}" if first != again else f"twice on line {first}"
                self.error(key_node, (*path, key), f"duplicate key '{key}' ({where})")
            own[key] = key_node
            pairs[key] = (key_node, value_node)
        for key, (key_node, value_node) in pairs.items():
            yield key, key_node, value_node
        for key, key_node, value_node in merged:
            if key not in pairs:
                pairs[key] = (key_node, value_node)
                yield key, key_node, value_node

    def merge_sources(
        self, node: yaml.Node, path: KeyPath
    ) -> list[tuple[str, yaml.Node, yaml.Node]]:
        sources = node.value if isinstance(node, yaml.SequenceNode) else [node]
        out: list[tuple[str, yaml.Node, yaml.Node]] = []
        seen: set[str] = set()
        for source in sources:  # earlier sources win
            if not isinstance(source, yaml.MappingNode) or source.tag != MAP_TAG:
                self.error(source, path, "'<<' merges only mappings (or a list of mappings)")
                continue
            for key, key_node, value_node in self.entries(source, path):
                if key not in seen:
                    seen.add(key)
                    out.append((key, key_node, value_node))
        return out

    def key(self, node: yaml.Node, path: KeyPath) -> str | None:
        if not isinstance(node, yaml.ScalarNode):
            kind = "a mapping" if isinstance(node, yaml.MappingNode) else "a list"
            self.error(node, path, f"a key must be a string, got {kind}")
            return None
        if node.tag == STR_TAG:
            return str(node.value)
        value = self.build(node, path)
        if isinstance(value, str):  # '=' and the like
            return value
        if value is None and node.tag not in SCALAR_TAGS:
            return None
        self.error(node, path, f"a key must be a string, got {_show(node, value, want_str=True)}")
        return None


# --------------------------------------------------------------------------- pydantic -> items

_TYPE_WORDS = {
    "string_type": "a string",
    "float_type": "a number",
    "float_parsing": "a number",
    "int_type": "an integer",
    "int_parsing": "an integer",
    "int_from_float": "an integer",
    "bool_type": "true or false",
    "bool_parsing": "true or false",
    "list_type": "a list",
    "tuple_type": "a list",
    "dict_type": "a mapping",
    "model_type": "a mapping",
    "model_attributes_type": "a mapping",
    "none_required": "null",
}
_COMPARE = {
    "greater_than": ("gt", "greater than"),
    "greater_than_equal": ("ge", "at least"),
    "less_than": ("lt", "less than"),
    "less_than_equal": ("le", "at most"),
}
# Models whose validators validate their extra keys as another model (see the report in
# Joints): an error there carries the nested model's loc without the extra key. Remove when the
# schema types its extras (``__pydantic_extra__: dict[str, JointParams]``).
_EXTRA_TYPES: dict[Any, Any] = {
    getattr(schema, name): schema.JointParams
    for name in ("Joints", "ModelJoints")
    if hasattr(schema, name)
}


@dataclass
class _Located:
    path: KeyPath  # the dotted key path to show
    node: yaml.Node | None  # whose position to show
    message: str
    type_error_at: KeyPath | None = None  # a plain type mismatch at this path
    union: tuple[KeyPath, str] | None = None  # (path of a smart union, the member tried)
    want: str = ""  # for type mismatches: what was expected ("a number")
    shown: str = ""  # the bad value as shown in the message


def _schema_errors(exc: ValidationError, doc: _Doc, file: str) -> list[ErrorItem]:
    located = [_locate_or_raw(err, doc) for err in exc.errors(include_url=False)]
    located = _merge_union_branches(located, doc)
    items = []
    for loc in located:
        if any(loc.path[: len(bad)] == bad for bad in doc.bad):
            continue  # already reported while reading the YAML
        where, line, col = _where(doc, loc.node, file)
        items.append(ErrorItem(where, line, col, _dotted(loc.path), loc.message))
    return items


def _locate_or_raw(err: Any, doc: _Doc) -> _Located:
    try:
        return _locate(err, doc)
    except Exception:  # a loc this mapping does not understand: still report it, unplaced
        path = tuple(p for p in err["loc"] if isinstance(p, int | str))
        return _Located(path, doc.nodes.get(()), str(err["msg"]))


def _locate(err: Any, doc: _Doc) -> _Located:
    kind: str = err["type"]
    loc: tuple[Key, ...] = tuple(err["loc"])
    ctx: dict[str, Any] = err.get("ctx") or {}
    final = loc[-1] if kind == "missing" and loc else None
    walk = _walk(loc[:-1] if final is not None else loc, doc, err.get("input"))
    path, node = walk.path, doc.nodes.get(walk.path)

    if kind == "missing":
        if isinstance(final, int):  # a tuple with too few items
            n = _tuple_length(walk.tp)
            have = len(doc.get(path)) if isinstance(doc.get(path), list) else 0
            want = f"{n} values" if n else "more values"
            return _Located(path, node, f"expected {want}, got {have}")
        return _Located((*path, str(final)), node, f"required key '{final}' is missing")
    if kind == "extra_forbidden":
        key = str(path[-1]) if path else ""
        names = _field_names(walk.parent_tp)
        return _Located(
            path, doc.keys.get(path, node), f"unknown key '{key}'{did_you_mean(key, names)}"
        )
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        disc = str(ctx.get("discriminator", "'type'")).strip("'")
        tags = _union_tags(walk.tp, walk.disc) or re.findall(
            r"'([^']*)'", str(ctx.get("expected_tags", ""))
        )
        sub = (*path, disc)
        if kind == "union_tag_not_found" or sub not in doc.nodes:
            return _Located(
                sub, node, f"required key '{disc}' is missing (one of: {', '.join(tags)})"
            )
        value = _get(doc, sub)
        if isinstance(value, str):
            message = f"unknown {disc} '{value}'{did_you_mean(value, tags)}"
        else:
            message = f"expected one of: {', '.join(tags)}, got {_show(doc.nodes[sub], value)}"
        return _Located(sub, doc.nodes[sub], message)

    value = err.get("input")
    own = _get(doc, path)
    if own is value or (type(own) is type(value) and own == value):
        shown = _show(node, value, want_str=kind == "string_type")
    else:  # the walk stopped above the bad value
        shown = _show(None, value)
    if kind in _TYPE_WORDS:
        want = _TYPE_WORDS[kind]
        return _Located(
            path,
            node,
            f"expected {want}, got {shown}",
            type_error_at=path,
            union=walk.union,
            want=want,
            shown=shown,
        )
    if kind in _COMPARE:
        key, words = _COMPARE[kind]
        message = f"must be {words} {_num(ctx.get(key))}, got {shown}"
    elif kind == "finite_number":
        message = f"must be a finite number, got {shown}"
    elif kind == "too_short":
        n = ctx.get("min_length")
        message = f"needs at least {n} item{'' if n == 1 else 's'}, got {ctx.get('actual_length')}"
    elif kind == "too_long" and _tuple_length(walk.tp):
        message = f"expected {_tuple_length(walk.tp)} values, got {ctx.get('actual_length')}"
    elif kind == "too_long":
        message = f"takes at most {ctx.get('max_length')} items, got {ctx.get('actual_length')}"
    elif kind == "literal_error":
        options = re.findall(r"'([^']*)'", str(ctx.get("expected", "")))
        if isinstance(value, str):
            message = f"unknown value {shown}{did_you_mean(value, options)}"
        else:
            message = f"expected one of: {', '.join(options)}, got {shown}"
    elif kind == "string_pattern_mismatch":
        message = f"{shown} does not match the pattern {ctx.get('pattern')}"
    elif kind in ("value_error", "assertion_error"):
        message = re.sub(r"^(Value|Assertion) error, ", "", err["msg"])
        keyed = re.match(r"^@([\w.]+): (.*)$", message, re.S)
        if keyed:  # a cross-field check names the key it belongs to (relative to this model)
            sub = tuple(int(x) if x.isdigit() else x for x in keyed.group(1).split("."))
            full = (*path, *sub)
            return _Located(full, doc.nodes.get(full, node), keyed.group(2))
    else:
        message = f"{err['msg']} (got {shown})"
    return _Located(path, node, message, union=walk.union)


def _merge_union_branches(located: list[_Located], doc: _Doc) -> list[_Located]:
    """A value that matches no member of ``float | list[float]`` gets one error per member. Keep
    the members the value got furthest in; if it is the wrong type for all, say so once."""
    groups: dict[KeyPath, list[_Located]] = {}
    for loc in located:
        if loc.union is not None:
            groups.setdefault(loc.union[0], []).append(loc)
    drop: set[int] = set()
    extra: list[_Located] = []
    for upath, group in groups.items():
        branches: dict[str, list[_Located]] = {}
        for loc in group:
            assert loc.union is not None
            branches.setdefault(loc.union[1], []).append(loc)
        if len(branches) < 2:
            continue

        def shallow(items: list[_Located], upath: KeyPath = upath) -> bool:
            return all(i.type_error_at == upath for i in items)

        if all(shallow(b) for b in branches.values()):
            wants = list(dict.fromkeys(i.want for b in branches.values() for i in b))
            first = group[0]
            message = f"expected {' or '.join(wants)}, got {first.shown}"
            extra.append(_Located(first.path, first.node, message))
            drop.update(id(i) for i in group)
        else:
            for b in branches.values():
                if shallow(b):
                    drop.update(id(i) for i in b)
    return [loc for loc in located if id(loc) not in drop] + extra


@dataclass
class _Walk:
    path: KeyPath = ()
    tp: Any = ScenarioSpec  # the schema type at ``path`` (None: unknown)
    parent_tp: Any = None  # the type that holds the last key of ``path``
    disc: str | None = None  # the discriminator of the union at ``path``, if any
    union: tuple[KeyPath, str] | None = None


def _walk(loc: tuple[Key, ...], doc: _Doc, error_input: Any) -> _Walk:
    """Follow pydantic's ``loc`` down the data, consuming the tags that name union members."""
    w = _Walk()
    disc: str | None = None
    for i, part in enumerate(loc):
        tp, disc = _unwrap(w.tp, disc)
        members = _members(tp)
        if disc is not None or len(members) > 1:  # ``part`` names the member that was tried
            if disc is None:
                w.union = (w.path, str(part))
            w.tp, disc = _pick_member(tp, members, disc, part), None
            continue
        data = _get(doc, w.path)
        if isinstance(data, list) and isinstance(part, int) and 0 <= part < len(data):
            w.parent_tp, w.path = tp, (*w.path, part)
            w.tp = _item_type(tp, part)
            continue
        if isinstance(data, dict) and isinstance(part, str):
            if part in data:
                w.parent_tp, w.path = tp, (*w.path, part)
                w.tp, disc = _field_type(tp, part)
                continue
            child = _holder(data, part, error_input if i == len(loc) - 1 else _NOTHING)
            if child is not None:  # a nested model validated inside a validator of this one
                holder_tp, _ = _field_type(tp, child)
                w.parent_tp, w.path = holder_tp, (*w.path, child, part)
                w.tp, disc = _field_type(holder_tp, part)
                continue
        # a tag of a validator function or of something the schema walk does not know: skip
    w.disc = disc
    if isinstance(_get(doc, w.path), dict) and error_input is not _get(doc, w.path):
        # e.g. an error about ``robot.joints.j2`` reported at ``robot.joints``
        hits = [k for k, v in _get(doc, w.path).items() if v is error_input]
        if len(hits) == 1:
            w.parent_tp, w.path = w.tp, (*w.path, hits[0])
            w.tp, _ = _field_type(w.parent_tp, hits[0])
    return w


_NOTHING = object()


def _get(doc: _Doc, path: KeyPath) -> Any:
    try:
        return doc.get(path)
    except (KeyError, IndexError, TypeError):
        return None


def _holder(data: dict[str, Any], key: str, value: Any) -> str | None:
    """The one child mapping of ``data`` that holds ``key`` (with ``value``, if given)."""
    hits = [k for k, v in data.items() if isinstance(v, dict) and key in v]
    if len(hits) > 1 and value is not _NOTHING:
        hits = [k for k in hits if data[k][key] is value]
    return hits[0] if len(hits) == 1 else None


def _unwrap(tp: Any, disc: str | None) -> tuple[Any, str | None]:
    """Strip ``Annotated`` (keeping a discriminator) and ``Optional``."""
    while True:
        if typing.get_origin(tp) is typing.Annotated:
            base, *meta = typing.get_args(tp)
            for m in meta:
                if isinstance(m, FieldInfo | Discriminator) and isinstance(m.discriminator, str):
                    disc = m.discriminator
            tp = base
            continue
        members = _members(tp)
        if len(members) == 1:
            tp = members[0]
            continue
        return tp, disc


def _members(tp: Any) -> list[Any]:
    if typing.get_origin(tp) in (Union, types.UnionType):
        return [a for a in typing.get_args(tp) if a is not type(None)]
    return []


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _literal_values(model: Any, name: str) -> list[str]:
    if not _is_model(model) or name not in model.model_fields:
        return []
    ann = model.model_fields[name].annotation
    return [str(v) for v in typing.get_args(ann)] if typing.get_origin(ann) is Literal else []


def _pick_member(tp: Any, members: list[Any], disc: str | None, tag: Key) -> Any:
    for m in members:  # Annotated[Model, Tag("...")] of a callable discriminator
        if typing.get_origin(m) is typing.Annotated:
            if any(isinstance(x, Tag) and x.tag == tag for x in typing.get_args(m)[1:]):
                return _unwrap(m, None)[0]
    candidates = [_unwrap(m, None)[0] for m in (members or [tp])]
    for m in candidates:
        if disc is not None and str(tag) in _literal_values(m, disc):
            return m
        if _is_model(m) and m.__name__ == tag:
            return m
    text = str(tag)
    for m in candidates:
        origin = typing.get_origin(m)
        if (origin is list and text.startswith("list[")) or (
            origin is tuple and text.startswith("tuple[")
        ):
            return m
        if origin is dict and text.startswith("dict["):
            return m
    scalars = [m for m in candidates if typing.get_origin(m) not in (list, tuple, dict)]
    return scalars[0] if len(scalars) == 1 else None


def _union_tags(tp: Any, disc: str | None) -> list[str]:
    base, disc = _unwrap(tp, disc)
    if disc is None:
        return []
    return [
        v for m in (_members(base) or [base]) for v in _literal_values(_unwrap(m, None)[0], disc)
    ]


def _field_type(tp: Any, name: Key) -> tuple[Any, str | None]:
    tp, _ = _unwrap(tp, None)
    if _is_model(tp):
        for fname, info in tp.model_fields.items():
            if name in (fname, info.alias):
                disc = info.discriminator if isinstance(info.discriminator, str) else None
                return info.annotation, disc
        return _extra_type(tp), None
    if typing.get_origin(tp) is dict:
        return typing.get_args(tp)[1], None
    return None, None


def _extra_type(model: type[BaseModel]) -> Any:
    if model in _EXTRA_TYPES:
        return _EXTRA_TYPES[model]
    try:
        hint = typing.get_type_hints(model).get("__pydantic_extra__")
    except Exception:  # unresolvable forward references: give up on the type
        return None
    args = typing.get_args(hint)
    return args[1] if len(args) == 2 else None


def _item_type(tp: Any, index: int) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is list and args:
        return args[0]
    if origin is tuple and args:
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0]
        return args[index] if index < len(args) else None
    return None


def _tuple_length(tp: Any) -> int | None:
    tp, _ = _unwrap(tp, None)
    args = typing.get_args(tp)
    if typing.get_origin(tp) is tuple and args and Ellipsis not in args:
        return len(args)
    return None


def _field_names(tp: Any) -> list[str]:
    tp, _ = _unwrap(tp, None)
    if not _is_model(tp):
        return []
    return [info.alias or name for name, info in tp.model_fields.items()]


def _num(x: Any) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _show(node: yaml.Node | None, value: Any, want_str: bool = False) -> str:
    """The bad value as the user wrote it, with a hint where YAML 1.1 read it surprisingly."""
    if isinstance(node, yaml.MappingNode):
        return "a mapping"
    if isinstance(node, yaml.SequenceNode):
        return "a list"
    if not isinstance(node, yaml.ScalarNode):
        return repr(value)[:80]
    text = _clip(node.value)
    plain = node.style is None
    if node.tag == BOOL_TAG:
        if plain and text.lower() not in ("true", "false"):
            return (
                f"{text} (YAML 1.1 reads a bare {text} as the boolean {str(value).lower()}; "
                f"write '{text}' in quotes for the text)"
            )
        return f"the boolean {text}"
    if node.tag == NULL_TAG:
        if text in ("", "~"):
            return "nothing (null)"
        return "null" if text.lower() == "null" else f"{text} (null)"
    if node.tag in (INT_TAG, FLOAT_TAG):
        if want_str and plain:
            return f"the number {text} (write '{text}' in quotes for the text)"
        return text
    return f"'{text}'"


def _clip(text: str, n: int = 60) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _sorted(items: list[ErrorItem]) -> list[ErrorItem]:
    unique = list(dict.fromkeys(items))
    return sorted(unique, key=lambda i: (i.line or 0, i.col or 0, i.path))


# --------------------------------------------------------------------------- referenced files


def _file_errors(doc: _Doc, file: str, base_dir: Path, items: list[ErrorItem]) -> list[ErrorItem]:
    """``robot.urdf`` must be a file and each ``robot.packages`` value a directory (relative to
    the scenario's directory). Values that already have an error are not checked."""
    flagged = {i.path for i in items}
    out: list[ErrorItem] = []

    def check(path: KeyPath, want_dir: bool) -> None:
        value = _get(doc, path)
        node = doc.nodes.get(path)
        if not isinstance(value, str) or node is None or _dotted(path) in flagged:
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
        where, line, col = _where(doc, node, file)
        out.append(ErrorItem(where, line, col, _dotted(path), message))

    check(("robot", "urdf"), want_dir=False)
    packages = _get(doc, ("robot", "packages"))
    if isinstance(packages, dict):
        for name in packages:
            check(("robot", "packages", name), want_dir=True)
    return out


# --------------------------------------------------------------------------- extends, overrides

#: key paths whose values are file or directory paths: relative to the file that gives them, so
#: a base's values are rebased onto the extending file's directory ("*": any key)
PATH_KEYS: tuple[KeyPath, ...] = (
    ("robot", "urdf"),
    ("robot", "packages", "*"),
    ("controller", "model", "urdf"),
    ("controller", "table", "file"),
)
_DROP = object()


@dataclass(frozen=True)
class Override:
    """Set the dotted ``key`` (list items by index: ``criteria.0.radius``) to ``value``.

    ``node`` is where the value was written (a ``--set`` option, a sweep's list item) and
    ``source`` the file it is in (``--set`` for the command line): errors in the value point there.
    """

    key: str
    value: Any
    node: yaml.Node | None = None
    source: str = "--set"

    @property
    def path(self) -> KeyPath:
        return tuple(int(p) if p.isdigit() else p for p in self.key.split("."))


_KEY_RE = re.compile(r"^[A-Za-z0-9_\-]+(\.[A-Za-z0-9_\-]+)*$")


def parse_override(text: str) -> Override:
    """``key.path=value`` (the value is read as YAML: ``1e3`` a number, ``[1, 2]`` a list)."""
    key, eq, raw = text.partition("=")
    key = key.strip()
    label = "--set"
    if not eq or not _KEY_RE.match(key):
        raise ScenarioError(
            [ErrorItem(label, None, None, "", f"expected key.path=value, got {text!r}")]
        )
    if key == "extends" or key.startswith("extends."):
        raise ScenarioError([ErrorItem(label, None, None, key, "extends cannot be overridden")])
    if not raw.strip():
        return Override(key, None, None, label)
    tmp = _Doc(file=label)
    try:
        loader = _Loader(raw)
        node = loader.get_single_node()
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ScenarioError(
            [ErrorItem(label, None, None, key, f"cannot read the value {raw!r}: {problem}")]
        ) from None
    if node is None:
        return Override(key, None, None, label)
    try:
        _check_expansion(node)
    except _ExpansionError as exc:
        raise ScenarioError([ErrorItem(label, None, None, key, exc.message)]) from None
    value = _Builder(label, tmp, loader).build(node, tuple(key.split(".")))
    loader.dispose()
    if tmp.errors:
        raise ScenarioError([ErrorItem(label, None, None, key, e.message) for e in tmp.errors])
    return Override(key, value, node, label)


def node_of(scn: Scenario, path: KeyPath) -> tuple[yaml.Node | None, str]:
    """The YAML node at key ``path`` of ``scn``'s merged document and the file it is in."""
    if scn.doc is None:
        return None, str(scn.path)
    node = scn.doc.nodes.get(tuple(path))
    return node, (scn.doc.sources.get(id(node), scn.doc.file) if node else scn.doc.file)


def _where(doc: _Doc, node: yaml.Node | None, file: str) -> tuple[str, int | None, int | None]:
    """(file, line, col) of ``node``: in the file it came from; no position on the command line."""
    if node is None:
        return file, None, None
    src = doc.sources.get(id(node), file)
    if src.startswith("--set"):
        return src, None, None
    line, col = _line_col(node)
    return src, line, col


def _copy_doc(doc: _Doc) -> _Doc:
    import copy

    return _Doc(
        data=copy.deepcopy(doc.data),
        nodes=dict(doc.nodes),
        keys=dict(doc.keys),
        errors=list(doc.errors),
        bad=set(doc.bad),
        fatal=doc.fatal,
        file=doc.file,
        sources=dict(doc.sources),
    )


def _under(p: KeyPath, prefix: KeyPath) -> bool:
    return p[: len(prefix)] == prefix


def _graft(doc: _Doc, path: KeyPath, node: yaml.Node, value: Any, source: str) -> None:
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


def _put(doc: _Doc, path: KeyPath, value: Any, node: yaml.Node | None, source: str) -> str | None:
    """Set (or with ``_DROP`` delete) the value at ``path``; None, or why it cannot be set."""
    holder = doc.data
    for i, part in enumerate(path[:-1]):
        if isinstance(holder, dict):
            if part not in holder or holder[part] is None:
                holder[part] = {}
            holder = holder[part]
        elif isinstance(holder, list) and isinstance(part, int):
            if not 0 <= part < len(holder):
                return f"{_dotted(path[: i + 1])}: no item {part} (the list has {len(holder)})"
            holder = holder[part]
        else:
            return f"{_dotted(path[:i]) or 'the top level'} is not a mapping"
        if not isinstance(holder, dict | list):
            return f"{_dotted(path[: i + 1])} is {_show(None, holder)}, not a mapping"
    last = path[-1]
    if isinstance(holder, list):
        if not isinstance(last, int) or not 0 <= last < len(holder):
            return f"{_dotted(path[:-1])} is a list: give an item index below {len(holder)}"
    elif not isinstance(holder, dict):
        return f"{_dotted(path[:-1])} is not a mapping"
    for table in (doc.nodes, doc.keys):
        for p in [p for p in table if _under(p, path)]:
            del table[p]
    doc.bad -= {p for p in doc.bad if _under(p, path)}
    if value is _DROP:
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


def _apply_override(doc: _Doc, ov: Override) -> None:
    problem = _put(doc, ov.path, ov.value, ov.node, ov.source)
    if problem is not None:
        where, line, col = _where(doc, ov.node, ov.source)
        if ov.node is None and not ov.source.startswith("--set"):
            where = ov.source
        doc.errors.append(ErrorItem(where, line, col, ov.key, f"cannot set: {problem}"))


def _extend(doc: _Doc, p: Path, chain: tuple[Path, ...]) -> _Doc:
    """Resolve ``extends: base.yaml`` (relative to the file): the base's own ``extends`` first,
    then a deep merge in which the child wins and lists are replaced. Cycles are errors."""
    if not isinstance(doc.data, dict) or "extends" not in doc.data:
        return doc
    ext = doc.data["extends"]
    node = doc.nodes[("extends",)]
    _put(doc, ("extends",), _DROP, None, doc.file)

    def fail(message: str) -> _Doc:
        line, col = _line_col(node)
        doc.errors.append(ErrorItem(doc.file, line, col, "extends", message))
        doc.fatal = True  # without its base the file is incomplete: no flood of missing keys
        return doc

    if not isinstance(ext, str) or not ext.strip():
        return fail(f"expected the path of a base scenario file, got {_show(node, ext)}")
    base_path = (p.parent / ext).resolve()
    base_file = os.path.normpath(os.path.join(os.path.dirname(doc.file), ext))
    if base_path in chain:
        names = [str(c.name) for c in chain[chain.index(base_path) :]] + [base_path.name]
        return fail(f"extends cycle: {' -> '.join(names)}")
    try:
        text = _read_text(base_path, base_file)
    except ScenarioError as exc:
        return fail(f"cannot extend '{ext}': {exc.items[0].message} ({base_path})")
    base = _parse(text, base_file)
    if not base.fatal:
        base = _extend(base, base_path, (*chain, base_path))
    if base.fatal:
        doc.errors += base.errors
        doc.fatal = True
        return doc
    if base_path.parent != p.parent:
        _rebase(base.data, base_path.parent, p.parent)
    return _merge(base, doc)


def _rebase(data: Any, from_dir: Path, to_dir: Path) -> None:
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


def _merge(base: _Doc, child: _Doc) -> _Doc:
    """``child`` deep-merged onto ``base``: mappings merge key by key, the child wins, anything
    else (lists included) is replaced. Nodes follow their values, with the file they came from."""
    out = _Doc(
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
            for q in [q for q in table if _under(q, path)]:
                del table[q]
            table.update({q: n for q, n in src.items() if _under(q, path)})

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
