"""Descriptions as users have them: xacro expanded without ROS, ``package://`` through
ROS_PACKAGE_PATH and AMENT_PREFIX_PATH, and kinematic-only links given inertia from their
geometry (against trimesh's own mass properties)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from click.testing import CliRunner

import rlfj
from rlfj.cli import cli
from rlfj.errors import ModelError
from rlfj.model.mesh_inertia import add_mesh_inertia
from rlfj.model.robot import RobotModel
from rlfj.model.urdf import resolve_mesh_uri, ros_package_dir
from rlfj.model.xacro import expand_xacro

XACRO = """<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="xarm2">
  <xacro:arg name="upper" default="0.4"/>
  <xacro:property name="pi" value="3.141592653589793"/>
  <xacro:property name="L" value="$(arg upper)"/>
  <xacro:macro name="seg" params="name parent len">
    <link name="${name}">
      <collision><origin xyz="${len/2} 0 0" rpy="0 ${pi/2} 0"/>
        <geometry><cylinder radius="0.03" length="${len}"/></geometry></collision>
    </link>
    <joint name="j_${name}" type="revolute"><parent link="${parent}"/><child link="${name}"/>
      <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
      <limit lower="${-pi}" upper="${pi}" effort="10" velocity="3"/></joint>
  </xacro:macro>
  <link name="base"/>
  <xacro:seg name="a" parent="base" len="${L}"/>
  <link name="b">
    <visual><origin xyz="0.1 0.02 0" rpy="0.3 0 0.5"/>
      <geometry><mesh filename="package://demo_meshes/meshes/tool.stl" scale="1 2 1"/></geometry>
    </visual>
  </link>
  <joint name="j_b" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="${L} 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="10" velocity="3"/></joint>
  <link name="tool0"/>
  <joint name="tool_fixed" type="fixed"><parent link="b"/><child link="tool0"/>
    <origin xyz="0.3 0 0"/></joint>
