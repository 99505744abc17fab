"""The compiled chain kinematics (Kinematics.chain_arrays, rlfj.model.kinematics_kernels.chain_fk /
body_jacobian / task_eval, TaskSpace.compute) against DART itself (world transforms,
getWorldJacobian, getJacobianClassicDeriv) and against the reference TaskSpace.evaluate."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace as NS

import dartpy as dart
import numpy as np
import pytest
from numba import njit

from rlfj.model import kinematics_kernels as kk
from rlfj.model.kinematics import TaskSpace, wrap_angle
from rlfj.model.robot import Kinematics, RobotModel, UnsupportedJointError
from rlfj.runner import build
from rlfj.scenario.load import load_scenario

from .allocations import allocations_grow_with_calls
from .conftest import ROBOTS, SCENARIOS, write_scenario

TOL = dict(rtol=1e-10, atol=1e-12)
SCENARIO_FILES = sorted(SCENARIOS.glob("*.yaml"))

# A tree (two branches off 'a'), tilted axes, a fixed joint in the middle of the chain, a
# prismatic joint and a massless frame; every joint's child-body transform is then made
# non-trivial in _skewed() (DART's URDF loader leaves it at the identity).
TREE_URDF = """<?xml version="1.0"?>
<robot name="tree">
  <link name="base"/>
  <link name="a"><inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0"
    ixz="0" iyz="0"/></inertial></link>
  <link name="b"><inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0"
    ixz="0" iyz="0"/></inertial></link>
  <link name="bf"/>
  <link name="c"><inertial><mass value="0.5"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0"
    ixz="0" iyz="0"/></inertial></link>
  <link name="d"><inertial><mass value="0.5"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0"
    ixz="0" iyz="0"/></inertial></link>
  <link name="tip"/>
  <joint name="ja" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.3 -0.7 1.1"/><axis xyz="0.48 0.6 -0.64"/>
    <limit lower="-10" upper="10" effort="1" velocity="1"/></joint>
  <joint name="jb" type="prismatic"><parent link="a"/><child link="b"/>
    <origin xyz="0.5 0 0" rpy="-0.4 0.2 0.9"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-10" upper="10" effort="1" velocity="1"/></joint>
  <joint name="jbf" type="fixed"><parent link="b"/><child link="bf"/>
    <origin xyz="0.05 0.1 -0.2" rpy="0.5 0.1 -0.3"/></joint>
  <joint name="jc" type="continuous"><parent link="bf"/><child link="c"/>
    <origin xyz="0.3 0.1 0" rpy="0 0.5 0"/><axis xyz="0 1 0"/></joint>
  <joint name="jd" type="revolute"><parent link="a"/><child link="d"/>
    <origin xyz="0 0.4 0.1" rpy="1.0 0 0.2"/><axis xyz="1 0 0"/>
    <limit lower="-10" upper="10" effort="1" velocity="1"/></joint>
  <joint name="jtip" type="fixed"><parent link="c"/><child link="tip"/>
    <origin xyz="0.2 0 0.05"/></joint>
