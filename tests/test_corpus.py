"""Real robot descriptions: every arm of the ``example-robot-data`` package loads as it is written
(mass-0 tool frames, point masses, a ``world`` link, grippers, ``package://`` meshes), validates,
runs a short scenario and renders its meshes into the recording."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from rlfj.model.robot import RobotModel
from rlfj.model.urdf import read_urdf
from rlfj.runner import run_scenario
from rlfj.scenario.init import scaffold
from rlfj.scenario.validate import validate_paths

from .test_rerun_sink import read_entities, static_value

RERUN = Path(sys.executable).parent / "rerun"

#: example-robot-data's share folder: ``package://example-robot-data/robots/...`` resolves in it
SHARE = Path(
    importlib.metadata.distribution("example-robot-data").locate_file(
        "cmeel.prefix/share/example-robot-data"
    )
)
PACKAGES = {"example-robot-data": SHARE}

#: arm -> (URDF under robots/, actuated joints, locked joints by the gripper rule, tip)
ARMS = {
    "ur3": ("ur_description/urdf/ur3_robot.urdf", 6, (), "tool0"),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", 6, (), "tool0"),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", 6, (), "tool0"),
    "ur5_gripper": ("ur_description/urdf/ur5_gripper.urdf", 6, (), "tool0"),
    "panda": (
        "panda_description/urdf/panda.urdf",
        7,
        ("panda_finger_joint1", "panda_finger_joint2"),
        "panda_hand_tcp",
    ),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", 7, (), "link_eef"),
    "so100": ("so_arm_description/urdf/so100.urdf", 5, ("gripper",), "gripper"),
    "so101": ("so_arm_description/urdf/so101.urdf", 5, ("gripper",), "gripper_link"),
    "kinova": ("kinova_description/robots/kinova.urdf", 6, (), "j2s6s200_end_effector"),
    "z1": ("z1_description/urdf/z1.urdf", 6, ("jointGripper",), "link06"),
}


def urdf_of(arm: str) -> Path:
    return SHARE / "robots" / ARMS[arm][0]


def test_the_corpus_is_installed_with_its_meshes():
    """A missing test dependency fails here (never a skip)."""
    for arm in ARMS:
        assert urdf_of(arm).is_file(), urdf_of(arm)
    assert (SHARE / "robots/ur_description/meshes/ur5/visual/base.dae").is_file()


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_every_arm_loads_as_written(arm: str):
    _rel, ndof, locked, _tip = ARMS[arm]
    info = read_urdf(urdf_of(arm))
    model = RobotModel(urdf_of(arm), PACKAGES)
    assert model.ndof == ndof
    assert set(model.locked) == set(locked)  # prismatic joints and gripper joints by name
    # links written with mass 0 are massless frames, and still frames the model can name
    for link in info.links:
        if link not in info.inertial_links and link in model.link_names:
            assert model.skeleton.getBodyNode(link).getMass() < 1e-6
    # every actuated joint moves inertia at the zero configuration
    assert np.all(np.diag(np.asarray(model.skeleton.getMassMatrix())) > 0)


@pytest.fixture(scope="module")
def corpus_runs(tmp_path_factory) -> dict[str, tuple[Path, object]]:
    """Each arm: rlfj's starting scenario, held for 0.15 s, run with all outputs."""
    out: dict[str, tuple[Path, object]] = {}
    for arm in sorted(ARMS):
        d = tmp_path_factory.mktemp(arm)
        s = scaffold(urdf_of(arm), PACKAGES, name=f"corpus_{arm}", position_only=True)
        s.data["simulation"]["duration"] = 0.15
        s.data["criteria"] = [c for c in s.data["criteria"] if c["name"] == "torque"]
        path = d / "scenario.yaml"
        path.write_text(yaml.safe_dump(s.data, sort_keys=False))
        out[arm] = (path, run_scenario(path, d / "run", report=False))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("arm", sorted(ARMS))
