"""The feedback-linearization update as compiled kernels (numba).

This is the fast path of :class:`rlfj.controllers.feedback_linearization.FeedbackLinearization`;
the numpy implementation there (``update_reference``) is the reference the tests compare these
kernels against. The update makes five evaluations of the nominal model (M and h from DART;
x, J_a, J_a_dot from the compiled task kinematics, :func:`rlfj.model.kinematics_kernels.task_eval`):
at the measured state and at four Taylor-shifted states, which depend on the solves before
them. It is cut at those points into three stages, :func:`fl_begin`, :func:`fl_middle`,
:func:`fl_end`, each taking M and h of the states before it from the arena:
:func:`fl_update` (the compiled law) runs them with DART called natively in between
(:func:`rlfj.model.native.dynamics_at_packed`); without the native calls the controller runs
the same stages with ``Dynamics.at`` (dartpy, the same values bit for bit) in between, so both
give the same commands.

Every array lives in one float64 arena (the layout :data:`FL_ARENA`, then the constants of
:func:`pack_params`: the polynomial's coefficients, delta, the angle mask, K, B and the nominal
model's native handle), so nothing is allocated per call. A singular M(q) or J_a(q) (a zero
pivot of :func:`rlfj.controllers.linalg.lu_solve`) gives u = NaN and leaves T as it was, as the
Python update's ``LinAlgError`` does.
"""

from __future__ import annotations

import numpy as np

from rlfj._accel.arena import ArenaLayout, at, mat
from rlfj._accel.jit import kernel
from rlfj.controllers.baseline_kernels import wrapped
from rlfj.controllers.linalg import lu_solve
from rlfj.model.kinematics_kernels import task_eval
from rlfj.model.native import BIAS, MASS, dynamics_at_packed, packed_size

_MASS_BIAS = MASS | BIAS

#: the arena's fields in order (the one declaration of this layout). ``u``, ``T``: the command
#: and the diagnostic; x, J, Jd, frame_pos, e: the task kinematics at the measurement and the
#: wrapped error; M0, h0: the model there; qa .. qdsb: the shifted states; Ma, ha, Mb, hb: the
#: model at the last pair of them; the rest is scratch (``W`` with ``W1``: the solver's
#: n x (n + 1) work matrix); ``cpitch``: the task frame's |cos pitch| at the measurement
FL_ARENA = ArenaLayout(
    ("u", "v"),
    ("T", "v"),
    ("x", "v"),
    ("J", "m"),
    ("Jd", "m"),
    ("frame_pos", 3),
    ("e", "v"),
    ("M0", "m"),
    ("h0", "v"),
    ("g0", "v"),
    ("tau", "v"),
    ("qdd", "v"),
    ("qddd", "v"),
    ("q4", "v"),
    ("qa", "v"),
    ("qda", "v"),
    ("qb", "v"),
    ("qdb", "v"),
    ("qsa", "v"),
    ("qdsa", "v"),
    ("qsb", "v"),
    ("qdsb", "v"),
    ("Ma", "m"),
    ("Mb", "m"),
    ("ha", "v"),
    ("hb", "v"),
    ("ga", "v"),
    ("gb", "v"),
    ("Ja", "m"),
    ("Jb", "m"),
    ("Jds", "m"),
    ("xs", "v"),
    ("fps", 3),
    ("grav", "v"),
    ("M_dot", "m"),
    ("h_dot", "v"),
    ("g_dot", "v"),
    ("rhs", "v"),
    ("W", "m"),
    ("W1", "v"),
    ("cpitch", 1),
)

#: recorder group -> the arena field that feeds it (the controller's diagnostics)
FL_GROUPS: dict[str, str | tuple[str, int]] = {"T": "T"}

# each field's offset polynomial, frozen by numba in the kernels below (rlfj._accel.arena.at)
_U, _T, _X, _J, _JD, _FP, _E = (
    FL_ARENA.coeffs(f) for f in ("u", "T", "x", "J", "Jd", "frame_pos", "e")
)
_M0, _H0, _G0, _TAU = (FL_ARENA.coeffs(f) for f in ("M0", "h0", "g0", "tau"))
_QDD, _QDDD, _Q4 = (FL_ARENA.coeffs(f) for f in ("qdd", "qddd", "q4"))
_QA, _QDA, _QB, _QDB = (FL_ARENA.coeffs(f) for f in ("qa", "qda", "qb", "qdb"))
_QSA, _QDSA, _QSB, _QDSB = (FL_ARENA.coeffs(f) for f in ("qsa", "qdsa", "qsb", "qdsb"))
_MA, _MB, _HA, _HB, _GA, _GB = (FL_ARENA.coeffs(f) for f in ("Ma", "Mb", "ha", "hb", "ga", "gb"))
_JA, _JB, _JDS, _XS, _FPS, _GRAV = (
    FL_ARENA.coeffs(f) for f in ("Ja", "Jb", "Jds", "xs", "fps", "grav")
)
_MDOT, _HDOT, _GDOT, _RHS, _W, _CP = (
    FL_ARENA.coeffs(f) for f in ("M_dot", "h_dot", "g_dot", "rhs", "W", "cpitch")
)
_P = FL_ARENA.end_coeffs()  # the constants follow the fields


