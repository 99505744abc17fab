"""A small, safe reader and checker of the URDF facts rlfj needs before DART sees the file.

DART parses the robot itself; this module reads joint and link names, joint types, which links
carry an ``<inertial>`` and the mesh URIs, checks what DART would accept silently or crash on,
and fixes what DART does differently from the URDF spec (DART gives a link without
``<inertial>`` a mass of 1 kg; URDF means a massless frame).

It parses with expat directly: a DOCTYPE or entity declaration is refused before anything is
expanded, and every element keeps its line number, so every error names the file, the line
and the element (``robot.urdf:12: <joint name="j2">: ...``).
"""

from __future__ import annotations

import math
import xml.parsers.expat
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from rlfj.errors import ModelError

MOVABLE = {"revolute", "continuous", "prismatic", "floating", "planar"}
JOINT_TYPES = MOVABLE | {"fixed"}
MAX_URDF_BYTES = 16 * 1024 * 1024


@dataclass
class Element:
    """One XML element as :func:`parse_xml` reads it: its attributes in document order, its
    line, its children and its character data (``text``: in a URDF, only leaf elements such as
    ``<mechanicalReduction>`` hold any; comments and processing instructions are dropped)."""

    tag: str
    attrib: dict[str, str]
    line: int
    children: list[Element] = field(default_factory=list)
    text: str = ""

    def find(self, tag: str) -> Element | None:
        return next((c for c in self.children if c.tag == tag), None)

    def findall(self, tag: str) -> list[Element]:
        return [c for c in self.children if c.tag == tag]

    def iter(self, tag: str):
        if self.tag == tag:
            yield self
        for c in self.children:
            yield from c.iter(tag)

    def get(self, key: str, default: str | None = None) -> str | None:
        return self.attrib.get(key, default)

    def label(self) -> str:
        name = self.attrib.get("name")
        return f'<{self.tag} name="{name}">' if name is not None else f"<{self.tag}>"


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    type: str
    parent: str
    child: str
    lower: float | None = None
    upper: float | None = None


@dataclass(frozen=True)
class UrdfInfo:
    name: str
    links: tuple[str, ...]
    joints: tuple[UrdfJoint, ...]
    inertial_links: frozenset[str]
    mesh_uris: tuple[str, ...] = field(default=())
    root_link: str = ""
    #: links written with an ``<inertial>`` element (of mass 0 too)
    links_with_inertial: frozenset[str] = frozenset()
    #: the parsed document, for whoever needs more of it than the facts above (the URDF that
    #: DART reads, :func:`write_urdf`; the viewer's copy with resolved meshes): it is parsed once
    root: Element | None = field(default=None, compare=False, repr=False)

    def joint(self, name: str) -> UrdfJoint:
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(name)


def parse_xml(text: str, where: str) -> Element:
    """Parse XML into :class:`Element` s with line numbers; DOCTYPE and entities are refused."""
    parser = xml.parsers.expat.ParserCreate()
    stack: list[Element] = []
    root: list[Element] = []

    def refuse(*_args: object) -> None:
        raise ModelError(
            f"{where}:{parser.CurrentLineNumber}: a DOCTYPE or entity declaration is not allowed "
            "in a URDF (entities are never expanded)"
        )

    def start(tag: str, attrib: dict[str, str]) -> None:
        el = Element(tag, dict(attrib), parser.CurrentLineNumber)
        if stack:
            stack[-1].children.append(el)
        else:
            root.append(el)
        stack.append(el)

    def end(_tag: str) -> None:
        stack.pop()

    def chars(data: str) -> None:
        if stack:
            stack[-1].text += data

    parser.StartDoctypeDeclHandler = refuse
    parser.EntityDeclHandler = refuse
    parser.ExternalEntityRefHandler = refuse  # type: ignore[assignment]
    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = chars
    parser.buffer_text = True
    try:
        parser.Parse(text, True)
    except xml.parsers.expat.ExpatError as exc:
        raise ModelError(
            f"{where}:{exc.lineno}:{exc.offset + 1}: malformed XML: "
            f"{xml.parsers.expat.ErrorString(exc.code)}"
        ) from None
    if not root:
        raise ModelError(f"{where}: no XML element")
    return root[0]


def _floats(el: Element, attr: str, n: int, where: str, default: str | None = None) -> list[float]:
    raw = el.get(attr, default)
    if raw is None:
        raise ModelError(f"{where}:{el.line}: {el.label()}: missing attribute '{attr}'")
    parts = raw.split()
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ModelError(
            f'{where}:{el.line}: {el.label()}: {attr}="{raw}" is not {n} numbers'
        ) from None
    if len(values) != n:
        raise ModelError(f'{where}:{el.line}: {el.label()}: {attr}="{raw}" needs {n} numbers')
    if not all(math.isfinite(v) for v in values):
        raise ModelError(f'{where}:{el.line}: {el.label()}: {attr}="{raw}" is not finite')
    return values


