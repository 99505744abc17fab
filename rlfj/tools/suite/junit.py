"""JUnit XML for CI: one ``<testcase>`` per case, ``classname`` from the scenario file and
``name`` the case name (both stable across runs). A failed criterion or a regression is a
``<failure>`` whose message names the criterion, value, limit, margin and the time of the worst
violation; a crash, a timeout or a bad scenario is an ``<error>``: never a missing test."""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from rlfj.outputs.jsonio import write_text_atomic
from rlfj.tools.suite.executors import CaseResult
from rlfj.verdicts.outcome import Status

__all__ = ["classname", "failure_message", "junit_xml", "write_junit"]


def classname(source: str) -> str:
    """``scenarios/sweeps/beta.yaml`` -> ``scenarios.sweeps.beta`` (relative to the cwd)."""
    p = Path(source)
    try:
        rel = os.path.relpath(p.resolve(), Path.cwd())
        if not rel.startswith(".."):
            p = Path(rel)
    except ValueError:  # pragma: no cover - another drive on Windows
        pass
    stem = p.with_suffix("").as_posix().strip("/")
    return re.sub(r"[^A-Za-z0-9_\-]+", ".", stem).strip(".") or "scenario"


def _num(v: Any) -> str:
    return "-" if v is None else f"{v:.4g}"


def failure_message(r: CaseResult) -> str:
    """Why a case that ran did not meet its expectation, one line."""
    s = r.run_summary
    parts = []
    if s.expects_failure and s.status == Status.PASSED:
        parts.append("expected to fail, but every criterion passed")
    failed = [c for c in s.criteria if not c.get("passed")]
    if not s.expects_failure:
        for c in failed:
            t = c.get("worst_time")
            when = f", worst at t={t:.4g} s" if isinstance(t, int | float) else ""
            op = ">" if c.get("type") != "min_singular_value" else "<"
            parts.append(
                f"criterion {c['name']} ({c['type']}): value {_num(c.get('value'))} {op} limit "
                f"{_num(c.get('limit'))}, margin {_num(c.get('margin'))}{when}"
            )
        if s.status == Status.DIVERGED:
            parts.append(f"diverged: {s.message}".rstrip(": "))
    for reg in r.regressions:
        parts.append("regression " + _describe_regression(reg))
    return "; ".join(parts) or r.message or r.status


def _describe_regression(reg: dict[str, Any]) -> str:
    if reg.get("old") is None or reg.get("new") is None:
        return f"{reg['metric']}: {_num(reg.get('old'))} -> {_num(reg.get('new'))}"
    rel = reg.get("relative")
    rel_s = f" ({rel:+.1%})" if isinstance(rel, int | float) else ""
    return (
        f"{reg['metric']}: {_num(reg['old'])} -> {_num(reg['new'])}, change "
        f"{reg['change']:+.4g}{rel_s}"
    )


def junit_xml(results: Sequence[CaseResult], suite_name: str = "rlfj suite") -> ET.Element:
    failures = sum(1 for r in results if not r.ok and not r.is_error)
    errors = sum(1 for r in results if r.is_error)
    total_time = sum(r.wall_time_s for r in results)
    root = ET.Element(
        "testsuites",
        name="rlfj",
        tests=str(len(results)),
        failures=str(failures),
        errors=str(errors),
        time=f"{total_time:.3f}",
    )
    suite = ET.SubElement(
        root,
        "testsuite",
        name=suite_name,
        tests=str(len(results)),
        failures=str(failures),
        errors=str(errors),
        skipped="0",
        time=f"{total_time:.3f}",
        timestamp=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S"),
    )
    for r in results:
        tc = ET.SubElement(
            suite,
            "testcase",
            classname=classname(r.source),
            name=r.name,
            time=f"{r.wall_time_s:.3f}",
            file=r.source,
        )
        props = ET.SubElement(tc, "properties")
        ET.SubElement(props, "property", name="key", value=r.key)
        ET.SubElement(props, "property", name="status", value=r.status)
        for k, v in r.values.items():
            ET.SubElement(props, "property", name=f"sweep.{k}", value=str(v))
        if r.is_error:
            err = ET.SubElement(
                tc, "error", type=r.error_kind or "error", message=_first_line(r.message)
            )
            err.text = r.message
        elif not r.ok:
            msg = failure_message(r)
            kind = "regression" if r.regressions and r.run_summary.met else ("criterion")
            fail = ET.SubElement(tc, "failure", type=kind, message=msg)
            fail.text = msg.replace("; ", "\n")
        if r.out_dir:
            ET.SubElement(tc, "system-out").text = f"outputs in {r.out_dir}"
    return root


def _first_line(text: str) -> str:
    lines = text.strip().splitlines()
    return (lines[0] + (f" (+{len(lines) - 1} more)" if len(lines) > 1 else "")) if lines else ""


def write_junit(results: Sequence[CaseResult], path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    root = junit_xml(results)
    ET.indent(root)
    write_text_atomic(p, ET.tostring(root, encoding="utf-8", xml_declaration=True))
    return p
