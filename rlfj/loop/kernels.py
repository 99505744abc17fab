"""The kernels both loop bodies call: ||e||, sigma_min(J_a) of a stack by one-sided Jacobi,
and the true task signals (:data:`LOOP_TASK`) by the compiled kinematics.

:mod:`rlfj.loop.sim` (the Python reference body and the flush) and :mod:`rlfj.loop.compiled`
(the compiled body) both import them from here, so that the reference body does not import the
compiled one, and each records what the other records, bit for bit.
"""

from __future__ import annotations

import math

from rlfj._accel.arena import ArenaLayout, at, mat
from rlfj._accel.jit import kernel
from rlfj.controllers.cg_kernel import TWO_PI
from rlfj.model.kinematics_kernels import task_eval

#: the loop's own task signals (true state), when the law's are not those
LOOP_TASK = ArenaLayout(
    ("x", "v"),
    ("J", "m"),
    ("Jdot", "m"),
    ("x_dot", "v"),
    ("e", "v"),
    ("e_dot", "v"),
    ("frame_pos", 3),
    ("angular", "v"),
)
_LX, _LJ, _LJD, _LXD = (LOOP_TASK.coeffs(a) for a in ("x", "J", "Jdot", "x_dot"))
_LE, _LED, _LFP, _LANG = (LOOP_TASK.coeffs(a) for a in ("e", "e_dot", "frame_pos", "angular"))
_LEND = LOOP_TASK.end_coeffs()


@kernel
def norm(v):  # pragma: no cover - compiled
    """Euclidean norm, summed in order (both loop bodies record ||e|| with this)."""
    s = 0.0
    for i in range(v.shape[0]):
        s += v[i] * v[i]
    return math.sqrt(s)


#: a Jacobi sweep whose largest coupling (cos^2 of the angle between two columns) was below
#: this is the last: the columns' norms are then exact to it, below rounding
_JACOBI_LAST2 = 1e-16
#: a pair coupled less than this (cos^2) is left alone (rotating it would change the norms by
#: that fraction)
_JACOBI_SKIP2 = 1e-20
#: below this |tan 2 angle| a rotation is computed to first order in the angle (its error,
#: the angle's cube, ~1e-12 of it, is corrected by the next sweep)
_SMALL_ANGLE = 1e-4
#: samples between re-orthonormalizations of the carried singular vectors
_REORTHO_EVERY = 8


