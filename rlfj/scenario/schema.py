"""The scenario schema: pydantic models for every key of a scenario file.

Unknown keys are rejected at every level (``extra="forbid"``). Units are SI, angles radians.
Positions of errors in the YAML text are attached by :mod:`rlfj.scenario.load`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Literal, Union, get_args

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    field_validator,
    model_validator,
)

TaskCoordinate = Literal["x", "y", "z", "roll", "pitch", "yaw"]
# strict: a YAML boolean (yes/no/on/off) or a quoted string is not silently a number
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, strict=True, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, strict=True, allow_inf_nan=False)]


class Strict(BaseModel):
    """Base of every scenario model: unknown keys are errors, NaN/inf are rejected."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True, allow_inf_nan=False)


# --------------------------------------------------------------------------- robot


class JointParams(Strict):
    """Flexible-joint parameters of one actuated joint (Spong's model).

    ``stiffness`` K [N m/rad], ``damping`` D [N m s/rad] of the transmission, ``rotor_inertia`` B
    [kg m^2] reflected to the link side.
    """

    stiffness: Positive | None = None
    damping: NonNegative | None = None
    rotor_inertia: Positive | None = None


class JointDefaults(Strict):
    stiffness: Positive
    damping: NonNegative = 0.0
    rotor_inertia: Positive


class Joints(Strict):
    """``default`` applies to every actuated joint; any other key is a URDF joint name."""

    model_config = ConfigDict(extra="allow", populate_by_name=True, allow_inf_nan=False)
    __pydantic_extra__: dict[str, JointParams] = Field(init=False)  # type: ignore[assignment]
    default: JointDefaults

    def overrides(self) -> dict[str, JointParams]:
        return dict(self.model_extra or {})


class Initial(Strict):
    q: list[Finite] | None = Field(
        default=None,
        description="Link angles; with a trajectory, the seed of the IK that puts x(0) = x_d(0).",
    )


class InertiaFromMeshes(Strict):
    """Mass properties for links without ``<inertial>`` from their geometry (collision, else
    visual; meshes through trimesh, boxes, cylinders, spheres), at ``density`` [kg/m^3]."""

    density: Positive


class Robot(Strict):
    urdf: str = Field(
        description="Path to the URDF (or a .xacro / .urdf.xacro file, expanded with "
        "xacro_args), relative to the scenario file."
    )
    xacro_args: dict[str, str | float | int | bool] = Field(
        default_factory=dict,
        description="Arguments of a xacro description (its <xacro:arg> values), NAME: VALUE.",
    )
    inertia_from_meshes: InertiaFromMeshes | None = Field(
        default=None,
        description="Compute mass, centre of mass and inertia of links without <inertial> from "
        "their geometry at this density.",
    )
    gravity: tuple[Finite, Finite, Finite] = (0.0, 0.0, -9.81)
    joints: Joints
    initial: Initial = Initial()
    packages: dict[str, str] = Field(
        default_factory=dict, description="package:// name -> directory (relative to the scenario)"
    )
    actuated: list[str] | None = Field(
        default=None, description="Actuated joints (default: every revolute/continuous joint)."
    )
    locked: list[str] = Field(default_factory=list, description="Movable joints held fixed.")


# --------------------------------------------------------------------------- task


class AugmentWaypoints(Strict):
    """A 1-D desired path of one augmentation: quintic segments through ``points`` at ``times``,
    at rest at each point (the ``waypoints`` trajectory with a single axis)."""

    type: Literal["waypoints"]
    times: list[NonNegative] = Field(min_length=2)
    points: list[Finite] = Field(min_length=2)

    @model_validator(mode="after")
    def _shapes(self) -> AugmentWaypoints:
        if len(self.times) != len(self.points):
            raise ValueError(
                f"times has {len(self.times)} entries but points has {len(self.points)}"
            )
        for a, b in zip(self.times, self.times[1:], strict=False):
            if not b > a:
                raise ValueError("times must be strictly increasing")
        return self


AugmentDesired = Finite | AugmentWaypoints
_DESIRED_DOC = "A constant or a 1-D waypoints path; omitted: held at its initial value."


class JointAugment(Strict):
    """h = theta_j: one actuated joint angle [rad]."""

    name: str
    type: Literal["joint"]
    joint: str
    desired: AugmentDesired | None = Field(default=None, description=_DESIRED_DOC)


class LinkCoordinateAugment(Strict):
    """h = one world coordinate of a link origin [m]."""

    name: str
    type: Literal["link_coordinate"]
    link: str
    coordinate: Literal["x", "y", "z"]
    desired: AugmentDesired | None = Field(default=None, description=_DESIRED_DOC)


class ArmAngleAugment(Strict):
    """h = the angle of the shoulder-elbow-wrist plane about the shoulder-wrist line, from the
    plane through that line and the world vertical z [rad]."""

    name: str
    type: Literal["arm_angle"]
    shoulder: str
    elbow: str
    wrist: str
    desired: AugmentDesired | None = Field(default=None, description=_DESIRED_DOC)


