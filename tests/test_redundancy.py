"""Redundant and spatial arms end to end: configuration control on planar3 and the 7-DOF arm,
sigma_min(J_a) and the singularity stop, augmentation desired values, and robot descriptions
with package:// meshes, locked joints and clear errors."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from rlfj.errors import ModelError, RlfjError, ScenarioError
from rlfj.model.kinematics import wrap_angle
from rlfj.runner import build, run_scenario
from rlfj.scenario.load import load_scenario
from rlfj.verdicts.criteria import evaluate_criteria

from .conftest import SCENARIOS, write_scenario

PLANAR3 = SCENARIOS / "planar3_circle_elbow.yaml"
IIWA = SCENARIOS / "iiwa14_waypoints_arm_angle.yaml"


def _yaml(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


@pytest.fixture(scope="module")
def planar3_run():
    return run_scenario(PLANAR3, write_outputs=False)


# --------------------------------------------------------------------------- shipped scenarios


def test_planar3_tracks_the_circle_while_the_elbow_moves(planar3_run):
    r = planar3_run
    assert r.status == "passed", (r.message, [c.to_dict() for c in r.criteria])
    assert tuple(r.layout.coordinates) == ("x", "y", "elbow_y")
    t, x, x_d = r.t, r.signal("x"), r.signal("x_d")
    # the elbow's desired height follows its waypoints: 0.45 -> 0.55 (t = 3) -> 0.45
    k3 = int(np.argmin(np.abs(t - 3.0)))
    assert x_d[k3, 2] == pytest.approx(0.55, abs=1e-9)
    assert abs(x[k3, 2] - 0.55) < 5e-3
    late = t >= 5.0  # a full lap: 1.97 mm at worst in one coordinate (2.29 mm in ||e||)
    assert np.max(np.abs(x[late] - x_d[late])) < 2.5e-3


def test_sigma_min_is_recorded_every_sample_and_matches_numpy_svd(planar3_run):
    r = planar3_run
    scn = load_scenario(PLANAR3)
    b = build(scn)
    task = b.controller.context.task
    sig = r.signal("sigma_min")[:, 0]
    assert sig.shape == r.t.shape and np.all(np.isfinite(sig))
    theta = r.signal("theta")
    for k in np.linspace(0, len(r.t) - 1, 7).astype(int):
        _, J, _ = task.at(theta[k])
        assert sig[k] == pytest.approx(np.linalg.svd(J, compute_uv=False).min(), rel=1e-9)
    crit = {c.name: c for c in r.criteria}["away_from_singular"]
    assert crit.passed and crit.value == pytest.approx(sig.min())


def test_iiwa14_tracks_a_3d_path_with_orientation_held_and_arm_angle_controlled():
    r = run_scenario(IIWA, write_outputs=False)
    assert r.status == "passed", (r.message, [c.to_dict() for c in r.criteria])
    x, x_d, t = r.signal("x"), r.signal("x_d"), r.t
    # orientation held at its initial value, the arm angle followed its waypoints
    assert np.ptp(x_d[:, 3:6], axis=0).max() == 0.0
    late = t >= 2.0
    assert np.max(np.abs(wrap_angle(x[late, 3:6] - x_d[late, 3:6]))) < 0.02
    assert np.max(np.abs(x_d[:, 6])) == pytest.approx(0.3, abs=1e-9)
    assert np.max(np.abs(x[late, 6] - x_d[late, 6])) < 0.02


# --------------------------------------------------------------------------- singularity


def test_run_stops_and_fails_at_a_singular_configuration(tmp_path, planar_yaml):
    """planar2 stretched out along x: sigma_min(J_a) -> 0 as theta2 -> 0."""
    d = copy.deepcopy(planar_yaml)
    d["task"]["singularity_threshold"] = 0.05
    d["trajectory"] = {
        "type": "waypoints",
        "axes": ["x", "y"],
        "times": [0.0, 2.0],
        "points": [[1.5, 0.6], [2.2, 0.0]],
    }
    d["simulation"]["duration"] = 3.0
    d["criteria"] = [{"name": "tracking", "type": "error_ball", "after": 2.5, "radius": 0.01}]
    r = run_scenario(write_scenario(tmp_path, d), write_outputs=False)
    assert r.status == "failed" and not r.passed
    assert "J_a is singular at t = " in r.message
    assert "sigma_min(J_a) = " in r.message and "theta = [" in r.message
    assert "(rank 1 of 2 at that threshold)" in r.message
    assert r.t[-1] < 2.0
    assert r.signal("sigma_min")[-1, 0] < 0.05 <= r.signal("sigma_min")[-2, 0]
    assert [e.kind for e in r.loop.events] == ["singular"]


GIMBAL_URDF = """<?xml version="1.0"?>
<robot name="gimbal">
  <link name="base"/>
  {links}
  <joint name="yaw" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="pitch" type="revolute"><parent link="l1"/><child link="l2"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="roll" type="revolute"><parent link="l2"/><child link="l3"/><axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