@kernel
def sigma_min_stack(J, V, A, nrm, out, k0):  # pragma: no cover - compiled
    """Smallest singular value of each (n, n) matrix of the stack ``J`` into ``out`` (NaN for
    a matrix with a non-finite entry), by one-sided Jacobi (Hestenes): the columns of
    A = J V are made orthogonal by plane rotations, which are accumulated into V; the
    singular values are then the columns' norms. ``V`` (n x n, row p the p-th right singular
    vector) carries the vectors from one matrix to the next: J_a changes little between
    control samples, so A starts nearly orthogonal and two sweeps finish it. ``A`` is n x n
    work (row p the p-th column of J V). Jacobi's singular values are accurate to a few units
    in the last place, small ones included (Demmel & Veselic 1992). ``nrm`` (n) is work.
    ``k0`` is the first matrix's index in its batch: V is orthonormalized again at every
    :data:`_REORTHO_EVERY`-th index, so a batch taken in pieces gives the values it gives
    whole."""
    m = J.shape[0]
    n = J.shape[1]
    for k in range(m):
        finite = True
        for i in range(n):
            for j in range(n):
                if not math.isfinite(J[k, i, j]):
                    finite = False
        if not finite:
            out[k] = math.nan
            continue
        if (k0 + k) % _REORTHO_EVERY == 0:
            _orthonormalize(V)
        for p in range(n):
            for i in range(n):
                s = 0.0
                for c in range(n):
                    s += J[k, i, c] * V[p, c]
                A[p, i] = s
        for p in range(n):  # the columns' squared norms, kept up to date by the rotations
            s = 0.0
            for i in range(n):
                s += A[p, i] * A[p, i]
            nrm[p] = s
        for _sweep in range(60):
            largest = 0.0
            for p in range(n - 1):
                for q in range(p + 1, n):
                    gamma = 0.0
                    for i in range(n):
                        gamma += A[p, i] * A[q, i]
                    alpha = nrm[p]
                    beta = nrm[q]
                    g2 = gamma * gamma
                    ab = alpha * beta
                    if ab > 0.0 and g2 > largest * ab:
                        largest = g2 / ab
                    if not g2 > _JACOBI_SKIP2 * ab:  # changes the norms by that: nothing
                        continue
                    gap = beta - alpha
                    if abs(gamma) < _SMALL_ANGLE * abs(gap):
                        # tan of the angle to first order (exact to its cube), cos to second
                        t = gamma / gap
                        cs = 1.0 - 0.5 * t * t
                    else:
                        zeta = gap / (2.0 * gamma)
                        t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                        cs = 1.0 / math.sqrt(1.0 + t * t)
                    sn = cs * t
                    for i in range(n):
                        a = A[p, i]
                        b = A[q, i]
                        A[p, i] = cs * a - sn * b
                        A[q, i] = sn * a + cs * b
                    for i in range(n):
                        a = V[p, i]
                        b = V[q, i]
                        V[p, i] = cs * a - sn * b
                        V[q, i] = sn * a + cs * b
                    nrm[p] = alpha - t * gamma
                    nrm[q] = beta + t * gamma
            if not largest > _JACOBI_LAST2:  # (NaN: nothing more to do either)
                break
        smin = math.inf
        for p in range(n):  # the norms afresh (the updates above drift by rounding)
            s = 0.0
            for i in range(n):
                s += A[p, i] * A[p, i]
            if s < smin:
                smin = s
        out[k] = math.sqrt(smin)


@kernel
def _orthonormalize(V):  # pragma: no cover - compiled
    """V's rows made orthonormal again (modified Gram-Schmidt, twice), against the drift of
    accumulated rotations; the identity if that fails (V was not of full rank)."""
    n = V.shape[0]
    ok = True
    for _rep in range(2):
        for j in range(n):
            for c in range(j):
                d = 0.0
                for i in range(n):
                    d += V[c, i] * V[j, i]
                for i in range(n):
                    V[j, i] -= d * V[c, i]
            s = 0.0
            for i in range(n):
                s += V[j, i] * V[j, i]
            if not (s > 1e-12):
                ok = False
                break
            s = math.sqrt(s)
            for i in range(n):
                V[j, i] /= s
        if not ok:
            break
    if not ok:
        for i in range(n):
            for j in range(n):
                V[i, j] = 1.0 if i == j else 0.0


@kernel
def task_signals(ci, cf, ti, work, theta, theta_dot, xd, a):  # pragma: no cover - compiled
    """The true task signals into ``a`` (:data:`LOOP_TASK`): x, J_a and the task frame's origin
    by the compiled kinematics, x_dot = J_a theta_dot, e = x_d - x (angles wrapped to
    (-pi, pi]) and e_dot = x_d_dot - x_dot. Both loop bodies record these when the controller's
    own are not the truth. Returns task_eval's |cos pitch|."""
    n = theta.shape[0]
    ox, oJ, oJd, oxd = at(_LX, n), at(_LJ, n), at(_LJD, n), at(_LXD, n)
    oe, oed, ofp, oang = at(_LE, n), at(_LED, n), at(_LFP, n), at(_LANG, n)
    c = task_eval(
        ci, cf, ti, work, theta, theta_dot, n < 0,  # False, not a literal (see cg_update)
        a[ox : ox + n],
        mat(a, oJ, n, n),
        mat(a, oJd, n, n),
        a[ofp : ofp + 3],
    )  # fmt: skip
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += a[oJ + i * n + j] * theta_dot[j]
        a[oxd + i] = acc
        ei = xd[0, i] - a[ox + i]
        if a[oang + i] != 0.0:
            ei = math.pi - ((math.pi - ei) % TWO_PI)
        a[oe + i] = ei
        a[oed + i] = xd[1, i] - acc
    return c