def _check_origin(owner: Element, where: str) -> None:
    origin = owner.find("origin")
    if origin is not None:
        _floats(origin, "xyz", 3, where, "0 0 0")
        _floats(origin, "rpy", 3, where, "0 0 0")


#: relative tolerance of the inertia checks (a URDF writes its numbers to a few digits)
INERTIA_RTOL = 1e-9


def _check_inertial(link: Element, inertial: Element, where: str) -> bool:
    """Check a link's ``<inertial>``; return whether the link has mass.

    Mass 0 is a massless frame (tool frames, flanges, base frames are written so), exactly as a
    link without ``<inertial>``; its inertia must then be zero too. Mass > 0 takes any
    positive semi-definite inertia that a rigid body can have: a point mass (all zero) or a
    rod (one principal moment zero) included."""
    ctx = f"{where}:{inertial.line}: {link.label()}"
    _check_origin(inertial, where)
    mass_el = inertial.find("mass")
    if mass_el is None:
        raise ModelError(f"{ctx}: <inertial> has no <mass>")
    (mass,) = _floats(mass_el, "value", 1, where)
    if mass < 0:
        raise ModelError(f"{ctx}: mass {mass:g} is negative")
    inertia = inertial.find("inertia")
    if inertia is None:
        if mass == 0:
            return False
        raise ModelError(f"{ctx}: <inertial> has mass {mass:g} but no <inertia>")
    vals = {}
    for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
        (vals[k],) = _floats(inertia, k, 1, where, "0")
    matrix = np.array(
        [
            [vals["ixx"], vals["ixy"], vals["ixz"]],
            [vals["ixy"], vals["iyy"], vals["iyz"]],
            [vals["ixz"], vals["iyz"], vals["izz"]],
        ]
    )
    eig = np.linalg.eigvalsh(matrix)
    scale = max(abs(eig[-1]), abs(eig[0]))
    if mass == 0:
        if scale > 0:
            raise ModelError(
                f"{ctx}: mass 0 with a non-zero inertia (principal moments "
                + ", ".join(f"{e:.3g}" for e in eig)
                + "): give the mass, or zero the inertia for a massless frame"
            )
        return False
    if eig[0] < -INERTIA_RTOL * scale:
        raise ModelError(
            f"{ctx}: inertia matrix has a negative principal moment (eigenvalues "
            + ", ".join(f"{e:.3g}" for e in eig)
            + "): no rigid body has it"
        )
    a, b, c = np.maximum(eig, 0.0)
    if a + b < c * (1 - 1e-3):  # a URDF rounds its moments
        raise ModelError(
            f"{ctx}: inertia violates the triangle inequality (principal moments "
            f"{a:.3g}, {b:.3g}, {c:.3g}): no rigid body has it"
        )
    return True


