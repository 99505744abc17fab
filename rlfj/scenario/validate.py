"""``rlfj validate``: every check ``rlfj run`` makes before its first step, without simulating.

A file is loaded (schema, references, ``extends``, ``--set``), each case of its sweep is built
(:func:`rlfj.model.build.build`: the robot description, joint, task, trajectory, controller and
fault keys, the initial IK, J_a at t = 0) and its controller reset, and the integration-step
check runs at the initial state; an error_ball window shorter than one lap of a periodic
trajectory is a warning (:func:`rlfj.verdicts.windows.lap_coverage_warnings`), as in ``rlfj run``.
Errors carry the text ``rlfj run`` prints for them; warnings do not fail the check.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from rlfj.errors import ErrorItem, ScenarioError
from rlfj.scenario.load import Scenario, load_scenario
from rlfj.verdicts.windows import lap_coverage_warnings


@dataclass
class FileCheck:
    """What :func:`validate_paths` found in one file."""

    path: str
    errors: list[ErrorItem] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.errors


def check_scenario(scn: Scenario) -> list[str]:
    """Build ``scn`` as ``rlfj run`` does before its first step; raise :class:`ScenarioError`
    with every problem found, else return the warnings ``rlfj run`` would print."""
    from rlfj.model.build import build, integration_warnings, reset_controller
    from rlfj.runner import output_signal_errors

    b = build(scn)
    bad = output_signal_errors(scn, b.layout)
    if bad:
        raise ScenarioError(bad)
    reset_controller(b)
    return integration_warnings(b.plant, b.model.joint_names)


def validate_paths(
    paths: Sequence[str | Path], overrides: Sequence[str] = (), schema_only: bool = False
) -> list[FileCheck]:
    """Check every file of ``paths`` (each point of its sweep too). ``schema_only`` stops after
    loading (the schema, references and sweep values: no model is built)."""
    out: list[FileCheck] = []
    for path in paths:
        fc = FileCheck(str(path))
        out.append(fc)
        try:
            scn = load_scenario(path, overrides)
        except ScenarioError as exc:
            fc.errors += exc.items
            continue
        cases = [scn] if scn.spec.sweep is None else None
        if cases is None:
            from rlfj.scenario.sweep import expand

            expanded = expand(scn, str(path))
            fc.errors += [e for c in expanded for e in c.errors]
            cases = [c.scenario for c in expanded if c.scenario is not None]
        for case in cases:  # the spec alone decides the window check: also with schema_only
            fc.warnings += [f"window: {k}: {m}" for k, m in lap_coverage_warnings(case.spec)]
        if schema_only:
            fc.warnings = list(dict.fromkeys(fc.warnings))
            continue
        for case in cases:
            try:
                fc.warnings += check_scenario(case)
            except ScenarioError as exc:
                fc.errors += exc.items
        fc.errors = list(dict.fromkeys(fc.errors))
        fc.warnings = list(dict.fromkeys(fc.warnings))
    return out
