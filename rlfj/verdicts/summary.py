"""A run's conclusion: its criteria and metrics on the record, its status, and the summary that
``summary.json`` holds.

:func:`conclude` turns what the loop left (the record and the :class:`rlfj.loop.sim.LoopResult`)
into a :class:`Conclusion`: the criteria (:func:`rlfj.verdicts.criteria.evaluate_criteria`),
the metrics, the status (``completed`` becomes ``passed`` or ``failed`` by the criteria; the
loop's other statuses stay), the timing, and the summary (:class:`rlfj.verdicts.outcome.RunSummary`)
with the controller's theory findings, revised by what the log tells (:func:`theory_findings`,
:func:`after_run_findings`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rlfj.verdicts.criteria import CriterionResult, evaluate_criteria, run_metrics
from rlfj.verdicts.outcome import RunSummary, Status, expected_outcome_met

if TYPE_CHECKING:
    from rlfj.loop.record import Recorder
    from rlfj.loop.sim import LoopResult
    from rlfj.model.build import Built
    from rlfj.scenario.load import Scenario


@dataclass(frozen=True)
class Conclusion:
    """What a run concluded: its status and verdict, the criteria's results, the metrics, the
    timing, and ``summary.json``'s dict."""

    status: Status
    passed: bool
    criteria: list[CriterionResult]
    metrics: dict[str, float | None]
    timing: dict[str, Any]  # numbers, and loop_body
    summary: dict[str, Any]


def conclude(
    scn: Scenario,
    b: Built,
    rec: Recorder,
    loop: LoopResult,
    theory: list[dict[str, Any]] | None = None,
    warnings: Sequence[str] = (),
    stability: dict[str, Any] | None = None,
) -> Conclusion:
    """The conclusion of the run of ``b`` that left ``rec`` and ``loop``. ``theory``: the
    findings before the run (:func:`theory_findings` without a closed-loop verdict when None);
    ``warnings``: those printed before the run; ``stability``: the closed-loop prediction's
    dict, when there is one."""
    t = rec.t[: rec.n]
    kept = rec.retained()
    crit = evaluate_criteria(
        scn.spec.criteria, t, kept, {"base_dir": scn.base_dir, "joints": b.layout.joints}
    )
    metrics = run_metrics(t, kept)
    all_pass = all(c.passed for c in crit)
    loop_status = Status(loop.status)
    if loop_status == Status.COMPLETED:
        status = Status.PASSED if all_pass else Status.FAILED
    else:
        status = loop_status
    passed = status == Status.PASSED
    # the steps up to where the run stopped (a divergence found at a batch's check stops the
    # record at its sample, after the loop has stepped on to the end of the batch)
    steps_taken = min(loop.physics_steps, int(round(loop.sim_time_s / scn.spec.simulation.dt)))
    timing = {
        "sim_time_s": loop.sim_time_s,
        "wall_time_s": loop.wall_time_s,
        "physics_steps": steps_taken,
        "realtime_factor": loop.sim_time_s / loop.wall_time_s if loop.wall_time_s > 0 else 0.0,
        "loop_body": loop.body,
        "dart_calls": loop.dart_calls,
        # kept for the scripts that read it: always 0 since the link thread was removed
        "link_thread_steps": 0,
    }
    summary = RunSummary(
        scenario=scn.spec.name,
        passed=passed,
        status=status,
        message=loop.message,
        expect=scn.spec.expect,
        # what a suite counts the run by
        expected_outcome_met=expected_outcome_met(scn.spec.expect, status),
        criteria=[c.to_dict() for c in crit],
        metrics=metrics,
        timing=timing,
        theory=after_run_findings(
            scn, b, t, kept, theory_findings(scn, b) if theory is None else theory
        ),
        scenario_sha256=scn.sha256,
        scenario_file=str(scn.path),
        events=[
            {"t": e.t, "kind": e.kind, "name": e.name, "detail": e.detail} for e in loop.events
        ],
        warnings=list(warnings)
        + [f"robot.inertia_from_meshes: {c.words()}" for c in b.model.computed_inertia],
        stability=stability,
        extra=(
            {"computed_inertia": [c.to_dict() for c in b.model.computed_inertia]}
            if b.model.computed_inertia
            else {}
        ),
    ).to_dict()
    return Conclusion(status, passed, crit, metrics, timing, summary)


def theory_findings(scn: Scenario, b: Built, closed_loop: Any = None) -> list[dict[str, Any]]:
    """The controller's theory check (its class's ``theory_findings``, as
    rlfj.controllers.theory.theory_check), for the summary and report; ``closed_loop``: the
    closed-loop prediction's verdict, when there is one."""
    params = {**b.controller.context.plant_params, "joint_names": list(b.model.joint_names)}
    findings = type(b.controller).theory_findings(scn.spec.controller, params, closed_loop)
    return [f.to_dict() for f in findings]


def after_run_findings(
    scn: Scenario,
    b: Built,
    t: np.ndarray,
    kept: dict[str, np.ndarray],
    findings: list[dict[str, Any]],
) -> list[dict[str, Any]]:
    """The findings with what the log tells after the run (the controller's
    ``after_run_findings``; the paper's: rlfj.controllers.robust_bound, f_m against b)."""
    params = {**b.controller.context.plant_params, "joint_names": list(b.model.joint_names)}
    return type(b.controller).after_run_findings(findings, scn.spec.controller, params, t, kept)
