"""OBJ and COLLADA (DAE) meshes: DART loads the robot and the rerun recording embeds them."""

from __future__ import annotations

from pathlib import Path

from rlfj.model.robot import RobotModel
from rlfj.outputs.sinks.base import RunOutcome
from rlfj.outputs.sinks.rerun_sink import RerunSink

from .test_rerun_sink import (
    make_info,
    make_recorder,
    mesh_urdf,
    read_entities,
    static_value,
    verify,
    write_run,
)

OBJ = """# a tetrahedron
v 0 0 0
v 1 0 0
v 0 1 0
v 0 0 1
f 1 3 2
f 1 2 4
f 1 4 3
f 2 3 4
"""

DAE = """<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="meter" meter="1"/><up_axis>Z_UP</up_axis></asset>
  <library_geometries>
    <geometry id="tet" name="tet">
      <mesh>
        <source id="tet-pos">
          <float_array id="tet-pos-array" count="12">0 0 0 1 0 0 0 1 0 0 0 1</float_array>
          <technique_common>
            <accessor source="#tet-pos-array" count="4" stride="3">
              <param name="X" type="float"/><param name="Y" type="float"/>
              <param name="Z" type="float"/>
            </accessor>
          </technique_common>
        </source>
        <vertices id="tet-vtx"><input semantic="POSITION" source="#tet-pos"/></vertices>
        <triangles count="4">
          <input semantic="VERTEX" source="#tet-vtx" offset="0"/>
          <p>0 2 1 0 1 3 0 3 2 1 2 3</p>
        </triangles>
      </mesh>
    </geometry>
  </library_geometries>
  <library_visual_scenes>
    <visual_scene id="scene">
      <node id="tet-node"><instance_geometry url="#tet"/></node>
    </visual_scene>
  </library_visual_scenes>
  <scene><instance_visual_scene url="#scene"/></scene>
</COLLADA>
"""


def test_obj_and_dae_meshes_load_in_dart_and_render_into_the_recording(tmp_path: Path):
    pkg = tmp_path / "arm_description"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "meshes" / "link1.obj").write_text(OBJ)
    (pkg / "meshes" / "link2.dae").write_text(DAE)
    urdf = mesh_urdf(
        tmp_path,
        "package://arm_description/meshes/link1.obj",
        "package://arm_description/meshes/link2.dae",
    )
    model = RobotModel(urdf, {"arm_description": pkg})
    assert model.joint_names == ("j1", "j2")
    rec = make_recorder(200)
    path = tmp_path / "run.rrd"
    sink = RerunSink(path)
    sink.start(make_info(rec, urdf, {"arm_description": pkg}))
    write_run(sink, rec, batch=100)
    sink.finish(RunOutcome("passed", True))
    verify(path)
    entities = read_entities(path)
    for link, kind in (("link1", "obj"), ("link2", "dae")):
        entity = f"/robot/planar2/visual_geometries/{link}/visual_0"
        assert entity in entities, sorted(entities)[:20]
        media = static_value(entities[entity], "Asset3D:media_type")
        blob = static_value(entities[entity], "Asset3D:blob")
        assert media and blob, (link, kind)
        assert static_value(entities[entity], "CoordinateFrame:frame") == [link]
