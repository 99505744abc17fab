"""The nominal model of a model-based controller, built from ``controller.model``.

Defaults are the plant's own: the scenario's URDF and the plant's joint parameters. The model
lives on its own skeleton (:meth:`rlfj.model.robot.RobotModel.nominal_dynamics`), so a
controller cannot read or move the plant through it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from rlfj.controllers.base import NominalModel
from rlfj.errors import ModelError, did_you_mean
from rlfj.model.kinematics import TaskSpace
from rlfj.model.robot import RobotModel


def build_nominal_model(
    scn: Any,
    plant_model: RobotModel,
    stiffness: Sequence[float],
    damping: Sequence[float],
    rotor_inertia: Sequence[float],
) -> NominalModel:
    """The controller's model from ``scn.spec.controller.model`` (None: the plant's own)."""
    spec = scn.spec
    cfg = getattr(spec.controller, "model", None)
    robot = spec.robot
    model = plant_model
    if cfg is not None and cfg.urdf is not None:
        path = scn.resolve_path(cfg.urdf)
        if not path.is_file():
            raise ModelError(
                f"controller.model.urdf: file not found: {path}", key="controller.model.urdf"
            )
        if path.resolve() != plant_model.urdf_path.resolve():  # (else: the plant's, parsed)
            packages = {k: scn.resolve_path(v) for k, v in robot.packages.items()}
            density = robot.inertia_from_meshes.density if robot.inertia_from_meshes else None
            model = RobotModel(
                path,
                packages,
                robot.actuated,
                robot.locked,
                xacro_args=robot.xacro_args,
                inertia_from_meshes=density,
            )
        if model.joint_names != plant_model.joint_names:
            raise ModelError(
                f"controller.model.urdf: its actuated joints ({', '.join(model.joint_names)}) are "
                f"not the plant's ({', '.join(plant_model.joint_names)})",
                key="controller.model.urdf",
            )
    K = np.array(stiffness, dtype=float)
    D = np.array(damping, dtype=float)
    B = np.array(rotor_inertia, dtype=float)
    if cfg is not None:
        names = plant_model.joint_names
        d = cfg.joints.default
        overrides = cfg.joints.overrides()
        for name in overrides:
            if name not in names:
                raise ModelError(
                    f"controller.model.joints.{name}: not an actuated joint"
                    f"{did_you_mean(name, names)}",
                    key=f"controller.model.joints.{name}",
                )
        for i, name in enumerate(names):
            for p in (d, overrides.get(name)):
                if p is None:
                    continue
                if p.stiffness is not None:
                    K[i] = p.stiffness
                if p.damping is not None:
                    D[i] = p.damping
                if p.rotor_inertia is not None:
                    B[i] = p.rotor_inertia
    mass_scale = 1.0 if cfg is None else cfg.mass_scale
    dyn = model.nominal_dynamics(robot.gravity, mass_scale)
    task = TaskSpace(
        dyn, model.joint_names, spec.task.frame, spec.task.coordinates, spec.task.augment
    )
    return NominalModel(dyn, task, K, D, B)
