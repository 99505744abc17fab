"""After the run: the torque-loop uncertainty f_m of the paper's proof, estimated from the log,
and whether the robust gain b dominated it (b_i >= max(1, (f_mi - f_0i)^2)).

The proof of Colbaugh & Gallegos writes the actuator dynamics (3b) as

    J_m s_dot = f_m(theta, theta_dot, phi, phi_dot) - u                              (6)

and asks for b_i >= max[1, (f_mi - f_0i)^2] (below (9)), so that the robust term
b sat(s / epsilon) of (4) dominates the unknown f_m - f_0. In rlfj's model the rotor is
B phi_dd + tau_J = u and the controller measures T = K_hat (phi - theta), so with
s = E_dot + lambda E, E = T_d - T:

    (B / K_hat) s_dot = (B / K_hat)(T_d_dd + lambda E_dot) + B theta_dd + tau_J - u,

i.e. J_m = B / K_hat (K_hat = 1 without ``nominal_stiffness``) and

    f_m = (B / K_hat)(T_d_dd + lambda E_dot) + B theta_dd + tau_J.

f_m needs accelerations, which nothing measures; but the command u is held over each control
period [t_k, t_k+1), so integrating (6) over it gives the period's mean of f_m from two logged
signals, with no differentiation of anything but s:

    f_m[k] = J_m (s[k+1] - s[k]) / (t_k+1 - t_k) + u[k].

u is what the actuator applied (after command faults), so a motor-side disturbance shows up in
f_m as the uncertainty it is; with measurement faults s is the controller's own (noisy) s, and
the estimate carries the noise divided by the period. B is the plant's rotor inertia, which the
controller does not know: this is an analysis of the run, not something the controller could do.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rlfj._accel.jit import kernel, prefetch_ahead
from rlfj.controllers.theory import Finding

F64 = NDArray[np.float64]


def estimate_f_m(t: F64, s: F64, u: F64, rotor_inertia: F64, k_hat: F64) -> F64:
    """The mean of f_m over each control period [t_k, t_k+1): J_m (s[k+1] - s[k]) / dt_k + u[k],
    J_m = B / K_hat. ``t`` (N,), ``s`` and ``u`` (N, n); returns (N - 1, n)."""
    t = np.asarray(t, dtype=float)
    s = np.asarray(s, dtype=float)
    u = np.asarray(u, dtype=float)
    j_m = np.asarray(rotor_inertia, dtype=float) / np.asarray(k_hat, dtype=float)
    dt = np.diff(t)[:, None]
    return j_m * np.diff(s, axis=0) / dt + u[:-1]


@dataclass(frozen=True)
class RobustBound:
    """The post-run check of b_i >= max(1, (f_mi - f_0i)^2), per joint.

    ``dev_sq_max`` is max_k (f_m[k] - f_0)^2 over the run, at ``worst_time``; ``held`` says
    whether b_i >= max(1, (f_m[k] - f_0i)^2) at every period; ``held_after`` is the start of the
    last period at which it failed plus one period (the time from which on it held; 0 when it
    always held, nan when it failed at the last period); ``f_m_min``/``f_m_max`` bound f_m."""

    joint_names: tuple[str, ...]
    b: F64
    f_0: F64
    f_m_min: F64
    f_m_max: F64
    dev_sq_max: F64
    worst_time: F64
    held: NDArray[np.bool_]
    held_after: F64
    samples: int
    t_end: float

    def findings(self) -> list[Finding]:
        """One ``robust_gain`` finding per joint: ``ok`` when the condition held throughout,
        ``warning`` otherwise; value b_i, limit max(1, max (f_m - f_0)^2)."""
        out = []
        for i, name in enumerate(self.joint_names):
            need = max(1.0, float(self.dev_sq_max[i]))
            b = float(self.b[i])
            est = (
                f"joint {name}: f_m estimated from the log over {self.samples} control periods "
                f"up to t = {self.t_end:.4g} s lies in [{self.f_m_min[i]:.4g}, "
                f"{self.f_m_max[i]:.4g}] N m; max (f_m - f_0)^2 = {self.dev_sq_max[i]:.4g} at "
                f"t = {self.worst_time[i]:.4g} s (f_0 = {self.f_0[i]:g})"
            )
            if self.held[i]:
                msg = f"{est}: b = {b:g} >= max(1, (f_m - f_0)^2) held throughout"
            else:
                after = float(self.held_after[i])
                when = (
                    f"it held from t = {after:.4g} s on"
                    if math.isfinite(after)
                    else "it failed up to the end"
                )
                msg = (
                    f"{est}: b = {b:g} < {need:.4g}, the theorem's b >= max(1, (f_m - f_0)^2) "
                    f"did not hold ({when}); b >= {need:.4g} would"
                )
            out.append(
                Finding("robust_gain", "ok" if self.held[i] else "warning", msg, b, need, name)
            )
        return out


def robust_bound(
    t: F64,
    s: F64,
    u: F64,
    *,
    rotor_inertia: Sequence[float] | F64,
    k_hat: float | Sequence[float] | F64,
    f_0: float | Sequence[float] | F64,
    b: float | Sequence[float] | F64,
    joint_names: Sequence[str],
) -> RobustBound:
    """Estimate f_m from a run's ``t``, ``s`` and ``u`` (:func:`estimate_f_m`) and check
    b_i >= max(1, (f_mi - f_0i)^2) at every control period. Periods whose (f_m - f_0)^2 is not
    finite (a diverged run's last samples) are left out."""
    n = len(joint_names)

    def vec(v: Any) -> F64:
        a = np.asarray(v, dtype=float)
        return np.full(n, float(a)) if a.ndim == 0 else a

    f_0v, bv = vec(f_0), vec(b)
    t = np.ascontiguousarray(t, dtype=float)
    s = np.asarray(s, dtype=float)
    u = np.asarray(u, dtype=float)
    j_m = vec(rotor_inertia) / vec(k_hat)
    stats = np.zeros((_N_STATS, n))
    rows = np.zeros(2, dtype=np.int64)
    ok = np.empty(max(len(t) - 1, 0), dtype=np.bool_)
    _bound_pass(t, s, u, j_m, f_0v, bv, ok, stats, rows)
    samples, last_row = int(rows[0]), int(rows[1])
    if samples == 0:
        raise ValueError("no finite control period to estimate f_m from")
    period = median_step(t) if len(t) > 1 else 0.0
    fm_min, fm_max, dev_max, worst_t, fail_row, fail_t = stats
    if not (fm_min.all() and fm_max.all()):  # a zero: which of 0.0 and -0.0 is numpy's
        with np.errstate(over="ignore", invalid="ignore"):
            fm = estimate_f_m(t, s, u, vec(rotor_inertia), vec(k_hat))
        if samples < len(fm):  # (ok is filled only then)
            fm = fm[ok]
        fm_min, fm_max = fm.min(axis=0), fm.max(axis=0)
    held = fail_row < 0
    held_after = np.where(held, 0.0, fail_t + period)
    held_after[fail_row == last_row] = math.nan
    return RobustBound(
        joint_names=tuple(joint_names),
        b=bv,
        f_0=f_0v,
        f_m_min=fm_min,
        f_m_max=fm_max,
        dev_sq_max=dev_max,
        worst_time=worst_t,
        held=np.asarray(held, dtype=bool),
        held_after=held_after,
        samples=samples,
        t_end=float(t[last_row]) + period,
    )


def median_step(t: F64) -> float:
    """np.median(np.diff(t)), the same number: a log's steps take a few values (a control
    period and its roundings), so their median is read from a table of those values and their
    counts, without the array of steps; np.median itself when they take more than
    :data:`MEDIAN_VALUES` values or are not all finite."""
    t = np.ascontiguousarray(t, dtype=float)
    values = np.zeros(MEDIAN_VALUES)
    counts = np.zeros(MEDIAN_VALUES, dtype=np.int64)
    m = _median_step(t, values, counts)
    return float(np.median(np.diff(t))) if math.isnan(m) else m


#: the distinct steps :func:`median_step` tabulates before it leaves the median to numpy
MEDIAN_VALUES = 32


@kernel
def _median_step(t, values, counts):  # pragma: no cover - compiled
    """The median of t's steps from a table of their distinct values (``values``, ``counts``:
    scratch); NaN when they take more values than the table holds or one is not finite. As
    np.median: the middle step of the sorted steps, or the mean (a + b) / 2 of the two
    middle ones."""
    m = t.shape[0] - 1
    used = 0
    for k in range(m):
        d = t[k + 1] - t[k]
        if not math.isfinite(d):
            return math.nan
        j = 0
        while j < used and values[j] != d:
            j += 1
        if j == used:
            if used == values.shape[0]:
                return math.nan
            values[used] = d
            counts[used] = 0
            used += 1
        counts[j] += 1
    # sort the table (insertion: a handful of values)
    for i in range(1, used):
        v, c = values[i], counts[i]
        j = i - 1
        while j >= 0 and values[j] > v:
            values[j + 1] = values[j]
            counts[j + 1] = counts[j]
            j -= 1
        values[j + 1] = v
        counts[j + 1] = c
    hi = m // 2  # the middle order statistic (the upper of the two for even m)
    seen = 0
    a = b = 0.0
    for i in range(used):
        if seen <= hi - 1 < seen + counts[i]:
            a = values[i]
        if seen <= hi < seen + counts[i]:
            b = values[i]
        seen += counts[i]
    if m % 2 == 1:
        return b
    return (a + b) / 2.0


#: the rows of :func:`_bound_pass`'s ``stats``: min and max of f_m, max of (f_m - f_0)^2 and its
#: period's start, the last failing period's row (-1: none) and start
_N_STATS = 6


@kernel(error_model="numpy")  # a division by zero gives inf or nan, as in numpy
def _bound_pass(t, s, u, j_m, f_0, b, ok, stats, rows):  # pragma: no cover - compiled
    """One pass over the log for :func:`robust_bound`: per period k and joint, f_m = J_m
    (s[k+1] - s[k]) / (t[k+1] - t[k]) + u[k] (the arithmetic of :func:`estimate_f_m`, in its
    order) and (f_m - f_0)^2; a period any of whose (f_m - f_0)^2 is not finite is left out
    (``ok``, N - 1, scratch: only filled when there is one). Into ``stats``
    (:data:`_N_STATS` x n) the statistics of the periods kept (the first of equal maxima, as
    argmax), into ``rows`` their number and the last one's row."""
    m = t.shape[0] - 1
    # every period finite (a run that did not diverge): one pass
    if _joint_stats(t, s, u, j_m, f_0, b, ok, False, stats):
        rows[0] = m
        rows[1] = m - 1
        return
    n = s.shape[1]
    for k in range(m):
        ok[k] = True
    for k in range(m):
        prefetch_ahead(s, k + 1)
        prefetch_ahead(u, k)
        for i in range(n):
            d = j_m[i] * (s[k + 1, i] - s[k, i]) / (t[k + 1] - t[k]) + u[k, i] - f_0[i]
            if not math.isfinite(d * d):
                ok[k] = False
    count = 0
    last = -1
    for k in range(m):
        if ok[k]:
            count += 1
            last = k
    rows[0] = count
    rows[1] = last
    if count == 0:
        return
    _joint_stats(t, s, u, j_m, f_0, b, ok, True, stats)


@kernel(error_model="numpy")
def _joint_stats(t, s, u, j_m, f_0, b, ok, masked, stats):  # pragma: no cover - compiled
    """Each joint's column of :func:`_bound_pass`'s ``stats`` over the periods with ``ok``
    (or, not ``masked``, over all of them: False at the first whose (f_m - f_0)^2 is not
    finite, for any joint). One pass over the periods, the joints side by side (a period's
    row of the log is read once); each joint's statistics take its periods in order, as a
    pass per joint would."""
    n = s.shape[1]
    # rows of stats while the pass runs: min, max of f_m, max deviation, its time, the last
    # failing row and its time (row 4 -1 while none); "first" kept apart
    first = True
    for i in range(n):
        stats[4, i] = -1.0
        stats[5, i] = 0.0
    for k in range(t.shape[0] - 1):
        if masked and not ok[k]:
            continue
        prefetch_ahead(s, k + 1)
        prefetch_ahead(u, k)
        dtk = t[k + 1] - t[k]
        tk = t[k]
        for i in range(n):
            fm = j_m[i] * (s[k + 1, i] - s[k, i]) / dtk + u[k, i]
            d = fm - f_0[i]
            dev = d * d
            if not masked and not math.isfinite(dev):
                return False
            if first:
                stats[0, i] = fm
                stats[1, i] = fm
                stats[2, i] = dev
                stats[3, i] = tk
            else:
                if fm < stats[0, i]:
                    stats[0, i] = fm
                if fm > stats[1, i]:
                    stats[1, i] = fm
                if dev > stats[2, i]:
                    stats[2, i] = dev
                    stats[3, i] = tk
            if (dev if dev > 1.0 else 1.0) > b[i]:
                stats[4, i] = k
                stats[5, i] = tk
        first = False
    if first:  # (no period: as the pass per joint left them)
        for i in range(n):
            for r in range(4):
                stats[r, i] = 0.0
    return True


def after_run_findings(
    findings: list[dict[str, Any]],
    spec: Any,
    plant_params: Mapping[str, Any],
    t: F64,
    signals: Mapping[str, F64],
) -> list[dict[str, Any]]:
    """``findings`` (theory_check's, as dicts) with the pre-run ``robust_gain`` finding replaced
    by the post-run check of :func:`robust_bound`, for the paper's controller (``spec``, a
    ScenarioSpec or its colbaugh_gallegos section: the hook ``after_run_findings`` of
    :class:`rlfj.controllers.colbaugh_gallegos.ColbaughGallegos`) when the log holds s and u
    over at least two control periods; otherwise ``findings`` unchanged."""
    c = getattr(spec, "controller", spec)
    if "s" not in signals or len(t) < 2:
        return findings
    names = list(plant_params.get("joint_names") or [])
    g = c.gains
    try:
        rb = robust_bound(
            t,
            signals["s"],
            signals["u"],
            rotor_inertia=plant_params["rotor_inertia"],
            k_hat=1.0 if c.nominal_stiffness is None else c.nominal_stiffness,
            f_0=g.f0,
            b=g.b,
            joint_names=names or [str(i) for i in range(signals["u"].shape[1])],
        )
    except ValueError:
        return findings
    new = [f.to_dict() for f in rb.findings()]
    out: list[dict[str, Any]] = []
    placed = False
    for f in findings:
        if f.get("check") == "robust_gain":
            if not placed:
                out += new
                placed = True
            continue
        out.append(f)
    return out if placed else out + new
