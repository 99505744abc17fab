"""The DART plant against computations that do not use DART."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rlfj.model.plant import FlexibleJointPlant
from rlfj.model.robot import RobotModel

ROBOTS = Path(__file__).resolve().parent.parent / "robots"

# planar2.urdf: two uniform 1 m, 1 kg links, COM at mid-link, izz = 0.0833 about the COM
M1 = M2 = 1.0
L1 = 1.0
LC1 = LC2 = 0.5
I1 = I2 = 0.0833
G = 9.81


def two_link_rhs(K, D, B, u_of_t):
    """Hand-written Spong model of the two-link arm: state (q1, q2, qd1, qd2, p1, p2, pd1, pd2)."""

    def rhs(t, s):
        q, qd, p, pd = s[0:2], s[2:4], s[4:6], s[6:8]
        c2 = math.cos(q[1])
        m11 = I1 + I2 + M1 * LC1**2 + M2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * c2)
        m12 = I2 + M2 * (LC2**2 + L1 * LC2 * c2)
        m22 = I2 + M2 * LC2**2
        h = M2 * L1 * LC2 * math.sin(q[1])
        cor = np.array([-h * (2 * qd[0] * qd[1] + qd[1] ** 2), h * qd[0] ** 2])
        g1 = M1 * G * LC1 * math.cos(q[0]) + M2 * G * (
            L1 * math.cos(q[0]) + LC2 * math.cos(q[0] + q[1])
        )
        g2 = M2 * G * LC2 * math.cos(q[0] + q[1])
        tau = K * (p - q) + D * (pd - qd)
        M = np.array([[m11, m12], [m12, m22]])
        qdd = np.linalg.solve(M, tau - cor - np.array([g1, g2]))
        pdd = (u_of_t(t) - tau) / B
        return np.concatenate([qd, qdd, pd, pdd])

    return rhs


def test_dart_mass_matrix_and_gravity_match_the_hand_written_model():
    model = RobotModel(ROBOTS / "planar2.urdf")
    plant = FlexibleJointPlant(model, [100, 100], [0, 0], [0.05, 0.05], [0, -G, 0], 1e-4)
    q = np.array([0.3, 1.1])
    plant.reset(q)
    c2 = math.cos(q[1])
    m11 = I1 + I2 + M1 * LC1**2 + M2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * c2)
    m12 = I2 + M2 * (LC2**2 + L1 * LC2 * c2)
    m22 = I2 + M2 * LC2**2
    np.testing.assert_allclose(plant.mass_matrix(), [[m11, m12], [m12, m22]], rtol=1e-6)
    g1 = M1 * G * LC1 * math.cos(q[0]) + M2 * G * (L1 * math.cos(q[0]) + LC2 * math.cos(q.sum()))
    g2 = M2 * G * LC2 * math.cos(q.sum())
    np.testing.assert_allclose(plant.gravity_torques(), [g1, g2], rtol=1e-6)
    # at rest: phi = theta + K^-1 g(theta)
    np.testing.assert_allclose(plant.phi, q + np.array([g1, g2]) / 100.0, rtol=1e-6)


def _hand_written_qdd(q, qd, tau):
    """theta_dd of the hand-written model at joint torque tau (K = 1, D = 0, phi = q + tau)."""
    rhs = two_link_rhs(1.0, 0.0, 1.0, lambda t: np.zeros(2))
    return rhs(0.0, np.concatenate([q, qd, q + tau, qd]))[2:4]


def test_link_dynamics_jacobian_and_inverse_model_match_the_hand_written_model():
    model = RobotModel(ROBOTS / "planar2.urdf")
    plant = FlexibleJointPlant(model, [100, 100], [0, 0], [0.05, 0.05], [0, -G, 0], 1e-4)
    plant.reset(np.array([0.2, 0.4]))
    q, qd, tau = np.array([0.3, 1.1]), np.array([0.7, -1.3]), np.array([4.0, -2.5])
    a_q, a_v, m_inv = plant.link_dynamics_jacobian(q, qd, tau)
    h = 1e-6
    ref_q = np.zeros((2, 2))
    ref_v = np.zeros((2, 2))
    for k in range(2):
        e = np.eye(2)[k] * h
        ref_q[:, k] = (_hand_written_qdd(q + e, qd, tau) - _hand_written_qdd(q - e, qd, tau)) / (
            2 * h
        )
        ref_v[:, k] = (_hand_written_qdd(q, qd + e, tau) - _hand_written_qdd(q, qd - e, tau)) / (
            2 * h
        )
    np.testing.assert_allclose(a_q, ref_q, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(a_v, ref_v, rtol=1e-4, atol=1e-6)
    ref_m = np.column_stack(
        [
            (_hand_written_qdd(q, qd, tau + np.eye(2)[k]) - _hand_written_qdd(q, qd, tau))
            for k in (0, 1)
        ]
    )
    np.testing.assert_allclose(m_inv, ref_m, rtol=1e-4)
    # the inverse model: the torque that gives a chosen acceleration
    qdd = np.array([0.5, -2.0])
    np.testing.assert_allclose(
        _hand_written_qdd(q, qd, plant.link_torques(q, qd, qdd)), qdd, rtol=1e-4, atol=1e-6
    )
    # the skeleton's state is left as it was
    np.testing.assert_allclose(plant.skeleton.getPositions(), [0.2, 0.4])
    np.testing.assert_allclose(plant.skeleton.getVelocities(), [0.0, 0.0])


def test_two_link_open_loop_matches_solve_ivp():
    K = np.array([100.0, 80.0])
    D = np.array([0.5, 0.2])
    B = np.array([0.05, 0.04])
    dt = 1e-4

    def u_of_t(t):
        return np.array([4.0 * math.sin(3.0 * t), 1.5 * math.sin(5.0 * t)])

    model = RobotModel(ROBOTS / "planar2.urdf")
    plant = FlexibleJointPlant(model, K, D, B, [0, -G, 0], dt)
    q0 = np.array([-1.2, 0.4])  # released from rest below the horizontal: gravity matters
    plant.reset(q0)
    s0 = np.concatenate([q0, [0, 0], plant.phi.copy(), [0, 0]])
    n = int(round(2.0 / dt))
    thetas = np.zeros((n + 1, 2))
    thetas[0] = plant.theta
    for k in range(n):
        # the command is held over the step (zero-order hold at the physics rate)
        plant.step(u_of_t(k * dt))
        thetas[k + 1] = plant.theta
    t_eval = np.arange(n + 1) * dt
    sol = solve_ivp(
        two_link_rhs(K, D, B, u_of_t),
        (0, 2.0),
        s0,
        t_eval=t_eval,
        rtol=1e-10,
        atol=1e-12,
        method="DOP853",
    )
    assert sol.success
    err = np.max(np.abs(sol.y[0:2].T - thetas))
    assert err < 1e-3, err
    # and the arm really moved (the comparison is not trivially satisfied)
    assert np.ptp(thetas[:, 0]) > 0.5 and np.ptp(thetas[:, 1]) > 1.0


ONE_LINK = """<?xml version="1.0"?>
<robot name="one">
  <link name="base"/>
  <link name="arm">
    <inertial><origin xyz="0.4 0 0"/><mass value="2.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
  </link>
  <joint name="j" type="revolute"><parent link="base"/><child link="arm"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="100" velocity="10"/></joint>
