"""Compiled kernels of the orientation and arm-angle rows (numba).

The readable Python versions, the references the tests compare these with, are in
tests/kinematics_reference.py. Each writes its rows in place and returns the coordinate value.
Neither allocates: the 3-vectors are tuples of floats (values, not arrays) and the rows are
written column by column straight into the output arrays.
"""

from __future__ import annotations

import math

from rlfj._accel.arena import mat
from rlfj._accel.jit import kernel


@kernel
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
    # E^-1 = [[cy ip, sy ip, 0], [-sy, cy, 0], [cy tp, sy tp, 1]]
    e00, e01 = cy * ip, sy * ip
    e20, e21 = cy * tp, sy * tp
    n = Jw.shape[1]
    p_dot = 0.0
    y_dot = 0.0
    for j in range(n):
        w0, w1, w2 = Jw[0, j], Jw[1, j], Jw[2, j]
        J[0, j] = e00 * w0 + e01 * w1
        j1 = -sy * w0 + cy * w1
        j2 = e20 * w0 + e21 * w1 + w2
        J[1, j] = j1
        J[2, j] = j2
        if want_d:
            p_dot += j1 * theta_dot[j]
            y_dot += j2 * theta_dot[j]
    if not want_d:
        return
    ip2 = ip * ip
    # D = dE/dp * p_dot + dE/dy * y_dot (its third column is zero)
    d00 = cy * sp * ip2 * p_dot - sy * ip * y_dot
    d01 = sy * sp * ip2 * p_dot + cy * ip * y_dot
    d10 = -cy * y_dot
    d11 = -sy * y_dot
    d20 = cy * ip2 * p_dot - sy * tp * y_dot
    d21 = sy * ip2 * p_dot + cy * tp * y_dot
    for j in range(n):
        w0, w1 = Jw[0, j], Jw[1, j]
        a0, a1, a2 = Jwd[0, j], Jwd[1, j], Jwd[2, j]
        Jd[0, j] = d00 * w0 + d01 * w1 + e00 * a0 + e01 * a1
        Jd[1, j] = d10 * w0 + d11 * w1 - sy * a0 + cy * a1
        Jd[2, j] = d20 * w0 + d21 * w1 + e20 * a0 + e21 * a1 + a2


# 3-vectors as (x, y, z) tuples of floats: no arrays, so nothing to allocate


@kernel
def _vec3(a):  # pragma: no cover - compiled
    return (a[0], a[1], a[2])


@kernel
def _dot3(a, b):  # pragma: no cover - compiled
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def _cross3(a, b):  # pragma: no cover - compiled
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel
def _lin2(ca, a, cb, b):  # pragma: no cover - compiled
    """ca a + cb b"""
    return (ca * a[0] + cb * b[0], ca * a[1] + cb * b[1], ca * a[2] + cb * b[2])


@kernel
def _proj3(u, a, nd):  # pragma: no cover - compiled
    """P a / |d| with P = I - u u^T."""
    k = _dot3(u, a)
    return ((a[0] - k * u[0]) / nd, (a[1] - k * u[1]) / nd, (a[2] - k * u[2]) / nd)


@kernel
def _dproj3(u, u_dot, und, nd, g, g_d, pg):  # pragma: no cover - compiled
    """d/dt (P g / |d|) = P_dot g / |d| - (u.d_dot)/|d|^2 P g + P g_dot / |d| with
    P_dot = -(u_dot u^T + u u_dot^T); pg = P g / |d|, und = u.d_dot / |d|."""
    cu_dot = -_dot3(u, g) / nd
    cu = -_dot3(u_dot, g) / nd
    pgd = _proj3(u, g_d, nd)
    return (
        cu_dot * u_dot[0] + cu * u[0] - und * pg[0] + pgd[0],
        cu_dot * u_dot[1] + cu * u[1] - und * pg[1] + pgd[1],
        cu_dot * u_dot[2] + cu * u[2] - und * pg[2] + pgd[2],
    )


