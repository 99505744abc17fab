"""Excitation experiments for :mod:`rlfj.tools.identify`: open-loop multi-sines per joint.

Each joint j gets ``n`` sines u_j(t) = Σ_i A_i sin(2π f_i t ± π/2) (cosines: no drift of the
mean velocity), at frequencies log-spaced over [0.3 f_r, 2 f_r] around the joint's resonance
f_r = √(K (1/B + 1/M_jj)) / 2π (nominal K and B, M_jj the link inertia seen by the joint at the
start), clipped to [``f_min``, ``f_max``]. The amplitudes:

    A_i = min(K δ, u_max / n, x_max (B + M_jj) (2π f_i)²)

so the spring deflects by at most about δ, |u_j| ≤ u_max, and the rigid-body motion of each
sine stays below x_max / n (x_max a share of the distance to the nearer joint limit). All joints
are excited at once, with their frequencies interleaved (joint k's set shifted by k/(n J) of a
log step), so no two joints share a frequency.

:func:`identification_experiment` writes the whole experiment for an arm (what
``rlfj init URDF --identification`` writes): the joints of ``rlfj init``'s rules as the nominal
guess, the open-loop controller with u_j = g_j(q0) + the multi-sine + a slow motor-side PD
(``hold``, 1.5 Hz, below the excitation) that keeps the arm about its start posture against
gravity, the joint limits and torque bound as criteria. Identification uses the recorded u
whatever made it, so the hold does not bias it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rlfj.scenario.load import Scenario


def actuated_joints(scn: Scenario) -> tuple[str, ...]:
    """The scenario's actuated joints, in DOF order (from its URDF)."""
    from rlfj.model.build import load_model

    return tuple(load_model(scn).joint_names)


@dataclass(frozen=True)
class JointExcitation:
    joint: str
    resonance_hz: float
    frequencies_hz: tuple[float, ...]
    amplitudes: tuple[float, ...]
    phases: tuple[float, ...]

    def signals(self) -> list[dict[str, Any]]:
        """``controller.signals`` entries of the open-loop controller."""
        return [
            {
                "joint": self.joint,
                "shape": "sine",
                "amplitude": float(f"{a:.6g}"),
                "frequency": float(f"{f:.6g}"),
                "phase": p,
            }
            for f, a, p in zip(self.frequencies_hz, self.amplitudes, self.phases, strict=True)
        ]

    def peak_torque(self) -> float:
        return float(sum(self.amplitudes))


def design(
    joints: Sequence[str],
    stiffness: Sequence[float] | np.ndarray,
    rotor_inertia: Sequence[float] | np.ndarray,
    link_inertia: Sequence[float] | np.ndarray,
    torque_bound: Sequence[float] | np.ndarray,
    motion_bound: Sequence[float] | np.ndarray,
    deflection: float = 0.05,
    sines: int = 8,
    f_min: float = 0.2,
    f_max: float = 60.0,
) -> list[JointExcitation]:
    """The multi-sine of each joint (see the module docstring)."""
    out = []
    J = len(joints)
    for k, j in enumerate(joints):
        K, B, M = float(stiffness[k]), float(rotor_inertia[k]), float(link_inertia[k])
        fr = math.sqrt(K * (1.0 / B + 1.0 / max(M, 1e-9))) / (2.0 * math.pi)
        lo = min(max(0.3 * fr, f_min), f_max / 4.0)
        hi = min(max(2.0 * fr, 4.0 * lo), f_max)
        r = (hi / lo) ** (1.0 / max(sines - 1, 1))
        shift = r ** (k / (sines * max(J, 1)))
        freqs = [lo * r**i * shift for i in range(sines)]
        amps = []
        for f in freqs:
            w = 2.0 * math.pi * f
            amps.append(
                min(
                    K * deflection,
                    torque_bound[k] / sines,
                    motion_bound[k] * (B + M) * w * w / sines,
                )
            )
        phases = tuple(math.pi / 2 if i % 2 == 0 else -math.pi / 2 for i in range(sines))
        out.append(JointExcitation(j, fr, tuple(freqs), tuple(amps), phases))
    return out