</robot>
"""


def test_one_link_oscillation_frequency(tmp_path):
    urdf = tmp_path / "one.urdf"
    urdf.write_text(ONE_LINK)
    K, B = 50.0, 0.02
    I = 0.1 + 2.0 * 0.4**2  # izz about the COM + m lc^2: inertia about the joint axis
    omega = math.sqrt(K * (1.0 / B + 1.0 / I))
    dt = 1e-5
    model = RobotModel(urdf)
    plant = FlexibleJointPlant(model, [K], [0.0], [B], [0, 0, 0], dt)
    plant.reset(np.zeros(1), phi=np.array([0.05]))
    n = int(round(1.0 / dt))
    defl = np.zeros(n)
    u = np.zeros(1)
    for k in range(n):
        plant.step(u)
        defl[k] = plant.phi[0] - plant.theta[0]
    # upward zero crossings of the deflection, interpolated
    idx = np.nonzero((defl[:-1] < 0) & (defl[1:] >= 0))[0]
    frac = -defl[idx] / (defl[idx + 1] - defl[idx])
    times = (idx + 1 + frac) * dt
    assert len(times) >= 5
    period = np.mean(np.diff(times))
    measured = 2 * math.pi / period
    assert abs(measured / omega - 1.0) < 0.005, (measured, omega)


def test_massless_tool_frame_adds_no_mass():
    model = RobotModel(ROBOTS / "planar2.urdf")
    ee = model.skeleton.getBodyNode("ee")
    assert ee.getMass() < 1e-6


def test_compiled_step_equals_the_numpy_reference():
    """The plant's compiled rotor/coupling kernels against the plain numpy step."""
    K, D, B = np.array([100.0, 80.0]), np.array([0.5, 0.2]), np.array([0.05, 0.04])
    plants = []
    for _ in range(2):
        p = FlexibleJointPlant(RobotModel(ROBOTS / "planar2.urdf"), K, D, B, [0, -G, 0], 1e-4)
        p.reset(np.array([-1.2, 0.4]))
        plants.append(p)
    fast, slow = plants
    for k in range(2000):
        u = np.array([4.0 * math.sin(3e-4 * k), 1.5 * math.sin(5e-4 * k)])
        fast.step(u)
        slow.step_reference(u)
    for name in ("theta", "theta_dot", "phi", "phi_dot", "tau_J"):
        np.testing.assert_allclose(
            getattr(fast, name), getattr(slow, name), rtol=1e-12, atol=1e-12, err_msg=name
        )