@kernel
def arm_angle(s, e, w, Js, Je, Jw, Jsd, Jed, Jwd, theta_dot, v, want_d, row, row_d):
    """psi, its Jacobian row (into ``row``) and J_dot row (into ``row_d`` when ``want_d``)
    of the arm angle; see tests/kinematics_reference.py for the definitions."""
    n = Js.shape[1]
    vv = _vec3(v)
    d = (w[0] - s[0], w[1] - s[1], w[2] - s[2])
    b = (e[0] - s[0], e[1] - s[1], e[2] - s[2])
    nd = math.sqrt(_dot3(d, d))
    if not nd > 0.0:
        for j in range(n):
            row[j] = math.nan
            row_d[j] = math.nan
        return math.nan
    u = (d[0] / nd, d[1] / nd, d[2] / nd)
    vu = _dot3(vv, u)
    bu = _dot3(b, u)
    uxv = _cross3(u, vv)
    X = _dot3(vv, b) - vu * bu
    Y = _dot3(uxv, b)
    r2 = X * X + Y * Y
    psi = math.atan2(Y, X)
    if not r2 > 0.0:
        r2 = math.nan
    gxb = _lin2(1.0, vv, -vu, u)
    gyb = uxv
    gxu = _lin2(-vu, b, -bu, vv)
    gyu = _cross3(vv, b)
    gxd = _proj3(u, gxu, nd)
    gyd = _proj3(u, gyu, nd)
    cb = _lin2(X / r2, gyb, -Y / r2, gxb)
    cd = _lin2(X / r2, gyd, -Y / r2, gxd)
    # row = cb . J_b + cd . J_d, J_b = Je - Js, J_d = Jw - Js; b_dot = J_b theta_dot, ...
    bd0 = bd1 = bd2 = 0.0
    dd0 = dd1 = dd2 = 0.0
    for j in range(n):
        s0, s1, s2 = Js[0, j], Js[1, j], Js[2, j]
        b0, b1, b2 = Je[0, j] - s0, Je[1, j] - s1, Je[2, j] - s2
        c0, c1, c2 = Jw[0, j] - s0, Jw[1, j] - s1, Jw[2, j] - s2
        row[j] = cb[0] * b0 + cb[1] * b1 + cb[2] * b2 + cd[0] * c0 + cd[1] * c1 + cd[2] * c2
        if want_d:
            t = theta_dot[j]
            bd0 += b0 * t
            bd1 += b1 * t
            bd2 += b2 * t
            dd0 += c0 * t
            dd1 += c1 * t
            dd2 += c2 * t
    if not want_d:
        return psi
    b_dot = (bd0, bd1, bd2)
    d_dot = (dd0, dd1, dd2)
    X_dot = _dot3(gxb, b_dot) + _dot3(gxd, d_dot)
    Y_dot = _dot3(gyb, b_dot) + _dot3(gyd, d_dot)
    u_dot = _proj3(u, d_dot, nd)
    vud = _dot3(vv, u_dot)
    bud = _dot3(b_dot, u) + _dot3(b, u_dot)
    gxb_d = _lin2(-vud, u, -vu, u_dot)
    gyb_d = _cross3(u_dot, vv)
    gxu_d = (
        -vud * b[0] - vu * b_dot[0] - bud * vv[0],
        -vud * b[1] - vu * b_dot[1] - bud * vv[1],
        -vud * b[2] - vu * b_dot[2] - bud * vv[2],
    )
    gyu_d = _cross3(vv, b_dot)
    und = _dot3(u, d_dot) / nd
    gxd_d = _dproj3(u, u_dot, und, nd, gxu, gxu_d, gxd)
    gyd_d = _dproj3(u, u_dot, und, nd, gyu, gyu_d, gyd)
    r2_dot = 2.0 * (X * X_dot + Y * Y_dot)
    k = r2_dot / r2
    xr, yr, xdr, ydr = X / r2, Y / r2, X_dot / r2, Y_dot / r2
    cb_d0 = xdr * gyb[0] + xr * gyb_d[0] - ydr * gxb[0] - yr * gxb_d[0] - k * cb[0]
    cb_d1 = xdr * gyb[1] + xr * gyb_d[1] - ydr * gxb[1] - yr * gxb_d[1] - k * cb[1]
    cb_d2 = xdr * gyb[2] + xr * gyb_d[2] - ydr * gxb[2] - yr * gxb_d[2] - k * cb[2]
    cd_d0 = xdr * gyd[0] + xr * gyd_d[0] - ydr * gxd[0] - yr * gxd_d[0] - k * cd[0]
    cd_d1 = xdr * gyd[1] + xr * gyd_d[1] - ydr * gxd[1] - yr * gxd_d[1] - k * cd[1]
    cd_d2 = xdr * gyd[2] + xr * gyd_d[2] - ydr * gxd[2] - yr * gxd_d[2] - k * cd[2]
    # row_d = cb_d . J_b + cb . J_b' + cd_d . J_d + cd . J_d' (J_b' = Jed - Jsd, ...)
    for j in range(n):
        s0, s1, s2 = Js[0, j], Js[1, j], Js[2, j]
        sd0, sd1, sd2 = Jsd[0, j], Jsd[1, j], Jsd[2, j]
        row_d[j] = (
            cb_d0 * (Je[0, j] - s0)
            + cb_d1 * (Je[1, j] - s1)
            + cb_d2 * (Je[2, j] - s2)
            + cb[0] * (Jed[0, j] - sd0)
            + cb[1] * (Jed[1, j] - sd1)
            + cb[2] * (Jed[2, j] - sd2)
            + cd_d0 * (Jw[0, j] - s0)
            + cd_d1 * (Jw[1, j] - s1)
            + cd_d2 * (Jw[2, j] - s2)
            + cd[0] * (Jwd[0, j] - sd0)
            + cd[1] * (Jwd[1, j] - sd1)
            + cd[2] * (Jwd[2, j] - sd2)
        )
    return psi


