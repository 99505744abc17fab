"""The docs: the README's size, the site's pages and the scenario reference made from the schema."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

from rlfj.scenario.load import json_schema
from rlfj.scenario.reference import render
from rlfj.scenario.schema import ScenarioSpec

ROOT = Path(__file__).resolve().parent.parent


def _nav_files(nav: list) -> list[str]:
    out: list[str] = []
    for item in nav:
        for value in item.values() if isinstance(item, dict) else [item]:
            out += _nav_files(value) if isinstance(value, list) else [value]
    return out


def test_readme_is_short_and_links_the_docs():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 250
    for link in re.findall(r"\]\(((?:docs/|CHANGELOG|CONTRIBUTING|LICENSE)[^)#]*)\)", text):
        assert (ROOT / link).exists(), link


def test_every_page_is_in_the_nav_and_every_nav_entry_exists():
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    nav = set(_nav_files(config["nav"]))
    docs = ROOT / "docs"
    pages = {str(p.relative_to(docs)) for p in docs.rglob("*.md")}
    generated = {"reference/scenario.md"}
    assert nav - pages == generated  # the reference is written by the build, from the schema
    assert pages - nav == set()


def _reachable(schema: dict) -> set[str]:
    """Every model the scenario file reaches, found by a plain walk of the JSON schema."""
    seen: set[str] = set()
    todo = [schema]
    while todo:
        node = todo.pop()
        if isinstance(node, dict):
            ref = node.get("$ref")
            if ref and ref.split("/")[-1] not in seen:
                seen.add(ref.split("/")[-1])
                todo.append(schema["$defs"][ref.split("/")[-1]])
            todo += [v for k, v in node.items() if k not in ("$defs",)]
        elif isinstance(node, list):
            todo += node
    return seen


def test_the_scenario_reference_has_every_model_and_key_of_the_schema():
    schema = json_schema()
    page = render(schema)
    sections = dict(re.findall(r"^### (\w+) \{#model-\w+\}\n(.*?)(?=^### |\Z)", page, re.M | re.S))
    assert set(sections) == _reachable(schema)
    for name in sections:
        for key in schema["$defs"][name].get("properties", {}):
            assert f"| `{key}` |" in sections[name], (name, key)
    for key in ScenarioSpec.model_fields:  # the file's top-level keys, from the model itself
        alias = ScenarioSpec.model_fields[key].alias or key
        assert f"| `{alias}` |" in page.split("## Sections")[0], alias


def test_the_reference_carries_the_schemas_descriptions_and_requirements():
    page = render()
    robot = page.split("### Robot {#model-robot}")[1].split("\n### ")[0]
    row = next(line for line in robot.splitlines() if line.startswith("| `urdf` |"))
    assert (
        "*required*" in row
        and "Path to the URDF (or a .xacro / .urdf.xacro file, expanded with xacro_args), "
        "relative to the scenario file."
        in row
    )
    sim = page.split("### Simulation {#model-simulation}")[1].split("\n### ")[0]
    seed = next(line for line in sim.splitlines() if line.startswith("| `seed` |"))
    assert "integer ≥ 0" in seed and "`0`" in seed
    # a changed schema changes the page: the generator reads the schema it is given
    schema = json_schema()
    schema["$defs"]["Simulation"]["properties"]["seed"]["description"] = "a new description"
    assert "| `seed` | integer ≥ 0 | `0` | a new description |" in render(schema)
