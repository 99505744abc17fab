"""The readable Python versions of the compiled orientation and arm-angle rows
(:mod:`rlfj.model.kinematics_kernels`): the references the kernels are tested against."""

from __future__ import annotations

import math

import numpy as np

from rlfj.model.kinematics import F64, VERTICAL, rpy_from_rotation  # noqa: F401


def rpy_rows(R: F64, Jw: F64, Jwd: F64 | None, theta_dot: F64 | None):
    """(rpy, J_rpy, J_rpy_dot) of a frame with rotation R, angular Jacobian Jw (3 x n) and its
    classical derivative Jwd (see the module docstring)."""
    rpy = rpy_from_rotation(R)
    _, p, y = rpy
    cp, sp, cy, sy = math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    ip = 1.0 / cp
    tp = sp * ip
    Einv = np.array([[cy * ip, sy * ip, 0.0], [-sy, cy, 0.0], [cy * tp, sy * tp, 1.0]])
    J = Einv @ Jw
    if Jwd is None or theta_dot is None:
        return rpy, J, None
    rates = J @ theta_dot
    p_dot, y_dot = rates[1], rates[2]
    dE_dp = np.array(
        [
            [cy * sp * ip * ip, sy * sp * ip * ip, 0.0],
            [0.0, 0.0, 0.0],
            [cy * ip * ip, sy * ip * ip, 0.0],
        ]
    )
    dE_dy = np.array([[-sy * ip, cy * ip, 0.0], [-cy, -sy, 0.0], [-sy * tp, cy * tp, 0.0]])
    Jd = (dE_dp * p_dot + dE_dy * y_dot) @ Jw + Einv @ Jwd
    return rpy, J, Jd


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cr(a, b) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _lin(*terms) -> tuple[float, float, float]:
    """sum of c * v over (c, v) pairs of 3-vectors."""
    x = y = z = 0.0
    for c, v in terms:
        x += c * v[0]
        y += c * v[1]
        z += c * v[2]
    return (x, y, z)


def _proj(u, a, nd: float) -> tuple[float, float, float]:
    """P a / |d| with P = I - u u^T."""
    k = _dot(u, a)
    return ((a[0] - k * u[0]) / nd, (a[1] - k * u[1]) / nd, (a[2] - k * u[2]) / nd)


def arm_angle(
    s: F64,
    e: F64,
    w: F64,
    Js: F64,
    Je: F64,
    Jw: F64,
    Jsd: F64 | None,
    Jed: F64 | None,
    Jwd: F64 | None,
    theta_dot: F64 | None,
    v: F64 = VERTICAL,
) -> tuple[float, F64, F64 | None]:
    """(psi, J row, J_dot row) of the arm angle (module docstring). J* are 3 x n linear
    Jacobians of the shoulder, elbow and wrist origins, J*d their classical derivatives.

    The 3-vector algebra is done on floats (numpy is slow on tiny arrays). With
    c_b = (X dY/db - Y dX/db)/r2 and c_d = (X dY/dd - Y dX/dd)/r2 (r2 = X^2 + Y^2) the row is
    c_b J_b + c_d J_d, and its derivative c_b' J_b + c_b J_b' + c_d' J_d + c_d J_d'.
    """
    vv = (float(v[0]), float(v[1]), float(v[2]))
    sp, ep, wp = s.tolist(), e.tolist(), w.tolist()
    d = (wp[0] - sp[0], wp[1] - sp[1], wp[2] - sp[2])
    b = (ep[0] - sp[0], ep[1] - sp[1], ep[2] - sp[2])
    nd = math.sqrt(_dot(d, d))
    if not nd > 0.0:  # shoulder and wrist coincide (or the state is not finite)
        nan_row = np.full(Js.shape[1], math.nan)
        return math.nan, nan_row, None if theta_dot is None else nan_row
    u = (d[0] / nd, d[1] / nd, d[2] / nd)
    vu = _dot(vv, u)
    bu = _dot(b, u)
    uxv = _cr(u, vv)
    X = _dot(vv, b) - vu * bu
    Y = _dot(uxv, b)
    r2 = X * X + Y * Y
    psi = math.atan2(Y, X)
    if not r2 > 0.0:  # stretched arm or vertical shoulder-wrist line: psi is undefined
        r2 = math.nan
    gxb = _lin((1.0, vv), (-vu, u))
    gyb = uxv
    gxu = _lin((-vu, b), (-bu, vv))
    gyu = _cr(vv, b)
    gxd = _proj(u, gxu, nd)
    gyd = _proj(u, gyu, nd)
    cb = _lin((X / r2, gyb), (-Y / r2, gxb))
    cd = _lin((X / r2, gyd), (-Y / r2, gxd))
    Jb = Je - Js
    Jd_ = Jw - Js
    C = np.array([cb, cd])
    row = C[0] @ Jb + C[1] @ Jd_
    if Jsd is None or Jed is None or Jwd is None or theta_dot is None:
        return psi, row, None
    b_dot = (Jb @ theta_dot).tolist()
    d_dot = (Jd_ @ theta_dot).tolist()
    X_dot = _dot(gxb, b_dot) + _dot(gxd, d_dot)
    Y_dot = _dot(gyb, b_dot) + _dot(gyd, d_dot)
    u_dot = _proj(u, d_dot, nd)
    vud = _dot(vv, u_dot)
    bud = _dot(b_dot, u) + _dot(b, u_dot)
    gxb_d = _lin((-vud, u), (-vu, u_dot))
    gyb_d = _cr(u_dot, vv)
    gxu_d = _lin((-vud, b), (-vu, b_dot), (-bud, vv))
    gyu_d = _cr(vv, b_dot)
    und = _dot(u, d_dot) / nd

    def dproj(g, g_d):
        # d/dt (P g / |d|) = P_dot g / |d| - (u.d_dot)/|d|^2 P g + P g_dot / |d|,
        # P_dot = -(u_dot u^T + u u_dot^T)
        ug, udg = _dot(u, g), _dot(u_dot, g)
        pg = _proj(u, g, nd)
        pgd = _proj(u, g_d, nd)
        return _lin((-ug / nd, u_dot), (-udg / nd, u), (-und, pg), (1.0, pgd))

    gxd_d = dproj(gxu, gxu_d)
    gyd_d = dproj(gyu, gyu_d)
    r2_dot = 2.0 * (X * X_dot + Y * Y_dot)
    k = r2_dot / r2
    cb_d = _lin((X_dot / r2, gyb), (X / r2, gyb_d), (-Y_dot / r2, gxb), (-Y / r2, gxb_d), (-k, cb))
    cd_d = _lin((X_dot / r2, gyd), (X / r2, gyd_d), (-Y_dot / r2, gxd), (-Y / r2, gxd_d), (-k, cd))
    row_dot = np.array(cb_d) @ Jb + C[0] @ (Jed - Jsd) + np.array(cd_d) @ Jd_ + C[1] @ (Jwd - Jsd)
    return psi, row, row_dot
