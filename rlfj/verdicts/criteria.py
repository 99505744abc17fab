"""Pass/fail criteria and run metrics, evaluated on recorded signals.

* ``error_ball``: value = max ||e(t)|| over the control samples in the window
  ``after <= t < before``; passes if value <= radius (the paper's ultimate bound on e).
* ``signal_bound``: value = max |signal| over the window, over every component of the signal;
  passes if value <= max_abs.
* ``min_singular_value``: value = min sigma_min(J_a) over the window; passes if value >= min.
* ``matches_recording``: value = max |signal - recorded signal| over the window and the joints,
  the recording (:mod:`rlfj.outputs.recorded`) linearly interpolated onto the run's samples at
  t + time_offset, only where it has data; passes if value <= tolerance.

A window with no samples (the run stopped before it) has no value and fails.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rlfj._accel.jit import kernel, prefetch_ahead
from rlfj.verdicts.outcome import CriterionResult  # noqa: F401 - (its home before)
from rlfj.verdicts.windows import lap_coverage_warnings  # noqa: F401 - (its home before)

F64 = NDArray[np.float64]


def _spec_dict(spec: Any) -> dict[str, Any]:
    if isinstance(spec, Mapping):
        return dict(spec)
    return dict(spec.model_dump())


def evaluate_criteria(
    criteria: Sequence[Any],
    t: F64,
    data: Mapping[str, F64],
    context: Mapping[str, Any] | None = None,
) -> list[CriterionResult]:
    """Evaluate scenario criteria (schema models or plain dicts) on recorded signals.

    ``t`` is (N,), ``data`` maps a group name (``e_norm``, ``u``, ...) to an (N, width) array.
    ``context``: ``base_dir`` (the scenario's folder) and ``joints`` (the signals' joint names),
    which ``matches_recording`` needs.
    """
    results = []
    for raw in criteria:
        c = _spec_dict(raw)
        after = float(c.get("after", 0.0) or 0.0)
        before = c.get("before")
        ctype = c["type"]
        if ctype == "matches_recording":
            results.append(_matches_recording(c, t, data, context or {}, (after, before)))
            continue
        if ctype == "error_ball":
            signal, limit = "e_norm", float(c["radius"])
        elif ctype == "signal_bound":
            signal, limit = str(c["signal"]), float(c["max_abs"])
        elif ctype == "min_singular_value":
            results.append(
                _min_criterion(c, "sigma_min", float(c["min"]), t, data, (after, before))
            )
            continue
        else:
            raise ValueError(f"unknown criterion type {ctype!r}")
        k, value = _window_extreme(t, data[signal], after, before, largest=True)
        if k < 0:
            results.append(
                CriterionResult(
                    c["name"], ctype, False, None, limit, None, None, signal, (after, before)
                )
            )
            continue
        worst_time = float(t[k])
        passed = bool(math.isfinite(value) and value <= limit)
        results.append(
            CriterionResult(
                c["name"],
                ctype,
                passed,
                value,
                limit,
                limit - value,
                worst_time,
                signal,
                (after, before),
            )
        )
    return results


#: the recorded role of each signal a recording can be compared on
RECORDED_ROLE = {"theta": "link", "phi": "motor", "u": "torque", "tau_J": "joint_torque"}


def recorded_on(
    recording: Any, joints: Sequence[str], signal: str, t: F64, time_offset: float = 0.0
) -> tuple[F64, NDArray[np.bool_]]:
    """The recorded ``signal`` (N, n) at the run's times ``t`` + ``time_offset`` (linear between
    grid samples) and where the recording has data there (inside its span, outside gaps)."""
    role = RECORDED_ROLE[signal]
    tr = recording.t
    tq = np.asarray(t, dtype=float) + time_offset
    inside = (tq >= tr[0]) & (tq <= tr[-1])
    k = np.clip(np.searchsorted(tr, tq), 1, len(tr) - 1)
    ok = inside & recording.valid[k] & recording.valid[k - 1]
    vals = np.column_stack(
        [np.interp(tq, tr, recording.signals[role][:, recording.joints.index(j)]) for j in joints]
    )
    return vals, ok


def _matches_recording(
    c: dict[str, Any],
    t: F64,
    data: Mapping[str, F64],
    context: Mapping[str, Any],
    window: tuple[float, float | None],
) -> CriterionResult:
    from pathlib import Path

    from rlfj.outputs.recorded import read_recorded

    signal, limit = str(c["signal"]), float(c["tolerance"])
    joints = context.get("joints")
    if joints is None:
        raise ValueError("matches_recording needs the run's joint names")
    base = Path(context.get("base_dir") or ".")
    rec_path = Path(c["recording"])
    rec_path = rec_path if rec_path.is_absolute() else base / rec_path
    lmap = c.get("map")
    if lmap is not None and not Path(lmap).is_absolute():
        lmap = base / lmap
    role = RECORDED_ROLE[signal]
    recording = read_recorded(rec_path, tuple(joints), lmap, require=(role,))
    rec, ok = recorded_on(recording, joints, signal, t, float(c.get("time_offset") or 0.0))
    diff = np.abs(np.asarray(data[signal], dtype=float) - rec)
    diff[~ok] = 0.0  # no data there: not compared
    in_window = (t >= window[0]) & (t < window[1] if window[1] is not None else True)
    k, value = _window_extreme(t, diff, window[0], window[1], largest=True)
    if k < 0 or not (ok & in_window).any():
        return CriterionResult(c["name"], c["type"], False, None, limit, None, None, signal, window)
    passed = bool(math.isfinite(value) and value <= limit)
    return CriterionResult(
        c["name"], c["type"], passed, value, limit, limit - value, float(t[k]), signal, window
    )


def _min_criterion(
    c: dict[str, Any],
    signal: str,
    limit: float,
    t: F64,
    data: Mapping[str, F64],
    window: tuple[float, float | None],
) -> CriterionResult:
    """A lower bound: value = min of ``signal`` over the window; passes if value >= limit."""
    k, value = _window_extreme(t, data[signal][:, :1], window[0], window[1], largest=False)
    if k < 0:
        return CriterionResult(c["name"], c["type"], False, None, limit, None, None, signal, window)
    passed = bool(math.isfinite(value) and value >= limit)
    return CriterionResult(
        c["name"], c["type"], passed, value, limit, value - limit, float(t[k]), signal, window
    )


def _window_extreme(
    t: F64, values: F64, after: float | None, before: float | None, largest: bool
) -> tuple[int, float]:
    """(the sample's index, the value) of max_k max_j |values[k, j]| (``largest``) or
    min_k values[k, 0] over the samples of the window, after <= t < before (within
    :data:`WINDOW_TOL`): the first of equal extremes, a NaN winning, as numpy's argmax and
    argmin give them; index -1 when the window holds no samples (``after`` None: every sample
    up to ``before``). One compiled pass over the (strided) record, no temporary of the run's
    length."""
    v = np.asarray(values, dtype=float)
    if v.ndim == 1:
        v = v[:, None]
    if v.shape[1] == 0:
        raise IndexError("index 0 is out of bounds for axis 1 with size 0")  # as numpy's
    lo = 0.0 if after is None else after - WINDOW_TOL
    hi = 0.0 if before is None else before - WINDOW_TOL
    out = np.zeros(1)
    window = (after is not None, before is not None)
    k = _extreme(np.ascontiguousarray(t, dtype=float), v, lo, hi, *window, largest, out)
    return int(k), float(out[0])


#: a window's tolerance: "after: 5.0" includes the sample at t = 5.0 despite rounding
WINDOW_TOL = 1e-9


@kernel
def _extreme(t, v, lo, hi, lower, upper, largest, out):  # pragma: no cover - compiled
    """The window's extreme for :func:`_window_extreme` (samples with lo <= t when ``lower``,
    t < hi when ``upper``): its row, or -1, and its value into ``out[0]``."""
    best_k = -1
    best = 0.0
    n = min(t.shape[0], v.shape[0])
    width = v.shape[1]
    for k in range(n):
        prefetch_ahead(v, k)
        tk = t[k]
        if lower and not tk >= lo:
            continue
        if upper and not tk < hi:
            continue
        if largest:  # max_j |v[k, j]|, NaN propagated (numpy's max)
            r = abs(v[k, 0])
            for j in range(1, width):
                if math.isnan(r):
                    break
                a = abs(v[k, j])
                if math.isnan(a) or a > r:
                    r = a
        else:
            r = v[k, 0]
        if best_k < 0:
            best_k, best = k, r
        elif math.isnan(best):
            break  # numpy's argmax / argmin: the first NaN
        elif math.isnan(r) or (r > best if largest else r < best):
            best_k, best = k, r
    out[0] = best
    return best_k


def run_metrics(t: F64, data: Mapping[str, F64]) -> dict[str, float | None]:
    """rms, max and final ||e|| and max |u| over the whole run."""
    e = data["e_norm"][: len(t), 0]
    u = data["u"][: len(t)]
    if e.size == 0:
        return {"rms_error": None, "max_error": None, "final_error": None, "max_abs_u": None}
    return {
        "rms_error": float(np.sqrt(np.mean(e * e))),
        "max_error": float(np.max(e)),
        "final_error": float(e[-1]),
        "max_abs_u": _window_extreme(t, u, None, None, largest=True)[1] if u.size else 0.0,
    }
