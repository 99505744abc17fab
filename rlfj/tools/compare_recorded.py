"""A finished run against a recorded log: ``rlfj compare RUN_DIR --recorded LOG [--map FILE]``.

For each signal both hold (link q = ``theta``, motor θ = ``phi``, torque u, joint torque
τ_J) and each joint, with the recording (:mod:`rlfj.outputs.recorded`) interpolated linearly
onto the run's samples at t + ``time_offset`` where it has data:

* ``rms`` and ``max`` of the difference run − recording;
* ``lag``: the shift [s] of the recording against the run that maximises their correlation
  coefficient, searched over ±``max_lag_s`` at the run's sample interval and refined by a
  parabola through the minimum; positive: the recording is later than the run.

:func:`write_recorded_comparison` writes compare.json, compare.md and compare.html (the two
overlaid per signal and joint, and their difference).
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rlfj.errors import UsageError
from rlfj.outputs.recorded import LogMap, RecordedLog, read_recorded
from rlfj.verdicts.criteria import RECORDED_ROLE, recorded_on

F64 = NDArray[np.float64]
WORDS = {"theta": "link q", "phi": "motor θ", "u": "torque u", "tau_J": "joint torque τ_J"}


@dataclass
class SignalMatch:
    signal: str
    joint: str
    rms: float
    max: float
    lag_s: float
    t: F64 = field(repr=False)
    run: F64 = field(repr=False)
    recorded: F64 = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "signal": self.signal,
            "joint": self.joint,
            "rms": self.rms,
            "max": self.max,
            "lag_s": self.lag_s,
        }


@dataclass
class RecordedComparison:
    run_dir: Path
    recording: RecordedLog
    matches: list[SignalMatch]
    time_offset: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "run": str(self.run_dir),
            "recording": str(self.recording.path),
            "format": self.recording.format,
            "time_offset_s": self.time_offset,
            "alignment": list(self.recording.steps),
            "signals": [m.to_dict() for m in self.matches],
        }

    def table(self) -> str:
        rows = [f"{'signal':<14} {'joint':<10} {'rms':>11} {'max':>11} {'lag [ms]':>9}"]
        for m in self.matches:
            rows.append(
                f"{WORDS[m.signal]:<14} {m.joint:<10} {m.rms:11.4g} {m.max:11.4g} "
                f"{m.lag_s * 1e3:9.3g}"
            )
        return "\n".join(rows)

    def markdown(self) -> str:
        lines = [
            f"# {self.run_dir.name} against {self.recording.path.name}",
            "",
            "| signal | joint | rms | max | lag [ms] |",
            "|---|---|---|---|---|",
        ]
        for m in self.matches:
            lines.append(
                f"| {WORDS[m.signal]} | {m.joint} | {m.rms:.4g} | {m.max:.4g} | "
                f"{m.lag_s * 1e3:.3g} |"
            )
        return "\n".join(lines) + "\n"

    def html(self) -> str:
        from rlfj.outputs.report.svgplot import Figure

        parts = [
            "<!doctype html><html><head><meta charset='utf-8'><title>rlfj compare</title>",
            "<style>body{font-family:sans-serif;max-width:60em;margin:auto}td,th{padding:2px"
            " 8px;text-align:right}table{border-collapse:collapse}</style></head><body>",
            f"<h1>{html.escape(self.run_dir.name)} against "
            f"{html.escape(self.recording.path.name)}</h1>",
            "<table><tr><th>signal</th><th>joint</th><th>rms</th><th>max</th>"
            "<th>lag [ms]</th></tr>",
        ]
        for m in self.matches:
            parts.append(
                f"<tr><td>{WORDS[m.signal]}</td><td>{html.escape(m.joint)}</td>"
                f"<td>{m.rms:.4g}</td><td>{m.max:.4g}</td><td>{m.lag_s * 1e3:.3g}</td></tr>"
            )
        parts.append("</table>")
        for m in self.matches:
            fig = Figure(8.0, 3.8, rows=2)
            top, below = fig.axes
            step = max(1, len(m.t) // 4000)
            top.line(m.t[::step], m.run[::step], label="run")
            top.line(m.t[::step], m.recorded[::step], label="recorded", style="--")
            top.ylabel = f"{m.signal}.{m.joint}"
            below.line(m.t[::step], (m.run - m.recorded)[::step], colour="tab:red")
            below.ylabel = "run − recorded"
            below.xlabel = "t [s]"
            parts.append(f"<h2>{WORDS[m.signal]}, {html.escape(m.joint)}</h2>")
            parts.append(fig.svg(f"{m.signal}-{m.joint}"))
        parts.append("<h2>Alignment of the recording</h2><ol>")
        parts += [f"<li>{html.escape(s)}</li>" for s in self.recording.steps]
        parts.append("</ol></body></html>")
        return "\n".join(parts)


def _corr_cost(t: F64, a: F64, b: F64, s: float) -> float:
    m = (t + s >= t[0]) & (t + s <= t[-1])
    if m.sum() <= 2:
        return math.inf
    bb, aa = np.interp(t[m] + s, t, b), a[m]
    bb, aa = bb - bb.mean(), aa - aa.mean()
    den = math.sqrt(float(np.dot(aa, aa) * np.dot(bb, bb)))
    return 1.0 - float(np.dot(aa, bb)) / den if den > 0 else math.inf


def lag_of(t: F64, a: F64, b: F64, max_lag_s: float) -> float:
    """The shift s [s] with b(t) ≈ g a(t − s) + c: the s that maximises the correlation
    coefficient of b(t + s) and a(t) (b interpolated linearly, over the times both cover; so a
    scale or offset between them does not move it), searched over |s| ≤ max_lag_s on every
    ~1 ms, then at the sample interval around the best, refined by a parabola."""
    dt = float(np.median(np.diff(t)))
    step = max(1, int(round(1e-3 / dt)))
    L = max(1, int(round(max_lag_s / (dt * step))))
    coarse = np.arange(-L, L + 1) * dt * step
    tc, ac, bc = t[::step], a[::step], b[::step]
    best = float(coarse[int(np.argmin([_corr_cost(tc, ac, bc, s) for s in coarse]))])
    fine = best + np.arange(-2 * step, 2 * step + 1) * dt
    cost = np.array([_corr_cost(t, a, b, s) for s in fine])
    i = int(np.argmin(cost))
    shift = float(fine[i])
    if 0 < i < len(cost) - 1 and np.isfinite(cost[i - 1 : i + 2]).all():
        den = cost[i - 1] - 2 * cost[i] + cost[i + 1]
        if den > 0:
            shift += 0.5 * dt * (cost[i - 1] - cost[i + 1]) / den
    return shift


def compare_recorded(
    run_dir: str | Path,
    recording: str | Path,
    log_map: LogMap | str | Path | None = None,
    time_offset: float = 0.0,
    max_lag_s: float = 0.1,
) -> RecordedComparison:
    """The run in ``run_dir`` (its run.mcap) against the recorded log (see the module docstring)."""
    from rlfj.outputs.io import read_log

    d = Path(run_dir)
    mcap = d / "run.mcap" if d.is_dir() else d
    if not mcap.is_file():
        raise UsageError(f"{run_dir}: no run.mcap (give a finished run's folder)")
    log = read_log(mcap)
    joints = tuple(log.layout.joints)
    rec = read_recorded(recording, joints, log_map)
    t = log.frame.index.to_numpy(dtype=float)
    matches = []
    for signal, role in RECORDED_ROLE.items():
        if not rec.has(role):
            continue
        cols = [f"{signal}.{j}" for j in joints]
        if not all(c in log.frame.columns for c in cols):
            continue
        run = log.frame[cols].to_numpy(dtype=float)
        vals, ok = recorded_on(rec, joints, signal, t, time_offset)
        if ok.sum() < 3:
            continue
        for i, j in enumerate(joints):
            diff = run[ok, i] - vals[ok, i]
            matches.append(
                SignalMatch(
                    signal,
                    j,
                    float(np.sqrt(np.mean(diff**2))),
                    float(np.abs(diff).max()),
                    lag_of(t[ok], run[ok, i], vals[ok, i], max_lag_s),
                    t[ok],
                    run[ok, i],
                    vals[ok, i],
                )
            )
    if not matches:
        raise UsageError(f"{recording}: no signal of the run overlaps the recording in time")
    return RecordedComparison(d, rec, matches, time_offset)


def write_recorded_comparison(cmp: RecordedComparison, out_dir: str | Path) -> dict[str, Path]:
    """compare.json, compare.md and compare.html into ``out_dir`` (as
    :func:`rlfj.tools.compare.write_comparison` writes them)."""
    from rlfj.tools.compare import write_comparison

    return write_comparison(cmp, out_dir)
