"""Scenario YAML read into plain data that keeps every node's position.

The YAML text is *composed* (not constructed) with a restricted :class:`yaml.SafeLoader`, so every
mapping key, mapping value and sequence item keeps its (line, column). Where PyYAML has libyaml,
its parser feeds the same pure-Python composer (:func:`compose`: the same nodes and marks, a
fraction of the time); text it might read differently, and every text it cannot read, goes to
the pure-Python reader, whose errors are reported. :class:`Builder` then makes
the plain Python data itself, which lets it

- reject duplicate keys (PyYAML silently keeps the last one), every tag outside plain YAML
  (``!!python/...``, ``!custom``, ``!!binary``, ...), non-string keys and recursive aliases;
- bound the nesting depth and the growth that aliases may cause ("billion laughs");
- read ``1e3``/``1E-4`` as floats (YAML 1.1 needs a dot and a signed exponent) and leave dates as
  strings.

The result is a :class:`Doc`: the data, its value and key nodes by key path, and the problems
found. A part of :mod:`rlfj.scenario.load`, which composes it with the other steps.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import yaml

from rlfj.errors import ErrorItem

__all__ = [
    "MAX_ALIAS_NODES",
    "MAX_DEPTH",
    "Builder",
    "Doc",
    "ExpansionError",
    "Key",
    "KeyPath",
    "Loader",
    "check_expansion",
    "compose",
    "copy_doc",
    "dotted",
    "line_col",
    "parse",
    "show",
    "value_at",
    "where_is",
]

MAX_ALIAS_NODES = 100_000
"""How many nodes aliases may add to the document when expanded (bounds "billion laughs")."""
MAX_DEPTH = 50
"""Deepest nesting of mappings and lists, aliases included."""

Key = str | int
KeyPath = tuple[Key, ...]


# --------------------------------------------------------------------------- YAML


_T = "tag:yaml.org,2002:"
MAP_TAG, SEQ_TAG, STR_TAG, NULL_TAG = _T + "map", _T + "seq", _T + "str", _T + "null"
BOOL_TAG, INT_TAG, FLOAT_TAG = _T + "bool", _T + "int", _T + "float"
MERGE_TAG, VALUE_TAG, TIMESTAMP_TAG = _T + "merge", _T + "value", _T + "timestamp"
SCALAR_TAGS = {STR_TAG, NULL_TAG, BOOL_TAG, INT_TAG, FLOAT_TAG}

# A float with an exponent and no dot (1e3, -2E-4, +5e+2), or a dot and an unsigned exponent
# (1.0e3, .5e3): YAML 1.1's float needs a dot and a signed exponent, so PyYAML reads these as text.
_EXP_FLOAT = re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$")


class _Bounded:
    """A composer's ``compose_node`` with a nesting bound."""

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self._depth >= MAX_DEPTH:
            mark = self.peek_event().start_mark  # type: ignore[attr-defined]
            raise yaml.composer.ComposerError(
                None, None, f"nesting is deeper than {MAX_DEPTH} levels", mark
            )
        self._depth += 1
        try:
            return super().compose_node(parent, index)  # type: ignore[misc]
        finally:
            self._depth -= 1