Augment = Annotated[
    JointAugment | LinkCoordinateAugment | ArmAngleAugment, Field(discriminator="type")
]


class Task(Strict):
    frame: str = Field(description="URDF link whose origin is the end effector.")
    coordinates: list[TaskCoordinate] = Field(min_length=1)
    augment: list[Augment] = Field(default_factory=list)
    singularity_threshold: NonNegative = Field(
        default=1e-4, description="The run stops and fails when sigma_min(J_a) falls below this."
    )

    @field_validator("coordinates")
    @classmethod
    def _unique(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v):
            raise ValueError("task coordinates must be unique")
        return v


# --------------------------------------------------------------------------- trajectory


class Circle(Strict):
    """x_d on a circle: c + r (cos a(t), sin a(t)) in the plane of ``axes``.

    The angle a(t) = start_angle + integral of the rate; the rate rises from 0 to
    ``angular_velocity`` over ``ramp`` seconds as 10u^3 - 15u^4 + 6u^5, u = t/ramp.
    """

    type: Literal["circle"]
    center: tuple[Finite, Finite]
    radius: Positive
    axes: tuple[TaskCoordinate, TaskCoordinate] = ("x", "y")
    angular_velocity: Finite
    ramp: NonNegative = 0.0
    start_angle: Finite = 0.0


class FigureEight(Strict):
    """A Lissajous figure eight: c + (a sin(a(t)), b sin(2 a(t))/2) in the plane of ``axes``."""

    type: Literal["figure_eight"]
    center: tuple[Finite, Finite]
    width: Positive
    height: Positive
    axes: tuple[TaskCoordinate, TaskCoordinate] = ("x", "y")
    angular_velocity: Finite
    ramp: NonNegative = 0.0
    start_angle: Finite = 0.0


class Waypoints(Strict):
    """Quintic segments through ``points`` at ``times``, zero velocity and acceleration at each."""

    type: Literal["waypoints"]
    axes: list[TaskCoordinate] = Field(min_length=1)
    times: list[NonNegative] = Field(min_length=2)
    points: list[list[Finite]] = Field(min_length=2)

    @model_validator(mode="after")
    def _shapes(self) -> Waypoints:
        if len(self.times) != len(self.points):
            raise ValueError(
                f"times has {len(self.times)} entries but points has {len(self.points)}"
            )
        for i, p in enumerate(self.points):
            if len(p) != len(self.axes):
                raise ValueError(f"points[{i}] has {len(p)} values, axes has {len(self.axes)}")
        for a, b in zip(self.times, self.times[1:], strict=False):
            if not b > a:
                raise ValueError("times must be strictly increasing")
        return self


class Recorded(Strict):
    """x_d from a recorded motion (issue 28), at recording time t + ``time_offset``, smoothed
    by the zero-phase low-pass of rlfj.model.filters at ``smoothing_hz``; its derivatives are
    those of the smoothed signal; held outside the recording. ``signal`` says what of the
    recording is used:

    - ``task``: the task signal of ``file`` (CSV/Parquet columns named by ``columns`` with
      ``{axis}``, or the ``group`` of an rlfj run.mcap), x_d = L[x_rec];
    - ``joints``: the link-side joint positions q_rec of ``file`` (the ``link`` role of the log
      map ``map``: a ROS 2 bag or MCAP's JointState topic, CSV/Parquet columns, or a run.mcap's
      ``theta``), through the task's forward kinematics: x_d = L[h(q_rec)].
    """

    type: Literal["recorded"]
    signal: Literal["task", "joints"] = Field(
        default="task",
        description="task: a recorded task signal; joints: recorded link positions q, x_d = h(q)",
    )
    file: str = Field(description="the recording, relative to the scenario file")
    axes: list[TaskCoordinate] | None = Field(
        default=None,
        min_length=1,
        description="the task coordinates x_d gives (signal task: required; signal joints: "
        "default every task coordinate)",
    )
    columns: str = Field(default="{axis}", description="CSV/Parquet column of each axis")
    group: str = Field(default="x", description="run.mcap: the signal group (x or x_d)")
    time: str = Field(default="t", description="CSV/Parquet: the time column")
    time_unit: Literal["s", "ms", "us", "ns"] = "s"
    map: str | dict[str, Any] | None = Field(
        default=None,
        description="signal joints: the log map (a YAML file relative to the scenario, or its "
        "keys inline: link, names, time, time_unit, stamp)",
    )
    time_offset: Finite = Field(default=0.0, description="recording time [s] at the run's t = 0")
    smoothing_hz: Positive = 5.0

    @model_validator(mode="after")
    def _signal_keys(self) -> Recorded:
        given = self.model_fields_set
        if self.signal == "task":
            if self.axes is None:
                raise ValueError(
                    "@axes: required key 'axes' is missing (signal: task reads these task axes)"
                )
            if "map" in given:
                raise ValueError(
                    "@map: a log map is read only with signal: joints (a task signal is read "
                    "by columns or group)"
                )
        else:
            for key in ("columns", "group", "time", "time_unit"):
                if key in given:
                    raise ValueError(
                        f"@{key}: only with signal: task; with signal: joints the log map "
                        "says where q is (map: {link: ..., names: ..., time: ...})"
                    )
        return self


