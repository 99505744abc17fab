"""A scenario's sweep expanded into cases, and the identity of a case.

A sweep's cases are the cartesian product of its ``grid`` lists, its ``zip`` lists taken
together, and its ``random`` draws; each case is the scenario with those keys set (errors point
at the sweep's own list items) and a name that says the values:
``planar2_circle-beta_2000-epsilon_1``. A scenario without a sweep is one case. A case's key
(:func:`case_key`) is the hash its results are filed under.

A sweep may set ``expect`` per point, as a ``zip`` list beside the values it goes with
(``zip: {controller.gains.beta: [200, 2000], expect: [fail, pass]}``): the points of a study
that are meant to miss say so. ``expect`` is what a point must show, not one of the study's
values, so it is in neither the case's name nor its ``values`` (nor the sweep's table).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import yaml

from rlfj import __version__
from rlfj.errors import ErrorItem, ScenarioError
from rlfj.scenario.load import PATH_KEYS, Override, Scenario, apply_overrides, node_of
from rlfj.scenario.schema import Sweep

__all__ = [
    "Case",
    "case_key",
    "expand",
    "format_value",
    "frozen_yaml",
    "sweep_points",
    "unique_names",
]


#: the key a sweep may set per point that is not one of its values (see the module docstring)
EXPECT = "expect"


@dataclass(frozen=True)
class Case:
    """One run of a suite: a frozen scenario (sweep applied), or a scenario that failed to load.

    ``name`` is unique within the suite: the case's folder under the suite's output directory
    and its JUnit test name. ``key`` is :func:`case_key` (empty for a bad scenario).
    """

    name: str
    source: str  # the scenario file, as found
    scenario: Scenario | None
    key: str
    values: dict[str, Any] = field(default_factory=dict)  # swept key -> value
    errors: tuple[ErrorItem, ...] = ()  # why the scenario could not be loaded

    @property
    def bad(self) -> bool:
        return self.scenario is None


# --------------------------------------------------------------------------- sweeps


def expand(scn: Scenario, source: str | None = None) -> list[Case]:
    """The cases of one scenario: itself, or one per point of its ``sweep``."""
    src = source or str(scn.path)
    sweep = scn.spec.sweep
    if sweep is None:
        return [Case(scn.spec.name, src, scn, case_key(scn))]
    points = sweep_points(scn, sweep)
    labels = _labels([ov.key for ov in points[0] if ov.key != EXPECT] if points else [])
    cases = []
    for i, point in enumerate(points):
        study = [ov for ov in point if ov.key != EXPECT]
        values = {ov.key: ov.value for ov in study}
        name = _case_name(scn.spec.name, study, labels, i if sweep.random else None, len(points))
        try:
            case = apply_overrides(
                scn, [*point, Override("name", name, None, src)], drop=("sweep",)
            )
        except ScenarioError as exc:
            cases.append(Case(name, src, None, "", values, tuple(exc.items)))
            continue
        cases.append(Case(name, src, case, case_key(case), values))
    return cases


def sweep_points(scn: Scenario, sweep: Sweep) -> list[list[Override]]:
    """The overrides of every case, in order: grid (last key fastest), then zip, then random."""
    axes: list[list[list[Override]]] = []
    for key, items in sweep.grid.items():
        axes.append([[_item(scn, ("sweep", "grid", key, j), key, v)] for j, v in enumerate(items)])
    if sweep.zip:
        n = len(next(iter(sweep.zip.values())))
        axes.append(
            [
                [_item(scn, ("sweep", "zip", key, j), key, vs[j]) for key, vs in sweep.zip.items()]
                for j in range(n)
            ]
        )
    if sweep.random is not None:
        r = sweep.random
        rng = np.random.default_rng(r.seed)
        draws = []
        for _ in range(r.count):
            point = []
            for key, d in r.params.items():
                if d.distribution == "uniform":
                    v = float(rng.uniform(d.low, d.high))
                elif d.distribution == "normal":
                    v = float(rng.normal(d.mean, d.std))
                else:
                    v = float(math.exp(rng.uniform(math.log(d.low), math.log(d.high))))
                point.append(_item(scn, ("sweep", "random", "params", key), key, v))
            draws.append(point)
        axes.append(draws)
    return [[ov for part in combo for ov in part] for combo in itertools.product(*axes)]


def _item(scn: Scenario, at: tuple[str | int, ...], key: str, value: Any) -> Override:
    node, source = node_of(scn, at)
    return Override(key, value, node, source)


def _labels(keys: list[str]) -> dict[str, str]:
    """The shortest dotted suffix of each key that tells it apart from the others."""
    out = {}
    for k in keys:
        parts = k.split(".")
        for n in range(1, len(parts) + 1):
            label = ".".join(parts[-n:])
            if sum(1 for o in keys if o == label or o.endswith("." + label)) == 1:
                break
        out[k] = label
    return out


def _case_name(
    base: str, point: list[Override], labels: dict[str, str], index: int | None, total: int
) -> str:
    parts = [base]
    if index is not None:
        parts.append(f"r{index:0{len(str(total - 1))}d}")
    parts += [f"{labels[ov.key]}_{format_value(ov.value)}" for ov in point]
    return "-".join(parts)


def format_value(v: Any) -> str:
    """A value as it appears in a case name (letters, digits, ``_``, ``.``, ``-`` only)."""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if v.is_integer() and abs(v) < 1e7:
            return str(int(v))
        return f"{v:.4g}".replace("+", "")
    if isinstance(v, list):
        return "_".join(format_value(x) for x in v) or "empty"
    if isinstance(v, str):
        return re.sub(r"[^A-Za-z0-9_.\-]", "_", v) or "empty"
    if v is None:
        return "null"
    return hashlib.sha256(json.dumps(v, sort_keys=True, default=str).encode()).hexdigest()[:8]


def unique_names(cases: list[Case]) -> list[Case]:
    """``cases`` with a repeated name numbered: ``name``, ``name-2``, ``name-3``, ..."""
    seen: dict[str, int] = {}
    out = []
    for c in cases:
        n = seen.get(c.name, 0) + 1
        seen[c.name] = n
        if n > 1:
            c = Case(f"{c.name}-{n}", c.source, c.scenario, c.key, c.values, c.errors)
        out.append(c)
    return out


# --------------------------------------------------------------------------- identity


def case_key(scn: Scenario) -> str:
    """The hash a case's results are filed under (baselines, ``--resume``): of the resolved
    scenario without its name, description and wall-clock budget, with every referenced file
    replaced by the hash of its contents, and of the rlfj version. Renaming or moving a file keeps
    the key."""
    data = scn.spec.model_dump(mode="json", by_alias=True, exclude={"name", "description"})
    data.get("simulation", {}).pop("wall_timeout", None)  # a budget, not part of the result
    for pattern in PATH_KEYS:
        _replace_files(data, pattern, scn)
    payload = json.dumps({"rlfj": __version__, "scenario": data}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()


def _replace_files(data: Any, pattern: tuple[str | int, ...], scn: Scenario) -> None:
    head, rest = pattern[0], pattern[1:]
    if not isinstance(data, dict):
        return
    for k in list(data) if head == "*" else [head]:
        if k not in data:
            continue
        if rest:
            _replace_files(data[k], rest, scn)
        elif isinstance(data[k], str):
            p = scn.resolve_path(data[k])
            if p.is_file():
                data[k] = "sha256:" + hashlib.sha256(p.read_bytes()).hexdigest()
            elif p.is_dir():
                data[k] = "dir:" + p.name


def frozen_yaml(case: Case) -> str:
    """A case as a YAML document: every default filled in, paths as written, the key."""
    if case.scenario is None:
        lines = [f"# {case.name}: not loadable", *("# " + e.format() for e in case.errors)]
        return "\n".join(lines) + "\n"
    data = case.scenario.spec.model_dump(mode="json", by_alias=True)
    head = f"# case {case.name} from {case.source}\n# key {case.key}\n"
    if case.values:
        head += "# " + ", ".join(f"{k}={v}" for k, v in case.values.items()) + "\n"
    return head + yaml.safe_dump(data, sort_keys=False)
