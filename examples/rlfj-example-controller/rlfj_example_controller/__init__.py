"""An example rlfj controller plugin (see README.md next to this package).

``TaskPD`` is a task-space PD law applied through the Jacobian transpose, with damping of the
motor rate and a constant torque offset, on a flexible-joint arm:

    e = x_d - x,  e_dot = x_d_dot - J_a theta_dot
    u = f0 + J_a^T (Kp e + Kd e_dot) - Kv (phi_dot - theta_dot)

It uses only the kinematics in its context and the measurement (theta, theta_dot, phi, phi_dot):
no model. Without gravity it tracks a slow circle to about a millimetre; it is here to show
the plugin API, not to compete with the paper's controller.

It also shows the compiled-law protocol (:class:`rlfj.controllers.base.CompiledLaw`): every
array lives in one arena whose fields are declared once (:data:`ARENA`), the law is one numba
kernel (:func:`task_pd_law`) that ``update`` calls, and ``compiled_law()`` hands that kernel and
its arena to rlfj's compiled loop body, which then calls it in place at every control sample.
``update_reference`` is the same law in numpy, the reference of the kernel.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from rlfj._accel.arena import ArenaLayout, at
from rlfj._accel.jit import kernel
from rlfj.controllers.base import (
    Command,
    CompiledLaw,
    Controller,
    ControllerContext,
    Measurement,
    Reference,
)
from rlfj.loop.record import Group
from rlfj.model.kinematics_kernels import task_eval

__all__ = ["ARENA", "TaskPD", "TaskPDSpec", "task_pd_law"]

#: the law's state, declared once; the constants kp, kd, kv and f0 (n) follow the fields
ARENA = ArenaLayout(
    ("x", "v"),
    ("J", "m"),
    ("Jdot", "m"),
    ("x_dot", "v"),
    ("e", "v"),
    ("e_dot", "v"),
    ("frame_pos", 3),
    ("u", "v"),
    ("F_task", "v"),
)
_X, _J, _JD, _XD = (ARENA.coeffs(a) for a in ("x", "J", "Jdot", "x_dot"))
_E, _ED, _FP, _U, _F = (ARENA.coeffs(a) for a in ("e", "e_dot", "frame_pos", "u", "F_task"))
_P = ARENA.end_coeffs()


@kernel
def task_pd_law(ci, cf, ti, work, theta, theta_dot, phi, phi_dot, xd, t, a):  # pragma: no cover
    """The law on the arena ``a`` (:data:`ARENA`): x and J_a by rlfj's compiled kinematics
    at the measurement, then e, e_dot, F = Kp e + Kd e_dot and
    u = f0 + J_a^T F - Kv (phi_dot - theta_dot). Returns |cos pitch| (task_eval's)."""
    n = theta.shape[0]
    nn = n * n
    ox, oJ, oJd, oxd, ofp = at(_X, n), at(_J, n), at(_JD, n), at(_XD, n), at(_FP, n)
    oe, oed, ou, oF, P = at(_E, n), at(_ED, n), at(_U, n), at(_F, n), at(_P, n)
    c = task_eval(
        ci, cf, ti, work, theta, theta_dot, False,
        a[ox : ox + n],
        a[oJ : oJ + nn].reshape((n, n)),
        a[oJd : oJd + nn].reshape((n, n)),
        a[ofp : ofp + 3],
    )  # fmt: skip
    kp, kd, kv = a[P], a[P + 1], a[P + 2]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += a[oJ + i * n + j] * theta_dot[j]
        a[oxd + i] = acc
        a[oe + i] = xd[0, i] - a[ox + i]
        a[oed + i] = xd[1, i] - acc
        a[oF + i] = kp * a[oe + i] + kd * a[oed + i]
    for j in range(n):
        acc = 0.0
        for i in range(n):
            acc += a[oJ + i * n + j] * a[oF + i]
        a[ou + j] = a[P + 3 + j] + acc - kv * (phi_dot[j] - theta_dot[j])
    return c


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
        self._arena = np.zeros(ARENA.size(n) + 3 + n)  # the fields, then kp, kd, kv, f0
        v = ARENA.views(self._arena, n)
        self.x, self.J, self.Jdot, self.x_dot = v["x"], v["J"], v["Jdot"], v["x_dot"]
        self.e, self.e_dot, self.frame_pos = v["e"], v["e_dot"], v["frame_pos"]
        self.u, self.F = v["u"], v["F_task"]
        self._consts = self._arena[ARENA.size(n) :]
        # diagnostics are logged every sample: keep arrays and fill them in place
        self._cmd = Command(self.u, {"F_task": self.F})
        # the task signals at the measurement, which the loop records when that is the truth
        self.task_signals = (self.x, self.J, self.x_dot, self.e, self.e_dot, self.frame_pos)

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
        self._arena[:] = 0.0
        self._consts[:3] = (self.kp, self.kd, self.kv)
        self._consts[3:] = self.f0

    def compiled_law(self) -> CompiledLaw | None:
        """The kernel and its arena, for rlfj's compiled loop body (None without compiled
        kinematics: then the loop calls :meth:`update`)."""
        if not self.context.task.compiled:
            return None
        return CompiledLaw(
            kernel=task_pd_law,
            arena=self._arena,
            layout=ARENA,
            groups={"F_task": "F_task"},
            mirrors=TaskPD.update,
            task_signals=True,
        )

    def update(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        task = self.context.task
        if not task.compiled:
            return self.update_reference(t, measurement, reference)
        theta, theta_dot, phi, phi_dot = measurement
        ci, cf, ti, work = task.kernel_args
        task_pd_law(
            ci, cf, ti, work, theta, theta_dot, phi, phi_dot, reference.derivs, t, self._arena
        )
        return self._cmd

    def update_reference(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        """The law in numpy with rlfj's DART kinematics (the reference of the kernel)."""
        theta, theta_dot, phi, phi_dot = measurement
        xd = reference.derivs
        task = self.context.task
        task.kin.set_state(theta, theta_dot)
        task.evaluate(self.x, self.J)
        self.frame_pos[:] = task.frame_position
        np.dot(self.J, theta_dot, out=self.x_dot)
        np.subtract(xd[0], self.x, out=self.e)
        np.subtract(xd[1], self.x_dot, out=self.e_dot)
        np.multiply(self.kp, self.e, out=self.F)
        self.F += self.kd * self.e_dot
        u = self.u
        np.dot(self.J.T, self.F, out=u)
        u -= self.kv * (phi_dot - theta_dot)
        u += self.f0
        return self._cmd
