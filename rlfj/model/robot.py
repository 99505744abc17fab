"""URDF -> DART skeleton with a fixed base, actuated-joint names, and kinematic queries.

This module, :mod:`rlfj.model.plant` and :mod:`rlfj.model.native` are the only ones that
import dartpy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import dartpy as dart
import numpy as np
from numpy.typing import NDArray

from rlfj.errors import ModelError, did_you_mean
from rlfj.model.kinematics_kernels import (
    CF_STRIDE,
    CI_HEADER,
    CI_STRIDE,
    JOINT_PRISMATIC,
    JOINT_REVOLUTE,
    JOINT_WELD,
)
from rlfj.model.native import BIAS, GRAVITY, MASS, dynamics_at, native_dynamics
from rlfj.model.urdf import UrdfInfo, read_urdf, resolve_mesh_uri, write_urdf

F64 = NDArray[np.float64]

#: mass [kg] and inertia [kg m^2] given to links without <inertial> (URDF: a massless frame).
#: DART warns about (and may misbehave with) zero mass; this is negligible next to any real link.
MASSLESS_MASS = 1e-9
MASSLESS_INERTIA = 1e-12

DEFAULT_ACTUATED = ("revolute", "continuous")

#: joints whose name holds one of these words are an end effector's (fingers, jaws): without
#: ``robot.actuated`` they are locked, like every prismatic joint
GRIPPER_WORDS = ("gripper", "finger", "jaw")


def is_gripper_joint(name: str) -> bool:
    """Whether the default rule takes joint ``name`` for a gripper's (see :data:`GRIPPER_WORDS`)."""
    low = name.lower()
    return any(w in low for w in GRIPPER_WORDS)


class UnsupportedJointError(ModelError):
    """A skeleton joint the compiled kinematics (:meth:`Kinematics.chain_arrays`) cannot model."""


