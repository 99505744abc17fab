"""The controller protocol and registry.

A controller is constructed once per run with a :class:`ControllerContext` (its own kinematic
model, joint names, rate and, for model-based controllers, a :class:`NominalModel`), then
``reset(spec, rng)`` and ``update(t, measurement, reference)`` every control period. ``update``
returns a :class:`Command`: the motor torques ``u`` and named diagnostic arrays that the loop logs
(arrays may be reused between calls; the loop copies them).

Controllers are found by ``controller.type``: the built-in names (the one list of them,
:data:`rlfj.scenario.schema.BUILTINS`: each a schema model and ``package.module:Class``), the names
registered under the ``rlfj.controllers`` entry-point group (value ``package.module:Class``), or
``package.module:Class`` itself. Built-ins and plugins are classes of one kind: a ``Spec`` model of
their section and the hooks below (the theory check's among them). A controller never sees the
plant: only the measurement, the reference, and its context.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import numpy as np
from numpy.typing import NDArray

from rlfj._accel.arena import ArenaLayout
from rlfj.loop.record import Group
from rlfj.model.kinematics import TaskSpace
from rlfj.scenario.schema import BUILTINS

if TYPE_CHECKING:
    from rlfj.controllers.theory import Finding
    from rlfj.model.robot import Dynamics

F64 = NDArray[np.float64]

ENTRY_POINT_GROUP = "rlfj.controllers"

#: built-in controller type -> ``module:Class`` that runs it (from rlfj.scenario.schema.BUILTINS)
BUILTIN_ENTRY_POINTS: Mapping[str, str] = MappingProxyType(
    {b.type: b.entry_point for b in BUILTINS}
)
#: built-in controller type -> the module of its class
BUILTIN_MODULES: Mapping[str, str] = MappingProxyType(
    {name: ref.partition(":")[0] for name, ref in BUILTIN_ENTRY_POINTS.items()}
)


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
class CompiledLaw:
    """A controller's update as a compiled kernel, which the loop's compiled body calls in place
    of :meth:`Controller.update` (:meth:`Controller.compiled_law` returns it).

    ``kernel`` is a numba kernel (:func:`rlfj._accel.jit.kernel`) at a module's top level::

        kernel(ci, cf, ti, work, theta, theta_dot, phi, phi_dot, xd, t, arena) -> float

    ``ci, cf, ti, work`` are the compiled kinematics of the controller's task space
    (``context.task.kernel_args``), ``theta .. phi_dot`` the measurement, ``xd`` (5, n) x_d and
    its derivatives, ``t`` the sample time and ``arena`` the law's state (``arena`` here, whose
    first fields follow ``layout``). It returns |cos pitch| of the task frame (what
    :func:`rlfj.model.kinematics_kernels.task_eval` returns) or +inf when it evaluates no
    orientation.
    It must compute exactly what ``update`` computes, bit for bit: ``update`` is the function it
    stands for (``mirrors``), and the loop runs it only for a controller whose class still has
    that ``update``.

    ``layout`` must have a field ``u`` (n): the command. ``groups`` maps each recorded group the
    controller's diagnostics feed to its field (or ``(field, element)`` for a one-value group).
    With ``task_signals``, the fields ``x``, ``J``, ``x_dot``, ``e``, ``e_dot`` and
    ``frame_pos`` hold the task signals at the measurement (as :attr:`Controller.task_signals`).
    """

    kernel: Any
    arena: F64
    layout: ArenaLayout
    groups: Mapping[str, str | tuple[str, int]]
    mirrors: Callable[..., Any]
    task_signals: bool = False


@dataclass(frozen=True)
class NominalModel:
    """What a model-based controller believes the arm is (``controller.model``; by default the
    plant's own URDF and joint parameters), on a skeleton of its own: never the plant's.

    ``dynamics`` gives M(q), h(q, q_dot) = C q_dot + g, g(q) and the kinematics; ``task`` is the
    scenario's task space evaluated on it; K, D, B are the joint stiffness, damping and rotor
    inertia per actuated joint."""

    dynamics: Dynamics
    task: TaskSpace
    stiffness: F64
    damping: F64
    rotor_inertia: F64


@dataclass(frozen=True)
class ControllerContext:
    task: TaskSpace  # on the controller's own kinematic model
    joint_names: tuple[str, ...]
    coordinates: tuple[str, ...]
    rate_hz: float
    #: the plant's joint parameters (lists K, D, B), for analyses such as theory checks;
    #: a controller that uses a model takes it from ``model``
    plant_params: dict[str, Any] = field(default_factory=dict)
    model: NominalModel | None = None  # for controllers with ``needs_model``
    base_dir: Path | None = None  # the scenario's directory (relative paths in the spec)


class Controller(ABC):
    """Subclass, implement :meth:`reset` and :meth:`update`, and register the class (built-in:
    a line of :data:`rlfj.scenario.schema.BUILTINS`; a plugin: an entry point in the
    ``rlfj.controllers`` group).

    ``needs_model``: the runner builds a :class:`NominalModel` for it (``context.model``).
    ``Spec``: a pydantic model of the controller section (a built-in's is its schema model, which
    the scenario is validated with as it loads; a plugin's is checked when the run is built;
    :meth:`params` returns the validated section).
    """

    needs_model: ClassVar[bool] = False
    Spec: ClassVar[Any] = None

    def __init__(self, context: ControllerContext):
        self.context = context
        self.n = len(context.joint_names)
        self.dt = 1.0 / context.rate_hz
        #: optional: arrays (x, J_a, x_dot, e, e_dot, frame_position) this controller updates in
        #: place at every ``update``, evaluated at the measurement. When the measurement is the
        #: true state (no measurement faults) the loop records these instead of evaluating the
        #: kinematics a second time.
        self.task_signals: tuple[np.ndarray, ...] | None = None

    @abstractmethod
    def reset(self, spec: Any, rng: np.random.Generator) -> None: ...

    @abstractmethod
    def update(self, t: float, measurement: Measurement, reference: Reference) -> Command: ...

    def diagnostic_groups(self) -> list[Group]:
        """Extra signal groups this controller reports (beyond the standard layout)."""
        return []

    def compiled_law(self) -> CompiledLaw | None:
        """The update as a compiled kernel for the loop's compiled body, or None (the Python loop
        then calls :meth:`update`). See :class:`CompiledLaw`."""
        return None

    @classmethod
    def example_config(cls) -> dict[str, Any] | None:
        """A ``controller`` section that makes this controller track the planar demo
        (``scenarios/planar2_circle.yaml``); the shared contract test runs it."""
        return None

    @classmethod
    def check_spec(cls, spec: Any) -> Any:
        """Validate the controller section with ``Spec`` (if any); raise ModelError."""
        if cls.Spec is None or isinstance(spec, cls.Spec):
            return spec
        from pydantic import ValidationError

        from rlfj.errors import ModelError

        data = spec.model_dump(by_alias=True) if hasattr(spec, "model_dump") else dict(spec)
        try:
            return cls.Spec.model_validate(data)
        except ValidationError as exc:
            first = exc.errors()[0]
            key = ".".join(["controller", *(str(p) for p in first["loc"])])
            raise ModelError(f"{key}: {first['msg']}", key=key) from None

    def params(self, spec: Any) -> Any:
        """The controller section validated by ``Spec`` (or as given, without one)."""
        return type(self).check_spec(spec)

    # -- what the theory says (rlfj.controllers.theory, rlfj.runner) -----------------------

    @classmethod
    def theory_findings(
        cls, spec: Any, plant_params: Mapping[str, Any], closed_loop: Any = None
    ) -> list[Finding]:
        """The checks of this controller's section (``spec``) that can be made before the run,
        with the plant's joint parameters (:func:`rlfj.controllers.theory.theory_check` calls
        it). ``closed_loop``: the verdict of :meth:`closed_loop_analysis` when there is one.
        Default: none."""
        return []

    @classmethod
    def closed_loop_analysis(cls, built: Any) -> Any:
        """The linearised sampled closed loop's verdict
        (:class:`rlfj.controllers.stability.Verdict`) at
        the built state (a ``rlfj.runner.Built``, left as it was), or None when this controller
        has no such analysis (the default). An exception is reported as the reason why the
        analysis could not run."""
        return None

    @classmethod
    def after_run_findings(
        cls,
        findings: list[dict[str, Any]],
        spec: Any,
        plant_params: Mapping[str, Any],
        t: F64,
        signals: Mapping[str, F64],
    ) -> list[dict[str, Any]]:
        """The theory findings (as dicts) revised by what the run's log tells (``t`` and the
        kept ``signals``). Default: ``findings`` unchanged."""
        return findings


def registered_controllers() -> dict[str, str]:
    """Every controller type that can be named: built-ins and entry points -> where from."""
    from importlib.metadata import entry_points

    out = {name: "built-in" for name in BUILTIN_ENTRY_POINTS}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        out.setdefault(ep.name, f"entry point {ep.value}")
    return out


def _import_object(ref: str) -> Any:
    import importlib

    from rlfj.errors import ModelError

    module_name, _, attr = ref.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise ModelError(
            f"controller.type: cannot load '{ref}': {exc}", key="controller.type"
        ) from None
    return obj


def controller_factory(type_name: str) -> type[Controller]:
    """The controller class for ``controller.type``: a built-in, an entry point of the
    ``rlfj.controllers`` group, or ``package.module:Class``."""
    from rlfj.errors import ModelError, did_you_mean

    cls: Any
    if type_name in BUILTIN_ENTRY_POINTS:
        cls = _import_object(BUILTIN_ENTRY_POINTS[type_name])
    elif ":" in type_name:
        cls = _import_object(type_name)
    else:
        from importlib.metadata import entry_points

        eps = {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}
        if type_name not in eps:
            raise ModelError(
                f"unknown controller type '{type_name}'"
                f"{did_you_mean(type_name, [*BUILTIN_ENTRY_POINTS, *eps])}",
                key="controller.type",
            )
        cls = _import_object(eps[type_name].value)
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise ModelError(
            f"controller.type: '{type_name}' is not a subclass of rlfj.controllers.base.Controller",
            key="controller.type",
        )
    return cls
