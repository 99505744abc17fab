"""The model-based baselines' updates as compiled kernels (numba): singular_perturbation's and
pd_gravity's laws (:class:`rlfj.controllers.base.CompiledLaw`), with the nominal model's M and h
called natively (:func:`rlfj.model.native.dynamics_at_packed`), the task kinematics of
:func:`rlfj.model.kinematics_kernels.task_eval` and the solves of :func:`rlfj.controllers.linalg.
lu_solve`.

These are the fast path of :class:`rlfj.controllers.singular_perturbation.SingularPerturbation`
and :class:`rlfj.controllers.pd_gravity.PdGravity`; the numpy implementations there
(``update_reference``) are the references the tests compare the kernels with. Each law keeps
every array, its state and its constants in one float64 arena (:data:`SP_ARENA`,
:data:`PDG_ARENA`, then the constants of :func:`pack_sp` / :func:`pack_pdg`, the last of them
the nominal model's packed handle), so nothing is allocated per call.

A singular matrix (J_a, in a solve) or, for pd_gravity, a reference x_d out of the nominal
model's reach makes the command NaN, as the Python updates do when they catch the
``LinAlgError`` or ``ModelError``: the run then reports the non-finite command (diverged).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from rlfj._accel.arena import ArenaLayout, at, mat
from rlfj._accel.jit import kernel
from rlfj.controllers.linalg import lu_solve
from rlfj.model.kinematics import TaskSpace
from rlfj.model.kinematics_kernels import task_eval
from rlfj.model.native import BIAS, MASS, dynamics_at_packed, packed_size

if TYPE_CHECKING:
    from rlfj.controllers.base import NominalModel

F64 = NDArray[np.float64]

TWO_PI = 2.0 * math.pi
#: dynamics_at_packed's ``which``, passed as np.int64(...): an int, not a literal (one compile)
_MASS_BIAS = MASS | BIAS

#: singular_perturbation's arena: the outputs (u, T, T_d), then scratch (the kinematics at the
#: measurement, e, the solve's right-hand side and q_dd_r, the model's M, h, g, and the solve's
#: n x (n + 1) work array, which spans the fields W and W_tail)
SP_ARENA = ArenaLayout(
    ("u", "v"),
    ("T", "v"),
    ("T_d", "v"),
    ("x", "v"),
    ("J", "m"),
    ("Jd", "m"),
    ("e", "v"),
    ("rhs", "v"),
    ("qdd", "v"),
    ("M", "m"),
    ("h", "v"),
    ("g", "v"),
    ("W", "m"),
    ("W_tail", "v"),
    ("frame_pos", 3),
)
#: the recorded groups singular_perturbation feeds, by field
SP_GROUPS: dict[str, str | tuple[str, int]] = {"T": "T", "T_d": "T_d"}

#: pd_gravity's arena: the outputs (u, T, T_d, E, q_d, phi_d), the state (the joint reference
#: q, q_dot, q_ddot, tau_d at k, k - 1, k - 2, the sample count k, the reference's ``started``
#: flag), then scratch (the kinematics at q_d, the residual, the Newton step, a right-hand
#: side, a zero vector, M, h, g, and the solves' n x (n + 1) work, over W and W_tail)
PDG_ARENA = ArenaLayout(
    ("u", "v"),
    ("T", "v"),
    ("T_d", "v"),
    ("E", "v"),
    ("q_d", "v"),
    ("phi_d", "v"),
    ("q", "v"),
    ("qd", "v"),
    ("qdd", "v"),
    ("hist0", "v"),
    ("hist1", "v"),
    ("hist2", "v"),
    ("k", 1),
    ("started", 1),
    ("x", "v"),
    ("r", "v"),
    ("dq", "v"),
    ("rhs", "v"),
    ("zero", "v"),
    ("J", "m"),
    ("Jd", "m"),
    ("M", "m"),
    ("h", "v"),
    ("g", "v"),
    ("W", "m"),
    ("W_tail", "v"),
    ("frame_pos", 3),
)
#: the fields of pd_gravity's arena that carry state from one update to the next
PDG_STATE = ("q", "qd", "qdd", "hist0", "hist1", "hist2", "k", "started")
#: the recorded groups pd_gravity feeds, by field
PDG_GROUPS: dict[str, str | tuple[str, int]] = {
    "T": "T",
    "T_d": "T_d",
    "E": "E",
    "q_d": "q_d",
    "phi_d": "phi_d",
}

# each field's offset polynomial, frozen by numba in the kernels below (rlfj._accel.arena.at)
_SU, _ST, _STD, _SX, _SJ, _SJD = (SP_ARENA.coeffs(a) for a in ("u", "T", "T_d", "x", "J", "Jd"))
_SE, _SRHS, _SQDD, _SM, _SH, _SG = (SP_ARENA.coeffs(a) for a in ("e", "rhs", "qdd", "M", "h", "g"))
_SW, _SFP = (SP_ARENA.coeffs(a) for a in ("W", "frame_pos"))
_SP = SP_ARENA.end_coeffs()  # the constants follow the fields

_PU, _PT, _PTD, _PE, _PQD, _PPHID = (
    PDG_ARENA.coeffs(a) for a in ("u", "T", "T_d", "E", "q_d", "phi_d")
)
_PQ, _PQDOT, _PQDD = (PDG_ARENA.coeffs(a) for a in ("q", "qd", "qdd"))
_PH0, _PH1, _PH2, _PK, _PSTART = (
    PDG_ARENA.coeffs(a) for a in ("hist0", "hist1", "hist2", "k", "started")
)
_PX, _PR, _PDQ, _PRHS, _PZERO = (PDG_ARENA.coeffs(a) for a in ("x", "r", "dq", "rhs", "zero"))
_PJ, _PJD, _PM, _PHH, _PG = (PDG_ARENA.coeffs(a) for a in ("J", "Jd", "M", "h", "g"))
_PW, _PFP = (PDG_ARENA.coeffs(a) for a in ("W", "frame_pos"))
_PP = PDG_ARENA.end_coeffs()

#: the joint reference's Newton tolerance and iterations (as rlfj.controllers.common's)
IK_TOL, IK_MAX_ITER = 1e-12, 8
#: what :func:`joint_reference` returns
IK_OK, IK_SINGULAR, IK_UNREACHABLE = 0, 1, 2


def sp_params_size(n: int) -> int:
    """Length of singular_perturbation's constants (:func:`pack_sp`)."""
    return 6 * n + packed_size(n)


