"""Faults: what real robots do to a controller, injected on a schedule and logged as events.

A scenario's ``faults:`` list becomes one :class:`FaultSet`. Each fault is active for
``at <= t < until`` and acts on one of three places in the loop:

* the **plant** -- ``payload`` (a point mass on a DART body), ``stiffness`` (K and D of the
  transmission), ``torque_disturbance`` (an external torque on the link or motor side) and
  ``friction`` (motor side: implicit rotor friction; link side: DART's joint friction). These
  change the simulated model itself, never the controller's copy of the kinematics;
* the **measurement** the controller sees -- ``sensor_bias``, ``sensor_noise``, ``quantization``
  and ``dropout`` corrupt copies of theta, theta_dot, phi, phi_dot; the plant's arrays stay true;
* the **command** -- ``delay`` (the plant gets the command of ``samples`` control periods
  earlier) and ``actuator_saturation`` (|u| <= max_abs, |du/dt| <= max_rate) act on u between
  the controller and the plant.

Timing is quantized to control samples: a fault starts at the first control sample with
t >= at and ends at the first with t >= until; disturbances are evaluated at control samples and
held over the control period, like the command. Every start and end is an :class:`Event`
(``fault_start`` / ``fault_end``) handed to the sinks.

Randomness: fault ``i`` draws from ``np.random.default_rng([seed, i])``, its own stream, so adding
or changing another fault never changes its noise; the same scenario and seed give identical runs.

The loop pays nothing for faults a scenario does not have: :meth:`FaultSet.bind` returns the
controller's own ``update`` and the plant's arrays when the set is empty, and otherwise a
control function that runs only the hooks of the faults present.

The compiled loop body (:mod:`rlfj.loop.compiled`) runs the same faults: every float of their
state lives in one array (:attr:`FaultSet.blob`) the kernel works on a copy of, with an op
per measurement or command fault (:meth:`FaultSet.program`); the starts and ends are fired
here (:meth:`FaultSet.fire_edges`, at the sample :meth:`FaultSet.next_edge_sample` finds), and
the disturbance torques and noise draws of a batch come from the faults' own functions and
streams (:meth:`FaultSet.fill`), so both bodies see the same numbers.
"""

from __future__ import annotations

import math
from abc import ABC
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from rlfj.controllers.base import Command, Measurement, Reference
from rlfj.errors import ModelError, did_you_mean
from rlfj.loop.record import Event, Group
from rlfj.model.plant import FlexibleJointPlant

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

SIGNALS = ("theta", "theta_dot", "phi", "phi_dot")  # Measurement field order
MEASURED_GROUPS = tuple(f"{s}_meas" for s in SIGNALS)
_NOISE_BLOCK = 8192  # rows of normal draws generated at a time (per fault), one per control sample

Control = Callable[[float, Measurement, Reference], Command]
Emit = Callable[[Event], None]


class FaultError(ModelError):
    """A fault names something the robot does not have; ``key_path`` locates it in the file."""

    def __init__(self, reason: str, key_path: tuple[str | int, ...]):
        super().__init__(f"{'.'.join(map(str, key_path))}: {reason}")
        self.reason = reason
        self.key_path = key_path


# --------------------------------------------------------------------------- fault types


class Fault(ABC):  # noqa: B024 - every hook is optional; the class marks the family
    """One fault: a label, its window [start, end), and hooks the :class:`FaultSet` calls.

    ``where`` says which hooks apply: ``"plant"`` faults get :meth:`start` / :meth:`stop` at the
    window edges (and disturbances :meth:`add` every sample while active), ``"measurement"``
    faults :meth:`corrupt` every sample while active, ``"command"`` faults :meth:`filter` every
    sample (they keep state across their window, e.g. the delay line).
    """

    where: ClassVar[str]
    #: the op code of the compiled loop body (rlfj.loop.compiled.OP_*), 0: none (plant faults)
    op: ClassVar[int] = 0

    def __init__(self, label: str, start: float, end: float | None, detail: str):
        self.label = label
        self.start_s = start
        self.end_s = end
        self.detail = detail
        self._flag = np.zeros(1)  # 1.0 while active; a view of the FaultSet's blob once bound
        self.active = False

    @property
    def active(self) -> bool:
        return bool(self._flag[0] != 0.0)

    @active.setter
    def active(self, on: bool) -> None:
        self._flag[0] = 1.0 if on else 0.0

    def state(self) -> F64:
        """The fault's floats (parameters and state) that the compiled loop body reads, as one
        array; :meth:`bind_state` makes them a view of the FaultSet's blob."""
        return np.zeros(0)

    def bind_state(self, view: F64) -> None:  # noqa: B027
        """Rebind the arrays of :meth:`state` to ``view`` (same values)."""

    def op_args(self) -> tuple[int, int, int, int]:
        """(signal, first joint, joint count, aux) of the fault's op in the compiled body."""
        return (0, 0, 0, 0)

    def start(self, plant: FlexibleJointPlant, meas: Measurement) -> None:  # noqa: B027
        """The window opens (at a control sample, before the controller runs)."""

    def stop(self, plant: FlexibleJointPlant, meas: Measurement) -> None:  # noqa: B027
        """The window closes."""


