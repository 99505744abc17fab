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
#: the fastest rotor-link mode of the user's joints times dt, at most
OMEGA_DT = 0.1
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
    user_joints: bool = False  # K, D, B from the user (--joints), else invented placeholders
    joints_source: str = ""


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


def _free_joints(jpos: np.ndarray, k: int = 3) -> list[int]:
    """The (up to) ``k`` joints whose columns of the position Jacobian are best conditioned,
    chosen greedily."""
    free: list[int] = []
    for _ in range(min(k, jpos.shape[1])):
        rest = [j for j in range(jpos.shape[1]) if j not in free]
        free.append(
            max(rest, key=lambda j: np.linalg.svd(jpos[:, free + [j]], compute_uv=False)[-1])
        )
    return sorted(free)


def _conditioning(jpos: np.ndarray, k: int = 3) -> float:
    cols = _free_joints(jpos, k)
    return float(np.linalg.svd(jpos[:, cols], compute_uv=False)[-1])


def _position_rank(model: RobotModel, tip: str, radius: float) -> int:
    """How many position coordinates the joints move the tip along: the largest rank of the
    position Jacobian over the zero pose and a few seeded ones (singular values above 1e-6 of
    the reach)."""
    skel = model.skeleton.clone()
    body = skel.getBodyNode(tip)
    lo, hi = _limits(model)
    rng = np.random.default_rng(1)
    best = 0
    for q in [np.clip(np.zeros(model.ndof), lo, hi), *rng.uniform(lo, hi, (16, model.ndof))]:
        skel.setPositions(q)
        sv = np.linalg.svd(np.asarray(skel.getWorldJacobian(body))[3:], compute_uv=False)
        best = max(best, int(np.count_nonzero(sv > 1e-6 * max(radius, 1e-9))))
    return best


def _served(model: RobotModel, tip: str, n: int) -> list[str]:
    """The n (< 3) position coordinates the joints move the tip along best: the rows of the
    position Jacobian best conditioned together, over the zero pose and a few seeded ones."""
    import itertools

    skel = model.skeleton.clone()
    body = skel.getBodyNode(tip)
    lo, hi = _limits(model)
    rng = np.random.default_rng(0)
    score: dict[tuple[int, ...], float] = {}
    for q in [np.clip(np.zeros(model.ndof), lo, hi), *rng.uniform(lo, hi, (16, model.ndof))]:
        skel.setPositions(q)
        jp = np.asarray(skel.getWorldJacobian(body))[3:]
        for rows in itertools.combinations(range(3), n):
            sv = np.linalg.svd(jp[list(rows)], compute_uv=False)[-1]
            score[rows] = score.get(rows, 0.0) + float(sv)
    best = max(score, key=lambda r: (score[r], -sum(r)))
    return [POSITION[i] for i in best]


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


def _description_text(
    urdf: Path,
    packages: Mapping[str, Path],
    xacro_args: Mapping[str, Any] | None,
    density: float | None,
) -> str:
    """The URDF text as the model reads it: xacro expanded, inertia from the geometry added."""
    from rlfj.model.mesh_inertia import add_mesh_inertia
    from rlfj.model.urdf import resolve_mesh_uri
    from rlfj.model.xacro import expand_xacro, is_xacro

    text = expand_xacro(urdf, xacro_args) if is_xacro(urdf) else urdf.read_text()
    if density is not None:
        text, _ = add_mesh_inertia(
            text, str(urdf), lambda u: resolve_mesh_uri(u, urdf.parent, packages), density
        )
    return text


