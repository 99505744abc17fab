"""The Colbaugh-Gallegos controller and the task-space kinematics it uses."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rlfj.controllers.base import ControllerContext, Measurement, Reference
from rlfj.controllers.colbaugh_gallegos import ColbaughGallegos
from rlfj.model.kinematics import TaskSpace, solve_ik
from rlfj.model.robot import RobotModel
from rlfj.runner import run_scenario
from rlfj.scenario.load import load_scenario

from .conftest import write_scenario

ROBOTS = Path(__file__).resolve().parent.parent / "robots"


@pytest.fixture(scope="module")
def planar_task() -> TaskSpace:
    model = RobotModel(ROBOTS / "planar2.urdf")
    return TaskSpace(model.kinematics_clone(), model.joint_names, "ee", ["x", "y"])


def test_jacobian_and_its_derivative_against_finite_differences(planar_task):
    rng = np.random.default_rng(1)
    h = 1e-6
    for _ in range(5):
        q = rng.uniform(-2, 2, 2)
        qd = rng.uniform(-1, 1, 2)
        x, J, Jd = planar_task.at(q, qd)
        J_fd = np.column_stack(
            [
                (planar_task.at(q + h * ei)[0] - planar_task.at(q - h * ei)[0]) / (2 * h)
                for ei in np.eye(2)
            ]
        )
        np.testing.assert_allclose(J, J_fd, atol=1e-8)
        Jd_fd = (planar_task.at(q + h * qd)[1] - planar_task.at(q - h * qd)[1]) / (2 * h)
        np.testing.assert_allclose(Jd, Jd_fd, atol=1e-7)
        # closed form of the two-link forward kinematics
        assert x[0] == pytest.approx(math.cos(q[0]) + math.cos(q.sum()), abs=1e-12)
        assert x[1] == pytest.approx(math.sin(q[0]) + math.sin(q.sum()), abs=1e-12)


def test_ik_reaches_the_target_and_fails_clearly_when_out_of_reach(planar_task):
    target = np.array([1.5, 0.6])
    q = solve_ik(planar_task, np.array([0.0, 1.5]), target)
    np.testing.assert_allclose(planar_task.at(q)[0], target, atol=1e-9)
    from rlfj.errors import ModelError

    with pytest.raises(ModelError, match="initial IK failed"):
        solve_ik(planar_task, np.array([0.0, 1.5]), np.array([3.0, 0.0]))


def _reference_controller(gains, K_hat, dt):
    """An independent, plain transcription of eqs. (4)-(5) with analytic two-link kinematics."""
    k1, k2, gam, ka, eps, lam = (gains[k] for k in ("k1", "k2", "gamma", "ka", "epsilon", "lambda"))
    s1, s2, s3 = gains["sigma"]
    b1, b2, b3 = gains["beta"]
    st = {"w": np.zeros(2), "f": np.zeros(2), "A": np.zeros((2, 2)), "B": np.zeros((2, 2))}

    def kin(q, qd):
        c1, s1_, c12, s12 = math.cos(q[0]), math.sin(q[0]), math.cos(q.sum()), math.sin(q.sum())
        x = np.array([c1 + c12, s1_ + s12])
        J = np.array([[-s1_ - s12, -s12], [c1 + c12, c12]])
        w1, w12 = qd[0], qd.sum()
        Jd = np.array([[-c1 * w1 - c12 * w12, -c12 * w12], [-s1_ * w1 - s12 * w12, -s12 * w12]])
        return x, J, Jd

    def step(th, thd, ph, phd, xd):
        x, J, Jd = kin(th, thd)
        e = xd[0] - x
        ed = xd[1] - J @ thd
        w, f, A, B = st["w"], st["f"], st["A"], st["B"]
        wd = -2 * gam * w + gam**2 * ed
        q = ed + k2 / (k1 * gam) * e - w / gam
        fd = -s1 * f + b1 * q
        Ad = -s2 * A + b2 * np.outer(q, xd[2])
        Bd = -s3 * B + b3 * np.outer(q, xd[1])
        Fd = A @ xd[2] + B @ xd[1] + f + k1 * gam**2 * w + k2 * gam**2 * e
        Fdd = (
            Ad @ xd[2]
            + A @ xd[3]
            + Bd @ xd[1]
            + B @ xd[2]
            + fd
            + k1 * gam**2 * wd
            + k2 * gam**2 * ed
        )
        Td = J.T @ Fd
        Tdd = Jd.T @ Fd + J.T @ Fdd
        T = K_hat * (ph - th)
        Tdot = K_hat * (phd - thd)
        E = Td - T
        s = (Tdd - Tdot) + lam * E
        u = gains["f0"] + gains["b"] * np.clip(s / eps, -1, 1) + ka * s
        st["w"], st["f"], st["A"], st["B"] = w + dt * wd, f + dt * fd, A + dt * Ad, B + dt * Bd
        return u, Td

    return step


def test_controller_matches_an_independent_transcription(planar_task, planar_yaml):
    spec = load_scenario(Path(__file__).resolve().parent.parent / "scenarios/planar2_circle.yaml")
    cspec = spec.spec.controller
    ctx = ControllerContext(planar_task, ("j1", "j2"), ("x", "y"), cspec.rate)
    ctrl = ColbaughGallegos(ctx)
    ctrl.reset(cspec, np.random.default_rng(0))
    g = planar_yaml["controller"]["gains"]
    ref = _reference_controller(g, 100.0, 1.0 / cspec.rate)
    rng = np.random.default_rng(3)
    for k in range(20):
        th, thd = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        ph, phd = th + rng.uniform(-0.1, 0.1, 2), thd + rng.uniform(-0.5, 0.5, 2)
        xd = rng.uniform(-1, 1, (5, 2))
        cmd = ctrl.update(k * 1e-4, Measurement(th, thd, ph, phd), Reference(xd))  # fast path
        u_ref, Td_ref = ref(th, thd, ph, phd, xd)
        np.testing.assert_allclose(cmd.u, u_ref, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(cmd.diagnostics["T_d"], Td_ref, rtol=1e-9, atol=1e-9)


def test_torque_rate_is_the_derivative_of_the_desired_torque(tmp_path, planar_yaml):
    planar_yaml["simulation"]["duration"] = 0.6
    result = run_scenario(write_scenario(tmp_path, planar_yaml), write_outputs=False)
    t = result.t
    Td = result.signal("T_d")
    Td_dot = result.signal("T_d_dot")
    dt = t[1] - t[0]
    fd = (Td[2:] - Td[:-2]) / (2 * dt)
    sel = t[1:-1] > 0.05
    scale = np.max(np.abs(Td_dot[1:-1][sel]))
    err = np.max(np.abs(fd[sel] - Td_dot[1:-1][sel]))
    assert scale > 1.0  # the torque really moves
    assert err < 1e-2 * scale, (err, scale)


def test_controller_sees_only_kinematics_and_measurements(planar_task):
    """The controller's kinematic model is its own copy: moving it does not move the plant."""
    model = RobotModel(ROBOTS / "planar2.urdf")
    clone = model.kinematics_clone()
    clone.set_state(np.array([0.7, -0.3]), np.zeros(2))
    np.testing.assert_allclose(model.skeleton.getPositions(), [0.0, 0.0])