# -- plant ------------------------------------------------------------------------------------


class _PointMasses:
    """The point masses currently on each link (several payloads may share a link)."""

    def __init__(self) -> None:
        self.on: dict[int, dict[int, tuple[float, tuple[float, float, float]]]] = {}

    def set(
        self,
        plant: FlexibleJointPlant,
        link: int,
        key: int,
        mass: tuple[float, tuple[float, float, float]] | None,
    ) -> None:
        masses = self.on.setdefault(link, {})
        if mass is None:
            masses.pop(key, None)
        else:
            masses[key] = mass
        plant.set_point_masses(link, list(masses.values()))


class Payload(Fault):
    """A point mass ``mass`` at ``com`` (link frame) on a link while active: the DART body's mass,
    COM and inertia change, so M(theta) and g(theta) of the plant change with it."""

    where = "plant"

    def __init__(
        self,
        label: str,
        start: float,
        end: float | None,
        link: int,
        link_name: str,
        mass: float,
        com: tuple[float, float, float],
        masses: _PointMasses,
    ):
        super().__init__(label, start, end, f"{mass:g} kg on {link_name} at {list(com)}")
        self.link, self.mass, self.com, self._masses = link, mass, com, masses

    def start(self, plant: FlexibleJointPlant, meas: Measurement) -> None:
        self._masses.set(plant, self.link, id(self), (self.mass, self.com))

    def stop(self, plant: FlexibleJointPlant, meas: Measurement) -> None:
        self._masses.set(plant, self.link, id(self), None)


class StiffnessChange(Fault):
    """K <- scale K and/or D <- damping D on some joints while active (restored at the end)."""

    where = "plant"

    def __init__(
        self,
        label: str,
        start: float,
        end: float | None,
        joints: I64,
        k_scale: float | None,
        d_scale: float | None,
        detail: str,
    ):
        super().__init__(label, start, end, detail)
        self.joints, self.k_scale, self.d_scale = joints, k_scale, d_scale
        self._saved: tuple[F64, F64] | None = None

    def start(self, plant: FlexibleJointPlant, meas: Measurement) -> None:
        j = self.joints
        self._saved = (plant.K[j].copy(), plant.D[j].copy())
        for i, k0, d0 in zip(j, *self._saved, strict=True):
            if self.k_scale is not None:
                plant.set_stiffness(int(i), k0 * self.k_scale)
            if self.d_scale is not None:
                plant.set_damping(int(i), d0 * self.d_scale)

    def stop(self, plant: FlexibleJointPlant, meas: Measurement) -> None:
        if self._saved is None:
            return
        for i, k0, d0 in zip(self.joints, *self._saved, strict=True):
            plant.set_stiffness(int(i), float(k0))
            plant.set_damping(int(i), float(d0))


class TorqueDisturbance(Fault):
    """An external torque d(t) on the link side (added to tau_J in the link equation) or the
    motor side (added to u in the rotor equation) of some joints:

    step d = a; pulse d = a while ((t - at) mod period) < duty period, else 0;
    sinusoid d = a sin(2 pi f (t - at)); white_noise d = a + std n_k, n_k ~ N(0, 1) per sample.
    """

    where = "plant"
    SHAPES = ("step", "pulse", "sinusoid", "white_noise")

    def __init__(
        self,
        label: str,
        start: float,
        end: float | None,
        joints: I64,
        side: str,
        shape: str,
        magnitude: float,
        period: float | None,
        duty: float,
        frequency: float | None,
        std: float | None,
        rng: np.random.Generator,
        detail: str,
    ):
        super().__init__(label, start, end, detail)
        self.joints, self.side, self.shape = _as_slice(joints), side, shape
        self.magnitude, self.period, self.duty = magnitude, period, duty
        self.frequency, self.std = frequency, std
        self._noise = _NormalBlocks(rng, len(joints))

    def value(self, t: float) -> F64 | float:
        a, tau = self.magnitude, t - self.start_s
        if self.shape == "step":
            return a
        if self.shape == "pulse":
            assert self.period is not None
            return a if (tau % self.period) < self.duty * self.period else 0.0
        if self.shape == "sinusoid":
            assert self.frequency is not None
            return a * np.sin(2.0 * np.pi * self.frequency * tau)
        assert self.std is not None
        return a + self.std * self._noise.next()

    def add(self, t: float, link: F64, motor: F64) -> None:
        out = link if self.side == "link" else motor
        out[self.joints] += self.value(t)