def _actuated_joints(
    urdf: Path, tip: str | None, base: str | None, info: Any
) -> tuple[list[str] | None, list[str]]:
    """(actuated, notes): the joints ``init`` makes flexible and actuated. With ``tip`` given
    (``--frame``) or ``base`` (``--base``): the revolute and continuous joints (not grippers) on
    the chain from ``base`` (default: the root) to ``tip``, every other joint locked (None
    without either: the default rule). Joints that move no mass (their child link and all below
    it massless frames) are left out either way, with a note."""
    from rlfj.model.robot import DEFAULT_ACTUATED, is_gripper_joint

    by_child = {j.child: j for j in info.joints}
    children: dict[str, list[str]] = {}
    for j in info.joints:
        children.setdefault(j.parent, []).append(j.child)

    def has_mass(link: str, depth: int = 0) -> bool:
        if link in info.inertial_links:
            return True
        return depth < 1000 and any(has_mass(c, depth + 1) for c in children.get(link, []))

    default = [
        j.name for j in info.joints if j.type in DEFAULT_ACTUATED and not is_gripper_joint(j.name)
    ]
    chosen: list[str] | None = None
    if tip is not None or base is not None:
        end = tip
        if end is None:  # --base alone: the deepest chain below base
            raise UsageError("--base needs --frame (the chain's end)", option="base")
        if end not in info.links:
            raise UsageError(
                f"unknown link '{end}'{did_you_mean(end, list(info.links))}", option="frame"
            )
        path: list[str] = []  # joints from the root to the tip
        link = end
        while link in by_child:
            j = by_child[link]
            path.append(j.name)
            link = j.parent
            if link == base:
                break
        else:
            if base is not None and link != base:
                raise UsageError(
                    f"link '{base}' is not on the chain from the root to '{end}'"
                    f"{did_you_mean(base, list(info.links))}",
                    option="base",
                )
        chain = set(path)
        chosen = [n for n in default if n in chain]
    notes = []
    names = default if chosen is None else chosen
    dead = [n for n in names if not has_mass(next(j for j in info.joints if j.name == n).child)]
    if dead:
        notes.append(f"joints {', '.join(dead)} move no mass (massless links below them): locked")
        names = [n for n in names if n not in dead]
        chosen = names
    if not names:
        raise ModelError(f"{urdf}: no joint that moves mass to make flexible and actuated")
    return chosen, notes


def read_joints(path: str | Path) -> dict[str, Any]:
    """The user's joints from a YAML file with the keys of a scenario's ``robot.joints``
    (``default`` and per-joint ``stiffness``, ``damping``, ``rotor_inertia``; the mapping may
    also sit under ``robot: joints:`` or ``joints:``). One clear error naming the file and key
    for anything else."""
    import yaml
    from pydantic import ValidationError

    from rlfj.scenario.schema import JointParams

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        msg = f"{path}: cannot read the joints: {exc}".splitlines()[0]
        raise UsageError(msg, option="joints") from None
    if isinstance(data, dict) and isinstance(data.get("robot"), dict) and "joints" in data["robot"]:
        data = data["robot"]["joints"]
    elif isinstance(data, dict) and set(data) == {"joints"}:
        data = data["joints"]
    if not isinstance(data, dict) or not data:
        raise UsageError(
            f"{path}: expected a mapping of joint names (and 'default') to stiffness, damping, "
            "rotor_inertia",
            option="joints",
        )
    out: dict[str, Any] = {}
    for key, val in data.items():
        try:
            out[str(key)] = JointParams.model_validate(val if val is not None else {})
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(x) for x in (key, *err["loc"]))
            raise UsageError(f"{path}: {where}: {err['msg']}", option="joints") from None
    return out


