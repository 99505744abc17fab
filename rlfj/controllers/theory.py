"""What the theory says about a scenario's Colbaugh-Gallegos gains, checked before the run.

Sufficient conditions of the paper's theorem that the gains alone decide:

* ``gamma``: gamma >= max(1, k2/k1) (the filter gain; V in (8) is positive definite for it);
* ``robust_gain``: b_i >= max(1, (f_mi - f_0i)^2); only b_i >= 1 is checkable without f_m, so
  it is ``unverified`` before the run (``robust_bound`` checks it on the log after the run);
* ``epsilon_beta``: the error ball shrinks as beta_min grows *with* epsilon inversely
  proportional to beta_min and beta_max/beta_min fixed: epsilon and beta are chosen together.

And the sampled torque loop, which the continuous-time theorem does not cover. On the fast time
scale the link is still, the rotor is B phi_dd = u - K phi, and in the boundary layer
(|s| < epsilon) the command is u = -k (T_dot + lambda T) + ..., with T = K_hat phi and
k = b/epsilon + k_a. Its poles solve B s^2 + k K_hat s + (k K_hat lambda + K) = 0; the fastest is
about k K_hat / B. The controller holds u for one period T_c = 1/rate, so the loop that matters
is the zero-order-hold discretization x+ = (A_d - B_d k K_hat [lambda, 1]) x: it is unstable when
its spectral radius is >= 1 (roughly when the fastest pole times T_c exceeds 2).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Finding:
    """One check: ``level`` is ``ok``, ``info``, ``unverified`` (a condition the gains alone
    cannot decide; see :mod:`rlfj.controllers.robust_bound` for the one checked after the run)
    or ``warning``."""

    check: str
    level: str
    message: str
    value: float | None = None
    limit: float | None = None
    joint: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _vec(v: Any, n: int) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    return np.full(n, float(a)) if a.ndim == 0 else a


def torque_loop_radius(
    K: float, B: float, K_hat: float, k: float, lam: float, rate_hz: float
) -> float:
    """Spectral radius of the sampled (zero-order-hold) torque loop of one joint."""
    Tc = 1.0 / rate_hz
    # exact ZOH discretization of the rotor oscillator x = (deflection, rate), A = [[0, 1],
    # [-K/B, 0]], input 1/B, in closed form (omega = sqrt(K/B)); tests compare it with expm
    om = math.sqrt(K / B)
    c, sn = math.cos(om * Tc), math.sin(om * Tc)
    b0 = 2.0 * math.sin(0.5 * om * Tc) ** 2 / K  # (1 - cos) / K
    b1 = sn / (om * B)
    g = k * K_hat
    # M = Ad - Bd F with Ad = [[c, sn/om], [-om sn, c]], Bd = [b0, b1]^T, F = g [lam, 1]
    m00, m01 = c - b0 * g * lam, sn / om - b0 * g
    m10, m11 = -om * sn - b1 * g * lam, c - b1 * g
    # eigenvalues of the 2x2 M from its trace and determinant
    half_tr = 0.5 * (m00 + m11)
    det = m00 * m11 - m01 * m10
    disc = half_tr * half_tr - det
    if disc < 0.0:  # a complex pair: |lambda|^2 = det
        return math.sqrt(det)
    return abs(half_tr) + math.sqrt(disc)


def fastest_pole(K: float, B: float, K_hat: float, k: float, lam: float) -> float:
    """|fastest pole| [1/s] of the continuous torque loop B s^2 + k K_hat s + k K_hat lam + K."""
    roots = np.roots([B, k * K_hat, k * K_hat * lam + K])
    return float(np.max(np.abs(roots.real)))


def min_stable_rate(K: float, B: float, K_hat: float, k: float, lam: float) -> float:
    """The lowest controller rate [Hz] at which the sampled torque loop is stable (bisection)."""
    lo, hi = 1.0, 1e7
    if torque_loop_radius(K, B, K_hat, k, lam, hi) >= 1.0:
        return math.inf
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        if torque_loop_radius(K, B, K_hat, k, lam, mid) < 1.0:
            hi = mid
        else:
            lo = mid
    return hi


def theory_check(spec: Any, plant_params: dict[str, Any], closed_loop: Any = None) -> list[Finding]:
    """The theory's checks of ``spec`` (a ScenarioSpec, or its controller section) with the
    plant's joint parameters (``stiffness``, ``rotor_inertia`` lists; ``joint_names``
    optional): what the controller's class says (its ``theory_findings`` hook, e.g.
    :func:`colbaugh_gallegos_findings`). Controllers without such a hook get no findings.

    ``closed_loop``: the linearised sampled closed loop's verdict
    (:class:`rlfj.controllers.stability.Verdict`, or a string saying why there is none), when the
    controller's class has that analysis (``closed_loop_analysis``)."""
    from rlfj.controllers.base import controller_factory
    from rlfj.errors import ModelError

    c = getattr(spec, "controller", spec)
    ctype = getattr(c, "type", None)
    if not isinstance(ctype, str):
        return []
    try:
        cls = controller_factory(ctype)
    except ModelError:
        return []
    return list(cls.theory_findings(c, plant_params, closed_loop))