class Friction(Fault):
    """Viscous and Coulomb friction tau_f = c_v v + c_c sign(v) against a joint's motion.

    Motor side: in the rotor equation, integrated implicitly by the plant. Link side: DART's own
    joint damping and Coulomb friction (a constraint in DART's solver)."""

    where = "plant"

    def __init__(
        self,
        label: str,
        start: float,
        end: float | None,
        joints: I64,
        side: str,
        viscous: float,
        coulomb: float,
        link_friction: F64,
    ):
        super().__init__(
            label, start, end, f"{side} side, viscous {viscous:g}, coulomb {coulomb:g}"
        )
        self.joints, self.side, self.viscous, self.coulomb = joints, side, viscous, coulomb
        self._link = link_friction  # (n, 2) viscous, coulomb currently on each link joint

    def _apply(self, plant: FlexibleJointPlant, sign: float) -> None:
        j = self.joints
        if self.side == "motor":
            plant.motor_viscous[j] += sign * self.viscous
            plant.motor_coulomb[j] += sign * self.coulomb
            np.maximum(plant.motor_viscous, 0.0, out=plant.motor_viscous)  # no -0 drift
            np.maximum(plant.motor_coulomb, 0.0, out=plant.motor_coulomb)
            return
        self._link[j, 0] += sign * self.viscous
        self._link[j, 1] += sign * self.coulomb
        np.maximum(self._link, 0.0, out=self._link)
        for i in j:
            plant.set_link_friction(int(i), self._link[i, 0], self._link[i, 1])

    def start(self, plant: FlexibleJointPlant, meas: Measurement) -> None:
        self._apply(plant, +1.0)

    def stop(self, plant: FlexibleJointPlant, meas: Measurement) -> None:
        self._apply(plant, -1.0)


# -- measurement ------------------------------------------------------------------------------


class MeasurementFault(Fault):
    """Corrupts one measured signal (an index into :class:`Measurement`) on some joints."""

    where = "measurement"
    order: ClassVar[int] = 0  # dropouts run last: they freeze the sensor's output

    def __init__(
        self, label: str, start: float, end: float | None, signal: str, joints: I64, detail: str
    ):
        super().__init__(label, start, end, detail)
        self.signal = SIGNALS.index(signal)
        self.joints = _as_slice(joints)  # a view: in-place updates without copies
        self._j0, self._count = int(joints[0]), int(joints.size)

    def corrupt(self, meas: Measurement) -> None:
        raise NotImplementedError

    def op_args(self) -> tuple[int, int, int, int]:
        return (self.signal, self._j0, self._count, 0)


class SensorBias(MeasurementFault):
    """y = y + value."""

    def __init__(
        self, label: str, start: float, end: float | None, signal: str, joints: I64, value: float
    ):
        super().__init__(label, start, end, signal, joints, f"{signal} + {value:g}")
        self.value = value

    op = 1

    def state(self) -> F64:
        return np.array([self.value])

    def corrupt(self, meas: Measurement) -> None:
        meas[self.signal][self.joints] += self.value


class SensorNoise(MeasurementFault):
    """y = y + std n_k, n_k ~ N(0, 1) drawn from the fault's own stream every control sample."""

    def __init__(
        self,
        label: str,
        start: float,
        end: float | None,
        signal: str,
        joints: I64,
        std: float,
        rng: np.random.Generator,
    ):
        super().__init__(label, start, end, signal, joints, f"{signal} + N(0, {std:g}^2)")
        self.std = std
        self._noise = _NormalBlocks(rng, len(joints))

    op = 2

    def draw_into(self, out: F64) -> None:
        """What the next ``len(out)`` calls of :meth:`corrupt` add, (m, joints), from the same
        stream, written into ``out``."""
        self._noise.take_into(out, self.std)

    def corrupt(self, meas: Measurement) -> None:
        meas[self.signal][self.joints] += self.std * self._noise.next()