class Kinematics:
    """Forward and differential kinematics of one skeleton (world frame).

    ``jacobian(i)`` is the 6 x n world Jacobian of body ``i``'s origin, angular rows first;
    ``jacobian_deriv(i)`` its classical time derivative
    (so [w_dot; p_ddot] = J q_ddot + J_dot q_dot).
    """

    def __init__(self, skeleton: dart.dynamics.Skeleton, own_state: bool, origin_com: bool = False):
        self._skel = skeleton
        self._own_state = own_state
        self._bodies: list[dart.dynamics.BodyNode] = [
            skeleton.getBodyNode(i) for i in range(skeleton.getNumBodyNodes())
        ]
        # A purely kinematic copy may move every body's centre of mass to its origin: then
        # getCOM() (a plain vector, cheaper than getWorldTransform()) is the origin.
        self._origin_com = origin_com
        if origin_com:
            for body in self._bodies:
                inertia = body.getInertia()
                inertia.setLocalCOM(np.zeros(3))
                body.setInertia(inertia)
        self.body_names: tuple[str, ...] = tuple(b.getName() for b in self._bodies)
        self.ndof = skeleton.getNumDofs()

    def body_index(self, name: str) -> int:
        try:
            return self.body_names.index(name)
        except ValueError:
            raise ModelError(
                f"unknown link '{name}'{did_you_mean(name, self.body_names)}"
            ) from None

    def set_state(self, q: F64, qd: F64) -> None:
        """Evaluate the kinematics at (q, q_dot) (only for a model that owns its state)."""
        if not self._own_state:
            raise ModelError("this kinematic model mirrors the plant; it cannot be moved")
        self._skel.setPositions(q)
        self._skel.setVelocities(qd)

    def velocities(self) -> F64:
        """theta_dot of the skeleton (actuated joints, DOF order)."""
        return np.asarray(self._skel.getVelocities())

    def joint_position(self, j: int) -> float:
        """theta_j of actuated joint ``j`` (DOF order)."""
        return float(self._skel.getPosition(j))

    def transform(self, i: int) -> F64:
        return np.asarray(self._bodies[i].getWorldTransform().matrix())

    def position(self, i: int) -> F64:
        """World position of body ``i``'s origin."""
        if self._origin_com:
            return np.asarray(self._bodies[i].getCOM())
        return np.asarray(self._bodies[i].getWorldTransform().translation())

    def rotation(self, i: int) -> F64:
        return np.asarray(self._bodies[i].getWorldTransform().rotation())

    def jacobian(self, i: int) -> F64:
        return np.asarray(self._skel.getWorldJacobian(self._bodies[i]))

    def jacobian_deriv(self, i: int) -> F64:
        return np.asarray(self._skel.getJacobianClassicDeriv(self._bodies[i]))

    @property
    def owns_state(self) -> bool:
        """True when :meth:`set_state` may move this model (False: it mirrors the plant)."""
        return self._own_state

    def chain_arrays(self) -> tuple[NDArray[np.int64], F64]:
        """The kinematic tree packed for the compiled kernels
        (:mod:`rlfj.model.kinematics_kernels`).

        ``ci`` (int64): ``[n_bodies, n_dofs]`` then, per body in DART order (parents first),
        ``[parent, joint type, dof]`` (parent -1 for the root; type
        :data:`~rlfj.model.kinematics_kernels.JOINT_WELD` / ``_REVOLUTE`` / ``_PRISMATIC``; dof -1
        for welds, else the index into the skeleton's positions).

        ``cf`` (float64): per body, :data:`~rlfj.model.kinematics_kernels.CF_STRIDE` numbers: the
        parent-body-to-joint transform A (rotation row-major, then translation), the inverse
        of the child-body-to-joint transform B (same), and the joint axis in the joint frame,
        so that T_world_child = T_world_parent A Q(q) B.

        Raises :class:`UnsupportedJointError` for a joint of any other kind.
        """
        kinds = {
            "WeldJoint": JOINT_WELD,
            "RevoluteJoint": JOINT_REVOLUTE,
            "PrismaticJoint": JOINT_PRISMATIC,
        }
        nb = len(self._bodies)
        ci = np.zeros(CI_HEADER + CI_STRIDE * nb, dtype=np.int64)
        cf = np.zeros(CF_STRIDE * nb)
        ci[0], ci[1] = nb, self.ndof
        for b, body in enumerate(self._bodies):
            joint = body.getParentJoint()
            jtype = joint.getType()
            kind = kinds.get(jtype)
            if kind is None or joint.getNumDofs() != (0 if kind == JOINT_WELD else 1):
                raise UnsupportedJointError(
                    f"joint '{joint.getName()}' of link '{body.getName()}' is a {jtype}; the "
                    "compiled kinematics handle only weld, revolute and prismatic joints"
                )
            parent = body.getParentBodyNode()
            par = -1 if parent is None else int(parent.getIndexInSkeleton())
            if par >= b:
                raise UnsupportedJointError(f"link '{body.getName()}' comes before its parent")
            dof = -1 if kind == JOINT_WELD else int(joint.getIndexInSkeleton(0))
            ci[CI_HEADER + CI_STRIDE * b : CI_HEADER + CI_STRIDE * (b + 1)] = (par, kind, dof)
            A = np.asarray(joint.getTransformFromParentBodyNode().matrix())
            B = np.linalg.inv(np.asarray(joint.getTransformFromChildBodyNode().matrix()))
            f = CF_STRIDE * b
            cf[f : f + 9] = A[:3, :3].ravel()
            cf[f + 9 : f + 12] = A[:3, 3]
            cf[f + 12 : f + 21] = B[:3, :3].ravel()
            cf[f + 21 : f + 24] = B[:3, 3]
            if kind != JOINT_WELD:
                cf[f + 24 : f + 27] = np.asarray(joint.getAxis())
        return ci, cf

    def poses_into(self, indices: Sequence[int], out: F64) -> None:
        """World poses of bodies as rows (x, y, z, qx, qy, qz, qw) into ``out`` (L, 7)."""
        for row, i in enumerate(indices):
            tf = self._bodies[i].getWorldTransform()
            out[row, :3] = tf.translation()
            out[row, 3:] = _quat_xyzw(np.asarray(tf.rotation()))