def test_every_arm_validates_runs_and_renders_its_meshes(corpus_runs, arm: str):
    path, result = corpus_runs[arm]
    assert ARMS[arm][3] == yaml.safe_load(path.read_text())["task"]["frame"]
    (check,) = validate_paths([path])
    assert check.ok, [e.format() for e in check.errors]
    assert result.status == "passed", result.message  # type: ignore[attr-defined]
    assert result.loop.samples > 100  # type: ignore[attr-defined]
    # a real description (meshes, massless tool frames, locked grippers) on the fast path:
    # the compiled body, DART's link step called natively
    assert result.timing["loop_body"] == "compiled"  # type: ignore[attr-defined]
    assert result.timing["dart_calls"] == "native"  # type: ignore[attr-defined]
    run_dir = path.parent / "run"
    for cmd in (["rrd", "verify", "run.rrd"], ["mcap", "check", "run.mcap"]):
        done = subprocess.run(
            [str(RERUN), *cmd], cwd=run_dir, capture_output=True, text=True, timeout=120
        )
        assert done.returncode == 0, done.stdout + done.stderr
    entities = read_entities(run_dir / "run.rrd")
    info = read_urdf(urdf_of(arm))
    meshes = [e for e in entities if "/visual_geometries/" in e]
    visual_links = {e.split("/visual_geometries/")[1].split("/")[0] for e in meshes}
    assert visual_links <= set(info.links)
    with_mesh = mesh_visual_links(urdf_of(arm))
    assert len(with_mesh) >= ARMS[arm][1]
    for link in with_mesh:  # every link drawn with a mesh has the mesh's bytes in the recording
        blobs = [e for e in meshes if f"/visual_geometries/{link}/" in e and _has_blob(entities[e])]
        assert blobs, (link, sorted(e for e in meshes if link in e))


def mesh_visual_links(urdf: Path) -> set[str]:
    import xml.etree.ElementTree as ET

    root = ET.parse(urdf).getroot()
    return {
        link.get("name", "")
        for link in root.findall("link")
        if any(v.find("geometry/mesh") is not None for v in link.findall("visual"))
    }


def _has_blob(chunks: list) -> bool:
    try:
        return bool(static_value(chunks, "Asset3D:blob"))
    except KeyError:
        return False


@pytest.mark.slow
@pytest.mark.slow
@pytest.mark.parametrize("arm", ["ur5", "panda", "kinova"])
def test_init_writes_a_scenario_that_validates_and_passes(tmp_path, monkeypatch, arm: str):
    """rlfj init (with its tune) then rlfj validate and rlfj run, with no edit."""
    from click.testing import CliRunner

    from rlfj.cli import cli

    monkeypatch.chdir(tmp_path)  # tune's runs go to reports/tune/ here
    out = tmp_path / f"{arm}.yaml"
    runner = CliRunner()
    args = ["init", str(urdf_of(arm)), "--package", f"example-robot-data={SHARE}"]
    res = runner.invoke(cli, [*args, "--out", str(out), "--budget", "6", "--jobs", "2"])
    assert res.exit_code == 0, res.output
    text = out.read_text()
    assert text.startswith("# Tuned by `rlfj tune`") and "# Written by `rlfj init`" in text
    data = yaml.safe_load(text)
    assert data["task"]["frame"] == ARMS[arm][3]
    assert set(data["robot"].get("locked", [])) == set(ARMS[arm][2])
    circle = data["trajectory"]
    reach = RobotModel(urdf_of(arm), PACKAGES).reach(ARMS[arm][3])
    assert reach is not None and circle["radius"] == pytest.approx(0.05 * reach.radius, rel=0.06)
    val = runner.invoke(cli, ["validate", str(out)])
    assert val.exit_code == 0, val.output
    run = runner.invoke(cli, ["run", str(out), "--out", str(tmp_path / "run"), "--no-report"])
    assert run.exit_code == 0, run.output
    assert "PASSED" in run.output


