"""``rlfj validate`` checks everything ``rlfj run`` checks before its first step, with the same
text; and the messages a new user meets first (reach, singular J_a, the integration step)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

import rlfj
from rlfj.cli import cli
from rlfj.errors import ScenarioError
from rlfj.runner import build
from rlfj.scenario.load import load_scenario

from .conftest import ROBOTS, SCENARIOS, write_scenario


def planar() -> dict:
    d = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
    d["simulation"]["duration"] = 0.05
    return d


def iiwa() -> dict:
    d = yaml.safe_load((SCENARIOS / "iiwa14_waypoints_arm_angle.yaml").read_text())
    d["simulation"]["duration"] = 0.01
    return d


def _unknown_joint(d: dict) -> None:
    d["robot"]["joints"]["j3"] = {"stiffness": 50.0}


def _unknown_frame(d: dict) -> None:
    d["task"]["frame"] = "eee"


def _too_few_augment(d: dict) -> None:
    d["task"]["augment"] = []


def _conflict(d: dict) -> None:
    d["robot"]["actuated"] = ["j1", "j2"]
    d["robot"]["locked"] = ["j2"]


def _singular(d: dict) -> None:  # stretched out along x: sigma_min(J_a) = 0
    d["trajectory"] = None
    d["robot"]["initial"]["q"] = [0.0, 0.0]


def _beyond_reach(d: dict) -> None:
    d["trajectory"]["center"] = [3.0, 0.6]


def _q_length(d: dict) -> None:
    d["robot"]["initial"]["q"] = [0.0, 1.5, 0.2]


def _axis(d: dict) -> None:
    d["trajectory"]["axes"] = ["x", "z"]


def _unknown_actuated(d: dict) -> None:
    d["robot"]["actuated"] = ["j1", "j22"]


def _malformed_urdf(d: dict, tmp: Path) -> None:
    bad = tmp / "bad.urdf"
    bad.write_text((ROBOTS / "planar2.urdf").read_text().replace("</robot>", ""))
    d["robot"]["urdf"] = str(bad)


def _massless_joint(d: dict, tmp: Path) -> None:
    text = (ROBOTS / "planar2.urdf").read_text()
    start = text.index('<link name="link2">')
    inertial = text.index("<inertial>", start)
    end = text.index("</inertial>", inertial) + len("</inertial>")
    bad = tmp / "massless.urdf"
    bad.write_text(text[:inertial] + text[end:])
    d["robot"]["urdf"] = str(bad)


def _missing_mesh(d: dict, tmp: Path) -> None:
    text = (ROBOTS / "planar2.urdf").read_text()
    text = text.replace(
        '<geometry><box size="1.0 0.06 0.06"/></geometry>',
        '<geometry><mesh filename="meshes/link1.stl"/></geometry>',
        1,
    )
    bad = tmp / "mesh.urdf"
    bad.write_text(text)
    d["robot"]["urdf"] = str(bad)


def _bad_fault_joint(d: dict) -> None:
    d["faults"] = [{"type": "stiffness", "joint": "j9", "at": 0.01, "scale": 0.5}]


#: every build-time error class: (scenario, change, a pattern of its one line)
TABLE = {
    "unknown_joint": (planar, _unknown_joint, r"robot\.joints\.j3: not an actuated joint"),
    "unknown_frame": (planar, _unknown_frame, r"task\.frame: unknown link 'eee' .*'ee'"),
    "too_few_augment": (iiwa, _too_few_augment, r"task\.augment: .* needs 1 entry; it has 0"),
    "actuated_and_locked": (planar, _conflict, r"robot\.locked: joint 'j2' cannot be both"),
    "singular_at_t0": (planar, _singular, r"robot\.initial\.q: J_a is singular at t = 0"),
    "beyond_reach": (planar, _beyond_reach, r"beyond the arm's reach of 2 m"),
    "initial_q_length": (planar, _q_length, r"robot\.initial\.q: has 3 values"),
    "trajectory_axis": (planar, _axis, r"trajectory\.axes: trajectory axis 'z'"),
    "unknown_actuated": (planar, _unknown_actuated, r"robot\.actuated: unknown joint 'j22'"),
    "malformed_urdf": (planar, _malformed_urdf, r"robot\.urdf: .*bad\.urdf:\d+:\d+: malformed"),
    "massless_joint": (planar, _massless_joint, r"robot\.urdf: .*joint 'j2' moves no mass"),
    "missing_mesh": (planar, _missing_mesh, r"robot\.urdf: .*mesh file 'meshes/link1\.stl'"),
    "fault_joint": (planar, _bad_fault_joint, r"faults\.0\.joint: .*'j9'"),
}


def make(tmp_path: Path, case: str) -> Path:
    base, change, _ = TABLE[case]
    d = base()
    try:
        change(d, tmp_path)  # type: ignore[call-arg]
    except TypeError:
        change(d)  # type: ignore[call-arg]
    if d.get("trajectory") is None:
        d.pop("trajectory", None)
    return write_scenario(tmp_path, d)


def error_lines(output: str, path: Path) -> list[str]:
    return [line for line in output.splitlines() if line.startswith(str(path) + ":")]


@pytest.mark.parametrize("case", sorted(TABLE))
def test_run_and_validate_print_the_same_line_for_every_build_error(tmp_path, case):
    path = make(tmp_path, case)
    runner = CliRunner()
    run = runner.invoke(cli, ["run", str(path), "--out", str(tmp_path / "out")])
    val = runner.invoke(cli, ["validate", str(path)])
    assert run.exit_code == 2 and val.exit_code == 2, (run.output, val.output)
    assert "Traceback" not in run.output + val.output
    run_lines, val_lines = error_lines(run.stderr, path), error_lines(val.stderr, path)
    assert run_lines == val_lines and len(run_lines) == 1, (run.stderr, val.stderr)
    (line,) = run_lines
    assert re.search(TABLE[case][2], line), line
    assert re.match(rf"{re.escape(str(path))}:\d+:\d+: ", line), line
    # the fast check does not build the robot: it says ok
    fast = runner.invoke(cli, ["validate", "--schema-only", str(path)])
    assert fast.exit_code == 0 and "ok" in fast.output, fast.output


def test_independent_errors_of_a_file_are_reported_together(tmp_path):
    d = planar()
    _unknown_joint(d)
    _unknown_frame(d)
    _q_length(d)
    d["faults"] = [{"type": "stiffness", "joint": "j9", "at": 0.01, "scale": 0.5}]
    path = write_scenario(tmp_path, d)
    val = CliRunner().invoke(cli, ["validate", str(path)])
    assert val.exit_code == 2
    keys = [line.split(": ")[1] for line in error_lines(val.stderr, path)]
    assert sorted(keys) == sorted(
        ["robot.joints.j3", "task.frame", "robot.initial.q", "faults.0.joint"]
    )
    run = CliRunner().invoke(cli, ["run", str(path)])
    assert run.exit_code == 2 and error_lines(run.stderr, path) == error_lines(val.stderr, path)


def test_validate_passes_the_shipped_scenarios_and_prints_warnings(tmp_path):
    runner = CliRunner()
    files = sorted(str(p) for p in SCENARIOS.rglob("*.yaml") if not p.name.startswith("_"))
    val = runner.invoke(cli, ["validate", *files])
    assert val.exit_code == 0, val.output
    assert val.output.count(": ok") == len(files)
    # a scenario with an inaccurate step: a warning, exit 0
    d = planar()
    d["simulation"]["dt"] = 2.0e-3
    d["controller"]["rate"] = 500.0
    d["robot"]["joints"]["j2"] = {"stiffness": 1.0e4}
    path = write_scenario(tmp_path, d)
    val = runner.invoke(cli, ["validate", str(path)])
    assert val.exit_code == 0, val.output
    assert f"{path}: warning: integration: joint j2" in val.output
    assert f"{path}: ok" in val.output


def test_run_prints_the_integration_warning_before_the_run_starts(tmp_path):
    d = planar()
    d["simulation"]["dt"] = 2.0e-3
    d["controller"]["rate"] = 500.0
    d["robot"]["joints"]["j2"] = {"stiffness": 1.0e4}
    out = CliRunner().invoke(cli, ["run", str(write_scenario(tmp_path, d)), "--no-report"])
    first = out.output.splitlines()[0]
    assert first.startswith("warning: integration: joint j2"), out.output
    assert out.output.index("warning:") < out.output.index("scenario planar2_circle:")


def test_the_integration_warning_names_the_limit_and_its_steps_read_in_order(tmp_path):
    """Closed form: stable below 4 / (sqrt(c^2 + 4 w^2) + c), accurate at 0.5 / max(w, c)."""
    for damping, term in ((0.0, "the stiffness K"), (200.0, "the damping D")):
        d = planar()
        d["simulation"]["dt"] = 5.0e-3
        d["controller"]["rate"] = 200.0
        d["robot"]["joints"]["j2"] = {"stiffness": 1.0e4, "damping": damping}
        b = build(load_scenario(write_scenario(tmp_path, d, f"d{damping}.yaml")))
        from rlfj.runner import integration_warnings

        (w,) = [x for x in integration_warnings(b.plant, b.model.joint_names) if "j2" in x]
        inertia = float(np.diag(b.plant.mass_matrix())[1])
        inv_m = 1 / 0.05 + 1 / inertia
        omega, c = math.sqrt(1.0e4 * inv_m), damping * inv_m
        stable = 4 / (math.sqrt(c * c + 4 * omega * omega) + c)
        accurate = 0.5 / max(omega, c)
        assert term in w and "the lighter inertia, the rotor B = 0.05" in w, w
        assert "\n" not in w
        numbers = {
            k: float(v) for k, v in re.findall(r"(stable|accurate) for dt <=? ([0-9.e+-]+) s", w)
        }
        assert numbers["stable"] == pytest.approx(stable, rel=2e-3), w
        assert 0.9 * accurate <= numbers["accurate"] <= accurate, w  # rounded down
        assert numbers["accurate"] < numbers["stable"]


def test_unreachable_start_names_the_reach(tmp_path):
    d = planar()
    _beyond_reach(d)
    with pytest.raises(ScenarioError) as err:
        rlfj.run_scenario(write_scenario(tmp_path, d), write_outputs=False)
    (item,) = err.value.items
    # x_d(0) = center + radius along x: (3.3, 0.6), 3.354 m from j1 at the origin; reach 1 + 1
    assert "initial IK failed: cannot reach x_d(0)" in item.message
    assert "the point (xy) = (3.3, 0.6) is 3.354 m from joint 'j1' at (0, 0)" in item.message
    assert "beyond the arm's reach of 2 m" in item.message
    # a reachable but wrongly seeded point says it is within the reach
    d = planar()
    d["trajectory"]["center"] = [1.0, 0.6]
    d["robot"]["initial"]["q"] = [0.0, 0.0]
    d["task"]["singularity_threshold"] = 0.0
    rlfj.run_scenario(write_scenario(tmp_path, d, "ok.yaml"), write_outputs=False)


def test_a_singular_stop_is_one_line_with_many_joints(tmp_path):
    from rlfj.loop.run import _singular_message

    theta = np.linspace(-1, 1, 12)
    msg = _singular_message(0.5, 1e-6, 1e-4, theta, np.eye(12), None)
    assert "\n" not in msg and msg.count(",") >= 11


def test_physics_steps_count_the_steps_up_to_the_stop(tmp_path):
    """A run that diverges early: physics_steps = the steps up to where the record stops."""
    d = planar()
    d["simulation"]["duration"] = 0.5
    d["robot"]["joints"]["default"]["stiffness"] = 1.0e9  # the step cannot integrate it
    r = rlfj.run_scenario(write_scenario(tmp_path, d), write_outputs=False)
    assert r.status == "diverged"
    steps = r.summary["timing"]["physics_steps"]
    assert steps == round(r.summary["timing"]["sim_time_s"] / 1.0e-4)
    assert steps <= round((r.t[-1] + 1e-3) / 1.0e-4)


def test_run_scenario_takes_overrides_like_set(tmp_path):
    path = write_scenario(tmp_path, planar())
    r = rlfj.run_scenario(
        path,
        write_outputs=False,
        overrides=["controller.gains.beta=200", "simulation.duration=0.02"],
    )
    assert r.scenario.spec.controller.gains.beta == 200
    assert r.t[-1] < 0.02
    scn = load_scenario(path)
    r2 = rlfj.run_scenario(scn, write_outputs=False, overrides=["simulation.duration=0.01"])
    assert r2.scenario.spec.simulation.duration == 0.01
    with pytest.raises(ScenarioError, match="controller.gains.beta"):
        rlfj.run_scenario(path, write_outputs=False, overrides=["controller.gains.beta=-1"])