# --------------------------------------------------------------------------- chain kinematics
#
# Forward and differential kinematics of a fixed-base tree of weld, revolute and prismatic
# joints, from the arrays of :meth:`rlfj.model.robot.Kinematics.chain_arrays` (``ci``, ``cf``)
# and a task program built by :class:`rlfj.model.kinematics.TaskSpace` (``ti``). Everything is
# written into one preallocated float64 scratch array ``work``.

#: joint kinds in ``ci``
JOINT_WELD = 0
JOINT_REVOLUTE = 1
JOINT_PRISMATIC = 2
#: ``ci`` = [n_bodies, n_dofs] + per body [parent (-1: root), joint kind, dof (-1: weld)]
CI_HEADER = 2
CI_STRIDE = 3
#: ``cf`` per body: A (parent body -> joint: R row-major 0..8, t 9..11), B (inverse of child
#: body -> joint: R 12..20, t 21..23), joint axis in the joint frame 24..26;
#: T_world_child = T_world_parent A Q(q) B
CF_STRIDE = 27
#: ``work`` per body (then one more block: the world, R = I, at rest)
W_R = 0  # world rotation, row-major (9)
W_P = 9  # world position of the origin (3)
W_W = 12  # world angular velocity (3)
W_V = 15  # world velocity of the origin (3)
W_Z = 18  # world joint axis (3)
W_O = 21  # world joint origin (3)
W_ZD = 24  # d/dt of the joint axis (3)
W_OD = 27  # velocity of the joint origin (3)
WORK_STRIDE = 48  # (30 .. 47 unused)
#: task row kinds in ``ti``
ROW_POS = 0
ROW_RPY = 1
ROW_JOINT = 2
ROW_ARM_ANGLE = 3
#: ``ti`` header: [n, frame body, bodies to evaluate, task bodies (slots), has rpy,
#: work offset of the slots' Jacobians, work offset of the scratch, 0], then the slots' body
#: indices, then per row [kind, slot, index, shoulder slot, elbow slot, wrist slot]
TI_N = 0
TI_FRAME = 1
TI_NBODY = 2
TI_NSLOT = 3
TI_RPY = 4
TI_JAC = 5
TI_SCRATCH = 6
TI_HEADER = 8
TI_ROW = 6


def work_size(n_bodies: int, n: int, n_slots: int) -> int:
    """Length of the ``work`` array of a task of n rows with n_slots Jacobian bodies."""
    return (n_bodies + 1) * WORK_STRIDE + 12 * n * n_slots + 6 + 8 * n


@kernel(inline="always")
def _load33(a, o):  # pragma: no cover - compiled
    """The row-major 3 x 3 matrix at a[o : o + 9], as a 9-tuple of floats."""
    return (a[o], a[o + 1], a[o + 2], a[o + 3], a[o + 4], a[o + 5], a[o + 6], a[o + 7], a[o + 8])


@kernel(inline="always")
def _store33(a, o, m):  # pragma: no cover - compiled
    """The 9-tuple m into a[o : o + 9]."""
    a[o], a[o + 1], a[o + 2] = m[0], m[1], m[2]
    a[o + 3], a[o + 4], a[o + 5] = m[3], m[4], m[5]
    a[o + 6], a[o + 7], a[o + 8] = m[6], m[7], m[8]


