"""Controller update cost: colbaugh_gallegos for 2 and 7 joints, and a model-based
computed-torque law (DART mass matrix + bias forces) for 7 joints."""

from __future__ import annotations

import numpy as np

from benchmarks.common import PLANAR, SEVEN_DOF, per_call_us, record
from rlfj.controllers.base import Measurement, Reference
from rlfj.runner import build
from rlfj.scenario.load import load_scenario


def cg_update_us(path) -> float:
    scn = load_scenario(path)
    b = build(scn)
    ctrl = b.controller
    ctrl.reset(scn.spec.controller, np.random.default_rng(0))
    n = b.plant.n
    rng = np.random.default_rng(1)
    th = b.theta0 + rng.uniform(-0.01, 0.01, n)
    meas = Measurement(th, rng.uniform(-0.1, 0.1, n), th + 0.001, rng.uniform(-0.1, 0.1, n))
    ref = Reference(b.desired.evaluate(0.5).copy())
    best = min(per_call_us(lambda: ctrl.update(0.5, meas, ref), 5000) for _ in range(5))
    return best


def computed_torque_us(path) -> float:
    """tau = M(q)(qdd_d + Kd(qd_d - qd) + Kp(q_d - q)) + h(q, qd), evaluated with DART."""
    scn = load_scenario(path)
    b = build(scn)
    skel = b.model.kinematics_clone()._skel  # a private copy of the skeleton
    n = b.plant.n
    rng = np.random.default_rng(2)
    q = b.theta0.copy()
    qd = rng.uniform(-0.1, 0.1, n)
    q_d = q + 0.01
    qd_d = np.zeros(n)
    qdd_d = np.zeros(n)
    kp, kd = 400.0, 40.0

    def law() -> None:
        skel.setPositions(q)
        skel.setVelocities(qd)
        M = skel.getMassMatrix()
        h = skel.getCoriolisAndGravityForces()
        _ = M @ (qdd_d + kd * (qd_d - qd) + kp * (q_d - q)) + h

    return min(per_call_us(law, 5000) for _ in range(5))


def main(figures: dict) -> None:
    record(
        figures,
        "controller_update_us_2",
        cg_update_us(PLANAR),
        "colbaugh_gallegos update, 2 joints (best of 5 x 5000)",
    )
    record(
        figures,
        "controller_update_us_7",
        cg_update_us(SEVEN_DOF),
        "colbaugh_gallegos update, 7 joints",
    )
    record(
        figures,
        "model_based_update_us_7",
        computed_torque_us(SEVEN_DOF),
        "computed torque from DART's M(q) and h(q, qd), 7 joints",
    )


if __name__ == "__main__":
    main({})