class Quantization(MeasurementFault):
    """y = r round(y / r): an encoder with resolution r."""

    def __init__(
        self,
        label: str,
        start: float,
        end: float | None,
        signal: str,
        joints: I64,
        resolution: float,
    ):
        super().__init__(label, start, end, signal, joints, f"{signal} in steps of {resolution:g}")
        self.resolution = resolution

    op = 3

    def state(self) -> F64:
        return np.array([self.resolution])

    def corrupt(self, meas: Measurement) -> None:
        y, j, r = meas[self.signal], self.joints, self.resolution
        y[j] = r * np.round(y[j] / r)


class Dropout(MeasurementFault):
    """The sensor's output holds the last value it gave before the fault started."""

    order = 1
    op = 4

    def __init__(self, label: str, start: float, end: float | None, signal: str, joints: I64):
        super().__init__(label, start, end, signal, joints, f"{signal} holds its last value")
        self._held = np.zeros(len(joints))

    def state(self) -> F64:
        return self._held

    def bind_state(self, view: F64) -> None:
        self._held = view

    def start(self, plant: FlexibleJointPlant, meas: Measurement) -> None:
        # meas still holds the previous sample's measurement (it is refreshed after the events)
        self._held[:] = meas[self.signal][self.joints]

    def corrupt(self, meas: Measurement) -> None:
        meas[self.signal][self.joints] = self._held


# -- command ----------------------------------------------------------------------------------


class CommandFault(Fault):
    """Acts on the motor torque between the controller and the plant, in place on ``u``."""

    where = "command"

    def filter(self, u: F64) -> None:
        raise NotImplementedError


class ActuatorSaturation(CommandFault):
    """While active: |u_k - u_{k-1}| <= max_rate dt_c, then |u_k| <= max_abs (u_{k-1}: the torque
    the actuator applied at the previous control sample)."""

    def __init__(
        self,
        label: str,
        start: float,
        end: float | None,
        joints: I64,
        max_abs: float | None,
        max_rate: float | None,
        dt_control: float,
        n: int,
    ):
        parts = ([f"|u| <= {max_abs:g}"] if max_abs is not None else []) + (
            [f"|du/dt| <= {max_rate:g}"] if max_rate is not None else []
        )
        super().__init__(label, start, end, ", ".join(parts))
        self.joints = joints
        self.max_abs = max_abs
        self.max_step = None if max_rate is None else max_rate * dt_control
        self._prev = np.zeros(n)

    op = 5

    def state(self) -> F64:
        nan = math.nan
        lim = [nan if self.max_abs is None else self.max_abs]
        return np.concatenate([lim, [nan if self.max_step is None else self.max_step], self._prev])

    def bind_state(self, view: F64) -> None:
        self._prev = view[2:]

    def op_args(self) -> tuple[int, int, int, int]:
        return (0, int(self.joints[0]), int(self.joints.size), 0)

    def filter(self, u: F64) -> None:
        if self.active:
            j = self.joints
            if self.max_step is not None:
                p = self._prev[j]
                u[j] = np.clip(u[j], p - self.max_step, p + self.max_step)
            if self.max_abs is not None:
                u[j] = np.clip(u[j], -self.max_abs, self.max_abs)
        self._prev[:] = u


class Delay(CommandFault):
    """While active the plant gets u_{k-N}, the command of N control samples earlier (zero
    before the first command); the delay line keeps running outside the window."""

    def __init__(self, label: str, start: float, end: float | None, samples: int, n: int):
        super().__init__(label, start, end, f"{samples} control samples")
        self.samples = samples
        self._count = np.zeros(1)  # commands given so far (a float: it lives in the blob)
        self._line = np.zeros((samples + 1, n))

    op = 6

    def state(self) -> F64:
        return np.concatenate([self._count, self._line.reshape(-1)])

    def bind_state(self, view: F64) -> None:
        self._count = view[:1]
        self._line = view[1:].reshape(self._line.shape)

    def op_args(self) -> tuple[int, int, int, int]:
        return (0, 0, 0, self.samples)

    def filter(self, u: F64) -> None:
        line, N = self._line, self.samples
        k = int(self._count[0])
        line[k % (N + 1)] = u
        if self.active:
            u[:] = line[(k - N) % (N + 1)]  # zero until N commands were given
        self._count[0] = k + 1


# --------------------------------------------------------------------------- helpers


def _as_slice(joints: I64) -> slice | I64:
    """Contiguous ascending joint indices as a slice (numpy views beat fancy indexing)."""
    if joints.size and np.array_equal(joints, np.arange(joints[0], joints[0] + joints.size)):
        return slice(int(joints[0]), int(joints[0]) + joints.size)
    return joints


