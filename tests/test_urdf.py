"""A corpus of malformed robot files: each gives a clear error naming the file, line, element."""

from __future__ import annotations

from pathlib import Path

import pytest

from rlfj.errors import ModelError
from rlfj.model.robot import RobotModel
from rlfj.model.urdf import read_urdf

GOOD = """<?xml version="1.0"?>
<robot name="r">
  <link name="base"/>
  <link name="l1">
    <inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1"/></inertial>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="10" velocity="1"/>
  </joint>
</robot>
"""


def variant(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new)


CORPUS = {
    "broken_xml": (GOOD.replace("</robot>", ""), r"r\.urdf:14:1: malformed XML: no element found"),
    "not_a_robot": (
        GOOD.replace('<robot name="r">', "<robut>").replace("</robot>", "</robut>"),
        r"r\.urdf:2: root element is <robut>",
    ),
    "missing_parent_link": (
        variant('<parent link="base"/>', '<parent link="bse"/>'),
        r"r\.urdf:8: <joint name=\"j1\">: parent link 'bse' does not exist "
        r"\(did you mean 'base'\?\)",
    ),
    "missing_child": (
        variant('<child link="l1"/>', ""),
        r"r\.urdf:7: <joint name=\"j1\">: needs a <parent> and a <child>",
    ),
    "cycle": (
        variant(
            "</robot>",
            """  <joint name="j0" type="fixed">
    <parent link="l1"/><child link="base"/></joint>
</robot>""",
        ),
        r"cycle",
    ),
    "two_parents": (
        variant(
            "</robot>",
            """  <joint name="j9" type="fixed">
    <parent link="base"/><child link="l1"/></joint>
</robot>""",
        ),
        r"<joint name=\"j9\">: link 'l1' already has a parent joint \('j1'\)",
    ),
    "inertia_not_pd": (
        variant('ixx="0.1" iyy="0.1" izz="0.1"', 'ixx="0.1" iyy="-0.1" izz="0.1"'),
        r"r\.urdf:5: <link name=\"l1\">: inertia matrix has a negative principal moment",
    ),
    "inertia_triangle": (
        variant('ixx="0.1" iyy="0.1" izz="0.1"', 'ixx="0.1" iyy="0.1" izz="5"'),
        r"<link name=\"l1\">: inertia violates the triangle inequality",
    ),
    "negative_mass": (
        variant('<mass value="1"/>', '<mass value="-1"/>'),
        r"r\.urdf:5: <link name=\"l1\">: mass -1 is negative",
    ),
    "zero_mass_with_inertia": (
        variant('<mass value="1"/>', '<mass value="0"/>'),
        r"<link name=\"l1\">: mass 0 with a non-zero inertia",
    ),
    "limits_reversed": (
        variant('lower="-1" upper="1"', 'lower="2" upper="1"'),
        r"r\.urdf:11: <joint name=\"j1\">: lower limit 2 is above the upper "
        r"limit 1",
    ),
    "nan_origin": (
        variant('<origin xyz="0 0 0" rpy="0 0 0"/>', '<origin xyz="0 nan 0" rpy="0 0 0"/>'),
        r"r\.urdf:9: <origin>: xyz=\"0 nan 0\" is not finite",
    ),
    "short_origin": (
        variant('<origin xyz="0 0 0" rpy="0 0 0"/>', '<origin xyz="0 0"/>'),
        r"<origin>: xyz=\"0 0\" needs 3 numbers",
    ),
    "zero_axis": (
        variant('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>'),
        r"<joint name=\"j1\">: axis is zero",
    ),
    "bad_type": (
        variant('type="revolute"', 'type="hinge"'),
        r"<joint name=\"j1\">: unknown type 'hinge'",
    ),
    "duplicate_link": (
        variant('<link name="base"/>', '<link name="base"/><link name="base"/>'),
        r"<link name=\"base\">: a second link of that name",
    ),
    "doctype_entities": (
        '<?xml version="1.0"?>\n<!DOCTYPE robot [<!ENTITY a "aaaaaaaaaa">'
        '<!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">]>\n' + GOOD.split("\n", 1)[1],
        r"r\.urdf:2: a DOCTYPE or entity declaration is not allowed",
    ),
    "external_entity": (
        '<?xml version="1.0"?>\n<!DOCTYPE robot [<!ENTITY x SYSTEM "file:///etc/passwd">]>\n'
        '<robot name="&x;"><link name="a"/></robot>',
        r"a DOCTYPE or entity declaration is not allowed",
    ),
}


