"""Stability of the sampled closed loop of the paper's controller, linearised.

The arm (links, springs, dampers, rotors), the controller of Colbaugh & Gallegos (eqs. (4)-(5):
the filter w, the adaptive f, A, B and the torque loop) and the sampling are linearised
together around *operating points*: the initial configuration and a few points along the
desired trajectory, each in the tracking state the theorem aims at (e = e_dot = w = 0, the
link torque T equal to T_d, the links on the path: theta = h_a^-1(x_d), theta_dot =
J_a^-1 x_d_dot, tau_J = M theta_dd + C theta_dot + g from DART's model).

With p = (theta, theta_dot, phi, phi_dot) the plant state and z = (w, f, A, B) the controller's
integrated states, one control period is the map (frozen at the operating point)

    p_{k+1} = P p_k + G u_k               P = S^d, G = sum_{i<d} S^i G_1   (d physics steps)
    z_{k+1} = z_k + T_c z_dot(p_k, z_k)   (the controller's explicit Euler)
    u_k     = U_p p_k + U_z z_k           (eqs. (4)-(5); d sat(s/eps)/ds = 1/eps inside the
                                           boundary layer |s| < eps, 0 outside)

where S, G_1 are one step of the plant's semi-implicit Euler (the links' DART step and the
rotors' own, spring and damper torques from the start of the step: v <- v + dt a, q <- q + dt v)
and the command is held over the d = decimation steps (zero-order hold). Its Jacobian
Phi = d(p, z)_{k+1} / d(p, z)_k is exact for the linearised system; the loop is locally stable
when the spectral radius rho(Phi) < 1.

Which slope each joint's sat has is decided by where its s sits on the path: the torque loop
has no integrator, so holding the path takes f0 + b sat(s/eps) + k_a s = tau_J + B theta_dd,
inside the layer (slope b/eps + k_a) when that torque is within b + k_a eps of f0, else outside
(k_a). The classes (:func:`classify_path` over the path, :func:`classify_point` for one
point, :class:`Verdict`):

* ``stable``: the loop grows a perturbation less than :data:`PATH_AMPLIFICATION`-fold over the
  path (:func:`path_growth`; at one point, rho < 1) with those slopes;
* ``chattering``: not with them, but with a lower gain alpha b/eps + k_a of the joints
  in the layer (the describing function of a sat driven beyond eps): u chatters across the
  layer, the signals stay bounded;
* ``unstable``: no such gain helps; with the margin and what would restore stability: a
  controller rate, a k_a, a scale of beta, an epsilon, a physics step dt (each found by a
  search over that one parameter, the others as given).

The adaptive matrices A, B act on the loop only along span(x_d_dot, x_d_ddot, x_d_dddot)
(their other columns decay at -sigma on their own, rho = 1 - T_c sigma), so they are reduced to
that span: one candidate is screened in milliseconds (:func:`screen`), once the operating
points (which depend on the arm and the path, not on the gains, K, D or B) are known
(:func:`operating_points`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

#: rho(Phi) above this counts as unstable (below 1 + 1e-9 the growth is numerically nil)
RHO_TOL = 1e-9
#: over a path of duration T, a growth g counts as unstable when e^{g T} exceeds this: the
#: loop grows a perturbation tenfold within the run (a slower growth is a note: the run stays
#: bounded, a longer one would not)
PATH_AMPLIFICATION = 10.0


# -- inputs -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OperatingPoint:
    """Where the loop is linearised. ``xd`` is (5, n): x_d and its derivatives; ``a_q``,
    ``a_v``, ``m_inv`` the links' forward-dynamics Jacobians at (theta, theta_dot, tau_J);
    ``J``, ``Jdot`` the task Jacobian and its derivative, ``dJ[k]`` = dJ/dtheta_k and
    ``dJdot[k]`` = dJdot/dtheta_k (at fixed theta_dot). ``F_d``, ``F_d_dot``: the controller's
    F_d and its rate there (None: the tracking state, J^T F_d = T, the rate from x_d)."""

    t: float
    theta: F64
    theta_dot: F64
    tau_J: F64
    xd: F64
    J: F64
    Jdot: F64
    dJ: F64
    dJdot: F64
    a_q: F64
    a_v: F64
    m_inv: F64
    theta_ddot: F64 | None = None
    F_d: F64 | None = None
    F_d_dot: F64 | None = None


@dataclass(frozen=True)
class Gains:
    """The controller's constants (eqs. (4)-(5)); ``b``, ``f0``, ``K_hat`` per joint."""

    k1: float
    k2: float
    gamma: float
    ka: float
    epsilon: float
    lam: float
    sigma: F64
    beta: F64
    b: F64
    K_hat: F64
    f0: F64 | None = None

    @classmethod
    def from_spec(cls, controller: Any, n: int) -> Gains:
        """From a scenario's ``controller`` section (colbaugh_gallegos)."""
        g = controller.gains
        k_hat = 1.0 if controller.nominal_stiffness is None else controller.nominal_stiffness
        return cls(
            float(g.k1),
            float(g.k2),
            float(g.gamma),
            float(g.ka),
            float(g.epsilon),
            float(g.lambda_),
            _vec(g.sigma, 3),
            _vec(g.beta, 3),
            _vec(g.b, n),
            _vec(k_hat, n),
            _vec(g.f0, n),
        )


@dataclass(frozen=True)
class Loop:
    """The sampled loop's timing and the joints: physics step ``dt`` [s], ``decimation`` physics
    steps per control period, the controller's integration step ``Tc`` [s] (1/rate), and per
    joint ``K``, ``D``, ``B``."""

    dt: float
    decimation: int
    Tc: float
    K: F64
    D: F64
    B: F64

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.Tc