class _NormalBlocks:
    """N(0, 1) rows of ``width`` values from one generator, drawn in blocks (cheap per sample)."""

    def __init__(self, rng: np.random.Generator, width: int):
        self.rng, self.width = rng, width
        self._block = np.empty((0, width))
        self._i = 0

    def take(self, m: int) -> F64:
        """The next ``m`` rows, (m, width): what ``m`` calls of :meth:`next` return."""
        out = np.empty((m, self.width))
        self.take_into(out)
        return out

    def take_into(self, out: F64, scale: float = 1.0) -> None:
        """``scale`` times the next ``len(out)`` rows, into ``out`` (m, width). The stream does
        not depend on how it is cut: a block of rows is the same draws as its rows one by one."""
        m, got = len(out), 0
        while got < m:
            if self._i >= len(self._block):
                self._block = self.rng.standard_normal((_NOISE_BLOCK, self.width))
                self._i = 0
            k = min(m - got, len(self._block) - self._i)
            np.multiply(self._block[self._i : self._i + k], scale, out=out[got : got + k])
            self._i += k
            got += k

    def next(self) -> F64:
        if self._i >= len(self._block):
            self._block = self.rng.standard_normal((_NOISE_BLOCK, self.width))
            self._i = 0
        row = self._block[self._i]
        self._i += 1
        return row


@dataclass(frozen=True)
class _Edge:
    t: float
    order: int  # ends before starts at the same time, then by fault index
    fault: Fault
    starting: bool


# --------------------------------------------------------------------------- the set


@dataclass
class FaultProgram:
    """The faults of a run as the compiled loop body runs them (:mod:`rlfj.loop.compiled`):
    ``ops`` (rows of OP_WIDTH ints: the measurement faults in the order they apply, then the
    command faults), the blob whose copy the kernel works on, and where each noise fault's
    block of draws lives."""

    ops: I64
    blob: F64
    n_dist: int
    n_meas: int
    n_cmd: int
    noise_slots: list[tuple[int, int]]  # (start in the noise region, size) per noise fault
    noise_size: int
    groups: dict[str, tuple[int, int]]  # recorded group -> (start in the blob, width)


