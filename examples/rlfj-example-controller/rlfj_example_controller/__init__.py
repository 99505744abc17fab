"""An example rlfj controller plugin (see README.md next to this package).

``TaskPD`` is a task-space PD law applied through the Jacobian transpose, with damping of the
motor rate and a constant torque offset, on a flexible-joint arm:

    e = x_d - x,  e_dot = x_d_dot - J_a theta_dot
    u = f0 + J_a^T (Kp e + Kd e_dot) - Kv (phi_dot - theta_dot)

It uses only the kinematics in its context and the measurement (theta, theta_dot, phi, phi_dot):
no model. Without gravity it tracks a slow circle to about a millimetre; it is here to show
the plugin API, not to compete with the paper's controller.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from rlfj.controllers.base import (
    Command,
    Controller,
    ControllerContext,
    Measurement,
    Reference,
)
from rlfj.record import Group

__all__ = ["TaskPD", "TaskPDSpec"]


class TaskPDSpec(BaseModel):
    """The scenario's ``controller`` section for ``type: task_pd``."""

    model_config = ConfigDict(extra="forbid")
    type: str
    rate: float = Field(gt=0)
    model: Any = None
    kp: float = Field(gt=0, description="task-space stiffness [N/m]")
    kd: float = Field(ge=0, description="task-space damping [N s/m]")
    kv: float = Field(default=0.0, ge=0, description="damping of the deflection rate [N m s/rad]")
    f0: float | list[float] = 0.0


class TaskPD(Controller):
    #: the plugin's own keys are validated with this model when the run is built
    Spec = TaskPDSpec

    def __init__(self, context: ControllerContext):
        super().__init__(context)
        n = self.n
        self.x = np.zeros(n)
        self.J = np.zeros((n, n))
        self.e = np.zeros(n)
        self.u = np.zeros(n)
        self.F = np.zeros(n)
        # diagnostics are logged every sample: keep arrays and fill them in place
        self._cmd = Command(self.u, {"F_task": self.F})

    def diagnostic_groups(self) -> list[Group]:
        return [Group("F_task", self.context.coordinates, "N", "task-space force Kp e + Kd e_dot")]

    @classmethod
    def example_config(cls) -> dict[str, Any]:
        return {"type": "task_pd", "rate": 1000.0, "kp": 100.0, "kd": 10.0, "kv": 5.0}

    def reset(self, spec: Any, rng: np.random.Generator) -> None:
        p = self.params(spec)  # validated TaskPDSpec
        self.kp, self.kd, self.kv = p.kp, p.kd, p.kv
        f0 = np.asarray(p.f0, dtype=float)
        self.f0 = np.full(self.n, float(f0)) if f0.ndim == 0 else f0
        self.u[...] = 0.0

    def update(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        theta, theta_dot, phi, phi_dot = measurement
        xd = reference.derivs
        task = self.context.task
        task.kin.set_state(theta, theta_dot)
        task.evaluate(self.x, self.J)
        np.subtract(xd[0], self.x, out=self.e)
        e_dot = xd[1] - self.J @ theta_dot
        np.multiply(self.kp, self.e, out=self.F)
        self.F += self.kd * e_dot
        u = self.u
        np.dot(self.J.T, self.F, out=u)
        u -= self.kv * (phi_dot - theta_dot)
        u += self.f0
        return self._cmd