@kernel(inline="always")
def _mul33(a, b):  # pragma: no cover - compiled
    """The product of two row-major 3 x 3 matrices given as 9-tuples."""
    return (
        a[0] * b[0] + a[1] * b[3] + a[2] * b[6],
        a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
        a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
        a[3] * b[0] + a[4] * b[3] + a[5] * b[6],
        a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
        a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
        a[6] * b[0] + a[7] * b[3] + a[8] * b[6],
        a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
        a[6] * b[2] + a[7] * b[5] + a[8] * b[8],
    )


@kernel(inline="always")
def _mulv3(a, x, y, z):  # pragma: no cover - compiled
    """The 9-tuple matrix a times (x, y, z)."""
    return (
        a[0] * x + a[1] * y + a[2] * z,
        a[3] * x + a[4] * y + a[5] * z,
        a[6] * x + a[7] * y + a[8] * z,
    )


@kernel
def chain_fk(ci, cf, q, qd, want_v, nb, work):  # pragma: no cover - compiled
    """World pose of bodies 0..nb-1 (and with ``want_v`` their velocities, joint axes and
    joint origins with their rates) into ``work`` (layout W_*)."""
    wb = ci[0] * WORK_STRIDE  # the world block
    for i in range(WORK_STRIDE):
        work[wb + i] = 0.0
    work[wb] = 1.0
    work[wb + 4] = 1.0
    work[wb + 8] = 1.0
    for b in range(nb):
        h = CI_HEADER + CI_STRIDE * b
        par = ci[h]
        typ = ci[h + 1]
        dof = ci[h + 2]
        f = CF_STRIDE * b
        o = WORK_STRIDE * b
        a = wb if par < 0 else WORK_STRIDE * par
        # (in local values: numba marks no array as unaliased, so what is stored into work
        # would make every later load of cf and work a new load)
        Ra = _load33(work, a + W_R)
        # joint frame: Rj = Ra RA, oj = Ra tA + pa
        Rj = _mul33(Ra, _load33(cf, f))
        tx, ty, tz = _mulv3(Ra, cf[f + 9], cf[f + 10], cf[f + 11])
        tx += work[a + W_P]
        ty += work[a + W_P + 1]
        tz += work[a + W_P + 2]
        work[o + W_O] = tx
        work[o + W_O + 1] = ty
        work[o + W_O + 2] = tz
        ax = cf[f + 24]
        ay = cf[f + 25]
        az = cf[f + 26]
        zx, zy, zz = _mulv3(Rj, ax, ay, az)
        work[o + W_Z] = zx
        work[o + W_Z + 1] = zy
        work[o + W_Z + 2] = zz
        M = Rj
        if typ == JOINT_REVOLUTE:
            th = q[dof]
            c = math.cos(th)
            s = math.sin(th)
            t = 1.0 - c
            Q = (
                c + t * ax * ax,
                t * ax * ay - s * az,
                t * ax * az + s * ay,
                t * ax * ay + s * az,
                c + t * ay * ay,
                t * ay * az - s * ax,
                t * ax * az - s * ay,
                t * ay * az + s * ax,
                c + t * az * az,
            )
            M = _mul33(Rj, Q)
        elif typ == JOINT_PRISMATIC:
            d = q[dof]
            tx += zx * d
            ty += zy * d
            tz += zz * d
        # body: R = M RB, p = t + M tB
        _store33(work, o + W_R, _mul33(M, _load33(cf, f + 12)))
        px, py, pz = _mulv3(M, cf[f + 21], cf[f + 22], cf[f + 23])
        work[o + W_P] = px + tx
        work[o + W_P + 1] = py + ty
        work[o + W_P + 2] = pz + tz
        if not want_v:
            continue
        wx = work[a + W_W]
        wy = work[a + W_W + 1]
        wz = work[a + W_W + 2]
        zx = work[o + W_Z]
        zy = work[o + W_Z + 1]
        zz = work[o + W_Z + 2]
        # joint origin (fixed to the parent): od = va + wa x (oj - pa); axis: zd = wa x z
        rx = work[o + W_O] - work[a + W_P]
        ry = work[o + W_O + 1] - work[a + W_P + 1]
        rz = work[o + W_O + 2] - work[a + W_P + 2]
        odx = work[a + W_V] + wy * rz - wz * ry
        ody = work[a + W_V + 1] + wz * rx - wx * rz
        odz = work[a + W_V + 2] + wx * ry - wy * rx
        work[o + W_OD] = odx
        work[o + W_OD + 1] = ody
        work[o + W_OD + 2] = odz
        work[o + W_ZD] = wy * zz - wz * zy
        work[o + W_ZD + 1] = wz * zx - wx * zz
        work[o + W_ZD + 2] = wx * zy - wy * zx
        # body: w = wa (+ z qd), v = od + w x (p - oj) (+ z qd for a prismatic joint)
        vx = odx
        vy = ody
        vz = odz
        if typ == JOINT_REVOLUTE:
            u = qd[dof]
            wx += zx * u
            wy += zy * u
            wz += zz * u
        elif typ == JOINT_PRISMATIC:
            u = qd[dof]
            vx += zx * u
            vy += zy * u
            vz += zz * u
        rx = work[o + W_P] - work[o + W_O]
        ry = work[o + W_P + 1] - work[o + W_O + 1]
        rz = work[o + W_P + 2] - work[o + W_O + 2]
        work[o + W_W] = wx
        work[o + W_W + 1] = wy
        work[o + W_W + 2] = wz
        work[o + W_V] = vx + wy * rz - wz * ry
        work[o + W_V + 1] = vy + wz * rx - wx * rz
        work[o + W_V + 2] = vz + wx * ry - wy * rx