def pdg_params_size(n: int) -> int:
    """Length of pd_gravity's constants (:func:`pack_pdg`)."""
    return 5 * n + 3 + packed_size(n)


def pack_sp(kp: F64, kd: F64, kv: F64, K: F64, B: F64, angular: F64, handle: F64) -> F64:
    """singular_perturbation's constants, stored after its fields: kp, kd, kv, the nominal
    K and B, ``angular`` (1.0 for an angle coordinate) (n each), the model's packed handle."""
    return np.concatenate([kp, kd, kv, K, B, angular, handle]).astype(float)


def pack_pdg(
    kp: F64, kd: F64, K: F64, B: F64, angular: F64, dt: float, tol: float, max_iter: int, handle
) -> F64:
    """pd_gravity's constants, stored after its fields: kp, kd, the nominal K and B,
    ``angular`` (n each), the sample period dt, the joint reference's Newton tolerance and
    iteration count, the model's packed handle."""
    return np.concatenate(
        [kp, kd, K, B, angular, [float(dt), float(tol), float(max_iter)], handle]
    ).astype(float)


def same_kinematics(model_task: TaskSpace, task: TaskSpace) -> bool:
    """Whether the nominal model's compiled task kinematics are the controller's own (the
    ones the loop hands a law: ``context.task.kernel_args``): both compiled, with the same
    chain and task program. A nominal model of another URDF has other kinematics."""
    if not (model_task.compiled and task.compiled):
        return False
    a, b = model_task.kernel_args, task.kernel_args
    return (
        all(x.dtype == y.dtype and np.array_equal(x, y) for x, y in zip(a[:3], b[:3], strict=True))
        and a[3].shape == b[3].shape
        and np.array_equal(model_task.angular, task.angular)
    )


def native_handle(model: NominalModel) -> F64 | None:
    """The nominal model's packed native dynamics (:meth:`rlfj.model.native.NativeDynamics.
    packed`), or None when DART's functions cannot be called natively."""
    nd = getattr(model.dynamics, "_native", None)
    if nd is None:
        return None
    try:
        return nd.packed()
    except ValueError:
        return None


@kernel(inline="always")
def wrapped(e, angular):  # pragma: no cover - compiled
    """An error coordinate ``e``, wrapped to (-pi, pi] when ``angular`` is not 0
    (:func:`rlfj.model.kinematics.wrap_angle`)."""
    if angular != 0.0:
        return math.pi - ((math.pi - e) % TWO_PI)
    return e


