"""Scenario files from users: a hypothesis-driven fuzz of the loader (and of building a run).

Mutations of the shipped scenario (deleted, renamed and retyped keys, NaN, inf, huge numbers,
deep nesting) must end in a clean (short) run or a ScenarioError whose every line names the file,
the line and the key path — never another exception. ``make test`` runs a few hundred cases;
``RLFJ_FUZZ_EXAMPLES=5000`` runs more.
"""

from __future__ import annotations

import copy
import math
import os
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rlfj.errors import ScenarioError
from rlfj.runner import run_scenario
from rlfj.scenario.load import load_scenario_text

from .conftest import SCENARIOS

BASE = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
FILE = SCENARIOS / "fuzzed.yaml"  # relative paths resolve like the shipped file's
EXAMPLES = int(os.environ.get("RLFJ_FUZZ_EXAMPLES", "250"))


def paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append((*prefix, k))
            out += paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.append((*prefix, i))
            out += paths(v, (*prefix, i))
    return out


ALL_PATHS = paths(BASE)

weird_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 0.0, -0.0, 1e-300]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.lists(st.floats(allow_nan=False, allow_infinity=False, width=32), max_size=4),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
    st.recursive(st.integers(), lambda s: st.lists(s, max_size=2), max_leaves=30),
)


def _parent(data: Any, path: tuple) -> Any:
    for p in path[:-1]:
        data = data[p]
    return data


@st.composite
def mutated(draw) -> dict:
    data = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(min_value=1, max_value=3))):
        live = paths(data)
        if not live:
            break
        path = draw(st.sampled_from(live))
        parent = _parent(data, path)
        key = path[-1]
        op = draw(st.sampled_from(["delete", "rename", "retype", "nest"]))
        if op == "delete":
            del parent[key]
        elif op == "rename" and isinstance(parent, dict):
            parent[str(key) + draw(st.sampled_from(["_", "s", "x", "0"]))] = parent.pop(key)
        elif op == "nest":
            value: Any = parent[key]
            for _ in range(draw(st.integers(min_value=1, max_value=60))):
                value = [value]
            parent[key] = value
        else:
            parent[key] = draw(weird_values)
    return data


def check_error(exc: ScenarioError) -> None:
    assert exc.items
    for item in exc.items:
        assert item.file == str(FILE), item
        assert item.line is not None and item.col is not None, item.format()
        assert item.message, item.format()


@settings(
    max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True
)
@pytest.mark.slow
@given(mutated())
def test_mutated_scenarios_run_or_fail_cleanly(data):
    try:
        text = yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
    except (yaml.YAMLError, RecursionError):
        return  # not representable as YAML: nothing a user could write
    try:
        scn = load_scenario_text(text, FILE)
    except ScenarioError as exc:
        check_error(exc)
        return
    # a valid scenario: build it and run a few physics steps
    spec = scn.spec.model_copy(deep=True)
    spec.simulation.duration = min(spec.simulation.duration, 20 * spec.simulation.dt)
    scn = type(scn)(
        spec=spec, path=scn.path, text=scn.text, sha256=scn.sha256, positions=scn.positions
    )
    try:
        res = run_scenario(scn, write_outputs=False, wall_budget_s=10.0)
    except ScenarioError as exc:
        check_error(exc)
        return
    assert res.status in {"passed", "failed", "diverged", "timeout"}


def test_huge_step_counts_are_refused():
    data = copy.deepcopy(BASE)
    data["simulation"]["dt"] = 1e-300
    data["controller"]["rate"] = 1e300
    try:
        load_scenario_text(yaml.safe_dump(data), FILE)
    except ScenarioError as exc:
        assert any("simulation" in i.path for i in exc.items), exc
    else:
        raise AssertionError("a run of 6e300 steps was accepted")