# -- results ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Suggestion:
    """One parameter that, changed alone, makes the loop stable: ``value`` (None: no value in
    the searched range does)."""

    parameter: str
    value: float | None
    current: float
    note: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Verdict:
    """The prediction: ``level`` ``stable`` / ``chattering`` / ``unstable`` over the path
    (:func:`classify_path`; ``growth_path_per_s`` the average growth over the path's
    ``duration_s``, ``notes`` the instants locally worse than the path and a slow growth);
    ``local_level`` the worst operating point's own class (:func:`classify_point`), ``rho``
    that point's spectral radius (each joint with the slope where its s sits; for a point
    locally ``unstable`` the smallest any describing-function gain gives),
    ``rho_inside`` / ``rho_ka`` at that point with b/eps + k_a on every joint / k_a alone,
    ``t_worst`` the point's time, ``growth_per_s`` = ln(rho)/T_c, ``suggestions`` what would
    make it ``suggestion_target`` over the path (``stable``, or for an unstable loop that no
    single change makes stable, ``chattering``: bounded), ``per_point`` (t, rho, alpha) of each
    point."""

    level: str
    rho: float
    rho_inside: float
    rho_ka: float
    t_worst: float
    growth_per_s: float
    rate_hz: float
    suggestions: tuple[Suggestion, ...] = ()
    per_point: tuple[tuple[float, float, float], ...] = field(default=())
    suggestion_target: str = "stable"
    growth_path_per_s: float = math.nan
    duration_s: float = 0.0
    local_level: str = ""
    notes: tuple[str, ...] = ()

    def message(self) -> str:
        head = {
            "stable": "the sampled closed loop is stable",
            "chattering": "bounded chattering: the sampled loop is unstable with the boundary "
            "layer's gain b/epsilon + ka on the joints whose s sits in it, stable with a lower "
            "gain, so u chatters across the layer and stays bounded",
            "unstable": "the sampled closed loop is unstable",
        }[self.level]
        if math.isfinite(self.growth_path_per_s) and self.duration_s > 0:
            msg = (
                f"{head} at {self.rate_hz:g} Hz over the path (average growth "
                f"{self.growth_path_per_s:.3g} 1/s over {self.duration_s:g} s; worst instant "
                f"t = {self.t_worst:g} s: spectral radius {self.rho:.6g}, growth "
                f"{self.growth_per_s:.3g} 1/s, {self.rho_inside:.6g} with b/epsilon + ka on "
                f"every joint, {self.rho_ka:.6g} with ka alone)"
            )
        else:
            msg = (
                f"{head} at {self.rate_hz:g} Hz (spectral radius {self.rho:.6g}, growth "
                f"{self.growth_per_s:.3g} 1/s, worst at t = {self.t_worst:g} s; "
                f"{self.rho_inside:.6g} with b/epsilon + ka on every joint, {self.rho_ka:.6g} "
                "with ka alone)"
            )
        fixes = [s for s in self.suggestions if s.value is not None]
        goal = "stable" if self.suggestion_target == "stable" else "bounded (chattering)"
        if fixes:
            msg += f"; {goal} with " + ", or ".join(s.note for s in fixes)
        elif self.suggestions:
            msg += f"; no single change of rate, ka, beta, epsilon or dt searched makes it {goal}"
        for note in self.notes:
            msg += f"; note: {note}"
        return msg

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["suggestions"] = [s.to_dict() for s in self.suggestions]
        d["per_point"] = [list(p) for p in self.per_point]
        d["notes"] = list(self.notes)
        return d


# -- the linearised map -------------------------------------------------------------------------


def _vec(v: Any, n: int) -> F64:
    a = np.asarray(v, dtype=float)
    return np.full(n, float(a)) if a.ndim == 0 else a.astype(float).reshape(n)


def plant_step_matrices(pt: OperatingPoint, loop: Loop) -> tuple[F64, F64]:
    """One physics step of the linearised plant, p' = S p + G1 u, p = (theta, theta_dot, phi,
    phi_dot): links theta_dd = a_q dtheta + a_v dtheta_dot + M^-1 tau_J, rotors
    phi_dd = B^-1 (u - tau_J), tau_J = K (phi - theta) + D (phi_dot - theta_dot), all from the
    start of the step; then semi-implicit Euler (velocities first, positions with the new
    velocities)."""
    n = pt.theta.shape[0]
    K, D, inv_B, dt = loop.K, loop.D, 1.0 / loop.B, loop.dt
    dtau = np.hstack([-np.diag(K), -np.diag(D), np.diag(K), np.diag(D)])  # d tau_J / d p
    acc_link = pt.m_inv @ dtau
    acc_link[:, :n] += pt.a_q
    acc_link[:, n : 2 * n] += pt.a_v
    acc_rot = -inv_B[:, None] * dtau
    N = 4 * n
    S = np.eye(N)
    S[n : 2 * n] += dt * acc_link  # theta_dot'
    S[:n] += dt * S[n : 2 * n]  # theta' = theta + dt theta_dot'
    S[3 * n :] += dt * acc_rot  # phi_dot'
    S[2 * n : 3 * n] += dt * S[3 * n :]  # phi' = phi + dt phi_dot'
    G1 = np.zeros((N, n))
    G1[3 * n :] = dt * np.diag(inv_B)
    G1[2 * n : 3 * n] = dt * G1[3 * n :]
    return S, G1


def held_command_map(S: F64, G1: F64, d: int) -> tuple[F64, F64]:
    """(S^d, sum_{i<d} S^i G1): d steps with the command held (the zero-order hold)."""
    P = np.eye(S.shape[0])
    G = np.zeros_like(G1)
    # by squaring: (P, G) of 2m steps from those of m
    Sp, Gp = S, G1
    while d:
        if d & 1:
            G = Sp @ G + Gp
            P = Sp @ P
        Gp = Sp @ Gp + Gp
        Sp = Sp @ Sp
        d >>= 1
    return P, G


def _basis(xd: F64) -> F64:
    """Orthonormal columns spanning x_d_dot, x_d_ddot, x_d_dddot (n x r, r <= 3)."""
    V = xd[1:4].T
    scale = float(np.abs(V).max()) if V.size else 0.0
    if scale == 0.0:
        return np.zeros((xd.shape[1], 0))
    U, sv, _ = np.linalg.svd(V / scale, full_matrices=False)
    return U[:, sv > 1e-9 * sv[0]]