class FaultSet:
    """The faults of one run, their schedule, the signal groups they add, and the loop hooks.

    Every float of the faults' state lives in one array, :attr:`blob` (the measured signals,
    the applied torque, then each fault's active flag and :meth:`Fault.state`): the compiled
    loop body works on a copy of it."""

    def __init__(self, faults: Sequence[Fault], joint_names: Sequence[str]):
        self.faults = list(faults)
        self.joint_names = tuple(joint_names)
        n = len(self.joint_names)
        states = [f.state() for f in self.faults]
        self.blob = np.zeros(5 * n + sum(1 + st.size for st in states))
        b = self.blob
        self.measured = Measurement(b[0:n], b[n : 2 * n], b[2 * n : 3 * n], b[3 * n : 4 * n])
        self.u_applied = b[4 * n : 5 * n]
        self.u_cmd = np.zeros(n)
        o = 5 * n
        self._offsets: list[tuple[int, int]] = []  # (flag, state) per fault
        for f, st in zip(self.faults, states, strict=True):
            b[o] = f._flag[0]
            f._flag = b[o : o + 1]
            b[o + 1 : o + 1 + st.size] = st
            f.bind_state(b[o + 1 : o + 1 + st.size])
            self._offsets.append((o, o + 1))
            o += 1 + st.size
        self._runtime: _Runtime | None = None

    def __len__(self) -> int:
        return len(self.faults)

    def __bool__(self) -> bool:
        return bool(self.faults)

    def of(self, where: str) -> list[Fault]:
        return [f for f in self.faults if f.where == where]

    def _disturbance_sides(self) -> set[str]:
        return {f.side for f in self.faults if isinstance(f, TorqueDisturbance)}

    def groups(self) -> list[Group]:
        """Extra recorded groups: the measured signals (with measurement faults), the controller's
        command before the command faults, the disturbance torques and the stiffness."""
        j = self.joint_names
        out: list[Group] = []
        if self.of("measurement"):
            units = ("rad", "rad/s", "rad", "rad/s")
            out += [
                Group(g, j, un, f"{s} as the controller measured it")
                for g, s, un in zip(MEASURED_GROUPS, SIGNALS, units, strict=True)
            ]
        if self.of("command"):
            out.append(
                Group(
                    "u_cmd",
                    j,
                    "N m",
                    "motor torque the controller commanded (u is what the actuator applied)",
                )
            )
        sides = self._disturbance_sides()
        for side in ("link", "motor"):
            if side in sides:
                out.append(Group(f"tau_dist_{side}", j, "N m", f"{side}-side disturbance torque"))
        if any(isinstance(f, StiffnessChange) for f in self.faults):
            out.append(Group("K", j, "N m/rad", "joint stiffness of the plant"))
        return out

    def record_sources(self, plant: FlexibleJointPlant) -> dict[str, F64]:
        """Group name -> the array the loop copies into it every control sample."""
        src: dict[str, F64] = dict(zip(MEASURED_GROUPS, self.measured, strict=True))
        src["u_cmd"] = self.u_cmd
        src["tau_dist_link"] = plant.tau_ext_link
        src["tau_dist_motor"] = plant.tau_ext_motor
        src["K"] = plant.K
        return src

    # -- the compiled loop body's view of the faults ------------------------------------------

    def _ordered(self) -> tuple[list[MeasurementFault], list[CommandFault]]:
        meas = sorted(
            (f for f in self.faults if isinstance(f, MeasurementFault)), key=lambda f: f.order
        )
        return meas, [f for f in self.faults if isinstance(f, CommandFault)]

    def program(self, n: int, batch_size: int) -> FaultProgram:
        """The ops and blob of the compiled loop body (see :class:`FaultProgram`)."""
        meas, cmd = self._ordered()
        index = {id(f): i for i, f in enumerate(self.faults)}
        rows: list[list[int]] = []
        slots: list[tuple[int, int]] = []
        noise = 0
        for f in [*meas, *cmd]:
            flag, st = self._offsets[index[id(f)]]
            signal, j0, count, aux = f.op_args()
            if isinstance(f, SensorNoise):
                aux = noise
                slots.append((noise, batch_size * count))
                noise += batch_size * count
            rows.append([f.op, signal, j0, count, st, flag, aux])
        groups = {g: (r * n, n) for r, g in enumerate(MEASURED_GROUPS)}
        groups["u"] = (4 * n, n)
        groups.update({g.name: (0, n) for g in self.groups() if g.name not in groups})
        return FaultProgram(
            np.asarray(rows, dtype=np.int64).reshape(-1),
            self.blob,
            int(any(isinstance(f, TorqueDisturbance) for f in self.faults)),
            len(meas),
            len(cmd),
            slots,
            noise,
            groups,
        )

    def fill(self, t: F64, dist: F64, noise: Sequence[F64]) -> None:
        """What the faults add at the samples of times ``t`` (in order, the next ones the loop
        computes) that does not depend on the state: the disturbance torques (``dist`` rows
        (link, motor)) and the noise of each sensor_noise fault (its block's rows), from the
        faults' own functions and streams, for the samples where each is active: exactly what
        :meth:`bind`'s control function would compute there."""
        rt = self._runtime
        assert rt is not None, "bind() first"
        m = len(t)
        dist[:m] = 0.0
        for f in self.faults:
            if not isinstance(f, (TorqueDisturbance, SensorNoise)):
                continue
            a, b = rt.window(f, t)
            if b <= a:
                continue
            if isinstance(f, SensorNoise):
                f.draw_into(noise[rt.noise_slot[id(f)]][a:b])
                continue
            side = 0 if f.side == "link" else 1
            if f.shape == "step":
                dist[a:b, side, f.joints] += f.magnitude
            elif f.shape == "white_noise":  # a + std n_k, the draws in order
                assert f.std is not None
                dist[a:b, side, f.joints] += f.magnitude + f.std * f._noise.take(b - a)
            else:
                for r in range(a, b):
                    dist[r, side, f.joints] += f.value(float(t[r]))

    def fire_edges(self, t: float) -> None:
        """Fire the starts and ends due at a control sample at time t (as :meth:`bind`'s control
        function does before it measures)."""
        assert self._runtime is not None, "bind() first"
        self._runtime.fire_due(t)

    def next_edge_sample(self, k: int, sample_time: Callable[[int], float]) -> int:
        """The first sample index >= k at which a start or end fires, or -1."""
        assert self._runtime is not None, "bind() first"
        return self._runtime.next_sample(k, sample_time)

    # -- the Python loop's hooks -----------------------------------------------------------------

    def bind(
        self, plant: FlexibleJointPlant, update: Control, emit: Emit
    ) -> tuple[Measurement, Control]:
        """The measurement the controller reads and the control function the loop calls.

        Without faults: the plant's own arrays and ``update`` itself (no per-step work).
        Otherwise, every control sample: fire the window edges due at t (events), set the
        disturbance torques, refresh and corrupt the measurement, run the controller, filter
        the command. ``emit`` receives every :class:`Event`.
        """
        true_meas = Measurement(plant.theta, plant.theta_dot, plant.phi, plant.phi_dot)
        if not self.faults:
            return true_meas, update
        if any(
            f.where == "plant" and not isinstance(f, (Payload, StiffnessChange))
            for f in self.faults
        ):
            plant.enable_external_torques()
        meas_faults, cmd_faults = self._ordered()
        disturbances = [f for f in self.faults if isinstance(f, TorqueDisturbance)]
        measured = self.measured if meas_faults else true_meas
        for dst, src in zip(self.measured, true_meas, strict=True):
            dst[:] = src
        rt = self._runtime = _Runtime(self.faults, plant, measured, emit, meas_faults, disturbances)

        hooks: list[Callable[[float], None]] = []
        if disturbances:
            link, motor = plant.tau_ext_link, plant.tau_ext_motor

            def disturb(t: float) -> None:
                link[:] = 0.0
                motor[:] = 0.0
                for d in rt.active_dist:
                    d.add(t, link, motor)

            hooks.append(disturb)
        if meas_faults:
            pairs = list(zip(self.measured, true_meas, strict=True))

            def measure(t: float) -> None:
                for dst, src in pairs:
                    dst[:] = src
                for f in rt.active_meas:
                    f.corrupt(measured)

            hooks.append(measure)

        u_cmd, u_app = self.u_cmd, self.u_applied
        out = Command(u_app, {})
        seen: list[Any] = [None]

        def control(t: float, _meas: Measurement, ref: Reference) -> Command:
            rt.fire_due(t)
            for h in hooks:
                h(t)
            command = update(t, measured, ref)
            if command.diagnostics is not seen[0]:
                seen[0] = command.diagnostics
                out.diagnostics = dict(command.diagnostics)
            u_cmd[:] = command.u
            u_app[:] = command.u
            for f in cmd_faults:
                f.filter(u_app)
            return out

        return measured, control