def link_inertias(scn: Scenario, q0: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
    """M_jj(q0): the diagonal of the link mass matrix at the start configuration."""
    from rlfj.model.build import load_model

    model = load_model(scn)
    skel = model.skeleton
    q = np.asarray(q0 if q0 is not None else (scn.spec.robot.initial.q or np.zeros(model.ndof)))
    skel.setPositions(q)
    return np.diag(np.asarray(skel.getMassMatrix())).copy()


#: the experiment's defaults: its length [s], the physics step [s], the share of the distance to
#: the nearer joint limit that the motion may use, the torque bound without a URDF effort limit
EXPERIMENT_S = 20.0
EXPERIMENT_DT_S = 1.0e-4
LIMIT_SHARE = 0.25
CONTINUOUS_MOTION = 0.3
BOUND_DEFLECTION = 0.005
#: the posture hold's bandwidth [Hz] and damping ratio
HOLD_HZ = 1.5
HOLD_DAMPING = 0.7


def identification_experiment(
    urdf: str | Path,
    packages: Mapping[str, str | Path] | None = None,
    frame: str | None = None,
    duration: float = EXPERIMENT_S,
    torque_bound: float | None = None,
    name: str | None = None,
    guess: str | Path | None = None,
) -> dict[str, Any]:
    """The excitation experiment for the arm of ``urdf`` as scenario data (see the module
    docstring). ``guess``: a scenario whose robot.joints, start and gravity are the nominal
    guess (default: ``rlfj init``'s rules). ``torque_bound``: |u_j| at most [N m] (default:
    the largest of 20 times the largest gravity torque at the start, the torque that deflects
    the nominal spring by BOUND_DEFLECTION, and 1 N m)."""
    from rlfj.scenario.init import scaffold

    sc = scaffold(urdf, packages, frame=frame)
    model, q0 = sc.model, sc.q0
    joints = list(model.joint_names)
    if guess is not None:  # the nominal joints (and start) of an existing scenario
        from rlfj.model.build import per_joint
        from rlfj.scenario.load import load_scenario

        g_scn = load_scenario(guess)
        Kg, Dg, Bg = per_joint(g_scn, model)
        sc.data["robot"]["joints"] = {
            "default": g_scn.spec.robot.joints.default.model_dump(),
            **{
                j: {"stiffness": k, "damping": d, "rotor_inertia": b}
                for j, k, d, b in zip(joints, Kg, Dg, Bg, strict=True)
            },
        }
        if g_scn.spec.robot.initial.q is not None:
            q0 = np.asarray(g_scn.spec.robot.initial.q, dtype=float)
            sc.data["robot"]["initial"] = {"q": [float(v) for v in q0]}
            sc.link_inertia = link_inertias(g_scn, q0)
        sc.data["robot"]["gravity"] = list(g_scn.spec.robot.gravity)
    nominal = sc.data["robot"]["joints"]
    K = np.array([nominal[j]["stiffness"] for j in joints])
    B = np.array([nominal[j]["rotor_inertia"] for j in joints])
    g = model.gravity_torques(q0, sc.data["robot"]["gravity"])
    bounds, motion = [], []
    for i, j in enumerate(joints):
        uj = model.info.joint(j)
        lo, hi = uj.lower, uj.upper
        if lo is None or hi is None or hi - lo > 2 * math.pi:
            motion.append(CONTINUOUS_MOTION)
        else:
            motion.append(max(LIMIT_SHARE * min(q0[i] - lo, hi - q0[i]), 1e-3))
        if torque_bound is not None:
            bounds.append(float(torque_bound))
        else:
            bounds.append(max(20.0 * float(np.abs(g).max()), K[i] * BOUND_DEFLECTION, 1.0))
    room = [max(b - abs(gi), 0.1 * b) for b, gi in zip(bounds, g, strict=True)]
    exc = design(joints, K, B, sc.link_inertia, room, motion)
    signals = []
    for i, e in enumerate(exc):
        if abs(g[i]) > 0:
            signals.append({"joint": e.joint, "shape": "constant", "offset": float(f"{g[i]:.6g}")})
        signals += e.signals()
    data = dict(sc.data)
    data["name"] = name or f"{model.info.name or Path(urdf).stem}_identification"
    data["description"] = (
        f"An excitation experiment for {Path(urdf).name} (rlfj init --identification): open-loop "
        "multi-sines per joint around each joint's resonance, the start posture held against "
        "gravity by a constant torque. Run it on the robot, record θ, q and u, then rlfj identify."
    )
    data.pop("trajectory", None)
    data["task"] = _recording_task(model, sc.tip, q0)
    # the hold: a motor-side PD of bandwidth HOLD_HZ (below the excitation), and at least three
    # times the gravity stiffness dg_j/dq_j at q0, about phi_h = q0 + K^-1 g(q0)
    mass = B + sc.link_inertia
    dg = np.empty(len(joints))
    for i in range(len(joints)):
        dq = np.zeros(len(joints))
        dq[i] = 1e-4
        gp = model.gravity_torques(q0 + dq, sc.data["robot"]["gravity"])
        gm = model.gravity_torques(q0 - dq, sc.data["robot"]["gravity"])
        dg[i] = (gp[i] - gm[i]) / 2e-4
    kp = np.maximum((2 * math.pi * HOLD_HZ) ** 2 * mass, 3.0 * np.abs(dg))
    kd = 2.0 * HOLD_DAMPING * np.sqrt(kp * mass)
    phi_h = q0 + g / K
    data["controller"] = {
        "type": "open_loop",
        "rate": 1.0 / EXPERIMENT_DT_S,
        "signals": signals,
        "hold": {
            "kp": [float(f"{v:.5g}") for v in kp],
            "kd": [float(f"{v:.5g}") for v in kd],
            "phi": [float(f"{v:.8g}") for v in phi_h],
        },
    }
    data["simulation"] = {"duration": float(duration), "dt": EXPERIMENT_DT_S}
    lim = [abs(q0[i]) + motion[i] * 4 for i in range(len(joints))]
    data["criteria"] = [
        {
            "name": "torque_bound",
            "type": "signal_bound",
            "signal": "u",
            "max_abs": float(f"{max(bounds):.6g}"),
        },
        {
            "name": "motion",
            "type": "signal_bound",
            "signal": "theta",
            "max_abs": float(f"{max(lim):.4g}"),
        },
    ]
    return data


def experiment_yaml_text(data: Mapping[str, Any], urdf: str | Path) -> str:
    """The experiment as YAML, with a header saying what it is and how to use it."""
    import yaml

    head = (
        f"# Written by `rlfj init {Path(urdf).name} --identification`: an excitation experiment.\n"
        "# Simulate it first (`rlfj run`), then run the same torques on the robot and record\n"
        "# the link positions q, the motor positions θ and the motor torque u (a ROS 2 bag of\n"
        "# sensor_msgs/msg/JointState), then `rlfj identify BAG --scenario THIS_FILE --map MAP`.\n"
        "# robot.joints are the nominal guesses the multi-sines were designed from\n"
        "# (rlfj/tools/excitation.py: frequencies 0.3-2x each joint's resonance).\n"
    )
    return head + yaml.safe_dump(dict(data), sort_keys=False, width=100)


_COORDS = ("roll", "pitch", "yaw", "x", "y", "z")  # the rows of DART's world Jacobian


def _recording_task(model: Any, tip: str, q0: np.ndarray) -> dict[str, Any]:
    """A task that only records the tip: of its six coordinates, the min(n, 6) whose Jacobian
    rows are best conditioned at q0 (chosen greedily), the other joints held as augmentations;
    no singularity stop (the open-loop experiment does not use the task)."""
    skel = model.skeleton.clone()
    skel.setPositions(q0)
    J = np.asarray(skel.getBodyNode(tip).getWorldJacobian(np.zeros(3)))
    n = J.shape[1]
    chosen: list[int] = []
    for _ in range(min(n, 6)):
        best, score = None, -1.0
        for r in range(6):
            if r in chosen:
                continue
            rows = J[[*chosen, r]]
            sv = np.linalg.svd(rows, compute_uv=False)
            if sv[-1] > score:
                best, score = r, float(sv[-1])
        chosen.append(int(best))  # type: ignore[arg-type]
    coords = [_COORDS[r] for r in sorted(chosen, key=lambda r: (r < 3, r))]
    holds = list(model.joint_names)[len(coords) :] if n > 6 else []
    return {
        "frame": tip,
        "coordinates": coords,
        "augment": [{"name": f"hold_{j}", "type": "joint", "joint": j} for j in holds],
        "singularity_threshold": 0.0,
    }
