"""A starting scenario for an arm rlfj has never seen (what ``rlfj init`` writes).

The rules, in order (each value is written into the scenario with a comment saying why):

- **Joints.** Every revolute or continuous joint is actuated, except gripper joints (names
  with ``gripper``, ``finger`` or ``jaw``; see :func:`rlfj.model.robot.is_gripper_joint`),
  which are locked like prismatic ones.
- **Tip.** The task frame is ``frame`` when given; else the link the last actuated joint moves,
  carried down fixed joints to a massless frame named like a tool frame (``tool0``, ``tcp``,
  ``ee``, ``eef``, ``end_effector``, ``flange``) when there is one.
- **Initial pose.** Of seeded random configurations inside the joint limits (and the zero
  configuration), the one with the tip above the first joint whose position Jacobian is best
  conditioned (largest sigma_min relative to the reach), discounted by gravity's pull on the
  joints (the arm sags until the adaptive f has learnt gravity).
- **Task.** Six joints: the tip's 6-D pose (x, y, z, roll, pitch, yaw); seven: the pose and,
  by configuration control, the arm angle of the links of joints 2, 4 and 6 (shoulder, elbow,
  wrist of an S-R-S arm); more: the pose and joint holds; fewer: the tip's position x, y, z
  with the other joints held by ``joint`` augmentations (the three joints that move the tip's
  position best are left free). The initial pose keeps the pitch away from +-pi/2.
- **Transmission.** With I_i = M_ii(theta_0) the link inertia joint i sees at the initial pose
  and I_max the largest: rotor inertia B_i = max(I_i, I_max / 10) (the reflected rotor is at
  least as heavy as the link it drives, as with geared arms), stiffness K_i = I_i Omega^2 with
  Omega = 2 pi 15 Hz (every link-side mode at 15 Hz, the rotor-link mode
  sqrt(K (1/B + 1/I)) between 15 and 21 Hz), damping D_i at 10 % of critical for the
  rotor-link mode.
- **Controller.** The paper's controller at 5 kHz, with the nominal stiffness
  K_hat_i = Omega^2 B_i / I_max: the torque loop's rate K_hat k_a / B is then the same at every
  joint (kappa = 300 1/s, k_a = kappa I_max / Omega^2), and a unit of T_d accelerates every
  joint alike, so one set of task-space gains (those of the shipped iiwa14 scenario) fits
  arms of any size.
- **Step.** dt = 2e-4 s (one physics step per control sample): the fastest rotor-link mode
  times dt stays far below the integration check's 0.5.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rlfj.errors import ModelError, UsageError, did_you_mean
from rlfj.model.robot import RobotModel

#: every link-side mode of the scaffold's joints [rad/s]
OMEGA = 2 * math.pi * 15.0
#: the torque loop's rate K_hat k_a / B [1/s]
KAPPA = 300.0
#: the lightest rotor against the heaviest link inertia
ROTOR_RATIO = 10.0
#: the transmission's damping, as a fraction of critical for the rotor-link mode
DAMPING_RATIO = 0.1
RATE_HZ = 5000.0
LAMBDA = 100.0
#: the initial pose's score: the weight of gravity's pull against conditioning
GRAVITY_WEIGHT = 0.3
#: the circle: its radius against the reach, its rate [rad/s], the ramp up to it [s]
CIRCLE_FRACTION = 0.05
CIRCLE_RATE = 1.5
RAMP_S = 1.0
#: the error ball: from SETTLE_S on (f has learnt gravity), BALL_FRACTION of the circle's radius
SETTLE_S = 2.0
BALL_FRACTION = 0.2
DT_S = 2.0e-4
TOOL_WORDS = ("tool0", "tcp", "eef", "end_effector", "ee", "flange", "tool")


@dataclass
class Scaffold:
    """A starting scenario (``data``, ready for YAML) and the facts it was made from."""

    data: dict[str, Any]
    model: RobotModel
    tip: str
    q0: np.ndarray
    reach: float
    link_inertia: np.ndarray
    notes: list[str] = field(default_factory=list)


def choose_tip(model: RobotModel) -> str:
    """The task frame of :mod:`this module's rules <rlfj.scenario.init>`."""
    info = model.info
    actuated = [j for j in info.joints if j.name in model.joint_names]
    if not actuated:
        raise ModelError(f"{model.urdf_path}: no actuated joint")
    children: dict[str, list[Any]] = {}
    for j in info.joints:
        children.setdefault(j.parent, []).append(j)
    # the deepest actuated joint: the one with the most actuated joints above it
    depth = {}
    for j in actuated:
        chain = model.chain(j.child)
        depth[j.name] = sum(1 for a in actuated if a.child in chain)
    last = max(actuated, key=lambda j: depth[j.name])
    tip = last.child
    # follow fixed joints (not locked ones: those carry fingers) to a tool-like massless frame
    best: str | None = None
    todo = [tip]
    while todo:
        link = todo.pop()
        for j in children.get(link, []):
            if j.type != "fixed":
                continue
            todo.append(j.child)
            if j.child not in info.inertial_links and _tool_rank(j.child) < len(TOOL_WORDS):
                if best is None or (_tool_rank(j.child), -len(model.chain(j.child))) < (
                    _tool_rank(best),
                    -len(model.chain(best)),
                ):
                    best = j.child
    return best or tip


def _tool_rank(link: str) -> int:
    """How much ``link``'s name says tool frame: the index of the first of
    :data:`TOOL_WORDS` it holds (as a word part), len(TOOL_WORDS) for none."""
    parts = set(link.lower().replace("-", "_").split("_"))
    for i, w in enumerate(TOOL_WORDS):
        if w in parts or (len(w) > 3 and w in link.lower()):
            return i
    return len(TOOL_WORDS)


def _limits(model: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = [], []
    for name in model.joint_names:
        j = model.info.joint(name)
        if j.lower is None or j.upper is None or j.upper - j.lower > 2 * math.pi:
            lo.append(-2.5)
            hi.append(2.5)
        else:
            mid, half = 0.5 * (j.lower + j.upper), 0.4 * (j.upper - j.lower)
            lo.append(mid - half)
            hi.append(mid + half)
    return np.array(lo), np.array(hi)


def _free_joints(jpos: np.ndarray) -> list[int]:
    """The (up to) three joints whose columns of the position Jacobian are best conditioned,
    chosen greedily."""
    free: list[int] = []
    for _ in range(min(3, jpos.shape[1])):
        rest = [j for j in range(jpos.shape[1]) if j not in free]
        free.append(
            max(rest, key=lambda j: np.linalg.svd(jpos[:, free + [j]], compute_uv=False)[-1])
        )
    return sorted(free)


def _conditioning(jpos: np.ndarray) -> float:
    cols = _free_joints(jpos)
    return float(np.linalg.svd(jpos[:, cols], compute_uv=False)[-1])


POSITION = ["x", "y", "z"]
POSE = ["x", "y", "z", "roll", "pitch", "yaw"]


def _task(model: RobotModel, n: int) -> tuple[list[str], list[dict[str, Any]]]:
    """The task coordinates and augmentations: the 6-D pose for six joints; for seven, the pose
    and the arm angle of the shoulder (the link of joint 2), elbow (joint 4) and wrist (joint 6)
    of an S-R-S arm; for more, the pose and joint holds chosen with the pose; for fewer, the
    position and joint holds (chosen at the initial pose)."""
    if n < 6:
        return POSITION, []
    if n == 6:
        return POSE, []
    if n == 7:
        child = {j.name: j.child for j in model.info.joints}
        names = model.joint_names
        return POSE, [
            {
                "name": "psi",
                "type": "arm_angle",
                "shoulder": child[names[1]],
                "elbow": child[names[3]],
                "wrist": child[names[5]],
            }
        ]
    return POSE, [{"name": f"hold_{j}", "type": "joint", "joint": j} for j in model.joint_names[6:]]


def scaffold(
    urdf: str | Path,
    packages: Mapping[str, str | Path] | None = None,
    frame: str | None = None,
    name: str | None = None,
    seed: int = 0,
    candidates: int = 256,
    position_only: bool = False,
) -> Scaffold:
    """A starting scenario for the arm of ``urdf`` (see the module docstring for the rules);
    ``position_only``: the tip's position and joint holds whatever the number of joints."""
    urdf = Path(urdf)
    pk = {k: Path(v) for k, v in (packages or {}).items()}
    model = RobotModel(urdf, pk)
    n = model.ndof
    tip = frame if frame is not None else choose_tip(model)
    if tip not in model.link_names:
        raise UsageError(
            f"unknown link '{tip}'{did_you_mean(tip, model.link_names)}", option="frame"
        )
    skel = model.skeleton.clone()
    body = skel.getBodyNode(tip)
    reach = model.reach(tip)
    radius = reach.radius if reach is not None else 1.0
    base_z = float(reach.center[2]) if reach is not None else 0.0
    coords, augment = _task(model, 0 if position_only else n)
    task = _task_space(model, tip, coords, augment)
    q0 = _initial_pose(model, tip, task, coords, radius, base_z, seed, candidates)
    zero = np.zeros(n)
    skel.setPositions(q0)
    skel.setVelocities(zero)
    inertia = np.diag(np.asarray(skel.getMassMatrix())).copy()
    if not np.all(inertia > 0):
        bad = [model.joint_names[i] for i in np.nonzero(~(inertia > 0))[0]]
        raise ModelError(f"{urdf}: joints {', '.join(bad)} move no inertia at the initial pose")
    jpos = np.asarray(skel.getWorldJacobian(body))[3:]
    tip0 = np.asarray(body.getWorldTransform().translation()).copy()
    circle_r = float(f"{CIRCLE_FRACTION * radius:.2g}")
    duration = round(SETTLE_S + 2 * math.pi / CIRCLE_RATE + 0.5, 1)  # a lap in the window
    if task is None:  # position and the joints that move it least held
        free = _free_joints(jpos)
        holds = [model.joint_names[j] for j in range(n) if j not in free]
        augment = [{"name": f"hold_{j}", "type": "joint", "joint": j} for j in holds]

    rotor, stiffness, damping, khat, ka = _transmission(inertia)

    def sig(v: float) -> float:
        return float(f"{v:.4g}")

    # |u|: twenty times the weight the joints hold, and five times the torque loop's first command
    # (T_d starts at zero while the springs hold the weight: E(0) = -K_hat g / K, s = lambda E)
    grav = np.abs(_gravity(model, q0))
    u_bound = 20.0 * float(grav.max()) + 5.0 * ka * LAMBDA * float(np.max(khat * grav / stiffness))
    u_bound += 1.0

    joints: dict[str, Any] = {
        "default": {
            "stiffness": sig(stiffness.max()),
            "damping": sig(damping.max()),
            "rotor_inertia": sig(rotor.max()),
        }
    }
    for jn, k, d, b in zip(model.joint_names, stiffness, damping, rotor, strict=True):
        joints[jn] = {"stiffness": sig(k), "damping": sig(d), "rotor_inertia": sig(b)}
    robot: dict[str, Any] = {"urdf": str(urdf)}
    if pk:
        robot["packages"] = {k: str(v) for k, v in pk.items()}
    robot["gravity"] = [0.0, 0.0, -9.81]
    if model.locked:
        robot["locked"] = list(model.locked)
    robot["joints"] = joints
    robot["initial"] = {"q": [float(v) for v in q0]}
    data: dict[str, Any] = {
        "name": name or f"{model.info.name or urdf.stem}_start",
        "description": f"A starting scenario for {urdf.name} (rlfj init): the tip {tip} draws "
        "a horizontal circle from its initial position.",
        "robot": robot,
        "task": {"frame": tip, "coordinates": list(coords), "augment": augment},
        "controller": {
            "type": "colbaugh_gallegos",
            "rate": RATE_HZ,
            "nominal_stiffness": [sig(v) for v in khat],
            "gains": {
                "k1": 0.1,
                "k2": 2.0,
                "gamma": 10.0,
                "ka": sig(ka),
                "epsilon": 1.0,
                "lambda": LAMBDA,
                "sigma": [0.01, 0.01, 0.01],
                "beta": [1000.0, 10.0, 10.0],
                "b": sig(ka),
                "f0": 0.0,
            },
        },
        "trajectory": {
            "type": "circle",
            "center": [round(float(tip0[0]) - circle_r, 4), round(float(tip0[1]), 4)],
            "radius": circle_r,
            "axes": ["x", "y"],
            "angular_velocity": CIRCLE_RATE,
            "ramp": RAMP_S,
            "start_angle": 0.0,
        },
        "simulation": {"duration": duration, "dt": DT_S},
        "criteria": [
            {
                "name": "tracking",
                "type": "error_ball",
                "after": SETTLE_S,
                "radius": sig(BALL_FRACTION * circle_r),
            },
            {
                "name": "torque",
                "type": "signal_bound",
                "signal": "u",
                "max_abs": sig(u_bound),
            },
        ],
    }
    return Scaffold(data, model, tip, q0, radius, inertia)