def arena_size(n: int) -> int:
    """Length of the arena's fields (the constants follow)."""
    return FL_ARENA.size(n)


def params_size(n: int) -> int:
    """Length of the constants (:func:`pack_params`)."""
    return 5 + 3 * n + packed_size(n)


def pack_params(c, delta: float, angular, K, B, handle) -> np.ndarray:
    """The constants, stored after the fields: c0..c3 (4), delta, the angle mask (1.0 for angle
    coordinates), K, B (n each) and the nominal model's native handle
    (:meth:`rlfj.model.native.NativeDynamics.packed`; zeros when there is none: the stages are
    then run from Python)."""
    return np.concatenate(
        [
            np.asarray(c, dtype=float), [float(delta)], np.asarray(angular, dtype=float),
            np.asarray(K, dtype=float), np.asarray(B, dtype=float), np.asarray(handle),
        ]
    )  # fmt: skip


@kernel(inline="always")
def _v(a, c, n):  # pragma: no cover - compiled
    """The n-vector field of ``a`` whose offset coefficients are ``c``."""
    o = at(c, n)
    return a[o : o + n]


@kernel(inline="always")
def _m(a, c, n):  # pragma: no cover - compiled
    """The n x n field of ``a`` whose offset coefficients are ``c``."""
    o = at(c, n)
    return mat(a, o, n, n)


@kernel(inline="always")
def _work(a, n):  # pragma: no cover - compiled
    """The solver's n x (n + 1) work matrix."""
    o = at(_W, n)
    return mat(a, o, n, n + 1)


@kernel
def _task_g(ci, cf, ti, work, q, qd, a, J, gJ):  # pragma: no cover - compiled
    """J_a(q) into ``J`` and g = J_a_dot q_dot into ``gJ`` at (q, q_dot) on the task
    kinematics (the arena's xs, Jds, fps as scratch)."""
    n = q.shape[0]
    Jds = _m(a, _JDS, n)
    ofps = at(_FPS, n)
    task_eval(ci, cf, ti, work, q, qd, True, _v(a, _XS, n), J, Jds, a[ofps : ofps + 3])
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += Jds[i, j] * qd[j]
        gJ[i] = acc


@kernel
def fl_begin(ci, cf, ti, work, theta, theta_dot, phi, a):  # pragma: no cover - compiled
    """Stage 1, with M0, h0 of the arena the model at the measurement: x, J, J_dot there (its
    |cos pitch| into ``cpitch``), g0 = J_dot q_dot, tau = K (phi - q), q_dd = M0^-1 (tau - h0)
    and the first shifted states q(t +- delta) (qa, qda, qb, qdb). False: M0 is singular."""
    n = theta.shape[0]
    P = at(_P, n)
    dl = a[P + 4]
    oK = P + 5 + n
    ofp = at(_FP, n)
    Jd0 = _m(a, _JD, n)
    a[at(_CP, n)] = task_eval(
        ci, cf, ti, work, theta, theta_dot, True, _v(a, _X, n), _m(a, _J, n), Jd0,
        a[ofp : ofp + 3],
    )  # fmt: skip
    g0, tau, rhs, h0 = _v(a, _G0, n), _v(a, _TAU, n), _v(a, _RHS, n), _v(a, _H0, n)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += Jd0[i, j] * theta_dot[j]
        g0[i] = acc
        tau[i] = a[oK + i] * (phi[i] - theta[i])
        rhs[i] = tau[i] - h0[i]
    qdd = _v(a, _QDD, n)
    if not lu_solve(_m(a, _M0, n), rhs, qdd, _work(a, n)):
        return False
    # pass 1: first derivatives along q(t +- delta) (q_ddd not needed to O(delta^2))
    qa, qda, qb, qdb = _v(a, _QA, n), _v(a, _QDA, n), _v(a, _QB, n), _v(a, _QDB, n)
    half = 0.5 * dl * dl
    for i in range(n):
        qa[i] = theta[i] + dl * theta_dot[i] + half * qdd[i]
        qda[i] = theta_dot[i] + dl * qdd[i]
        qb[i] = theta[i] - dl * theta_dot[i] + half * qdd[i]
        qdb[i] = theta_dot[i] - dl * qdd[i]
    return True


