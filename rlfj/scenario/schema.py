"""The scenario schema: pydantic models for every key of a scenario file.

Unknown keys are rejected at every level (``extra="forbid"``). Units are SI, angles radians.
Positions of errors in the YAML text are attached by :mod:`rlfj.scenario.load`.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

TaskCoordinate = Literal["x", "y", "z", "roll", "pitch", "yaw"]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]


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
    default: JointDefaults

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


class Initial(Strict):
    q: list[Finite] | None = Field(
        default=None,
        description="Link angles; with a trajectory, the seed of the IK that puts x(0) = x_d(0).",
    )


class Robot(Strict):
    urdf: str = Field(description="Path to the URDF, relative to the scenario file.")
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


class JointAugment(Strict):
    name: str
    type: Literal["joint"]
    joint: str
    desired: Finite | None = None


class LinkCoordinateAugment(Strict):
    name: str
    type: Literal["link_coordinate"]
    link: str
    coordinate: Literal["x", "y", "z"]
    desired: Finite | None = None


class ArmAngleAugment(Strict):
    name: str
    type: Literal["arm_angle"]
    shoulder: str
    elbow: str
    wrist: str
    desired: Finite | None = None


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


Trajectory = Annotated[Circle | FigureEight | Waypoints, Field(discriminator="type")]


# --------------------------------------------------------------------------- controller

ScalarOrList = Finite | list[Finite]


class CGGains(Strict):
    """Gains of the Colbaugh-Gallegos controller, eqs. (4), (5)."""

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
        description="K_hat: T = K_hat (phi - theta). Omitted: T = phi - theta (the paper's scaling).",
    )
    gains: CGGains


Controller = Annotated[ColbaughGallegos, Field(discriminator="type")]


# --------------------------------------------------------------------------- simulation


class Simulation(Strict):
    duration: Positive
    dt: Positive = Field(description="Physics time step [s].")
    seed: int = Field(default=0, ge=0)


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


SIGNALS = ("u", "T", "T_d", "E", "s", "e", "e_norm", "tau_J", "theta", "phi", "f", "w")


class SignalBound(Window):
    name: str
    type: Literal["signal_bound"]
    signal: Literal["u", "T", "T_d", "E", "s", "e", "e_norm", "tau_J", "theta", "phi", "f", "w"]
    max_abs: NonNegative


Criterion = Annotated[ErrorBall | SignalBound, Field(discriminator="type")]


class ScenarioSpec(Strict):
    """A whole scenario file."""

    name: str = Field(pattern=r"^[A-Za-z0-9_.\-]+$")
    description: str = ""
    robot: Robot
    task: Task
    trajectory: Trajectory | None = None
    controller: Controller
    simulation: Simulation
    criteria: list[Criterion] = Field(default_factory=list)
    expect: Literal["pass", "fail"] = "pass"

    @model_validator(mode="after")
    def _rates(self) -> ScenarioSpec:
        ratio = 1.0 / (self.controller.rate * self.simulation.dt)
        if ratio < 1.0 - 1e-9 or not math.isclose(ratio, round(ratio), rel_tol=1e-6):
            raise ValueError(
                f"controller.rate ({self.controller.rate:g} Hz) must divide the physics rate "
                f"1/simulation.dt ({1.0 / self.simulation.dt:g} Hz) into a whole number of steps"
            )
        names = [c.name for c in self.criteria]
        if len(set(names)) != len(names):
            raise ValueError("criteria names must be unique")
        return self
