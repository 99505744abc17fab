"""Number and label formatting shared by the HTML and Markdown reports."""

from __future__ import annotations

import math

from rlfj.verdicts.outcome import RUN_STATUSES, CriterionResult, Status

STATUS_LABEL = {s: s.upper() for s in RUN_STATUSES}
STATUS_ICON = {
    Status.PASSED: "✅",
    Status.FAILED: "❌",
    Status.DIVERGED: "💥",
    Status.INTERRUPTED: "⏹️",
    Status.TIMEOUT: "⏱️",
}
METRIC_LABELS = (
    ("rms_error", "rms ‖e‖"),
    ("max_error", "max ‖e‖"),
    ("final_error", "final ‖e‖"),
    ("max_abs_u", "max |u|"),
)


def num(v: float | None, digits: int = 4) -> str:
    """A value for a table: ``digits`` significant digits, "—" for none, "nan"/"inf" as such."""
    if v is None:
        return "—"
    if not math.isfinite(v):
        return str(v)
    return f"{v:.{digits}g}"


def signed(v: float | None, digits: int = 4) -> str:
    if v is None:
        return "—"
    if not math.isfinite(v):
        return str(v)
    return f"{v:+.{digits}g}"


def seconds(v: float | None) -> str:
    return "—" if v is None else f"{v:.6g}"


def window(c: CriterionResult) -> str:
    after, before = c.window
    if before is None:
        return "whole run" if after <= 0 else f"t ≥ {after:g}"
    return f"{after:g} ≤ t < {float(before):g}"


def subject(c: CriterionResult) -> str:
    """What the value is: the max of ‖e‖ or |signal|, or the min of a lower-bounded signal."""
    if c.type == "error_ball":
        return "max ‖e‖"
    if c.type.startswith("min"):
        return f"min {c.signal}"
    return f"max |{c.signal}|"


def result(c: CriterionResult) -> str:
    if c.value is None:
        return "no samples"
    return "pass" if c.passed else "FAIL"
