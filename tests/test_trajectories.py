"""Tests of rlfj.trajectories: derivatives against finite differences, closed-form properties."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlfj.scenario import schema
from rlfj.trajectories import (
    TRAJECTORY_TYPES,
    CircleTrajectory,
    Constant,
    FigureEightTrajectory,
    Trajectory,
    TrajectorySample,
    WaypointsTrajectory,
    make_trajectory,
)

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
    assert set(TRAJECTORY_TYPES) == {"circle", "figure_eight", "waypoints"}


def test_make_trajectory_rejects_unknown_spec() -> None:
    with pytest.raises(TypeError, match="valid types: circle, figure_eight, waypoints"):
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
