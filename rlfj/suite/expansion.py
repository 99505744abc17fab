"""From paths on the command line to frozen cases: files, directories and globs are collected,
each scenario is loaded (``extends`` merged, ``--set`` applied) and its ``sweep:`` expanded.

A sweep's cases are the cartesian product of its ``grid`` lists, its ``zip`` lists taken
together, and its ``random`` draws; each case is the scenario with those keys set (errors point
at the sweep's own list items) and a name that says the values:
``planar2_circle-beta_2000-epsilon_1``.
"""

from __future__ import annotations

import glob
import hashlib
import itertools
import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rlfj import __version__
from rlfj.errors import ErrorItem, ScenarioError, UsageError
from rlfj.scenario.load import (
    PATH_KEYS,
    Override,
    Scenario,
    apply_overrides,
    load_scenario,
    node_of,
)
from rlfj.scenario.schema import Sweep

__all__ = [
    "Case",
    "case_key",
    "collect",
    "expand",
    "find_files",
    "frozen_yaml",
    "select_shard",
]

SCENARIO_SUFFIXES = (".yaml", ".yml")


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


# --------------------------------------------------------------------------- collecting


def find_files(paths: Iterable[str | Path]) -> list[Path]:
    """Scenario files named by ``paths``: files as given, directories searched recursively for
    ``*.yaml``/``*.yml`` (names starting with ``_`` are bases, skipped), glob patterns expanded.
    Each file once, in the order given (directories and globs sorted)."""
    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            found = sorted(
                f
                for f in p.rglob("*")
                if f.suffix in SCENARIO_SUFFIXES and f.is_file() and not f.name.startswith("_")
            )
        elif p.exists():
            found = [p]
        elif glob.has_magic(str(raw)):
            found = sorted(
                Path(m) for m in glob.glob(str(raw), recursive=True) if Path(m).is_file()
            )
        else:
            found = [p]  # reported as a bad scenario: file not found
        if not found:
            raise UsageError(f"{raw}: no scenario files (*.yaml, *.yml) found")
        out += found
    seen: set[Path] = set()
    unique = []
    for f in out:
        r = f.resolve()
        if r not in seen:
            seen.add(r)
            unique.append(f)
    return unique


def collect(paths: Iterable[str | Path], overrides: Sequence[str] = ()) -> list[Case]:
    """Every case of every scenario named by ``paths`` (see :func:`find_files`). A file that does
    not load becomes one bad case carrying its errors; a bad sweep point, one bad case."""
    cases: list[Case] = []
    for f in find_files(paths):
        try:
            scn = load_scenario(f, overrides)
        except ScenarioError as exc:
            cases.append(Case(f.stem, str(f), None, "", errors=tuple(exc.items)))
            continue
        cases += expand(scn, str(f))
    return _unique_names(cases)


def _unique_names(cases: list[Case]) -> list[Case]:
    seen: dict[str, int] = {}
    out = []
    for c in cases:
        n = seen.get(c.name, 0) + 1
        seen[c.name] = n
        if n > 1:
            c = Case(f"{c.name}-{n}", c.source, c.scenario, c.key, c.values, c.errors)
        out.append(c)
    return out


def select_shard(cases: Sequence[Case], shard: str | None) -> list[Case]:
    """``I/N``: every N-th case starting at the I-th (1-based), in suite order."""
    if not shard:
        return list(cases)
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", shard)
    if not m or not 1 <= int(m.group(1)) <= int(m.group(2)):
        raise UsageError(f"expected I/N with 1 <= I <= N, got {shard!r}", option="shard")
    i, n = int(m.group(1)), int(m.group(2))
    return [c for k, c in enumerate(cases) if k % n == i - 1]


# --------------------------------------------------------------------------- sweeps


def expand(scn: Scenario, source: str | None = None) -> list[Case]:
    """The cases of one scenario: itself, or one per point of its ``sweep``."""
    src = source or str(scn.path)
    sweep = scn.spec.sweep
    if sweep is None:
        return [Case(scn.spec.name, src, scn, case_key(scn))]
    points = sweep_points(scn, sweep)
    labels = _labels([ov.key for ov in points[0]] if points else [])
    cases = []
    for i, point in enumerate(points):
        values = {ov.key: ov.value for ov in point}
        name = _case_name(scn.spec.name, point, labels, i if sweep.random else None, len(points))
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


# --------------------------------------------------------------------------- single files


def single_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """The scenario of ``path`` for ``rlfj run``: a file with a sweep is a usage error."""
    scn = load_scenario(path, overrides)
    if scn.spec.sweep is not None:
        n = len(expand(scn))
        raise UsageError(
            f"{path}: the scenario has a sweep of {n} cases; run them with `rlfj suite {path}` "
            f"(`rlfj resolve {path}` shows them)"
        )
    return scn


def resolve_text(path: str | Path, overrides: Sequence[str] = ()) -> str:
    """``rlfj resolve``: every case of ``path`` as a frozen YAML document (``---`` between)."""
    cases = collect([path], overrides)
    errors = [e for c in cases for e in c.errors]
    if errors:
        raise ScenarioError(errors)
    return "".join(("---\n" if i else "") + frozen_yaml(c) for i, c in enumerate(cases))