@kernel
def body_jacobian(ci, work, b, want_d, J, Jd):  # pragma: no cover - compiled
    """6 x n world Jacobian of body b's origin (angular rows first) into J and, with
    ``want_d``, its classical time derivative into Jd, from a :func:`chain_fk` ``work``
    (evaluated with velocities when ``want_d``)."""
    n = J.shape[1]
    for i in range(6):
        for j in range(n):
            J[i, j] = 0.0
    if want_d:
        for i in range(6):
            for j in range(n):
                Jd[i, j] = 0.0
    ob = WORK_STRIDE * b
    px = work[ob + W_P]
    py = work[ob + W_P + 1]
    pz = work[ob + W_P + 2]
    c = b
    while c >= 0:
        h = CI_HEADER + CI_STRIDE * c
        typ = ci[h + 1]
        if typ != JOINT_WELD:
            k = ci[h + 2]
            oc = WORK_STRIDE * c
            zx = work[oc + W_Z]
            zy = work[oc + W_Z + 1]
            zz = work[oc + W_Z + 2]
            if typ == JOINT_REVOLUTE:
                rx = px - work[oc + W_O]
                ry = py - work[oc + W_O + 1]
                rz = pz - work[oc + W_O + 2]
                J[0, k] = zx
                J[1, k] = zy
                J[2, k] = zz
                J[3, k] = zy * rz - zz * ry
                J[4, k] = zz * rx - zx * rz
                J[5, k] = zx * ry - zy * rx
                if want_d:
                    dx = work[oc + W_ZD]
                    dy = work[oc + W_ZD + 1]
                    dz = work[oc + W_ZD + 2]
                    sx = work[ob + W_V] - work[oc + W_OD]
                    sy = work[ob + W_V + 1] - work[oc + W_OD + 1]
                    sz = work[ob + W_V + 2] - work[oc + W_OD + 2]
                    Jd[0, k] = dx
                    Jd[1, k] = dy
                    Jd[2, k] = dz
                    Jd[3, k] = dy * rz - dz * ry + zy * sz - zz * sy
                    Jd[4, k] = dz * rx - dx * rz + zz * sx - zx * sz
                    Jd[5, k] = dx * ry - dy * rx + zx * sy - zy * sx
            else:
                J[3, k] = zx
                J[4, k] = zy
                J[5, k] = zz
                if want_d:
                    Jd[3, k] = work[oc + W_ZD]
                    Jd[4, k] = work[oc + W_ZD + 1]
                    Jd[5, k] = work[oc + W_ZD + 2]
        c = ci[h]


