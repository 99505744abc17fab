"""The rigid-link, flexible-joint plant: DART links, rlfj rotors, spring-damper coupling.

Spong's reduced model (the paper's eq. (3) is a scaled form of it):

    links   M(theta) theta_dd + C(theta, theta_d) theta_d + g(theta) = tau_J     (DART)
    joints  tau_J = K (phi - theta) + D (phi_d - theta_d)
    rotors  B phi_dd + tau_J = u                                              (rlfj)

Both halves use the same fixed step and the same semi-implicit Euler scheme as DART
(v <- v + dt a; q <- q + dt v), with tau_J evaluated at the start of the step.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import dartpy as dart
import numpy as np
from numpy.typing import NDArray

from rlfj._accel.jit import kernel
from rlfj.model.native import NativeLinks, link_step, native_links
from rlfj.model.robot import Kinematics, RobotModel

F64 = NDArray[np.float64]

#: the rows of :attr:`FlexibleJointPlant.state`: the state, then the parameters of the step
STATE_ROWS = ("theta", "theta_dot", "phi", "phi_dot", "tau_J", "K", "D", "dt_over_B")
#: the rows of :attr:`FlexibleJointPlant.external`: the fault terms of the step, and the link
#: force of the next step (tau_J + tau_ext_link)
EXTERNAL_ROWS = ("tau_ext_link", "tau_ext_motor", "motor_viscous", "motor_coulomb", "force")


def _nothing() -> None:
    """Nothing (the hand-back of a stepper that steps the plant's own skeleton)."""


@dataclass(frozen=True)
class LinkStepper:
    """DART's calls of one step of the links, bound once, for a loop that makes them itself:
    ``set_forces(f); forward_dynamics(); integrate_velocities(dt); integrate_positions(dt)``,
    then ``positions()``, ``velocities()`` hold the new link state. ``bare``: the world's step
    is done without the world (:meth:`FlexibleJointPlant.unconstrained_link_step`); otherwise
    ``forward_dynamics`` is ``World::step`` and the integrators do nothing. ``native``: the
    same calls for compiled code (:func:`rlfj.model.native.link_step`), None when they cannot
    be made natively here."""

    set_forces: Callable[[F64], None]
    forward_dynamics: Callable[[], None]
    integrate_velocities: Callable[[float], None]
    integrate_positions: Callable[[float], None]
    positions: Callable[[], F64]
    velocities: Callable[[], F64]
    bare: bool
    native: NativeLinks | None = None
    #: the skeleton these calls step (the plant's, or its copy without the welded base)
    skeleton: Any = None
    #: the plant's skeleton given the state of the one stepped (call it before anything else
    #: reads or changes the plant's skeleton, and when the loop is done)
    hand_back: Callable[[], None] = _nothing


def _pass(dt: float) -> None:
    """Nothing (stands in for DART's integrators when World::step does the whole step)."""


class FlexibleJointPlant:
    """The simulated arm. ``theta``, ``theta_dot``, ``phi``, ``phi_dot``, ``tau_J`` are arrays
    updated in place every :meth:`step` (read them, don't keep copies of the objects' values)."""

    def __init__(
        self,
        model: RobotModel,
        stiffness: Sequence[float],
        damping: Sequence[float],
        rotor_inertia: Sequence[float],
        gravity: Sequence[float],
        dt: float,
    ):
        n = model.ndof
        self.model = model
        self.n = n
        self.dt = float(dt)
        # the state rows (theta, theta_dot, phi, phi_dot, tau_J) and the parameter rows
        # (K, D, dt/B) live in one array, so the compiled step takes few arguments
        self._state = np.zeros((8, n))
        self.K, self.D, self._inv_B_dt = self._state[5:]
        self.K[:] = np.asarray(stiffness, dtype=float).reshape(n)
        self.D[:] = np.asarray(damping, dtype=float).reshape(n)
        self.B = np.asarray(rotor_inertia, dtype=float).reshape(n).copy()
        self._inv_B_dt[:] = self.dt / self.B
        self.gravity = np.asarray(gravity, dtype=float)
        self.world = dart.simulation.World()
        self.world.setGravity(self.gravity)
        self.world.setTimeStep(self.dt)
        self.skeleton = model.skeleton
        self.world.addSkeleton(self.skeleton)
        self.kinematics = Kinematics(self.skeleton, own_state=False)
        self.theta, self.theta_dot, self.phi, self.phi_dot, self.tau_J = self._state[:5]
        self.steps = 0
        # fault terms (EXTERNAL_ROWS), used only by the step enable_external_torques() selects
        self._external = np.zeros((5, n))
        self.tau_ext_link, self.tau_ext_motor, self.motor_viscous, self.motor_coulomb = (
            self._external[:4]
        )
        self.has_external = False
        self._inertia0: dict[int, tuple[float, F64, F64]] = {}
        # bound methods looked up once: the step is the hot path
        self._skel_set_forces = self.skeleton.setForces
        self._skel_positions = self.skeleton.getPositions
        self._skel_velocities = self.skeleton.getVelocities
        self._world_step = self.world.step
        # World::step called natively from the compiled step (None: through dartpy)
        self._native: NativeLinks | None = None
        self._native_asked = False
        self._pos, self._vel = np.zeros(n), np.zeros(n)

    def reset(
        self,
        theta: F64,
        theta_dot: F64 | None = None,
        phi: F64 | None = None,
        phi_dot: F64 | None = None,
    ) -> None:
        """Set the state. Default: at rest, with phi = theta + K^-1 g(theta)."""
        n = self.n
        th = np.asarray(theta, dtype=float).reshape(n)
        thd = np.zeros(n) if theta_dot is None else np.asarray(theta_dot, dtype=float)
        self.skeleton.setPositions(th)
        self.skeleton.setVelocities(thd)
        if phi is None:
            phi = th + self.gravity_torques() / self.K
        self.theta[:] = th
        self.theta_dot[:] = thd
        self.phi[:] = phi
        self.phi_dot[:] = 0.0 if phi_dot is None else phi_dot
        self._update_tau()
        self.steps = 0

    @property
    def state(self) -> F64:
        """The (8, n) array :meth:`step` works on, rows :data:`STATE_ROWS` (the named arrays
        ``theta`` ... ``tau_J``, ``K``, ``D`` are views of it): what a compiled loop body reads
        and writes in place of :meth:`step` (see :meth:`link_stepper`)."""
        return self._state

    @property
    def external(self) -> F64:
        """The (5, n) fault terms of the step, rows :data:`EXTERNAL_ROWS` (``tau_ext_link``, ...
        are views of it); used when :attr:`has_external` (:meth:`enable_external_torques`)."""
        return self._external

    def link_stepper(self) -> LinkStepper:
        """DART's calls of one link step for a loop that makes them itself, then runs
        :func:`plant_kernel` (or :func:`plant_kernel_external` with :attr:`has_external`) on
        :attr:`state`: the same step as :meth:`step`, bit for bit. Ask again after anything
        that may add a constraint (link friction): the unconstrained step is used while it
        holds. That step is made on a copy of the skeleton without its base when the base is
        welded to the world at the origin (:func:`without_welded_base`: the same state, bit
        for bit, for less work); ``hand_back()`` then gives the plant's skeleton the copy's
        state."""
        skel = self.skeleton
        bare = self.unconstrained_link_step()
        if bare is None:
            return LinkStepper(
                skel.setForces,
                self._world_step,
                _pass,
                _pass,
                skel.getPositions,
                skel.getVelocities,
                False,
                native_links(skel, self.world, False),
                skel,
            )
        stepped, world, hand_back = skel, self.world, _nothing
        twin = without_welded_base(skel)
        if twin is not None:
            stepped, hand_back = twin, functools.partial(_copy_link_state, twin, skel)
            world = dart.simulation.World()  # (for the native calls' checks; never stepped)
            world.setGravity(self.gravity)
            world.setTimeStep(self.dt)
            world.addSkeleton(twin)
        return LinkStepper(
            stepped.setForces,
            stepped.computeForwardDynamics,
            stepped.integrateVelocities,
            stepped.integratePositions,
            stepped.getPositions,
            stepped.getVelocities,
            True,
            native_links(stepped, world, True),
            stepped,
            hand_back,
        )

    @property
    def time(self) -> float:
        """Simulated time [s] (steps x dt)."""
        return self.steps * self.dt

    def gravity_torques(self) -> F64:
        """g(theta) at the current link angles."""
        return np.asarray(self.skeleton.getGravityForces(), dtype=float)

    def mass_matrix(self) -> F64:
        return np.asarray(self.skeleton.getMassMatrix(), dtype=float)

    def link_torques(self, theta: F64, theta_dot: F64, theta_ddot: F64) -> F64:
        """tau_J = M(theta) theta_dd + C(theta, theta_d) theta_d + g(theta): the joint torques
        that give the links this motion (DART's inverse model); the skeleton's state is
        restored after."""
        skel = self.skeleton
        q0, v0 = skel.getPositions(), skel.getVelocities()
        skel.setPositions(np.asarray(theta, dtype=float))
        skel.setVelocities(np.asarray(theta_dot, dtype=float))
        tau = np.asarray(skel.getMassMatrix(), dtype=float) @ np.asarray(theta_ddot, dtype=float)
        tau = tau + np.asarray(skel.getCoriolisAndGravityForces(), dtype=float)
        skel.setPositions(q0)
        skel.setVelocities(v0)
        return tau

    def link_dynamics_jacobian(
        self, theta: F64, theta_dot: F64, tau: F64, rel_step: float = 1e-6
    ) -> tuple[F64, F64, F64]:
        """The links' forward dynamics theta_dd = M(theta)^-1 (tau - C(theta, theta_d) theta_d
        - g(theta)) linearised at (theta, theta_d, tau): (d theta_dd / d theta,
        d theta_dd / d theta_d, M(theta)^-1). The first two by central differences of DART's
        own forward dynamics (so gravity's gradient, the Coriolis terms and dM/dtheta are all
        in them), the last from DART's mass matrix. The skeleton's state is restored after."""
        skel = self.skeleton
        n = self.n
        q0, v0, f0 = skel.getPositions(), skel.getVelocities(), skel.getForces()
        th = np.asarray(theta, dtype=float)
        thd = np.asarray(theta_dot, dtype=float)
        skel.setForces(np.asarray(tau, dtype=float))

        def accel(q: F64, v: F64) -> F64:
            skel.setPositions(q)
            skel.setVelocities(v)
            skel.computeForwardDynamics()
            return np.asarray(skel.getAccelerations(), dtype=float)

        d_q = np.zeros((n, n))
        d_v = np.zeros((n, n))
        for k in range(n):
            h = rel_step * max(1.0, abs(th[k]))
            e = np.zeros(n)
            e[k] = h
            d_q[:, k] = (accel(th + e, thd) - accel(th - e, thd)) / (2 * h)
            h = rel_step * max(1.0, abs(thd[k]))
            e[k] = h
            d_v[:, k] = (accel(th, thd + e) - accel(th, thd - e)) / (2 * h)
        skel.setPositions(th)
        m_inv = np.linalg.inv(np.asarray(skel.getMassMatrix(), dtype=float))
        skel.setPositions(q0)
        skel.setVelocities(v0)
        skel.setForces(f0)
        return d_q, d_v, m_inv

    def _update_tau(self) -> None:
        tau = self.tau_J
        np.subtract(self.phi, self.theta, out=tau)
        tau *= self.K
        if self.D.any():
            tau += self.D * (self.phi_dot - self.theta_dot)

    def step(self, u: F64) -> None:
        """Advance one physics step under motor torque ``u`` (held over the step).

        DART moves the links under tau_J from the start of the step; the rotor update and the
        coupling then run in one compiled kernel (:func:`plant_kernel`), which still sees that
        tau_J. With DART's calls made natively (:func:`rlfj.model.native.link_step`, the whole
        ``World::step``), the step is one compiled call. :meth:`step_reference` is the same step
        in plain numpy."""
        nl = self._native if self._native_asked else self._ask_native()
        if nl is not None:
            plant_step_native(
                nl.fns, nl.skeleton, nl.world, nl.dofs, u, self._state, self._pos, self._vel,
                self.dt,
            )  # fmt: skip
        else:
            self._skel_set_forces(self.tau_J)
            self._world_step()
            plant_kernel(self._skel_positions(), self._skel_velocities(), u, self._state, self.dt)
        self.steps += 1

    def _ask_native(self) -> NativeLinks | None:
        """The native ``World::step`` of this plant (once; None when it cannot be made)."""
        self._native = native_links(self.skeleton, self.world, False)
        self._native_asked = True
        return self._native

    def unconstrained_link_step(
        self,
    ) -> tuple[Callable[[], None], Callable[[float], None], Callable[[float], None]] | None:
        """DART's own step of the links without the world around it, for a loop that calls it
        inline: ``forward_dynamics(); integrate_velocities(dt); integrate_positions(dt)`` is what
        ``World::step`` does for this skeleton when its constraint solver has nothing to do,
        and gives the same state bit for bit (the tests check it). That holds here when no
        joint enforces limits (rlfj turns them off), none has Coulomb friction or an actuator
        other than a force (mimic, servo, ...), no shapes collide and no constraint was added;
        otherwise None (use :meth:`step`)."""
        skel = self.skeleton
        for i in range(skel.getNumJoints()):
            joint = skel.getJoint(i)
            if (
                joint.areLimitsEnforced()
                or joint.getNumDofs()
                and any(
                    joint.getActuatorTypeForDof(k) != dart.dynamics.ActuatorType.FORCE
                    or joint.getCoulombFriction(k) != 0.0
                    for k in range(joint.getNumDofs())
                )
            ):
                return None
        solver = self.world.getConstraintSolver()
        if solver.getNumConstraints() or solver.getCollisionGroup().getNumShapeFrames():
            return None
        return skel.computeForwardDynamics, skel.integrateVelocities, skel.integratePositions

    def step_reference(self, u: F64) -> None:
        """:meth:`step` in plain numpy (the reference the tests compare the kernels with)."""
        tau = self.tau_J
        self._skel_set_forces(tau)
        # rotors: B phi_dd = u - tau_J
        self.phi_dot += (u - tau) * self._inv_B_dt
        self.phi += self.dt * self.phi_dot
        self._world_step()
        self.theta[:] = self._skel_positions()
        self.theta_dot[:] = self._skel_velocities()
        self._update_tau()
        self.steps += 1

    # -- faults act on the model itself ------------------------------------------------------

    def set_stiffness(self, joint: int, value: float) -> None:
        self.K[joint] = value
        self._update_tau()

    def set_damping(self, joint: int, value: float) -> None:
        self.D[joint] = value
        self._update_tau()

    def enable_external_torques(self) -> None:
        """Switch :meth:`step` to the variant with the fault terms (call once, before the loop).

        ``tau_ext_link`` is added to the joint force DART applies to the links and
        ``tau_ext_motor`` to the rotor equation; the rotors get viscous and Coulomb friction
        ``motor_viscous``, ``motor_coulomb`` (all per joint, updated in place by the caller):

            M theta_dd + C theta_d + g = tau_J + tau_ext_link
            B phi_dd + tau_J = u + tau_ext_motor - c_v phi_d - c_c sign(phi_d)

        Both frictions are integrated implicitly (backward Euler), so a rotor sticks when the
        Coulomb term can hold it and a large viscous term stays stable. A plant without faults
        keeps the plain :meth:`step`.
        """
        self.has_external = True
        self.step = self._step_external  # type: ignore[method-assign]
        ext = self._external
        np.add(self.tau_J, ext[0], out=ext[4])

    def _step_external(self, u: F64) -> None:
        """:meth:`step` with the fault terms: :func:`plant_kernel_external` after DART's step
        under tau_J + tau_ext_link (the ``force`` row, formed by the kernel for the next step)."""
        ext = self._external
        np.add(self.tau_J, ext[0], out=ext[4])  # the disturbance may have changed since
        nl = self._native if self._native_asked else self._ask_native()
        if nl is not None:
            plant_step_native_external(
                nl.fns, nl.skeleton, nl.world, nl.dofs, u, self._state, ext, self._pos,
                self._vel, self.dt,
            )  # fmt: skip
        else:
            self._skel_set_forces(ext[4])
            self._world_step()
            plant_kernel_external(
                self._skel_positions(), self._skel_velocities(), u, self._state, ext, self.dt
            )
        self.steps += 1

    def set_link_friction(self, joint: int, viscous: float, coulomb: float) -> None:
        """Viscous and Coulomb friction of a link joint, handled by DART's own joint model."""
        dof = self.skeleton.getDof(joint)
        dof.setDampingCoefficient(float(viscous))
        dof.setCoulombFriction(float(coulomb))

    def link_index(self, name: str) -> int:
        """Index of a DART body (link) by URDF name; a ModelError names the valid ones."""
        return self.kinematics.body_index(name)

    def set_point_masses(self, link: int, masses: Sequence[tuple[float, Sequence[float]]]) -> None:
        """Make a link's body its URDF inertia plus point masses ``(mass [kg], com [m])`` given in
        the link frame (an empty list restores the URDF inertia).

        Combined: m = m0 + sum m_i, c = (m0 c0 + sum m_i p_i) / m, and about c
        I = I0 + m0 S(c0 - c) + sum m_i S(p_i - c), S(r) = |r|^2 1 - r r^T (parallel axes).
        """
        body = self.skeleton.getBodyNode(link)
        if link not in self._inertia0:
            inertia = body.getInertia()
            self._inertia0[link] = (
                float(inertia.getMass()),
                np.asarray(inertia.getLocalCOM(), dtype=float).copy(),
                np.asarray(inertia.getMoment(), dtype=float).copy(),
            )
        m0, c0, I0 = self._inertia0[link]
        parts = [(m0, c0)] + [(float(m), np.asarray(p, dtype=float)) for m, p in masses]
        m = sum(mi for mi, _ in parts)
        c = sum(mi * pi for mi, pi in parts) / m
        moment = I0.copy()
        for mi, pi in parts:
            r = pi - c
            moment += mi * (float(r @ r) * np.eye(3) - np.outer(r, r))
        body.setInertia(dart.dynamics.Inertia(m, c, moment))


def without_welded_base(skeleton: Any) -> Any:
    """A copy of ``skeleton`` (its state too) without its root body, when that body is welded
    to the world at the origin; else None.

    Such a base adds a body to DART's recursions and nothing to the motion: its transform is
    the identity and its velocity and acceleration are zero, so its children, each made a
    root with the same joint, move bit for bit as before (the products with the identity and
    the zeros are exact; the tests check it on every arm of the corpus)."""
    if skeleton.getNumTrees() != 1 or skeleton.getNumBodyNodes() < 2:
        return None
    root = skeleton.getRootBodyNode(0)
    joint = root.getParentJoint()
    eye = np.eye(4)
    if (
        joint.getType() != "WeldJoint"
        or not np.array_equal(joint.getTransformFromParentBodyNode().matrix(), eye)
        or not np.array_equal(joint.getTransformFromChildBodyNode().matrix(), eye)
    ):
        return None
    twin = skeleton.clone()
    base = twin.getRootBodyNode(0)
    for child in [base.getChildBodyNode(i) for i in range(base.getNumChildBodyNodes())]:
        if not child.moveTo(None):  # (each a root of its own, with its joint)
            return None
    base.remove()
    names = [skeleton.getDof(i).getName() for i in range(skeleton.getNumDofs())]
    if [twin.getDof(i).getName() for i in range(twin.getNumDofs())] != names:
        return None
    return twin


def _copy_link_state(source: Any, target: Any) -> None:
    """``target`` given ``source``'s positions, velocities, accelerations and forces."""
    target.setPositions(source.getPositions())
    target.setVelocities(source.getVelocities())
    target.setAccelerations(source.getAccelerations())
    target.setForces(source.getForces())


@kernel
def plant_kernel(pos, vel, u, state, dt):  # pragma: no cover - compiled
    """The rotors and the coupling of one step, after DART has moved the links (in place).

    Rotors (semi-implicit Euler of B phi_dd = u - tau_J, tau_J from the start of the step),
    then DART's new link state is copied and tau_J = K (phi - theta) + D (phi_d - theta_d)
    formed for the next step. ``state`` rows: theta, theta_dot, phi, phi_dot, tau_J, then the
    parameters K, D, dt/B."""
    for i in range(pos.shape[0]):
        phi_dot = state[3, i] + (u[i] - state[4, i]) * state[7, i]
        phi = state[2, i] + dt * phi_dot
        state[0, i] = pos[i]
        state[1, i] = vel[i]
        state[2, i] = phi
        state[3, i] = phi_dot
        state[4, i] = state[5, i] * (phi - pos[i]) + state[6, i] * (phi_dot - vel[i])


_plant_kernel = plant_kernel  # the name the tests and benchmarks know


@kernel
def plant_kernel_external(pos, vel, u, state, ext, dt):  # pragma: no cover - compiled
    """:func:`plant_kernel` with the fault terms ``ext`` (rows :data:`EXTERNAL_ROWS`): the
    rotor equation B phi_dd + tau_J = u + tau_ext_motor - c_v phi_d - c_c sign(phi_d), both
    frictions backward Euler (a rotor sticks when the Coulomb term can hold it), then the
    coupling, and the link force tau_J + tau_ext_link of the next step into ``ext[4]``."""
    for i in range(pos.shape[0]):
        a = state[7, i]
        den = 1.0 + ext[2, i] * a
        v = (state[3, i] + ((u[i] + ext[1, i]) - state[4, i]) * a) / den
        c = ext[3, i] * a
        if c != 0.0:
            m = abs(v) - c / den
            if m < 0.0:
                m = 0.0
            v = (1.0 if v > 0.0 else -1.0 if v < 0.0 else 0.0 if v == 0.0 else v) * m
        phi = state[2, i] + dt * v
        state[0, i] = pos[i]
        state[1, i] = vel[i]
        state[2, i] = phi
        state[3, i] = v
        tau = state[5, i] * (phi - pos[i]) + state[6, i] * (v - vel[i])
        state[4, i] = tau
        ext[4, i] = tau + ext[0, i]


@kernel
def plant_step_native(fns, skel, world, dofs, u, state, pos, vel, dt):  # pragma: no cover
    """:meth:`FlexibleJointPlant.step` in one compiled call: ``World::step`` under tau_J, DART's
    calls made natively (``fns`` ... ``dofs`` of :class:`rlfj.model.native.NativeLinks`; the new
    link state into ``pos``, ``vel``), then :func:`plant_kernel`."""
    # World::step, not the bare link step: a fault may add a constraint at any time (the
    # flag computed, not a literal: numba would compile link_step again for a literal)
    link_step(fns, skel, world, dofs, dofs.size < 0, state[4], pos, vel, dt)
    plant_kernel(pos, vel, u, state, dt)


@kernel
def plant_step_native_external(fns, skel, world, dofs, u, state, ext, pos, vel, dt):  # noqa
    """:func:`plant_step_native` with the fault terms: DART's step under ``ext[4]`` (tau_J +
    tau_ext_link), then :func:`plant_kernel_external`."""
    link_step(fns, skel, world, dofs, dofs.size < 0, ext[4], pos, vel, dt)
    plant_kernel_external(pos, vel, u, state, ext, dt)
