"""A URDF is parsed once per load (rlfj.model.urdf.parse_xml, whose tree DART's input and the
viewer's copy are written from), and every consumer of a mesh URI resolves it with the one
resolver (rlfj.model.urdf.resolve_mesh_uri): a ``file://`` URI with ``%20`` included."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from urllib.parse import quote

import pytest
import yaml

import rlfj.model.urdf as urdf_mod
import rlfj.outputs.sinks.rerun_sink as rerun_mod
from rlfj.model.robot import RobotModel
from rlfj.model.urdf import read_urdf, resolve_mesh_uri
from rlfj.outputs.sinks.base import RunOutcome
from rlfj.outputs.sinks.rerun_sink import RerunSink, load_urdf_tree, urdf_with_absolute_meshes
from rlfj.runner import build, run_scenario
from rlfj.scenario.load import load_scenario

from .conftest import ROBOTS, SCENARIOS, write_scenario
from .test_rerun_sink import (
    make_info,
    make_recorder,
    mesh_urdf,
    read_entities,
    static_value,
    write_run,
    write_stl,
)


@pytest.fixture
def parses(monkeypatch) -> list[str]:
    """Every parse of XML text: rlfj's parser and ElementTree's, by where they were asked."""
    calls: list[str] = []
    real_parse = urdf_mod.parse_xml
    real_et = ET.fromstring

    def parse_xml(text, where):
        calls.append(f"parse_xml {where}")
        return real_parse(text, where)

    def fromstring(text, *args, **kwargs):
        calls.append("ElementTree")
        return real_et(text, *args, **kwargs)

    monkeypatch.setattr(urdf_mod, "parse_xml", parse_xml)
    monkeypatch.setattr(rerun_mod, "parse_xml", parse_xml)
    monkeypatch.setattr(ET, "fromstring", fromstring)
    monkeypatch.setattr(ET, "XML", fromstring)
    return calls


def test_building_a_scenario_parses_its_urdf_once(parses):
    built = build(load_scenario(SCENARIOS / "planar2_circle.yaml"))
    assert parses == [f"parse_xml {built.model.urdf_path}"]
    run_scenario(
        SCENARIOS / "planar2_circle.yaml",
        write_outputs=False,
        overrides=["simulation.duration=0.01"],
    )
    assert len(parses) == 2  # one more load, one more parse


def test_a_nominal_model_of_the_plants_own_file_is_not_parsed_again(parses, tmp_path):
    data = yaml.safe_load((SCENARIOS / "compare" / "pd_gravity_circle.yaml").read_text())
    data["robot"]["urdf"] = str(ROBOTS / "planar2.urdf")
    data["controller"]["model"] = {"urdf": str(ROBOTS / "planar2.urdf")}
    built = build(load_scenario(write_scenario(tmp_path, data)))
    assert parses == [f"parse_xml {built.model.urdf_path}"]
    assert built.controller.context.model is not None


def test_locked_joints_and_massless_frames_are_written_from_the_one_parse(parses, tmp_path):
    # mass 0 written out: the link's <inertial> is left out of what DART reads
    text = (ROBOTS / "iiwa14.urdf").read_text()
    p = tmp_path / "iiwa14_tool.urdf"
    p.write_text(
        text.replace(
            "</robot>",
            '<link name="tool"><inertial><mass value="0"/>'
            '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>'
            '<joint name="tool_joint" type="fixed"><parent link="tool0"/>'
            '<child link="tool"/></joint></robot>',
        )
    )
    model = RobotModel(p, locked=["joint3"])
    assert parses == [f"parse_xml {p}"]
    assert model.ndof == 6 and "joint3" not in model.joint_names
    assert model.skeleton.getBodyNode("tool").getMass() < 1e-6


def test_the_viewer_takes_the_parsed_tree(parses, tmp_path):
    info = make_info(make_recorder(10))
    load_urdf_tree(info)  # the text alone: parsed here, by the same parser
    assert parses == ["parse_xml URDF"]
    parses.clear()
    parsed = read_urdf(info.urdf_path, info.urdf_text)
    parses.clear()
    from dataclasses import replace

    load_urdf_tree(replace(info, urdf=parsed))
    assert parses == []


def test_file_uris_with_escapes_resolve_alike_in_every_consumer(tmp_path):
    meshes = tmp_path / "my meshes"
    link1 = write_stl(meshes / "link 1.stl")
    link2 = write_stl(meshes / "link2.stl")
    uri1 = (meshes / "link 1.stl").as_uri()  # file:///.../my%20meshes/link%201.stl
    uri2 = "file://" + quote(str(meshes / "link2.stl"))
    assert "%20" in uri1 and "%20" in uri2
    urdf = mesh_urdf(tmp_path, uri1, uri2)
    want = {uri1: (meshes / "link 1.stl").resolve(), uri2: (meshes / "link2.stl").resolve()}
    for uri, path in want.items():
        assert resolve_mesh_uri(uri, urdf.parent, {}) == path
    # the model (its mesh check) and DART
    model = RobotModel(urdf)
    assert model.joint_names == ("j1", "j2")
    for uri, path in want.items():
        assert model.resolve_mesh(uri) == path
    # the viewer's copy of the URDF
    root = ET.fromstring(urdf_with_absolute_meshes(urdf.read_text(), urdf.parent, {}))
    assert sorted(m.get("filename") for m in root.iter("mesh")) == sorted(map(str, want.values()))
    # and the recording holds the meshes' bytes
    rec = make_recorder(100)
    path = tmp_path / "run.rrd"
    sink = RerunSink(path)
    sink.start(make_info(rec, urdf))
    write_run(sink, rec, batch=50)
    sink.finish(RunOutcome("passed", True))
    entities = read_entities(path)
    for link, data in (("link1", link1), ("link2", link2)):
        entity = f"/robot/planar2/visual_geometries/{link}/visual_0"
        assert bytes(static_value(entities[entity], "Asset3D:blob")[0]) == data