class Dynamics(Kinematics):
    """A controller's nominal rigid-link model on its own skeleton: M(q), C(q, q_dot) q_dot,
    g(q) at the state set by :meth:`set_state` (``M q_dd + C q_d + g = tau``, the links' half
    of Spong's model). It shares nothing with the plant."""

    def __init__(self, skeleton: dart.dynamics.Skeleton, gravity: Sequence[float]):
        super().__init__(skeleton, own_state=True)
        skeleton.setGravity(np.asarray(gravity, dtype=float))
        self._mass = skeleton.getMassMatrix
        self._bias = skeleton.getCoriolisAndGravityForces
        self._grav = skeleton.getGravityForces
        self._native = native_dynamics(skeleton)
        n = self.ndof
        self._M, self._h, self._g = np.zeros((n, n)), np.zeros(n), np.zeros(n)

    def at(self, q: F64, qd: F64, which: int = MASS | BIAS) -> tuple[F64, F64, F64]:
        """The state set to (q, q_dot), then M(q), h(q, q_dot) and g(q), as the bits of
        ``which`` ask (:data:`rlfj.model.native.MASS` | ``BIAS`` | ``GRAVITY``): arrays of
        this model, overwritten by the next call (copy what you keep). DART computes them,
        called natively when it can (:func:`rlfj.model.native.dynamics_at`): the values
        :meth:`set_state`, :meth:`mass_matrix`, ... give, bit for bit."""
        nd = self._native
        if nd is None:
            self.set_state(q, qd)
            if which & MASS:
                self._M[:] = self._mass()
            if which & BIAS:
                self._h[:] = self._bias()
            if which & GRAVITY:
                self._g[:] = self._grav()
        else:
            dynamics_at(nd.fns, nd.skeleton, nd.dofs, q, qd, self._M, self._h, self._g, which)
        return self._M, self._h, self._g

    def mass_matrix(self) -> F64:
        """M(q) (n x n)."""
        return np.asarray(self._mass())

    def bias_forces(self) -> F64:
        """h(q, q_dot) = C(q, q_dot) q_dot + g(q)."""
        return np.asarray(self._bias())

    def gravity_forces(self) -> F64:
        """g(q)."""
        return np.asarray(self._grav())


