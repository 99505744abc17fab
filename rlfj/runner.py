"""Run one scenario end to end: build the plant, task space, trajectory and controller, run
the loop into the sinks, evaluate the criteria, and write ``summary.json``."""

from __future__ import annotations

import math
import os
import platform
import signal
import threading
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rlfj import __version__
from rlfj.controllers.base import ControllerContext, controller_factory
from rlfj.verdicts.criteria import CriterionResult, evaluate_criteria, lap_coverage_warnings, run_metrics
from rlfj.errors import ErrorItem, ModelError, ScenarioError, did_you_mean
from rlfj.model.faults import FaultSet, build_faults
from rlfj._accel.forked import ChildError, Forked
from rlfj.outputs.jsonio import write_json_atomic
from rlfj.model.kinematics import TaskSpace, solve_ik
from rlfj.verdicts.outcome import RunSummary, Status, expected_outcome_met
from rlfj.loop.record import Layout, Recorder, standard_layout
from rlfj.model.robot import RobotModel
from rlfj.model.plant import FlexibleJointPlant
from rlfj.scenario.load import Scenario, load_scenario
from rlfj.loop.sim import DesiredTask, Interrupted, LoopResult, simulate
from rlfj.outputs.sinks.base import RunInfo, RunOutcome, Sink
from rlfj.outputs.sinks.process import SinkProcess
from rlfj.model.trajectories import Constant, Trajectory, WaypointsTrajectory, make_trajectory


@dataclass
class RunResult:
    """The outcome of one run: verdict, metrics, timing and the recorded signals."""

    scenario: Scenario
    status: Status  # one of RUN_STATUSES
    passed: bool
    message: str
    criteria: list[CriterionResult]
    metrics: dict[str, float | None]
    timing: dict[str, Any]  # numbers, and loop_body
    layout: Layout
    recorder: Recorder
    loop: LoopResult
    out_dir: Path | None = None
    summary: dict[str, Any] = field(default_factory=dict)

    def to_pandas(self):  # -> pandas.DataFrame
        return self.recorder.columns_frame()

    @property
    def t(self) -> np.ndarray:
        return self.recorder.t[: self.recorder.n]

    def signal(self, group: str) -> np.ndarray:
        return self.recorder.signal(group)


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


