"""The scenario reference (docs/reference/scenario.md), generated from the pydantic schema.

Every model the scenario file reaches (:func:`rlfj.scenario.load.json_schema`) becomes one
section with a table of its keys: the type, the default (or *required*) and the description
the schema gives. The docs build calls :func:`render` (``docs/hooks/scenario_reference.py``),
so the page cannot drift from the schema.
"""

from __future__ import annotations

import json
import re
from typing import Any

__all__ = ["render"]

_HEADER = """# Scenario reference

*Generated from the schema (`rlfj/scenario/schema.py`) when the docs are built; `rlfj schema`
prints the same schema as JSON for an editor's YAML plugin.* Paths are relative to the
scenario file; units are SI, angles radians. Unknown keys are errors at every level.
"""


def _anchor(name: str) -> str:
    return "model-" + name.lower()


def _ref_name(ref: str) -> str:
    return ref.rsplit("/", 1)[-1]


def _number(node: dict[str, Any], word: str) -> str:
    bounds = []
    for key, op in (
        ("exclusiveMinimum", ">"),
        ("minimum", "≥"),
        ("exclusiveMaximum", "<"),
        ("maximum", "≤"),
    ):
        if key in node:
            bounds.append(f"{op} {node[key]}")
    return word + (" " + ", ".join(bounds) if bounds else "")


def _type(node: dict[str, Any]) -> str:
    """A schema fragment as a short type, linking the models it names."""
    if "$ref" in node:
        name = _ref_name(node["$ref"])
        return f"[{name}](#{_anchor(name)})"
    if "const" in node:
        return f"`{json.dumps(node['const'])}`"
    if "enum" in node:
        return " \\| ".join(f"`{json.dumps(v)}`" for v in node["enum"])
    for key in ("oneOf", "anyOf"):
        if key in node:
            parts = [_type(p) for p in node[key] if p.get("type") != "null"]
            return " \\| ".join(dict.fromkeys(parts))
    t = node.get("type")
    if t == "array":
        if "prefixItems" in node:
            return "[" + ", ".join(_type(p) for p in node["prefixItems"]) + "]"
        inner = _type(node["items"]) if "items" in node else "any"
        n = node.get("minItems")
        return f"list of {inner}" + (f" (≥ {n})" if n else "")
    if t == "object":
        extra = node.get("additionalProperties")
        if isinstance(extra, dict):
            return f"mapping of string → {_type(extra)}"
        return "mapping"
    if t == "number":
        return _number(node, "number")
    if t == "integer":
        return _number(node, "integer")
    if t == "string":
        return "string" + (f" matching `{node['pattern']}`" if "pattern" in node else "")
    if t == "boolean":
        return "boolean"
    return "any"


def _refs(node: Any) -> list[str]:
    """The models a fragment names, in order."""
    out: list[str] = []
    if isinstance(node, dict):
        if "$ref" in node:
            out.append(_ref_name(node["$ref"]))
        for key, value in node.items():
            if key != "discriminator":
                out += _refs(value)
    elif isinstance(node, list):
        for value in node:
            out += _refs(value)
    return out


def _text(s: str) -> str:
    """A docstring or description as one Markdown paragraph (rst literals become code)."""
    s = s.replace("``", "`").strip()
    return re.sub(r"\s*\n\s*", " ", s).replace("|", "\\|")


def _table(node: dict[str, Any]) -> list[str]:
    props: dict[str, Any] = node.get("properties", {})
    if not props:
        return []
    required = set(node.get("required", []))
    rows = ["| key | type | default | description |", "|---|---|---|---|"]
    for key, field in props.items():
        if key in required:
            default = "*required*"
        elif "default" in field:
            default = f"`{json.dumps(field['default'])}`"
        else:
            default = ""
        desc = _text(field.get("description", ""))
        rows.append(f"| `{key}` | {_type(field)} | {default} | {desc} |")
    extra = node.get("additionalProperties")
    if isinstance(extra, dict):
        rows.append(f"| *any other key* | {_type(extra)} | | |")
    return rows


def render(schema: dict[str, Any] | None = None) -> str:
    """The Markdown page of the scenario reference, from ``schema`` (default: rlfj's own)."""
    if schema is None:
        from rlfj.scenario.load import json_schema

        schema = json_schema()
    defs: dict[str, Any] = schema.get("$defs", {})
    lines = [_HEADER, "## The scenario file", ""]
    if schema.get("description"):
        lines += [_text(schema["description"]), ""]
    lines += _table(schema) + [""]
    order: list[str] = []
    todo = _refs(schema.get("properties", {}))
    while todo:  # depth first, in the order the keys name them
        name = todo.pop(0)
        if name in order or name not in defs:
            continue
        order.append(name)
        todo = (
            _refs(defs[name].get("properties", {}))
            + _refs(defs[name].get("additionalProperties", {}))
            + todo
        )
    lines += ["## Sections", ""]
    for name in order:
        node = defs[name]
        lines += [f"### {name} {{#{_anchor(name)}}}", ""]
        if node.get("description"):
            lines += [_text(node["description"]), ""]
        lines += _table(node) + [""]
    return "\n".join(lines).rstrip() + "\n"


if __name__ == "__main__":  # pragma: no cover
    print(render(), end="")
