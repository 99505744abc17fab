"""Compiled kernels of the orientation and arm-angle rows (numba).

These are the fast paths of :func:`rlfj.kinematics._rpy_rows` and
:func:`rlfj.kinematics._arm_angle`; the readable Python versions there are the references the
tests compare these with. Each writes its rows in place and returns the coordinate value.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def rpy_rows(R, Jw, Jwd, theta_dot, want_d, rpy, J, Jd):  # pragma: no cover - compiled
    """ZYX angles of R into rpy (3,), J_rpy = E^-1 J_w into J (3, n), and (want_d) its exact
    time derivative into Jd (3, n)."""
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    yaw = math.atan2(R[1, 0], R[0, 0])
    rpy[0], rpy[1], rpy[2] = roll, pitch, yaw
    cp, sp, cy, sy = math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    ip = 1.0 / cp
    tp = sp * ip
    E = np.empty((3, 3))
    E[0, 0], E[0, 1], E[0, 2] = cy * ip, sy * ip, 0.0
    E[1, 0], E[1, 1], E[1, 2] = -sy, cy, 0.0
    E[2, 0], E[2, 1], E[2, 2] = cy * tp, sy * tp, 1.0
    n = Jw.shape[1]
    for i in range(3):
        for j in range(n):
            J[i, j] = E[i, 0] * Jw[0, j] + E[i, 1] * Jw[1, j] + E[i, 2] * Jw[2, j]
    if not want_d:
        return
    p_dot = 0.0
    y_dot = 0.0
    for j in range(n):
        p_dot += J[1, j] * theta_dot[j]
        y_dot += J[2, j] * theta_dot[j]
    D = np.empty((3, 3))
    ip2 = ip * ip
    # dE/dp * p_dot + dE/dy * y_dot
    D[0, 0] = cy * sp * ip2 * p_dot - sy * ip * y_dot
    D[0, 1] = sy * sp * ip2 * p_dot + cy * ip * y_dot
    D[0, 2] = 0.0
    D[1, 0] = -cy * y_dot
    D[1, 1] = -sy * y_dot
    D[1, 2] = 0.0
    D[2, 0] = cy * ip2 * p_dot - sy * tp * y_dot
    D[2, 1] = sy * ip2 * p_dot + cy * tp * y_dot
    D[2, 2] = 0.0
    for i in range(3):
        for j in range(n):
            acc = 0.0
            for k in range(3):
                acc += D[i, k] * Jw[k, j] + E[i, k] * Jwd[k, j]
            Jd[i, j] = acc


@njit(cache=True, nogil=True)
def _dot3(a, b):  # pragma: no cover - compiled
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True, nogil=True)
def _cross3(a, b):  # pragma: no cover - compiled
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True, nogil=True)
def _proj3(u, a, nd):  # pragma: no cover - compiled
    """P a / |d| with P = I - u u^T."""
    k = _dot3(u, a)
    return (a - k * u) / nd


@njit(cache=True, nogil=True)
def arm_angle(s, e, w, Js, Je, Jw, Jsd, Jed, Jwd, theta_dot, v, want_d, row, row_d):
    """psi, its Jacobian row (into ``row``) and J_dot row (into ``row_d`` when ``want_d``)
    of the arm angle; see :func:`rlfj.kinematics._arm_angle` for the definitions."""
    n = Js.shape[1]
    d = w - s
    b = e - s
    nd = math.sqrt(_dot3(d, d))
    if not nd > 0.0:
        for j in range(n):
            row[j] = math.nan
            row_d[j] = math.nan
        return math.nan
    u = d / nd
    vu = _dot3(v, u)
    bu = _dot3(b, u)
    uxv = _cross3(u, v)
    X = _dot3(v, b) - vu * bu
    Y = _dot3(uxv, b)
    r2 = X * X + Y * Y
    psi = math.atan2(Y, X)
    if not r2 > 0.0:
        r2 = math.nan
    gxb = v - vu * u
    gyb = uxv
    gxu = -vu * b - bu * v
    gyu = _cross3(v, b)
    gxd = _proj3(u, gxu, nd)
    gyd = _proj3(u, gyu, nd)
    cb = (X / r2) * gyb - (Y / r2) * gxb
    cd = (X / r2) * gyd - (Y / r2) * gxd
    Jb = Je - Js
    Jdd = Jw - Js
    for j in range(n):
        row[j] = (
            cb[0] * Jb[0, j]
            + cb[1] * Jb[1, j]
            + cb[2] * Jb[2, j]
            + cd[0] * Jdd[0, j]
            + cd[1] * Jdd[1, j]
            + cd[2] * Jdd[2, j]
        )
    if not want_d:
        return psi
    b_dot = Jb @ theta_dot
    d_dot = Jdd @ theta_dot
    X_dot = _dot3(gxb, b_dot) + _dot3(gxd, d_dot)
    Y_dot = _dot3(gyb, b_dot) + _dot3(gyd, d_dot)
    u_dot = _proj3(u, d_dot, nd)
    vud = _dot3(v, u_dot)
    bud = _dot3(b_dot, u) + _dot3(b, u_dot)
    gxb_d = -vud * u - vu * u_dot
    gyb_d = _cross3(u_dot, v)
    gxu_d = -vud * b - vu * b_dot - bud * v
    gyu_d = _cross3(v, b_dot)
    und = _dot3(u, d_dot) / nd
    # d/dt (P g / |d|) = P_dot g / |d| - (u.d_dot)/|d|^2 P g + P g_dot / |d|
    gxd_d = (
        (-_dot3(u, gxu) / nd) * u_dot
        - (_dot3(u_dot, gxu) / nd) * u
        - und * gxd
        + _proj3(u, gxu_d, nd)
    )
    gyd_d = (
        (-_dot3(u, gyu) / nd) * u_dot
        - (_dot3(u_dot, gyu) / nd) * u
        - und * gyd
        + _proj3(u, gyu_d, nd)
    )
    r2_dot = 2.0 * (X * X_dot + Y * Y_dot)
    k = r2_dot / r2
    cb_d = (X_dot / r2) * gyb + (X / r2) * gyb_d - (Y_dot / r2) * gxb - (Y / r2) * gxb_d - k * cb
    cd_d = (X_dot / r2) * gyd + (X / r2) * gyd_d - (Y_dot / r2) * gxd - (Y / r2) * gxd_d - k * cd
    Jbd = Jed - Jsd
    Jddd = Jwd - Jsd
    for j in range(n):
        acc = 0.0
        for i in range(3):
            acc += cb_d[i] * Jb[i, j] + cb[i] * Jbd[i, j] + cd_d[i] * Jdd[i, j] + cd[i] * Jddd[i, j]
        row_d[j] = acc
    return psi