</robot>
""".replace(
    "{links}",
    "".join(
        f'<link name="l{i}"><inertial><mass value="1"/>'
        '<inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial></link>'
        for i in (1, 2, 3)
    ),
)


def test_run_stops_at_the_roll_pitch_yaw_singularity(tmp_path):
    """A z-y-x gimbal whose joint angles are the task frame's yaw, pitch and roll: tracking
    pitch from 0 towards 1.7 rad stops as it passes pi/2 - 0.01, with a message that says so."""
    (tmp_path / "gimbal.urdf").write_text(GIMBAL_URDF)
    d = {
        "name": "gimbal",
        "robot": {
            "urdf": "gimbal.urdf",
            "gravity": [0.0, 0.0, 0.0],
            "joints": {"default": {"stiffness": 100.0, "rotor_inertia": 0.05}},
            "initial": {"q": [0.1, 0.0, 0.2]},
        },
        "task": {"frame": "l3", "coordinates": ["roll", "pitch", "yaw"]},
        "trajectory": {
            "type": "waypoints",
            "axes": ["pitch"],
            "times": [0.0, 2.0],
            "points": [[0.0], [1.7]],
        },
        "controller": {
            "type": "colbaugh_gallegos",
            "rate": 5000.0,
            "nominal_stiffness": 100.0,
            "gains": {
                "k1": 0.1,
                "k2": 2.0,
                "gamma": 10.0,
                "ka": 1.0,
                "epsilon": 1.0,
                "lambda": 50.0,
                "sigma": 0.1,
                "beta": 100.0,
            },
        },
        "simulation": {"duration": 2.5, "dt": 2.0e-4},
        "criteria": [{"name": "tracking", "type": "error_ball", "radius": 0.05}],
    }
    p = tmp_path / "gimbal.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    r = run_scenario(p, write_outputs=False)
    assert r.status == "failed"
    assert r.message.startswith("singular task representation at t = ")
    assert "pitch = 1.56" in r.message and "singularity at pitch = +-pi/2" in r.message
    theta = r.signal("theta")
    assert abs(math.cos(theta[-1, 1])) < 0.01 <= abs(math.cos(theta[-2, 1]))
    # until then roll and yaw were held and pitch tracked
    assert np.abs(r.signal("x")[:, [0, 2]] - [0.2, 0.1]).max() < 1e-3
    assert r.signal("e_norm")[:, 0].max() < 1e-3


def test_min_singular_value_criterion():
    t = np.linspace(0.0, 1.0, 11)
    data = {"sigma_min": np.linspace(0.5, 0.1, 11)[:, None]}
    res = evaluate_criteria(
        [
            {"name": "m", "type": "min_singular_value", "min": 0.2},
            {"name": "early", "type": "min_singular_value", "min": 0.2, "before": 0.5},
        ],
        t,
        data,
    )
    assert not res[0].passed and res[0].value == pytest.approx(0.1)
    assert res[0].margin == pytest.approx(-0.1) and res[0].worst_time == pytest.approx(1.0)
    assert res[1].passed and res[1].value == pytest.approx(0.34)


# --------------------------------------------------------------------------- desired values


def test_augment_constant_desired_and_held_coordinates(tmp_path):
    d = _yaml(PLANAR3)
    d["task"]["augment"][0]["desired"] = 0.3
    d["trajectory"] = {
        "type": "waypoints",
        "axes": ["x"],
        "times": [0.0, 1.0],
        "points": [[1.4], [1.3]],
    }
    b = build(load_scenario(write_scenario(tmp_path, d)))
    task = b.controller.context.task
    x, _, _ = task.at(b.theta0)
    y_init = task.at(np.array(d["robot"]["initial"]["q"]))[0][1]
    # x from the trajectory, y held at its value at initial.q, the elbow at its constant
    np.testing.assert_allclose(x, [1.4, y_init, 0.3], atol=1e-9)
    np.testing.assert_allclose(b.desired.evaluate(5.0)[0], [1.3, y_init, 0.3])


def test_augment_waypoints_schema_errors(tmp_path):
    d = _yaml(PLANAR3)
    d["task"]["augment"][0]["desired"] = {
        "type": "waypoints",
        "times": [0.0, 1.0],
        "points": [0.1, 0.2, 0.3],
    }
    with pytest.raises(ScenarioError, match="times has 2 entries but points has 3"):
        load_scenario(write_scenario(tmp_path, d))


def test_augmentation_count_error_names_the_key(tmp_path):
    d = _yaml(PLANAR3)
    del d["task"]["augment"]
    with pytest.raises(ScenarioError, match=r"task\.augment needs 1 entry; it has 0"):
        run_scenario(write_scenario(tmp_path, d), write_outputs=False)


def test_unreachable_start_is_a_clear_error(tmp_path):
    d = _yaml(PLANAR3)
    d["trajectory"]["center"] = [3.0, 0.5]
    with pytest.raises(ScenarioError, match=r"initial IK failed.*x: want 3\.25"):
        run_scenario(write_scenario(tmp_path, d), write_outputs=False)


# --------------------------------------------------------------------------- robot descriptions

CUBE_STL = (
    """solid cube
