"""Identify each joint's stiffness K, damping D and rotor inertia B from a recorded log.

The rotor equation of Spong's model, per joint (θ the motor position, q the link position,
u the motor torque; the paper's eq. (3) unscaled)::

    B θ̈ + D (θ̇ − q̇) + K (θ − q) [+ b_v θ̇ + f_c sgn θ̇] = u                          (R)

is linear in (B, D, K [, b_v, f_c]) and holds joint by joint, so each joint is one least-squares
problem. With a measured joint torque τ_J the spring law::

    τ_J = K (θ − q) + D (θ̇ − q̇)                                                     (S)

gives K and D on its own, and (R) then gives B (and the friction) from u − τ_J.

**The filter.** Every column and the left-hand side are passed through the same zero-phase
low-pass filter L, |H(f)|² = 1 / (1 + (f / f_c)^8) (the response of a 4th-order Butterworth run
forward and backward), applied in the frequency domain to the mirror-extended signal of each
contiguous stretch of the grid; derivatives are i 2π f in the same transform. Because L is linear
and time invariant, L applied to both sides keeps (R) exact (L[θ̈] = (L[θ])¨), so f_c only sets how
much sensor noise is let in, never a bias (by default f_c is twice the band that holds 99 % of
the power of the joint's u, within [f_s/100, f_s/8]). The first and last ``3 / f_c`` s of each
stretch (the filter's edge transient) are dropped. The Coulomb column is L[sgn(L[θ̇])].

**The intervals.** The filtered residual is coloured, so the covariance of the estimate is
Newey-West's (Bartlett weights, ``10 f_s / f_c`` lags): V = (XᵀX)⁻¹ S (XᵀX)⁻¹, checked against a
delete-one-block jackknife over 10 contiguous blocks (which also sees model errors coherent with
the regressors over longer stretches); a 95 % interval is value ± max(1.96 √V_ii,
t₀.₉₇₅,₉ √J_ii). The condition number is that of X with each column scaled to unit norm.

**Refusal.** A joint is refused when the condition number exceeds ``condition_limit``, or when a
parameter's 95 % half-width exceeds its value (for D: exceeds the larger of |D| and 10 % of the
rotor's critical damping 2 √(K B); a D whose interval holds 0 is written as its value clipped at
0). The message names the joint, the parameter and the excitation that is missing.
"""

from __future__ import annotations

import html
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from rlfj.errors import RlfjError, UsageError
from rlfj.model.filters import lowpass_derivatives
from rlfj.outputs.recorded import LogMap, RecordedLog, RecordedLogError, read_recorded

F64 = NDArray[np.float64]
Z95 = 1.959963984540054
JACK_BLOCKS = 10
T_JACK = 2.2621571627409915  # t_{0.975} with JACK_BLOCKS - 1 degrees of freedom
PARAMS = ("rotor_inertia", "damping", "stiffness", "motor_viscous", "motor_coulomb")
SYMBOLS = {
    "rotor_inertia": "B",
    "damping": "D",
    "stiffness": "K",
    "motor_viscous": "b_v",
    "motor_coulomb": "f_c",
}
UNITS = {
    "rotor_inertia": "kg m^2",
    "damping": "N m s/rad",
    "stiffness": "N m/rad",
    "motor_viscous": "N m s/rad",
    "motor_coulomb": "N m",
}
#: what each parameter needs from the log, in the refusal's words
NEEDS = {
    "stiffness": "spring deflection θ − q that is not in step with the motor's acceleration "
    "(excite around the joint's resonance √(K (1/B + 1/M))/2π, or load the link)",
    "rotor_inertia": "motor acceleration θ̈ (excite at higher frequencies, nearer the resonance)",
    "damping": "deflection rate θ̇ − q̇ (excite around the joint's resonance, for longer)",
    "motor_viscous": "motor velocity θ̇ at several speeds in both directions",
    "motor_coulomb": "motor velocity reversals at low speed",
}
FRICTION = {
    "none": (),
    "viscous": ("motor_viscous",),
    "coulomb": ("motor_coulomb",),
    "both": ("motor_viscous", "motor_coulomb"),
}