def controller_maps(
    pt: OperatingPoint, gains: Gains, slope: F64, reduced: bool = True, basis: F64 | None = None
) -> tuple[F64, F64, F64, int]:
    """The linearised law at ``pt``: (U, Zdot, basis, nz) with du = U dx and dz_dot = Zdot dx,
    x = (p, z), z = (w, f, A V, B V) where V (n x r, the returned basis) spans x_d's
    derivatives (``reduced``; else V = I, the full A and B, row-major like the controller's
    arena). ``slope`` is d u / d s per joint (b/eps + k_a inside the boundary layer, k_a
    outside). ``basis``: V given (orthonormal columns whose span holds x_d's derivatives at
    ``pt``; the product of the maps along a path takes one V for all its points)."""
    n = pt.theta.shape[0]
    V = basis if basis is not None else (_basis(pt.xd) if reduced else np.eye(n))
    r = V.shape[1]
    nz = 2 * n + 2 * n * r
    N = 4 * n + nz
    g = gains
    gam = g.gamma
    g2 = gam * gam
    c_q = g.k2 / (g.k1 * gam)
    xd1, xd2, xd3 = pt.xd[1], pt.xd[2], pt.xd[3]
    J, Jdot = pt.J, pt.Jdot
    iw, if_, iA, iB = 4 * n, 5 * n, 6 * n, 6 * n + n * r
    th, thd, ph, phd = slice(0, n), slice(n, 2 * n), slice(2 * n, 3 * n), slice(3 * n, 4 * n)
    L = np.einsum("kij,j->ik", pt.dJ, pt.theta_dot)  # d(J theta_dot)/d theta
    De = np.zeros((n, N))
    De[:, th] = -J
    Ded = np.zeros((n, N))
    Ded[:, th] = -L
    Ded[:, thd] = -J
    Dw = np.zeros((n, N))
    Dw[:, iw : iw + n] = np.eye(n)
    Df = np.zeros((n, N))
    Df[:, if_ : if_ + n] = np.eye(n)
    DA = np.zeros((n * r, N))
    DA[:, iA : iA + n * r] = np.eye(n * r)
    DB = np.zeros((n * r, N))
    DB[:, iB : iB + n * r] = np.eye(n * r)
    Dq = Ded + c_q * De - Dw / gam
    Dwd = -2.0 * gam * Dw + g2 * Ded
    s1, s2, s3 = g.sigma
    b1, b2, b3 = g.beta
    Dfd = -s1 * Df + b1 * Dq
    # A V (n x r, row-major): (A V)_dot = -s2 A V + b2 q (V^T x_d_dd)^T, and A y = (A V)(V^T y)
    # for y in span V
    eye = np.eye(n)
    a2, a1, a3 = V.T @ xd2, V.T @ xd1, V.T @ xd3
    DAd = -s2 * DA + b2 * np.kron(eye, a2[:, None]) @ Dq
    DBd = -s3 * DB + b3 * np.kron(eye, a1[:, None]) @ Dq
    S2, S1, S3 = np.kron(eye, a2[None, :]), np.kron(eye, a1[None, :]), np.kron(eye, a3[None, :])
    DFd = S2 @ DA + S1 @ DB + Df + (g.k1 * g2) * Dw + (g.k2 * g2) * De
    DFdd = S2 @ DAd + S3 @ DA + S1 @ DBd + S2 @ DB + Dfd + (g.k1 * g2) * Dwd + (g.k2 * g2) * Ded
    F_d, F_d_dot = _forces(pt, g)
    N1 = np.einsum("kji,j->ik", pt.dJ, F_d)  # d(J^T F_d)/d theta_k = dJ_k^T F_d
    N2 = np.einsum("kji,j->ik", pt.dJdot, F_d)
    N3 = np.einsum("kji,j->ik", pt.dJ, F_d_dot)
    DTd = J.T @ DFd
    DTd[:, th] += N1
    DTdd = Jdot.T @ DFd + J.T @ DFdd
    DTdd[:, th] += N2 + N3
    DTdd[:, thd] += N1
    Kh = g.K_hat[:, None]
    DE = DTd
    DE[:, ph] -= Kh * np.eye(n)
    DE[:, th] += Kh * np.eye(n)
    Ds = DTdd + g.lam * DE
    Ds[:, phd] -= Kh * np.eye(n)
    Ds[:, thd] += Kh * np.eye(n)
    U = slope[:, None] * Ds
    Zdot = np.vstack([Dwd, Dfd, DAd, DBd])
    return U, Zdot, V, nz


def _forces(pt: OperatingPoint, g: Gains) -> tuple[F64, F64]:
    """F_d and F_d_dot at the point: given, or the tracking state's J^T F_d = T_d = T with
    T = tau_J (K_hat = K; :func:`closed_loop_map` gives F_d for K_hat/K tau_J) and a steady
    rate."""
    F_d: F64 = pt.F_d if pt.F_d is not None else np.asarray(np.linalg.solve(pt.J.T, pt.tau_J))
    F_d_dot = pt.F_d_dot if pt.F_d_dot is not None else np.zeros_like(F_d)
    return F_d, F_d_dot


def _held(tau_J: F64, theta_dd: F64 | None, gains: Gains, loop: Loop) -> NDArray[np.bool_]:
    """Joints whose s sits inside the boundary layer while the arm follows the path: the torque
    loop has no integrator, so holding the path takes s_op with
    f0 + b sat(s_op/eps) + k_a s_op = u_req, u_req = tau_J + B theta_dd (the rotor's torque),
    inside the layer when |u_req - f0| < b + k_a eps."""
    u_req = tau_J + (0.0 if theta_dd is None else loop.B * theta_dd)
    f0 = 0.0 if gains.f0 is None else gains.f0
    return np.asarray(np.abs(u_req - f0) < gains.b + gains.ka * gains.epsilon)


def slopes(pt: OperatingPoint, gains: Gains, loop: Loop, region: str, alpha: float = 1.0) -> F64:
    """d u / d s per joint: ``inside`` the boundary layer b/eps + k_a, ``ka`` (outside) k_a, or
    ``operating``: where s sits at the point. The torque loop has no integrator, so holding the
    path takes s_op with f0 + b sat(s_op/eps) + k_a s_op = u_req, u_req = tau_J + B theta_dd
    (the rotor's torque on the path): the joint is inside the layer when
    |u_req - f0| < b + k_a eps. ``alpha`` scales the layer's part b/eps of the slope (the
    describing-function gain of a joint chattering in the layer, between 0 and 1/eps)."""
    inside = alpha * gains.b / gains.epsilon + gains.ka
    n = pt.theta.shape[0]
    if region == "inside":
        return inside
    if region == "ka":
        return np.full(n, gains.ka)
    return np.where(_held(pt.tau_J, pt.theta_ddot, gains, loop), inside, gains.ka)


@dataclass(frozen=True)
class _Parts:
    """The parts of Phi that do not depend on the sat's slope: Phi = base + (G ds) * slope
    (columns of G scaled by the slope), ``Gs`` = G (4n x n) placed in the plant rows."""

    base: F64
    Gs: F64
    Ds: F64


def _parts(pt: OperatingPoint, gains: Gains, loop: Loop, reduced: bool = True) -> _Parts:
    S, G1 = plant_step_matrices(pt, loop)
    P, G = held_command_map(S, G1, loop.decimation)
    return _phi_parts(P, G, _law(pt, gains, loop, reduced), loop.Tc)