"""
    + "".join(
        f"""facet normal 0 0 0
 outer loop
  vertex {a[0]} {a[1]} {a[2]}
  vertex {b[0]} {b[1]} {b[2]}
  vertex {c[0]} {c[1]} {c[2]}
 endloop
endfacet
"""
        for a, b, c in [
            ((0, 0, 0), (0.1, 0, 0), (0.1, 0.1, 0)),
            ((0, 0, 0), (0.1, 0.1, 0), (0, 0.1, 0)),
            ((0, 0, 0.1), (0.1, 0, 0.1), (0.1, 0.1, 0.1)),
            ((0, 0, 0.1), (0.1, 0.1, 0.1), (0, 0.1, 0.1)),
            ((0, 0, 0), (0.1, 0, 0), (0.1, 0, 0.1)),
            ((0, 0, 0), (0.1, 0, 0.1), (0, 0, 0.1)),
            ((0, 0.1, 0), (0.1, 0.1, 0), (0.1, 0.1, 0.1)),
            ((0, 0.1, 0), (0.1, 0.1, 0.1), (0, 0.1, 0.1)),
            ((0, 0, 0), (0, 0.1, 0), (0, 0.1, 0.1)),
            ((0, 0, 0), (0, 0.1, 0.1), (0, 0, 0.1)),
            ((0.1, 0, 0), (0.1, 0.1, 0), (0.1, 0.1, 0.1)),
            ((0.1, 0, 0), (0.1, 0.1, 0.1), (0.1, 0, 0.1)),
        ]
    )
    + "endsolid cube\n"
)


CUBE_OBJ = (
    "".join(f"v {x} {y} {z}\n" for x in (0, 0.1) for y in (0, 0.1) for z in (0, 0.1))
    + "f 1 3 4 2\nf 5 6 8 7\nf 1 2 6 5\nf 3 7 8 4\nf 1 5 7 3\nf 2 4 8 6\n"
)


def _link(name: str, mass: float | None, mesh: str | None = None, length: float = 0.5) -> str:
    inertial = (
        f'<inertial><origin xyz="{length / 2} 0 0"/><mass value="{mass}"/>'
        f'<inertia ixx="0.001" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>'
        if mass is not None
        else ""
    )
    visual = (
        f'<visual><geometry><mesh filename="{mesh}" scale="1 1 1"/></geometry></visual>'
        if mesh
        else ""
    )
    return f'<link name="{name}">{inertial}{visual}</link>'


def _gripper_urdf(
    mesh: str = "package://testpkg/meshes/cube.stl",
    tcp_massless: bool = True,
    finger_mass: float | None = 0.1,
) -> str:
    """Two revolute links with a mesh, a prismatic finger (locked by default) and a massless
    TCP frame on a fixed joint."""
    return f"""<?xml version="1.0"?>