@pytest.mark.parametrize("scenario", ["planar2_circle.yaml", "iiwa14_waypoints_arm_angle.yaml"])
def test_compiled_kernel_equals_the_numpy_reference(scenario):
    """The fast path (numba kernel) and the readable numpy implementation agree sample by sample,
    including the wrapped orientation errors of the 7-DOF task."""
    from rlfj.runner import build

    root = Path(__file__).resolve().parent.parent / "scenarios"
    scn = load_scenario(root / scenario)
    fast = build(scn).controller
    slow = build(scn).controller
    rng = np.random.default_rng(7)
    for c in (fast, slow):
        c.reset(scn.spec.controller, np.random.default_rng(0))
    n = fast.n
    th0 = build(scn).theta0
    for k in range(30):
        th = th0 + rng.uniform(-0.05, 0.05, n)
        thd, ph = rng.uniform(-0.5, 0.5, n), th + rng.uniform(-0.01, 0.01, n)
        phd = rng.uniform(-0.5, 0.5, n)
        xd = rng.uniform(-1, 1, (5, n))
        xd[0] += fast.context.task.at(th)[0]
        if k % 7 == 3:
            xd[0] += 2 * np.pi  # wrapped orientation errors must not see the extra turn
        m = Measurement(th, thd, ph, phd)
        a = fast.update(k * 1e-4, m, Reference(xd))
        b = slow.update_reference(k * 1e-4, m, Reference(xd))
        np.testing.assert_allclose(a.u, b.u, rtol=1e-10, atol=1e-9)
        for key in ("T", "T_d", "E", "s", "w", "f", "A", "B", "T_d_dot"):
            np.testing.assert_allclose(
                a.diagnostics[key], b.diagnostics[key], rtol=1e-10, atol=1e-9, err_msg=key
            )
        for key in ("w_norm", "f_norm", "A_norm", "B_norm"):
            np.testing.assert_allclose(
                a.diagnostics[key], b.diagnostics[key], rtol=1e-10, atol=1e-12, err_msg=key
            )
