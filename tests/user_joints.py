"""Arms of the corpus (example-robot-data) with joints as users bring them: a soft hobby arm,
a stiff geared industrial arm and a 7-joint arm, for ``rlfj init --joints`` and ``rlfj tune``."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import yaml

SHARE = Path(
    importlib.metadata.distribution("example-robot-data").locate_file(
        "cmeel.prefix/share/example-robot-data"
    )
)
PACKAGES = {"example-robot-data": SHARE}

#: the SO-100 hobby arm with servo-like joints: K <= 10 N m/rad (wrist 5), B = 0.01 kg m^2,
#: damping 0.02-0.3 N m s/rad
SO100 = SHARE / "robots" / "so_arm_description" / "urdf" / "so100.urdf"
SOFT = {
    "default": {"stiffness": 10.0, "damping": 0.1, "rotor_inertia": 0.01},
    "shoulder_pan": {"damping": 0.3},
    "shoulder_lift": {"damping": 0.3},
    "elbow_flex": {"damping": 0.2},
    "wrist_flex": {"stiffness": 5.0, "damping": 0.05},
    "wrist_roll": {"stiffness": 5.0, "damping": 0.02},
}

#: the UR5 with a harmonic drive's stiffness (K >= 1e4 N m/rad) and a 100:1 gear's reflected
#: rotor inertia B = 100^2 J_m (J_m = 1.3e-4 kg m^2 shoulder and elbow, 4e-5 the wrists)
UR5 = SHARE / "robots" / "ur_description" / "urdf" / "ur5_robot.urdf"
STIFF = {
    "default": {"stiffness": 1.0e4, "damping": 5.0, "rotor_inertia": 0.4},
    "shoulder_pan_joint": {"stiffness": 3.1e4, "damping": 20.0, "rotor_inertia": 1.3},
    "shoulder_lift_joint": {"stiffness": 3.1e4, "damping": 20.0, "rotor_inertia": 1.3},
    "elbow_joint": {"stiffness": 1.6e4, "damping": 10.0, "rotor_inertia": 1.3},
}

#: the Panda with the user's joints (K from 1500 to 5000 N m/rad, geared rotors)
PANDA = SHARE / "robots" / "panda_description" / "urdf" / "panda.urdf"
SEVEN = {
    "default": {"stiffness": 1500.0, "damping": 1.0, "rotor_inertia": 0.1},
    "panda_joint1": {"stiffness": 5000.0, "damping": 3.0, "rotor_inertia": 0.5},
    "panda_joint2": {"stiffness": 5000.0, "damping": 3.0, "rotor_inertia": 0.5},
    "panda_joint3": {"stiffness": 4000.0, "damping": 3.0, "rotor_inertia": 0.4},
    "panda_joint4": {"stiffness": 4000.0, "damping": 3.0, "rotor_inertia": 0.4},
}


def write_joints(tmp_path: Path, joints: dict, name: str = "joints.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(joints, sort_keys=False))
    return p
