"""Regression baselines: each case's metrics filed under its key (see
:func:`rlfj.tools.suite.expansion.case_key`), compared with per-metric tolerances and a direction.

The file (JSON, meant to be committed)::

    {"rlfj_baseline": 1,
     "tolerances": {"rms_error": {"rtol": 0.05, "atol": 1e-9, "direction": "lower"}, ...},
     "cases": {"<key>": {"name": "planar2_circle", "status": "passed",
                         "metrics": {"rms_error": 0.0025, ...}}}}

``direction``: ``lower`` (lower is better: the value may fall, a rise beyond the tolerance is a
regression), ``higher`` (the reverse) or ``both`` (any change beyond the tolerance). The allowed
change is ``atol + rtol * |old|``. The tolerances are the user's: ``--update-baseline`` rewrites
the cases and keeps them (and the cases of this file that the suite did not run).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from rlfj.errors import RlfjError
from rlfj.outputs.jsonio import write_json_atomic

__all__ = ["DEFAULT_TOLERANCES", "Baseline", "Regression", "Tolerance"]

FORMAT_VERSION = 1
Direction = Literal["lower", "higher", "both"]


@dataclass(frozen=True)
class Tolerance:
    rtol: float = 0.05
    atol: float = 1e-9
    direction: Direction = "lower"

    def allowed(self, old: float) -> float:
        return self.atol + self.rtol * abs(old)


DEFAULT_TOLERANCES: dict[str, Tolerance] = {
    "rms_error": Tolerance(0.05, 1e-9, "lower"),
    "max_error": Tolerance(0.05, 1e-9, "lower"),
    "final_error": Tolerance(0.10, 1e-9, "lower"),
    "max_abs_u": Tolerance(0.10, 1e-6, "lower"),
}


@dataclass(frozen=True)
class Regression:
    """A metric that moved the wrong way by more than its tolerance."""

    metric: str
    old: float | None
    new: float | None
    change: float | None  # new - old
    relative: float | None  # (new - old) / |old|
    allowed: float | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "metric": self.metric,
            "old": self.old,
            "new": self.new,
            "change": self.change,
            "relative": self.relative,
            "allowed": self.allowed,
        }

    def describe(self) -> str:
        if self.old is None or self.new is None:
            return f"{self.metric}: {_fmt(self.old)} -> {_fmt(self.new)}"
        rel = f" ({self.relative:+.1%})" if self.relative is not None else ""
        return (
            f"{self.metric}: {_fmt(self.old)} -> {_fmt(self.new)}, change "
            f"{self.change:+.4g}{rel}, allowed {self.allowed:.3g}"
        )


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"


class Baseline:
    """A baseline file in memory: tolerances and the stored metrics of each case key."""

    def __init__(
        self,
        cases: Mapping[str, dict[str, Any]] | None = None,
        tolerances: Mapping[str, Tolerance] | None = None,
        path: Path | None = None,
    ):
        self.cases: dict[str, dict[str, Any]] = dict(cases or {})
        self.tolerances: dict[str, Tolerance] = dict(tolerances or DEFAULT_TOLERANCES)
        self.path = path

    @classmethod
    def load(cls, path: str | Path, missing_ok: bool = False) -> Baseline:
        p = Path(path)
        if not p.exists():
            if missing_ok:
                return cls(path=p)
            raise RlfjError(f"{p}: baseline file not found (create it by updating the baseline)")
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise RlfjError(f"{p}: not a readable baseline file ({exc})") from None
        if not isinstance(data, dict) or data.get("rlfj_baseline") != FORMAT_VERSION:
            raise RlfjError(f'{p}: not an rlfj baseline file (no "rlfj_baseline": 1)')
        tolerances = {}
        for metric, t in (data.get("tolerances") or {}).items():
            try:
                tolerances[metric] = Tolerance(
                    float(t.get("rtol", 0.0)),
                    float(t.get("atol", 0.0)),
                    t.get("direction", "lower"),
                )
            except (AttributeError, TypeError, ValueError):
                raise RlfjError(
                    f"{p}: tolerances.{metric}: expected "
                    "{rtol: number, atol: number, direction: lower|higher|both}"
                ) from None
            if tolerances[metric].direction not in ("lower", "higher", "both"):
                raise RlfjError(
                    f"{p}: tolerances.{metric}.direction: expected lower, higher "
                    f"or both, got {tolerances[metric].direction!r}"
                )
        return cls(data.get("cases") or {}, tolerances or DEFAULT_TOLERANCES, p)

    def compare(self, key: str, metrics: Mapping[str, Any]) -> list[Regression] | None:
        """The regressions of ``metrics`` against the case ``key`` (None: not in the baseline)."""
        entry = self.cases.get(key)
        if entry is None:
            return None
        old_metrics = entry.get("metrics") or {}
        out = []
        for metric, tol in self.tolerances.items():
            if metric not in old_metrics:
                continue
            old, new = old_metrics.get(metric), metrics.get(metric)
            reg = _check(metric, old, new, tol)
            if reg is not None:
                out.append(reg)
        return out

    def update(self, results: Iterable[Any]) -> None:
        """File the metrics of every finished case (results with a summary)."""
        for r in results:
            if r.summary is None or not r.key:
                continue
            self.cases[r.key] = {
                "name": r.name,
                "status": r.status,
                "metrics": dict(r.summary.get("metrics") or {}),
            }

    def save(self, path: str | Path | None = None) -> Path:
        p = Path(path) if path is not None else self.path
        if p is None:
            raise ValueError("no path to save the baseline to")
        data = {
            "rlfj_baseline": FORMAT_VERSION,
            "tolerances": {
                m: {"rtol": t.rtol, "atol": t.atol, "direction": t.direction}
                for m, t in self.tolerances.items()
            },
            "cases": dict(
                sorted(self.cases.items(), key=lambda kv: (kv[1].get("name", ""), kv[0]))
            ),
        }
        p.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(p, data)
        return p


def _check(metric: str, old: Any, new: Any, tol: Tolerance) -> Regression | None:
    finite = [isinstance(v, int | float) and math.isfinite(v) for v in (old, new)]
    if not finite[0]:
        return None  # nothing to hold the new value to
    if not finite[1]:  # a finite value became missing / non-finite: the run got worse
        return Regression(metric, float(old), None, None, None, None)
    old_f, new_f = float(old), float(new)
    change = new_f - old_f
    allowed = tol.allowed(old_f)
    worse = {"lower": change > allowed, "higher": -change > allowed, "both": abs(change) > allowed}[
        tol.direction
    ]
    if not worse:
        return None
    rel = change / abs(old_f) if old_f != 0 else None
    return Regression(metric, old_f, new_f, change, rel, allowed)
