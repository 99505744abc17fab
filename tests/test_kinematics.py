"""Task coordinates, augmentations and the initial IK (rlfj.model.kinematics), on the 7-DOF arm.

Jacobians are checked against central finite differences of h_a, J_a_dot against finite
differences of J_a along theta_dot; the angle definitions against independent formulas.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest

from rlfj.errors import ModelError
from rlfj.model.kinematics import PITCH_LIMIT, TaskSpace, rpy_from_rotation, solve_ik, wrap_angle
from rlfj.model.robot import RobotModel

ROBOTS = Path(__file__).resolve().parent.parent / "robots"
POSE = ["x", "y", "z", "roll", "pitch", "yaw"]
Q0 = np.array([0.0, 0.7, 0.0, -1.5, 0.0, 0.94, 0.0])


@pytest.fixture(scope="module")
def iiwa() -> RobotModel:
    return RobotModel(ROBOTS / "iiwa14.urdf")


def arm_angle(name: str = "psi") -> NS:
    return NS(type="arm_angle", name=name, shoulder="link2", elbow="link4", wrist="link6")


def task_of(model: RobotModel, coordinates, augment) -> TaskSpace:
    return TaskSpace(model.kinematics_clone(), model.joint_names, "tool0", coordinates, augment)


# every augmentation type, each completing a 7-DOF task
TASKS = {
    "arm_angle": (POSE, [arm_angle()]),
    "joint": (POSE, [NS(type="joint", name="j3", joint="joint3")]),
    "link_coordinate": (
        POSE,
        [NS(type="link_coordinate", name="ez", link="link4", coordinate="z")],
    ),
    "position_only": (
        ["x", "y", "z"],
        [
            arm_angle(),
            NS(type="joint", name="j7", joint="joint7"),
            NS(type="link_coordinate", name="wx", link="link6", coordinate="x"),
            NS(type="link_coordinate", name="ey", link="link4", coordinate="y"),
        ],
    ),
}


def _configs(n: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        # bent elbow, pitch away from +-pi/2: a regular region of every task above
        q = Q0 + rng.uniform(-0.4, 0.4, 7)
        yield q, rng.uniform(-1.0, 1.0, 7)


@pytest.mark.parametrize("name", sorted(TASKS))
def test_jacobian_and_derivative_against_finite_differences(iiwa, name):
    coords, aug = TASKS[name]
    task = task_of(iiwa, coords, aug)
    h = 1e-6
    for q, qd in _configs(4, seed=len(name)):
        x, J, Jd = task.at(q, qd)
        J_fd = np.column_stack(
            [wrap_angle(task.at(q + h * e)[0] - task.at(q - h * e)[0]) / (2 * h) for e in np.eye(7)]
        )
        np.testing.assert_allclose(J, J_fd, atol=2e-8, err_msg=f"{name}: J_a")
        Jd_fd = (task.at(q + h * qd)[1] - task.at(q - h * qd)[1]) / (2 * h)
        np.testing.assert_allclose(Jd, Jd_fd, atol=2e-7, err_msg=f"{name}: J_a_dot")


def test_joint_and_link_coordinate_values(iiwa):
    task = task_of(iiwa, ["x", "y", "z"], TASKS["position_only"][1])
    q = Q0 + 0.1
    x, J, Jd = task.at(q, np.ones(7))
    kin = task.kin
    assert x[4] == pytest.approx(q[6])  # j7
    np.testing.assert_array_equal(J[4], np.eye(7)[6])
    np.testing.assert_array_equal(Jd[4], 0.0)
    assert x[5] == pytest.approx(kin.position(kin.body_index("link6"))[0])
    assert x[6] == pytest.approx(kin.position(kin.body_index("link4"))[1])


def _rot(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def test_rpy_are_zyx_euler_angles_of_the_task_frame(iiwa):
    rng = np.random.default_rng(3)
    for _ in range(20):
        rpy = (rng.uniform(-3.1, 3.1), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1))
        np.testing.assert_allclose(rpy_from_rotation(_rot(*rpy)), rpy, atol=1e-12)
    task = task_of(iiwa, POSE, [arm_angle()])
    x, _, _ = task.at(Q0 + 0.2)
    R = task.kin.rotation(task.frame_index)
    np.testing.assert_allclose(_rot(*x[3:6]), R, atol=1e-12)


def test_rpy_rates_reproduce_the_angular_velocity(iiwa):
    """omega = E(rpy) rpy_dot with E's columns z-y'-x'' axes: an independent check of J_rpy."""
    task = task_of(iiwa, POSE, [arm_angle()])
    q, qd = Q0 + 0.3, np.linspace(-1, 1, 7)
    x, J, _ = task.at(q, qd)
    roll, pitch, yaw = x[3:6]
    rates = J[3:6] @ qd
    ez = np.array([0, 0, 1.0])
    y_axis = np.array([-math.sin(yaw), math.cos(yaw), 0])
    x_axis = _rot(0.0, pitch, yaw) @ np.array([1.0, 0, 0])
    omega = rates[0] * x_axis + rates[1] * y_axis + rates[2] * ez
    omega_dart = task.kin.jacobian(task.frame_index)[:3] @ qd
    np.testing.assert_allclose(omega, omega_dart, atol=1e-12)


def test_arm_angle_matches_the_angle_between_the_two_planes(iiwa):
    """psi = signed angle, about the shoulder->wrist axis u, from the normal of the plane through
    u and the vertical to the normal of the shoulder-elbow-wrist plane."""
    task = task_of(iiwa, POSE, [arm_angle()])
    kin = task.kin
    s_i, e_i, w_i = (kin.body_index(n) for n in ("link2", "link4", "link6"))
    for q, _ in _configs(10, seed=7):
        x, _, _ = task.at(q)
        s, e, w = kin.position(s_i), kin.position(e_i), kin.position(w_i)
        u = (w - s) / np.linalg.norm(w - s)
        n_ref = np.cross(u, [0, 0, 1.0])
        n_arm = np.cross(u, e - s)
        n_ref /= np.linalg.norm(n_ref)
        n_arm /= np.linalg.norm(n_arm)
        psi = math.atan2(float(u @ np.cross(n_ref, n_arm)), float(n_ref @ n_arm))
        assert x[6] == pytest.approx(psi, abs=1e-12)


def test_arm_angle_is_the_self_motion_of_the_initial_pose(iiwa):
    """Rotating joint 3 with the other joints re-solved keeps the tool pose and turns psi."""
    task = task_of(iiwa, POSE, [arm_angle()])
    x0, _, _ = task.at(Q0)
    assert x0[6] == pytest.approx(0.0, abs=1e-9)  # elbow in the vertical plane of the shoulder
    target = x0.copy()
    target[6] = 0.4
    q = solve_ik(task, Q0, target)
    x, _, _ = task.at(q)
    np.testing.assert_allclose(wrap_angle(x - target), 0.0, atol=1e-9)
    assert not np.allclose(q, Q0)


def test_errors_of_angle_coordinates_wrap_to_half_open_interval(iiwa):
    task = task_of(iiwa, POSE, [arm_angle()])
    assert list(task.angular) == [False, False, False, True, True, True, True]
    e = np.zeros(7)
    x_d = np.array([1.0, 0, 0, math.pi - 0.1, 0.2, -math.pi + 0.05, 3.0])
    x = np.array([0.0, 0, 0, -math.pi + 0.1, 0.2 + 2 * math.pi, math.pi - 0.05, -3.0])
    task.error(x_d, x, e)
    np.testing.assert_allclose(e, [1.0, 0, 0, -0.2, 0.0, 0.1, 6.0 - 2 * math.pi], atol=1e-12)
    # (-pi, pi]: +pi stays, -pi maps to +pi; position coordinates never wrap
    a = wrap_angle(np.array([math.pi, -math.pi, 3 * math.pi, -3 * math.pi + 1e-9, 7.0]))
    assert a[0] == pytest.approx(math.pi) and a[1] == pytest.approx(math.pi)
    assert a[2] == pytest.approx(math.pi)
    assert np.all(a > -math.pi) and np.all(a <= math.pi)
    x_d[0], x[0] = 10.0, -10.0
    assert task.error(x_d, x, e)[0] == 20.0


def test_pitch_singularity_is_reported(iiwa):
    """At q2 = pi/2 the stretched arm lies flat: the tool x axis is vertical, pitch = +-pi/2."""
    task = task_of(iiwa, POSE, [arm_angle()])
    q = np.zeros(7)
    q[1] = math.pi / 2
    task.at(q)
    R = task.kin.rotation(task.frame_index)
    assert abs(R[2, 0]) == pytest.approx(1.0)
    msg = task.representation_problem(np.zeros(7))
    assert msg is not None and "pitch" in msg and "singularity" in msg
    q[1] = math.pi / 2 - 3 * PITCH_LIMIT
    task.at(q)
    assert task.representation_problem(np.zeros(7)) is None


def test_ik_solves_the_full_augmented_task(iiwa):
    task = task_of(iiwa, POSE, [arm_angle()])
    x0, _, _ = task.at(Q0)
    target = x0 + np.array([0.05, -0.1, 0.08, 0.0, 0.1, 0.2, -0.3])
    q = solve_ik(task, Q0, target)
    x, _, _ = task.at(q)
    np.testing.assert_allclose(wrap_angle(x - target), 0.0, atol=1e-9)


def test_ik_names_what_it_cannot_reach(iiwa):
    task = task_of(iiwa, POSE, [arm_angle()])
    x0, _, _ = task.at(Q0)
    target = x0 + np.array([2.0, 0, 0, 0, 0, 0, 0])
    with pytest.raises(ModelError, match=r"initial IK failed.*\bx: want 2\.594"):
        solve_ik(task, Q0, target)


def test_augmentation_count_and_names_are_checked(iiwa):
    with pytest.raises(ModelError, match=r"task\.augment needs 1 entry; it has 0"):
        task_of(iiwa, POSE, [])
    with pytest.raises(ModelError, match=r"task\.augment needs 1 entry; it has 2"):
        task_of(iiwa, POSE, [arm_angle("a"), arm_angle("b")])
    with pytest.raises(
        ModelError,
        match=r"task\.augment\.0\.elbow: unknown link 'lnk4' \(augmentation 'psi'\) "
        r"\(did you mean 'link4'\?\)",
    ):
        task_of(
            iiwa,
            POSE,
            [NS(type="arm_angle", name="psi", shoulder="link2", elbow="lnk4", wrist="link6")],
        )
    with pytest.raises(
        ModelError,
        match=r"task\.augment\.0\.joint: unknown actuated joint 'joint33' \(augmentation 'j'\) "
        r"\(did you mean 'joint3'\?\)",
    ):
        task_of(iiwa, POSE, [NS(type="joint", name="j", joint="joint33")])
    with pytest.raises(ModelError, match=r"task\.frame: unknown link 'tool1' \(did you mean"):
        TaskSpace(iiwa.kinematics_clone(), iiwa.joint_names, "tool1", POSE, [arm_angle()])
