"""The Colbaugh-Gallegos update, eqs. (4)-(5), as one compiled kernel (numba).

This is the fast path of :class:`rlfj.controllers.colbaugh_gallegos.ColbaughGallegos`; the
readable numpy implementation there (``update_reference``) is the reference the tests compare
this kernel against, sample by sample.

Every array of the controller lives in one float64 *arena* (fields :data:`ARENA_FIELDS`, then
the constants of :func:`pack_params`), so the compiled update, and the compiled loop body
(:mod:`rlfj.loop_kernel`) that runs it in place, take a handful of arguments (numba's
dispatcher costs ~0.1 us per argument) and index the arena at fixed offsets
(:func:`field_offsets`) instead of building views. Nothing is allocated per call.
"""

from __future__ import annotations

import math

import numpy as np

from rlfj.jit import kernel
from rlfj.kinematics_kernels import task_eval

TWO_PI = 2.0 * math.pi


#: the arena's fields in order: (name, kind) with kind "v" (n,), "m" (n, n) or a fixed length;
#: Fd and Fdd are scratch (F_d and F_d_dot of the last update)
ARENA_FIELDS: tuple[tuple[str, str | int], ...] = (
    ("x", "v"),
    ("J", "m"),
    ("Jdot", "m"),
    ("x_dot", "v"),
    ("e", "v"),
    ("e_dot", "v"),
    ("w", "v"),
    ("f", "v"),
    ("A", "m"),
    ("B", "m"),
    ("pw", "v"),
    ("pf", "v"),
    ("pA", "m"),
    ("pB", "m"),
    ("u", "v"),
    ("T", "v"),
    ("T_d", "v"),
    ("T_d_dot", "v"),
    ("E", "v"),
    ("s", "v"),
    ("norms", 4),
    ("frame_pos", 3),
    ("pending", 1),
    ("Fd", "v"),
    ("Fdd", "v"),
)


def arena_size(n: int) -> int:
    """Length of the arena's state fields (the constants follow)."""
    return sum(n if k == "v" else n * n if k == "m" else int(k) for _, k in ARENA_FIELDS)


def params_size(n: int) -> int:
    """Length of the constants that follow the state fields in the arena (:func:`pack_params`)."""
    return 12 + 4 * n + 1


def pack_params(gains, sigma, beta, bvec, f0, K_hat, dt: float, angular) -> np.ndarray:
    """The controller's constants as one array, stored in the arena after the state fields:
    gains (6: k1, k2, gamma, ka, epsilon, lambda), sigma (3), beta (3), b, f0, K_hat, angular
    (1.0 for angle coordinates) (n each), dt."""
    return np.concatenate(
        [gains, sigma, beta, bvec, f0, K_hat, np.asarray(angular, dtype=float), [float(dt)]]
    )


@kernel(inline="always")
def field_offsets(n):  # pragma: no cover - compiled
    """Start of every field of :data:`ARENA_FIELDS` in the arena, then the end of the state."""
    nn = n * n
    x = 0
    J = x + n
    Jdot = J + nn
    x_dot = Jdot + nn
    e = x_dot + n
    e_dot = e + n
    w = e_dot + n
    f = w + n
    A = f + n
    B = A + nn
    pw = B + nn
    pf = pw + n
    pA = pf + n
    pB = pA + nn
    u = pB + nn
    T = u + n
    T_d = T + n
    T_d_dot = T_d + n
    E = T_d_dot + n
    s = E + n
    norms = s + n
    frame_pos = norms + 4
    pending = frame_pos + 3
    Fd = pending + 1
    Fdd = Fd + n
    end = Fdd + n
    return (
        x, J, Jdot, x_dot, e, e_dot, w, f, A, B, pw, pf, pA, pB,
        u, T, T_d, T_d_dot, E, s, norms, frame_pos, pending, Fd, Fdd, end,
    )  # fmt: skip


@kernel(runtime=True)  # it returns views: numba's runtime counts their references
def unpack(arena, n):  # pragma: no cover - compiled
    """Views of the arena's fields, in the order of :data:`ARENA_FIELDS` (numba returns views
    that share the arena's memory; the controller takes its attributes from these once)."""
    o = field_offsets(n)
    nn = n * n
    return (
        arena[o[0] : o[0] + n],
        arena[o[1] : o[1] + nn].reshape((n, n)),
        arena[o[2] : o[2] + nn].reshape((n, n)),
        arena[o[3] : o[3] + n],
        arena[o[4] : o[4] + n],
        arena[o[5] : o[5] + n],
        arena[o[6] : o[6] + n],
        arena[o[7] : o[7] + n],
        arena[o[8] : o[8] + nn].reshape((n, n)),
        arena[o[9] : o[9] + nn].reshape((n, n)),
        arena[o[10] : o[10] + n],
        arena[o[11] : o[11] + n],
        arena[o[12] : o[12] + nn].reshape((n, n)),
        arena[o[13] : o[13] + nn].reshape((n, n)),
        arena[o[14] : o[14] + n],
        arena[o[15] : o[15] + n],
        arena[o[16] : o[16] + n],
        arena[o[17] : o[17] + n],
        arena[o[18] : o[18] + n],
        arena[o[19] : o[19] + n],
        arena[o[20] : o[20] + 4],
        arena[o[21] : o[21] + 3],
        arena[o[22] : o[22] + 1],
        arena[o[23] : o[23] + n],
        arena[o[24] : o[24] + n],
    )


