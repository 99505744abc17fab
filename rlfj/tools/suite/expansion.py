"""From paths on the command line to frozen cases: files, directories and globs are collected,
each scenario is loaded (``extends`` merged, ``--set`` applied) and its ``sweep:`` expanded
(:mod:`rlfj.scenario.sweep`, whose names are re-exported here), and a shard selected.
"""

from __future__ import annotations

import glob
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

from rlfj.errors import ScenarioError, UsageError
from rlfj.scenario.load import load_scenario
from rlfj.scenario.sweep import (
    Case,
    case_key,
    expand,
    format_value,
    frozen_yaml,
    sweep_points,
    unique_names,
)

__all__ = [
    "Case",
    "case_key",
    "collect",
    "expand",
    "find_files",
    "format_value",
    "frozen_yaml",
    "select_shard",
    "sweep_points",
]

SCENARIO_SUFFIXES = (".yaml", ".yml")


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
    return unique_names(cases)


def select_shard(cases: Sequence[Case], shard: str | None) -> list[Case]:
    """``I/N``: every N-th case starting at the I-th (1-based), in suite order."""
    if not shard:
        return list(cases)
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", shard)
    if not m or not 1 <= int(m.group(1)) <= int(m.group(2)):
        raise UsageError(f"expected I/N with 1 <= I <= N, got {shard!r}", option="shard")
    i, n = int(m.group(1)), int(m.group(2))
    return [c for k, c in enumerate(cases) if k % n == i - 1]