def user_transmission(
    model: RobotModel, joints: Mapping[str, Any], source: str = "the joints file"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(B, K, D) per actuated joint from the user's ``joints`` (:func:`read_joints`): each
    joint's own value, else ``default``'s; a joint with neither is an error naming it (damping
    alone defaults to 0)."""
    names = list(model.joint_names)
    unknown = [k for k in joints if k != "default" and k not in names]
    if unknown:
        k = unknown[0]
        raise UsageError(
            f"{source}: '{k}' is not an actuated joint of {model.urdf_path.name}"
            f"{did_you_mean(k, names)} (actuated: {', '.join(names)})",
            option="joints",
        )
    default = joints.get("default")
    rows = []
    for jn in names:
        own = joints.get(jn)
        vals = []
        for key in ("rotor_inertia", "stiffness", "damping"):
            v = getattr(own, key, None) if own is not None else None
            if v is None and default is not None:
                v = getattr(default, key, None)
            if v is None and key == "damping":
                v = 0.0
            if v is None:
                raise UsageError(
                    f"{source}: joint {jn} has no {key} (give it, or a default)", option="joints"
                )
            vals.append(float(v))
        rows.append(vals)
    arr = np.array(rows)
    return arr[:, 0], arr[:, 1], arr[:, 2]


def controller_for_joints(
    inertia: np.ndarray, rotor: np.ndarray, stiffness: np.ndarray
) -> tuple[np.ndarray, float, float]:
    """(K_hat, k_a, dt) for given joints, so that the controller fits them (never the reverse):

    * k_a = kappa I_max^2 / K_m, m the joint of the largest link inertia I_max: a unit of T_d
      gives the heaviest joint the torque the invented joints would (K_m / K_hat_m = I_m I_max
      / B_m), and for invented joints (K = I Omega^2) it is the rule's kappa I_max / Omega^2;
    * K_hat_i = kappa B_i / k_a: the torque loop's rate K_hat k_a / B is kappa at every joint;
    * dt: the fastest rotor-link mode omega_i = sqrt(K_i (1/B_i + 1/I_i)) times dt at most
      OMEGA_DT = 0.1 (semi-implicit Euler holds to 2; the integration check warns at 0.5),
      no larger than 2e-4 s, rounded down to
      1, 2 or 5 x 10^k; the controller runs at 1/dt (one physics step per sample)."""
    m = int(np.argmax(inertia))
    i_max = float(inertia[m])
    ka = KAPPA * i_max**2 / float(stiffness[m])
    khat = KAPPA * rotor / ka
    omega = float(np.max(np.sqrt(stiffness * (1.0 / rotor + 1.0 / inertia))))
    dt = min(DT_S, OMEGA_DT / omega)
    e = math.floor(math.log10(dt))
    mant = dt / 10**e
    dt = float(f"{max(v for v in (1.0, 2.0, 5.0) if v <= mant + 1e-12) * 10**e:.3g}")
    return khat, ka, dt


def scaffold(
    urdf: str | Path,
    packages: Mapping[str, str | Path] | None = None,
    frame: str | None = None,
    name: str | None = None,
    seed: int = 0,
    candidates: int = 256,
    position_only: bool = False,
    joints: Mapping[str, Any] | None = None,
    joints_source: str = "the joints file",
    base: str | None = None,
    xacro_args: Mapping[str, Any] | None = None,
    inertia_from_meshes: float | None = None,
) -> Scaffold:
    """A starting scenario for the arm of ``urdf`` (see the module docstring for the rules);
    ``position_only``: the tip's position and joint holds whatever the number of joints.
    ``joints`` (:func:`read_joints`): the user's K, D, B, kept as given; the controller's
    K_hat, k_a, rate and dt follow from them (:func:`controller_for_joints`). Without them the
    invented joints are placeholders, and the file says so."""
    from rlfj.model.urdf import read_urdf

    urdf = Path(urdf)
    pk = {k: Path(v) for k, v in (packages or {}).items()}
    info = read_urdf(urdf, _description_text(urdf, pk, xacro_args, inertia_from_meshes))
    actuated, notes = _actuated_joints(urdf, frame, base, info)
    model = RobotModel(
        urdf, pk, actuated=actuated, xacro_args=xacro_args, inertia_from_meshes=inertia_from_meshes
    )
    if model.ndof == 0:
        raise ModelError(f"{urdf}: no actuated joint")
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
    if not radius > 1e-6:
        raise ModelError(
            f"{urdf}: the tip {tip} does not move with the actuated joints (its origin lies on "
            "their axes); choose another task frame (--frame)"
        )
    coords, augment = _task(model, 0 if position_only else n)
    if set(coords) <= set(POSITION):  # as many coordinates as the joints serve, the best
        r = min(_position_rank(model, tip, radius), n, len(coords))
        if r == 0:
            raise ModelError(
                f"{urdf}: the tip {tip} does not move with the actuated joints; choose another "
                "task frame (--frame)"
            )
        if r < len(coords):
            coords = _served(model, tip, r)
    task = _task_space(model, tip, coords, augment)
    q0 = _initial_pose(model, tip, task, coords, radius, base_z, seed, candidates)
    zero = np.zeros(n)
    skel.setPositions(q0)
    skel.setVelocities(zero)
    inertia = np.diag(np.asarray(skel.getMassMatrix())).copy()
    if not np.all(inertia > 1e-12 * max(float(inertia.max()), 1e-300)):
        bad = [model.joint_names[i] for i in np.nonzero(~(inertia > 0))[0]]
        raise ModelError(f"{urdf}: joints {', '.join(bad)} move no inertia at the initial pose")
    jpos = np.asarray(skel.getWorldJacobian(body))[3:]
    tip0 = np.asarray(body.getWorldTransform().translation()).copy()
    circle_r = float(f"{CIRCLE_FRACTION * radius:.2g}")
    duration = round(SETTLE_S + 2 * math.pi / CIRCLE_RATE + 0.5, 1)  # a lap in the window
    if task is None and n > len(coords):  # position and the joints that move it least held
        free = _free_joints(jpos[[POSITION.index(c) for c in coords]], len(coords))
        holds = [model.joint_names[j] for j in range(n) if j not in free]
        augment = [{"name": f"hold_{j}", "type": "joint", "joint": j} for j in holds]

    rotor, stiffness, damping, khat, ka = _transmission(inertia)
    dt, rate = DT_S, RATE_HZ
    if joints is not None:
        rotor, stiffness, damping = user_transmission(model, joints, joints_source)
        khat, ka, dt = controller_for_joints(inertia, rotor, stiffness)
        rate = float(f"{1.0 / dt:.6g}")

    def sig(v: float) -> float:
        return float(f"{v:.4g}")

    # |u|: twenty times the weight the joints hold, and five times the torque loop's first command
    # (T_d starts at zero while the springs hold the weight: E(0) = -K_hat g / K, s = lambda E)
    grav = np.abs(_gravity(model, q0))
    u_bound = 20.0 * float(grav.max()) + 5.0 * ka * LAMBDA * float(np.max(khat * grav / stiffness))
    u_bound += 1.0

    # the user's joints are written as given; invented ones to 4 digits
    keep = (lambda v: float(v)) if joints is not None else sig
    jdata: dict[str, Any] = {
        "default": {
            "stiffness": keep(stiffness.max()),
            "damping": keep(damping.max()),
            "rotor_inertia": keep(rotor.max()),
        }
    }
    for jn, k, d, b in zip(model.joint_names, stiffness, damping, rotor, strict=True):
        jdata[jn] = {"stiffness": keep(k), "damping": keep(d), "rotor_inertia": keep(b)}
    robot: dict[str, Any] = {"urdf": str(urdf)}
    if pk:
        robot["packages"] = {k: str(v) for k, v in pk.items()}
    if xacro_args:
        robot["xacro_args"] = dict(xacro_args)
    if inertia_from_meshes is not None:
        robot["inertia_from_meshes"] = {"density": float(inertia_from_meshes)}
        notes = notes + [
            f"inertia from the geometry at {inertia_from_meshes:g} kg/m^3: {c.words()}"
            for c in model.computed_inertia
        ]
    robot["gravity"] = [0.0, 0.0, -9.81]
    if actuated is not None:
        robot["actuated"] = list(model.joint_names)
    if model.locked:
        robot["locked"] = list(model.locked)
    robot["joints"] = jdata
    robot["initial"] = {"q": [float(v) for v in q0]}
    data: dict[str, Any] = {
        "name": name or f"{model.info.name or urdf.stem}_start",
        "description": f"A starting scenario for {urdf.name} (rlfj init): the tip {tip} draws "
        "a horizontal circle from its initial position.",
        "robot": robot,
        "task": {"frame": tip, "coordinates": list(coords), "augment": augment},
        "controller": {
            "type": "colbaugh_gallegos",
            "rate": rate,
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
        "simulation": {"duration": duration, "dt": dt},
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
    if len(coords) < 2:  # one coordinate: out and back along it
        c0 = float(tip0[POSITION.index(coords[0])])
        amp = float(f"{2 * circle_r:.2g}")
        data["trajectory"] = {
            "type": "waypoints",
            "axes": list(coords),
            "times": [0.0, 1.5, 3.0, 4.5, 6.0],
            "points": [[round(c0, 4)], [round(c0 + amp, 4)], [round(c0, 4)],
                       [round(c0 - amp, 4)], [round(c0, 4)]],
        }  # fmt: skip
    elif coords != POSITION and coords[:2] != ["x", "y"] and coords != POSE:
        a, b = coords[0], coords[1]
        data["trajectory"]["axes"] = [a, b]
        data["trajectory"]["center"] = [
            round(float(tip0[POSITION.index(a)]) - circle_r, 4),
            round(float(tip0[POSITION.index(b)]), 4),
        ]
    sc = Scaffold(data, model, tip, q0, radius, inertia, notes)
    sc.user_joints = joints is not None
    sc.joints_source = joints_source
    return sc


def _task_space(model: RobotModel, tip: str, coords: list[str], augment: list[dict[str, Any]]):
    """The task space of the pose tasks, to score initial poses by; None for the position
    task (scored by its position Jacobian)."""
    if set(coords) <= set(POSITION):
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
    rows = [POSITION.index(c) for c in coords if c in POSITION]
    row_scale = np.array([1.0 / radius if c in POSITION else 1.0 for c in names])
    lo, hi = _limits(model)
    rng = np.random.default_rng(seed)
    qs = [np.clip(np.zeros(n), lo, hi), *rng.uniform(lo, hi, size=(candidates, n))]
    best_q, best_score = qs[0], -np.inf
    zero = np.zeros(n)
    # the tip above the first joint where the arm can put it there (not a planar arm)
    for above in (True, False):
        for q in qs:
            skel.setPositions(q)
            skel.setVelocities(zero)
            p = np.asarray(body.getWorldTransform().translation())
            if above and p[2] < base_z + 0.1 * radius:
                continue
            # gravity's pull on the joints as angular accelerations, against g / reach: the
            # arm sags under it until the adaptive f has learnt it (f starts at zero)
            with np.errstate(all="ignore"):
                diag = np.diag(skel.getMassMatrix())
                grav = np.abs(np.asarray(skel.getGravityForces()))
                pull = grav / np.where(diag > 0, diag, np.inf)
            sag = float(np.max(pull)) * radius / 9.81
            if task is None:
                jp = np.asarray(skel.getWorldJacobian(body))[3:][rows]
                cond = _conditioning(jp, len(rows)) / radius
            else:
                x, J, _ = task.at(q)
                if "pitch" in coords and abs(math.cos(float(x[coords.index("pitch")]))) < 0.5:
                    continue  # near the roll/pitch/yaw singularity
                cond = float(np.linalg.svd(J * row_scale[:, None], compute_uv=False)[-1])
            if not cond > 1e-3:  # (near) singular: never the initial pose
                continue
            score = cond * math.exp(-GRAVITY_WEIGHT * sag) - 0.02 * float(
                np.linalg.norm(q)
            ) / math.sqrt(n)
            if score > best_score:
                best_q, best_score = q, score
        if best_score > -np.inf:
            break
    if best_score == -np.inf:
        raise ModelError(
            f"{model.urdf_path}: no pose of {len(qs)} tried inside the joint limits puts the "
            f"tip {tip} where the task {', '.join(coords)} is well conditioned; choose --frame "
            "or --base"
        )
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
{joints}"""

PLACEHOLDER_JOINTS = (
    "# JOINTS ARE PLACEHOLDERS: robot.joints (stiffness, damping, rotor_inertia) were invented\n"
    "# from the link inertias (B = max(I, I_max / 10), K = I * (2 pi 15 Hz)^2, D at 10 % of\n"
    "# critical), not read from your robot. Replace them with your robot's own: write them in a\n"
    "# YAML file (the keys of robot.joints) and run `rlfj init URDF --joints FILE`, which keeps\n"
    "# them and derives the controller's rate, dt and gains from them.\n"
    "# Controller: nominal_stiffness = (2 pi 15 Hz)^2 B / I_max and ka = 300 I_max / (2 pi 15\n"
    "# Hz)^2, so that the torque loop runs at 300 1/s at every joint and one set of task gains\n"
    "# fits.\n"
)

USER_JOINTS = """# Joints: yours ({source}), kept as given. The controller follows from them:
# ka = 300 I_max^2 / K of the heaviest joint, nominal_stiffness = 300 B / ka (the torque loop
# at 300 1/s at every joint), dt = {dt:g} s and {rate:g} Hz from the fastest rotor-link mode
# sqrt(K (1/B + 1/I)) = {omega:.4g} rad/s (times dt at most 0.1).
"""


def _joints_header(sc: Scaffold) -> str:
    if not sc.user_joints:
        return PLACEHOLDER_JOINTS
    j = sc.data["robot"]["joints"]
    names = sc.model.joint_names
    K = np.array([j[n]["stiffness"] for n in names])
    B = np.array([j[n]["rotor_inertia"] for n in names])
    omega = float(np.max(np.sqrt(K * (1.0 / B + 1.0 / sc.link_inertia))))
    return USER_JOINTS.format(
        source=sc.joints_source,
        dt=sc.data["simulation"]["dt"],
        rate=sc.data["controller"]["rate"],
        omega=omega,
    )


#: what ``rlfj init`` prints when the joints are invented
PLACEHOLDER_NOTE = (
    "the joints (stiffness, damping, rotor_inertia) are PLACEHOLDERS invented from the link "
    "inertias: replace them with your robot's own (rlfj init URDF --joints FILE)"
)


def to_yaml(sc: Scaffold) -> str:
    """The scenario as YAML text, with a comment header saying how it was made."""
    import yaml

    aug = sc.data["task"]["augment"]
    holds = [a["joint"] for a in aug if a["type"] == "joint"]
    coords = sc.data["task"]["coordinates"]
    head = HEADER.format(
        urdf=sc.model.urdf_path.name,
        tip=sc.tip,
        circle=sc.data["trajectory"].get("radius", "(out and back)"),
        reach=f"{sc.reach:.3g}",
        holds=(
            f"task coordinates {', '.join(coords)}"
            + (f", joints {', '.join(holds)} held" if holds else "")
            + (", the arm angle psi held" if any(a["type"] == "arm_angle" for a in aug) else "")
        ),
        inertia=", ".join(
            f"{j} {v:.3g}" for j, v in zip(sc.model.joint_names, sc.link_inertia, strict=True)
        ),
        joints=_joints_header(sc),
    )

    class Dumper(yaml.SafeDumper):
        pass

    def short_lists(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
        flow = all(isinstance(v, (int, float, str)) for v in data)
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)

    def small_maps(dumper: yaml.SafeDumper, data: dict) -> yaml.Node:
        flow = len(data) <= 3 and all(isinstance(v, (int, float)) for v in data.values())
        return dumper.represent_mapping("tag:yaml.org,2002:map", data, flow_style=flow)

    head += "".join(f"# Note: {n}\n" for n in sc.notes)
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
    joints: Mapping[str, Any] | None = None,
    joints_source: str = "the joints file",
    base: str | None = None,
    xacro_args: Mapping[str, Any] | None = None,
    inertia_from_meshes: float | None = None,
) -> tuple[Scaffold, Any]:
    """``rlfj init``: write the starting scenario to ``out`` and (``tune``) tune its gains with
    :func:`rlfj.tools.tune.tune`. When the task of the rules (the pose, with the arm angle on seven
    joints) finds no passing gains, the tip's position with joint holds is tried the same way
    (it passes on every arm of the test corpus). Returns the scaffold and tune's result (None
    without ``tune``)."""
    out = Path(out)
    jk: dict[str, Any] = {
        "joints": joints,
        "joints_source": joints_source,
        "base": base,
        "xacro_args": xacro_args,
        "inertia_from_meshes": inertia_from_meshes,
    }
    sc = scaffold(urdf, packages, frame=frame, **jk)
    out.write_text(to_yaml(sc))
    if not tune:
        return sc, None
    from rlfj.tools.tune import tune as run_tune

    result = run_tune(out, out=out, budget=budget, jobs=jobs, progress=progress)
    if result.passed or sc.data["task"]["coordinates"] == POSITION:
        return sc, result
    pose = sc.data["task"]["coordinates"]
    sc = scaffold(urdf, packages, frame=frame, position_only=True, **jk)
    out.write_text(
        to_yaml(sc).replace(
            "# Written by `rlfj init`",
            f"# (the task {', '.join(pose)} found no passing gains: the tip's position and "
            "joint holds)\n# Written by `rlfj init`",
            1,
        )
    )
    return sc, run_tune(out, out=out, budget=budget, jobs=jobs, progress=progress)
