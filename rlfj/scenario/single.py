"""One scenario file on its own: the scenario of a single run, or the cases a file resolves to."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from rlfj.errors import ScenarioError, SweepNotAllowedError
from rlfj.scenario.load import Scenario, load_scenario
from rlfj.scenario.sweep import expand, frozen_yaml, sweep_points, unique_names

__all__ = ["resolve_text", "single_scenario"]


def single_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """The scenario of ``path`` for a single run: a file with a sweep is a usage error
    (:class:`~rlfj.errors.SweepNotAllowedError`, which says how many cases it has)."""
    scn = load_scenario(path, overrides)
    if scn.spec.sweep is not None:
        raise SweepNotAllowedError(str(path), len(sweep_points(scn, scn.spec.sweep)))
    return scn


def resolve_text(path: str | Path, overrides: Sequence[str] = ()) -> str:
    """Every case of the file ``path`` as a frozen YAML document (``---`` between); raise
    :class:`ScenarioError` with every problem of the file or of its sweep's points."""
    f = Path(path)
    cases = unique_names(expand(load_scenario(f, overrides), str(f)))
    errors = [e for c in cases for e in c.errors]
    if errors:
        raise ScenarioError(errors)
    return "".join(("---\n" if i else "") + frozen_yaml(c) for i, c in enumerate(cases))