@kernel
def fl_middle(ci, cf, ti, work, theta_dot, phi_dot, a):  # pragma: no cover - compiled
    """Stage 2, with Ma, ha, Mb, hb the model at (qa, qda), (qb, qdb): g there, M_dot, h_dot,
    g_dot by central differences, q_ddd = M0^-1 (K (phi_dot - q_dot) - M_dot q_dd - h_dot)
    and the second shifted states (qsa, qdsa, qsb, qdsb). False: M0 is singular."""
    n = theta_dot.shape[0]
    P = at(_P, n)
    dl = a[P + 4]
    oK = P + 5 + n
    Ja, Jb, ga, gb = _m(a, _JA, n), _m(a, _JB, n), _v(a, _GA, n), _v(a, _GB, n)
    qa, qda, qb, qdb = _v(a, _QA, n), _v(a, _QDA, n), _v(a, _QB, n), _v(a, _QDB, n)
    _task_g(ci, cf, ti, work, qa, qda, a, Ja, ga)
    _task_g(ci, cf, ti, work, qb, qdb, a, Jb, gb)
    Ma, Mb, ha, hb = _m(a, _MA, n), _m(a, _MB, n), _v(a, _HA, n), _v(a, _HB, n)
    Mdot, hdot, gdot = _m(a, _MDOT, n), _v(a, _HDOT, n), _v(a, _GDOT, n)
    qdd, rhs = _v(a, _QDD, n), _v(a, _RHS, n)
    two_dl = 2.0 * dl
    for i in range(n):
        acc = 0.0
        for j in range(n):
            mij = (Ma[i, j] - Mb[i, j]) / two_dl
            Mdot[i, j] = mij
            acc += mij * qdd[j]
        hdot[i] = (ha[i] - hb[i]) / two_dl
        gdot[i] = (ga[i] - gb[i]) / two_dl
        rhs[i] = a[oK + i] * (phi_dot[i] - theta_dot[i]) - acc - hdot[i]
    qddd = _v(a, _QDDD, n)
    if not lu_solve(_m(a, _M0, n), rhs, qddd, _work(a, n)):
        return False
    # pass 2: second derivatives, with the q_ddd terms of the expansion
    qsa, qdsa, qsb, qdsb = _v(a, _QSA, n), _v(a, _QDSA, n), _v(a, _QSB, n), _v(a, _QDSB, n)
    half = 0.5 * dl * dl
    d3 = dl * dl * dl / 6.0
    for i in range(n):
        c3 = d3 * qddd[i]
        c2 = half * qddd[i]
        qsa[i] = qa[i] + c3
        qdsa[i] = qda[i] + c2
        qsb[i] = qb[i] - c3
        qdsb[i] = qdb[i] + c2
    return True