Trajectory = Annotated[Circle | FigureEight | Waypoints | Recorded, Field(discriminator="type")]


# --------------------------------------------------------------------------- controller

ScalarOrList = Finite | list[Finite]


class CGGains(Strict):
    """Gains of the Colbaugh-Gallegos controller, eqs. (4), (5)."""

    # the gain is spelled `lambda` in a scenario, and only so
    model_config = ConfigDict(extra="forbid", populate_by_name=False, allow_inf_nan=False)

    k1: Positive
    k2: Positive
    gamma: Positive
    ka: Positive
    epsilon: Positive
    lambda_: Positive = Field(alias="lambda")
    sigma: Positive | list[Positive] = Field(description="sigma_1..3: scalar or three values")
    beta: Positive | list[Positive] = Field(description="beta_1..3: scalar or three values")
    b: NonNegative | list[NonNegative] = Field(
        default=1.0, description="robust gain: scalar or one per actuated joint"
    )
    f0: ScalarOrList = Field(default=0.0, description="nominal f_m: scalar or one per joint")

    @field_validator("sigma", "beta")
    @classmethod
    def _three(cls, v: Any) -> Any:
        if isinstance(v, list) and len(v) != 3:
            raise ValueError(f"expected a scalar or three values, got {len(v)}")
        return v


class ColbaughGallegos(Strict):
    type: Literal["colbaugh_gallegos"]
    rate: Positive = Field(description="Controller rate [Hz]; the command is held between updates.")
    nominal_stiffness: Positive | list[Positive] | None = Field(
        default=None,
        description="K_hat: T = K_hat (phi - theta). Omitted: T = phi - theta "
        "(the paper's scaling).",
    )
    gains: CGGains