@pytest.mark.parametrize("name", ["planar2_circle.yaml", "iiwa14_waypoints_arm_angle.yaml"])
def test_unconstrained_link_step_is_world_step_bit_for_bit(name):
    from rlfj.runner import build
    from rlfj.scenario.load import load_scenario

    path = Path(__file__).resolve().parent.parent / "scenarios" / name
    a, b = build(load_scenario(path)).plant, build(load_scenario(path)).plant
    bare = b.unconstrained_link_step()
    assert bare is not None
    fd, iv, ip = bare
    rng = np.random.default_rng(4)
    for _ in range(3000):
        f = rng.normal(size=a.n) * 5.0
        a.skeleton.setForces(f)
        b.skeleton.setForces(f)
        a.world.step()
        fd()
        iv(b.dt)
        ip(b.dt)
    np.testing.assert_array_equal(b.skeleton.getPositions(), a.skeleton.getPositions())
    np.testing.assert_array_equal(b.skeleton.getVelocities(), a.skeleton.getVelocities())
    assert np.abs(a.skeleton.getPositions() - a.theta).max() > 1e-3  # the links did move


def test_a_joint_the_constraint_solver_handles_needs_the_world_step():
    from rlfj.runner import build
    from rlfj.scenario.load import load_scenario

    path = Path(__file__).resolve().parent.parent / "scenarios" / "planar2_circle.yaml"
    plant = build(load_scenario(path)).plant
    assert plant.unconstrained_link_step() is not None
    plant.set_link_friction(0, 0.0, 0.5)  # Coulomb friction: a constraint in DART
    assert plant.unconstrained_link_step() is None
    plant.set_link_friction(0, 0.0, 0.0)
    plant.skeleton.getJoint(1).setLimitEnforcement(True)
    assert plant.unconstrained_link_step() is None


def test_a_base_away_from_the_origin_is_stepped_with_the_arm():
    """Only a base welded at the origin is left out of the step (its transform must be the
    identity for the products to be exact): one placed elsewhere stays."""
    import dartpy as dart

    from rlfj.model.plant import without_welded_base
    from rlfj.runner import build
    from rlfj.scenario.load import load_scenario

    path = Path(__file__).resolve().parent.parent / "scenarios" / "planar2_circle.yaml"
    plant = build(load_scenario(path)).plant
    assert without_welded_base(plant.skeleton) is not None
    assert plant.link_stepper().skeleton is not plant.skeleton
    moved = dart.math.Isometry3()
    moved.set_translation(np.array([0.0, 0.0, 0.5]))
    plant.skeleton.getRootBodyNode(0).getParentJoint().setTransformFromParentBodyNode(moved)
    assert without_welded_base(plant.skeleton) is None
    assert plant.link_stepper().skeleton is plant.skeleton