def _law(
    pt: OperatingPoint, gains: Gains, loop: Loop, reduced: bool = True, basis: F64 | None = None
) -> tuple[F64, F64, int]:
    """(Ds, Zdot, nz) of :func:`controller_maps` with a unit slope, in the tracking state."""
    if pt.F_d is None:  # the tracking state: T_d = T = K_hat (phi - theta) = K_hat/K tau_J
        F_d = np.asarray(np.linalg.solve(pt.J.T, gains.K_hat / loop.K * pt.tau_J), dtype=float)
        pt = replace(pt, F_d=F_d)
    Ds, Zdot, _, nz = controller_maps(pt, gains, np.ones(pt.theta.shape[0]), reduced, basis)
    return Ds, Zdot, nz


def _phi_parts(P: F64, G: F64, law: tuple[F64, F64, int], Tc: float) -> _Parts:
    """Phi's parts from the plant's held-command map (P, G) and the law (Ds, Zdot, nz)."""
    Ds, Zdot, nz = law
    n4 = P.shape[0]
    N = n4 + nz
    base = np.zeros((N, N))
    base[:n4, :n4] = P
    base[n4:, n4:] = np.eye(nz)
    base[n4:] += Tc * Zdot
    Gs = np.zeros((N, G.shape[1]))
    Gs[:n4] = G
    return _Parts(base, Gs, Ds)


def _assemble(parts: _Parts, slope: F64) -> F64:
    return parts.base + (parts.Gs * slope) @ parts.Ds


def closed_loop_map(
    pt: OperatingPoint,
    gains: Gains,
    loop: Loop,
    region: str = "operating",
    reduced: bool = True,
    slope: F64 | None = None,
    alpha: float = 1.0,
) -> F64:
    """Phi = d(p, z)_{k+1} / d(p, z)_k of one control period (see the module docstring), with
    the sat's slope of ``region`` (:func:`slopes`) or the given per-joint ``slope``."""
    if slope is None:
        slope = slopes(pt, gains, loop, region, alpha)
    return _assemble(_parts(pt, gains, loop, reduced), slope)


def spectral_radius(M: F64) -> float:
    with np.errstate(all="ignore"):
        ev = np.linalg.eigvals(M)
    if not np.isfinite(ev).all():
        return math.inf
    return float(np.max(np.abs(ev)))


def radius(
    points: Sequence[OperatingPoint], gains: Gains, loop: Loop, region: str = "operating"
) -> tuple[float, float, list[float]]:
    """(worst rho, its time, rho per point) with the slopes of ``region``."""
    rhos = [spectral_radius(closed_loop_map(p, gains, loop, region)) for p in points]
    i = int(np.argmax(rhos))
    return rhos[i], points[i].t, rhos


#: the describing-function gains tried for joints chattering in the boundary layer (fractions
#: of b/eps), largest first
ALPHAS = (0.5, 0.25, 0.1, 0.03, 0.01, 0.0)


def classify_point(pt: OperatingPoint, gains: Gains, loop: Loop) -> tuple[str, float, float]:
    """(level, rho, alpha) at one operating point, each joint with the slope where its s sits
    (:func:`slopes`, ``operating``):

    * ``stable``: the loop is stable with those slopes (alpha = 1);
    * ``chattering``: it is not, but it is for a smaller gain b alpha/eps + k_a of the joints in
      the layer, some alpha in [0, 1) (:data:`ALPHAS`). A sat whose input oscillates with an
      amplitude a > eps acts (its describing function) as a gain between 0 and 1/eps that
      falls as a grows: the oscillation grows until the loop reaches that stable range, and
      stays there, bounded (a limit cycle: u chatters, s crosses the layer);
    * ``unstable``: no such gain (or no joint in the layer) makes it stable.

    ``rho`` is the spectral radius with alpha = 1 (stable, chattering) or the smallest over the
    alphas tried (unstable: the margin). Computed afresh; :meth:`ScreenCache.classify` gives
    the same, reusing what earlier calls computed."""
    parts = _parts(pt, gains, loop)
    return _classify(pt, gains, loop, lambda slope: spectral_radius(_assemble(parts, slope)))


def _classify(
    pt: OperatingPoint, gains: Gains, loop: Loop, rho_of: Any
) -> tuple[str, float, float]:
    """:func:`classify_point` with ``rho_of(slope)`` the spectral radius of Phi at ``pt``."""
    rho1 = rho_of(slopes(pt, gains, loop, "operating"))
    if rho1 < 1.0 + RHO_TOL:
        return "stable", rho1, 1.0
    n_in = int(np.count_nonzero(slopes(pt, gains, loop, "operating") != gains.ka))
    best = rho1
    if n_in and np.any(gains.b > 0):
        for a in ALPHAS:
            r = rho_of(slopes(pt, gains, loop, "operating", a))
            if r < 1.0 + RHO_TOL:
                return "chattering", rho1, a
            best = min(best, r)
    return "unstable", best, math.nan


_ORDER = {"stable": 0, "chattering": 1, "unstable": 2}


def _bits(*values: Any) -> tuple[bytes | None, ...]:
    """A dict key of floats and float arrays by their exact bits (0.0 and -0.0, which the
    arithmetic may tell apart, differ; None stays None)."""
    return tuple(None if v is None else np.asarray(v, dtype=float).tobytes() for v in values)