class IdentificationRefused(RlfjError):
    """The log does not excite a parameter: ``joint``, ``parameter`` and what is missing."""

    def __init__(self, message: str, joint: str, parameter: str):
        super().__init__(message)
        self.joint, self.parameter = joint, parameter


@dataclass(frozen=True)
class IdentifyOptions:
    """``cutoff_hz``: f_c of the filter L (default: per joint, :func:`joint_cutoff`);
    ``friction``: the optional rotor friction regressors (none, viscous, coulomb, both);
    ``condition_limit``: the largest scaled condition number accepted; ``coulomb_velocity``:
    the speed [rad/s] below which sgn θ̇ is taken as θ̇ / v (a smooth sign)."""

    cutoff_hz: float | None = None
    friction: str = "none"
    condition_limit: float = 1.0e3
    coulomb_velocity: float = 1.0e-3
    trim_periods: float = 3.0
    nw_lag_periods: float = 10.0
    band_factor: float = 2.0

    def __post_init__(self) -> None:
        if self.friction not in FRICTION:
            raise UsageError(
                f"'{self.friction}' is not one of {', '.join(FRICTION)}", option="friction"
            )
        if self.cutoff_hz is not None and not self.cutoff_hz > 0:
            raise UsageError("must be positive", option="cutoff_hz")


@dataclass(frozen=True)
class Estimate:
    value: float
    low: float  # 95 % interval
    high: float
    std: float

    def to_json(self) -> dict[str, Any]:
        return {"value": self.value, "ci95": [self.low, self.high], "std": self.std}


@dataclass
class JointFit:
    """One joint's identification. ``residual_rms`` is that of the filtered equation [N m],
    ``residual_rel`` its ratio to the rms of the filtered left-hand side."""

    joint: str
    method: str  # "rotor equation" or "spring law + rotor equation"
    params: dict[str, Estimate]
    residual_rms: float
    residual_rel: float
    condition: float
    samples: int
    refusals: list[str] = field(default_factory=list)
    refused_params: list[str] = field(default_factory=list)
    condition_spring: float | None = None
    cutoff_hz: float = 0.0

    @property
    def accepted(self) -> bool:
        return not self.refusals

    def critical_damping(self) -> float:
        """2 √(K B): the rotor's critical damping against a clamped link."""
        K, B = self.params["stiffness"].value, self.params["rotor_inertia"].value
        return 2.0 * math.sqrt(max(K, 0.0) * max(B, 0.0))

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "method": self.method,
            "accepted": self.accepted,
            **{k: v.to_json() for k, v in self.params.items()},
            "residual_rms": self.residual_rms,
            "residual_rel": self.residual_rel,
            "condition_number": self.condition,
            "samples": self.samples,
            "cutoff_hz": self.cutoff_hz,
            "damping_ratio": self.params["damping"].value / self.critical_damping()
            if self.critical_damping() > 0
            else None,
            "refusals": self.refusals,
        }
        if self.condition_spring is not None:
            d["condition_number_spring"] = self.condition_spring
        return d


@dataclass
class Identification:
    """Every joint's fit, the filter and the log's alignment steps."""

    log: RecordedLog
    options: IdentifyOptions
    cutoff_hz: float
    joints: dict[str, JointFit]
    filter_words: str
    prediction: dict[str, tuple[F64, F64, F64]] = field(default_factory=dict)  # t, θ, θ̂

    @property
    def accepted(self) -> bool:
        return all(f.accepted for f in self.joints.values())

    def refusals(self) -> list[str]:
        return [r for f in self.joints.values() for r in f.refusals]

    def to_json(self) -> dict[str, Any]:
        return {
            "log": str(self.log.path),
            "format": self.log.format,
            "accepted": self.accepted,
            "equation": "B θ̈ + D (θ̇ − q̇) + K (θ − q) [+ b_v θ̇ + f_c sgn θ̇] = u",
            "filter": self.filter_words,
            "cutoff_hz": self.cutoff_hz,
            "friction": self.options.friction,
            "condition_limit": self.options.condition_limit,
            "rate_hz": self.log.rate_hz,
            "alignment": list(self.log.steps),
            "joints": {j: f.to_json() for j, f in self.joints.items()},
            "refusals": self.refusals(),
        }