class _Runtime:
    """The schedule of a bound FaultSet: the window edges in firing order and the next one."""

    TOL = 1e-9

    def __init__(
        self,
        faults: list[Fault],
        plant: FlexibleJointPlant,
        measured: Measurement,
        emit: Emit,
        meas_faults: list[MeasurementFault],
        disturbances: list[TorqueDisturbance],
    ):
        self.edges = sorted(
            [_Edge(f.start_s, len(faults) + i, f, True) for i, f in enumerate(faults)]
            + [_Edge(f.end_s, i, f, False) for i, f in enumerate(faults) if f.end_s is not None],
            key=lambda e: (e.t, e.order),
        )
        self.plant, self.measured, self.emit = plant, measured, emit
        self.meas_faults, self.disturbances = meas_faults, disturbances
        #: each sensor_noise fault's block in the compiled loop's noise blocks (measurement order)
        self.noise_slot = {
            id(f): i for i, f in enumerate(x for x in meas_faults if isinstance(x, SensorNoise))
        }
        self.next = 0
        self.next_t = self.edges[0].t if self.edges else math.inf
        self.active_meas: list[MeasurementFault] = []
        self.active_dist: list[TorqueDisturbance] = []

    def due(self, t: float) -> bool:
        return t >= self.next_t - self.TOL

    def fire_due(self, t: float) -> None:
        if not self.due(t):
            return
        edges, i, tol = self.edges, self.next, self.TOL
        while i < len(edges) and edges[i].t <= t + tol:
            e = edges[i]
            f = e.fault
            if e.starting:
                f.active = True
                f.start(self.plant, self.measured)
            else:
                f.active = False
                f.stop(self.plant, self.measured)
            kind = "fault_start" if e.starting else "fault_end"
            self.emit(Event(t, kind, f.label, f.detail))
            i += 1
        self.next = i
        self.next_t = edges[i].t if i < len(edges) else math.inf
        self.active_meas[:] = [f for f in self.meas_faults if f.active]
        self.active_dist[:] = [f for f in self.disturbances if f.active]

    def next_sample(self, k: int, sample_time: Callable[[int], float]) -> int:
        """The first sample k' >= k whose time makes :meth:`fire_due` fire, or -1."""
        if not math.isfinite(self.next_t):
            return -1
        lo, hi = k, max(k, 1)
        while not self.due(sample_time(hi)):  # an upper bound, then bisect
            lo, hi = hi, 2 * hi
        while lo < hi:
            mid = (lo + hi) // 2
            if self.due(sample_time(mid)):
                hi = mid
            else:
                lo = mid + 1
        return lo

    def window(self, f: Fault, t: F64) -> tuple[int, int]:
        """Rows [a, b) of the sample times ``t`` (the next samples, in order, none fired yet) at
        which ``f`` will be active: its pending edges fire where :meth:`fire_due` would fire
        them (an edge at the first sample with t >= the first pending edge's time - tol, with
        every edge due by then)."""
        tol, edges, m = self.TOL, self.edges, len(t)
        start = 0 if f.active else m
        end = m
        i, r = self.next, 0
        while i < len(edges):
            r += int(np.searchsorted(t[r:], edges[i].t - tol, side="left"))
            if r >= m:
                break
            tr = float(t[r])
            while i < len(edges) and edges[i].t <= tr + tol:
                if edges[i].fault is f:
                    if edges[i].starting:
                        start = r
                    else:
                        end = r
                i += 1
        return (start, end) if start < end else (0, 0)


