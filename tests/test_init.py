"""``rlfj init``: the user's joints kept and the controller derived from them, placeholders said
plainly, and on any arm a file that ``rlfj validate`` accepts (or exit 2 with one line)."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import rlfj
from rlfj.cli import cli
from rlfj.model.robot import RobotModel
from rlfj.scenario.init import scaffold, to_yaml
from rlfj.scenario.validate import validate_paths

from .conftest import ROBOTS
from .user_joints import PACKAGES, PANDA, SEVEN, SHARE, SO100, SOFT, STIFF, UR5, write_joints

PK = ["--package", f"example-robot-data={SHARE}"]


def _init(tmp_path: Path, urdf: Path, *extra: str, name: str = "s.yaml"):
    out = tmp_path / name
    res = CliRunner().invoke(cli, ["init", str(urdf), *PK, "--out", str(out), *extra])
    return res, out


def _valid(path: Path) -> None:
    (fc,) = validate_paths([path])
    assert fc.ok, fc.errors


# -- the user's joints --------------------------------------------------------------------------


def test_without_joints_the_file_and_the_console_say_they_are_placeholders(tmp_path):
    res, out = _init(tmp_path, SO100, "--no-tune")
    assert res.exit_code == 0, res.output
    assert "PLACEHOLDERS" in res.output and "--joints FILE" in res.output
    text = out.read_text()
    assert "# JOINTS ARE PLACEHOLDERS" in text and "--joints FILE" in text
    _valid(out)


def test_joints_are_kept_as_given_and_the_step_follows_from_them(tmp_path):
    res, out = _init(tmp_path, UR5, "--no-tune", "--joints", str(write_joints(tmp_path, STIFF)))
    assert res.exit_code == 0, res.output
    assert "PLACEHOLDERS" not in res.output and "kept as given" in res.output
    d = yaml.safe_load(out.read_text())
    j = d["robot"]["joints"]
    assert j["shoulder_pan_joint"] == {"stiffness": 3.1e4, "damping": 20.0, "rotor_inertia": 1.3}
    assert j["wrist_3_joint"] == {"stiffness": 1.0e4, "damping": 5.0, "rotor_inertia": 0.4}
    # the fastest rotor-link mode sqrt(K (1/B + 1/I)), I from DART's mass matrix at the pose
    model = RobotModel(UR5, PACKAGES)
    skel = model.skeleton
    skel.setPositions(np.array(d["robot"]["initial"]["q"]))
    inertia = np.diag(np.asarray(skel.getMassMatrix()))
    K = np.array([j[n]["stiffness"] for n in model.joint_names])
    B = np.array([j[n]["rotor_inertia"] for n in model.joint_names])
    omega = float(np.max(np.sqrt(K * (1 / B + 1 / inertia))))
    dt = d["simulation"]["dt"]
    assert 0.1 / 2.5 < omega * dt <= 0.1 + 1e-9  # rounded down to 1, 2 or 5 x 10^k
    assert d["controller"]["rate"] == pytest.approx(1.0 / dt)
    # the torque loop's rate K_hat ka / B: the same at every joint
    khat = np.array(d["controller"]["nominal_stiffness"])
    rates = khat * d["controller"]["gains"]["ka"] / B
    assert np.allclose(rates, rates[0], rtol=2e-3)
    _valid(out)


@pytest.mark.parametrize(
    ("content", "words"),
    [
        ({"default": {"stiffness": -3.0, "rotor_inertia": 0.1}}, "default.stiffness"),
        ({"default": {"stiffness": 3.0, "rotor_inertia": 0.1}, "elbow_flx": {}}, "elbow_flex"),
        ({"default": {"stiffnes": 3.0, "rotor_inertia": 0.1}}, "default.stiffnes"),
        ({"shoulder_pan": {"stiffness": 3.0}}, "rotor_inertia"),
    ],
)
def test_a_bad_joints_file_is_one_line_and_exit_2(tmp_path, content, words):
    res, out = _init(tmp_path, SO100, "--no-tune", "--joints", str(write_joints(tmp_path, content)))
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in res.output
    assert not out.exists()


# -- on any arm: files validate accepts ----------------------------------------------------------


def test_a_two_joint_arm_gets_the_two_coordinates_its_joints_serve(tmp_path):
    res, out = _init(tmp_path, ROBOTS / "planar2.urdf", "--no-tune")
    assert res.exit_code == 0, res.output
    d = yaml.safe_load(out.read_text())
    assert d["task"]["coordinates"] == ["x", "y"]  # the arm moves in the x-y plane
    _valid(out)


def test_one_arm_of_a_two_armed_robot_is_its_chain_the_rest_locked(tmp_path):
    urdf = SHARE / "robots" / "baxter_description" / "urdf" / "baxter.urdf"
    res, out = _init(tmp_path, urdf, "--no-tune", "--frame", "left_gripper")
    assert res.exit_code == 0, res.output
    d = yaml.safe_load(out.read_text())
    act = d["robot"]["actuated"]
    assert act == ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
    assert "right_s0" in d["robot"]["locked"] and "head_pan" in d["robot"]["locked"]
    assert set(d["robot"]["joints"]) == {"default", *act}
    _valid(out)
    # --base: a shorter chain, from the upper elbow on
    res, out = _init(
        tmp_path, urdf, "--no-tune", "--frame", "left_gripper", "--base", "left_upper_elbow",
        name="b.yaml",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert yaml.safe_load(out.read_text())["robot"]["actuated"] == [
        "left_e1", "left_w0", "left_w1", "left_w2"
    ]  # fmt: skip
    _valid(out)
    res, _ = _init(tmp_path, urdf, "--no-tune", "--frame", "left_gripper", "--base", "right_hand")
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1
    assert "not on the chain" in res.output


# -- generated kinematic trees -------------------------------------------------------------------


def _urdf(spec: dict) -> str:
    """A URDF of a generated tree: links with or without mass, joints of each kind."""
    out = ['<?xml version="1.0"?>', '<robot name="gen">', '<link name="base"/>']
    for lk in spec["links"]:
        if lk["mass"] is None:
            out.append(f'<link name="{lk["name"]}"/>')
        else:
            m, r = lk["mass"], lk["r"]
            i = 0.4 * m * r * r
            out.append(
                f'<link name="{lk["name"]}"><inertial><origin xyz="{lk["com"]}"/>'
                f'<mass value="{m!r}"/><inertia ixx="{i!r}" iyy="{i!r}" izz="{i!r}" '
                'ixy="0" ixz="0" iyz="0"/></inertial></link>'
            )
    for j in spec["joints"]:
        lim = ""
        if j["type"] in ("revolute", "prismatic"):
            lim = f'<limit lower="{j["lo"]!r}" upper="{j["hi"]!r}" effort="100" velocity="5"/>'
        axis = f'<axis xyz="{j["axis"]}"/>' if j["type"] != "fixed" else ""
        out.append(
            f'<joint name="{j["name"]}" type="{j["type"]}"><parent link="{j["parent"]}"/>'
            f'<child link="{j["child"]}"/><origin xyz="{j["xyz"]}" rpy="{j["rpy"]}"/>'
            f"{axis}{lim}</joint>"
        )
    out.append("</robot>")
    return "\n".join(out)


@st.composite
def trees(draw) -> dict:
    n = draw(st.integers(1, 9))
    links, joints = [], []
    names = ["base"]
    for i in range(n):
        parent = draw(st.sampled_from(names[-3:])) if draw(st.booleans()) else names[-1]
        kind = draw(st.sampled_from(["revolute", "revolute", "continuous", "prismatic"]))
        lo = draw(st.floats(-2.5, -0.3))
        hi = draw(st.floats(0.3, 2.5))
        if kind == "prismatic":
            lo, hi = lo / 10, hi / 10
        length = draw(st.floats(0.05, 0.5))
        along = draw(st.sampled_from(["x", "z"]))
        xyz = f"{length!r} 0 0" if along == "x" else f"0 0 {length!r}"
        rpy = draw(st.sampled_from(["0 0 0", "1.5707963 0 0", "0 1.5707963 0"]))
        mass = None if draw(st.integers(0, 5)) == 0 else draw(st.floats(0.05, 5.0))
        name = f"l{i}"
        links.append({"name": name, "mass": mass, "r": length / 2, "com": "0 0 0.01"})
        axis = draw(st.sampled_from(["1 0 0", "0 1 0", "0 0 1"]))
        joints.append(
            {"name": f"j{i}", "type": kind, "parent": parent, "child": name, "xyz": xyz,
             "rpy": rpy, "axis": axis, "lo": lo, "hi": hi}
        )  # fmt: skip
        names.append(name)
    if draw(st.booleans()):  # a massless tool frame on a fixed joint
        links.append({"name": "tool0", "mass": None})
        joints.append(
            {"name": "tool_fixed", "type": "fixed", "parent": names[-1], "child": "tool0",
             "xyz": "0 0 0.05", "rpy": "0 0 0"}
        )  # fmt: skip
    return {"links": links, "joints": joints}


@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(spec=trees())
def test_init_on_generated_trees_writes_files_validate_accepts(tmp_path, spec):
    """1-9 joints, branches, massless links, fixed tool frames, prismatic joints, limits: every
    file init writes passes validate, or init exits 2 with one clear line; no numpy warning."""
    urdf = tmp_path / "gen.urdf"
    urdf.write_text(_urdf(spec))
    out = tmp_path / "gen.yaml"
    if out.exists():
        out.unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        res = CliRunner().invoke(cli, ["init", str(urdf), "--no-tune", "--out", str(out)])
        assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
        if res.exit_code == 0:
            _valid(out)
        else:
            assert res.exit_code == 2, res.output
            lines = res.output.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("error: "), res.output
            assert not out.exists()


def test_a_massless_wrist_link_is_locked_with_a_note_and_no_warning(tmp_path):
    spec = {
        "links": [
            {"name": "l0", "mass": 2.0, "r": 0.2, "com": "0 0 0.1"},
            {"name": "l1", "mass": 1.0, "r": 0.2, "com": "0 0 0.1"},
            {"name": "l2", "mass": None},
        ],
        "joints": [
            {"name": "j0", "type": "revolute", "parent": "base", "child": "l0", "xyz": "0 0 0.1",
             "rpy": "0 0 0", "axis": "0 0 1", "lo": -2.0, "hi": 2.0},
            {"name": "j1", "type": "revolute", "parent": "l0", "child": "l1", "xyz": "0.2 0 0.3",
             "rpy": "0 0 0", "axis": "0 1 0", "lo": -2.0, "hi": 2.0},
            {"name": "j2", "type": "revolute", "parent": "l1", "child": "l2", "xyz": "0.3 0 0",
             "rpy": "0 0 0", "axis": "0 1 0", "lo": -2.0, "hi": 2.0},
        ],
    }  # fmt: skip
    urdf = tmp_path / "m.urdf"
    urdf.write_text(_urdf(spec))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sc = scaffold(urdf, frame="l2")  # the tip beyond the massless wrist
    assert sc.model.joint_names == ("j0", "j1") and "j2" in sc.data["robot"]["locked"]
    assert any("j2" in n and "no mass" in n for n in sc.notes)
    out = tmp_path / "m.yaml"
    out.write_text(to_yaml(sc))
    assert "# Note: joints j2 move no mass" in out.read_text()
    _valid(out)


# -- init --joints then run, with no edit ------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    ("urdf", "joints", "ndof"),
    [(SO100, SOFT, 5), (UR5, STIFF, 6), (PANDA, SEVEN, 7)],
    ids=["soft", "stiff", "seven"],
)
def test_init_with_the_users_joints_then_run_passes(tmp_path, urdf, joints, ndof):
    """A soft arm (K <= 10 N m/rad), a stiff industrial arm (K >= 1e4 N m/rad, a 100:1 gear's
    reflected rotor inertia) and a 7-joint arm: init (with its tune) then run, no edit."""
    jf = write_joints(tmp_path, joints)
    res, out = _init(tmp_path, urdf, "--joints", str(jf), "--budget", "8", "--jobs", "2")
    assert res.exit_code == 0, res.output
    d = yaml.safe_load(out.read_text())
    kept = d["robot"]["joints"]
    for name, vals in joints.items():
        if name != "default":
            for k, v in vals.items():
                assert kept[name][k] == v
    assert len(d["robot"]["initial"]["q"]) == ndof
    r = rlfj.run_scenario(out, write_outputs=False)
    assert r.passed, (r.status, r.message)
    assert math.isfinite(r.metrics["max_error"])
