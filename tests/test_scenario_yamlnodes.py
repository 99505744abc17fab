"""rlfj.scenario.yamlnodes: libyaml's parser under the pure-Python composer gives the nodes the
pure-Python reader gives (tags, values, styles, every mark's line and column), and every error
is the pure-Python reader's (the text is read again by it)."""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import pytest
import yaml

from rlfj.scenario import yamlnodes
from rlfj.scenario.yamlnodes import MAX_DEPTH, Loader, compose, parse

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "scenarios").rglob("*.yaml"))
BASE = (ROOT / "scenarios" / "planar2_circle.yaml").read_text()

needs_libyaml = pytest.mark.skipif(
    yamlnodes._CParser is None, reason="PyYAML is built without libyaml"
)


def tree(node: yaml.Node | None, seen: dict[int, int] | None = None) -> Any:
    """Everything a node holds but the text snippets of its marks; an aliased node by its
    first place."""
    seen = {} if seen is None else seen
    if node is None:
        return None
    if id(node) in seen:
        return ("alias", seen[id(node)])
    seen[id(node)] = len(seen)
    s, e = node.start_mark, node.end_mark
    marks = (s.line, s.column, e.line, e.column)
    if isinstance(node, yaml.ScalarNode):
        return ("scalar", node.tag, node.value, node.style, marks)
    if isinstance(node, yaml.MappingNode):
        items = [(tree(k, seen), tree(v, seen)) for k, v in node.value]
    else:
        items = [tree(i, seen) for i in node.value]
    return (type(node).__name__, node.tag, node.flow_style, marks, items)


def pure(text: str) -> Any:
    """The pure-Python reader's nodes, or its error (type and message)."""
    try:
        return ("nodes", tree(Loader(text).get_single_node()))
    except Exception as exc:  # noqa: BLE001
        return ("error", type(exc).__name__, str(exc))


def composed(text: str) -> Any:
    try:
        return ("nodes", tree(compose(text)[0]))
    except Exception as exc:  # noqa: BLE001
        return ("error", type(exc).__name__, str(exc))


def parsed(text: str) -> Any:
    doc = parse(text, "F")
    return doc.data, [e.format() for e in doc.errors], doc.fatal, sorted(doc.nodes, key=str)


@needs_libyaml
@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: str(p.relative_to(ROOT)))
def test_shipped_scenarios_are_read_by_libyaml_with_the_same_nodes(path: Path):
    text = path.read_text()
    root, loader = compose(text)
    assert isinstance(loader, yamlnodes._CLoader)  # the fast path is taken
    assert ("nodes", tree(root)) == pure(text)


def edits(*pairs: str) -> str:
    body = BASE
    for old, new in zip(pairs[::2], pairs[1::2], strict=True):
        assert body.count(old) == 1, old
        body = body.replace(old, new)
    return body


#: the malformed (and odd) inputs of tests/test_scenario_load.py, and those a fuzz found where
#: the two readers differ
MALFORMED = [
    edits("  radius: 0.3\n", "  radius: 0.3\n  radius: 0.4\n", "k1: 0.1,", "k1: 0.1, k1: 0.2,"),
    BASE + "name: again\n",
    edits("center: [1.2, 0.6]", "center: [1.2, 0.6"),
    edits("  radius: 0.3\n", "  radius: 0.3\n\tramp: 1\n"),
    "a: 1\n---\nb: 2\n",
    "a: *nowhere\n",
    edits("dt: 1.0e-4", "dt: !!python/object/apply:os.system ['touch pwned']"),
    edits("dt: 1.0e-4", "dt: !!python/name:os.system"),
    edits("dt: 1.0e-4", "dt: !!python/tuple [1, 2]"),
    edits("frame: ee", "frame: !link ee", "radius: 0.3", "radius: !!binary AAEC"),
    edits("frame: ee", "frame: !!str ee", "radius: 0.3", "radius: !!float 0.3"),
    edits("radius: 0.3", "radius: !!float big"),
    "\n".join(
        ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
        + [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    )
    + "\n",
    "a: &a [1, *a]\n",
    edits("description:", "description: " + "[" * (MAX_DEPTH + 5) + "]" * (MAX_DEPTH + 5) + "\nx:"),
    "- name: a\n- name: b\n",
    "# nothing but a comment\n",
    "",
    edits("name: planar2_circle", "name: no", "frame: ee", "frame: 1e3"),
    edits("radius: 0.3", "radius: x"),
    # where the readers differ: tabs, '?' in a flow collection, a header touching a comment,
    # empty values in a flow mapping, the end of a stream without a line break, escapes
    edits("gamma: 20.0", "gam\tma: 20.0"),
    edits("k2: 2.0", "k2: 2.?0"),
    "a: >#\n  b\n",
    "a: {name: , b: 1}\nc: [x: , y]\n",
    BASE.rstrip("\n"),
    'a: "\\/\\x41"\n',
    "a:\n- 1\n- [2, 3]\nb:\n  - 4\n  - &s\n    - 5\nc: *s\nd: &m\n- 6\n",
    "a:\r\n  b: 1\r\n  c:\r\n  - 2\r\n",
    "%YAML 1.1\n---\na: 1\n",
    "a: caf\u00e9 \U0001f600\nb: [\u00e9, 2]\n",
    "a: 1\n\u2028b: 2\n",
    "\ufeffa: 1\n",
    "a: " + "x" * 1100 + "\n",
    "? a\n: 1\n",
    "a: |\n  line\n   more\nb: >-\n  folded\n  text\n",
]


@pytest.mark.parametrize("text", MALFORMED, ids=range(len(MALFORMED)))
def test_odd_and_malformed_inputs_give_the_pure_python_nodes_and_errors(text: str, monkeypatch):
    assert composed(text) == pure(text)
    fast = parsed(text)
    monkeypatch.setattr(yamlnodes, "_CParser", None)
    assert fast == parsed(text)  # every message and position, byte for byte


def test_every_line_deleted_or_its_colon_moved_gives_the_same_nodes_or_errors(monkeypatch):
    lines = BASE.splitlines(keepends=True)
    texts = []
    for i in range(len(lines)):
        texts.append("".join(lines[:i] + lines[i + 1 :]))
        texts.append("".join([*lines[:i], lines[i].replace(":", " :", 1), *lines[i + 1 :]]))
    fast = [parsed(t) for t in texts]
    for t in texts:
        assert composed(t) == pure(t)
    monkeypatch.setattr(yamlnodes, "_CParser", None)
    assert fast == [parsed(t) for t in texts]


def test_random_edits_of_the_shipped_scenarios_give_the_same_nodes_or_errors():
    """A seeded mutation fuzz (inserted YAML indicators, deletions, copied runs of text)."""
    rng = random.Random(17)
    bases = [p.read_text() for p in SHIPPED]
    pieces = [*" \n:-[]{},#&*|>'\"%.0a", "\n  ", ": ", "- ", "---", "&a ", "*a", "<<: ", "~"]
    for _ in range(300):
        t = rng.choice(bases)
        for _ in range(rng.randint(1, 4)):
            k = rng.randrange(len(t) + 1)
            op = rng.random()
            if op < 0.4:
                t = t[:k] + rng.choice(pieces) + t[k:]
            elif op < 0.7:
                t = t[:k] + t[k + rng.randint(1, 5) :]
            else:
                j = rng.randrange(len(t) + 1)
                t = t[:k] + t[j : j + rng.randint(1, 30)] + t[k:]
        assert composed(t) == pure(t), t