@kernel
def task_eval(ci, cf, ti, work, q, qd, want_d, x, J, Jd, frame_pos):  # pragma: no cover
    """x = h_a(q), J = J_a(q) and (``want_d``) J_dot = dJ_a/dt at (q, q_dot) into x (n,),
    J (n, n), Jd (n, n), and the task frame's world origin into frame_pos (3,); the rows as
    :meth:`rlfj.model.kinematics.TaskSpace.evaluate` gives them. Returns hypot(R00, R10) of the task
    frame's world rotation (|cos pitch|) when the task has rpy rows, else +inf."""
    n = ti[TI_N]
    nslot = ti[TI_NSLOT]
    joff = ti[TI_JAC]
    soff = ti[TI_SCRATCH]
    chain_fk(ci, cf, q, qd, want_d, ti[TI_NBODY], work)
    # slot s has its Jacobian in rows 12 s .. 12 s + 5 of the (12 nslot, n) block at joff
    # and the derivative in the next six (views by mat: a reshape calls numba's helper)
    for s in range(nslot):
        body_jacobian(
            ci,
            work,
            ti[TI_HEADER + s],
            want_d,
            mat(work, joff + 12 * s * n, 6, n),
            mat(work, joff + (12 * s + 6) * n, 6, n),
        )
    fo = WORK_STRIDE * ti[TI_FRAME]
    frame_pos[0] = work[fo + W_P]
    frame_pos[1] = work[fo + W_P + 1]
    frame_pos[2] = work[fo + W_P + 2]
    v = work[soff : soff + 3]
    v[0] = 0.0
    v[1] = 0.0
    v[2] = 1.0  # VERTICAL
    rpy = work[soff + 3 : soff + 6]
    so = soff + 6  # S: (8, n) at so: J_rpy, its derivative, two rows
    rows = TI_HEADER + nslot
    rpy_done = False
    for i in range(n):
        r = rows + TI_ROW * i
        kind = ti[r]
        k = ti[r + 2]
        if kind == ROW_POS:
            s = ti[r + 1]
            x[i] = work[WORK_STRIDE * ti[TI_HEADER + s] + W_P + k]
            r0 = joff + (12 * s + 3 + k) * n
            for j in range(n):
                J[i, j] = work[r0 + j]
            if want_d:
                r0 += 6 * n
                for j in range(n):
                    Jd[i, j] = work[r0 + j]
        elif kind == ROW_RPY:
            if not rpy_done:
                s = ti[r + 1]
                ob = WORK_STRIDE * ti[TI_HEADER + s]
                rpy_rows(
                    mat(work, ob + W_R, 3, 3),
                    mat(work, joff + 12 * s * n, 3, n),
                    mat(work, joff + (12 * s + 6) * n, 3, n),
                    qd,
                    want_d,
                    rpy,
                    mat(work, so, 3, n),
                    mat(work, so + 3 * n, 3, n),
                )
                rpy_done = True
            x[i] = rpy[k]
            for j in range(n):
                J[i, j] = work[so + k * n + j]
            if want_d:
                for j in range(n):
                    Jd[i, j] = work[so + (3 + k) * n + j]
        elif kind == ROW_JOINT:
            x[i] = q[k]
            for j in range(n):
                J[i, j] = 0.0
            J[i, k] = 1.0
            if want_d:
                for j in range(n):
                    Jd[i, j] = 0.0
        else:  # ROW_ARM_ANGLE
            ss = joff + 12 * n * ti[r + 3]
            se = joff + 12 * n * ti[r + 4]
            sw = joff + 12 * n * ti[r + 5]
            os_ = WORK_STRIDE * ti[TI_HEADER + ti[r + 3]] + W_P
            oe = WORK_STRIDE * ti[TI_HEADER + ti[r + 4]] + W_P
            ow = WORK_STRIDE * ti[TI_HEADER + ti[r + 5]] + W_P
            x[i] = arm_angle(
                work[os_ : os_ + 3],
                work[oe : oe + 3],
                work[ow : ow + 3],
                mat(work, ss + 3 * n, 3, n),
                mat(work, se + 3 * n, 3, n),
                mat(work, sw + 3 * n, 3, n),
                mat(work, ss + 9 * n, 3, n),
                mat(work, se + 9 * n, 3, n),
                mat(work, sw + 9 * n, 3, n),
                qd,
                v,
                want_d,
                work[so + 6 * n : so + 7 * n],
                work[so + 7 * n : so + 8 * n],
            )
            for j in range(n):
                J[i, j] = work[so + 6 * n + j]
            if want_d:
                for j in range(n):
                    Jd[i, j] = work[so + 7 * n + j]
    if ti[TI_RPY]:
        return math.hypot(work[fo + W_R], work[fo + W_R + 3])
    return math.inf