def test_collision_meshes_cost_nothing_and_the_links_step_as_world_step_does():
    """rlfj simulates no contact: the UR5's collision meshes are dropped, so the loop steps
    the links with DART's forward dynamics directly, bit for bit as World::step."""
    from rlfj.model.plant import FlexibleJointPlant

    plants = []
    for _ in range(2):
        model = RobotModel(urdf_of("ur5"), PACKAGES)
        n = model.ndof
        plant = FlexibleJointPlant(model, [1e4] * n, [1.0] * n, [0.5] * n, (0, 0, -9.81), 2e-4)
        plant.reset(np.array([0.1, -1.2, 1.5, -1.9, -1.57, 0.0]))
        plants.append(plant)
    a, b = plants
    bare = b.unconstrained_link_step()
    assert bare is not None
    rng = np.random.default_rng(1)
    for _ in range(500):
        f = rng.normal(size=6) * 5.0
        a.skeleton.setForces(f)
        b.skeleton.setForces(f)
        a.world.step()
        for call in bare[:1]:
            call()
        bare[1](b.dt)
        bare[2](b.dt)
    np.testing.assert_array_equal(b.skeleton.getPositions(), a.skeleton.getPositions())
    assert np.abs(a.skeleton.getPositions() - a.theta).max() > 1e-3


def test_init_names_a_bad_frame_and_a_bad_package_option_with_exit_2(tmp_path):
    from click.testing import CliRunner

    from rlfj.cli import cli

    args = ["init", str(urdf_of("ur5")), "--out", str(tmp_path / "x.yaml")]
    res = CliRunner().invoke(
        cli, [*args, "--package", f"example-robot-data={SHARE}", "--frame", "tool1"]
    )
    assert res.exit_code == 2
    assert res.stderr.strip() == "error: --frame: unknown link 'tool1' (did you mean 'tool0'?)"
    res = CliRunner().invoke(cli, [*args, "--package", "nonsense"])
    assert (
        res.exit_code == 2
        and res.stderr.strip() == "error: --package 'nonsense': expected NAME=DIR"
    )
    assert not (tmp_path / "x.yaml").exists()


@pytest.mark.parametrize("arm", [*ARMS, "iiwa14", "planar2"])
def test_the_links_step_without_a_welded_base_bit_for_bit(arm):
    """Where the base is welded to the world at the origin, the loop steps a copy of the
    skeleton without it: 800 steps under random joint forces give World::step's states bit
    for bit, and handed back, the plant's skeleton holds them (and DART's accelerations, and
    the last forces) as if it had made the steps itself."""
    from rlfj.model.plant import FlexibleJointPlant, without_welded_base

    root = Path(__file__).resolve().parent.parent / "robots"
    if arm in ARMS:
        make = lambda: RobotModel(urdf_of(arm), PACKAGES, locked=ARMS[arm][2])  # noqa: E731
    else:
        make = lambda: RobotModel(root / f"{arm}.urdf", {})  # noqa: E731
    plants = []
    for _ in range(2):
        model = make()
        n = model.ndof
        plant = FlexibleJointPlant(model, [1e4] * n, [1.0] * n, [0.5] * n, (0, 0, -9.81), 2e-4)
        plant.reset(np.linspace(-0.4, 0.5, n))
        plants.append(plant)
    ref, plant = plants
    s = plant.link_stepper()
    assert s.bare
    twin = without_welded_base(plant.skeleton)
    assert twin is not None and s.skeleton is not plant.skeleton  # (every arm here)
    assert twin.getNumBodyNodes() == plant.skeleton.getNumBodyNodes() - 1
    rng = np.random.default_rng(7)
    for _ in range(800):
        f = rng.normal(size=n) * 5.0
        ref.skeleton.setForces(f)
        ref.world.step()
        s.set_forces(f)
        s.forward_dynamics()
        s.integrate_velocities(plant.dt)
        s.integrate_positions(plant.dt)
        np.testing.assert_array_equal(s.positions(), ref.skeleton.getPositions())
        np.testing.assert_array_equal(s.velocities(), ref.skeleton.getVelocities())
    s.hand_back()
    for get in ("getPositions", "getVelocities", "getAccelerations"):
        a, b = getattr(plant.skeleton, get)(), getattr(ref.skeleton, get)()
        np.testing.assert_array_equal(a, b, err_msg=get)
    np.testing.assert_array_equal(plant.skeleton.getForces(), f)  # (World::step clears them)
    assert np.abs(ref.skeleton.getPositions() - plant.theta).max() > 1e-3  # the links moved
