"""Mass, centre of mass and inertia of links without ``<inertial>``, from their geometry.

Industrial description packages often carry no ``<inertial>`` at all (kinematic-only
descriptions). With a density rho [kg/m^3] (``robot.inertia_from_meshes: {density: ...}``,
``rlfj init --inertia-from-meshes``), each such link gets the mass properties of its collision
geometry (its visual geometry where it has none): meshes through trimesh (``mesh.density =
rho``: its mass, centre of mass and inertia about it), boxes, cylinders and spheres in closed
form. The parts of a link, each at its ``<origin>`` (R, d) in the link frame, add up as

    m = sum m_i,   c = sum m_i c_i / m,   c_i = R_i c_i' + d_i,
    I = sum R_i I_i R_i^T + m_i (|c_i - c|^2 E - (c_i - c)(c_i - c)^T)

(the parallel-axis theorem; overlapping parts count twice).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rlfj.errors import ModelError

F64 = np.ndarray


@dataclass(frozen=True)
class LinkInertia:
    """What was computed for one link: ``mass`` [kg], ``com`` [m] and ``inertia`` (3 x 3 about
    the centre of mass, link axes) [kg m^2], from ``source`` (``collision`` or ``visual``)
    with ``parts`` geometries."""

    link: str
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[tuple[float, float, float], ...]
    source: str
    parts: int

    def to_dict(self) -> dict[str, object]:
        return {
            "link": self.link,
            "mass": self.mass,
            "com": list(self.com),
            "inertia": [list(r) for r in self.inertia],
            "source": self.source,
            "parts": self.parts,
        }

    def words(self) -> str:
        i = self.inertia
        com = ", ".join(f"{v:.4g}" for v in self.com)
        return (
            f"link {self.link}: mass {self.mass:.4g} kg, com ({com}) m, "
            f"inertia ixx {i[0][0]:.4g} iyy {i[1][1]:.4g} izz {i[2][2]:.4g} ixy {i[0][1]:.3g} "
            f"ixz {i[0][2]:.3g} iyz {i[1][2]:.3g} kg m^2 ({self.parts} {self.source} geometries)"
        )


def _rpy(rpy: F64) -> F64:
    """R = Rz(yaw) Ry(pitch) Rx(roll), URDF's convention."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _floats(text: str | None, n: int, default: float, where: str) -> F64:
    if text is None:
        return np.full(n, default)
    try:
        v = np.array([float(x) for x in text.split()])
    except ValueError:
        raise ModelError(f"{where}: {text!r} is not {n} numbers") from None
    if v.shape != (n,):
        raise ModelError(f"{where}: {text!r} is not {n} numbers")
    return v


def primitive(geom: ET.Element, density: float, where: str) -> tuple[float, F64, F64] | None:
    """(m, c, I about c) of a box, cylinder (about its z axis) or sphere, in closed form."""
    if geom.tag == "box":
        a, b, c = _floats(geom.get("size"), 3, 0.0, where)
        m = density * a * b * c
        return m, np.zeros(3), np.diag([b * b + c * c, a * a + c * c, a * a + b * b]) * m / 12.0
    if geom.tag == "cylinder":
        r = float(geom.get("radius", "0"))
        h = float(geom.get("length", "0"))
        m = density * math.pi * r * r * h
        ixx = m * (3 * r * r + h * h) / 12.0
        return m, np.zeros(3), np.diag([ixx, ixx, m * r * r / 2.0])
    if geom.tag == "sphere":
        r = float(geom.get("radius", "0"))
        m = density * 4.0 / 3.0 * math.pi * r**3
        return m, np.zeros(3), np.eye(3) * (0.4 * m * r * r)
    return None


def mesh_properties(path: Path, scale: F64, density: float) -> tuple[float, F64, F64]:
    """(m, c, I about c) of a mesh file, from trimesh (``mesh.density = density``)."""
    import trimesh

    mesh: Any
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as exc:  # noqa: BLE001 - any loader failure is one line
        raise ModelError(f"mesh {path}: trimesh cannot load it: {exc}") from None
    if not np.allclose(scale, 1.0):
        mesh.apply_scale(scale)
    mesh.density = density
    return (
        float(mesh.mass),
        np.asarray(mesh.center_mass, float),
        np.asarray(mesh.moment_inertia, float),
    )


def add_mesh_inertia(
    text: str, where: str, resolve: Callable[[str], Path], density: float
) -> tuple[str, list[LinkInertia]]:
    """The URDF ``text`` with an ``<inertial>`` for each link that has none and has geometry
    (see the module docstring), and what was computed. ``resolve`` maps a mesh URI to its
    file."""
    if not density > 0:
        raise ModelError(f"robot.inertia_from_meshes.density: {density!r} is not positive")
    root = ET.fromstring(text)
    out: list[LinkInertia] = []
    for link in root.iter("link"):
        if link.find("inertial") is not None:
            continue
        name = link.get("name", "")
        for source in ("collision", "visual"):
            items = link.findall(source)
            if any(it.find("geometry") is not None for it in items):
                break
        else:
            continue
        parts: list[tuple[float, F64, F64]] = []
        for it in items:
            g = it.find("geometry")
            if g is None or len(g) == 0:
                continue
            geom = g[0]
            here = f"{where}: link {name} {source} {geom.tag}"
            origin = it.find("origin")
            xyz = _floats(None if origin is None else origin.get("xyz"), 3, 0.0, here)
            R = _rpy(_floats(None if origin is None else origin.get("rpy"), 3, 0.0, here))
            props: tuple[float, F64, F64] | None
            if geom.tag == "mesh":
                scale = _floats(geom.get("scale"), 3, 1.0, here)
                props = mesh_properties(resolve(geom.get("filename", "")), scale, density)
            else:
                props = primitive(geom, density, here)
            if props is None:
                continue
            m, c, inertia = props
            parts.append((m, R @ c + xyz, R @ inertia @ R.T))
        if not parts:
            continue
        m = float(sum(p[0] for p in parts))
        if not m > 0:
            continue
        com: F64 = np.sum([p[0] * p[1] for p in parts], axis=0) / m
        I = np.zeros((3, 3))
        for mi, ci, Ii in parts:
            d = ci - com
            I += Ii + mi * (d.dot(d) * np.eye(3) - np.outer(d, d))
        info = LinkInertia(
            name,
            float(m),
            (float(com[0]), float(com[1]), float(com[2])),
            tuple((float(row[0]), float(row[1]), float(row[2])) for row in I),  # type: ignore[arg-type]
            source,
            len(parts),
        )
        out.append(info)
        el = ET.Element("inertial")
        ET.SubElement(el, "origin", xyz=" ".join(repr(float(v)) for v in com), rpy="0 0 0")
        ET.SubElement(el, "mass", value=repr(float(m)))
        ET.SubElement(
            el,
            "inertia",
            ixx=repr(float(I[0, 0])), iyy=repr(float(I[1, 1])), izz=repr(float(I[2, 2])),
            ixy=repr(float(I[0, 1])), ixz=repr(float(I[0, 2])), iyz=repr(float(I[1, 2])),
        )  # fmt: skip
        link.insert(0, el)
    if not out:
        return text, out
    return ET.tostring(root, encoding="unicode"), out
