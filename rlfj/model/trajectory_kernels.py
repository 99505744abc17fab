"""The built-in trajectories' x_d blocks, compiled (numba).

The loop takes x_d and its 1st..4th derivatives a batch of control samples at a time
(:meth:`rlfj.loop.sim.DesiredTask.evaluate_block`). Each kernel here writes one trajectory's block
for the times ``t`` (shape (N,)) straight into the caller's (M >= N, 5, n) array ``out``: the
trajectory's coordinate j goes to column ``idx[j]``, so ``out[i, r, idx[j]]`` is the r-th time
derivative of its x_d,j at ``t[i]``. None allocates. The arithmetic is that of the classes'
scalar ``derivatives`` in :mod:`rlfj.model.trajectories` (the equations are written out there),
operation for operation, so a block equals the scalar path's values to rounding.

The classes pack their constants into float arrays once, at construction; the layouts are:

- the phase a(t) of circle and figure eight (:class:`rlfj.model.trajectories.AngleProfile`):
  ``(a0, omega, T, 1/T, omega T, omega/T, omega/T^2, omega/T^3, a0 + omega T/2)``, the first
  :data:`PROFILE` entries of ``p``, then the path's own constants;
- waypoints: the times ``t_i`` (n_pts,), ``1/h_i`` (n_seg,), the points ``p_i`` (n_pts, k) and
  per segment ``Delta_i / h_i^r`` for r = 0..4 (n_seg, 5, k).
"""

from __future__ import annotations

import math

from rlfj._accel.jit import kernel

#: entries of an angle profile's constants, before a path's own
PROFILE = 9


@kernel
def phase(p, t):  # pragma: no cover - compiled
    """a(t), ȧ, ä, a⃛, a⁽⁴⁾ of the ramped phase whose constants are ``p[:PROFILE]``."""
    a0, omega, ramp, inv_ramp = p[0], p[1], p[2], p[3]
    if t < 0.0:
        t = 0.0
    if t >= ramp:
        return p[8] + omega * (t - ramp), omega, 0.0, 0.0, 0.0
    u = t * inv_ramp
    u2 = u * u
    u3 = u2 * u
    return (
        a0 + p[4] * u3 * u * (2.5 - 3.0 * u + u2),
        omega * u3 * (10.0 - 15.0 * u + 6.0 * u2),
        p[5] * u2 * (30.0 - 60.0 * u + 30.0 * u2),
        p[6] * u * (60.0 - 180.0 * u + 120.0 * u2),
        p[7] * (60.0 - 360.0 * u + 360.0 * u2),
    )


@kernel
def unit_phasor(a, a1, a2, a3, a4):  # pragma: no cover - compiled
    """cos a, sin a and their 1st..4th time derivatives: (cos, sin, dcos, dsin, ...)."""
    c = math.cos(a)
    s = math.sin(a)
    a1s = a1 * a1
    p3 = a3 - a1s * a1
    q3 = -3.0 * a1 * a2
    p4 = a4 - 6.0 * a1s * a2
    q4 = a1s * a1s - 4.0 * a1 * a3 - 3.0 * a2 * a2
    q2 = -a1s
    return (
        c,
        s,
        -s * a1,
        c * a1,
        c * q2 - s * a2,
        s * q2 + c * a2,
        c * q3 - s * p3,
        s * q3 + c * p3,
        c * q4 - s * p4,
        s * q4 + c * p4,
    )


@kernel
def constant_block(value, t, out, idx):  # pragma: no cover - compiled
    """x_d = value (k,) at every time, its derivatives zero."""
    for i in range(t.shape[0]):
        for j in range(idx.shape[0]):
            c = idx[j]
            out[i, 0, c] = value[j]
            for r in range(1, 5):
                out[i, r, c] = 0.0


@kernel
def _planar_rows(out, i, jx, jy, cx, cy, ax, ay, xs, ys):  # pragma: no cover - compiled
    """Sample i's rows of a path in the plane of columns jx, jy: x_d = (cx + ax xs[0],
    cy + ay ys[0]), its r-th derivative (ax xs[r], ay ys[r])."""
    out[i, 0, jx] = cx + ax * xs[0]
    out[i, 0, jy] = cy + ay * ys[0]
    for r in range(1, 5):
        out[i, r, jx] = ax * xs[r]
        out[i, r, jy] = ay * ys[r]


