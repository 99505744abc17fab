"""Excitation experiments for :mod:`rlfj.tools.identify`: open-loop multi-sines per joint.

Each joint j gets ``n`` sines u_j(t) = Σ_i A_i sin(2π f_i t ± π/2) (cosines: no drift of the
mean velocity), at frequencies log-spaced over [0.3 f_r, 2 f_r] around the joint's resonance
f_r = √(K (1/B + 1/M_jj)) / 2π (nominal K and B, M_jj the link inertia seen by the joint at the
start), clipped to [``f_min``, ``f_max``]. The amplitudes:

    A_i = min(K δ, u_max / n, x_max (B + M_jj) (2π f_i)²)

so the spring deflects by about δ, |u_j| ≤ u_max, and the rigid-body motion of each sine stays
below x_max (a share of the distance to the nearer joint limit). Joints are excited one after
the other? No: all at once, with frequencies interleaved across joints (joint k's set shifted by
k/(n·J) of a log step) so no two joints share a frequency.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rlfj.scenario.load import Scenario


def actuated_joints(scn: Scenario) -> tuple[str, ...]:
    """The scenario's actuated joints, in DOF order (from its URDF)."""
    from rlfj.runner import _load_model

    return tuple(_load_model(scn).joint_names)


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
            {"joint": self.joint, "shape": "sine", "amplitude": float(f"{a:.6g}"),
             "frequency": float(f"{f:.6g}"), "phase": p}  # fmt: skip
            for f, a, p in zip(self.frequencies_hz, self.amplitudes, self.phases, strict=True)
        ]

    def peak_torque(self) -> float:
        return float(sum(self.amplitudes))


def design(
    joints: Sequence[str],
    stiffness: Sequence[float],
    rotor_inertia: Sequence[float],
    link_inertia: Sequence[float],
    torque_bound: Sequence[float],
    motion_bound: Sequence[float],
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
                min(K * deflection, torque_bound[k] / sines, motion_bound[k] * (B + M) * w * w / sines)
            )
        phases = tuple(math.pi / 2 if i % 2 == 0 else -math.pi / 2 for i in range(sines))
        out.append(JointExcitation(j, fr, tuple(freqs), tuple(amps), phases))
    return out


def link_inertias(scn: Scenario, q0: Sequence[float] | None = None) -> np.ndarray:
    """M_jj(q0): the diagonal of the link mass matrix at the start configuration."""
    from rlfj.runner import _load_model

    model = _load_model(scn)
    skel = model.skeleton
    q = np.asarray(q0 if q0 is not None else (scn.spec.robot.initial.q or np.zeros(model.ndof)))
    skel.setPositions(q)
    return np.diag(np.asarray(skel.getMassMatrix())).copy()