@kernel
def cg_law(theta, theta_dot, phi, phi_dot, xd, a):  # pragma: no cover - compiled
    """Eqs. (4)-(5) on the arena ``a``: x, J, Jdot must already hold the kinematics at the
    measurement (theta, theta_dot, phi, phi_dot); ``xd`` (5, n) is x_d and its derivatives.

    The filter and adaptive states are first advanced by explicit Euler with the derivatives
    of the previous sample (when ``pending`` is set), then e, e_dot, the new derivatives,
    F_d, F_d_dot, T_d = J^T F_d, its exact derivative, T, E, s and u are formed."""
    n = theta.shape[0]
    (ox, oJ, oJd, oxd, oe, oed, ow, of, oA, oB, opw, opf, opA, opB,
     ou, oT, oTd, oTdd, oE, os, onorm, _ofp, opend, oFd, oFdd, P) = field_offsets(n)  # fmt: skip
    k1, k2, gam, ka, eps, lam = a[P], a[P + 1], a[P + 2], a[P + 3], a[P + 4], a[P + 5]
    s1, s2, s3 = a[P + 6], a[P + 7], a[P + 8]
    b1, b2, b3 = a[P + 9], a[P + 10], a[P + 11]
    ob = P + 12
    of0 = ob + n
    oK = of0 + n
    oang = oK + n
    dt = a[oang + n]
    nn = n * n
    g2 = gam * gam
    if a[opend] == 1.0:  # explicit Euler from the previous sample
        for i in range(n):
            a[ow + i] += dt * a[opw + i]
            a[of + i] += dt * a[opf + i]
        for i in range(nn):
            a[oA + i] += dt * a[opA + i]
            a[oB + i] += dt * a[opB + i]
    a[opend] = 1.0
    c_q = k2 / (k1 * gam)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += a[oJ + i * n + j] * theta_dot[j]
        a[oxd + i] = acc
        ei = xd[0, i] - a[ox + i]
        if a[oang + i] != 0.0:  # angle coordinates: the error wrapped to (-pi, pi]
            ei = math.pi - ((math.pi - ei) % TWO_PI)
        a[oe + i] = ei
        a[oed + i] = xd[1, i] - acc
    nw = 0.0
    nf = 0.0
    nA = 0.0
    nB = 0.0
    for i in range(n):
        wi = a[ow + i]
        fi = a[of + i]
        ei = a[oe + i]
        edi = a[oed + i]
        wd = -2.0 * gam * wi + g2 * edi
        qi = edi + c_q * ei - wi / gam
        fd = -s1 * fi + b1 * qi
        Fd = fi + k1 * g2 * wi + k2 * g2 * ei
        Fdd = fd + k1 * g2 * wd + k2 * g2 * edi
        for j in range(n):
            a_ij = a[oA + i * n + j]
            b_ij = a[oB + i * n + j]
            ad = -s2 * a_ij + b2 * qi * xd[2, j]
            bd = -s3 * b_ij + b3 * qi * xd[1, j]
            Fd += a_ij * xd[2, j] + b_ij * xd[1, j]
            Fdd += ad * xd[2, j] + a_ij * xd[3, j] + bd * xd[1, j] + b_ij * xd[2, j]
            a[opA + i * n + j] = ad
            a[opB + i * n + j] = bd
            nA += a_ij * a_ij
            nB += b_ij * b_ij
        a[opw + i] = wd
        a[opf + i] = fd
        a[oFd + i] = Fd
        a[oFdd + i] = Fdd
        nw += wi * wi
        nf += fi * fi
    for j in range(n):
        td = 0.0
        tdd = 0.0
        for i in range(n):
            Fd = a[oFd + i]
            td += a[oJ + i * n + j] * Fd
            tdd += a[oJd + i * n + j] * Fd + a[oJ + i * n + j] * a[oFdd + i]
        a[oTd + j] = td
        a[oTdd + j] = tdd
        Kh = a[oK + j]
        Tj = Kh * (phi[j] - theta[j])
        Tdot = Kh * (phi_dot[j] - theta_dot[j])
        a[oT + j] = Tj
        Ej = td - Tj
        a[oE + j] = Ej
        sj = (tdd - Tdot) + lam * Ej
        a[os + j] = sj
        r = sj / eps
        if r > 1.0:
            r = 1.0
        elif r < -1.0:
            r = -1.0
        a[ou + j] = a[of0 + j] + a[ob + j] * r + ka * sj
    a[onorm] = math.sqrt(nw)
    a[onorm + 1] = math.sqrt(nf)
    a[onorm + 2] = math.sqrt(nA)
    a[onorm + 3] = math.sqrt(nB)


@kernel
def cg_update(ci, cf, ti, work, theta, theta_dot, phi, phi_dot, xd, arena):  # pragma: no cover
    """One whole update: the compiled kinematics (:func:`rlfj.kinematics_kernels.task_eval`)
    at the measurement into the arena's x, J, Jdot, frame_pos, then :func:`cg_law`. Returns
    task_eval's |cos pitch| of the task frame (+inf without orientation coordinates)."""
    n = theta.shape[0]
    o = field_offsets(n)
    nn = n * n
    c = task_eval(
        ci, cf, ti, work, theta, theta_dot, True,
        arena[o[0] : o[0] + n],
        arena[o[1] : o[1] + nn].reshape((n, n)),
        arena[o[2] : o[2] + nn].reshape((n, n)),
        arena[o[21] : o[21] + 3],
    )  # fmt: skip
    cg_law(theta, theta_dot, phi, phi_dot, xd, arena)
    return c