def _task_space(model: RobotModel, tip: str, coords: list[str], augment: list[dict[str, Any]]):
    """The task space of the pose tasks, to score initial poses by; None for the position
    task (scored by its position Jacobian)."""
    if coords == POSITION:
        return None
    from types import SimpleNamespace

    from rlfj.model.kinematics import TaskSpace

    return TaskSpace(
        model.kinematics_clone(),
        model.joint_names,
        tip,
        coords,
        [SimpleNamespace(**a) for a in augment],
    )


def _initial_pose(
    model: RobotModel,
    tip: str,
    task: Any,
    coords: list[str],
    radius: float,
    base_z: float,
    seed: int,
    candidates: int,
) -> np.ndarray:
    """Of seeded random configurations inside the limits (and the zero one), the best scored:
    the tip above the first joint, the task's J_a well conditioned (position rows against the
    reach; the pitch away from +-pi/2), discounted by gravity's pull."""
    n = model.ndof
    skel = model.skeleton.clone()
    body = skel.getBodyNode(tip)
    # position rows against the reach, angles as they are
    names = task.names if task is not None else ()
    row_scale = np.array([1.0 / radius if c in POSITION else 1.0 for c in names])
    lo, hi = _limits(model)
    rng = np.random.default_rng(seed)
    qs = [np.clip(np.zeros(n), lo, hi), *rng.uniform(lo, hi, size=(candidates, n))]
    best_q, best_score = qs[0], -np.inf
    zero = np.zeros(n)
    for q in qs:
        skel.setPositions(q)
        skel.setVelocities(zero)
        p = np.asarray(body.getWorldTransform().translation())
        if p[2] < base_z + 0.1 * radius:  # the tip above the first joint
            continue
        # gravity's pull on the joints as angular accelerations, against g / reach: the arm
        # sags under it until the adaptive f has learnt it (f starts at zero)
        pull = np.abs(np.asarray(skel.getGravityForces())) / np.diag(skel.getMassMatrix())
        sag = float(np.max(pull)) * radius / 9.81
        if task is None:
            cond = _conditioning(np.asarray(skel.getWorldJacobian(body))[3:]) / radius
        else:
            x, J, _ = task.at(q)
            if abs(math.cos(float(x[coords.index("pitch")]))) < 0.5:
                continue  # near the roll/pitch/yaw singularity
            cond = float(np.linalg.svd(J * row_scale[:, None], compute_uv=False)[-1])
        score = cond * math.exp(-GRAVITY_WEIGHT * sag) - 0.02 * float(
            np.linalg.norm(q)
        ) / math.sqrt(n)
        if score > best_score:
            best_q, best_score = q, score
    return np.round(best_q, 3)