def _per_joint(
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


def build(scn: Scenario) -> Built:
    """Assemble plant, task space, desired trajectory and controller; solve the initial IK.

    Everything ``rlfj run`` checks before its first step happens here (``rlfj validate`` calls
    it too): the robot description, the joint, task, trajectory, controller and fault keys,
    the initial IK, and a J_a that is singular at t = 0. Problems of independent parts are
    reported together, as one :class:`ScenarioError` of ``FILE:LINE:COL: key: message`` items."""
    spec = scn.spec
    robot = spec.robot
    checks = _Checks()
    model = _load_model(scn)
    with _default_key("robot.joints"):
        K, D, B = _per_joint(scn, model, checks.errors)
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
    traj = make_trajectory(spec.trajectory) if spec.trajectory is not None else None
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


def _load_model(scn: Scenario) -> RobotModel:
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


def _task_space(spec: Any, kin: Any, model: RobotModel) -> TaskSpace:
    return TaskSpace(
        kin, model.joint_names, spec.task.frame, spec.task.coordinates, spec.task.augment
    )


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


def _versions() -> dict[str, str]:
    import dartpy

    return {
        "rlfj": __version__,
        "dartpy": getattr(dartpy, "__version__", "unknown"),
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


SinkFactory = Callable[[Path], Sink]


def default_sinks(out_dir: Path) -> list[Sink]:
    """The outputs every run writes: run.mcap and run.rrd (by a writer process when this
    process may fork one, see :mod:`rlfj.outputs.sinks.process`)."""
    from rlfj.outputs.sinks.mcap_sink import McapSink
    from rlfj.outputs.sinks.process import can_fork_writer
    from rlfj.outputs.sinks.rerun_sink import RerunSink

    factories = [lambda: McapSink(out_dir / "run.mcap"), lambda: RerunSink(out_dir / "run.rrd")]
    if can_fork_writer():  # written in a process of their own, beside the loop
        return [SinkProcess(factories, (McapSink, RerunSink))]
    return [make() for make in factories]


class _StopRequest:
    """What SIGINT / SIGTERM do while a run is in progress (see :func:`_stop_on_signals`)."""

    def __init__(self) -> None:
        self.flag = [False]  # polled by the loop after control samples
        self.finishing = False  # the loop is over: the files are being finished

    def __call__(self, signum: int, frame: Any) -> None:  # noqa: ARG002
        if self.flag[0] and not self.finishing:  # a second signal: stop at once
            raise KeyboardInterrupt() if signum == signal.SIGINT else Interrupted()
        self.flag[0] = True


@contextmanager
def _stop_on_signals():
    """While a run is in progress (main thread only), SIGINT and SIGTERM ask the loop to stop:
    it ends at the next control sample with status ``interrupted`` and the sinks finish their
    files. A second signal before the loop is over raises at once; a signal while the files
    are being finished does not cut them short (the run returns as it ended). An ignored
    SIGINT (a suite's worker: Ctrl-C goes to the coordinator) stays ignored."""
    import threading

    req = _StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield req
        return
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) is not signal.SIG_IGN:
            old[sig] = signal.signal(sig, req)
    try:
        yield req
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def run_scenario(
    scenario: str | Path | Scenario,
    out_dir: str | Path | None = None,
    *,
    sinks: Sequence[Sink] | None = None,
    write_outputs: bool = True,
    report: bool = True,
    wall_budget_s: float | None = None,
    pose_rate_hz: float = 100.0,
    batch_size: int = 1000,
    memory_limit_mb: float = 256.0,
    compiled_body: bool = True,
    link_thread: bool | None = None,
    overrides: Sequence[str] = (),
    announce: Callable[[str], None] | None = None,
    on_theory: Callable[[list[dict[str, Any]]], None] | None = None,
) -> RunResult:
    """Run a scenario. With ``write_outputs`` (default) the run's folder gets summary.json,
    run.mcap, run.rrd and the report; ``sinks`` replaces the default MCAP/rerun writers.

    A run whose full record would exceed ``memory_limit_mb`` keeps in memory only what its
    criteria and metrics need (``RunResult.signal`` of another group then says so): memory
    stays flat in simulated time, and run.mcap is the complete record. ``compiled_body=False``
    runs the Python loop instead of the compiled loop body (see :func:`rlfj.loop.sim.simulate`).
    ``link_thread``: whether the compiled body may make DART's link steps on a thread of their
    own beside the control samples (:mod:`rlfj.model.link_thread`; the same states, bit for
    bit); None (the default) lets it where this run has the machine's second core to itself
    (:func:`link_thread_allowed`), False never, True wherever it can.


    ``overrides`` are ``key.path=value`` strings (the value read as YAML), applied as
    ``rlfj run --set`` applies them: ``overrides=["controller.gains.beta=200"]``.
    ``announce`` gets each line that should be seen before the loop starts (the integration
    warnings); ``on_theory`` gets the theory findings (the closed-loop prediction among them)
    before the loop starts (``rlfj run`` prints both)."""
    scn = _scenario_with(scenario, overrides)
    spec = scn.spec
    b = build(scn)
    out: Path | None = None
    if write_outputs:
        out = Path(out_dir) if out_dir is not None else Path("reports") / spec.name
        out.mkdir(parents=True, exist_ok=True)
    active: list[Sink] = (
        list(sinks) if sinks is not None else (default_sinks(out) if out is not None else [])
    )
    pose_every = max(1, int(round(spec.controller.rate / pose_rate_hz)))
    rec = _recorder(spec, b, pose_every, batch_size, memory_limit_mb)
    rng = np.random.default_rng(spec.simulation.seed)
    try:
        with _default_key("controller"):
            b.controller.reset(spec.controller, rng)
    except ModelError as exc:
        raise ScenarioError([_model_error_item(scn, exc)]) from None
    budgets = [v for v in (wall_budget_s, spec.simulation.wall_timeout) if v is not None]
    warnings = integration_warnings(b.plant, b.model.joint_names)  # at the initial state
    warnings += [f"window: {k}: {m}" for k, m in lap_coverage_warnings(spec)]
    if announce is not None:
        for w in warnings:
            announce(f"warning: {w}")
    analysis: Forked | None = None
    verdict: Any = None
    if on_theory is None and _has_closed_loop_analysis(b):  # made beside the loop
        analysis = _closed_loop_beside(scn, b, rec)
    else:
        verdict = _closed_loop(scn, b)  # the prediction, before the run
        if on_theory is not None:
            on_theory(_theory(scn, b, verdict))
    info = _run_info(scn, b, active)
    loop_options = {
        "pose_every": pose_every,
        "batch_size": batch_size,
        "wall_budget_s": min(budgets) if budgets else None,
        "compiled_body": compiled_body,
        "link_thread": _link_thread_when(active, analysis, link_thread if compiled_body else False),
    }
    try:
        result = _run_loop(
            scn, b, rec, active, info, out, warnings, analysis, verdict, loop_options
        )
    finally:
        if analysis is not None:
            analysis.cancel()  # (a run that raised: the child is not waited for)
    if out is not None:
        _write_outputs(out, result, active, report)
    return result


#: the environment variable that keeps DART's link step in the loop's thread ("0")
LINK_THREAD_ENV = "RLFJ_LINK_THREAD"


def link_thread_allowed(active: Sequence[Sink], link_thread: bool | None = None) -> bool:
    """Whether the loop may make DART's link steps on a thread of their own. That thread and
    the loop both spin, so by default (``link_thread`` None) only where they have two cores to
    themselves: the process may run on two CPUs or more, runs no other Python thread (a Dask
    worker's cases, a program's own threads), this run starts no writer process (its outputs)
    and :data:`LINK_THREAD_ENV` is not "0". ``link_thread`` True skips these checks."""
    if link_thread is not None:
        return link_thread
    if os.environ.get(LINK_THREAD_ENV, "1") == "0":
        return False
    if any(isinstance(s, SinkProcess) for s in active):
        return False
    return threading.active_count() == 1 and _cpus() >= 2


def _link_thread_when(
    active: Sequence[Sink], analysis: Forked | None, link_thread: bool | None
) -> Callable[[], bool] | None:
    """The loop's ``link_thread`` (:attr:`rlfj.loop.sim.LoopOptions.link_thread`): None where it is
    not allowed (:func:`link_thread_allowed`); else once the closed-loop prediction's child
    (which has the second core until then) has ended."""
    if not link_thread_allowed(active, link_thread):
        return None
    if analysis is None:
        return lambda: True
    return lambda: not analysis.busy()


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _run_loop(
    scn: Scenario,
    b: Built,
    rec: Recorder,
    active: Sequence[Sink],
    info: RunInfo,
    out: Path | None,
    warnings: Sequence[str],
    analysis: Forked | None,
    verdict: Any,
    options: dict[str, Any],
) -> RunResult:
    """The loop with the sinks started around it and a stop on signals, then the run's
    evaluation (with the closed-loop prediction, from ``analysis`` when it was made beside
    the loop)."""
    spec = scn.spec
    with _stop_on_signals() as stop:
        started: list[Sink] = []
        try:
            for s in active:
                if isinstance(s, SinkProcess):  # the writer reads batches, never the record
                    s.private_arrays = (rec.matrix, rec.t, rec.poses)
                s.start(info)
                started.append(s)
            loop = _simulate(b, rec, active, stop=stop.flag, **options)
        except (KeyboardInterrupt, Interrupted):
            loop = LoopResult(
                Status.INTERRUPTED,
                "interrupted",
                rec.n,
                b.plant.steps,
                b.plant.steps * spec.simulation.dt,
            )
        stop.finishing = True
        for s in started:  # the sinks write out what they hold while the run is evaluated
            s.flush()
        if analysis is not None:
            verdict = _analysis_result(analysis)
        theory = _theory(scn, b, verdict)
        stability = None if verdict is None or isinstance(verdict, str) else verdict.to_dict()
        result = _conclude(scn, b, rec, loop, out, theory, warnings, stability)
        outcome = RunOutcome(result.status, result.passed, result.summary)
        for s in started:
            s.finish(outcome)
    return result


def _recorder(
    spec: Any, b: Built, pose_every: int, batch_size: int, memory_limit_mb: float
) -> Recorder:
    """The run's recorder: the whole record, or for a run whose record would pass
    ``memory_limit_mb`` a live block for the sinks and, for the whole run, only what the
    criteria and metrics read (and s, for the post-run f_m estimate of the theory check);
    run.mcap (when written) holds everything."""
    n_samples = int(math.ceil(round(spec.simulation.duration / spec.simulation.dt) / b.decimation))
    if n_samples * b.layout.width * 8 <= memory_limit_mb * 2**20:
        return Recorder(b.layout, n_samples, n_samples // pose_every + 2)
    keep = {"e_norm", "u", "sigma_min", "s"}
    keep |= {str(getattr(c, "signal", "")) for c in spec.criteria}
    return Recorder(
        b.layout,
        n_samples,
        n_samples // pose_every + 2,
        live_rows=batch_size + 1,
        retain=frozenset(keep),
    )


def _run_info(scn: Scenario, b: Built, active: Sequence[Sink]) -> RunInfo:
    """What the sinks are told as they start."""
    spec = scn.spec
    return RunInfo(
        scenario_name=spec.name,
        scenario_yaml=scn.resolved_yaml() if active else "",  # for the sinks only
        scenario_sha256=scn.sha256,
        layout=b.layout,
        urdf_path=b.model.urdf_path,
        urdf_text=b.model.urdf_text,
        urdf=b.model.info,
        package_dirs=b.model.package_dirs,
        versions=_versions(),
        criteria=[c.model_dump() for c in spec.criteria],
        control_rate_hz=spec.controller.rate,
        duration_s=spec.simulation.duration,
        gravity=spec.robot.gravity,
    )


def _simulate(b: Built, rec: Recorder, sinks: Sequence[Sink], **options: Any) -> LoopResult:
    """:func:`rlfj.loop.sim.simulate` of a built scenario (its clocks, faults, p_d axes and every
    link's pose)."""
    spec = b.scenario.spec
    frame_pos = [(("xyz".index(c)), i) for i, c in enumerate(spec.task.coordinates) if c in "xyz"]
    return simulate(
        b.plant,
        b.controller,
        b.desired,
        b.task_true,
        rec,
        sinks,
        duration=spec.simulation.duration,
        decimation=b.decimation,
        singularity_threshold=spec.task.singularity_threshold,
        pose_links=list(range(len(b.model.link_names))),
        ee_axes=frame_pos,
        faults=b.faults,
        **options,
    )


def _write_outputs(out: Path, result: RunResult, active: Sequence[Sink], report: bool) -> None:
    """summary.json, and the report when a sink wrote the MCAP log it is rendered from."""
    write_json_atomic(out / "summary.json", result.summary)
    from rlfj.outputs.sinks.mcap_sink import McapSink

    if report and any(
        isinstance(s, McapSink) or McapSink in getattr(s, "sink_types", ()) for s in active
    ):
        from rlfj.outputs.report import render_report

        render_report(out)


def _scenario_with(scenario: str | Path | Scenario, overrides: Sequence[str]) -> Scenario:
    """The scenario to run: loaded from a path, or given, with ``overrides`` applied."""
    if not isinstance(scenario, Scenario):
        return load_scenario(scenario, overrides)
    if not overrides:
        return scenario
    from rlfj.scenario.load import apply_overrides, parse_override

    return apply_overrides(scenario, [parse_override(o) for o in overrides])


def _conclude(
    scn: Scenario,
    b: Built,
    rec: Recorder,
    loop: LoopResult,
    out: Path | None,
    theory: list[dict[str, Any]] | None = None,
    warnings: Sequence[str] = (),
    stability: dict[str, Any] | None = None,
) -> RunResult:
    t = rec.t[: rec.n]
    kept = rec.retained()
    crit = evaluate_criteria(scn.spec.criteria, t, kept)
    metrics = run_metrics(t, kept)
    all_pass = all(c.passed for c in crit)
    loop_status = Status(loop.status)
    if loop_status == Status.COMPLETED:
        status = Status.PASSED if all_pass else Status.FAILED
    else:
        status = loop_status
    passed = status == Status.PASSED
    # the steps up to where the run stopped (a divergence found at a batch's check stops the
    # record at its sample, after the loop has stepped on to the end of the batch)
    steps_taken = min(loop.physics_steps, int(round(loop.sim_time_s / scn.spec.simulation.dt)))
    timing = {
        "sim_time_s": loop.sim_time_s,
        "wall_time_s": loop.wall_time_s,
        "physics_steps": steps_taken,
        "realtime_factor": loop.sim_time_s / loop.wall_time_s if loop.wall_time_s > 0 else 0.0,
        "loop_body": loop.body,
        "dart_calls": loop.dart_calls,
        "link_thread_steps": loop.link_thread_steps,
    }
    summary = RunSummary(
        scenario=scn.spec.name,
        passed=passed,
        status=status,
        message=loop.message,
        expect=scn.spec.expect,
        # what a suite counts the run by
        expected_outcome_met=expected_outcome_met(scn.spec.expect, status),
        criteria=[c.to_dict() for c in crit],
        metrics=metrics,
        timing=timing,
        theory=_after_run(scn, b, t, kept, _theory(scn, b) if theory is None else theory),
        scenario_sha256=scn.sha256,
        scenario_file=str(scn.path),
        events=[
            {"t": e.t, "kind": e.kind, "name": e.name, "detail": e.detail} for e in loop.events
        ],
        warnings=list(warnings)
        + [f"robot.inertia_from_meshes: {c.words()}" for c in b.model.computed_inertia],
        stability=stability,
        extra=(
            {"computed_inertia": [c.to_dict() for c in b.model.computed_inertia]}
            if b.model.computed_inertia
            else {}
        ),
    ).to_dict()
    return RunResult(
        scn, status, passed, loop.message, crit, metrics, timing, b.layout, rec, loop, out, summary
    )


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


def _theory(scn: Scenario, b: Built, closed_loop: Any = None) -> list[dict[str, Any]]:
    """The controller's theory check (its class's ``theory_findings``, as
    rlfj.controllers.theory.theory_check), for the summary and report."""
    params = {**b.controller.context.plant_params, "joint_names": list(b.model.joint_names)}
    findings = type(b.controller).theory_findings(scn.spec.controller, params, closed_loop)
    return [f.to_dict() for f in findings]


def _after_run(
    scn: Scenario,
    b: Built,
    t: np.ndarray,
    kept: dict[str, np.ndarray],
    findings: list[dict[str, Any]],
) -> list[dict[str, Any]]:
    """The findings with what the log tells after the run (the controller's
    ``after_run_findings``; the paper's: rlfj.controllers.robust_bound, f_m against b)."""
    params = {**b.controller.context.plant_params, "joint_names": list(b.model.joint_names)}
    return type(b.controller).after_run_findings(findings, scn.spec.controller, params, t, kept)


#: predictions this process has started beside a loop (:func:`_closed_loop_beside`)
_predictions_beside = 0


def _closed_loop_beside(scn: Scenario, b: Built, rec: Recorder) -> Forked:
    """The closed-loop prediction, made in a forked child beside the loop. From a process's
    second prediction on (a suite's, a sweep's, ``rlfj tune``'s), the kernels it calls from
    Python are loaded here first (:func:`rlfj.controllers.stability.load_kernels`), once, so that each
    child inherits them instead of loading them itself (which kept the other core from the
    loop's link thread for longer); a process that runs one scenario does not wait for them."""
    global _predictions_beside
    if _predictions_beside == 1:
        from rlfj.controllers.stability import load_kernels

        load_kernels(b)
    _predictions_beside += 1
    return Forked.start(_closed_loop, scn, b, private_arrays=(rec.matrix, rec.t, rec.poses))


def _has_closed_loop_analysis(b: Built) -> bool:
    """Whether the controller's class has a closed-loop analysis (the base class has none:
    nothing to make beside the loop)."""
    from rlfj.controllers.base import Controller

    def plain(method: Any) -> Any:
        return getattr(method, "__func__", method)

    return bool(
        plain(type(b.controller).closed_loop_analysis) is not plain(Controller.closed_loop_analysis)
    )


def _analysis_result(analysis: Forked) -> Any:
    """The closed-loop verdict made beside the loop (a string when its process failed, as
    :func:`_closed_loop` gives for an analysis that raised)."""
    try:
        return analysis.result()
    except ChildError as exc:
        last = str(exc).strip().splitlines()[-1:] or [""]
        return f"the closed-loop analysis could not run: {last[0]}"


def _closed_loop(scn: Scenario, b: Built) -> Any:
    """The linearised sampled closed loop's verdict (rlfj.controllers.stability) for a controller with
    that analysis (its class's ``closed_loop_analysis``: the paper's controller), at the built
    state (which it leaves as it was); a string when it cannot be formed; None for other
    controllers."""
    try:
        return type(b.controller).closed_loop_analysis(b)
    except Exception as exc:  # noqa: BLE001 - a prediction that fails must not stop the run
        return f"the closed-loop analysis could not run: {type(exc).__name__}: {exc}"