<robot name="gripper_arm">
  {_link("base", 1.0, mesh)}
  {_link("upper", 1.0, mesh)}
  {_link("fore", 1.0, mesh)}
  {_link("finger", finger_mass, mesh, 0.05)}
  {_link("tcp", None if tcp_massless else 0.1)}
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="100" velocity="10"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/>
    <origin xyz="0.5 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="100" velocity="10"/></joint>
  <joint name="finger_joint" type="prismatic"><parent link="fore"/><child link="finger"/>
    <origin xyz="0.5 0.02 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="10" velocity="1"/></joint>
  <joint name="tcp_fixed" type="fixed"><parent link="fore"/><child link="tcp"/>
    <origin xyz="0.55 0 0"/></joint>
</robot>
"""


def _gripper_scenario(tmp_path: Path, urdf_text: str, **robot_extra) -> Path:
    pkg = tmp_path / "pkg"
    (pkg / "meshes").mkdir(parents=True, exist_ok=True)
    (pkg / "meshes" / "cube.stl").write_text(CUBE_STL)
    (pkg / "meshes" / "cube.obj").write_text(CUBE_OBJ)
    (pkg / "urdf").mkdir(exist_ok=True)
    urdf = pkg / "urdf" / "arm.urdf"
    urdf.write_text(urdf_text)
    d = {
        "name": "gripper_arm",
        "robot": {
            "urdf": str(urdf),
            "gravity": [0.0, -9.81, 0.0],
            "packages": {"testpkg": "pkg"},
            "joints": {"default": {"stiffness": 100.0, "rotor_inertia": 0.05}},
            "initial": {"q": [0.3, 0.8]},
            **robot_extra,
        },
        "task": {"frame": "tcp", "coordinates": ["x", "y"]},
        "controller": {
            "type": "colbaugh_gallegos",
            "rate": 5000.0,
            "nominal_stiffness": 100.0,
            "gains": {
                "k1": 0.1,
                "k2": 2.0,
                "gamma": 20.0,
                "ka": 1.0,
                "epsilon": 1.0,
                "lambda": 50.0,
                "sigma": 0.1,
                "beta": 500.0,
            },
        },
        "simulation": {"duration": 0.2, "dt": 2.0e-4},
        "criteria": [{"name": "bounded", "type": "signal_bound", "signal": "u", "max_abs": 1e4}],
    }
    p = tmp_path / "gripper.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


@pytest.mark.parametrize("ext", ["stl", "obj"])
def test_urdf_with_package_meshes_loads_renders_and_runs(tmp_path, ext):
    scn = _gripper_scenario(tmp_path, _gripper_urdf(mesh=f"package://testpkg/meshes/cube.{ext}"))
    out = tmp_path / "out"
    r = run_scenario(scn, out, report=False)
    assert r.status == "passed", r.message
    assert (out / "summary.json").is_file()
    try:
        import rlfj.outputs.sinks.rerun_sink  # noqa: F401
    except ImportError:  # the rerun sink is optional in this build
        return
    rrd = out / "run.rrd"
    assert rrd.is_file() and rrd.stat().st_size > 0


def test_non_revolute_and_listed_joints_are_locked_and_stay_put(tmp_path):
    scn = _gripper_scenario(tmp_path, _gripper_urdf())
    b = build(load_scenario(scn))
    assert b.model.joint_names == ("shoulder", "elbow")  # the prismatic finger is welded
    r = run_scenario(scn, write_outputs=False)
    links = list(b.model.link_names)
    poses = r.recorder.poses[: r.recorder.n_pose]
    assert len(poses) > 5

    def rel(k: int, child: str, parent: str) -> np.ndarray:
        """The child's pose in the parent's frame: [R_p^T (p_c - p_p), R_p^T R_c]."""
        pc, pp = poses[k, links.index(child)], poses[k, links.index(parent)]
        Rp = _quat_matrix(pp[3:])
        return np.concatenate([Rp.T @ (pc[:3] - pp[:3]), (Rp.T @ _quat_matrix(pc[3:])).ravel()])

    first = rel(0, "finger", "fore")
    for k in range(len(poses)):
        np.testing.assert_allclose(rel(k, "finger", "fore"), first, atol=1e-9)
    assert np.ptp(poses[:, links.index("fore"), 0]) > 0  # while the arm itself moved

    # robot.actuated lists the flexible joints explicitly: the others are welded
    d = yaml.safe_load(scn.read_text())
    d["robot"]["actuated"] = ["shoulder"]
    d["robot"]["initial"]["q"] = [0.3]
    d["task"]["coordinates"] = ["y"]
    scn1 = tmp_path / "actuated.yaml"
    scn1.write_text(yaml.safe_dump(d))
    assert build(load_scenario(scn1)).model.joint_names == ("shoulder",)

    # a revolute joint named in robot.locked is welded too; the arm keeps one DOF
    d = yaml.safe_load(scn.read_text())
    d["robot"]["locked"] = ["elbow"]
    d["robot"]["initial"]["q"] = [0.3]
    d["task"]["coordinates"] = ["y"]
    scn2 = tmp_path / "locked.yaml"
    scn2.write_text(yaml.safe_dump(d))
    r2 = run_scenario(scn2, write_outputs=False)
    assert r2.status == "passed", r2.message
    assert r2.signal("theta").shape[1] == 1
    p2 = r2.recorder.poses[: r2.recorder.n_pose]
    lk = list(build(load_scenario(scn2)).model.link_names)
    for pose in p2:
        Ru, Rf = _quat_matrix(pose[lk.index("upper"), 3:]), _quat_matrix(pose[lk.index("fore"), 3:])
        # fore sits where the URDF puts it on upper, unrotated: the elbow stays at 0
        np.testing.assert_allclose(
            Ru.T @ (pose[lk.index("fore"), :3] - pose[lk.index("upper"), :3]),
            [0.5, 0, 0],
            atol=1e-9,
        )
        np.testing.assert_allclose(Ru.T @ Rf, np.eye(3), atol=1e-9)
    assert np.ptp(p2[:, lk.index("fore"), 0]) > 0


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _error(tmp_path: Path, urdf_text: str, **robot_extra) -> str:
    with pytest.raises((ScenarioError, ModelError, RlfjError)) as info:
        run_scenario(_gripper_scenario(tmp_path, urdf_text, **robot_extra), write_outputs=False)
    return str(info.value)


def test_missing_mesh_file_is_named(tmp_path):
    msg = _error(tmp_path, _gripper_urdf(mesh="package://testpkg/meshes/nope.stl"))
    assert "mesh file 'package://testpkg/meshes/nope.stl' not found" in msg


def test_mesh_uri_may_not_leave_its_package(tmp_path):
    (tmp_path / "outside.stl").write_text(CUBE_STL)
    msg = _error(tmp_path, _gripper_urdf(mesh="package://testpkg/../outside.stl"))
    assert "leaves the directory of package 'testpkg'" in msg


def test_unknown_package_suggests_the_close_one(tmp_path):
    msg = _error(tmp_path, _gripper_urdf(mesh="package://testpkgs/meshes/cube.stl"))
    assert "package 'testpkgs'" in msg and "did you mean 'testpkg'?" in msg


def test_unknown_joint_and_link_names_suggest_the_close_one(tmp_path):
    msg = _error(tmp_path, _gripper_urdf(), locked=["elbw"])
    assert "robot.locked: unknown joint 'elbw'" in msg and "did you mean 'elbow'?" in msg
    msg = _error(tmp_path, _gripper_urdf(), actuated=["shoulder", "elbow", "fingr_joint"])
    assert "robot.actuated" in msg and "did you mean 'finger_joint'?" in msg
    scn = _gripper_scenario(tmp_path, _gripper_urdf())
    d = yaml.safe_load(scn.read_text())
    d["task"]["frame"] = "tpc"
    scn.write_text(yaml.safe_dump(d))
    with pytest.raises(
        ScenarioError,
        match=r"task\.frame: unknown link 'tpc' \(did you mean "
        r"'tcp'\?\)",
    ):
        run_scenario(scn, write_outputs=False)


def test_movable_joint_that_moves_no_mass_is_an_error(tmp_path):
    msg = _error(
        tmp_path, _gripper_urdf(finger_mass=None), actuated=["shoulder", "elbow", "finger_joint"]
    )
    assert "joint 'finger_joint' moves no mass" in msg


def test_massless_tcp_on_a_fixed_joint_is_fine(tmp_path):
    scn = _gripper_scenario(tmp_path, _gripper_urdf(tcp_massless=True))
    b = build(load_scenario(scn))
    x, _, _ = b.controller.context.task.at(np.array([0.0, 0.0]))
    np.testing.assert_allclose(x, [1.05, 0.0], atol=1e-12)
    assert math.isfinite(float(b.plant.gravity_torques().sum()))