# --------------------------------------------------------------------------- the filter


def _segments(valid: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, stop) of each run of True."""
    v = np.concatenate([[False], valid, [False]]).astype(np.int8)
    d = np.diff(v)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


# --------------------------------------------------------------------------- least squares


@dataclass(frozen=True)
class _Fit:
    beta: F64
    cov: F64
    resid: F64
    y: F64
    cond: F64 | float
    vmin: F64  # the right singular vector of the smallest singular value (scaled columns)


def _newey_west(X: F64, e: F64, lags: int, seg_ids: NDArray[np.int64]) -> F64:
    """Σ_l w_l Σ_t x_t e_t e_{t-l} x_{t-l}ᵀ (+ transpose), Bartlett w_l = 1 − l/(L+1), lags
    taken within one stretch only."""
    g = X * e[:, None]
    S = g.T @ g
    for lag in range(1, lags + 1):
        same = seg_ids[lag:] == seg_ids[:-lag]
        G = g[lag:][same].T @ g[:-lag][same]
        S += (1.0 - lag / (lags + 1.0)) * (G + G.T)
    return S


def _lstsq(X: F64, y: F64, lags: int, seg_ids: NDArray[np.int64]) -> _Fit:
    scale = np.linalg.norm(X, axis=0)
    scale[scale == 0] = 1.0
    Xs = X / scale
    _, s, vt = np.linalg.svd(Xs, full_matrices=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    e = y - X @ beta
    XtX_inv = np.linalg.pinv(X.T @ X)
    cov = XtX_inv @ _newey_west(X, e, lags, seg_ids) @ XtX_inv
    # the delete-one-block jackknife over JACK_BLOCKS contiguous blocks: it also sees errors
    # that are coherent with the regressors over stretches longer than the lags
    edges = np.linspace(0, len(y), JACK_BLOCKS + 1).astype(int)
    A = [X[a:b].T @ X[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True)]
    r = [X[a:b].T @ y[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True)]
    SA, Sr = sum(A), sum(r)
    jack = np.array([np.linalg.lstsq(SA - A[b], Sr - r[b], rcond=None)[0] for b in range(len(A))])
    m = len(A)
    cov_jack = (m - 1) / m * (jack - jack.mean(axis=0)).T @ (jack - jack.mean(axis=0))
    # the interval is the wider of the two: 1.96 σ_NW and t_{0.975, m-1} σ_jack, as one σ
    scale = (T_JACK / Z95) ** 2
    var = np.maximum(np.diag(cov), scale * np.diag(cov_jack))
    d = np.sqrt(np.maximum(var, 0) / np.maximum(np.diag(cov), 1e-300))
    cov = cov * np.outer(d, d)
    return _Fit(np.asarray(beta, dtype=np.float64), cov, e, y, cond, vt[-1])


def _estimates(names: Sequence[str], fit: _Fit) -> dict[str, Estimate]:
    out = {}
    for i, name in enumerate(names):
        sd = float(math.sqrt(max(fit.cov[i, i], 0.0)))
        v = float(fit.beta[i])
        out[name] = Estimate(v, v - Z95 * sd, v + Z95 * sd, sd)
    return out


def _columns(
    log: RecordedLog, j: int, fs: float, fc: float, opts: IdentifyOptions
) -> dict[str, Any]:
    """The filtered regressors and left-hand sides of one joint, stretch by stretch."""
    trim = int(math.ceil(opts.trim_periods * fs / fc))
    rows: dict[str, list[F64]] = {}
    seg_ids: list[NDArray[np.int64]] = []
    has_tau = log.has("joint_torque")
    has_u = log.has("torque")
    for k, (a, b) in enumerate(_segments(log.valid)):
        if b - a <= 2 * trim + 10:
            continue
        th = log.signals["motor"][a:b, j]
        q = log.signals["link"][a:b, j]
        sig = [th, th - q]
        if has_u:
            sig.append(log.signals["torque"][a:b, j])
        if has_tau:
            sig.append(log.signals["joint_torque"][a:b, j])
        Xraw = np.column_stack(sig)
        f0, f1, f2 = lowpass_derivatives(Xraw, fs, fc, (0, 1, 2))
        cols = {
            "rotor_inertia": f2[:, 0],
            "damping": f1[:, 1],
            "stiffness": f0[:, 1],
            "motor_viscous": f1[:, 0],
        }
        v = opts.coulomb_velocity
        sgn = np.clip(f1[:, 0] / v, -1.0, 1.0)
        cols["motor_coulomb"] = lowpass_derivatives(sgn, fs, fc, (0,))[0]
        c = 2
        if has_u:
            cols["u"] = f0[:, c]
            c += 1
        if has_tau:
            cols["tau_J"] = f0[:, c]
        cols["t"] = log.t[a:b]
        cols["theta"] = th
        cols["q"] = q
        for name, col in cols.items():
            rows.setdefault(name, []).append(col[trim : len(col) - trim])
        seg_ids.append(np.full(b - a - 2 * trim, k, dtype=np.int64))
    if not seg_ids:
        raise RecordedLogError(
            f"{log.path}: no stretch of the log is longer than twice the filter's edge "
            f"({trim} samples at f_c = {fc:g} Hz): the log is too short"
        )
    out: dict[str, Any] = {k: np.concatenate(v) for k, v in rows.items()}
    out["seg"] = np.concatenate(seg_ids)
    out["trim"] = trim
    return out


def _missing(joint: str, params: Sequence[str], why: str) -> str:
    what = "; ".join(f"{p} ({SYMBOLS[p]}) needs {NEEDS[p]}" for p in params)
    return f"joint '{joint}': {why}: {what}"


def excitation_band(log: RecordedLog, joint: str, share: float = 0.99) -> float:
    """The frequency [Hz] below which ``share`` of the power of the joint's torque u (its mean
    removed) lies, on the longest stretch of the log."""
    j = log.joints.index(joint)
    a, b = max(_segments(log.valid), key=lambda s: s[1] - s[0])
    u = log.signals["torque"][a:b, j]
    u = u - u.mean()
    P = np.abs(np.fft.rfft(u * np.hanning(len(u)))) ** 2
    f = np.fft.rfftfreq(len(u), d=1.0 / log.rate_hz)
    c = np.cumsum(P)
    if c[-1] <= 0:
        return 0.0
    return float(f[min(int(np.searchsorted(c, share * c[-1])), len(f) - 1)])


def joint_cutoff(log: RecordedLog, joint: str, opts: IdentifyOptions) -> float:
    """f_c of one joint: ``cutoff_hz`` when given, else twice the band that holds 99 % of the
    power of u (:func:`excitation_band`), within [f_s/100, f_s/8]: the filter lets in the
    excitation and as little encoder noise (which grows as f_c^5 in θ̈) as it can."""
    fs = log.rate_hz
    if opts.cutoff_hz is not None:
        return float(opts.cutoff_hz)
    return float(np.clip(opts.band_factor * excitation_band(log, joint), fs / 100.0, fs / 8.0))


def fit_joint(
    log: RecordedLog, joint: str, fs: float, fc: float, opts: IdentifyOptions
) -> JointFit:
    """The least-squares fit of (R) (and (S) with τ_J) for one joint (see the module docstring)."""
    j = log.joints.index(joint)
    cols = _columns(log, j, fs, fc, opts)
    lags = int(math.ceil(opts.nw_lag_periods * fs / fc))
    friction = FRICTION[opts.friction]
    refusals: list[str] = []
    refused: list[str] = []
    cond_spring = None
    if log.has("joint_torque"):
        names_s = ("damping", "stiffness")
        Xs = np.column_stack([cols[n] for n in names_s])
        fs_fit = _lstsq(Xs, cols["tau_J"], lags, cols["seg"])
        params = _estimates(names_s, fs_fit)
        cond_spring = float(fs_fit.cond)
        names_r = ("rotor_inertia", *friction)
        if log.has("torque"):
            Xr = np.column_stack([cols[n] for n in names_r])
            fr = _lstsq(Xr, cols["u"] - cols["tau_J"], lags, cols["seg"])
            params = {**_estimates(names_r, fr), **params}
            resid, y, cond = fr.resid, fr.y, float(max(fr.cond, fs_fit.cond))
            method = "spring law (S) for K, D; rotor equation (R) for B"
        else:
            raise RecordedLogError(
                f"{log.path}: joint '{joint}': B needs the motor torque u (map key 'torque')"
            )
        fits = [(names_s, fs_fit), (names_r, fr)]
    else:
        names = ("rotor_inertia", "damping", "stiffness", *friction)
        X = np.column_stack([cols[n] for n in names])
        f = _lstsq(X, cols["u"], lags, cols["seg"])
        params = _estimates(names, f)
        resid, y, cond = f.resid, f.y, float(f.cond)
        method = "rotor equation (R)"
        fits = [(names, f)]
    for names, fit in fits:
        if fit.cond > opts.condition_limit:
            w = np.abs(fit.vmin)
            involved = [names[i] for i in np.argsort(-w) if w[i] > 0.3] or [
                names[int(np.argmax(w))]
            ]
            refusals.append(
                _missing(
                    joint,
                    involved,
                    f"{' and '.join(involved)} cannot be told apart (condition number "
                    f"{fit.cond:.3g} > {opts.condition_limit:g})",
                )
            )
            refused += [p for p in involved if p not in refused]
    K, B = params["stiffness"].value, params["rotor_inertia"].value
    Dc = 2.0 * math.sqrt(max(K, 0.0) * max(B, 0.0))
    for p, e in params.items():
        half = 0.5 * (e.high - e.low)
        if p in ("stiffness", "rotor_inertia"):
            bad = not e.value > 0 or half > e.value
            scale_words = f"its value {e.value:.4g}"
        elif p in ("damping", "motor_viscous"):
            bound = max(abs(e.value), 0.1 * Dc)
            bad = half > bound
            scale_words = f"the larger of |{SYMBOLS[p]}| and 10 % of critical damping ({bound:.4g})"
        else:
            bound = max(abs(e.value), 0.05 * float(np.sqrt(np.mean(y**2))))
            bad = half > bound
            scale_words = f"the larger of |f_c| and 5 % of the rms torque ({bound:.4g})"
        if bad and p not in refused:
            refused.append(p)
            refusals.append(
                _missing(
                    joint,
                    [p],
                    f"the 95 % interval of {p} ({SYMBOLS[p]} = {e.value:.4g} ± {half:.3g} "
                    f"{UNITS[p]}) is wider than {scale_words}",
                )
            )
    rms_y = float(np.sqrt(np.mean(y**2)))
    return JointFit(
        joint,
        method,
        params,
        float(np.sqrt(np.mean(resid**2))),
        float(np.sqrt(np.mean(resid**2)) / rms_y) if rms_y > 0 else math.inf,
        cond,
        int(len(y)),
        refusals,
        refused,
        cond_spring,
        fc,
    )


def predict_motor(log: RecordedLog, joint: str, fit: JointFit) -> tuple[F64, F64, F64]:
    """(t, θ measured, θ predicted): (R) integrated with the identified values, driven by the
    measured u and q (trapezoidal velocity, semi-implicit Euler on the log's grid), from the
    measured θ and its rate at the first valid sample."""
    j = log.joints.index(joint)
    t = log.t
    th, q = log.signals["motor"][:, j], log.signals["link"][:, j]
    u = log.signals["torque"][:, j] if log.has("torque") else np.zeros_like(th)
    p = {k: v.value for k, v in fit.params.items()}
    B, D, K = p["rotor_inertia"], max(p["damping"], 0.0), p["stiffness"]
    bv, fcou = p.get("motor_viscous", 0.0), p.get("motor_coulomb", 0.0)
    dt = 1.0 / log.rate_hz
    qd = np.gradient(q, dt)
    pred = np.empty_like(th)
    x, v = th[0], (th[1] - th[0]) / dt
    # sub-steps keep the explicit step stable at the spring-rotor frequency √(K/B)
    sub = max(1, int(math.ceil(dt * math.sqrt(max(K, 0.0) / max(B, 1e-12)) / 0.2)))
    h = dt / sub
    for k in range(len(th)):
        pred[k] = x
        if k + 1 == len(th):
            break
        for s in range(sub):
            a = s / sub
            qq = q[k] + a * (q[k + 1] - q[k])
            qqd = qd[k] + a * (qd[k + 1] - qd[k])
            uu = u[k] + a * (u[k + 1] - u[k])
            acc = (uu - K * (x - qq) - D * (v - qqd) - bv * v - fcou * np.clip(v / 1e-3, -1, 1)) / B
            v += h * acc
            x += h * v
    return t, th, pred


def identify_log(log: RecordedLog, options: IdentifyOptions | None = None) -> Identification:
    """Identify every joint of ``log`` (which needs the motor and link positions, and u)."""
    opts = options or IdentifyOptions()
    for role in ("link", "motor"):
        if not log.has(role):
            raise RecordedLogError(
                f"{log.path}: identify needs the "
                f"{'link positions q' if role == 'link' else 'motor positions θ'}"
                f" (map key '{role}')"
            )
    if not log.has("torque"):
        raise RecordedLogError(f"{log.path}: identify needs the motor torque u (map key 'torque')")
    fs = log.rate_hz
    if opts.cutoff_hz is not None and opts.cutoff_hz >= 0.5 * fs:
        raise UsageError(
            f"{opts.cutoff_hz:g} Hz is not below the log's Nyquist rate {0.5 * fs:g} Hz",
            option="cutoff_hz",
        )
    cut = {j: joint_cutoff(log, j, opts) for j in log.joints}
    fc_words = (
        f"{opts.cutoff_hz:g} Hz"
        if opts.cutoff_hz is not None
        else f"{opts.band_factor:g} times the band holding 99 % of u's power, within [f_s/100, "
        "f_s/8] (" + ", ".join(f"{j}: {c:.4g} Hz" for j, c in cut.items()) + ")"
    )
    words = (
        f"zero-phase low-pass |H(f)|^2 = 1/(1 + (f/f_c)^8) (a 4th-order Butterworth run forward "
        f"and backward), f_c = {fc_words}, in the frequency domain on each mirror-extended "
        f"stretch, applied alike to u, θ − q and θ; derivatives by i2πf; {opts.trim_periods:g}/f_c"
        f" s dropped at each stretch's ends; Newey-West covariance with "
        f"{opts.nw_lag_periods:g} f_s/f_c lags, or a delete-one-block jackknife over {JACK_BLOCKS} "
        "blocks where that is wider"
    )
    fits = {j: fit_joint(log, j, fs, cut[j], opts) for j in log.joints}
    ident = Identification(log, opts, max(cut.values()), fits, words)
    for j, f in fits.items():
        if f.params["rotor_inertia"].value > 0 and f.params["stiffness"].value > 0:
            ident.prediction[j] = predict_motor(log, j, f)
    return ident


# --------------------------------------------------------------------------- files


def _rel(p: str, base: Path, out_dir: Path) -> str:
    q = Path(p)
    if q.is_absolute():
        return p
    return os.path.relpath((base / q).resolve(), out_dir.resolve())


def identified_joints(ident: Identification, default: Mapping[str, Any]) -> dict[str, Any]:
    """``robot.joints`` with each identified joint's K, D (≥ 0) and B."""
    joints: dict[str, Any] = {"default": dict(default)}
    for j, f in ident.joints.items():
        joints[j] = {
            "stiffness": float(f"{f.params['stiffness'].value:.6g}"),
            "damping": float(f"{max(f.params['damping'].value, 0.0):.6g}"),
            "rotor_inertia": float(f"{f.params['rotor_inertia'].value:.6g}"),
        }
    return joints


def write_identified_scenario(scenario_path: Path, ident: Identification, out: Path) -> Path:
    """The scenario file with ``robot.joints`` replaced by the identified values, its relative
    paths rewritten for ``out``'s folder; validated by loading it back."""
    from rlfj.outputs.jsonio import write_text_atomic
    from rlfj.scenario.load import load_scenario

    data = yaml.safe_load(scenario_path.read_text())
    base = scenario_path.resolve().parent
    out_dir = out.resolve().parent
    robot = data["robot"]
    default = robot.get("joints", {}).get("default", {})
    robot["joints"] = identified_joints(ident, default)
    robot["urdf"] = _rel(robot["urdf"], base, out_dir)
    if "packages" in robot:
        robot["packages"] = {k: _rel(v, base, out_dir) for k, v in robot["packages"].items()}
    if isinstance(data.get("extends"), str):
        data["extends"] = _rel(data["extends"], base, out_dir)
    table = (data.get("controller") or {}).get("table")
    if isinstance(table, dict) and isinstance(table.get("file"), str):
        table["file"] = _rel(table["file"], base, out_dir)
    traj = data.get("trajectory")
    if isinstance(traj, dict) and isinstance(traj.get("file"), str):
        traj["file"] = _rel(traj["file"], base, out_dir)
    head = f"# robot.joints identified by rlfj identify from {ident.log.path.name}\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out, head + yaml.safe_dump(data, sort_keys=False, allow_unicode=True))
    load_scenario(out)
    return out


def format_table(ident: Identification) -> str:
    """The result as text: one row per joint, each value with its 95 % interval."""
    lines = [
        f"identify: {ident.log.path.name} ({ident.log.format}, {ident.log.rate_hz:g} Hz), "
        f"filter f_c = {ident.cutoff_hz:g} Hz"
    ]
    for j, f in ident.joints.items():
        parts = []
        for p, e in f.params.items():
            half = 0.5 * (e.high - e.low)
            parts.append(f"{SYMBOLS[p]} = {e.value:.5g} ± {half:.2g}")
        ok = "ok" if f.accepted else "REFUSED"
        lines.append(
            f"  {j}: {', '.join(parts)}  (residual {f.residual_rel * 100:.3g} %, "
            f"condition {f.condition:.3g}) {ok}"
        )
    for r in ident.refusals():
        lines.append(f"  refused: {r}")
    return "\n".join(lines)


def _report_html(ident: Identification) -> str:
    from rlfj.outputs.report.svgplot import Figure

    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>rlfj identify</title>",
        "<style>body{font-family:sans-serif;max-width:60em;margin:auto}td,th{padding:2px 8px;"
        "text-align:right}table{border-collapse:collapse}tr:nth-child(even){background:#f3f3f3}"
        ".bad{color:#b00}</style></head><body>",
        f"<h1>Identification from {html.escape(ident.log.path.name)}</h1>",
        f"<p>{html.escape(ident.to_json()['equation'])}; filter: "
        f"{html.escape(ident.filter_words)}.</p>",
        "<h2>Values and 95 % intervals</h2><table><tr><th>joint</th><th>parameter</th>"
        "<th>value</th><th>95 % interval</th><th>unit</th></tr>",
    ]
    for j, f in ident.joints.items():
        for p, e in f.params.items():
            cls = " class='bad'" if p in f.refused_params else ""
            parts.append(
                f"<tr{cls}><td>{html.escape(j)}</td><td>{p} "
                f"({SYMBOLS[p]})</td><td>{e.value:.5g}</td>"
                f"<td>[{e.low:.5g}, {e.high:.5g}]</td><td>{UNITS[p]}</td></tr>"
            )
    parts.append(
        "</table><h2>Fit</h2><table><tr><th>joint</th><th>method</th><th>residual rms</th>"
        "<th>residual / rms</th><th>condition</th><th>samples</th></tr>"
    )
    for j, f in ident.joints.items():
        parts.append(
            f"<tr><td>{html.escape(j)}</td><td>{html.escape(f.method)}</td><td>{f.residual_rms:.4g}</td>"
            f"<td>{f.residual_rel * 100:.3g} "
            f"%</td><td>{f.condition:.4g}</td><td>{f.samples}</td></tr>"
        )
    parts.append("</table>")
    if ident.refusals():
        parts.append("<h2 class='bad'>Refused</h2><ul>")
        parts += [f"<li>{html.escape(r)}</li>" for r in ident.refusals()]
        parts.append("</ul>")
    parts.append("<h2>Measured and predicted motor position θ</h2>")
    for j, (t, th, pred) in ident.prediction.items():
        fig = Figure(8.0, 3.8, rows=2)
        top, below = fig.axes
        step = max(1, len(t) // 4000)
        top.line(t[::step], th[::step], label="θ measured")
        top.line(t[::step], pred[::step], label="θ predicted", style="--")
        top.ylabel = f"{j} θ [rad]"
        below.line(t[::step], (th - pred)[::step], colour="tab:red")
        below.ylabel = "θ − θ̂ [rad]"
        below.xlabel = "t [s]"
        parts.append(f"<h3>{html.escape(j)}</h3>" + fig.svg(f"theta-{j}"))
    parts.append("<h2>Alignment</h2><ol>")
    parts += [f"<li>{html.escape(s)}</li>" for s in ident.log.steps]
    parts.append("</ol></body></html>")
    return "\n".join(parts)


@dataclass
class IdentifyResult:
    identification: Identification
    json_path: Path
    report_path: Path
    scenario_out: Path | None


def identify(
    log_path: str | Path,
    scenario: str | Path,
    log_map: LogMap | str | Path | None = None,
    out: str | Path | None = None,
    out_dir: str | Path | None = None,
    options: IdentifyOptions | None = None,
    rate_hz: float | None = None,
) -> IdentifyResult:
    """Read the log for the scenario's actuated joints, identify each, write ``identify.json``
    and ``identify.html`` to ``out_dir`` (default: reports/identify/<scenario name>/) and, when
    every joint is accepted and ``out`` is given, the scenario with the identified joints.
    Raises :class:`IdentificationRefused` (after writing the JSON and report) on a refusal."""
    from rlfj.outputs.jsonio import write_json_atomic, write_text_atomic
    from rlfj.scenario.load import load_scenario
    from rlfj.tools.excitation import actuated_joints

    scn = load_scenario(scenario)
    joints = actuated_joints(scn)
    log = read_recorded(
        log_path, joints, log_map, rate_hz=rate_hz, require=("link", "motor", "torque")
    )
    ident = identify_log(log, options)
    d = Path(out_dir) if out_dir is not None else Path("reports") / "identify" / scn.spec.name
    d.mkdir(parents=True, exist_ok=True)
    written = None
    data = ident.to_json()
    data["scenario"] = str(scn.path)
    if ident.accepted and out is not None:
        written = write_identified_scenario(scn.path, ident, Path(out))
        data["scenario_out"] = str(written)
    jp, rp = d / "identify.json", d / "identify.html"
    write_json_atomic(jp, data)
    write_text_atomic(rp, _report_html(ident))
    result = IdentifyResult(ident, jp, rp, written)
    if not ident.accepted:
        f = next(f for f in ident.joints.values() if not f.accepted)
        exc = IdentificationRefused(f.refusals[0], f.joint, f.refused_params[0])
        exc.result = result  # type: ignore[attr-defined]
        raise exc
    return result


def result_json(result: IdentifyResult) -> str:
    return json.dumps(json.loads(result.json_path.read_text()), indent=2, ensure_ascii=False)
