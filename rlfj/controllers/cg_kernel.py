"""The Colbaugh-Gallegos update, eqs. (4)-(5), as one compiled kernel (numba).

This is the fast path of :class:`rlfj.controllers.colbaugh_gallegos.ColbaughGallegos`; the
readable numpy implementation there (``update_reference``) is the reference the tests compare
this kernel against, sample by sample. Every argument is an array owned by the controller and
written in place; nothing is allocated per call.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TWO_PI = 2.0 * math.pi


@njit(cache=True, nogil=True)
def cg_step(
    theta,
    theta_dot,
    phi,
    phi_dot,  # measurement (n,)
    x,
    J,
    Jdot,  # h_a, J_a, J_a_dot at the measurement
    xd,  # (5, n): x_d and its derivatives
    angular,  # (n,) bool: angle coordinates, whose error is wrapped to (-pi, pi]
    w,
    f,
    A,
    B,  # controller states (n,), (n,), (n, n), (n, n)
    pw,
    pf,
    pA,
    pB,  # their derivatives from the previous sample
    pending,  # (1,) int: 1 when pw..pB hold a derivative to integrate
    gains,  # (6,): k1, k2, gamma, ka, epsilon, lambda
    sigma,
    beta,  # (3,)
    bvec,
    f0,
    K_hat,  # (n,)
    dt,
    x_dot,
    e,
    e_dot,
    u,
    T,
    T_d,
    T_d_dot,
    E,
    s,
    norms,  # outputs
):
    n = x.shape[0]
    k1, k2, gam, ka, eps, lam = gains[0], gains[1], gains[2], gains[3], gains[4], gains[5]
    g2 = gam * gam
    if pending[0] == 1:  # explicit Euler from the previous sample
        for i in range(n):
            w[i] += dt * pw[i]
            f[i] += dt * pf[i]
            for j in range(n):
                A[i, j] += dt * pA[i, j]
                B[i, j] += dt * pB[i, j]
    pending[0] = 1
    c_q = k2 / (k1 * gam)
    s1, s2, s3 = sigma[0], sigma[1], sigma[2]
    b1, b2, b3 = beta[0], beta[1], beta[2]
    # F_d and F_d_dot accumulate in T_d_dot's and E's storage first: reuse u as scratch
    nw = 0.0
    nf = 0.0
    nA = 0.0
    nB = 0.0
    F_d = np.empty(n)
    F_dd = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += J[i, j] * theta_dot[j]
        x_dot[i] = acc
        ei = xd[0, i] - x[i]
        if angular[i]:
            ei = math.pi - ((math.pi - ei) % TWO_PI)
        e[i] = ei
        e_dot[i] = xd[1, i] - acc
    for i in range(n):
        wi = w[i]
        fi = f[i]
        wd = -2.0 * gam * wi + g2 * e_dot[i]
        qi = e_dot[i] + c_q * e[i] - wi / gam
        fd = -s1 * fi + b1 * qi
        Fd = fi + k1 * g2 * wi + k2 * g2 * e[i]
        Fdd = fd + k1 * g2 * wd + k2 * g2 * e_dot[i]
        for j in range(n):
            a_ij = A[i, j]
            b_ij = B[i, j]
            ad = -s2 * a_ij + b2 * qi * xd[2, j]
            bd = -s3 * b_ij + b3 * qi * xd[1, j]
            Fd += a_ij * xd[2, j] + b_ij * xd[1, j]
            Fdd += ad * xd[2, j] + a_ij * xd[3, j] + bd * xd[1, j] + b_ij * xd[2, j]
            pA[i, j] = ad
            pB[i, j] = bd
            nA += a_ij * a_ij
            nB += b_ij * b_ij
        pw[i] = wd
        pf[i] = fd
        F_d[i] = Fd
        F_dd[i] = Fdd
        nw += wi * wi
        nf += fi * fi
    for j in range(n):
        td = 0.0
        tdd = 0.0
        for i in range(n):
            td += J[i, j] * F_d[i]
            tdd += Jdot[i, j] * F_d[i] + J[i, j] * F_dd[i]
        T_d[j] = td
        T_d_dot[j] = tdd
        Tj = K_hat[j] * (phi[j] - theta[j])
        Tdot = K_hat[j] * (phi_dot[j] - theta_dot[j])
        T[j] = Tj
        Ej = td - Tj
        E[j] = Ej
        sj = (tdd - Tdot) + lam * Ej
        s[j] = sj
        r = sj / eps
        if r > 1.0:
            r = 1.0
        elif r < -1.0:
            r = -1.0
        u[j] = f0[j] + bvec[j] * r + ka * sj
    norms[0] = math.sqrt(nw)
    norms[1] = math.sqrt(nf)
    norms[2] = math.sqrt(nA)
    norms[3] = math.sqrt(nB)
