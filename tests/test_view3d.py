"""The 3-D view's framing: every point of the arm and the paths inside the eye's field of view."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlfj.outputs.sinks import view3d
from rlfj.outputs.sinks.view3d import Points, frame, nice_length, up_from_gravity


def camera_coordinates(points: np.ndarray, position, target, up) -> np.ndarray:
    """(right, up, depth) of each point for an eye at ``position`` looking at ``target``
    (the textbook look-at frame, written out here independently of the module)."""
    f = np.asarray(target, float) - np.asarray(position, float)
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    q = points - np.asarray(position, float)
    return np.stack([q @ r, q @ u, q @ f], axis=1)


def arm_and_circle(up_axis: int = 2):
    """A 2-link arm reaching out along x and a horizontal 3 cm circle at its tip."""
    arm = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1], [0.2, 0.0, 0.1], [0.35, 0.0, 0.05]])
    s = np.linspace(0, 2 * np.pi, 50)
    circle = np.stack([0.35 + 0.03 * np.cos(s), 0.03 * np.sin(s), np.full_like(s, 0.05)], axis=1)
    return arm, circle


@pytest.mark.parametrize("scale", [0.2, 1.0, 10.0])
def test_every_point_is_in_view_and_the_eye_is_not_far_off(scale):
    arm_pts, path_pts = arm_and_circle()
    arm_pts, path_pts = arm_pts * scale, path_pts * scale
    arm, path = Points(per_call=64), Points()
    arm.add(arm_pts)
    path.add(path_pts)
    cam = frame(arm, path, base=arm_pts[0], up=np.array([0.0, 0.0, 1.0]))
    c = camera_coordinates(np.vstack([arm_pts, path_pts]), cam.position, cam.target, cam.up)
    assert np.all(c[:, 2] > 0)  # in front of the eye
    tan_v = math.tan(math.radians(view3d.FIT_FOV_Y_DEG) / 2)
    assert np.all(np.abs(c[:, 1]) / c[:, 2] <= tan_v + 1e-9)
    assert np.all(np.abs(c[:, 0]) / c[:, 2] <= view3d.ASPECT * tan_v + 1e-9)
    # not far off: some point reaches at least half of the fitted angle (the arm fills the view)
    reach = np.maximum(np.abs(c[:, 1]) / tan_v, np.abs(c[:, 0]) / (view3d.ASPECT * tan_v))
    assert (reach / c[:, 2]).max() > 0.5
    # the axes and the grid follow the arm's size, not rerun's 1 m
    size = np.linalg.norm(arm_pts.max(0) - arm_pts.min(0))
    assert 0.15 * size <= cam.axis_length_m <= 0.4 * size
    assert cam.grid_spacing_m <= 0.2 * size


def test_a_vertical_path_plane_is_seen_from_the_side_away_from_the_base():
    """A path in the plane x = 0.6 in front of an arm at the origin: the eye is in front of
    the path (x > 0.6), not behind the arm."""
    s = np.linspace(0, 2 * np.pi, 40)
    path_pts = np.stack([np.full_like(s, 0.6), 0.1 * np.cos(s), 0.4 + 0.1 * np.sin(s)], axis=1)
    arm, path = Points(), Points()
    arm.add(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.4], [0.6, 0.0, 0.4]]))
    path.add(path_pts)
    cam = frame(arm, path, base=np.zeros(3), up=np.array([0.0, 0.0, 1.0]))
    assert cam.position[0] > 0.6
    d = np.asarray(cam.position) - np.asarray(cam.target)
    d_h = d[:2] / np.linalg.norm(d[:2])
    assert math.degrees(math.acos(d_h[0])) == pytest.approx(view3d.AZIMUTH_DEG, abs=1e-6)


def test_up_follows_gravity():
    np.testing.assert_allclose(up_from_gravity((0.0, -9.81, 0.0)), [0.0, 1.0, 0.0])
    np.testing.assert_allclose(up_from_gravity((0.0, 0.0, 0.0)), [0.0, 0.0, 1.0])
    arm_pts, path_pts = arm_and_circle()
    arm, path = Points(), Points()
    arm.add(arm_pts)
    path.add(path_pts)
    assert frame(arm, path, np.zeros(3), up_from_gravity((0, -9.81, 0))).up_axis == "RUB"
    assert frame(arm, path, np.zeros(3), up_from_gravity((0, 0, -9.81))).up_axis == "RFU"


def test_non_finite_and_far_points_are_left_out():
    p = Points()
    p.add(
        np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [1e6, 0.0, 0.0], [1.0, 1.0, 0.0]]),
        center=np.zeros(3),
        radius=10.0,
    )
    np.testing.assert_array_equal(p.array(), [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    assert Points().empty and Points().size() == 0.0


def test_nice_length():
    assert [nice_length(x) for x in (0.013, 0.25, 0.7, 1.0, 3.0, 47.0)] == [
        0.01,
        0.2,
        0.5,
        1.0,
        2.0,
        20.0,
    ]
