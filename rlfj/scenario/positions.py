"""Pydantic's validation errors as ``FILE:LINE:COL: dotted.key.path: message`` items.

Every error's ``loc`` tuple is walked alongside the schema types (so the tags pydantic inserts for
union members are skipped) down the :class:`~rlfj.scenario.yamlnodes.Doc`, which gives the node
(line, column) and the key path to show; the message says what was expected and shows the bad
value as it was written. A part of :mod:`rlfj.scenario.load`.
"""

from __future__ import annotations

import re
import types
import typing
from dataclasses import dataclass
from typing import Any, Literal, Union

import yaml
from pydantic import BaseModel, Discriminator, Tag, ValidationError
from pydantic.fields import FieldInfo

from rlfj.errors import ErrorItem, did_you_mean
from rlfj.scenario import schema
from rlfj.scenario.schema import ScenarioSpec
from rlfj.scenario.yamlnodes import Doc, Key, KeyPath, dotted, show, value_at, where_is

__all__ = ["schema_errors"]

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


def schema_errors(exc: ValidationError, doc: Doc, file: str) -> list[ErrorItem]:
    """One item per problem of ``exc`` (union members' alternatives merged), placed in ``doc``;
    values that already have an error from reading the YAML are left out."""
    located = [_locate_or_raw(err, doc) for err in exc.errors(include_url=False)]
    located = _merge_union_branches(located, doc)
    items = []
    for loc in located:
        if any(loc.path[: len(bad)] == bad for bad in doc.bad):
            continue  # already reported while reading the YAML
        where, line, col = where_is(doc, loc.node, file)
        items.append(ErrorItem(where, line, col, dotted(loc.path), loc.message))
    return items


def _locate_or_raw(err: Any, doc: Doc) -> _Located:
    try:
        return _locate(err, doc)
    except Exception:  # a loc this mapping does not understand: still report it, unplaced
        path = tuple(p for p in err["loc"] if isinstance(p, int | str))
        return _Located(path, doc.nodes.get(()), str(err["msg"]))


def _locate(err: Any, doc: Doc) -> _Located:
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
        value = value_at(doc, sub)
        if isinstance(value, str):
            message = f"unknown {disc} '{value}'{did_you_mean(value, tags)}"
        else:
            message = f"expected one of: {', '.join(tags)}, got {show(doc.nodes[sub], value)}"
        return _Located(sub, doc.nodes[sub], message)

    value = err.get("input")
    own = value_at(doc, path)
    if own is value or (type(own) is type(value) and own == value):
        shown = show(node, value, want_str=kind == "string_type")
    else:  # the walk stopped above the bad value
        shown = show(None, value)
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


def _merge_union_branches(located: list[_Located], doc: Doc) -> list[_Located]:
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


def _walk(loc: tuple[Key, ...], doc: Doc, error_input: Any) -> _Walk:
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
        data = value_at(doc, w.path)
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
    if isinstance(value_at(doc, w.path), dict) and error_input is not value_at(doc, w.path):
        # e.g. an error about ``robot.joints.j2`` reported at ``robot.joints``
        hits = [k for k, v in value_at(doc, w.path).items() if v is error_input]
        if len(hits) == 1:
            w.parent_tp, w.path = w.tp, (*w.path, hits[0])
            w.tp, _ = _field_type(w.parent_tp, hits[0])
    return w


_NOTHING = object()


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
