"""A small, safe reader of the URDF facts rlfj needs before DART sees the file.

DART parses the robot itself; this module reads joint and link names, joint types, which links
carry an ``<inertial>`` and the mesh URIs, so that rlfj can give errors that name the element and
fix what DART does differently from the URDF spec (DART gives a link without ``<inertial>`` a
mass of 1 kg; URDF means a massless frame).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from rlfj.errors import ModelError

MOVABLE = {"revolute", "continuous", "prismatic", "floating", "planar"}


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    type: str
    parent: str
    child: str


@dataclass(frozen=True)
class UrdfInfo:
    name: str
    links: tuple[str, ...]
    joints: tuple[UrdfJoint, ...]
    inertial_links: frozenset[str]
    mesh_uris: tuple[str, ...] = field(default=())

    def joint(self, name: str) -> UrdfJoint:
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(name)


def read_urdf(path: Path, text: str | None = None) -> UrdfInfo:
    """Parse the URDF at ``path`` (entities are refused, never expanded)."""
    if text is None:
        try:
            text = path.read_text()
        except OSError as exc:
            raise ModelError(f"{path}: cannot read URDF: {exc.strerror}") from None
    if "<!DOCTYPE" in text or "<!ENTITY" in text:
        raise ModelError(f"{path}: URDF files may not contain a DOCTYPE or entities")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        line, col = exc.position
        raise ModelError(f"{path}:{line}:{col + 1}: malformed XML: {exc}") from None
    if root.tag != "robot":
        raise ModelError(f"{path}: root element is <{root.tag}>, expected <robot>")
    links: list[str] = []
    inertial: set[str] = set()
    meshes: list[str] = []
    for link in root.findall("link"):
        name = link.get("name")
        if not name:
            raise ModelError(f"{path}: a <link> has no name")
        links.append(name)
        if link.find("inertial") is not None:
            inertial.add(name)
        for mesh in link.iter("mesh"):
            uri = mesh.get("filename")
            if uri:
                meshes.append(uri)
    joints: list[UrdfJoint] = []
    for j in root.findall("joint"):
        name = j.get("name") or ""
        jtype = j.get("type") or ""
        parent = j.find("parent")
        child = j.find("child")
        if not name or parent is None or child is None:
            raise ModelError(f"{path}: joint '{name}' needs a name, <parent> and <child>")
        joints.append(UrdfJoint(name, jtype, parent.get("link", ""), child.get("link", "")))
    return UrdfInfo(
        name=root.get("name", path.stem),
        links=tuple(links),
        joints=tuple(joints),
        inertial_links=frozenset(inertial),
        mesh_uris=tuple(meshes),
    )