@kernel
def joint_reference(  # pragma: no cover - compiled
    ci, cf, ti, work, xd, seed, dt, tol, max_iter, angular, q, qd, qdd, started, x, r, dq,
    rhs, zero, J, Jd, frame_pos, W,
):  # fmt: skip
    """:meth:`rlfj.controllers.common.JointReference.update` on arrays: q_d by Newton's
    method, warm-started at the previous sample's second-order prediction (at ``seed`` when
    ``started[0]`` is 0, which it then sets), then q_d_dot from J_a q_d_dot = x_d_dot and
    q_d_ddot from J_a q_d_ddot = x_d_ddot - J_a_dot q_d_dot, into q, qd, qdd. Returns
    :data:`IK_OK`, :data:`IK_SINGULAR` (a solve met a singular J_a) or
    :data:`IK_UNREACHABLE` (Newton's method left a residual: x_d out of reach)."""
    n = q.shape[0]
    # want_d computed, not a literal True/False: numba compiles a callee again for each literal
    # argument value, and with it the whole kinematics tree (see cg_kernel.cg_update)
    no_d, want_d = n < 0, n >= 0
    if started[0] == 0.0:
        for i in range(n):
            q[i] = seed[i]
        started[0] = 1.0
    else:
        c2 = 0.5 * dt * dt
        for i in range(n):
            q[i] += dt * qd[i] + c2 * qdd[i]
    tol2 = tol * tol
    rr = 0.0
    converged = False
    for _ in range(max_iter):
        task_eval(ci, cf, ti, work, q, zero, no_d, x, J, Jd, frame_pos)
        rr = 0.0
        for i in range(n):
            ri = wrapped(xd[0, i] - x[i], angular[i])
            r[i] = ri
            rr += ri * ri
        if rr < tol2:
            converged = True
            break
        if not lu_solve(J, r, dq, W):
            return IK_SINGULAR
        for i in range(n):
            q[i] += dq[i]
    if not converged and rr > 1e-12:
        return IK_UNREACHABLE
    task_eval(ci, cf, ti, work, q, zero, no_d, x, J, Jd, frame_pos)
    if not lu_solve(J, xd[1], qd, W):
        return IK_SINGULAR
    task_eval(ci, cf, ti, work, q, qd, want_d, x, J, Jd, frame_pos)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += Jd[i, j] * qd[j]
        rhs[i] = xd[2, i] - acc
    if not lu_solve(J, rhs, qdd, W):
        return IK_SINGULAR
    return IK_OK


@kernel
def sp_update(ci, cf, ti, work, theta, theta_dot, phi, phi_dot, xd, t, a):  # pragma: no cover
    """singular_perturbation's update (:mod:`rlfj.controllers.singular_perturbation`) on its
    arena ``a``: M, h of the nominal model at the measurement, x, J_a, J_a_dot there,
    e = x_d - x (angles wrapped), e_dot = x_d_dot - J_a theta_dot, a = x_d_dd + Kd e_dot + Kp e,
    q_dd_r = J_a^-1 (a - J_a_dot theta_dot), u_s = (M + B) q_dd_r + h (T_d),
    u = u_s + Kv (theta_dot - phi_dot) and T = K (phi - theta). A singular J_a: u = NaN (T, T_d
    left as they were). Returns task_eval's |cos pitch| at the measurement."""
    n = theta.shape[0]
    ou, oT, oTd, ox = at(_SU, n), at(_ST, n), at(_STD, n), at(_SX, n)
    oJ, oJd, oe, orhs = at(_SJ, n), at(_SJD, n), at(_SE, n), at(_SRHS, n)
    oqdd, oM, oh, og = at(_SQDD, n), at(_SM, n), at(_SH, n), at(_SG, n)
    oW, ofp, P = at(_SW, n), at(_SFP, n), at(_SP, n)
    okp, okd, okv, oK, oB, oang = P, P + n, P + 2 * n, P + 3 * n, P + 4 * n, P + 5 * n
    ohd = P + 6 * n
    M = mat(a, oM, n, n)
    J = mat(a, oJ, n, n)
    Jd = mat(a, oJd, n, n)
    qdd = a[oqdd : oqdd + n]
    dynamics_at_packed(
        a[ohd : ohd + 6 + n],
        theta,
        theta_dot,
        M,
        a[oh : oh + n],
        a[og : og + n],
        np.int64(_MASS_BIAS),
    )
    c = task_eval(
        ci, cf, ti, work, theta, theta_dot, n >= 0, a[ox : ox + n], J, Jd, a[ofp : ofp + 3]
    )
    for i in range(n):
        xdot = 0.0
        jdq = 0.0
        for j in range(n):
            xdot += J[i, j] * theta_dot[j]
            jdq += Jd[i, j] * theta_dot[j]
        ei = wrapped(xd[0, i] - a[ox + i], a[oang + i])
        a[oe + i] = ei
        edi = xd[1, i] - xdot
        acc = xd[2, i] + a[okd + i] * edi + a[okp + i] * ei
        a[orhs + i] = acc - jdq
    if not lu_solve(J, a[orhs : orhs + n], qdd, mat(a, oW, n, n + 1)):
        for i in range(n):
            a[ou + i] = np.nan
        return c
    for i in range(n):
        us = 0.0
        for j in range(n):
            us += M[i, j] * qdd[j]
        us = us + a[oB + i] * qdd[i] + a[oh + i]
        a[oTd + i] = us
        a[ou + i] = (theta_dot[i] - phi_dot[i]) * a[okv + i] + us
        a[oT + i] = a[oK + i] * (phi[i] - theta[i])
    return c