@kernel
def fl_end(ci, cf, ti, work, theta_dot, xd, a):  # pragma: no cover - compiled
    """Stage 3, with Ma, ha, Mb, hb the model at (qsa, qdsa), (qsb, qdsb): J and g there, the
    second differences, the task-space derivatives of the measured motion, the pole placement
    v, q4 = J0^-1 (v - 2 J0_dot q_ddd - J_dd q_dd - g_dd) (q4: the fourth derivative of q),
    phi_dd and u = B phi_dd + tau, T = tau. False: J0 is singular."""
    n = theta_dot.shape[0]
    P = at(_P, n)
    k0, k1, k2, k3, dl = a[P], a[P + 1], a[P + 2], a[P + 3], a[P + 4]
    oang = P + 5
    oK = oang + n
    oB = oK + n
    Ja, Jb, ga, gb = _m(a, _JA, n), _m(a, _JB, n), _v(a, _GA, n), _v(a, _GB, n)
    _task_g(ci, cf, ti, work, _v(a, _QSA, n), _v(a, _QDSA, n), a, Ja, ga)
    _task_g(ci, cf, ti, work, _v(a, _QSB, n), _v(a, _QDSB, n), a, Jb, gb)
    J0, Jd0, x, e = _m(a, _J, n), _m(a, _JD, n), _v(a, _X, n), _v(a, _E, n)
    g0, gdot, qdd, qddd = _v(a, _G0, n), _v(a, _GDOT, n), _v(a, _QDD, n), _v(a, _QDDD, n)
    rhs, q4 = _v(a, _RHS, n), _v(a, _Q4, n)
    d2 = dl * dl
    for i in range(n):
        x1 = 0.0  # x_dot, x_dd, x_ddd of the measured motion
        x2 = 0.0
        x3 = 0.0
        s = 0.0  # (2 J0_dot q_ddd + J_dd q_dd)_i
        for j in range(n):
            J0ij = J0[i, j]
            x1 += J0ij * theta_dot[j]
            x2 += J0ij * qdd[j]
            x3 += J0ij * qddd[j] + Jd0[i, j] * qdd[j]
            Jdd = (Ja[i, j] - 2.0 * J0ij + Jb[i, j]) / d2
            s += 2.0 * Jd0[i, j] * qddd[j] + Jdd * qdd[j]
        x2 += g0[i]
        x3 += gdot[i]
        ei = wrapped(xd[0, i] - x[i], a[oang + i])  # angles wrapped to (-pi, pi]
        e[i] = ei
        v = (
            xd[4, i] + k3 * (xd[3, i] - x3) + k2 * (xd[2, i] - x2) + k1 * (xd[1, i] - x1)
            + k0 * ei
        )  # fmt: skip
        rhs[i] = v - s - (ga[i] - 2.0 * g0[i] + gb[i]) / d2
    if not lu_solve(J0, rhs, q4, _work(a, n)):
        return False
    # phi_dd = q_dd + (M0 q4 + 2 M_dot q_ddd + M_dd q_dd + h_dd) / K, u = B phi_dd + tau
    M0, Mdot, Ma, Mb = _m(a, _M0, n), _m(a, _MDOT, n), _m(a, _MA, n), _m(a, _MB, n)
    h0, ha, hb = _v(a, _H0, n), _v(a, _HA, n), _v(a, _HB, n)
    tau, u, T = _v(a, _TAU, n), _v(a, _U, n), _v(a, _T, n)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            Mdd = (Ma[i, j] - 2.0 * M0[i, j] + Mb[i, j]) / d2
            acc += M0[i, j] * q4[j] + 2.0 * Mdot[i, j] * qddd[j] + Mdd * qdd[j]
        phi_dd = qdd[i] + (acc + (ha[i] - 2.0 * h0[i] + hb[i]) / d2) / a[oK + i]
        u[i] = a[oB + i] * phi_dd + tau[i]
        T[i] = tau[i]
    return True


@kernel
def fl_singular(a, n):  # pragma: no cover - compiled
    """u = NaN (a singular M or J_a: the run reports a non-finite command at this sample),
    T as it was; returns the stored |cos pitch|."""
    u = _v(a, _U, n)
    for i in range(n):
        u[i] = np.nan
    return a[at(_CP, n)]


@kernel
def fl_update(ci, cf, ti, work, theta, theta_dot, phi, phi_dot, xd, t, arena):  # pragma: no cover
    """One update of exact feedback linearization, the compiled law of the protocol
    (:class:`rlfj.controllers.base.CompiledLaw`) on the arena of :data:`FL_ARENA`: the three
    stages with the nominal model's M and h from DART, called natively, at the measurement and
    at the four shifted states in between; what ``FeedbackLinearization.update_reference``
    computes (its module docstring has the equations). Returns task_eval's |cos pitch| at the
    measurement (+inf without orientation rows)."""
    a = arena
    n = theta.shape[0]
    oh = at(_P, n) + 5 + 3 * n
    handle = a[oh : oh + 6 + n]  # the packed_size(n) addresses
    grav = _v(a, _GRAV, n)
    Ma, Mb, ha, hb = _m(a, _MA, n), _m(a, _MB, n), _v(a, _HA, n), _v(a, _HB, n)
    dynamics_at_packed(handle, theta, theta_dot, _m(a, _M0, n), _v(a, _H0, n), grav, _MASS_BIAS)
    if not fl_begin(ci, cf, ti, work, theta, theta_dot, phi, a):
        return fl_singular(a, n)
    dynamics_at_packed(handle, _v(a, _QA, n), _v(a, _QDA, n), Ma, ha, grav, _MASS_BIAS)
    dynamics_at_packed(handle, _v(a, _QB, n), _v(a, _QDB, n), Mb, hb, grav, _MASS_BIAS)
    if not fl_middle(ci, cf, ti, work, theta_dot, phi_dot, a):
        return fl_singular(a, n)
    dynamics_at_packed(handle, _v(a, _QSA, n), _v(a, _QDSA, n), Ma, ha, grav, _MASS_BIAS)
    dynamics_at_packed(handle, _v(a, _QSB, n), _v(a, _QDSB, n), Mb, hb, grav, _MASS_BIAS)
    if not fl_end(ci, cf, ti, work, theta_dot, xd, a):
        return fl_singular(a, n)
    return a[at(_CP, n)]