def read_urdf_text(path: Path) -> str:
    """The text of the URDF at ``path`` (at most :data:`MAX_URDF_BYTES`, UTF-8)."""
    where = str(path)
    try:
        if path.stat().st_size > MAX_URDF_BYTES:
            raise ModelError(f"{where}: URDF larger than {MAX_URDF_BYTES // 2**20} MiB")
        return path.read_text()
    except OSError as exc:
        raise ModelError(f"{where}: cannot read URDF: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ModelError(f"{where}: URDF is not UTF-8 text") from None


def read_urdf(path: Path, text: str | None = None) -> UrdfInfo:
    """Parse and check the URDF at ``path`` (or its ``text``, when given): one parse, whose tree
    is :attr:`UrdfInfo.root`; raise :class:`ModelError` naming the element."""
    where = str(path)
    root = parse_xml(read_urdf_text(path) if text is None else text, where)
    if root.tag != "robot":
        raise ModelError(f"{where}:{root.line}: root element is <{root.tag}>, expected <robot>")
    links, written, inertial, meshes = _read_links(root, where)
    joints = _read_joints(root, links, where)
    return UrdfInfo(
        name=root.get("name") or path.stem,
        links=tuple(links),
        joints=tuple(joints),
        inertial_links=frozenset(inertial),
        mesh_uris=tuple(meshes),
        root_link=_tree_root(links, joints, where),
        links_with_inertial=frozenset(written),
        root=root,
    )


def _read_links(root: Element, where: str) -> tuple[list[str], set[str], set[str], list[str]]:
    """The links' names, those written with an ``<inertial>``, those with mass, and the mesh
    URIs, each link checked."""
    links: list[str] = []
    inertial: set[str] = set()
    written: set[str] = set()
    meshes: list[str] = []
    for link in root.findall("link"):
        name = link.get("name")
        if not name:
            raise ModelError(f"{where}:{link.line}: a <link> has no name")
        if name in links:
            raise ModelError(f"{where}:{link.line}: {link.label()}: a second link of that name")
        links.append(name)
        inl = link.find("inertial")
        if inl is not None:
            written.add(name)
            if _check_inertial(link, inl, where):
                inertial.add(name)
        for tag in ("visual", "collision"):
            for v in link.findall(tag):
                _check_origin(v, where)
        for mesh in link.iter("mesh"):
            uri = mesh.get("filename")
            if not uri:
                raise ModelError(f"{where}:{mesh.line}: {link.label()}: <mesh> has no filename")
            meshes.append(uri)
    if not links:
        raise ModelError(f"{where}:{root.line}: the robot has no <link>")
    return links, written, inertial, meshes


def _read_joints(root: Element, links: list[str], where: str) -> list[UrdfJoint]:
    """The joints, each checked (names, type, parent and child links, origin, axis, limits)."""
    joints: list[UrdfJoint] = []
    names: set[str] = set()
    parent_of: dict[str, str] = {}
    for j in root.findall("joint"):
        name = j.get("name") or ""
        ctx = f"{where}:{j.line}: {j.label()}"
        if not name:
            raise ModelError(f"{where}:{j.line}: a <joint> has no name")
        if name in names:
            raise ModelError(f"{ctx}: a second joint of that name")
        names.add(name)
        jtype = j.get("type") or ""
        if jtype not in JOINT_TYPES:
            raise ModelError(
                f"{ctx}: unknown type '{jtype}' (valid: {', '.join(sorted(JOINT_TYPES))})"
            )
        parent = j.find("parent")
        child = j.find("child")
        if parent is None or child is None:
            raise ModelError(f"{ctx}: needs a <parent> and a <child>")
        p, c = parent.get("link") or "", child.get("link") or ""
        for role, ln, el in (("parent", p, parent), ("child", c, child)):
            if ln not in links:
                from rlfj.errors import did_you_mean

                raise ModelError(
                    f"{where}:{el.line}: {j.label()}: {role} link '{ln}' does not exist"
                    f"{did_you_mean(ln, links)}"
                )
        if c in parent_of:
            raise ModelError(f"{ctx}: link '{c}' already has a parent joint ('{parent_of[c]}')")
        parent_of[c] = name
        _check_origin(j, where)
        lower, upper = _check_motion(j, jtype, where)
        joints.append(UrdfJoint(name, jtype, p, c, lower, upper))
    return joints


def _check_motion(j: Element, jtype: str, where: str) -> tuple[float | None, float | None]:
    """Check a joint's ``<axis>`` and ``<limit>``; return its (lower, upper) limits."""
    axis = j.find("axis")
    if axis is not None and jtype in ("revolute", "continuous", "prismatic"):
        ax = _floats(axis, "xyz", 3, where, "1 0 0")
        if math.hypot(*ax) < 1e-12:
            raise ModelError(f"{where}:{axis.line}: {j.label()}: axis is zero")
    if jtype not in ("revolute", "prismatic"):
        return None, None
    limit = j.find("limit")
    if limit is None:
        raise ModelError(f"{where}:{j.line}: {j.label()}: a {jtype} joint needs a <limit>")
    (lower,) = _floats(limit, "lower", 1, where, "0")
    (upper,) = _floats(limit, "upper", 1, where, "0")
    if lower > upper:
        raise ModelError(
            f"{where}:{limit.line}: {j.label()}: lower limit {lower:g} is above the "
            f"upper limit {upper:g}"
        )
    return lower, upper


def _tree_root(links: list[str], joints: list[UrdfJoint], where: str) -> str:
    """The root link of the one tree the joints must form."""
    has_parent = {jt.child for jt in joints}
    roots = [ln for ln in links if ln not in has_parent]
    if not roots:
        raise ModelError(f"{where}: the joints form a cycle: no link is the root")
    if len(roots) > 1:
        raise ModelError(
            f"{where}: the robot is not one tree: links {', '.join(repr(r) for r in roots)} have "
            "no parent joint (only the root may)"
        )
    # every link must be reachable from the root (else there is a cycle among the others)
    children: dict[str, list[str]] = {}
    for jt in joints:
        children.setdefault(jt.parent, []).append(jt.child)
    seen = set()
    todo = [roots[0]]
    while todo:
        ln = todo.pop()
        if ln in seen:
            continue
        seen.add(ln)
        todo.extend(children.get(ln, []))
    cyc = [ln for ln in links if ln not in seen]
    if cyc:
        raise ModelError(f"{where}: the joints form a cycle through links {', '.join(cyc)}")
    return roots[0]


def write_urdf(
    root: Element,
    *,
    fixed_joints: Collection[str] = (),
    drop_inertial: Collection[str] = (),
    mesh_file: Callable[[str], str] | None = None,
) -> str:
    """The document ``root`` (:func:`parse_xml`'s) as XML text, edited on the way: the joints
    named in ``fixed_joints`` get ``type="fixed"``, the links named in ``drop_inertial`` lose
    their ``<inertial>``, and every ``<mesh filename=...>`` becomes ``mesh_file(filename)``.
    The tree itself is not changed."""
    out: list[str] = []

    def attrs(el: Element) -> dict[str, str]:
        a = el.attrib
        if el.tag == "joint" and a.get("name") in fixed_joints:
            a = {**a, "type": "fixed"}
        elif el.tag == "mesh" and mesh_file is not None and a.get("filename"):
            a = {**a, "filename": mesh_file(a["filename"])}
        return a

    def write(el: Element) -> None:
        out.append(f"<{el.tag}")
        for k, v in attrs(el).items():
            out.append(f" {k}={quoteattr(v)}")
        dropped = el.tag == "link" and el.get("name") in drop_inertial
        kids = [c for c in el.children if not (dropped and c.tag == "inertial")]
        text = el.text if el.text.strip() or not el.children else ""
        if not kids and not text:
            out.append("/>")
            return
        out.append(">" + escape(text))
        for c in kids:
            write(c)
        out.append(f"</{el.tag}>")

    write(root)
    return "".join(out)


def ros_package_dir(name: str, environ: Mapping[str, str] | None = None) -> Path | None:
    """Where ROS tools find package ``name``: on ``ROS_PACKAGE_PATH`` (each entry a package or
    a folder of packages: a folder ``name``, or one whose ``package.xml`` names it, up to three
    levels down), then in ``share/name`` of an ``AMENT_PREFIX_PATH`` prefix (ROS 2). None when
    neither has it."""
    import os
    import re

    env = os.environ if environ is None else environ

    def named(d: Path) -> bool:
        px = d / "package.xml"
        if px.is_file():
            m = re.search(r"<name>\s*([^<\s]+)\s*</name>", px.read_text(errors="replace"))
            if m:
                return m.group(1) == name
        return d.name == name

    for entry in filter(None, env.get("ROS_PACKAGE_PATH", "").split(os.pathsep)):
        root = Path(entry)
        if not root.is_dir():
            continue
        todo = [(root, 0)]
        while todo:
            d, depth = todo.pop(0)
            if named(d):
                return d
            if depth < 3 and not (d / "package.xml").is_file():
                try:
                    subs = sorted(p for p in d.iterdir() if p.is_dir())
                except OSError:
                    continue
                todo += [(p, depth + 1) for p in subs if not p.name.startswith(".")]
    for prefix in filter(None, env.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        d = Path(prefix) / "share" / name
        if d.is_dir():
            return d
    return None


def resolve_mesh_uri(uri: str, urdf_dir: Path, package_dirs: Mapping[str, Path]) -> Path:
    """The file a URDF ``<mesh filename=...>`` names: ``package://NAME/rel`` (through
    ``package_dirs`` first, then ``ROS_PACKAGE_PATH`` and ``AMENT_PREFIX_PATH``
    (:func:`ros_package_dir`), never outside NAME's directory), ``file://`` (percent-escapes
    decoded), absolute, or relative to the URDF's directory. Raises :class:`ModelError` naming
    the URI (``key`` ``robot.packages`` for an unknown package); does not check that the file
    exists."""
    if uri.startswith("package://"):
        package, _, rel = uri[len("package://") :].partition("/")
        found = package_dirs.get(package) or ros_package_dir(package)
        if found is None:
            from rlfj.errors import did_you_mean

            raise ModelError(
                f"mesh '{uri}' needs package '{package}'; add it to robot.packages (--package "
                "NAME=DIR), or put it on ROS_PACKAGE_PATH or AMENT_PREFIX_PATH"
                f"{did_you_mean(package, package_dirs)}",
                key="robot.packages",
            )
        base = Path(found).resolve()
        path = (base / rel).resolve()
        if not path.is_relative_to(base):
            raise ModelError(
                f"mesh URI '{uri}' leaves the directory of package '{package}' ({base})"
            )
        return path
    if uri.startswith("file://"):
        from urllib.parse import unquote, urlparse

        return Path(unquote(urlparse(uri).path)).resolve()
    path = Path(uri)
    return (path if path.is_absolute() else Path(urdf_dir) / path).resolve()