def _transmission(
    inertia: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """B, K, D, K_hat per joint and k_a from the link inertias (the module docstring's rule)."""
    i_max = float(inertia.max())
    rotor = np.maximum(inertia, i_max / ROTOR_RATIO)
    stiffness = inertia * OMEGA**2
    mu = 1.0 / (1.0 / rotor + 1.0 / inertia)
    damping = 2.0 * DAMPING_RATIO * np.sqrt(stiffness * mu)
    khat = OMEGA**2 * rotor / i_max
    return rotor, stiffness, damping, khat, KAPPA * i_max / OMEGA**2


def _gravity(model: RobotModel, q: np.ndarray) -> np.ndarray:
    return model.gravity_torques(q, (0.0, 0.0, -9.81))


HEADER = """\
# Written by `rlfj init` for {urdf}.
# A starting point: the rules that chose each value are in rlfj/scenario/init.py and the README
# ("Your own robot"). Check it with `rlfj validate`, run it with `rlfj run`.
#
# The tip ({tip}) draws a horizontal circle of {circle} m (5 % of the reach, {reach} m) from its
# initial position, at 1.5 rad/s after a 1 s ramp; {holds}
# (what the circle does not give is held at its initial value).
# The error ball: 20 % of the circle's radius from t = 2 s, over more than a lap.
# Link inertia each joint sees at the initial pose [kg m^2]: {inertia}.
# Joints: B = max(I, I_max / 10), K = I * (2 pi 15 Hz)^2, D at 10 % of critical.
# Controller: nominal_stiffness = (2 pi 15 Hz)^2 B / I_max and ka = 300 I_max / (2 pi 15 Hz)^2,
# so that the torque loop runs at 300 1/s at every joint and one set of task gains fits.
"""


def to_yaml(sc: Scaffold) -> str:
    """The scenario as YAML text, with a comment header saying how it was made."""
    import yaml

    aug = sc.data["task"]["augment"]
    holds = [a["joint"] for a in aug if a["type"] == "joint"]
    coords = sc.data["task"]["coordinates"]
    head = HEADER.format(
        urdf=sc.model.urdf_path.name,
        tip=sc.tip,
        circle=sc.data["trajectory"]["radius"],
        reach=f"{sc.reach:.3g}",
        holds=(
            f"task coordinates {', '.join(coords)}"
            + (f", joints {', '.join(holds)} held" if holds else "")
            + (", the arm angle psi held" if any(a["type"] == "arm_angle" for a in aug) else "")
        ),
        inertia=", ".join(
            f"{j} {v:.3g}" for j, v in zip(sc.model.joint_names, sc.link_inertia, strict=True)
        ),
    )

    class Dumper(yaml.SafeDumper):
        pass

    def short_lists(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
        flow = all(isinstance(v, (int, float, str)) for v in data)
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)

    def small_maps(dumper: yaml.SafeDumper, data: dict) -> yaml.Node:
        flow = len(data) <= 3 and all(isinstance(v, (int, float)) for v in data.values())
        return dumper.represent_mapping("tag:yaml.org,2002:map", data, flow_style=flow)

    Dumper.add_representer(list, short_lists)
    Dumper.add_representer(dict, small_maps)
    return head + yaml.dump(sc.data, Dumper=Dumper, sort_keys=False, width=100)


def initialize(
    urdf: str | Path,
    out: str | Path,
    packages: Mapping[str, str | Path] | None = None,
    frame: str | None = None,
    *,
    tune: bool = True,
    budget: int = 12,
    jobs: int | None = None,
    progress: Any = None,
) -> tuple[Scaffold, Any]:
    """``rlfj init``: write the starting scenario to ``out`` and (``tune``) tune its gains with
    :func:`rlfj.tools.tune.tune`. When the task of the rules (the pose, with the arm angle on seven
    joints) finds no passing gains, the tip's position with joint holds is tried the same way
    (it passes on every arm of the test corpus). Returns the scaffold and tune's result (None
    without ``tune``)."""
    out = Path(out)
    sc = scaffold(urdf, packages, frame=frame)
    out.write_text(to_yaml(sc))
    if not tune:
        return sc, None
    from rlfj.tools.tune import tune as run_tune

    result = run_tune(out, out=out, budget=budget, jobs=jobs, progress=progress)
    if result.passed or sc.data["task"]["coordinates"] == POSITION:
        return sc, result
    pose = sc.data["task"]["coordinates"]
    sc = scaffold(urdf, packages, frame=frame, position_only=True)
    out.write_text(
        to_yaml(sc).replace(
            "# Written by `rlfj init`",
            f"# (the task {', '.join(pose)} found no passing gains: the tip's position and "
            "joint holds)\n# Written by `rlfj init`",
            1,
        )
    )
    return sc, run_tune(out, out=out, budget=budget, jobs=jobs, progress=progress)
