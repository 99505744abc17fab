"""A corpus of malformed robot files: each gives a clear error naming the file, line, element."""

from __future__ import annotations

from pathlib import Path

import pytest

from rlfj.errors import ModelError
from rlfj.robot.model import RobotModel
from rlfj.robot.urdf import read_urdf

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