def _quat_xyzw(R: F64) -> F64:
    """Rotation matrix -> unit quaternion (x, y, z, w), w >= 0."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    qa = np.array(q)
    if qa[3] < 0:
        qa = -qa
    return qa / np.linalg.norm(qa)


@dataclass(frozen=True)
class Reach:
    """A sphere the task frame never leaves: centred on the first actuated joint of its chain
    (``joint``), of radius the sum of the distances between the chain's joints and from the
    last one to the frame (an upper bound, reached when the chain stretches out straight)."""

    center: F64
    radius: float
    joint: str


class RobotModel:
    """A URDF loaded into DART with a fixed base.

    Joints that are not actuated (non-revolute ones such as gripper fingers, and those listed in
    ``locked``) are welded at their zero position, so the skeleton's DOFs are exactly the
    actuated joints, in DOF order (``joint_names``).
    """

    def __init__(
        self,
        urdf_path: Path,
        package_dirs: Mapping[str, Path] | None = None,
        actuated: Sequence[str] | None = None,
        locked: Sequence[str] = (),
        xacro_args: Mapping[str, Any] | None = None,
        inertia_from_meshes: float | None = None,
    ):
        from rlfj.model.xacro import expand_xacro, is_xacro

        self.urdf_path = Path(urdf_path)
        self.package_dirs = {k: Path(v) for k, v in (package_dirs or {}).items()}
        if is_xacro(self.urdf_path):
            self.urdf_text = expand_xacro(self.urdf_path, xacro_args)
        else:
            self.urdf_text = self.urdf_path.read_text()
        #: links whose mass, centre of mass and inertia came from their geometry
        #: (``inertia_from_meshes``, a density in kg/m^3; :mod:`rlfj.model.mesh_inertia`)
        self.computed_inertia: list[Any] = []
        if inertia_from_meshes is not None:
            from rlfj.model.mesh_inertia import add_mesh_inertia

            self.urdf_text, self.computed_inertia = add_mesh_inertia(
                self.urdf_text, str(self.urdf_path), self.resolve_mesh, float(inertia_from_meshes)
            )
        self.info: UrdfInfo = read_urdf(self.urdf_path, self.urdf_text)
        joint_names = [j.name for j in self.info.joints]
        for key, names in (("robot.actuated", actuated or []), ("robot.locked", locked)):
            for name in names:
                if name not in joint_names:
                    raise ModelError(
                        f"{key}: unknown joint '{name}' in {self.urdf_path.name}"
                        f"{did_you_mean(name, joint_names)}",
                        key=key,
                    )
        if actuated is None:
            act = {
                j.name
                for j in self.info.joints
                if j.type in DEFAULT_ACTUATED and not is_gripper_joint(j.name)
            }
        else:
            act = set(actuated)
        act -= set(locked)
        for j in self.info.joints:
            if j.name in act and j.type not in ("revolute", "continuous", "prismatic"):
                raise ModelError(
                    f"{self.urdf_path}: joint '{j.name}' of type {j.type} cannot be a "
                    "flexible joint"
                )
        self.locked = tuple(
            j.name for j in self.info.joints if j.type in _MOVABLE and j.name not in act
        )
        self._check_moves_mass(act)
        self._mesh_files: dict[str, str] = {}  # mesh URI -> its file (resolve_mesh)
        self._check_meshes()
        self.skeleton = self._load(self._weld(self.locked))
        self.ndof = self.skeleton.getNumDofs()
        self.joint_names: tuple[str, ...] = tuple(
            self.skeleton.getDof(i).getName() for i in range(self.ndof)
        )
        self.link_names: tuple[str, ...] = tuple(
            self.skeleton.getBodyNode(i).getName() for i in range(self.skeleton.getNumBodyNodes())
        )
        self._prepare(self.skeleton)

    # -- loading ---------------------------------------------------------------------------

    def _check_moves_mass(self, actuated: set[str]) -> None:
        children: dict[str, list[str]] = {}
        for j in self.info.joints:
            children.setdefault(j.parent, []).append(j.child)

        def has_mass(link: str, seen: frozenset[str] = frozenset()) -> bool:
            if link in self.info.inertial_links:
                return True
            if link in seen:
                return False
            return any(has_mass(c, seen | {link}) for c in children.get(link, []))

        for j in self.info.joints:
            if j.name in actuated and not has_mass(j.child):
                raise ModelError(
                    f"{self.urdf_path}: joint '{j.name}' moves no mass (link '{j.child}' and the "
                    "links beyond it are massless frames: no <inertial>, or mass 0); give them "
                    "mass, compute it from their geometry (robot.inertia_from_meshes: {density: "
                    "KG_PER_M3}; rlfj init --inertia-from-meshes DENSITY) or lock the joint "
                    "(robot.locked)",
                    key="robot.urdf",
                )

    def _check_meshes(self) -> None:
        """Every mesh the URDF names must exist; ``package://`` URIs resolve through
        ``robot.packages`` and may not leave their package's directory."""
        for uri in self.info.mesh_uris:
            path = self.resolve_mesh(uri)
            if not path.is_file():
                raise ModelError(
                    f"{self.urdf_path}: mesh file '{uri}' not found (looked for {path})"
                )
            self._mesh_files[uri] = str(path)

    def resolve_mesh(self, uri: str) -> Path:
        """The file a URDF mesh URI names (:func:`rlfj.model.urdf.resolve_mesh_uri`)."""
        try:
            return resolve_mesh_uri(uri, self.urdf_path.parent, self.package_dirs)
        except ModelError as exc:
            raise ModelError(f"{self.urdf_path}: {exc}", key=exc.key) from None

    def _weld(self, locked: Sequence[str]) -> str:
        """The URDF as DART reads it: locked joints fixed, mass-0 ``<inertial>`` elements
        left out (DART warns at mass 0; the links become massless frames in
        :meth:`_prepare` as links without ``<inertial>`` do), and every mesh named by the file
        :meth:`resolve_mesh` found for it (DART's own resolver would not decode a ``file://``
        URI's percent-escapes): written from the one parse of the file."""
        massless = {
            link
            for link in self.info.links
            if link not in self.info.inertial_links and link in self.info.links_with_inertial
        }
        if not locked and not massless and not self._mesh_files:
            return self.urdf_text
        assert self.info.root is not None  # (read_urdf keeps the tree it parsed)
        return write_urdf(
            self.info.root,
            fixed_joints=set(locked),
            drop_inertial=massless,
            mesh_file=lambda uri: self._mesh_files.get(uri, uri),
        )

    def _load(self, text: str) -> dart.dynamics.Skeleton:
        loader = dart.utils.DartLoader()
        opts = loader.getOptions()
        opts.mDefaultRootJointType = dart.utils.DartLoaderRootJointType.FIXED
        loader.setOptions(opts)
        for name, directory in self.package_dirs.items():
            loader.addPackageDirectory(name, str(directory))
        uri = self.urdf_path.resolve().as_uri()
        skel = loader.parseSkeletonString(text, uri)
        if skel is None:
            raise ModelError(f"{self.urdf_path}: DART could not load this URDF")
        return skel

    def _prepare(self, skel: dart.dynamics.Skeleton) -> None:
        """Undo DART's defaults that differ from rlfj's model (see module docstring)."""
        for i in range(skel.getNumBodyNodes()):
            body = skel.getBodyNode(i)
            if body.getName() not in self.info.inertial_links:
                body.setMass(MASSLESS_MASS)
                body.setMomentOfInertia(MASSLESS_INERTIA, MASSLESS_INERTIA, MASSLESS_INERTIA)
        for i in range(skel.getNumJoints()):
            joint = skel.getJoint(i)
            joint.setLimitEnforcement(False)
            for k in range(joint.getNumDofs()):
                # the transmission (spring, damper) is rlfj's; the URDF's <dynamics> is ignored
                joint.setDampingCoefficient(k, 0.0)
                joint.setSpringStiffness(k, 0.0)
                joint.setCoulombFriction(k, 0.0)
        skel.setSelfCollisionCheck(False)
        # rlfj simulates no contact: DART's shapes (a description's collision meshes) only cost
        # the world's collision detection at every step; the recording draws the URDF itself
        for i in range(skel.getNumBodyNodes()):
            body = skel.getBodyNode(i)
            while body.getNumShapeNodes():  # (dartpy's call removes every other one per pass)
                body.removeAllShapeNodes()

    # -- queries ---------------------------------------------------------------------------

    def joint_index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise ModelError(
                f"unknown actuated joint '{name}'{did_you_mean(name, self.joint_names)}"
            ) from None

    def chain(self, link: str) -> list[str]:
        """The links from the root to ``link`` (both included), in the skeleton."""
        body = self.skeleton.getBodyNode(link)
        if body is None:
            raise ModelError(f"unknown link '{link}'{did_you_mean(link, self.link_names)}")
        out = []
        while body is not None:
            out.append(body.getName())
            body = body.getParentBodyNode()
        return out[::-1]

    def reach(self, link: str) -> Reach | None:
        """The sphere ``link``'s origin stays in (see :class:`Reach`), from the joint positions
        at the zero configuration; None when a prismatic joint or no actuated joint is on the
        chain."""
        scratch = self.skeleton.clone()
        scratch.setPositions(np.zeros(self.ndof))
        points: list[F64] = []
        first = ""
        for name in self.chain(link):
            body = scratch.getBodyNode(name)
            joint = body.getParentJoint()
            if joint.getNumDofs() == 0:
                continue
            if joint.getType() != "RevoluteJoint":
                return None
            # DART's URDF joints sit at the child body's origin
            tf = np.asarray(body.getWorldTransform().matrix()) @ np.asarray(
                joint.getTransformFromChildBodyNode().matrix()
            )
            points.append(tf[:3, 3].copy())
            first = first or joint.getName()
        if not points:
            return None
        points.append(np.asarray(scratch.getBodyNode(link).getWorldTransform().translation()))
        radius = float(
            sum(np.linalg.norm(b - a) for a, b in zip(points[:-1], points[1:], strict=True))
        )
        return Reach(points[0], radius, first)

    def kinematics_clone(self) -> Kinematics:
        """An independent kinematic model (its own skeleton copy), for controllers."""
        clone = self.skeleton.clone()
        return Kinematics(clone, own_state=True, origin_com=True)

    def nominal_dynamics(
        self, gravity: Sequence[float], mass_scale: float | Mapping[str, float] = 1.0
    ) -> Dynamics:
        """An independent dynamic model (its own skeleton copy) for model-based controllers, with
        link masses and inertias scaled by ``mass_scale`` (one factor, or link name -> factor)."""
        clone = self.skeleton.clone()
        scales = (
            {name: float(mass_scale) for name in self.info.inertial_links}
            if not isinstance(mass_scale, Mapping)
            else dict(mass_scale)
        )
        for name, k in scales.items():
            body = clone.getBodyNode(name)
            if body is None:
                raise ModelError(
                    f"controller.model.mass_scale: unknown link '{name}'"
                    f"{did_you_mean(name, self.link_names)}",
                    key="controller.model.mass_scale",
                )
            if name in self.info.inertial_links:
                body.setInertia(_scaled_inertia(body.getInertia(), k))
        return Dynamics(clone, gravity)

    def gravity_torques(self, q: F64, gravity: Sequence[float]) -> F64:
        """g(q): joint torques that hold the links still against gravity (on a scratch copy)."""
        world = dart.simulation.World()
        world.setGravity(np.asarray(gravity, dtype=float))
        clone = self.skeleton.clone()
        world.addSkeleton(clone)
        clone.setPositions(np.asarray(q, dtype=float))
        clone.setVelocities(np.zeros(self.ndof))
        return np.asarray(clone.getGravityForces(), dtype=float)


_MOVABLE = {"revolute", "continuous", "prismatic", "floating", "planar"}


def _scaled_inertia(inertia: dart.dynamics.Inertia, k: float) -> dart.dynamics.Inertia:
    """The same body with its mass and moment of inertia times k (centre of mass kept)."""
    return dart.dynamics.Inertia(
        inertia.getMass() * k,
        np.asarray(inertia.getLocalCOM()),
        np.asarray(inertia.getMoment()) * k,
    )