</robot>
"""


def _tool_mesh() -> trimesh.Trimesh:
    """A shape with no symmetry to hide behind: a box and a sphere, off-centre."""
    a = trimesh.creation.box(extents=(0.2, 0.04, 0.03))
    b = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    b.apply_translation((0.08, 0.01, 0.0))
    return trimesh.util.concatenate([a, b])


@pytest.fixture
def described(tmp_path):
    """The xacro arm and its mesh in a ROS workspace (src/demo_meshes with a package.xml)."""
    pkg = tmp_path / "ws" / "src" / "demo_meshes"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "package.xml").write_text("<package><name>demo_meshes</name></package>")
    _tool_mesh().export(pkg / "meshes" / "tool.stl")
    xacro = tmp_path / "arm.urdf.xacro"
    xacro.write_text(XACRO)
    return xacro, pkg


def test_ros_package_path_and_ament_prefix_path_resolve_packages(described, tmp_path, monkeypatch):
    _, pkg = described
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    uri = "package://demo_meshes/meshes/tool.stl"
    with pytest.raises(ModelError, match="ROS_PACKAGE_PATH or AMENT_PREFIX_PATH"):
        resolve_mesh_uri(uri, tmp_path, {})
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "ws" / "src"))
    assert resolve_mesh_uri(uri, tmp_path, {}) == (pkg / "meshes" / "tool.stl").resolve()
    # --package / robot.packages come first
    other = tmp_path / "other"
    (other / "meshes").mkdir(parents=True)
    assert resolve_mesh_uri(uri, tmp_path, {"demo_meshes": other}).parent == (other / "meshes")
    # ROS 2: <prefix>/share/<name>
    monkeypatch.delenv("ROS_PACKAGE_PATH")
    share = tmp_path / "install" / "share" / "demo_meshes"
    share.mkdir(parents=True)
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"/nonexistent:{tmp_path / 'install'}")
    assert ros_package_dir("demo_meshes") == share


def test_a_xacro_file_with_an_argument_expands_and_runs(described, tmp_path, monkeypatch):
    xacro, _ = described
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "ws" / "src"))
    import xml.etree.ElementTree as ET

    root = ET.fromstring(expand_xacro(xacro, {"upper": "0.55"}))
    (jb,) = [j for j in root.iter("joint") if j.get("name") == "j_b"]
    assert [float(v) for v in jb.find("origin").get("xyz").split()] == [0.55, 0.0, 0.0]
    out = tmp_path / "s.yaml"
    res = CliRunner().invoke(
        cli,
        ["init", str(xacro), "--xacro-arg", "upper:=0.55", "--inertia-from-meshes", "1000",
         "--no-tune", "--out", str(out)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    d = yaml.safe_load(out.read_text())
    assert d["robot"]["xacro_args"] == {"upper": "0.55"}
    assert d["robot"]["inertia_from_meshes"] == {"density": 1000.0}
    d["simulation"]["duration"] = 2.5
    d["criteria"][0]["after"] = 2.0
    out.write_text(yaml.safe_dump(d, sort_keys=False))
    r = rlfj.run_scenario(out, tmp_path / "run")
    assert r.status == "passed", r.message
    report = (tmp_path / "run" / "report.md").read_text()
    assert "Inertia computed from the geometry (1000 kg/m^3)" in report
    assert "| a | 1.555 |" in report  # 1000 pi 0.03^2 0.55 = 1.555 kg
    # the argument took: link a is a cylinder of length 0.55 (mass rho pi r^2 L)
    ci = {c["link"]: c for c in r.summary["computed_inertia"]}
    assert ci["a"]["mass"] == pytest.approx(1000 * np.pi * 0.03**2 * 0.55, rel=1e-12)
    assert any("robot.inertia_from_meshes: link b" in w for w in r.summary["warnings"])


def test_a_xacro_error_names_the_file_and_the_line(tmp_path):
    bad = tmp_path / "bad.urdf.xacro"
    lines = XACRO.splitlines()
    k = next(i for i, ln in enumerate(lines) if '<xacro:seg name="a"' in ln)
    lines[k] = '  <xacro:seg name="a" parent="base" len="${L * undefined_length}"/>'
    bad.write_text("\n".join(lines))
    with pytest.raises(ModelError) as exc:
        expand_xacro(bad)
    msg = str(exc.value)
    assert msg.startswith(f"{bad}:{k + 1}: xacro:") and "undefined_length" in msg
    assert "\n" not in msg


def test_computed_inertia_matches_trimesh(described, tmp_path):
    """A mesh with a scale and an <origin> (rotation and offset), against trimesh's mass
    properties of the same mesh moved there; a cylinder against its closed form."""
    xacro, pkg = described
    text = expand_xacro(xacro, {"upper": "0.5"})
    files = {"package://demo_meshes/meshes/tool.stl": pkg / "meshes" / "tool.stl"}
    _, got = add_mesh_inertia(text, str(xacro), files.__getitem__, 2700.0)
    by = {c.link: c for c in got}
    ref = trimesh.load(pkg / "meshes" / "tool.stl", force="mesh")  # (its float32 vertices)
    ref.apply_scale((1.0, 2.0, 1.0))
    T = trimesh.transformations.euler_matrix(0.3, 0.0, 0.5, "sxyz")
    T[:3, 3] = (0.1, 0.02, 0.0)
    ref.apply_transform(T)
    ref.density = 2700.0
    b = by["b"]
    assert b.source == "visual" and b.parts == 1
    assert b.mass == pytest.approx(ref.mass, rel=1e-9)
    np.testing.assert_allclose(b.com, ref.center_mass, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.array(b.inertia), ref.moment_inertia, rtol=1e-7, atol=1e-12)
    a = by["a"]  # cylinder r = 0.03, L = 0.5 along x (rotated from z by pitch pi/2)
    m = 2700.0 * np.pi * 0.03**2 * 0.5
    assert a.mass == pytest.approx(m, rel=1e-12) and a.com == pytest.approx((0.25, 0.0, 0.0))
    I_axis, I_perp = m * 0.03**2 / 2, m * (3 * 0.03**2 + 0.5**2) / 12
    np.testing.assert_allclose(np.diag(a.inertia), [I_axis, I_perp, I_perp], rtol=1e-9)


def test_without_the_option_moves_no_mass_names_it(described, tmp_path, monkeypatch):
    xacro, _ = described
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "ws" / "src"))
    with pytest.raises(ModelError, match="inertia_from_meshes") as exc:
        RobotModel(Path(xacro), xacro_args={"upper": "0.5"})
    assert "--inertia-from-meshes" in str(exc.value)