class ScreenCache:
    """What screens of the same operating points compute more than once, each kept by the
    exact bits of what it depends on, so that a value taken from here is the one computed
    afresh (the same operations on the same inputs): the plant's step (the point, dt, K, D, B),
    its held-command map (and the decimation), the linearised law (the point, the gains other
    than k_a, epsilon, b and f0, which enter Phi only through the slope, and K for the tracking
    state's F_d), Phi's parts (and T_c), each spectral radius (the parts and the slope) and each
    point's class (the parts, k_a, epsilon, b, f0).

    :func:`screen` makes one for its own calls (the suggestions' searches change one parameter
    at a time, so most of Phi recurs); pass one to several screens of the same points to share
    it (:mod:`rlfj.tools.tune`'s grids, whose candidates share the plant and, per beta, the law).
    Points are told apart by their fields other than ``t`` (bit for bit; equal points share
    their values) and kept alive while the cache is. The matrices are
    bounded to ``max_maps`` entries per kind and the scalars to ``max_values`` (least recently
    used dropped); with both 0 it keeps nothing (every value computed afresh).

    The verdict of a screen is the same with or without one: each value comes from the same
    operations on the same inputs, and the checks of the suggestions' searches for ``stable``
    read only the spectral radius with the operating slopes, all that decides it."""

    def __init__(self, max_maps: int = 64, max_values: int = 4096) -> None:
        self._max_maps, self._max_values = max_maps, max_values
        self._points: dict[int, tuple[OperatingPoint, int]] = {}
        self._contents: dict[tuple[bytes | None, ...], int] = {}
        self._plant: dict[Any, Any] = {}
        self._held: dict[Any, Any] = {}
        self._law: dict[Any, Any] = {}
        self._parts: dict[Any, Any] = {}
        self._rho: dict[Any, Any] = {}
        self._class: dict[Any, Any] = {}
        self._common: dict[Any, Any] = {}
        self._vlaw: dict[Any, Any] = {}
        self._vparts: dict[Any, Any] = {}

    @staticmethod
    def _get(table: dict[Any, Any], key: Any, make: Any, cap: int) -> Any:
        try:
            value = table.pop(key)  # re-inserted last: the most recently used
        except KeyError:
            value = make()
            if cap <= 0:
                return value
            if len(table) >= cap:
                del table[next(iter(table))]
        table[key] = value
        return value

    def _point_key(self, pt: OperatingPoint) -> int:
        """One number per point content: points equal in every field but ``t`` (a path at
        rest at two times, e.g. a waypoint it returns to) share what is computed for them, as
        everything here depends on those fields alone."""
        if self._max_maps <= 0 and self._max_values <= 0:
            return id(pt)
        known = self._points.get(id(pt))
        if known is None or known[0] is not pt:
            content = tuple(
                None if v is None else np.asarray(v, dtype=float).tobytes()
                for f in fields(pt)
                if f.name != "t"
                for v in (getattr(pt, f.name),)
            )
            known = (pt, self._contents.setdefault(content, len(self._contents)))
            self._points[id(pt)] = known  # alive: its id names no other point
        return known[1]

    def parts(self, pt: OperatingPoint, gains: Gains, loop: Loop) -> tuple[Any, _Parts]:
        """(key, Phi's parts) at ``pt`` (:func:`_parts`, reduced)."""
        ip = self._point_key(pt)
        g = gains
        plant_key = (ip, *_bits(loop.dt, loop.K, loop.D, loop.B))
        held_key = (*plant_key, loop.decimation)
        law_key = (ip, *_bits(g.k1, g.k2, g.gamma, g.lam, g.sigma, g.beta, g.K_hat, loop.K))
        key = (held_key, law_key, *_bits(loop.Tc))
        m = self._max_maps

        def held() -> tuple[F64, F64]:
            S, G1 = self._get(self._plant, plant_key, lambda: plant_step_matrices(pt, loop), m)
            return held_command_map(S, G1, loop.decimation)

        def make() -> _Parts:
            P, G = self._get(self._held, held_key, held, m)
            law = self._get(self._law, law_key, lambda: _law(pt, gains, loop), m)
            return _phi_parts(P, G, law, loop.Tc)

        return key, self._get(self._parts, key, make, m)

    def basis(self, points: Sequence[OperatingPoint]) -> F64:
        """:func:`common_basis` of ``points``."""
        key = tuple(self._point_key(p) for p in points)
        return self._get(self._common, key, lambda: common_basis(points), self._max_maps)  # type: ignore[no-any-return]

    def path_parts(self, pt: OperatingPoint, gains: Gains, loop: Loop, V: F64) -> _Parts:
        """Phi's parts at ``pt`` with the path's common basis ``V`` (:func:`common_basis`)."""
        ip = self._point_key(pt)
        g = gains
        plant_key = (ip, *_bits(loop.dt, loop.K, loop.D, loop.B))
        held_key = (*plant_key, loop.decimation)
        law_key = (ip, *_bits(g.k1, g.k2, g.gamma, g.lam, g.sigma, g.beta, g.K_hat, loop.K, V))
        key = (held_key, law_key, *_bits(loop.Tc))
        m = self._max_maps

        def held() -> tuple[F64, F64]:
            S, G1 = self._get(self._plant, plant_key, lambda: plant_step_matrices(pt, loop), m)
            return held_command_map(S, G1, loop.decimation)

        def make() -> _Parts:
            P, G = self._get(self._held, held_key, held, m)
            law = self._get(self._vlaw, law_key, lambda: _law(pt, gains, loop, True, V), m)
            return _phi_parts(P, G, law, loop.Tc)

        return self._get(self._vparts, key, make, m)  # type: ignore[no-any-return]

    def rho(self, pt: OperatingPoint, gains: Gains, loop: Loop, slope: Any) -> float:
        """The spectral radius of Phi at ``pt`` with the per-joint ``slope``."""
        key, parts = self.parts(pt, gains, loop)
        return self._rho_at(key, parts, slope, pt.theta.shape[0])

    def _rho_at(self, key: Any, parts: _Parts, slope: Any, n: int) -> float:
        exact = (key, *_bits(np.broadcast_to(np.asarray(slope, dtype=float), (n,))))
        make = lambda: spectral_radius(_assemble(parts, slope))  # noqa: E731
        return float(self._get(self._rho, exact, make, self._max_values))

    def classify(self, pt: OperatingPoint, gains: Gains, loop: Loop) -> tuple[str, float, float]:
        """:func:`classify_point`, from what is kept."""
        key, parts = self.parts(pt, gains, loop)
        n = pt.theta.shape[0]

        def make() -> tuple[str, float, float]:
            return _classify(pt, gains, loop, lambda s: self._rho_at(key, parts, s, n))

        exact = (key, *_bits(gains.b, gains.epsilon, gains.ka, gains.f0))
        return self._get(self._class, exact, make, self._max_values)  # type: ignore[no-any-return]

    def at_most(self, pt: OperatingPoint, gains: Gains, loop: Loop, level: str) -> bool:
        """Whether ``pt`` classifies as ``level`` or better: for ``stable`` the spectral radius
        with the operating slopes alone (the describing-function gains that tell chattering
        from unstable are not needed), else :meth:`classify`."""
        if level == "stable":
            return self.rho(pt, gains, loop, slopes(pt, gains, loop, "operating")) < 1.0 + RHO_TOL
        return _ORDER[self.classify(pt, gains, loop)[0]] <= _ORDER[level]


# -- the screen ---------------------------------------------------------------------------------


def periods_per_point(points: Sequence[OperatingPoint], Tc: float) -> list[int]:
    """How many control periods each operating point stands for along the path: point i holds
    from the midpoint with its predecessor to the midpoint with its successor (the first from
    its own time, the last to its own), n_i = round(length_i / T_c)."""
    ts = [float(p.t) for p in points]
    out = []
    for i, t in enumerate(ts):
        lo = t if i == 0 else 0.5 * (ts[i - 1] + t)
        hi = t if i == len(ts) - 1 else 0.5 * (t + ts[i + 1])
        out.append(max(0, round((hi - lo) / Tc)))
    return out