class ModelJoints(Strict):
    """Nominal joint parameters: ``default`` and per-joint overrides, any subset of the three;
    whatever is not given is the plant's own value."""

    model_config = ConfigDict(extra="allow", populate_by_name=True, allow_inf_nan=False)
    default: JointParams = JointParams()

    @model_validator(mode="before")
    @classmethod
    def _check_overrides(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for key, value in data.items():
                if key != "default":
                    JointParams.model_validate(value)
        return data

    def overrides(self) -> dict[str, JointParams]:
        extra = self.model_extra or {}
        return {k: JointParams.model_validate(v) for k, v in extra.items()}


class NominalModel(Strict):
    """The model a model-based controller believes in (defaults: the plant's own).

    A wrong model: ``joints: {default: {stiffness: 70.0}}`` (stiffness off by 30%),
    ``mass_scale: {link2: 1.3}`` (the distal link's mass and inertia, e.g. a payload, off by 30%).
    """

    urdf: str | None = Field(default=None, description="URDF of the model (default: robot.urdf).")
    joints: ModelJoints = ModelJoints()
    mass_scale: Positive | dict[str, Positive] = Field(
        default=1.0, description="Scale of link masses and inertias: one factor or link -> factor."
    )


class RigidPbacGains(Strict):
    """The task-space adaptive law of eqs. (4), (5) without the torque loop."""

    k1: Positive
    k2: Positive
    gamma: Positive
    sigma: Positive | list[Positive] = Field(description="sigma_1..3: scalar or three values")
    beta: Positive | list[Positive] = Field(description="beta_1..3: scalar or three values")
    f0: ScalarOrList = Field(default=0.0, description="added to T_d: scalar or one per joint")

    @field_validator("sigma", "beta")
    @classmethod
    def _three(cls, v: Any) -> Any:
        if isinstance(v, list) and len(v) != 3:
            raise ValueError(f"expected a scalar or three values, got {len(v)}")
        return v


class RigidPbac(Strict):
    """The paper's adaptive law applied as if the joints were rigid: u = T_d."""

    type: Literal["rigid_pbac"]
    rate: Positive
    gains: RigidPbacGains


PositiveOrList = Positive | list[Positive]
NonNegativeOrList = NonNegative | list[NonNegative]


class PdGravityGains(Strict):
    kp: PositiveOrList = Field(description="motor-side stiffness [N m/rad], scalar or per joint")
    kd: NonNegativeOrList = Field(description="motor-side damping [N m s/rad], scalar or per joint")


class PdGravity(Strict):
    """Motor-side PD with gravity compensation and trajectory feed-forward (nominal model)."""

    type: Literal["pd_gravity"]
    rate: Positive
    model: NominalModel = NominalModel()
    gains: PdGravityGains


class SingularPerturbationGains(Strict):
    kp: PositiveOrList = Field(description="task-space stiffness [1/s^2], scalar or per coordinate")
    kd: PositiveOrList = Field(description="task-space damping [1/s], scalar or per coordinate")
    kv: NonNegativeOrList = Field(description="fast damping on phi_dot - theta_dot, per joint")


class SingularPerturbation(Strict):
    """Spong's composite control: rigid computed torque + fast deflection-rate damping."""

    type: Literal["singular_perturbation"]
    rate: Positive
    model: NominalModel = NominalModel()
    gains: SingularPerturbationGains


class FeedbackLinearizationGains(Strict):
    poles: PositiveOrList = Field(
        description="the four closed-loop poles -p_i of every coordinate (scalar: all four)"
    )

    @field_validator("poles")
    @classmethod
    def _four(cls, v: Any) -> Any:
        if isinstance(v, list) and len(v) != 4:
            raise ValueError(f"expected a scalar or four values, got {len(v)}")
        return v


class FeedbackLinearization(Strict):
    """Spong's exact linearization of x = h_a(theta) with the full nominal model (needs the
    fourth derivative of x_d)."""

    type: Literal["feedback_linearization"]
    rate: Positive
    model: NominalModel = NominalModel()
    gains: FeedbackLinearizationGains
    delta: Positive = Field(
        default=1e-3, description="time shift [s] for the model's time derivatives"
    )


class TorqueTable(Strict):
    """Motor torques against time: ``file`` (CSV with a ``t`` column and one column per joint)
    or inline ``t`` and ``u`` (one row of joint torques per time)."""

    file: str | None = None
    t: list[NonNegative] | None = None
    u: list[list[Finite]] | None = None
    interpolation: Literal["linear", "hold"] = "linear"

    @model_validator(mode="after")
    def _one_source(self) -> TorqueTable:
        if (self.file is None) == (self.t is None):
            raise ValueError("give either 'file' or inline 't' and 'u'")
        if self.t is not None:
            if self.u is None or len(self.u) != len(self.t):
                raise ValueError("inline 'u' needs one row per entry of 't'")
            if any(b <= a for a, b in zip(self.t, self.t[1:], strict=False)):
                raise ValueError("t must be strictly increasing")
        return self


class SignalShape(Strict):
    """One named signal shape added to one joint's torque, from t0 = ``start`` on:
    constant: offset; step: offset + amplitude for t >= start; sine / square: offset +
    amplitude sin(2 pi frequency (t - t0) + phase) (or its sign); chirp: a sine whose frequency
    goes linearly from ``frequency`` to ``frequency_end`` over ``sweep`` seconds."""

    joint: str
    shape: Literal["constant", "step", "sine", "square", "chirp"]
    amplitude: Finite = 0.0
    offset: Finite = 0.0
    frequency: NonNegative = 0.0
    frequency_end: NonNegative | None = None
    sweep: Positive | None = None
    phase: Finite = 0.0
    start: NonNegative = 0.0


class MotorHold(Strict):
    """A motor-side PD that holds the arm about a posture during an excitation experiment:
    u += kp (phi - phi_m) - kd phi_m_dot (phi_m the motor angle, per joint lists)."""

    kp: list[NonNegative] = Field(min_length=1)
    kd: list[NonNegative] = Field(min_length=1)
    phi: list[Finite] = Field(min_length=1, description="the motor angles held [rad]")

    @model_validator(mode="after")
    def _lengths(self) -> MotorHold:
        if not len(self.kp) == len(self.kd) == len(self.phi):
            raise ValueError("kp, kd and phi need one value per joint each")
        return self


class OpenLoop(Strict):
    """Motor torques from a table and/or named signal shapes (validation, identification)."""

    type: Literal["open_loop"]
    rate: Positive
    table: TorqueTable | None = None
    signals: list[SignalShape] = Field(default_factory=list)
    hold: MotorHold | None = None  # issue 28: the excitation experiment's posture hold


@dataclass(frozen=True)
class BuiltinController:
    """One built-in controller: the schema model of its ``controller`` section (whose ``type``
    is a one-value Literal) and the class that runs it, ``"module:Class"`` as a plugin's entry
    point names one (the class's ``Spec`` is ``spec``: the hook a plugin's class uses).
    ``report_sections``: ``"module:function"`` of its report's extra sections, if any (a
    plugin's are an entry point of the ``rlfj.report_sections`` group; see
    :mod:`rlfj.outputs.report.sections`)."""

    spec: type[Strict]
    entry_point: str
    report_sections: str | None = None

    @property
    def type(self) -> str:
        (name,) = get_args(self.spec.model_fields["type"].annotation)
        return str(name)


#: The built-in controllers, the one list of them: the controller union of the schema below,
#: ``rlfj.controllers.base`` (which class runs a ``controller.type``), the theory check (a hook
#: of that class) and the report's sections all read it. A new built-in is its module (the
#: class), its section's model above and one line here.
BUILTINS: tuple[BuiltinController, ...] = (
    BuiltinController(
        ColbaughGallegos,
        "rlfj.controllers.colbaugh_gallegos:ColbaughGallegos",
        report_sections="rlfj.outputs.report.theory:colbaugh_gallegos_sections",
    ),
    BuiltinController(RigidPbac, "rlfj.controllers.rigid_pbac:RigidPbac"),
    BuiltinController(PdGravity, "rlfj.controllers.pd_gravity:PdGravity"),
    BuiltinController(
        SingularPerturbation, "rlfj.controllers.singular_perturbation:SingularPerturbation"
    ),
    BuiltinController(
        FeedbackLinearization, "rlfj.controllers.feedback_linearization:FeedbackLinearization"
    ),
    BuiltinController(OpenLoop, "rlfj.controllers.open_loop:OpenLoop"),
)

#: controller type -> schema model name (the union's tags are the model names: that is how
#: rlfj.scenario.load finds the member an error belongs to)
BUILTIN_CONTROLLERS = {b.type: b.spec.__name__ for b in BUILTINS}


class PluginController(Strict):
    """A controller from a plugin: ``type`` is an entry point of the ``rlfj.controllers`` group
    or ``package.module:Class``. Keys beyond ``type``, ``rate`` and ``model`` are the plugin's
    (checked by its ``Spec`` model, if it has one, when the run is built)."""

    model_config = ConfigDict(extra="allow", populate_by_name=True, allow_inf_nan=False)
    # not a built-in name, so that in the JSON Schema a section matches exactly one member
    type: str = Field(json_schema_extra={"not": {"enum": list(BUILTIN_CONTROLLERS)}})
    rate: Positive
    model: NominalModel | None = None

    @field_validator("type")
    @classmethod
    def _known(cls, v: str) -> str:
        if ":" in v:
            if not re.fullmatch(r"[A-Za-z_][\w.]*:[A-Za-z_][\w.]*", v):
                raise ValueError(f"'{v}' is not of the form package.module:Class")
            return v
        from importlib.metadata import entry_points

        plugins = {ep.name for ep in entry_points(group="rlfj.controllers")}
        if v not in plugins:
            from rlfj.errors import did_you_mean

            known = sorted(set(BUILTIN_CONTROLLERS) | plugins)
            raise ValueError(f"unknown controller type '{v}'{did_you_mean(v, known)}")
        return v


def controller_union(builtins: Sequence[BuiltinController]) -> Any:
    """The ``controller`` section's type: one member per built-in (tagged with its model's
    name) and :class:`PluginController` for every other ``type``, told apart by ``type``."""
    tags = {b.type: b.spec.__name__ for b in builtins}

    def tag(v: Any) -> str:
        t = v.get("type") if isinstance(v, dict) else getattr(v, "type", None)
        return tags.get(t, "PluginController") if isinstance(t, str) else "PluginController"

    members = [Annotated[b.spec, Tag(b.spec.__name__)] for b in builtins]
    members.append(Annotated[PluginController, Tag("PluginController")])
    return Annotated[Union[tuple(members)], Discriminator(tag)]  # noqa: UP007 - built at run time


if TYPE_CHECKING:
    # what every member has (the checker cannot read a union built at run time)
    class Controller(Strict):
        type: str
        rate: float

else:
    Controller = controller_union(BUILTINS)


# --------------------------------------------------------------------------- simulation


class Simulation(Strict):
    duration: Positive
    dt: Positive = Field(description="Physics time step [s].")
    seed: int = Field(default=0, ge=0)
    wall_timeout: Positive | None = Field(
        default=None,
        description="Wall-clock budget of the run [s]: past it the run stops with status "
        "'timeout' (checked every batch of samples).",
    )


class Window(Strict):
    after: NonNegative = 0.0
    before: NonNegative | None = None

    @model_validator(mode="after")
    def _order(self) -> Window:
        if self.before is not None and self.before <= self.after:
            raise ValueError("'before' must be later than 'after'")
        return self


class ErrorBall(Window):
    name: str
    type: Literal["error_ball"]
    radius: Positive


SIGNALS = (
    "u", "T", "T_d", "E", "s", "e", "e_norm", "tau_J", "theta", "phi", "f", "w",
    "A", "B", "f_norm", "A_norm", "B_norm", "w_norm",  # the adaptive terms and their norms
)  # fmt: skip


class SignalBound(Window):
    name: str
    type: Literal["signal_bound"]
    signal: Literal[
        "u", "T", "T_d", "E", "s", "e", "e_norm", "tau_J", "theta", "phi", "f", "w",
        "A", "B", "f_norm", "A_norm", "B_norm", "w_norm",
    ]  # fmt: skip
    max_abs: NonNegative


class MinSingularValue(Window):
    """value = min sigma_min(J_a) over the window; passes if value >= ``min``."""

    name: str
    type: Literal["min_singular_value"]
    min: Positive


class MatchesRecording(Window):
    """value = max |simulated - recorded| of ``signal`` over the window, every joint, the
    recording (rlfj.outputs.recorded: a run.mcap, a ROS 2 bag or MCAP with ``map``, CSV/Parquet)
    at time t + ``time_offset``; passes if value <= ``tolerance`` (issue 28: "the model still
    matches the robot")."""

    name: str
    type: Literal["matches_recording"]
    signal: Literal["theta", "phi", "u", "tau_J"]
    recording: str = Field(description="the recorded log, relative to the scenario file")
    map: str | None = Field(
        default=None, description="its log map (YAML), relative to the scenario"
    )
    tolerance: NonNegative
    time_offset: Finite = Field(default=0.0, description="recording time [s] of the run's t = 0")


Criterion = Annotated[
    ErrorBall | SignalBound | MinSingularValue | MatchesRecording, Field(discriminator="type")
]


# --------------------------------------------------------------------------- faults

FaultSignal = Literal["theta", "theta_dot", "phi", "phi_dot"]


class FaultBase(Strict):
    """Timing shared by every fault: active for ``at <= t < until`` (no ``at``: from the start;
    no ``until``: to the end). ``name`` labels its events (default ``faults[i].type``)."""

    name: str | None = None
    at: NonNegative | None = Field(default=None, description="start time [s] (default: 0)")
    until: NonNegative | None = Field(default=None, description="end time [s] (default: never)")

    @model_validator(mode="after")
    def _order(self) -> Any:
        if self.until is not None and self.until <= (self.at or 0.0):
            raise ValueError(
                f"'until' ({self.until:g}) must be later than 'at' ({self.at or 0.0:g})"
            )
        return self


class PayloadFault(FaultBase):
    """A point mass added to a link (body mass, COM and inertia of the DART model change)."""

    type: Literal["payload"]
    link: str
    mass: Positive = Field(description="[kg]")
    com: tuple[Finite, Finite, Finite] = Field(
        default=(0.0, 0.0, 0.0), description="position of the mass in the link frame [m]"
    )


class StiffnessFault(FaultBase):
    """The transmission's K (``scale``) and/or D (``damping``) are multiplied by a factor."""

    type: Literal["stiffness"]
    joint: str | None = Field(default=None, description="default: every actuated joint")
    scale: Positive | None = Field(default=None, description="factor on the stiffness K")
    damping: NonNegative | None = Field(default=None, description="factor on the damping D")

    @model_validator(mode="after")
    def _some(self) -> StiffnessFault:
        if self.scale is None and self.damping is None:
            raise ValueError("give 'scale' (factor on K) and/or 'damping' (factor on D)")
        return self


class TorqueDisturbanceFault(FaultBase):
    """An external torque on the link (DART joint force) or motor (rotor) side of a joint.

    step: ``magnitude``; pulse: ``magnitude`` for the first ``duty`` of every ``period``;
    sinusoid: ``magnitude`` sin(2 pi ``frequency`` (t - at)); white_noise: ``magnitude`` (mean,
    default 0) + ``std`` N(0, 1), a new draw every control sample.
    """

    type: Literal["torque_disturbance"]
    joint: str | None = Field(default=None, description="default: every actuated joint")
    side: Literal["link", "motor"] = "link"
    shape: Literal["step", "pulse", "sinusoid", "white_noise"] = "step"
    magnitude: Finite | None = Field(default=None, description="[N m]")
    period: Positive | None = Field(default=None, description="pulse period [s]")
    duty: Annotated[float, Field(gt=0, le=1)] = Field(default=0.5, description="pulse duty cycle")
    frequency: Positive | None = Field(default=None, description="sinusoid frequency [Hz]")
    std: NonNegative | None = Field(default=None, description="white-noise std [N m]")

    @model_validator(mode="after")
    def _shape_keys(self) -> TorqueDisturbanceFault:
        need = {
            "step": ["magnitude"],
            "pulse": ["magnitude", "period"],
            "sinusoid": ["magnitude", "frequency"],
            "white_noise": ["std"],
        }[self.shape]
        missing = [k for k in need if getattr(self, k) is None]
        if missing:
            raise ValueError(f"shape '{self.shape}' needs {', '.join(map(repr, missing))}")
        return self


class SensorNoiseFault(FaultBase):
    """Gaussian noise N(0, std^2) on a measured signal, a new draw every control sample."""

    type: Literal["sensor_noise"]
    signal: FaultSignal
    std: NonNegative
    joint: str | None = Field(default=None, description="default: every actuated joint")


class SensorBiasFault(FaultBase):
    """A constant offset on a measured signal."""

    type: Literal["sensor_bias"]
    signal: FaultSignal
    value: Finite
    joint: str | None = Field(default=None, description="default: every actuated joint")


class QuantizationFault(FaultBase):
    """The measured signal is rounded to a multiple of ``resolution`` (encoder counts)."""

    type: Literal["quantization"]
    signal: FaultSignal
    resolution: Positive
    joint: str | None = Field(default=None, description="default: every actuated joint")


class DropoutFault(FaultBase):
    """The measured signal holds its last value while the fault is active."""

    type: Literal["dropout"]
    signal: FaultSignal
    joint: str | None = Field(default=None, description="default: every actuated joint")


class ActuatorSaturationFault(FaultBase):
    """The applied motor torque is limited to ``|u| <= max_abs`` and/or ``|du/dt| <= max_rate``."""

    type: Literal["actuator_saturation"]
    max_abs: Positive | None = Field(default=None, description="[N m]")
    max_rate: Positive | None = Field(default=None, description="[N m/s]")
    joint: str | None = Field(default=None, description="default: every actuated joint")

    @model_validator(mode="after")
    def _some(self) -> ActuatorSaturationFault:
        if self.max_abs is None and self.max_rate is None:
            raise ValueError("give 'max_abs' and/or 'max_rate'")
        return self


class DelayFault(FaultBase):
    """Measurement-to-command delay: the plant gets the command computed ``samples`` control
    samples earlier (zero before the first one)."""

    type: Literal["delay"]
    samples: int = Field(ge=1, le=100_000)


class FrictionFault(FaultBase):
    """Viscous and Coulomb friction on the motor (rotor) or link side of a joint."""

    type: Literal["friction"]
    side: Literal["motor", "link"] = "motor"
    viscous: NonNegative = Field(default=0.0, description="[N m s/rad]")
    coulomb: NonNegative = Field(default=0.0, description="[N m]")
    joint: str | None = Field(default=None, description="default: every actuated joint")


Fault = Annotated[
    PayloadFault
    | StiffnessFault
    | TorqueDisturbanceFault
    | SensorNoiseFault
    | SensorBiasFault
    | QuantizationFault
    | DropoutFault
    | ActuatorSaturationFault
    | DelayFault
    | FrictionFault,
    Field(discriminator="type"),
]


# --------------------------------------------------------------------------- sweeps


class UniformDraw(Strict):
    """A value drawn uniformly from [low, high)."""

    distribution: Literal["uniform"]
    low: Finite
    high: Finite

    @model_validator(mode="after")
    def _order(self) -> UniformDraw:
        if not self.high > self.low:
            raise ValueError("@high: must be greater than 'low'")
        return self


class NormalDraw(Strict):
    """A value drawn from N(mean, std^2)."""

    distribution: Literal["normal"]
    mean: Finite
    std: NonNegative


class LogUniformDraw(Strict):
    """A value whose logarithm is uniform on [log low, log high) (for gains over decades)."""

    distribution: Literal["log_uniform"]
    low: Positive
    high: Positive

    @model_validator(mode="after")
    def _order(self) -> LogUniformDraw:
        if not self.high > self.low:
            raise ValueError("@high: must be greater than 'low'")
        return self


Draw = Annotated[UniformDraw | NormalDraw | LogUniformDraw, Field(discriminator="distribution")]


class RandomSweep(Strict):
    """``count`` draws of every key in ``params``, from ``default_rng(seed)`` in key order."""

    count: int = Field(ge=1, le=100_000)
    seed: int = Field(default=0, ge=0)
    params: dict[str, Draw] = Field(min_length=1)


class Sweep(Strict):
    """Expand a scenario into cases, over dotted scenario keys (``controller.gains.beta``).

    The cases are the cartesian product of the ``grid`` lists, the ``zip`` lists taken together
    (equal lengths: item i of every list makes case i) and the ``random`` draws.
    """

    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(default_factory=dict)
    zip: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(default_factory=dict)
    random: RandomSweep | None = None

    @model_validator(mode="after")
    def _consistent(self) -> Sweep:
        if not (self.grid or self.zip or self.random):
            raise ValueError("give 'grid', 'zip' and/or 'random'")
        lengths = {k: len(v) for k, v in self.zip.items()}
        if len(set(lengths.values())) > 1:
            shown = ", ".join(f"{k} has {n}" for k, n in lengths.items())
            raise ValueError(f"@zip: the lists must have equal lengths ({shown})")
        keys = [*self.grid, *self.zip, *(self.random.params if self.random else {})]
        for part, names in (("grid", self.grid), ("zip", self.zip)):
            for k in names:
                if keys.count(k) > 1:
                    raise ValueError(f"@{part}: '{k}' is swept twice")
        for k in keys:
            if not re.fullmatch(r"[A-Za-z0-9_\-]+(\.[A-Za-z0-9_\-]+)*", k) or k.split(".")[0] in (
                "sweep",
                "extends",
                "name",
            ):
                raise ValueError(f"'{k}' is not a dotted scenario key that a sweep may set")
        return self


#: the longest run a scenario may ask for (about a day of wall time at 1 us per step)
# --------------------------------------------------------------------------- outputs

#: the default rates of the written streams (every k-th control sample, k = round(rate /
#: rate_hz)): the demo's run.mcap + run.rrd stay a few MB (docs/guide/outputs-config.md)
DEFAULT_MCAP_RATE_HZ = 500.0
DEFAULT_RRD_RATE_HZ = 100.0


class SinkOutput(Strict):
    """One output file: whether it is written and at what sample rate."""

    enabled: bool = Field(default=True, description="Write this file.")
    rate_hz: Positive | None = Field(
        default=None,
        description="Sample rate of the written stream [Hz]: every k-th control sample, "
        "k = max(1, round(controller.rate / rate_hz)); null writes every control sample. "
        "Criteria and metrics always use every control sample.",
    )


class McapOutput(SinkOutput):
    """``run.mcap``: the log the report is rendered from."""

    rate_hz: Positive | None = Field(
        default=DEFAULT_MCAP_RATE_HZ,
        description=SinkOutput.model_fields["rate_hz"].description,
    )
    profile: Literal["foxglove", "ros2"] = Field(
        default="foxglove",
        description="foxglove: protobuf messages Foxglove opens as a robot (foxglove.JointStates, "
        "foxglove.FrameTransforms, foxglove.Log); ros2: CDR messages ROS 2 tools replay "
        "(sensor_msgs/msg/JointState, tf2_msgs/msg/TFMessage, rcl_interfaces/msg/Log).",
    )


class RrdOutput(SinkOutput):
    """``run.rrd``: the rerun recording."""

    rate_hz: Positive | None = Field(
        default=DEFAULT_RRD_RATE_HZ,
        description=SinkOutput.model_fields["rate_hz"].description,
    )


class Outputs(Strict):
    """What a run writes besides summary.json (``rlfj run --outputs`` / ``--no-report`` narrow
    it further)."""

    mcap: McapOutput = Field(default_factory=McapOutput)
    rrd: RrdOutput = Field(default_factory=RrdOutput)
    signals: list[str] | None = Field(
        default=None,
        description="The signal groups written to the files (theta, u, e_norm, ...; "
        "`rlfj schema` lists the standard ones): null writes every group. run.rrd always "
        "gets theta (it poses the robot).",
    )
    report: bool = Field(
        default=True, description="Render report.html / report.md (from run.mcap)."
    )


MAX_PHYSICS_STEPS = 1e11


class ScenarioSpec(Strict):
    """A whole scenario file."""

    extends: str | None = Field(
        default=None,
        exclude=True,
        description="A base scenario file (relative to this one) that this file deep-merges onto: "
        "mappings merge, this file wins, lists are replaced.",
    )
    sweep: Sweep | None = Field(
        default=None,
        exclude=True,
        description="Expand into cases (rlfj suite / rlfj resolve): grid, zip and random draws.",
    )

    name: str = Field(
        pattern=r"^[A-Za-z0-9_.\-]+$",
        description="letters, digits, '_', '.' and '-' only (it names the output folder)",
    )
    description: str = ""
    robot: Robot
    task: Task
    trajectory: Trajectory | None = None
    controller: Controller
    simulation: Simulation
    criteria: list[Criterion] = Field(default_factory=list)
    expect: Literal["pass", "fail"] = "pass"
    faults: list[Fault] = Field(default_factory=list)
    outputs: Outputs = Field(default_factory=Outputs)

    @model_validator(mode="after")
    def _rates(self) -> ScenarioSpec:
        steps = self.simulation.duration / self.simulation.dt
        if not steps <= MAX_PHYSICS_STEPS:
            raise ValueError(
                f"@simulation.dt: duration / dt = {steps:.3g} physics steps, more than the "
                f"limit of {MAX_PHYSICS_STEPS:.0e}; use a larger dt or a shorter duration"
            )
        ratio = 1.0 / (self.controller.rate * self.simulation.dt)
        if ratio < 1.0 - 1e-9 or not math.isclose(ratio, round(ratio), rel_tol=1e-6):
            raise ValueError(
                f"@controller.rate: {self.controller.rate:g} Hz must divide the physics rate "
                f"1/simulation.dt ({1.0 / self.simulation.dt:g} Hz) into a whole number of steps"
            )
        names = [c.name for c in self.criteria]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ValueError(f"@criteria.{i}.name: criterion name '{name}' is used twice")
        return self
