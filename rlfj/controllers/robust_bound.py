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
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged run's last samples
        fm = estimate_f_m(t, s, u, vec(rotor_inertia), vec(k_hat))
        dev_sq = (fm - f_0v) ** 2
    t_start = np.asarray(t, dtype=float)[:-1]
    ok_rows = np.isfinite(dev_sq).all(axis=1)
    fm, dev_sq, t_start = fm[ok_rows], dev_sq[ok_rows], t_start[ok_rows]
    if len(fm) == 0:
        raise ValueError("no finite control period to estimate f_m from")
    need = np.maximum(1.0, dev_sq)
    fails = need > bv
    worst = dev_sq.argmax(axis=0)
    period = float(np.median(np.diff(np.asarray(t, dtype=float)))) if len(t) > 1 else 0.0
    held_after = np.zeros(n)
    for i in range(n):
        idx = np.flatnonzero(fails[:, i])
        if idx.size:
            last = int(idx[-1])
            held_after[i] = math.nan if last == len(fm) - 1 else float(t_start[last]) + period
    return RobustBound(
        joint_names=tuple(joint_names),
        b=bv,
        f_0=f_0v,
        f_m_min=fm.min(axis=0),
        f_m_max=fm.max(axis=0),
        dev_sq_max=dev_sq.max(axis=0),
        worst_time=t_start[worst],
        held=np.asarray(~fails.any(axis=0), dtype=bool),
        held_after=held_after,
        samples=len(fm),
        t_end=float(t_start[-1]) + period,
    )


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
