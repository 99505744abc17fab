"""The rigid-link, flexible-joint plant: DART links, rlfj rotors, spring-damper coupling.

Spong's reduced model (the paper's eq. (3) is a scaled form of it):

    links   M(theta) theta_dd + C(theta, theta_d) theta_d + g(theta) = tau_J     (DART)
    joints  tau_J = K (phi - theta) + D (phi_d - theta_d)
    rotors  B phi_dd + tau_J = u                                              (rlfj)

Both halves use the same fixed step and the same semi-implicit Euler scheme as DART
(v <- v + dt a; q <- q + dt v), with tau_J evaluated at the start of the step.
"""

from __future__ import annotations

from collections.abc import Sequence

import dartpy as dart
import numpy as np
from numpy.typing import NDArray

from rlfj.robot.model import Kinematics, RobotModel

F64 = NDArray[np.float64]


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
        self.K = np.asarray(stiffness, dtype=float).reshape(n).copy()
        self.D = np.asarray(damping, dtype=float).reshape(n).copy()
        self.B = np.asarray(rotor_inertia, dtype=float).reshape(n).copy()
        self.gravity = np.asarray(gravity, dtype=float)
        self.world = dart.simulation.World()
        self.world.setGravity(self.gravity)
        self.world.setTimeStep(self.dt)
        self.skeleton = model.skeleton
        self.world.addSkeleton(self.skeleton)
        self.kinematics = Kinematics(self.skeleton, own_state=False)
        self.theta = np.zeros(n)
        self.theta_dot = np.zeros(n)
        self.phi = np.zeros(n)
        self.phi_dot = np.zeros(n)
        self.tau_J = np.zeros(n)
        self.time = 0.0
        self.steps = 0
        self._inv_B_dt = self.dt / self.B
        # bound methods looked up once: the step is the hot path
        self._skel_set_forces = self.skeleton.setForces
        self._skel_positions = self.skeleton.getPositions
        self._skel_velocities = self.skeleton.getVelocities
        self._world_step = self.world.step

    def reset(self, theta: F64, theta_dot: F64 | None = None, phi: F64 | None = None,
              phi_dot: F64 | None = None) -> None:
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
        self.time = 0.0
        self.steps = 0

    def gravity_torques(self) -> F64:
        """g(theta) at the current link angles."""
        return np.asarray(self.skeleton.getGravityForces(), dtype=float)

    def mass_matrix(self) -> F64:
        return np.asarray(self.skeleton.getMassMatrix(), dtype=float)

    def _update_tau(self) -> None:
        tau = self.tau_J
        np.subtract(self.phi, self.theta, out=tau)
        tau *= self.K
        if self.D.any():
            tau += self.D * (self.phi_dot - self.theta_dot)

    def step(self, u: F64) -> None:
        """Advance one physics step under motor torque ``u`` (held over the step)."""
        tau = self.tau_J  # tau_J at the start of the step (kept current by the previous step)
        self._skel_set_forces(tau)
        # rotors: B phi_dd = u - tau_J
        self.phi_dot += (u - tau) * self._inv_B_dt
        self.phi += self.dt * self.phi_dot
        self._world_step()
        self.theta[:] = self._skel_positions()
        self.theta_dot[:] = self._skel_velocities()
        self._update_tau()
        self.steps += 1
        self.time = self.steps * self.dt

    # -- faults act on the model itself ------------------------------------------------------

    def set_stiffness(self, joint: int, value: float) -> None:
        self.K[joint] = value
        self._update_tau()

    def set_damping(self, joint: int, value: float) -> None:
        self.D[joint] = value
        self._update_tau()