@kernel
def quintic(u):  # pragma: no cover - compiled
    """The minimum-jerk quintic s(u) = 10u^3 - 15u^4 + 6u^5 and its 1st..4th derivatives in
    u, for u in [0, 1] (the waypoint segments; the scalar ``derivatives`` calls it too)."""
    u2 = u * u
    s0 = u2 * u * (10.0 - 15.0 * u + 6.0 * u2)
    s1 = u2 * (30.0 - 60.0 * u + 30.0 * u2)
    s2 = u * (60.0 - 180.0 * u + 120.0 * u2)
    s3 = 60.0 - 360.0 * u + 360.0 * u2
    s4 = -360.0 + 720.0 * u
    return s0, s1, s2, s3, s4


@kernel
def circle_block(p, t, out, idx):  # pragma: no cover - compiled
    """x_d = c + r (cos a, sin a); ``p``: the profile, then c_1, c_2, r."""
    cx, cy, rad = p[PROFILE], p[PROFILE + 1], p[PROFILE + 2]
    jx, jy = idx[0], idx[1]
    for i in range(t.shape[0]):
        a, a1, a2, a3, a4 = phase(p, t[i])
        c0, s0, c1, s1, c2, s2, c3, s3, c4, s4 = unit_phasor(a, a1, a2, a3, a4)
        _planar_rows(out, i, jx, jy, cx, cy, rad, rad, (c0, c1, c2, c3, c4), (s0, s1, s2, s3, s4))


@kernel
def figure_eight_block(p, t, out, idx):  # pragma: no cover - compiled
    """x_d = c + (W/2 sin a, H/2 sin 2a); ``p``: the profile, then c_1, c_2, W/2, H/2."""
    cx, cy, hw, hh = p[PROFILE], p[PROFILE + 1], p[PROFILE + 2], p[PROFILE + 3]
    jx, jy = idx[0], idx[1]
    for i in range(t.shape[0]):
        a, a1, a2, a3, a4 = phase(p, t[i])
        _, x0, _, x1, _, x2, _, x3, _, x4 = unit_phasor(a, a1, a2, a3, a4)
        _, y0, _, y1, _, y2, _, y3, _, y4 = unit_phasor(
            2.0 * a, 2.0 * a1, 2.0 * a2, 2.0 * a3, 2.0 * a4
        )
        _planar_rows(out, i, jx, jy, cx, cy, hw, hh, (x0, x1, x2, x3, x4), (y0, y1, y2, y3, y4))


@kernel
def waypoints_block(times, inv_h, points, rates, t, out, idx):  # pragma: no cover - compiled
    """The quintic of the segment t falls in, the first point held before ``times[0]`` and the
    last after ``times[-1]``; ``rates[i, r]`` = Delta_i / h_i^r. The segment is found as
    bisect_right does, starting from the last sample's (a run's times increase)."""
    n_pts = times.shape[0]
    k = idx.shape[0]
    seg = 0
    for i in range(t.shape[0]):
        ti = t[i]
        if not (times[seg] <= ti < times[seg + 1]):  # bisect_right(times, ti) - 1
            lo, hi = 0, n_pts
            while lo < hi:
                mid = (lo + hi) // 2
                if ti < times[mid]:
                    hi = mid
                else:
                    lo = mid + 1
            if lo == 0 or lo == n_pts:  # before the first point or at/after the last: held
                row = 0 if lo == 0 else n_pts - 1
                for j in range(k):
                    c = idx[j]
                    out[i, 0, c] = points[row, j]
                    for r in range(1, 5):
                        out[i, r, c] = 0.0
                continue
            seg = lo - 1
        s0, s1, s2, s3, s4 = quintic((ti - times[seg]) * inv_h[seg])
        for j in range(k):
            c = idx[j]
            out[i, 0, c] = points[seg, j] + rates[seg, 0, j] * s0
            out[i, 1, c] = rates[seg, 1, j] * s1
            out[i, 2, c] = rates[seg, 2, j] * s2
            out[i, 3, c] = rates[seg, 3, j] * s3
            out[i, 4, c] = rates[seg, 4, j] * s4