def _scaled_power(M: F64, n: int) -> tuple[F64, float]:
    """(R, c) with M^n = e^c R, max |R_ij| = 1 (squaring, rescaled at each product)."""
    R = np.eye(M.shape[0])
    c = 0.0
    base, cb = M.copy(), 0.0
    with np.errstate(all="ignore"):
        while n:
            if n & 1:
                R = base @ R
                c += cb
                m = float(np.abs(R).max())
                if not (0.0 < m < math.inf):
                    return R, (math.inf if not m == 0.0 else -math.inf)
                R /= m
                c += math.log(m)
            n >>= 1
            if n:
                base = base @ base
                cb *= 2.0
                m = float(np.abs(base).max())
                if not (0.0 < m < math.inf):
                    return base, (math.inf if not m == 0.0 else -math.inf)
                base /= m
                cb += math.log(m)
    return R, c


def path_growth(phis: Sequence[F64], counts: Sequence[int], duration: float) -> float:
    """The average growth rate of the loop along the path [1/s]:

        g = ln rho(Phi_m^{n_m} ... Phi_1^{n_1} Phi_0^{n_0}) / T

    the one-period maps Phi_i of the operating points in time order, each held for its n_i
    periods (:func:`periods_per_point`), T the path's duration. Its sign decides what the
    worst frozen instant cannot: a perturbation grows by e^{g T} over the path, whatever it does
    for a moment where the path passes a locally unstable configuration."""
    P = np.eye(phis[0].shape[0])
    c = 0.0
    with np.errstate(all="ignore"):
        for phi, n in zip(phis, counts, strict=True):
            if n <= 0:
                continue
            R, cr = _scaled_power(phi, n)
            if not math.isfinite(cr):
                return cr
            P = R @ P
            m = float(np.abs(P).max())
            if not (0.0 < m < math.inf):
                return math.inf if m != 0.0 else -math.inf
            P /= m
            c += cr + math.log(m)
    r = spectral_radius(P)
    if r == 0.0:
        return -math.inf
    if not math.isfinite(r):
        return math.inf
    return (c + math.log(r)) / duration


def common_basis(points: Sequence[OperatingPoint]) -> F64:
    """Orthonormal columns spanning x_d_dot, x_d_ddot, x_d_dddot at every point (n x r): one
    reduced state (w, f, A V, B V) for the whole path."""
    cols = []
    for p in points:
        V = p.xd[1:4].T
        scale = float(np.abs(V).max()) if V.size else 0.0
        if scale > 0.0:
            cols.append(V / scale)
    n = points[0].theta.shape[0]
    if not cols:
        return np.zeros((n, 0))
    U, sv, _ = np.linalg.svd(np.hstack(cols), full_matrices=False)
    return U[:, sv > 1e-9 * sv[0]]


def _path_growth_at(
    points: Sequence[OperatingPoint], gains: Gains, loop: Loop, alpha: float, memo: ScreenCache
) -> float:
    """:func:`path_growth` with each joint's sat slope where its s sits (``alpha`` scaling the
    layer's part b/eps, the describing-function gain)."""
    phis = []
    V = memo.basis(points)
    for p in points:
        parts = memo.path_parts(p, gains, loop, V)
        phis.append(_assemble(parts, slopes(p, gains, loop, "operating", alpha)))
    duration = float(points[-1].t - points[0].t)
    return path_growth(phis, periods_per_point(points, loop.Tc), duration)


def path_tolerance(points: Sequence[OperatingPoint], loop: Loop) -> float:
    """The growth over the path [1/s] above which the loop counts as unstable:
    max(RHO_TOL / T_c, ln(:data:`PATH_AMPLIFICATION`) / T), T the path's duration."""
    duration = float(points[-1].t - points[0].t)
    return max(RHO_TOL / loop.Tc, math.log(PATH_AMPLIFICATION) / duration)


def _has_path(points: Sequence[OperatingPoint], loop: Loop) -> bool:
    return len(points) > 1 and float(points[-1].t - points[0].t) > loop.Tc


def classify_path(
    points: Sequence[OperatingPoint], gains: Gains, loop: Loop, memo: ScreenCache | None = None
) -> tuple[str, float]:
    """(level, g) over the path (:func:`path_growth`, g in 1/s):

    * ``stable``: g <= g_tol (:func:`path_tolerance`: a perturbation grows less than
      :data:`PATH_AMPLIFICATION`-fold over the path) with the slopes where each s sits;
    * ``chattering``: not, but g <= g_tol with a lower describing-function gain
      alpha b/eps + k_a of the joints in the layer (:data:`ALPHAS`); g is then that with
      alpha = 1;
    * ``unstable``: no such gain helps; g the smallest found.

    Fewer than two points, or a path shorter than a period: the worst point's class
    (:func:`classify_point`) and its growth ln(rho)/T_c."""
    memo = ScreenCache() if memo is None else memo
    if not _has_path(points, loop):
        per = [memo.classify(p, gains, loop) for p in points]
        lv, r, _ = max(per, key=lambda c: (_ORDER[c[0]], c[1]))
        return lv, (math.log(r) / loop.Tc if 0 < r < math.inf else math.inf)
    tol = path_tolerance(points, loop)
    g1 = _path_growth_at(points, gains, loop, 1.0, memo)
    if g1 <= tol:
        return "stable", g1
    in_layer = any(
        np.any(slopes(p, gains, loop, "operating") != gains.ka) for p in points
    ) and bool(np.any(gains.b > 0))
    best = g1
    if in_layer:
        for a in ALPHAS:
            g = _path_growth_at(points, gains, loop, a, memo)
            if g <= tol:
                return "chattering", g1
            best = min(best, g)
    return "unstable", best


def _transients(
    points: Sequence[OperatingPoint], per: Sequence[tuple[str, float, float]], level: str, Tc: float
) -> tuple[str, ...]:
    """A note on the instants of the path where the frozen loop is worse than over the path
    (their times, the worst one's radius and growth): a transient, not the verdict."""
    worse = [(p, c) for p, c in zip(points, per, strict=True) if _ORDER[c[0]] > _ORDER[level]]
    if not worse:
        return ()
    p, (lv, r, _) = max(worse, key=lambda pc: (_ORDER[pc[1][0]], pc[1][1]))
    g = math.log(r) / Tc if 0 < r < math.inf else math.inf
    times = ", ".join(f"{q.t:g}" for q, _ in worse)
    return (
        f"locally {lv} at t = {p.t:g} s (spectral radius {r:.6g}, growth {g:.3g} 1/s there"
        + (f"; also locally worse at t = {times} s" if len(worse) > 1 else "")
        + f"), a transient the path passes through: {level} over the path",
    )