@kernel
def pdg_update(ci, cf, ti, work, theta, theta_dot, phi, phi_dot, xd, t, a):  # pragma: no cover
    """pd_gravity's update (:mod:`rlfj.controllers.pd_gravity`) on its arena ``a``: the joint
    reference (:func:`joint_reference`, seeded at theta), tau_d = M(q_d) q_d_dd +
    h(q_d, q_d_dot), its backward differences over the samples, phi_d = q_d + K^-1 tau_d and
    u = tau_d + B phi_d_dd + Kp (phi_d - phi) + Kd (phi_d_dot - phi_dot), with T = K (phi - theta)
    and E = T_d - T. A singular J_a or an unreachable x_d: u = NaN (the reference's state as
    far as it got, the rest left as it was). Returns +inf (no task evaluation at the
    measurement)."""
    n = theta.shape[0]
    ou, oT, oTd, oE, oqd_, ophid = (
        at(_PU, n), at(_PT, n), at(_PTD, n), at(_PE, n), at(_PQD, n), at(_PPHID, n)
    )  # fmt: skip
    oq, oqdot, oqdd = at(_PQ, n), at(_PQDOT, n), at(_PQDD, n)
    oh0, oh1, oh2, ok, ost = at(_PH0, n), at(_PH1, n), at(_PH2, n), at(_PK, n), at(_PSTART, n)
    ox, orr, odq, orhs, oz = at(_PX, n), at(_PR, n), at(_PDQ, n), at(_PRHS, n), at(_PZERO, n)
    oJ, oJd, oM, oh, og = at(_PJ, n), at(_PJD, n), at(_PM, n), at(_PHH, n), at(_PG, n)
    oW, ofp, P = at(_PW, n), at(_PFP, n), at(_PP, n)
    okp, okd, oK, oB, oang = P, P + n, P + 2 * n, P + 3 * n, P + 4 * n
    odt = P + 5 * n
    dt, tol, max_iter = a[odt], a[odt + 1], np.int64(a[odt + 2])
    ohd = odt + 3
    q, qd, qdd = a[oq : oq + n], a[oqdot : oqdot + n], a[oqdd : oqdd + n]
    status = joint_reference(
        ci, cf, ti, work, xd, theta, dt, tol, max_iter, a[oang : oang + n], q, qd, qdd,
        a[ost : ost + 1], a[ox : ox + n], a[orr : orr + n], a[odq : odq + n],
        a[orhs : orhs + n], a[oz : oz + n], mat(a, oJ, n, n),
        mat(a, oJd, n, n), a[ofp : ofp + 3],
        mat(a, oW, n, n + 1),
    )  # fmt: skip
    if status != IK_OK:
        for i in range(n):
            a[ou + i] = np.nan
        return math.inf
    M = mat(a, oM, n, n)
    dynamics_at_packed(
        a[ohd : ohd + 6 + n], q, qd, M, a[oh : oh + n], a[og : og + n], np.int64(_MASS_BIAS)
    )
    k = np.int64(a[ok])
    a[ok] = float(k + 1)
    dt2 = dt * dt
    for i in range(n):
        tau = 0.0
        for j in range(n):
            tau += M[i, j] * qdd[j]
        tau = tau + a[oh + i]
        a[oh2 + i] = a[oh1 + i]
        a[oh1 + i] = a[oh0 + i]
        a[oh0 + i] = tau
        h0, h1, h2 = tau, a[oh1 + i], a[oh2 + i]
        tau_dot = (h0 - h1) / dt if k >= 1 else 0.0 * tau
        tau_dd = (h0 - 2.0 * h1 + h2) / dt2 if k >= 2 else 0.0 * tau
        Ki = a[oK + i]
        phi_d = q[i] + tau / Ki
        phi_d_dot = qd[i] + tau_dot / Ki
        phi_d_dd = qdd[i] + tau_dd / Ki
        a[ophid + i] = phi_d
        ui = (phi_d - phi[i]) * a[okp + i]
        ui += a[okd + i] * (phi_d_dot - phi_dot[i])
        ui += tau + a[oB + i] * phi_d_dd
        a[ou + i] = ui
        a[oqd_ + i] = q[i]
        a[oTd + i] = tau
        Ti = Ki * (phi[i] - theta[i])
        a[oT + i] = Ti
        a[oE + i] = tau - Ti
    return math.inf