# --------------------------------------------------------------------------- building


def _disturbance_detail(spec: Any, magnitude: float, where: str) -> str:
    if spec.shape == "white_noise":
        size = f"mean {magnitude:g}, std {spec.std:g} N m"
    elif spec.shape == "pulse":
        size = f"{magnitude:g} N m, period {spec.period:g} s, duty {spec.duty:g}"
    elif spec.shape == "sinusoid":
        size = f"{magnitude:g} N m at {spec.frequency:g} Hz"
    else:
        size = f"{magnitude:g} N m"
    return f"{spec.shape} {size} on the {spec.side} side {where}"


def build_faults(
    specs: Sequence[Any],
    plant: FlexibleJointPlant,
    joint_names: Sequence[str],
    seed: int,
    dt_control: float,
) -> FaultSet:
    """Turn the scenario's fault specs into a :class:`FaultSet`; names are checked here
    (a :class:`FaultError` names the valid ones and the key path of the bad value)."""
    joint_names = tuple(joint_names)
    n = len(joint_names)
    masses = _PointMasses()
    link_friction = np.zeros((n, 2))
    faults: list[Fault] = []
    for i, spec in enumerate(specs):
        kind = spec.type
        label = spec.name or f"faults[{i}].{kind}"
        start = float(spec.at or 0.0)
        end = None if spec.until is None else float(spec.until)

        def joints(spec: Any = spec, i: int = i) -> I64:
            name = getattr(spec, "joint", None)
            if name is None:
                return np.arange(n)
            if name not in joint_names:
                raise FaultError(
                    f"unknown actuated joint '{name}'{did_you_mean(name, joint_names)}",
                    ("faults", i, "joint"),
                )
            return np.array([joint_names.index(name)])

        def rng(i: int = i) -> np.random.Generator:
            return np.random.default_rng([seed, i])

        where = f"on {spec.joint}" if getattr(spec, "joint", None) else "on every joint"
        f: Fault
        if kind == "payload":
            try:
                link = plant.link_index(spec.link)
            except ModelError as exc:
                raise FaultError(str(exc), ("faults", i, "link")) from None
            f = Payload(label, start, end, link, spec.link, spec.mass, tuple(spec.com), masses)
        elif kind == "stiffness":
            parts = ([f"K x {spec.scale:g}"] if spec.scale is not None else []) + (
                [f"D x {spec.damping:g}"] if spec.damping is not None else []
            )
            f = StiffnessChange(
                label, start, end, joints(), spec.scale, spec.damping, f"{', '.join(parts)} {where}"
            )
        elif kind == "torque_disturbance":
            mag = 0.0 if spec.magnitude is None else float(spec.magnitude)
            f = TorqueDisturbance(
                label,
                start,
                end,
                joints(),
                spec.side,
                spec.shape,
                mag,
                spec.period,
                spec.duty,
                spec.frequency,
                spec.std,
                rng(),
                _disturbance_detail(spec, mag, where),
            )
        elif kind == "friction":
            f = Friction(
                label, start, end, joints(), spec.side, spec.viscous, spec.coulomb, link_friction
            )
        elif kind == "sensor_noise":
            f = SensorNoise(label, start, end, spec.signal, joints(), spec.std, rng())
        elif kind == "sensor_bias":
            f = SensorBias(label, start, end, spec.signal, joints(), spec.value)
        elif kind == "quantization":
            f = Quantization(label, start, end, spec.signal, joints(), spec.resolution)
        elif kind == "dropout":
            f = Dropout(label, start, end, spec.signal, joints())
        elif kind == "actuator_saturation":
            f = ActuatorSaturation(
                label, start, end, joints(), spec.max_abs, spec.max_rate, dt_control, n
            )
        elif kind == "delay":
            f = Delay(label, start, end, spec.samples, n)
        else:  # pragma: no cover - the schema admits no other type
            raise FaultError(f"unknown fault type '{kind}'", ("faults", i, "type"))
        faults.append(f)
    return FaultSet(faults, joint_names)
