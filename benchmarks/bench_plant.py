"""Plant step cost: rlfj's flexible-joint step / a bare ``world.step()`` of the same skeleton."""

from __future__ import annotations

import numpy as np

from benchmarks.common import PLANAR, SEVEN_DOF, interleaved_ratio, per_call_us, record
from rlfj.runner import build
from rlfj.scenario.load import load_scenario


def plant_ratio(path) -> tuple[float, float, float]:
    b = build(load_scenario(path))
    plant = b.plant
    u = plant.gravity_torques().copy()
    # a second, bare world with a copy of the same skeleton
    import dartpy as dart

    world = dart.simulation.World()
    world.setGravity(plant.gravity)
    world.setTimeStep(plant.dt)
    skel = plant.skeleton.clone()
    world.addSkeleton(skel)
    calls = 20000

    def rlfj_step() -> float:
        plant.reset(b.theta0)
        return per_call_us(lambda: plant.step(u), calls)

    def bare_step() -> float:
        skel.setPositions(b.theta0)
        skel.setVelocities(np.zeros(plant.n))
        return per_call_us(world.step, calls)

    return interleaved_ratio(rlfj_step, bare_step, repeats=5)


def main(figures: dict) -> None:
    for key, path in (("planar", PLANAR), ("7dof", SEVEN_DOF)):
        ratio, a, b = plant_ratio(path)
        record(
            figures,
            f"plant_step_ratio_{key}",
            ratio,
            f"rlfj plant step {a:.2f} us / bare world.step {b:.2f} us ({path.name})",
        )


if __name__ == "__main__":
    main({})
