"""The Colbaugh-Gallegos update, eqs. (4)-(5), as one compiled kernel (numba).

This is the fast path of :class:`rlfj.controllers.colbaugh_gallegos.ColbaughGallegos`; the
readable numpy implementation there (``update_reference``) is the reference the tests compare
this kernel against, sample by sample.

Every array of the controller lives in one float64 *arena* (the layout :data:`CG_ARENA`,
declared once, then the constants of :func:`pack_params`), so the compiled update, and the
compiled loop body (:mod:`rlfj.loop.compiled`) that runs it in place, take a handful of
arguments and index the arena at offsets folded at compile time (:func:`rlfj._accel.arena.at`)
instead of building views. Nothing is allocated per call.
"""

from __future__ import annotations

import math

import numpy as np

from rlfj._accel.arena import ArenaLayout, at, mat
from rlfj._accel.jit import kernel
from rlfj.model.kinematics_kernels import task_eval

TWO_PI = 2.0 * math.pi


#: the arena's fields in order (the one declaration of this layout); Fd and Fdd are scratch
#: (F_d and F_d_dot of the last update)
CG_ARENA = ArenaLayout(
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
ARENA_FIELDS = CG_ARENA.fields

# each field's offset polynomial, frozen by numba in the kernels below (rlfj._accel.arena.at)
_X, _J, _JD, _XD = (CG_ARENA.coeffs(a) for a in ("x", "J", "Jdot", "x_dot"))
_E, _ED, _W, _F, _A, _B = (CG_ARENA.coeffs(a) for a in ("e", "e_dot", "w", "f", "A", "B"))
_PW, _PF, _PA, _PB = (CG_ARENA.coeffs(a) for a in ("pw", "pf", "pA", "pB"))
_U, _T, _TD, _TDD = (CG_ARENA.coeffs(a) for a in ("u", "T", "T_d", "T_d_dot"))
_EE, _S, _NORMS, _FP = (CG_ARENA.coeffs(a) for a in ("E", "s", "norms", "frame_pos"))
_PEND, _FD, _FDD = (CG_ARENA.coeffs(a) for a in ("pending", "Fd", "Fdd"))
_P = CG_ARENA.end_coeffs()  # the constants follow the fields

#: recorder group -> the arena field that feeds it (the loop's gather map; (field, element)
#: for a scalar group taken from a longer field)
CG_GROUPS: dict[str, str | tuple[str, int]] = {
    "u": "u",
    "x": "x",
    "x_dot": "x_dot",
    "e": "e",
    "e_dot": "e_dot",
    "p": "frame_pos",
    "T": "T",
    "T_d": "T_d",
    "T_d_dot": "T_d_dot",
    "E": "E",
    "s": "s",
    "w": "w",
    "f": "f",
    "A": "A",
    "B": "B",
    "w_norm": ("norms", 0),
    "f_norm": ("norms", 1),
    "A_norm": ("norms", 2),
    "B_norm": ("norms", 3),
}


def arena_size(n: int) -> int:
    """Length of the arena's state fields (the constants follow)."""
    return CG_ARENA.size(n)


def unpack(arena: np.ndarray, n: int) -> tuple[np.ndarray, ...]:
    """Views of the arena's fields, in the order of :data:`ARENA_FIELDS`."""
    return tuple(CG_ARENA.views(arena, n).values())


def params_size(n: int) -> int:
    """Length of the constants that follow the state fields in the arena (:func:`pack_params`)."""
    return 12 + 4 * n + 2


def pack_params(
    gains, sigma, beta, bvec, f0, K_hat, dt: float, angular, rigid: bool = False
) -> np.ndarray:
    """The controller's constants as one array, stored in the arena after the state fields:
    gains (6: k1, k2, gamma, ka, epsilon, lambda), sigma (3), beta (3), b, f0, K_hat, angular
    (1.0 for angle coordinates) (n each), dt, and ``rigid`` (1.0: the torque loop is dropped,
    u = T_d + f0, the law of :mod:`rlfj.controllers.rigid_pbac`)."""
    return np.concatenate(
        [
            gains, sigma, beta, bvec, f0, K_hat, np.asarray(angular, dtype=float),
            [float(dt), 1.0 if rigid else 0.0],
        ]
    )  # fmt: skip


@kernel
def cg_law(theta, theta_dot, phi, phi_dot, xd, a):  # pragma: no cover - compiled
    """Eqs. (4)-(5) on the arena ``a``: x, J, Jdot must already hold the kinematics at the
    measurement (theta, theta_dot, phi, phi_dot); ``xd`` (5, n) is x_d and its derivatives.

    The filter and adaptive states are first advanced by explicit Euler with the derivatives
    of the previous sample (when ``pending`` is set), then e, e_dot, the new derivatives,
    F_d, F_d_dot, T_d = J^T F_d, its exact derivative, T, E, s and u are formed."""
    n = theta.shape[0]
    ox, oJ, oJd, oxd = at(_X, n), at(_J, n), at(_JD, n), at(_XD, n)
    oe, oed, ow, of = at(_E, n), at(_ED, n), at(_W, n), at(_F, n)
    oA, oB, opw, opf, opA, opB = (
        at(_A, n),
        at(_B, n),
        at(_PW, n),
        at(_PF, n),
        at(_PA, n),
        at(_PB, n),
    )
    ou, oT, oTd, oTdd = at(_U, n), at(_T, n), at(_TD, n), at(_TDD, n)
    oE, os, onorm, opend = at(_EE, n), at(_S, n), at(_NORMS, n), at(_PEND, n)
    oFd, oFdd, P = at(_FD, n), at(_FDD, n), at(_P, n)
    k1, k2, gam, ka, eps, lam = a[P], a[P + 1], a[P + 2], a[P + 3], a[P + 4], a[P + 5]
    s1, s2, s3 = a[P + 6], a[P + 7], a[P + 8]
    b1, b2, b3 = a[P + 9], a[P + 10], a[P + 11]
    ob = P + 12
    of0 = ob + n
    oK = of0 + n
    oang = oK + n
    dt = a[oang + n]
    rigid = a[oang + n + 1] != 0.0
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
        if rigid:  # u = T_d + f0 (rigid_pbac)
            a[ou + j] = td + a[of0 + j]
        else:
            a[ou + j] = a[of0 + j] + a[ob + j] * r + ka * sj
    a[onorm] = math.sqrt(nw)
    a[onorm + 1] = math.sqrt(nf)
    a[onorm + 2] = math.sqrt(nA)
    a[onorm + 3] = math.sqrt(nB)


@kernel
def cg_update(ci, cf, ti, work, theta, theta_dot, phi, phi_dot, xd, t, arena):  # pragma: no cover
    """One whole update, the compiled law of the protocol (:class:`rlfj.controllers.base.
    CompiledLaw`): the compiled kinematics (:func:`rlfj.model.kinematics_kernels.task_eval`) at the
    measurement into the arena's x, J, Jdot, frame_pos, then :func:`cg_law`. Returns
    task_eval's |cos pitch| of the task frame (+inf without orientation coordinates)."""
    n = theta.shape[0]
    ox, oJ, oJd, ofp = at(_X, n), at(_J, n), at(_JD, n), at(_FP, n)
    # want_d is True computed, not a literal: numba compiles a callee again for each literal
    # argument value, and with it the whole kinematics tree (seconds of a first run)
    c = task_eval(
        ci, cf, ti, work, theta, theta_dot, n >= 0,
        arena[ox : ox + n],
        mat(arena, oJ, n, n),
        mat(arena, oJd, n, n),
        arena[ofp : ofp + 3],
    )  # fmt: skip
    cg_law(theta, theta_dot, phi, phi_dot, xd, arena)
    return c
