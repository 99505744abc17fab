"""Tests of rlfj.model.trajectories: derivatives against finite differences, closed-form
properties."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlfj.model.trajectories import (
    TRAJECTORY_TYPES,
    CircleTrajectory,
    Constant,
    FigureEightTrajectory,
    Trajectory,
    TrajectorySample,
    WaypointsTrajectory,
    make_trajectory,
)
from rlfj.scenario import schema

# --------------------------------------------------------------------------- fixtures

CIRCLE = dict(
    type="circle",
    center=[1.2, 0.6],
    radius=0.3,
    axes=["x", "y"],
    angular_velocity=1.0,
    ramp=2.0,
    start_angle=0.3,
)
FIGURE_EIGHT = dict(
    type="figure_eight",
    center=[0.5, -0.2],
    width=0.4,
    height=0.25,
    axes=["x", "z"],
    angular_velocity=-1.5,
    ramp=1.0,
    start_angle=0.0,
)
WAYPOINTS = dict(
    type="waypoints",
    axes=["x", "y", "z"],
    times=[0.5, 1.5, 2.0, 4.0],
    points=[[0.0, 0.0, 1.0], [0.3, -0.2, 1.1], [0.3, 0.4, 0.9], [-0.1, 0.0, 1.0]],
)


def _spec(spec: dict) -> schema.Circle | schema.FigureEight | schema.Waypoints:
    model = {"circle": schema.Circle, "figure_eight": schema.FigureEight}.get(
        spec["type"], schema.Waypoints
    )
    return model.model_validate(spec)


def _all() -> dict[str, Trajectory]:
    return {
        "circle": make_trajectory(_spec(CIRCLE)),
        "circle_no_ramp": make_trajectory(_spec({**CIRCLE, "ramp": 0.0, "axes": ["y", "z"]})),
        "figure_eight": make_trajectory(_spec(FIGURE_EIGHT)),
        "figure_eight_no_ramp": make_trajectory(_spec({**FIGURE_EIGHT, "ramp": 0.0})),
        "waypoints": make_trajectory(_spec(WAYPOINTS)),
        "constant": Constant(("roll", "pitch"), [0.1, -0.2]),
    }


ALL = _all()

# Times away from the ramp end (t = ramp) and the waypoint times, where the highest orders jump.
SMOOTH_TIMES = {
    "circle": [0.35, 0.9, 1.7, 2.6, 5.3],
    "circle_no_ramp": [0.1, 1.0, 3.3],
    "figure_eight": [0.2, 0.55, 0.85, 1.4, 4.2],
    "figure_eight_no_ramp": [0.1, 1.0, 3.3],
    "waypoints": [0.1, 0.7, 1.2, 1.7, 1.95, 2.6, 3.9, 4.5],
    "constant": [-1.0, 0.0, 2.0],
}


def _fd(traj: Trajectory, t: float, h: float) -> np.ndarray:
    """Fourth-order central difference of every row of the derivative block: (4, k)."""
    f = np.array([_block(traj, t + j * h) for j in (-2, -1, 1, 2)])
    return (f[0, :4] - 8.0 * f[1, :4] + 8.0 * f[2, :4] - f[3, :4]) / (12.0 * h)


def _block(traj: Trajectory, t: float) -> np.ndarray:
    out = np.full((5, traj.dim), np.nan)
    traj.derivatives(t, out)
    return out


# --------------------------------------------------------------------------- contract


@pytest.mark.parametrize("name", list(ALL))
def test_contract_shape_finite_deterministic(name: str) -> None:
    traj = ALL[name]
    k = len(traj.axes)
    assert k == traj.dim >= 1
    for t in [-1.0, 0.0, 0.123, 1.0, 2.0, 10.0]:
        a = _block(traj, t)  # starts as NaN: every entry must be written
        assert a.shape == (5, k)
        assert np.all(np.isfinite(a)), (name, t)
        np.testing.assert_array_equal(a, _block(traj, t))
        s = traj.sample(t)
        assert isinstance(s, TrajectorySample)
        for row, field in zip(a, s, strict=True):
            assert field.shape == (k,)
            np.testing.assert_array_equal(field, row)


@pytest.mark.parametrize("name", list(ALL))
def test_sample_many_equals_repeated_derivatives(name: str) -> None:
    traj = ALL[name]
    # Include t < 0, the ramp ends and waypoint times exactly, and past the last waypoint.
    t = np.concatenate(
        [np.linspace(-0.5, 6.0, 157), [0.0, 1.0, 2.0], np.asarray(WAYPOINTS["times"])]
    )
    many = traj.sample_many(t)
    assert many.shape == (t.size, 5, traj.dim)
    for i, ti in enumerate(t):
        np.testing.assert_allclose(many[i], _block(traj, float(ti)), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", list(ALL))
def test_each_derivative_matches_finite_difference_of_the_one_below(name: str) -> None:
    traj = ALL[name]
    h = 1e-3
    for t in SMOOTH_TIMES[name]:
        exact = _block(traj, t)[1:]
        fd = _fd(traj, t, h)
        scale = np.max(np.abs(exact), axis=1, keepdims=True) + 1e-300
        # Per order, relative to that order's magnitude (with an absolute floor where it is zero).
        err = np.abs(fd - exact) / np.maximum(scale, 1e-6)
        assert np.all(err < 1e-5), (name, t, err)


@pytest.mark.parametrize("spec", [CIRCLE, FIGURE_EIGHT, WAYPOINTS])
def test_make_trajectory_from_every_schema_type(spec: dict) -> None:
    traj = make_trajectory(_spec(spec))
    assert traj.axes == tuple(spec["axes"])
    assert set(TRAJECTORY_TYPES) == {"circle", "figure_eight", "waypoints", "recorded"}


def test_make_trajectory_rejects_unknown_spec() -> None:
    with pytest.raises(TypeError, match="valid types: circle, figure_eight, recorded, waypoints"):
        make_trajectory(object())  # type: ignore[arg-type]


# --------------------------------------------------------------------------- circle


def test_circle_closed_form() -> None:
    traj = make_trajectory(_spec(CIRCLE))
    c, r, w, T, a0 = np.array(CIRCLE["center"]), 0.3, 1.0, 2.0, 0.3
    t = np.linspace(0.0, 8.0, 801)
    d = traj.sample_many(t)
    # The radius is constant and the start point is at start_angle, at rest.
    np.testing.assert_allclose(np.linalg.norm(d[:, 0] - c, axis=1), r, rtol=1e-13)
    np.testing.assert_allclose(d[0, 0], c + r * np.array([math.cos(a0), math.sin(a0)]))
    np.testing.assert_allclose(d[0, 1:4], 0.0, atol=1e-15)
    # ... but not the 4th derivative: a4(0) = 60 omega / T^3, along the tangent.
    np.testing.assert_allclose(np.linalg.norm(d[0, 4]), r * 60.0 * w / T**3, rtol=1e-13)
    # After the ramp: speed r*omega, centripetal acceleration r*omega^2 towards the centre.
    post = t >= T
    np.testing.assert_allclose(np.linalg.norm(d[post, 1], axis=1), r * w, rtol=1e-13)
    np.testing.assert_allclose(d[post, 2], -(w**2) * (d[post, 0] - c), atol=1e-13)
    # The phase at the end of the ramp is a0 + omega*T/2 (the integral of the ramp polynomial).
    x_end = traj.sample(T).x - c
    assert math.isclose(math.atan2(x_end[1], x_end[0]), a0 + w * T / 2, rel_tol=1e-12)
    # Counter-clockwise for omega > 0 (the first axis takes the cosine): the phase only grows.
    z = (d[:, 0, 0] - c[0]) + 1j * (d[:, 0, 1] - c[1])
    assert np.all(np.diff(np.unwrap(np.angle(z)))[1:] > 0)


def test_circle_ramp_end_continuity() -> None:
    """x_d, ẋ_d, ẍ_d, x⃛_d are continuous at t = ramp; x_d⁽⁴⁾ jumps (a⁽⁴⁾ = 60ω/T³ → 0)."""
    traj = CircleTrajectory((0.0, 0.0), 1.0, angular_velocity=2.0, ramp=0.5, start_angle=0.0)
    eps = 1e-9
    before, after = _block(traj, 0.5 - eps), _block(traj, 0.5)
    np.testing.assert_allclose(before[:4], after[:4], atol=1e-6)
    jump = np.linalg.norm(before[4] - after[4])
    assert math.isclose(jump, 60.0 * 2.0 / 0.5**3, rel_tol=1e-6)  # radius 1: |Δx⁽⁴⁾| = |Δa⁽⁴⁾|


def test_circle_in_xz_plane_and_negative_time() -> None:
    traj = make_trajectory(
        _spec({**CIRCLE, "axes": ["x", "z"], "ramp": 0.0, "angular_velocity": -2.0})
    )
    assert traj.axes == ("x", "z")
    s = traj.sample(0.0)
    np.testing.assert_allclose(s.x, [1.2 + 0.3 * math.cos(0.3), 0.6 + 0.3 * math.sin(0.3)])
    # ramp = 0: full speed from t = 0, clockwise for omega < 0.
    np.testing.assert_allclose(s.xd, -2.0 * 0.3 * np.array([-math.sin(0.3), math.cos(0.3)]))
    np.testing.assert_array_equal(_block(traj, -3.0), _block(traj, 0.0))


# --------------------------------------------------------------------------- figure eight


def test_figure_eight_extents_and_crossing() -> None:
    spec = {**FIGURE_EIGHT, "ramp": 0.0, "angular_velocity": 1.0, "start_angle": 0.2}
    traj = make_trajectory(_spec(spec))
    t = np.linspace(0.0, 2 * math.pi, 20001)
    x = traj.sample_many(t)[:, 0]
    c = np.array(spec["center"])
    np.testing.assert_allclose(x.max(axis=0) - x.min(axis=0), [0.4, 0.25], rtol=1e-6)
    np.testing.assert_allclose((x.max(axis=0) + x.min(axis=0)) / 2, c, atol=1e-9)
    # a = pi and a = 2 pi both land on the centre: the figure crosses itself there.
    for a in (math.pi, 2 * math.pi):
        np.testing.assert_allclose(traj.sample(a - 0.2).x, c, atol=1e-15)
    # Closed after one lap of the phase.
    np.testing.assert_allclose(x[-1], x[0], atol=1e-12)


def test_figure_eight_starts_at_rest_with_ramp() -> None:
    traj = make_trajectory(_spec(FIGURE_EIGHT))
    s = traj.sample(0.0)
    np.testing.assert_allclose(s.x, FIGURE_EIGHT["center"], atol=1e-15)
    np.testing.assert_allclose([s.xd, s.xdd, s.xddd], 0.0, atol=1e-15)


# --------------------------------------------------------------------------- waypoints


def test_waypoints_pass_through_points_at_rest() -> None:
    traj = make_trajectory(_spec(WAYPOINTS))
    for ti, p in zip(WAYPOINTS["times"], WAYPOINTS["points"], strict=True):
        for t in (ti - 1e-12, ti, ti + 1e-12):  # from either side of the boundary
            b = _block(traj, t)
            np.testing.assert_allclose(b[0], p, atol=1e-9)
            np.testing.assert_allclose(b[1:3], 0.0, atol=1e-9)


def test_waypoints_hold_before_and_after() -> None:
    traj = make_trajectory(_spec(WAYPOINTS))
    for t, p in ((-1.0, WAYPOINTS["points"][0]), (0.49, WAYPOINTS["points"][0])):
        np.testing.assert_array_equal(_block(traj, t)[0], p)
        np.testing.assert_array_equal(_block(traj, t)[1:], 0.0)
    for t in (4.0, 4.01, 100.0):
        np.testing.assert_array_equal(_block(traj, t)[0], WAYPOINTS["points"][-1])
        np.testing.assert_array_equal(_block(traj, t)[1:], 0.0)


def test_waypoints_midpoint_and_peak_speed() -> None:
    """Independent closed form of the rest-to-rest quintic: midway it is halfway, at 15/8 Δ/h."""
    traj = WaypointsTrajectory(("y",), [1.0, 3.0], [[0.0], [4.0]])
    s = traj.sample(2.0)
    assert math.isclose(s.x[0], 2.0, rel_tol=1e-15)
    assert math.isclose(s.xd[0], 15.0 / 8.0 * 4.0 / 2.0, rel_tol=1e-15)
    assert abs(s.xdd[0]) < 1e-12  # peak speed: the acceleration crosses zero
    assert math.isclose(s.xdddd[0], 0.0, abs_tol=1e-12)  # s''''(1/2) = 0


# --------------------------------------------------------------------------- constant, errors


def test_constant_holds_value() -> None:
    traj = Constant(["x", "elbow"], np.array([0.2, -1.0]))
    np.testing.assert_array_equal(_block(traj, 3.0), [[0.2, -1.0]] + [[0.0, 0.0]] * 4)
    assert traj.sample_many(np.arange(4.0)).shape == (4, 5, 2)


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: CircleTrajectory((0, 0), 1.0, 1.0, axes=("x", "x")), "distinct"),
        (lambda: CircleTrajectory((0, 0), 1.0, 1.0, axes=("x",)), "expected 2 axes"),
        (lambda: CircleTrajectory((0, 0), -1.0, 1.0), "radius"),
        (lambda: CircleTrajectory((0, 0), 1.0, 1.0, ramp=-1.0), "ramp"),
        (lambda: FigureEightTrajectory((0, 0), 1.0, 0.0, 1.0), "height"),
        (lambda: WaypointsTrajectory(("x",), [0.0, 0.0], [[0.0], [1.0]]), "increasing"),
        (lambda: WaypointsTrajectory(("x", "y"), [0.0, 1.0], [[0.0], [1.0]]), "shape"),
        (lambda: Constant(("x", "y"), [1.0]), "entries"),
    ],
)
def test_bad_arguments_are_named(build, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        build()


# --------------------------------------------------------------------------- compiled blocks

#: the built-in trajectories' ramp ends and waypoint times, where the highest orders jump
_EDGES = [0.0, 1.0, 2.0, *WAYPOINTS["times"]]


def _block_times() -> np.ndarray:
    """Before the start, inside the ramps, each ramp end and waypoint time exactly and one ulp
    either side, after the end, far after; in a shuffled order (the waypoint kernel starts its
    search from the last sample's segment)."""
    edges = np.asarray(_EDGES)
    t = np.concatenate(
        [
            [-3.0, -1e-9, 1e-300, 0.05, 0.5, 1.5, 100.0, 1e6],
            np.linspace(-0.5, 6.0, 131),
            edges,
            np.nextafter(edges, -math.inf),
            np.nextafter(edges, math.inf),
        ]
    )
    return np.random.default_rng(3).permutation(t)


#: the columns of a 7-wide block each trajectory's coordinates go to (not in order)
_COLUMNS = {1: [4], 2: [5, 1], 3: [6, 0, 3]}


def _into(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    """The trajectory's block written by sample_into into scattered columns of a larger,
    NaN-filled (N + 3, 5, 7) array; checks that nothing else was written; returns (N, 5, k)."""
    idx = np.array(_COLUMNS[traj.dim], dtype=np.int64)
    out = np.full((t.size + 3, 5, 7), np.nan)
    traj.sample_into(np.ascontiguousarray(t, dtype=float), out, idx)
    others = np.setdiff1d(np.arange(7), idx)
    assert np.isnan(out[t.size :]).all() and np.isnan(out[:, :, others]).all()
    return out[: t.size][:, :, idx]


@pytest.mark.parametrize("name", list(ALL))
def test_compiled_block_equals_the_scalar_derivatives(name: str) -> None:
    """The kernel's block, in the columns it is given, is derivatives() at every time (the
    same arithmetic: to rounding), and sample_many is the same block in a new array."""
    traj = ALL[name]
    t = _block_times()
    block = _into(traj, t)
    for i, ti in enumerate(t):
        exact = _block(traj, float(ti))
        scale = np.max(np.abs(exact), axis=1, keepdims=True)
        np.testing.assert_allclose(block[i], exact, rtol=1e-12, atol=0.0, err_msg=str(ti))
        assert np.all(np.abs(block[i] - exact) <= 1e-12 * scale), (name, ti)
    np.testing.assert_array_equal(traj.sample_many(t), block)
    assert traj.sample_many(np.zeros(0)).shape == (0, 5, traj.dim)


def _phase_polynomial(w: float, T: float, a0: float) -> tuple[np.ndarray, float]:
    """An independent a(t) on the ramp: a0 + the integral of omega s(tau/T) from 0 (numpy's
    polynomials), and a(T); past the ramp a = a(T) + omega (t - T)."""
    P = np.polynomial.Polynomial
    s = P([0.0, 0.0, 0.0, 10.0 / T**3, -15.0 / T**4, 6.0 / T**5])
    a = (w * s).integ(lbnd=0.0) + a0
    return a, float(a(T))


def _phase_jet(spec: dict, t: float) -> np.ndarray:
    """a(t) and its 1st..4th derivatives from :func:`_phase_polynomial` (t < 0 as t = 0)."""
    w, T, a0 = spec["angular_velocity"], spec["ramp"], spec["start_angle"]
    t = max(t, 0.0)
    if t >= T:
        a_T = _phase_polynomial(w, T, a0)[1] if T > 0 else a0
        return np.array([a_T + w * (t - T), w, 0.0, 0.0, 0.0])
    a, _ = _phase_polynomial(w, T, a0)
    return np.array([a.deriv(r)(t) if r else a(t) for r in range(5)])


def _exp_i_jet(a: np.ndarray) -> np.ndarray:
    """d^r/dt^r exp(i a(t)), r = 0..4, from a(t)'s derivatives, by Taylor series arithmetic:
    with g_k = a^(k)/k! and f = exp(i g), f_0 = exp(i g_0), f_k = (i/k) sum_j j g_j f_(k-j)
    (from f' = i g' f), and the r-th derivative r! f_r. Independent of the kernels'
    Faa di Bruno formulas."""
    g = a / np.array([math.factorial(k) for k in range(5)])
    f = np.zeros(5, dtype=complex)
    f[0] = np.exp(1j * g[0])
    for k in range(1, 5):
        f[k] = 1j / k * sum(j * g[j] * f[k - j] for j in range(1, k + 1))
    return f * np.array([math.factorial(k) for k in range(5)])


def _quintic_rows(times: list, points: list, t: float) -> np.ndarray:
    """(5, k): the rest-to-rest quintic of the segment holding t, its coefficients solved from
    its six end conditions (value, velocity, acceleration at both ends) by numpy; held
    before the first time and from the last on."""
    tt, pp = np.asarray(times), np.asarray(points, dtype=float)
    out = np.zeros((5, pp.shape[1]))
    if t < tt[0] or t >= tt[-1]:
        out[0] = pp[0] if t < tt[0] else pp[-1]
        return out
    i = int(np.searchsorted(tt, t, side="right")) - 1
    h = tt[i + 1] - tt[i]
    # rows: p(0), p'(0), p''(0), p(h), p'(h), p''(h) of sum c_m tau^m
    A = np.zeros((6, 6))
    for m in range(6):
        A[0, m] = 1.0 if m == 0 else 0.0
        A[1, m] = 1.0 if m == 1 else 0.0
        A[2, m] = 2.0 if m == 2 else 0.0
        A[3, m] = h**m
        A[4, m] = m * h ** (m - 1) if m >= 1 else 0.0
        A[5, m] = m * (m - 1) * h ** (m - 2) if m >= 2 else 0.0
    for j in range(pp.shape[1]):
        rhs = np.array([pp[i, j], 0.0, 0.0, pp[i + 1, j], 0.0, 0.0])
        p = np.polynomial.Polynomial(np.linalg.solve(A, rhs))
        out[:, j] = [p.deriv(r)(t - tt[i]) if r else p(t - tt[i]) for r in range(5)]
    return out


def _closed_form(name: str, t: float) -> np.ndarray:
    """x_d and its derivatives (5, k) of ALL[name] from the independent forms above."""
    if name.startswith("circle"):
        spec = {**CIRCLE, "ramp": 0.0} if name == "circle_no_ramp" else CIRCLE
        z = spec["radius"] * _exp_i_jet(_phase_jet(spec, t))
        z[0] += complex(*spec["center"])
        return np.stack([z.real, z.imag], axis=1)
    if name.startswith("figure_eight"):
        spec = {**FIGURE_EIGHT, "ramp": 0.0} if name == "figure_eight_no_ramp" else FIGURE_EIGHT
        a = _phase_jet(spec, t)
        x = 0.5 * spec["width"] * _exp_i_jet(a).imag
        y = 0.5 * spec["height"] * _exp_i_jet(2.0 * a).imag
        x[0] += spec["center"][0]
        y[0] += spec["center"][1]
        return np.stack([x, y], axis=1)
    if name == "waypoints":
        return _quintic_rows(WAYPOINTS["times"], WAYPOINTS["points"], t)
    return np.array([[0.1, -0.2]] + [[0.0, 0.0]] * 4)  # the constant


@pytest.mark.parametrize("name", list(ALL))
def test_compiled_block_matches_an_independent_closed_form(name: str) -> None:
    """Every row of the block against the closed forms above (to rounding, per order relative
    to that order's size): the ramp from numpy's integrated polynomial, the phasor's
    derivatives by Taylor arithmetic, each waypoint segment's quintic solved from its ends."""
    t = _block_times()
    block = _into(ALL[name], t)
    for i, ti in enumerate(t):
        ref = _closed_form(name, float(ti))
        scale = np.maximum(np.max(np.abs(ref), axis=1, keepdims=True), 1.0)
        err = np.abs(block[i] - ref) / scale
        assert np.all(err < 1e-9), (name, ti, err)


@pytest.mark.parametrize("name", list(ALL))
def test_compiled_block_rows_match_finite_differences_of_the_row_below(name: str) -> None:
    """Each row of the block is the time derivative of the one above it (fourth-order central
    differences of the block itself, away from the times where the highest orders jump)."""
    traj = ALL[name]
    h = 1e-3
    t = np.asarray(SMOOTH_TIMES[name], dtype=float)
    f = [_into(traj, t + j * h) for j in (-2, -1, 1, 2)]
    fd = (f[0] - 8.0 * f[1] + 8.0 * f[2] - f[3])[:, :4] / (12.0 * h)
    exact = _into(traj, t)[:, 1:]
    scale = np.maximum(np.max(np.abs(exact), axis=2, keepdims=True), 1e-6)
    assert np.all(np.abs(fd - exact) / scale < 1e-5), name


class _Spiral(Trajectory):
    """Not a built-in: evaluated through its own sample_many (Trajectory.sample_into's default)."""

    axes = ("z", "psi")

    def derivatives(self, t: float, out: np.ndarray) -> None:
        for r in range(5):  # z = t^2 e^t / 10, psi = 0.3 t: closed-form derivatives
            out[r, 0] = (t * t + 2 * r * t + r * (r - 1)) * math.exp(t) / 10.0
            out[r, 1] = 0.3 * t if r == 0 else 0.3 if r == 1 else 0.0

    def sample_many(self, t: np.ndarray) -> np.ndarray:
        out = np.empty((len(t), 5, 2))
        for i, ti in enumerate(t):
            self.derivatives(float(ti), out[i])
        return out


def test_desired_task_blocks_equal_its_sample_by_sample_evaluation() -> None:
    """DesiredTask.evaluate_block: each built-in trajectory's kernel writes its own columns (in
    or out of order), a trajectory that is not built in goes through its sample_many, held
    coordinates keep their value; every entry of the block is evaluate()'s at that time."""
    from rlfj.loop.sim import DesiredTask

    names = ["x", "y", "z", "roll", "pitch", "yaw", "psi", "elbow"]
    hold = np.arange(1.0, 9.0)
    circle = CircleTrajectory((0.1, 0.2), 0.3, 1.5, axes=("y", "x"), ramp=0.7)
    eight = FigureEightTrajectory((0.0, 1.0), 0.4, 0.2, -1.0, axes=("roll", "yaw"), ramp=0.5)
    path = WaypointsTrajectory(("pitch",), [0.2, 1.0, 1.7], [[0.0], [0.5], [-0.1]])
    cases = [
        DesiredTask(names, circle, hold, extra=[path, Constant(("psi",), [0.25])]),
        DesiredTask(names, eight, hold, extra=[_Spiral()]),
        DesiredTask(names, None, hold),
        DesiredTask(names, make_trajectory(_spec(WAYPOINTS)), hold),
    ]
    t = np.concatenate([[-0.5, 0.0, 0.2, 0.5, 0.7, 1.0, 1.7], np.linspace(0.0, 5.0, 101)])
    for desired in cases:
        out = np.full((t.size + 5, 5, len(names)), np.nan)
        block = desired.evaluate_block(t, out)
        assert block.shape == (t.size, 5, len(names)) and np.shares_memory(block, out)
        assert np.isnan(out[t.size :]).all()
        for i, ti in enumerate(t):
            ref = desired.evaluate(float(ti))
            np.testing.assert_allclose(block[i], ref, rtol=1e-12, atol=1e-15, err_msg=str(ti))


def test_the_block_kernels_run_without_numbas_runtime() -> None:
    """Compiled without NRT, so they cannot allocate (numba refuses to compile a kernel that
    does): a block costs no allocation but the call's own."""
    from rlfj.model import trajectory_kernels as tk

    kernels = [tk.constant_block, tk.circle_block, tk.figure_eight_block, tk.waypoints_block]
    assert all(k.targetoptions.get("_nrt") is False for k in kernels)