def _gamma_finding(g: Any) -> Finding:
    need = max(1.0, g.k2 / g.k1)
    ok = g.gamma >= need * (1 - 1e-12)
    return Finding(
        "gamma",
        "ok" if ok else "warning",
        f"gamma = {g.gamma:g} {'>=' if ok else '<'} max(1, k2/k1) = {need:g}"
        + ("" if ok else ": the theorem's sufficient condition does not hold"),
        float(g.gamma),
        need,
    )


def rigid_pbac_findings(c: Any) -> list[Finding]:
    """The ``gamma`` check of the adaptive law, and a warning that the theorem does not apply
    (u = T_d ignores the joint flexibility)."""
    return [
        _gamma_finding(c.gains),
        Finding(
            "torque_loop",
            "warning",
            "rigid_pbac commands u = T_d: the joint flexibility is ignored, so the theorem "
            "does not apply",
            None,
            None,
        ),
    ]


def colbaugh_gallegos_findings(
    c: Any, plant_params: Mapping[str, Any], closed_loop: Any = None
) -> list[Finding]:
    """The checks of the module docstring for a colbaugh_gallegos section ``c``. Given
    ``closed_loop``, it replaces the per-joint torque-loop checks (a rotor against a link held
    still, inside the boundary layer only) with one ``closed_loop`` finding: ``ok`` when
    stable, ``info`` for bounded chattering, ``warning`` when unstable, ``unverified`` when the
    analysis failed."""
    g = c.gains
    out: list[Finding] = [_gamma_finding(g)]
    beta = _vec(g.beta, 3)
    bmin, bmax = float(beta.min()), float(beta.max())
    K_plant = plant_params.get("stiffness")
    B_plant = plant_params.get("rotor_inertia")
    n = len(K_plant) if K_plant is not None else len(np.atleast_1d(g.b))
    b = _vec(g.b, n)
    low = [i for i in range(n) if b[i] < 1.0]
    out.append(
        Finding(
            "robust_gain",
            "unverified" if not low else "warning",
            "b_i >= 1 for every joint; the theorem also needs b_i >= (f_mi - f_0i)^2, which "
            "depends on the unknown f_m: unverified before the run (after it, f_m is estimated "
            "from the log, rlfj.controllers.robust_bound)"
            if not low
            else f"b < 1 on joint(s) {low}: the theorem asks b_i >= max(1, (f_mi - f_0i)^2)",
            float(b.min()),
            1.0,
        )
    )
    out.append(
        Finding(
            "epsilon_beta",
            "info",
            f"epsilon * beta_min = {g.epsilon * bmin:g}, beta_max/beta_min = {bmax / bmin:g}: the "
            "error ball shrinks as beta_min grows when epsilon is scaled as 1/beta_min at a fixed "
            "beta_max/beta_min (choose them together)",
            g.epsilon * bmin,
            None,
        )
    )
    if closed_loop is not None:
        out.append(_closed_loop_finding(closed_loop))
        return out
    if K_plant is None or B_plant is None:
        return out
    names = plant_params.get("joint_names") or [str(i) for i in range(n)]
    k_hat = _vec(1.0 if c.nominal_stiffness is None else c.nominal_stiffness, n)
    k_eff = b / g.epsilon + g.ka
    for i in range(n):
        K, B = float(K_plant[i]), float(B_plant[i])
        p = fastest_pole(K, B, float(k_hat[i]), float(k_eff[i]), g.lambda_)
        rho = torque_loop_radius(K, B, float(k_hat[i]), float(k_eff[i]), g.lambda_, c.rate)
        f_min = min_stable_rate(K, B, float(k_hat[i]), float(k_eff[i]), g.lambda_)
        pT = p / c.rate
        if rho >= 1.0:
            out.append(
                Finding(
                    "torque_loop",
                    "warning",
                    f"joint {names[i]}: the sampled torque loop is unstable at {c.rate:g} Hz "
                    f"(fastest pole {p:.4g} 1/s, pole x period = {pT:.3g}, spectral radius "
                    f"{rho:.3g}); it needs a controller rate above {f_min:.4g} Hz or a smaller "
                    f"(b/epsilon + ka) K_hat / B",
                    rho,
                    1.0,
                    names[i],
                )
            )
        else:
            out.append(
                Finding(
                    "torque_loop",
                    "ok",
                    f"joint {names[i]}: sampled torque loop stable at {c.rate:g} Hz (fastest pole "
                    f"{p:.4g} 1/s, spectral radius {rho:.3g}; stable above {f_min:.4g} Hz)",
                    rho,
                    1.0,
                    names[i],
                )
            )
    return out


def _closed_loop_finding(verdict: Any) -> Finding:
    """The ``closed_loop`` finding of a :class:`rlfj.controllers.stability.Verdict` (or of the
    reason,
    a string, why the analysis could not run)."""
    if isinstance(verdict, str):
        return Finding("closed_loop", "unverified", verdict)
    level = {"stable": "ok", "chattering": "info", "unstable": "warning"}[verdict.level]
    return Finding("closed_loop", level, verdict.message(), float(verdict.rho), 1.0)
