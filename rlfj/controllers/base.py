"""The controller protocol and registry.

A controller is constructed once per run with a :class:`ControllerContext` (its own kinematic
model, joint names, rate), then ``reset(spec, rng)`` and ``update(t, measurement, reference)``
every control period. ``update`` returns a :class:`Command`: the motor torques ``u`` and named
diagnostic arrays that the loop logs (arrays may be reused between calls; the loop copies them).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from rlfj.kinematics import TaskSpace
from rlfj.record import Group

F64 = NDArray[np.float64]


class Measurement(NamedTuple):
    """What the controller may see: measured link and motor angles and rates."""

    theta: F64
    theta_dot: F64
    phi: F64
    phi_dot: F64


class Reference(NamedTuple):
    """The desired task trajectory at time t: rows x_d and its 1st..4th derivatives, (5, n)."""

    derivs: F64


@dataclass
class Command:
    u: F64
    diagnostics: dict[str, F64] = field(default_factory=dict)


@dataclass(frozen=True)
class ControllerContext:
    task: TaskSpace  # on the controller's own kinematic model
    joint_names: tuple[str, ...]
    coordinates: tuple[str, ...]
    rate_hz: float
    plant_params: dict[str, Any] = field(default_factory=dict)  # nominal model, for baselines


class Controller(ABC):
    def __init__(self, context: ControllerContext):
        self.context = context
        self.n = len(context.joint_names)
        self.dt = 1.0 / context.rate_hz

    @abstractmethod
    def reset(self, spec: Any, rng: np.random.Generator) -> None: ...

    @abstractmethod
    def update(self, t: float, measurement: Measurement, reference: Reference) -> Command: ...

    def diagnostic_groups(self) -> list[Group]:
        """Extra signal groups this controller reports (beyond the standard layout)."""
        return []


_REGISTRY: dict[str, Callable[[ControllerContext], Controller]] = {}


def register(name: str) -> Callable[[type[Controller]], type[Controller]]:
    def deco(cls: type[Controller]) -> type[Controller]:
        _REGISTRY[name] = cls
        return cls

    return deco


def controller_factory(type_name: str) -> Callable[[ControllerContext], Controller]:
    from rlfj.controllers import colbaugh_gallegos  # noqa: F401  (registers itself)

    try:
        return _REGISTRY[type_name]
    except KeyError:
        from rlfj.errors import ModelError, did_you_mean

        raise ModelError(
            f"unknown controller type '{type_name}'{did_you_mean(type_name, _REGISTRY)}"
        ) from None