@pytest.mark.parametrize("case", sorted(CORPUS))
def test_malformed_urdf_gives_a_clear_error(tmp_path: Path, case: str):
    text, pattern = CORPUS[case]
    p = tmp_path / "r.urdf"
    p.write_text(text)
    with pytest.raises(ModelError, match=pattern):
        read_urdf(p)
    # and the model loader reports the same, before DART sees the file
    with pytest.raises(ModelError, match=pattern):
        RobotModel(p)


def test_good_urdf_loads(tmp_path: Path):
    p = tmp_path / "r.urdf"
    p.write_text(GOOD)
    info = read_urdf(p)
    assert info.root_link == "base" and info.links == ("base", "l1")
    assert info.joint("j1").lower == -1.0
    assert RobotModel(p).joint_names == ("j1",)


def test_shipped_robots_pass_the_checks():
    root = Path(__file__).resolve().parent.parent / "robots"
    for urdf in sorted(root.glob("*.urdf")):
        read_urdf(urdf)


def test_movable_joint_that_moves_no_mass_is_an_error(tmp_path: Path):
    p = tmp_path / "r.urdf"
    p.write_text(
        variant(
            '<inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1"/></inertial>', ""
        )
    )
    with pytest.raises(ModelError, match=r"joint 'j1' moves no mass"):
        RobotModel(p)


REAL_WORLD = """<?xml version="1.0"?>
<robot name="r">
  <link name="world"/>
  <joint name="world_joint" type="fixed">
    <parent link="world"/><child link="base"/>
  </joint>
  <link name="base">
    <inertial><mass value="0.0"/><inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
  <link name="l1">
    <inertial><origin xyz="0.5 0 0"/><mass value="1"/>
      <inertia ixx="0" iyy="0.0833" izz="0.0833" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <link name="l2">
    <inertial><origin xyz="1 0 0"/><mass value="0.5"/><inertia ixx="0" iyy="0" izz="0"/>
    </inertial>
  </link>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/><origin xyz="1 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <link name="tool0">
    <inertial><mass value="0"/><inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="l2"/><child link="tool0"/><origin xyz="1 0 0"/>
  </joint>
  <link name="gripper_finger"><inertial><mass value="0.01"/>
    <inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="gripper_joint" type="revolute">
    <parent link="tool0"/><child link="gripper_finger"/><axis xyz="0 0 1"/>
    <limit lower="0" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>
"""


def test_real_descriptions_load_as_written(tmp_path: Path):
    """A world link, a mass-0 base and tool frame, a rod (one principal moment 0), a point
    mass (no rotational inertia), and a gripper joint locked by its name."""
    p = tmp_path / "r.urdf"
    p.write_text(REAL_WORLD)
    info = read_urdf(p)
    assert info.inertial_links == {"l1", "l2", "gripper_finger"}
    assert info.links_with_inertial == {"base", "l1", "l2", "tool0", "gripper_finger"}
    model = RobotModel(p)
    assert model.joint_names == ("j1", "j2") and model.locked == ("gripper_joint",)
    assert "world" not in model.link_names and "tool0" in model.link_names
    sk = model.skeleton
    assert sk.getBodyNode("tool0").getMass() < 1e-6
    assert sk.getBodyNode("l2").getMass() == 0.5
    # M(0) of the two links in closed form: the rod about its end (m l^2/3 = 1/3, parallel
    # axis from its centre's 0.0833 + 0.25), the point mass at 2 m (0.5 * 2^2) and the locked
    # finger (0.01 kg, 1e-6 kg m^2) at 2 m, 1 m from j2
    import numpy as np

    sk.setPositions(np.zeros(2))
    M = np.asarray(sk.getMassMatrix())
    assert M[1, 1] == pytest.approx(0.5 * 1.0**2 + 0.01 * 1.0**2 + 1e-6, rel=1e-6)
    assert M[0, 0] == pytest.approx(0.0833 + 0.25 + 0.5 * 2.0**2 + 0.01 * 2.0**2 + 1e-6, rel=1e-6)
    # the mass-0 frame is a task frame like any link
    reach = model.reach("tool0")
    assert reach is not None and reach.radius == pytest.approx(2.0) and reach.joint == "j1"


def test_a_gripper_joint_named_in_actuated_is_actuated(tmp_path: Path):
    p = tmp_path / "r.urdf"
    p.write_text(REAL_WORLD)
    # (a scenario that lists a joint in both robot.actuated and robot.locked is an error:
    # tests/test_validate.py)
    assert RobotModel(p, actuated=["j1", "j2"], locked=["j2"]).ndof == 1
    # naming a gripper joint in robot.actuated actuates it
    assert RobotModel(p, actuated=["j1", "j2", "gripper_joint"]).ndof == 3