class Loader(_Bounded, yaml.SafeLoader):
    """SafeLoader that composes with a nesting bound; see the module docstring for the resolvers."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0


Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag not in (TIMESTAMP_TAG, VALUE_TAG)]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
Loader.add_implicit_resolver(FLOAT_TAG, _EXP_FLOAT, list("-+0123456789."))

_CParser: Any
try:
    from yaml import _yaml

    _CParser = _yaml.CParser
except ImportError:  # PyYAML without libyaml: the pure-Python reader only
    _CParser = None

#: what the two readers may read differently, so that text holding any is composed by the
#: pure-Python reader alone (:func:`_libyaml_reads_alike`): tabs (the pure-Python scanner
#: refuses some that libyaml takes), breaks other than CR and LF and a byte order mark (counted
#: differently in marks), escapes (the readers know different sets), tags (libyaml ends some
#: at flow indicators) and '?' (the pure-Python scanner ends a plain scalar at one in a flow
#: collection, libyaml does not)
_ODD_CHARS = ("\t", "\x85", "\u2028", "\u2029", "\ufeff", "\\", "!", "?")
#: a block scalar's header followed by a comment without a blank between (libyaml takes it)
_ODD_HEADER = re.compile(r"[|>][-+0-9]*#")


def _libyaml_reads_alike(text: str) -> bool:
    """Whether ``text`` holds none of :data:`_ODD_CHARS` and :data:`_ODD_HEADER`, no directive
    (``%``), no line of 1000 characters or more (near a simple key's bound of 1024), and ends in
    a line break (libyaml moves the marks at the end of the stream to a new line)."""
    if not text.endswith(("\n", "\r")) or text.startswith("%") or "\n%" in text or "\r%" in text:
        return False
    if any(c in text for c in _ODD_CHARS) or _ODD_HEADER.search(text):
        return False
    return len(text) < 1000 or max(map(len, text.splitlines())) < 1000


class _Differs(Exception):
    """The libyaml parser's events may differ from the pure-Python one's here."""


#: a line break as both readers count lines
_BREAK = re.compile("\r\n|\r|\n")


if _CParser is not None:

    class _CLoader(
        _Bounded,
        yaml.composer.Composer,
        _CParser,
        yaml.constructor.SafeConstructor,
        yaml.resolver.Resolver,
    ):
        """:class:`Loader` with libyaml's scanner and parser (``yaml.CSafeLoader``'s) under the
        same pure-Python composer, resolvers and nesting bound: the same nodes (tags, values,
        styles, line and column of every mark), without the snippets of the text in the marks.
        Used only for text it reads without an error (:func:`compose`)."""

        yaml_implicit_resolvers = Loader.yaml_implicit_resolvers

        def __init__(self, stream: str) -> None:
            _CParser.__init__(self, stream)
            yaml.constructor.SafeConstructor.__init__(self)
            yaml.resolver.Resolver.__init__(self)
            yaml.composer.Composer.__init__(self)
            self._depth = 0
            self._text = stream
            self._lines: list[int] | None = None

        def get_event(self) -> Any:
            event = _CParser.get_event(self)
            if isinstance(event, yaml.ScalarEvent) and event.style == "":
                if event.value == "":
                    # an empty value: libyaml marks some (in flow collections) at the next
                    # token, the pure-Python parser at the end of the ':'
                    raise _Differs
                event.style = None  # a plain scalar, as the pure-Python parser marks it
            elif (
                isinstance(event, yaml.SequenceStartEvent)
                and event.flow_style is False
                and self._char_at(event.end_mark) != "-"
            ):
                # an indentless sequence (its '-' at the column of the mapping it is a value
                # of): libyaml's event ends after the '-', a block sequence's at it; the
                # pure-Python parser gives it no flow style
                event.flow_style = None
            return event

        def _char_at(self, mark: Any) -> str:
            if self._lines is None:
                self._lines = [0] + [m.end() for m in _BREAK.finditer(self._text)]
            i = self._lines[mark.line] + mark.column if mark.line < len(self._lines) else -1
            return self._text[i] if 0 <= i < len(self._text) else ""


def compose(text: str) -> tuple[yaml.Node | None, Any]:
    """(the root node of ``text`` or None, the loader that made it) with :class:`Loader`'s
    nodes, errors and messages: composed with libyaml's parser where that reads the text
    without an error, else (the error to report, or no libyaml) by the pure-Python one, whose
    exception is raised."""
    if _CParser is not None and _libyaml_reads_alike(text):
        try:
            fast = _CLoader(text)
            root = fast.get_single_node()
        except Exception:  # noqa: BLE001, S110 - the pure-Python reader tells what is wrong
            pass
        else:
            return root, fast
    loader = Loader(text)
    return loader.get_single_node(), loader


@dataclass
class Doc:
    """The data of a YAML document and, for every key path, its value node and key node."""

    data: Any = None
    nodes: dict[KeyPath, yaml.Node] = field(default_factory=dict)
    keys: dict[KeyPath, yaml.Node] = field(default_factory=dict)
    errors: list[ErrorItem] = field(default_factory=list)
    bad: set[KeyPath] = field(default_factory=set)  # values replaced by None after an error
    fatal: bool = False  # nothing to validate
    file: str = "<string>"  # the file the document was read from (as named by the caller)
    #: id(node) -> the file a node came from, when not ``file`` (a base of ``extends``, an override)
    sources: dict[int, str] = field(default_factory=dict)

    def get(self, path: KeyPath) -> Any:
        value = self.data
        for part in path:
            value = value[part]
        return value


def line_col(node: yaml.Node) -> tuple[int, int]:
    return node.start_mark.line + 1, node.start_mark.column + 1


def dotted(path: KeyPath) -> str:
    return ".".join(str(p) for p in path)


def _short_tag(tag: str) -> str:
    return "!!" + tag[len(_T) :] if tag.startswith(_T) else tag


def parse(text: str, file: str) -> Doc:
    """The :class:`Doc` of YAML ``text``; a problem that leaves nothing to validate is ``fatal``."""
    doc = Doc(file=file)

    def fatal(line: int | None, col: int | None, message: str) -> Doc:
        doc.errors.append(ErrorItem(file, line, col, "", message))
        doc.fatal = True
        return doc

    try:
        root, loader = compose(text)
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
        check_expansion(root)
    except ExpansionError as exc:
        line, col = line_col(exc.node)
        return fatal(line, col, exc.message)
    if not isinstance(root, yaml.MappingNode):
        line, col = line_col(root)
        what = "a list" if isinstance(root, yaml.SequenceNode) else f"the value {root.value!r}"
        return fatal(line, col, f"the top level must be a mapping of scenario keys, got {what}")
    doc.nodes[()] = root
    doc.data = Builder(file, doc, loader).build(root, ())
    loader.dispose()
    return doc


class ExpansionError(Exception):
    def __init__(self, node: yaml.Node, message: str):
        super().__init__(message)
        self.node, self.message = node, message


def check_expansion(root: yaml.Node) -> None:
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
            raise ExpansionError(node, "recursive alias: this anchor contains itself")
        if depth > MAX_DEPTH:
            raise ExpansionError(node, f"nesting (through aliases) is deeper than {MAX_DEPTH}")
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
        raise ExpansionError(
            worst[1],
            f"aliases expand the document by more than {MAX_ALIAS_NODES} nodes (to {expanded}); "
            "is this a 'billion laughs' bomb? The anchor expanded most is defined here",
        )


class Builder:
    """Turns composed nodes into dicts, lists and scalars, recording nodes and problems."""

    def __init__(self, file: str, doc: Doc, loader: Loader):
        self.file, self.doc, self.loader = file, doc, loader

    def error(self, node: yaml.Node, path: KeyPath, message: str) -> None:
        line, col = line_col(node)
        self.doc.errors.append(ErrorItem(self.file, line, col, dotted(path), message))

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
        self.error(node, path, f"a key must be a string, got {show(node, value, want_str=True)}")
        return None


# --------------------------------------------------------------------------- a document's values


def value_at(doc: Doc, path: KeyPath) -> Any:
    """The value at ``path`` of ``doc``, or None where there is none."""
    try:
        return doc.get(path)
    except (KeyError, IndexError, TypeError):
        return None


def show(node: yaml.Node | None, value: Any, want_str: bool = False) -> str:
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


def where_is(doc: Doc, node: yaml.Node | None, file: str) -> tuple[str, int | None, int | None]:
    """(file, line, col) of ``node``: in the file it came from; no position on the command line."""
    if node is None:
        return file, None, None
    src = doc.sources.get(id(node), file)
    if src == "<overrides>":  # overrides.OVERRIDES: a string, no position
        return src, None, None
    line, col = line_col(node)
    return src, line, col


def copy_doc(doc: Doc) -> Doc:
    """A copy of ``doc`` that overrides can change (the data deep-copied, the nodes shared)."""
    return Doc(
        data=copy.deepcopy(doc.data),
        nodes=dict(doc.nodes),
        keys=dict(doc.keys),
        errors=list(doc.errors),
        bad=set(doc.bad),
        fatal=doc.fatal,
        file=doc.file,
        sources=dict(doc.sources),
    )