def screen(
    points: Sequence[OperatingPoint],
    gains: Gains,
    loop: Loop,
    *,
    suggest: bool = True,
    cache: ScreenCache | None = None,
) -> Verdict:
    """Classify one candidate (gains, timing, joints) over the path: the level from the growth
    along the trajectory (:func:`classify_path`: the product of the one-period maps of the
    operating points, each held for its share of the path), each point's frozen class
    (:func:`classify_point`) kept in ``per_point`` and the worst one's numbers in ``rho``,
    ``t_worst``, ``growth_per_s``, ``rho_inside``, ``rho_ka``; a point locally worse than
    the path is a note (``notes``), not the verdict. When it is not stable (``suggest``), the
    single changes that would make it stable over the path. What recurs is computed once
    (``cache``, or one of its own: :class:`ScreenCache`; the verdict is the same either way)."""
    memo = ScreenCache() if cache is None else cache
    per = [memo.classify(p, gains, loop) for p in points]
    k = max(range(len(points)), key=lambda i: (_ORDER[per[i][0]], per[i][1]))
    local, rho, _ = per[k]
    level, g_path = classify_path(points, gains, loop, memo)
    duration = float(points[-1].t - points[0].t) if _has_path(points, loop) else 0.0
    pk = points[k]
    rho_in = memo.rho(pk, gains, loop, slopes(pk, gains, loop, "inside"))
    rho_ka = memo.rho(pk, gains, loop, slopes(pk, gains, loop, "ka"))
    growth = math.log(rho) / loop.Tc if 0 < rho < math.inf else math.inf
    sugg: tuple[Suggestion, ...] = ()
    target = "stable"
    if suggest and level != "stable":
        sugg = tuple(_suggestions(points, gains, loop, "stable", memo))
        if level == "unstable" and not any(x.value is not None for x in sugg):
            target = "chattering"
            sugg = tuple(_suggestions(points, gains, loop, target, memo))
    per_point = tuple((p.t, r, a) for p, (_, r, a) in zip(points, per, strict=True))
    return Verdict(
        level,
        rho,
        rho_in,
        rho_ka,
        points[k].t,
        growth,
        loop.rate_hz,
        sugg,
        per_point,
        target,
        g_path if duration > 0 else math.nan,
        duration,
        local,
        (_transients(points, per, level, loop.Tc) + _slow(level, g_path, duration))
        if duration > 0
        else (),
    )


def _slow(level: str, g: float, duration: float) -> tuple[str, ...]:
    """A note on a loop that grows over the path, too slowly to count within the run."""
    if level != "stable" or not (0 < g < math.inf) or not 1e-6 < g * duration < 50.0:
        return ()
    return (
        f"slowly unstable over the path: growth {g:.3g} 1/s, a factor {math.exp(g * duration):.3g} "
        f"over the {duration:g} s of the path (a tenfold growth takes {math.log(10) / g:.3g} s): "
        "bounded over this run, not over a longer one",
    )


def _at_most(points, gains, loop, level: str, memo: ScreenCache) -> bool:
    """The loop over the path classifies as ``level`` or better."""
    return _ORDER[classify_path(points, gains, loop, memo)[0]] <= _ORDER[level]


def _search(pred, lo: float, hi: float, good_high: bool, iters: int = 9) -> float | None:
    """The boundary of ``pred`` on [lo, hi] (log-bisection), the good end given by ``good_high``;
    None when the good end itself fails."""
    good, bad = (hi, lo) if good_high else (lo, hi)
    if not pred(good):
        return None
    if pred(bad):
        return bad
    for _ in range(iters):
        mid = math.sqrt(good * bad)
        if pred(mid):
            good = mid
        else:
            bad = mid
    return good


def _suggestions(
    points, gains: Gains, loop: Loop, target: str, memo: ScreenCache
) -> list[Suggestion]:
    """Rate, k_a, beta scale, epsilon and dt, each alone, that make the loop ``target`` or
    better (``stable`` for a chattering loop, at least ``chattering`` (bounded) for an
    unstable one)."""
    out: list[Suggestion] = []

    def ok(g: Gains, lp: Loop) -> bool:
        return _at_most(points, g, lp, target, memo)

    # controller rate: a whole number of physics steps per period (at this dt, then finer)
    d0 = loop.decimation
    rate_note = None
    for d in range(d0 - 1, 0, -1):
        lp = replace(loop, decimation=d, Tc=d * loop.dt)
        if ok(gains, lp):
            rate_note = (1.0 / (d * loop.dt), "")
            break
    if rate_note is None:
        for m in (2, 4, 8):
            lp = replace(loop, dt=loop.dt / m, decimation=1, Tc=loop.dt / m)
            if ok(gains, lp):
                rate_note = (m / loop.dt, f" (one physics step of {loop.dt / m:.3g} s each)")
                break
    out.append(
        Suggestion(
            "rate",
            None if rate_note is None else rate_note[0],
            loop.rate_hz,
            "no controller rate up to 8 / dt"
            if rate_note is None
            else f"a controller rate of {rate_note[0]:.6g} Hz{rate_note[1]}",
        )
    )
    # k_a: the stable side may be either (a torque loop wants less, the outer loop more)
    ka0 = max(gains.ka, 1e-6)
    ka_val = None
    for lo, hi, good_high in ((ka0, ka0 * 1e3, True), (ka0 * 1e-3, ka0, False)):
        v = _search(lambda k: ok(replace(gains, ka=k), loop), lo, hi, good_high)
        if v is not None:
            ka_val = v
            break
    out.append(
        Suggestion(
            "ka",
            ka_val,
            gains.ka,
            f"ka = {ka_val:.4g}" if ka_val is not None else "no ka in [1e-3, 1e3] x ka",
        )
    )
    # beta (all three scaled together)
    v = _search(lambda f: ok(replace(gains, beta=gains.beta * f), loop), 1e-4, 1.0, good_high=False)
    bmax = float(gains.beta.max())
    out.append(
        Suggestion(
            "beta",
            None if v is None else v * bmax,
            bmax,
            f"beta scaled by {v:.3g} (max beta {v * bmax:.4g})" if v is not None else "no beta",
        )
    )
    # epsilon: a wider boundary layer lowers its gain b/epsilon
    v = _search(
        lambda e: ok(replace(gains, epsilon=e), loop), gains.epsilon, gains.epsilon * 1e4, True
    )
    out.append(
        Suggestion(
            "epsilon",
            v,
            gains.epsilon,
            f"epsilon = {v:.4g}" if v is not None else "no epsilon in [1, 1e4] x epsilon",
        )
    )
    # the physics step, the controller period kept (decimation scaled with it)
    dt_val = None
    for m in (2, 4, 8, 16):
        lp = replace(loop, dt=loop.dt / m, decimation=loop.decimation * m)
        if ok(gains, lp):
            dt_val = loop.dt / m
            break
    out.append(
        Suggestion(
            "dt",
            dt_val,
            loop.dt,
            f"dt = {dt_val:.3g} s at the same rate" if dt_val is not None else "no dt >= dt/16",
        )
    )
    return out