</robot>
"""


def _tree_model(tmp_path: Path, locked=()) -> RobotModel:
    p = tmp_path / "tree.urdf"
    p.write_text(TREE_URDF)
    return RobotModel(p, actuated=["ja", "jb", "jc", "jd"], locked=locked)


def _skewed(kin_model: RobotModel, seed: int = 3) -> Kinematics:
    """A kinematic copy of the model whose joints all have non-identity child-body transforms."""
    skel = kin_model.skeleton.clone()
    rng = np.random.default_rng(seed)
    for i in range(skel.getNumJoints()):
        T = dart.math.Isometry3()
        a = rng.normal(size=3)
        c, s = math.cos(np.linalg.norm(a)), math.sin(np.linalg.norm(a))
        u = a / np.linalg.norm(a)
        K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
        T.set_rotation(np.eye(3) * c + s * K + (1 - c) * np.outer(u, u))
        T.set_translation(rng.uniform(-0.2, 0.2, 3))
        skel.getJoint(i).setTransformFromChildBodyNode(T)
    return Kinematics(skel, own_state=True)


def _states(n: int, seed: int, count: int = 5):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield rng.uniform(-math.pi, math.pi, n), rng.uniform(-2.0, 2.0, n)


def _check_against_dart(kin: Kinematics, seed: int) -> None:
    ci, cf = kin.chain_arrays()
    nb, n = int(ci[0]), int(ci[1])
    assert nb == len(kin.body_names) and n == kin.ndof
    work = np.zeros(kk.work_size(nb, n, 0))
    J = np.zeros((6, n))
    Jd = np.zeros((6, n))
    for q, qd in _states(n, seed):
        kin.set_state(q, qd)
        kk.chain_fk(ci, cf, q, qd, True, nb, work)
        for b in range(nb):
            o = kk.WORK_STRIDE * b
            T = kin.transform(b)
            R = work[o + kk.W_R : o + kk.W_R + 9].reshape(3, 3)
            np.testing.assert_allclose(R, T[:3, :3], **TOL, err_msg=f"R of {kin.body_names[b]}")
            np.testing.assert_allclose(work[o + kk.W_P : o + kk.W_P + 3], T[:3, 3], **TOL)
            kk.body_jacobian(ci, work, b, True, J, Jd)
            np.testing.assert_allclose(J, kin.jacobian(b), **TOL, err_msg=kin.body_names[b])
            np.testing.assert_allclose(
                Jd, kin.jacobian_deriv(b), **TOL, err_msg=f"J_dot of {kin.body_names[b]}"
            )
            # the velocities of the recursion are the Jacobian's
            np.testing.assert_allclose(work[o + kk.W_W : o + kk.W_W + 3], J[:3] @ qd, **TOL)
            np.testing.assert_allclose(work[o + kk.W_V : o + kk.W_V + 3], J[3:] @ qd, **TOL)
            # without derivatives: the same J, and Jd left alone
            Jd_keep = np.full((6, n), 7.0)
            kk.body_jacobian(ci, work, b, False, J, Jd_keep)
            np.testing.assert_allclose(J, kin.jacobian(b), **TOL)
            assert np.all(Jd_keep == 7.0)
        # poses without velocities are the same
        work2 = np.zeros_like(work)
        kk.chain_fk(ci, cf, q, qd, False, nb, work2)
        for b in range(nb):
            o = kk.WORK_STRIDE * b
            np.testing.assert_array_equal(work2[o : o + 12], work[o : o + 12])


# --------------------------------------------------------------------------- against DART


@pytest.mark.parametrize("urdf", ["iiwa14.urdf", "planar2.urdf", "planar3.urdf"])
def test_chain_kernels_match_dart_on_the_shipped_robots(urdf):
    model = RobotModel(ROBOTS / urdf)
    _check_against_dart(model.kinematics_clone(), seed=len(urdf))


def test_chain_kernels_match_dart_with_locked_joints():
    model = RobotModel(ROBOTS / "iiwa14.urdf", locked=["joint3", "joint6"])
    assert model.ndof == 5
    kin = model.kinematics_clone()
    ci, _ = kin.chain_arrays()
    kinds = ci[kk.CI_HEADER + 1 :: kk.CI_STRIDE]
    dofs = ci[kk.CI_HEADER + 2 :: kk.CI_STRIDE]
    assert np.count_nonzero(kinds == kk.JOINT_WELD) == 4  # root, two locked joints, tool0
    assert sorted(dofs[dofs >= 0]) == list(range(5))
    _check_against_dart(kin, seed=11)


def test_chain_kernels_match_dart_on_a_tree_with_prismatic_and_fixed_joints(tmp_path):
    model = _tree_model(tmp_path)
    assert model.ndof == 4
    ci, _ = model.kinematics_clone().chain_arrays()
    kinds = list(ci[kk.CI_HEADER + 1 :: kk.CI_STRIDE])
    assert kk.JOINT_PRISMATIC in kinds and kinds.count(kk.JOINT_WELD) == 3
    _check_against_dart(model.kinematics_clone(), seed=5)
    _check_against_dart(_skewed(model), seed=6)  # non-identity child-body transforms
    locked = _tree_model(tmp_path, locked=["jb"])  # a locked prismatic joint
    assert locked.ndof == 3
    _check_against_dart(_skewed(locked, seed=9), seed=7)


def test_chain_arrays_layout_of_planar2():
    kin = RobotModel(ROBOTS / "planar2.urdf").kinematics_clone()
    ci, cf = kin.chain_arrays()
    assert ci.dtype == np.int64 and cf.dtype == np.float64
    nb = len(kin.body_names)
    assert ci.shape == (kk.CI_HEADER + kk.CI_STRIDE * nb,) and cf.shape == (kk.CF_STRIDE * nb,)
    body = ci[kk.CI_HEADER :].reshape(nb, kk.CI_STRIDE)
    assert body[0].tolist() == [-1, kk.JOINT_WELD, -1]
    for b in range(1, nb):
        assert 0 <= body[b, 0] < b  # parents first
    assert [d for d in body[:, 2] if d >= 0] == [0, 1]


def test_unsupported_joints_raise_and_task_space_falls_back(tmp_path):
    urdf = TREE_URDF.replace('name="ja" type="revolute"', 'name="ja" type="floating"')
    p = tmp_path / "free.urdf"
    p.write_text(urdf)
    loader = dart.utils.DartLoader()
    opts = loader.getOptions()
    opts.mDefaultRootJointType = dart.utils.DartLoaderRootJointType.FIXED
    loader.setOptions(opts)
    skel = loader.parseSkeleton(p.resolve().as_uri())
    kin = Kinematics(skel, own_state=True)
    with pytest.raises(UnsupportedJointError, match="FreeJoint"):
        kin.chain_arrays()
    n = kin.ndof  # 6 (free joint) + jb, jc, jd
    names = [skel.getDof(i).getName() for i in range(n)]
    aug = [NS(type="joint", name=f"q{i}", joint=names[i]) for i in range(n - 6)]
    task = TaskSpace(kin, names, "tip", ["x", "y", "z", "roll", "pitch", "yaw"], aug)
    assert not task.compiled
    for q, qd in _states(n, seed=2, count=3):
        x, J, Jd = (np.zeros(n), np.zeros((n, n)), np.zeros((n, n)))
        cp = task.compute(q, qd, x, J, Jd)
        fp = task.frame_position.copy()
        x0, J0, Jd0 = task.at(q, qd)
        np.testing.assert_array_equal(x, x0)
        np.testing.assert_array_equal(J, J0)
        np.testing.assert_array_equal(Jd, Jd0)
        np.testing.assert_array_equal(fp, kin.position(task.frame_index))
        R = kin.rotation(task.frame_index)
        assert cp == math.hypot(R[0, 0], R[1, 0])


# --------------------------------------------------------------------------- TaskSpace.compute


def _compare(task: TaskSpace, q, qd, set_dart_state) -> None:
    n = task.n
    x, J, Jd = np.zeros(n), np.zeros((n, n)), np.zeros((n, n))
    cp = task.compute(q, qd, x, J, Jd)
    fp = task.frame_position.copy()
    set_dart_state(q, qd)
    x0, J0, Jd0 = np.zeros(n), np.zeros((n, n)), np.zeros((n, n))
    task.evaluate(x0, J0, Jd0)
    scale = max(1.0, float(np.abs(J0).max()))
    np.testing.assert_allclose(x, x0, rtol=1e-10, atol=1e-12, err_msg="x")
    np.testing.assert_allclose(J, J0, rtol=1e-10, atol=1e-12 * scale, err_msg="J")
    dscale = max(1.0, float(np.abs(Jd0).max()))
    np.testing.assert_allclose(Jd, Jd0, rtol=1e-10, atol=1e-12 * dscale, err_msg="J_dot")
    np.testing.assert_allclose(fp, task.kin.position(task.frame_index), rtol=0, atol=1e-13)
    if task._has_rpy:
        R = task.kin.rotation(task.frame_index)
        assert cp == pytest.approx(math.hypot(R[0, 0], R[1, 0]), rel=1e-12, abs=1e-14)
        assert (task.representation_problem(x0) is None) == (cp >= 0.01)
    else:
        assert cp == math.inf
    # without J_dot: the same x and J
    x2, J2 = np.zeros(n), np.zeros((n, n))
    assert task.compute(q, qd, x2, J2) == cp
    np.testing.assert_array_equal(x2, x)
    np.testing.assert_array_equal(J2, J)


def _near(q0: np.ndarray, seed: int, count: int = 4, spread: float = 0.4):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield q0 + rng.uniform(-spread, spread, q0.size), rng.uniform(-1.5, 1.5, q0.size)


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.stem)
def test_compute_matches_evaluate_on_the_scenario_task_spaces(path):
    b = build(load_scenario(path))
    ctrl, true = b.controller.context.task, b.task_true
    assert ctrl.compiled and true.compiled
    skel = b.plant.skeleton

    def plant_state(q, qd):
        skel.setPositions(q)
        skel.setVelocities(qd)

    for q, qd in _near(np.asarray(b.theta0, float), seed=len(path.stem)):
        _compare(ctrl, q, qd, ctrl.kin.set_state)
        _compare(true, q, qd, plant_state)


IIWA_FRAME = "tool0"
POSE = ["x", "y", "z", "roll", "pitch", "yaw"]
ARM = NS(type="arm_angle", name="psi", shoulder="link2", elbow="link4", wrist="link6")
IIWA_TASKS = {
    "arm_angle": (POSE, [ARM]),
    "joint": (POSE, [NS(type="joint", name="j3", joint="joint3")]),
    "link_coordinate": (
        POSE,
        [NS(type="link_coordinate", name="ez", link="link4", coordinate="z")],
    ),
    "mixed": (
        ["z", "x", "yaw", "y"],  # any order; rpy rows need not be together
        [
            NS(type="joint", name="j7", joint="joint7"),
            ARM,
            NS(type="link_coordinate", name="wx", link="link6", coordinate="x"),
        ],
    ),
    "position_only": (
        ["x", "y", "z"],
        [
            ARM,
            NS(type="joint", name="j1", joint="joint1"),
            NS(type="link_coordinate", name="wx", link="link7", coordinate="x"),
            NS(type="link_coordinate", name="ey", link="link4", coordinate="y"),
        ],
    ),
}
Q0 = np.array([0.0, 0.7, 0.0, -1.5, 0.0, 0.94, 0.0])


@pytest.fixture(scope="module")
def iiwa() -> RobotModel:
    return RobotModel(ROBOTS / "iiwa14.urdf")


@pytest.mark.parametrize("name", sorted(IIWA_TASKS))
def test_compute_matches_evaluate_for_every_row_kind(iiwa, name):
    coords, aug = IIWA_TASKS[name]
    task = TaskSpace(iiwa.kinematics_clone(), iiwa.joint_names, IIWA_FRAME, coords, aug)
    assert task.compiled
    for q, qd in _near(Q0, seed=len(name), count=6):
        _compare(task, q, qd, task.kin.set_state)


@pytest.mark.parametrize("name", sorted(IIWA_TASKS))
def test_compute_derivative_is_the_finite_difference_of_J(iiwa, name):
    coords, aug = IIWA_TASKS[name]
    task = TaskSpace(iiwa.kinematics_clone(), iiwa.joint_names, IIWA_FRAME, coords, aug)
    n, h = task.n, 1e-6
    x, J, Jd = np.zeros(n), np.zeros((n, n)), np.zeros((n, n))
    xp, Jp, xm, Jm = np.zeros(n), np.zeros((n, n)), np.zeros(n), np.zeros((n, n))
    for q, qd in _near(Q0, seed=100 + len(name)):
        task.compute(q, qd, x, J, Jd)
        task.compute(q + h * qd, qd, xp, Jp)
        task.compute(q - h * qd, qd, xm, Jm)
        np.testing.assert_allclose(Jd, (Jp - Jm) / (2 * h), rtol=1e-6, atol=1e-7)
        # and J is the derivative of x along qd
        np.testing.assert_allclose(J @ qd, wrap_angle(xp - xm) / (2 * h), rtol=1e-6, atol=1e-8)


def test_compute_on_a_prismatic_tree_matches_evaluate_and_finite_differences(tmp_path):
    model = _tree_model(tmp_path)
    aug = [
        NS(type="link_coordinate", name="dz", link="d", coordinate="z"),
        NS(type="joint", name="qb", joint="jb"),
    ]
    for kin in (model.kinematics_clone(), _skewed(model)):
        task = TaskSpace(kin, model.joint_names, "tip", ["x", "yaw"], aug)
        assert task.compiled
        n, h = task.n, 1e-6
        for q, qd in _near(np.array([0.3, 0.1, -0.4, 0.6]), seed=4):
            _compare(task, q, qd, kin.set_state)
            x, J, Jd = np.zeros(n), np.zeros((n, n)), np.zeros((n, n))
            Jp, Jm = np.zeros((n, n)), np.zeros((n, n))
            task.compute(q, qd, x, J, Jd)
            task.compute(q + h * qd, qd, np.zeros(n), Jp)
            task.compute(q - h * qd, qd, np.zeros(n), Jm)
            np.testing.assert_allclose(Jd, (Jp - Jm) / (2 * h), rtol=1e-6, atol=1e-7)


def test_compute_on_a_scenario_with_a_locked_joint(tmp_path):
    """A scenario whose arm has a locked joint (planar3 with its elbow welded)."""
    import yaml

    d = yaml.safe_load((SCENARIOS / "planar3_circle_elbow.yaml").read_text())
    d["robot"]["locked"] = ["j3"]
    d["robot"]["initial"]["q"] = [0.6, -0.6]
    d["task"]["augment"] = []
    b = build(load_scenario(write_scenario(tmp_path, d)))
    task = b.controller.context.task
    assert task.compiled and b.model.ndof == 2
    for q, qd in _near(np.array([0.6, -0.6]), seed=8):
        _compare(task, q, qd, task.kin.set_state)


def test_task_eval_leaves_Jd_alone_without_derivatives_and_reads_no_dart_state(iiwa):
    task = TaskSpace(iiwa.kinematics_clone(), iiwa.joint_names, IIWA_FRAME, POSE, [ARM])
    ci, cf, ti, work = task.kernel_args
    n = task.n
    q, qd = Q0 + 0.1, np.full(n, 0.5)
    task.kin.set_state(np.zeros(n), np.zeros(n))  # the DART copy elsewhere: not used
    x, J, fp = np.zeros(n), np.zeros((n, n)), np.zeros(3)
    Jd = np.full((n, n), 3.0)
    cp = kk.task_eval(ci, cf, ti, work, q, qd, False, x, J, Jd, fp)
    assert np.all(Jd == 3.0)
    x0, J0, _ = task.at(q, qd)
    np.testing.assert_allclose(x, x0, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(J, J0, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(fp, task.kin.position(task.frame_index), atol=1e-13)
    assert 0.0 < cp <= 1.0


@njit(cache=False)
def _twice(ci, cf, ti, work, q, qd, x, J, Jd, fp):  # pragma: no cover - compiled
    a = kk.task_eval(ci, cf, ti, work, q, qd, True, x, J, Jd, fp)
    return a + kk.task_eval(ci, cf, ti, work, q, qd, True, x, J, Jd, fp)


def test_task_eval_is_callable_from_another_numba_kernel(iiwa):
    task = TaskSpace(iiwa.kinematics_clone(), iiwa.joint_names, IIWA_FRAME, POSE, [ARM])
    n = task.n
    x, J, Jd, fp = np.zeros(n), np.zeros((n, n)), np.zeros((n, n)), np.zeros(3)
    cp = _twice(*task.kernel_args, Q0, np.ones(n), x, J, Jd, fp)
    x0, J0, Jd0 = task.at(Q0, np.ones(n))
    np.testing.assert_allclose(Jd, Jd0, rtol=1e-10, atol=1e-12)
    R = task.kin.rotation(task.frame_index)
    assert cp == pytest.approx(2 * math.hypot(R[0, 0], R[1, 0]), rel=1e-12)


@njit(cache=False)
def _repeat(count, ci, cf, ti, work, q, qd, x, J, Jd, fp):  # pragma: no cover - compiled
    for _ in range(count):
        kk.task_eval(ci, cf, ti, work, q, qd, True, x, J, Jd, fp)


def test_task_eval_allocates_nothing(iiwa):
    task = TaskSpace(iiwa.kinematics_clone(), iiwa.joint_names, IIWA_FRAME, POSE, [ARM])
    n = task.n
    args = (*task.kernel_args, Q0, np.ones(n), np.zeros(n), np.zeros((n, n)), np.zeros((n, n)))
    args = (*args, np.zeros(3))
    once, many = allocations_grow_with_calls(_repeat, args)
    # the only allocations are the call's own (the arguments' wrappers), not per evaluation
    assert many == once


def test_compute_falls_back_to_evaluate_when_not_compiled(iiwa):
    task = TaskSpace(iiwa.kinematics_clone(), iiwa.joint_names, IIWA_FRAME, POSE, [ARM])
    n = task.n
    q, qd = Q0 - 0.2, np.linspace(-1, 1, n)
    x, J, Jd = np.zeros(n), np.zeros((n, n)), np.zeros((n, n))
    cp = task.compute(q, qd, x, J, Jd)
    task.compiled = False  # the reference path
    x1, J1, Jd1 = np.zeros(n), np.zeros((n, n)), np.zeros((n, n))
    task.kin.set_state(np.zeros(n), np.zeros(n))
    cp1 = task.compute(q, qd, x1, J1, Jd1)  # moves the kinematics itself
    np.testing.assert_allclose(x1, x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Jd1, Jd, rtol=1e-10, atol=1e-12)
    assert cp1 == pytest.approx(cp, rel=1e-12)
