"""The build: a scenario's robot model, plant, task space, trajectory, controller, faults and
initial state, assembled in one call (:func:`build`) before the loop's first step.

Everything ``rlfj run`` checks before it steps happens here, and ``rlfj validate`` runs the
same code (:func:`build`, :func:`reset_controller`, :func:`integration_warnings`): the robot
description, the joint, task, trajectory, controller and fault keys, the initial IK, a J_a that
is singular at t = 0, and the integration step against each joint's spring.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from rlfj.controllers.base import ControllerContext, controller_factory
from rlfj.errors import ErrorItem, ModelError, ScenarioError, did_you_mean
from rlfj.loop.record import Layout, standard_layout
from rlfj.loop.sim import DesiredTask
from rlfj.model.faults import FaultSet, build_faults
from rlfj.model.kinematics import TaskSpace, solve_ik
from rlfj.model.plant import FlexibleJointPlant
from rlfj.model.robot import RobotModel
from rlfj.model.trajectories import Constant, Trajectory, WaypointsTrajectory, make_trajectory
from rlfj.scenario.load import Scenario


@dataclass
class Built:
    """Everything a run needs, assembled from a scenario (exposed for tests and benchmarks)."""

    scenario: Scenario
    model: RobotModel
    plant: FlexibleJointPlant
    task_true: TaskSpace
    controller: Any
    desired: DesiredTask
    layout: Layout
    decimation: int
    theta0: np.ndarray
    faults: FaultSet | None = None


def build(scn: Scenario) -> Built:
    """Assemble plant, task space, desired trajectory and controller; solve the initial IK.

    Everything ``rlfj run`` checks before its first step happens here (``rlfj validate`` calls
    it too): the robot description, the joint, task, trajectory, controller and fault keys,
    the initial IK, and a J_a that is singular at t = 0. Problems of independent parts are
    reported together, as one :class:`ScenarioError` of ``FILE:LINE:COL: key: message`` items."""
    spec = scn.spec
    robot = spec.robot
    checks = _Checks()
    model = load_model(scn)
    with _default_key("robot.joints"):
        K, D, B = per_joint(scn, model, checks.errors)
    n = model.ndof
    plant = FlexibleJointPlant(model, K, D, B, robot.gravity, spec.simulation.dt)
    task_true = task_ctrl = None
    with checks.stage("task"):
        task_true, task_ctrl = (
            _task_space(spec, plant.kinematics, model),
            _task_space(spec, model.kinematics_clone(), model),
        )
    q0 = np.zeros(n) if robot.initial.q is None else np.asarray(robot.initial.q, dtype=float)
    q0_ok = q0.shape == (n,)
    if not q0_ok:
        checks.errors.append(
            ModelError(
                f"has {q0.size} values but the arm has {n} actuated joints "
                f"({', '.join(model.joint_names)})",
                key="robot.initial.q",
            )
        )
    traj = _trajectory(scn, model, task_ctrl, checks)
    if traj is not None and task_ctrl is not None:
        for a in traj.axes:
            if a not in task_ctrl.names:
                checks.errors.append(
                    ModelError(
                        f"trajectory axis '{a}' is not a task coordinate "
                        f"({', '.join(task_ctrl.names)})",
                        key="trajectory.axes",
                    )
                )
    decimation = int(round(1.0 / (spec.controller.rate * spec.simulation.dt)))
    ctrl_cls = None
    with checks.stage("controller"):
        ctrl_cls = controller_factory(spec.controller.type)
        ctrl_cls.check_spec(spec.controller)
    faults = None
    with checks.stage("faults"):
        # fault i draws from its own stream default_rng([seed, i]): adding a fault changes no
        # other
        faults = build_faults(
            spec.faults,
            plant,
            model.joint_names,
            spec.simulation.seed,
            1.0 / spec.controller.rate,
        )
    checks.raise_if_any(scn)  # the initial state needs all of the above
    assert task_true is not None and task_ctrl is not None and ctrl_cls is not None
    assert faults is not None
    desired, theta0 = _initial_state(scn, model, task_ctrl, traj, q0, checks)
    plant.reset(theta0)
    nominal = None
    if ctrl_cls.needs_model:  # a model of its own, never the plant's skeleton
        from rlfj.controllers.nominal import build_nominal_model

        with checks.stage("controller.model"):
            nominal = build_nominal_model(scn, model, K, D, B)
    checks.raise_if_any(scn)
    ctx = ControllerContext(
        task=task_ctrl,
        joint_names=model.joint_names,
        coordinates=task_ctrl.names,
        rate_hz=spec.controller.rate,
        plant_params={"stiffness": K, "damping": D, "rotor_inertia": B},
        model=nominal,
        base_dir=scn.base_dir,
    )
    with checks.stage("controller"):
        controller = ctrl_cls(ctx)
    checks.raise_if_any(scn)
    layout = standard_layout(
        model.joint_names,
        task_ctrl.names,
        model.link_names,
        [*controller.diagnostic_groups(), *faults.groups()],
    )
    return Built(
        scn, model, plant, task_true, controller, desired, layout, decimation, theta0, faults
    )


def load_model(scn: Scenario) -> RobotModel:
    """The robot of ``robot.*`` (a problem with it stops the build: nothing else can be
    checked without the model)."""
    robot = scn.spec.robot
    packages = {k: scn.resolve_path(v) for k, v in robot.packages.items()}
    both = [name for name in (robot.actuated or []) if name in robot.locked]
    try:
        if both:  # (the library locks them; a scenario that says both means neither)
            raise ModelError(
                f"joint{'s' if len(both) > 1 else ''} {', '.join(repr(b) for b in both)} "
                "cannot be both actuated (robot.actuated) and locked (robot.locked)",
                key="robot.locked",
            )
        with _default_key("robot.urdf"):
            density = robot.inertia_from_meshes.density if robot.inertia_from_meshes else None
            return RobotModel(
                scn.resolve_path(robot.urdf),
                packages,
                robot.actuated,
                robot.locked,
                xacro_args=robot.xacro_args,
                inertia_from_meshes=density,
            )
    except ModelError as exc:
        raise ScenarioError([_model_error_item(scn, exc)]) from None


def per_joint(
    scn: Scenario, model: RobotModel, errors: list[ModelError] | None = None
) -> tuple[list[float], list[float], list[float]]:
    """K, D, B of every actuated joint (``robot.joints``: the default, then per-joint keys).
    A key that names no actuated joint is an error (appended to ``errors`` when given, else
    raised); the values are then those of the other keys."""
    joints = scn.spec.robot.joints
    d = joints.default
    overrides = joints.overrides()
    for name in overrides:
        if name not in model.joint_names:
            why = (
                f"joint '{name}' of {model.urdf_path.name} is not actuated (locked: "
                f"{', '.join(model.locked)})"
                if name in model.locked
                else f"not an actuated joint of {model.urdf_path.name}"
                f"{did_you_mean(name, model.joint_names)}"
            )
            err = ModelError(why, key=f"robot.joints.{name}")
            if errors is None:
                raise err
            errors.append(err)
    K, D, B = [], [], []
    for name in model.joint_names:
        o = overrides.get(name)
        K.append(o.stiffness if o and o.stiffness is not None else d.stiffness)
        D.append(o.damping if o and o.damping is not None else d.damping)
        B.append(o.rotor_inertia if o and o.rotor_inertia is not None else d.rotor_inertia)
    return K, D, B


def _task_space(spec: Any, kin: Any, model: RobotModel) -> TaskSpace:
    return TaskSpace(
        kin, model.joint_names, spec.task.frame, spec.task.coordinates, spec.task.augment
    )


def _trajectory(
    scn: Scenario, model: RobotModel, task: TaskSpace | None, checks: _Checks
) -> Trajectory | None:
    """The desired trajectory of ``trajectory:`` (None without one). Recorded joint positions
    become x_d through the forward kinematics of a task space of its own (the same frame and
    coordinates as ``task``, on a kinematic model of its own); a problem of theirs is an error
    at its ``trajectory`` key."""
    spec = scn.spec
    if spec.trajectory is None:
        return None
    if getattr(spec.trajectory, "signal", "task") != "joints":
        return make_trajectory(spec.trajectory, scn.base_dir)
    if task is None:  # the task's own error says why
        return None
    traj = None
    with checks.stage("trajectory"):
        fk = _task_space(spec, model.kinematics_clone(), model)
        traj = make_trajectory(spec.trajectory, scn.base_dir, fk)
    return traj


def _augment_trajectories(augment: Sequence[Any]) -> list[Trajectory]:
    """The 1-D desired paths of the augmentations that have ``desired:``."""
    out: list[Trajectory] = []
    for a in augment:
        d = a.desired
        if d is None:
            continue
        if isinstance(d, (int, float)):
            out.append(Constant((a.name,), [float(d)]))
        else:
            out.append(WaypointsTrajectory((a.name,), d.times, [[p] for p in d.points]))
    return out


def _initial_state(
    scn: Scenario,
    model: RobotModel,
    task: TaskSpace,
    traj: Trajectory | None,
    q0: np.ndarray,
    checks: _Checks,
) -> tuple[DesiredTask, np.ndarray]:
    """x_d and theta(0): the full augmented task at x_d(0), the coordinates the trajectory does
    not give held at h_a(initial.q), by the initial IK; J_a(theta(0)) must be regular."""
    spec = scn.spec
    x_init, _, _ = task.at(q0)
    desired = DesiredTask(
        task.names, traj, hold=x_init, extra=_augment_trajectories(spec.task.augment)
    )
    xd0 = desired.evaluate(0.0)[0].copy()
    theta0 = q0
    with checks.stage("robot.initial.q"):
        try:
            theta0 = solve_ik(task, q0, xd0)
        except ModelError as exc:
            raise ModelError(str(exc) + _beyond_reach(model, task, xd0)) from None
        _check_regular(task, theta0, spec.task.singularity_threshold)
    checks.raise_if_any(scn)
    return desired, theta0


def _beyond_reach(model: RobotModel, task: TaskSpace, xd0: np.ndarray) -> str:
    """For an initial IK that failed: where x_d(0)'s point lies against the arm's reach (the
    sum of the distances between the joints of the task frame's chain, from the first
    actuated one, and from the last one to the frame), in the task's position coordinates
    (a distance in some of x, y, z is a lower bound of the distance itself)."""
    names = list(task.names)
    axes = [c for c in "xyz" if c in names]
    if not axes:
        return ""
    reach = model.reach(task.frame)
    if reach is None:
        return ""
    point = np.array([xd0[names.index(c)] for c in axes])
    center = np.array([reach.center["xyz".index(c)] for c in axes])
    dist = float(np.linalg.norm(point - center))
    p = ", ".join(f"{v:.4g}" for v in point)
    c = ", ".join(f"{v:.4g}" for v in center)
    coords = "".join(axes)
    if dist > reach.radius:
        return (
            f"; the point ({coords}) = ({p}) is {dist:.4g} m from joint '{reach.joint}' at "
            f"({c}), beyond the arm's reach of {reach.radius:.4g} m: move the trajectory "
            "within it"
        )
    return (
        f"; the point ({coords}) = ({p}) is within the arm's reach ({dist:.4g} of "
        f"{reach.radius:.4g} m from joint '{reach.joint}')"
    )


def _check_regular(task: TaskSpace, theta0: np.ndarray, threshold: float) -> None:
    """J_a(theta0) must have full rank (sigma_min at or above task.singularity_threshold)."""
    _x, J, _ = task.at(theta0)
    sv = np.linalg.svd(J, compute_uv=False)
    if sv[-1] < threshold:
        q = ", ".join(f"{v:.4g}" for v in theta0)
        rank = int(np.sum(sv >= threshold))
        raise ModelError(
            f"J_a is singular at t = 0: sigma_min(J_a) = {sv[-1]:.3g} < "
            f"task.singularity_threshold = {threshold:g} (rank {rank} of {J.shape[0]}) at "
            f"theta = [{q}]; choose another initial.q, or other task coordinates or "
            "augmentations",
            key="robot.initial.q",
        )


class _Checks:
    """Errors of independent build stages, collected so that a scenario's problems are all
    reported at once (``with checks.stage(key): ...`` records a ModelError and goes on)."""

    def __init__(self) -> None:
        self.errors: list[ModelError] = []

    @contextmanager
    def stage(self, key: str):
        try:
            with _default_key(key):
                yield
        except ModelError as exc:
            self.errors.append(exc)

    def raise_if_any(self, scn: Scenario) -> None:
        if self.errors:
            items = [_model_error_item(scn, e) for e in self.errors]
            raise ScenarioError(list(dict.fromkeys(items)))


def _model_error_item(scn: Scenario, exc: ModelError) -> ErrorItem:
    """An error from build as FILE:LINE:COL: key: message, at the scenario key it belongs to."""
    key = exc.key
    key_path = getattr(exc, "key_path", None)  # faults give a tuple
    if key_path and not key:
        key = ".".join(map(str, key_path))
    message = getattr(exc, "reason", None) or str(exc)
    if key and message.startswith(f"{key}: "):
        message = message[len(key) + 2 :]
    line, col = scn.position(key) if key else (None, None)
    if line is None:
        line, col = scn.position("name") if "name" in scn.positions else (1, 1)
    return ErrorItem(str(scn.path), line, col, key or "", message)


@contextmanager
def _default_key(key: str):
    """Give a ModelError raised inside without a scenario key this one."""
    try:
        yield
    except ModelError as exc:
        if not exc.key and not getattr(exc, "key_path", None):
            exc.key = key
        raise


def reset_controller(b: Built) -> None:
    """Reset the built controller for a run: ``controller.reset`` with the scenario's
    ``controller`` section and a generator seeded by ``simulation.seed``. A ModelError it raises
    is a :class:`ScenarioError` at its key (``controller`` when it names none)."""
    scn = b.scenario
    rng = np.random.default_rng(scn.spec.simulation.seed)
    try:
        with _default_key("controller"):
            b.controller.reset(scn.spec.controller, rng)
    except ModelError as exc:
        raise ScenarioError([_model_error_item(scn, exc)]) from None


#: semi-implicit Euler resolves an oscillation well below this omega*dt (frequency error
#: about (omega*dt)^2 / 24, 1 % at 0.5)
ACCURATE_OMEGA_DT = 0.5


def _round_down(v: float, digits: int = 2) -> float:
    """``v`` rounded down to ``digits`` significant digits."""
    if v <= 0 or not math.isfinite(v):
        return v
    scale = 10.0 ** (math.floor(math.log10(v)) - digits + 1)
    return math.floor(v / scale * (1 + 1e-12)) * scale


def integration_warnings(plant: FlexibleJointPlant, joint_names: Sequence[str]) -> list[str]:
    """Joints whose spring the fixed step cannot integrate, at the plant's current state.

    Joint i, with the other joints held, is a two-inertia oscillator: phi_i - theta_i rings at
    omega_i = sqrt(K_i (1/B_i + 1/I_i)), I_i = M_ii(theta) the link inertia the joint sees,
    and the damper makes it decay at c_i = D_i (1/B_i + 1/I_i). The plant's semi-implicit
    Euler step (spring and damper forces from the start of the step) is stable for
    (omega dt)^2 + 2 c dt < 4, i.e. dt < 4 / (sqrt(c^2 + 4 omega^2) + c), and accurate for
    dt <~ 0.5 / max(omega, c) (omega dt = 0.5: a 1 % frequency error). One message per joint
    that is not, naming the term that sets its limit: the stiffness against the lighter of the
    two inertias, or the damping.
    """
    dt = plant.dt
    inertia = np.diag(plant.mass_matrix())
    out = []
    for name, k, d, b_rot, i_link in zip(
        joint_names, plant.K, plant.D, plant.B, inertia, strict=True
    ):
        if not i_link > 0:
            out.append(
                f"integration: joint {name}: the link inertia it sees is {i_link:.3g} "
                "kg*m^2 at the initial configuration; its spring cannot be integrated"
            )
            continue
        inv_m = 1.0 / b_rot + 1.0 / i_link
        omega = math.sqrt(k * inv_m)
        c = d * inv_m
        w_dt = omega * dt
        dt_stable = 4.0 / (math.sqrt(c * c + 4 * omega * omega) + c)
        dt_accurate = _round_down(ACCURATE_OMEGA_DT / max(omega, c))  # advice: a safe side
        if dt < dt_accurate:
            continue
        lighter = f"rotor B = {b_rot:.3g}" if b_rot < i_link else f"link I = {i_link:.3g}"
        limit = (
            f"the stiffness K = {k:.3g} N*m/rad against the lighter inertia, the {lighter} kg*m^2"
            if omega >= c
            else f"the damping D = {d:.3g} N*m*s/rad against the lighter inertia, the "
            f"{lighter} kg*m^2"
        )
        what = (
            f"integration: joint {name}: sqrt(K(1/B + 1/I))*dt = {w_dt:.3g} (K = {k:.3g}, "
            f"D = {d:.3g}, B = {b_rot:.3g}, I = {i_link:.3g} kg*m^2, dt = {dt:.3g} s)"
        )
        if dt >= dt_stable:
            out.append(
                f"{what}: semi-implicit Euler is unstable at this step (the limit is set by "
                f"{limit}): it is stable for dt < {dt_stable:.3g} s and accurate for dt <= "
                f"{dt_accurate:.2g} s"
            )
        else:
            out.append(
                f"{what}: the integration is inaccurate (the limit is set by {limit}; the "
                f"joint's oscillation at {omega / (2 * math.pi):.3g} Hz gets "
                f"{2 * math.pi / w_dt:.3g} steps per period): it is accurate for dt <= "
                f"{dt_accurate:.2g} s and stable for dt < {dt_stable:.3g} s"
            )
    return out


def dartpy_version() -> str:
    """dartpy's ``__version__`` (a run's provenance), "unknown" when it has none."""
    import dartpy

    return getattr(dartpy, "__version__", "unknown")