# -- operating points from a built scenario -----------------------------------------------------


#: the path's pieces: operating points at 0 and PIECES more times evenly over the run
PIECES = 4


def default_times(built: Any, extremes: bool = False, grid: int = 400) -> list[float]:
    """Where to linearise: 0 and four more times evenly over the run; with ``extremes`` also the
    times where the desired path is fastest, accelerates most and has the largest third
    derivative (on a grid of ``grid`` samples). The extremes make the frozen-time prediction
    more pessimistic than the simulation: a slow instability there often has no time to grow
    before the path moves on (on the stability benchmark, agreement 0.966 with them against
    0.980 without), so they are off by default."""
    duration = float(built.scenario.spec.simulation.duration)
    times = [duration * i / PIECES for i in range(PIECES + 1)]
    if extremes and duration > 0:
        ts = np.linspace(0.0, duration, grid)
        block = built.desired.evaluate_block(ts, np.zeros((grid, 5, built.plant.n)))
        for k in (1, 2, 3):
            norms = np.linalg.norm(block[:, k, :], axis=1)
            if norms.max() > 0:
                times.append(float(ts[int(np.argmax(norms))]))
    out: list[float] = []
    for t in sorted(times):  # sorted (the IK is warm started), near-duplicates dropped
        if not out or t - out[-1] > 0.01 * duration:
            out.append(t)
    return out


#: IK solves between two operating points (the path followed from the initial configuration)
IK_SUBSTEPS = 16


def operating_points(built: Any, times: Sequence[float] | None = None) -> list[OperatingPoint]:
    """The operating points of a built scenario (:func:`rlfj.model.build.build`): the initial state
    and the desired path at ``times`` (default :func:`default_times`), each in the tracking
    state. The link Jacobians come from the plant (DART's forward dynamics), the task Jacobians
    from the controller's own kinematics (its task space)."""
    from rlfj.model.kinematics import solve_ik

    plant = built.plant
    task = built.controller.context.task
    if times is None:
        times = default_times(built)
    pts = []
    theta = np.asarray(built.theta0, dtype=float).copy()
    t_prev = 0.0
    try:
        for t in times:
            if t > t_prev:  # follow the path in small steps: the IK stays on its branch
                for tk in np.linspace(t_prev, float(t), IK_SUBSTEPS + 1)[1:]:
                    xd = built.desired.evaluate(float(tk))[0].copy()
                    theta = solve_ik(task, theta, xd, compiled=True)
                t_prev = float(t)
            xd = built.desired.evaluate(float(t)).copy()
            pts.append(point_at(plant, task, float(t), theta, xd))
    finally:  # leave the models (and x_d) where the run expects them
        task.at(built.theta0)
        plant.reset(built.theta0)
        built.desired.evaluate(0.0)
    return pts


def point_at(
    plant: Any,
    task: Any,
    t: float,
    theta: F64,
    xd: F64,
    theta_dot: F64 | None = None,
    tau_J: F64 | None = None,
    F_d: F64 | None = None,
    F_d_dot: F64 | None = None,
    h: float = 1e-6,
) -> OperatingPoint:
    """An operating point at link angles ``theta`` with reference ``xd``: by default on the
    path (theta_dot = J^-1 x_d_dot, tau_J = M theta_dd + C theta_dot + g with theta_dd =
    J^-1 (x_d_dd - J_dot theta_dot)) in the tracking state. dJ/dtheta and dJ_dot/dtheta by
    central differences of the task's kinematics."""
    n = theta.shape[0]
    x = np.zeros(n)
    J = np.zeros((n, n))
    Jd = np.zeros((n, n))
    zero = np.zeros(n)
    task.compute(theta, zero, x, J, Jd)
    if theta_dot is None:
        theta_dot = np.linalg.solve(J, xd[1])
    task.compute(theta, theta_dot, x, J, Jd)
    J, Jd = J.copy(), Jd.copy()
    theta_dd = None
    if tau_J is None:
        theta_dd = np.linalg.solve(J, xd[2] - Jd @ theta_dot)
        tau_J = plant.link_torques(theta, theta_dot, theta_dd)
    dJ = np.zeros((n, n, n))
    dJd = np.zeros((n, n, n))
    Jp, Jm, Jdp, Jdm = (np.zeros((n, n)) for _ in range(4))
    for k in range(n):
        e = np.zeros(n)
        e[k] = h
        task.compute(theta + e, theta_dot, x, Jp, Jdp)
        task.compute(theta - e, theta_dot, x, Jm, Jdm)
        dJ[k] = (Jp - Jm) / (2 * h)
        dJd[k] = (Jdp - Jdm) / (2 * h)
    a_q, a_v, m_inv = plant.link_dynamics_jacobian(theta, theta_dot, tau_J)
    if theta_dd is None:
        theta_dd = np.linalg.solve(J, xd[2] - Jd @ theta_dot)
    return OperatingPoint(
        t,
        np.asarray(theta, float).copy(),
        np.asarray(theta_dot, float).copy(),
        np.asarray(tau_J, float).copy(),
        np.asarray(xd, float).copy(),
        J,
        Jd,
        dJ,
        dJd,
        a_q,
        a_v,
        m_inv,
        theta_dd,
        F_d,
        F_d_dot,
    )


def loop_of(built: Any) -> Loop:
    """The timing and joints of a built scenario."""
    spec = built.scenario.spec
    p = built.plant
    return Loop(
        float(p.dt),
        int(built.decimation),
        1.0 / float(spec.controller.rate),
        p.K.copy(),
        p.D.copy(),
        p.B.copy(),
    )


def analyze(built: Any, times: Sequence[float] | None = None, *, suggest: bool = True) -> Verdict:
    """:func:`screen` of a built scenario whose controller is ``colbaugh_gallegos``."""
    pts = operating_points(built, times)
    gains = Gains.from_spec(built.scenario.spec.controller, built.plant.n)
    return screen(pts, gains, loop_of(built), suggest=suggest)
