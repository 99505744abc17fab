"""Fill numba's cache before the first run (``rlfj warmup``; ``make`` runs it after installing).

rlfj's per-step kernels (the compiled loop body, kinematics, controller laws, the MCAP record
encoder) are compiled by numba on first use and cached on disk (``cache=True``, see
:mod:`rlfj._accel.jit`). Compiling them takes tens of seconds, loading them from the cache well
under one; without a warm-up the first ``rlfj run`` after an install pays the compilation. The
warm-up runs each given scenario (or, without one, two built-in arms with the paper's
controller: a planar two-link arm and a 7-joint arm with orientation and arm-angle coordinates)
for a few control samples, with its outputs written to a temporary folder, so that every kernel
the full run will call is compiled with the argument types it will see: the kernels' types do
not depend on the arm, the task or the duration, so one short run of a scenario warms them all
for every scenario of the same controller and faults. A run compiles only its own trajectory's
x_d kernel (:mod:`rlfj.model.trajectory_kernels`), so the warm-up also evaluates a block of
every built-in trajectory type, the way a run does (:func:`trajectory_blocks`).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

#: a two-link planar arm (robots/planar2.urdf of the repository, without its visuals)
_PLANAR_URDF = """<?xml version="1.0"?>
<robot name="warmup_planar2">
  <link name="base"><inertial><mass value="1.0"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="link1"><inertial><origin xyz="0.5 0 0"/><mass value="1.0"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0838" iyz="0" izz="0.0833"/></inertial></link>
  <link name="link2"><inertial><origin xyz="0.5 0 0"/><mass value="1.0"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0838" iyz="0" izz="0.0833"/></inertial></link>
  <link name="ee"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/>
    <axis xyz="0 0 1"/><limit lower="-6.3" upper="6.3" effort="1000" velocity="100"/></joint>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/>
    <origin xyz="1.0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.3" upper="6.3" effort="1000" velocity="100"/></joint>
  <joint name="ee_fixed" type="fixed"><parent link="link2"/><child link="ee"/>
    <origin xyz="1.0 0 0"/></joint>
</robot>
"""

_PLANAR_SCENARIO = """name: warmup_planar2
robot:
  urdf: warmup_planar2.urdf
  gravity: [0.0, -9.81, 0.0]
  joints: {default: {stiffness: 100.0, damping: 0.0, rotor_inertia: 0.05}}
  initial: {q: [0.0, 1.5]}
task: {frame: ee, coordinates: [x, y]}
trajectory: {type: circle, center: [1.2, 0.6], radius: 0.3, axes: [x, y],
             angular_velocity: 1.0, ramp: 2.0, start_angle: 0.0}
controller:
  type: colbaugh_gallegos
  rate: 10000.0
  nominal_stiffness: 100.0
  gains: {k1: 0.1, k2: 2.0, gamma: 20.0, ka: 1.0, epsilon: 1.0, lambda: 50.0,
          sigma: [0.1, 0.1, 0.1], beta: [2000.0, 2000.0, 2000.0], b: 1.0, f0: 0.0}
simulation: {duration: 1.0, dt: 1.0e-4}
criteria:
  - {name: tracking, type: error_ball, after: 0.0, radius: 0.002}
"""

#: joint origins (xyz, rpy) of a 7-joint arm (the iiwa14's of robots/iiwa14.urdf)
_ARM7_JOINTS = (
    ("0 0 0.1575", "0 0 0"),
    ("0 0 0.2025", "1.5708 0 3.1416"),
    ("0 0.2045 0", "1.5708 0 3.1416"),
    ("0 0 0.2155", "1.5708 0 0"),
    ("0 0.1845 0", "-1.5708 3.1416 0"),
    ("0 0 0.2155", "1.5708 0 0"),
    ("0 0.081 0", "-1.5708 3.1416 0"),
)


def _arm7_urdf() -> str:
    inertial = (
        '<inertial><origin xyz="0 0.02 0.05"/><mass value="2.0"/>'
        '<inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.01"/></inertial>'
    )
    links = [f'<link name="link{i}">{inertial}</link>' for i in range(8)]
    joints = [
        f'<joint name="joint{i + 1}" type="revolute"><parent link="link{i}"/>'
        f'<child link="link{i + 1}"/><origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="0 0 1"/>'
        '<limit lower="-3" upper="3" effort="300" velocity="2"/></joint>'
        for i, (xyz, rpy) in enumerate(_ARM7_JOINTS)
    ]
    tool = (
        '<link name="tool0"/><joint name="tool0_fixed" type="fixed"><parent link="link7"/>'
        '<child link="tool0"/><origin xyz="0 0 0.045"/></joint>'
    )
    return (
        '<?xml version="1.0"?>\n<robot name="warmup_arm7">'
        + "".join([*links, *joints, tool])
        + "</robot>\n"
    )


#: the 7-joint arm with orientation and arm-angle coordinates (the other kinematics rows)
_ARM7_SCENARIO = """name: warmup_arm7
robot:
  urdf: warmup_arm7.urdf
  gravity: [0.0, 0.0, -9.81]
  joints: {default: {stiffness: 5000.0, damping: 2.0, rotor_inertia: 0.6}}
  initial: {q: [0.0, 0.7, 0.0, -1.5, 0.0, 0.94, 0.0]}
task:
  frame: tool0
  coordinates: [x, y, z, roll, pitch, yaw]
  augment:
    - {name: psi, type: arm_angle, shoulder: link2, elbow: link4, wrist: link6, desired: 0.0}
controller:
  type: colbaugh_gallegos
  rate: 5000.0
  gains: {k1: 0.1, k2: 2.0, gamma: 10.0, ka: 0.1, epsilon: 1.0, lambda: 50.0,
          sigma: [0.01, 0.01, 0.01], beta: [6000.0, 500.0, 500.0], b: 1.0, f0: 0.0}
simulation: {duration: 1.0, dt: 2.0e-4}
criteria:
  - {name: tracking, type: error_ball, after: 0.0, radius: 0.01}
"""


def builtin_scenarios(folder: Path) -> list[Path]:
    """Write the built-in warm-up scenarios (and their URDFs) into ``folder``."""
    (folder / "warmup_planar2.urdf").write_text(_PLANAR_URDF)
    (folder / "warmup_planar2.yaml").write_text(_PLANAR_SCENARIO)
    (folder / "warmup_arm7.urdf").write_text(_arm7_urdf())
    (folder / "warmup_arm7.yaml").write_text(_ARM7_SCENARIO)
    return [folder / "warmup_planar2.yaml", folder / "warmup_arm7.yaml"]


#: control samples each warm-up run simulates
SAMPLES = 5


def trajectory_blocks() -> None:
    """A block of x_d of every built-in trajectory type, and of held coordinates, through
    :meth:`rlfj.loop.sim.DesiredTask.evaluate_block` with the argument types a run's gives each
    kernel: a float64 (N,) times array, a C-contiguous (N, 5, n) block, int64 columns."""
    import numpy as np

    from rlfj.loop.sim import DesiredTask
    from rlfj.model.trajectories import (
        CircleTrajectory,
        Constant,
        FigureEightTrajectory,
        WaypointsTrajectory,
    )

    names = ("x", "y", "z")
    for tr in (
        CircleTrajectory((0.0, 0.0), 1.0, 1.0, axes=("x", "y"), ramp=1.0),
        FigureEightTrajectory((0.0, 0.0), 1.0, 1.0, 1.0, axes=("x", "y"), ramp=1.0),
        WaypointsTrajectory(("x", "y"), [0.0, 1.0], [[0.0, 0.0], [1.0, 1.0]]),
        Constant(("x",), [0.0]),
    ):
        times = np.zeros(2)
        DesiredTask(names, tr, np.zeros(len(names))).evaluate_block(times, np.zeros((2, 5, 3)))


def byte_compile() -> bool:
    """Write the bytecode of rlfj's modules beside them (``__pycache__``), as pip does when it
    installs a wheel: an editable install run with ``PYTHONDONTWRITEBYTECODE`` would otherwise
    compile every module it imports at every start. False where that folder is read-only."""
    import compileall

    try:
        return bool(compileall.compile_dir(str(Path(__file__).resolve().parents[1]), quiet=2))
    except OSError:
        return False


def warm_up(scenarios: Sequence[str | Path] = ()) -> list[tuple[str, float]]:
    """Write rlfj's bytecode (:func:`byte_compile`), then run each scenario (a sweep: its
    first case; none: the built-in arms) for :data:`SAMPLES` control samples with all
    outputs, twice: as ``rlfj run`` runs it (the first with its report) and as
    ``run_scenario``'s defaults do; (name, seconds) per scenario."""
    byte_compile()
    from rlfj.errors import ScenarioError
    from rlfj.runner import run_scenario
    from rlfj.scenario.load import load_scenario
    from rlfj.scenario.sweep import expand

    done: list[tuple[str, float]] = []
    with tempfile.TemporaryDirectory(prefix="rlfj-warmup-") as tmp:
        paths = [Path(p) for p in scenarios]
        if not paths:
            paths = builtin_scenarios(Path(tmp))
        for k, path in enumerate(paths):
            t0 = time.perf_counter()
            rate = load_scenario(path).spec.controller.rate
            scn = load_scenario(path, [f"simulation.duration={SAMPLES / rate!r}"])
            if scn.spec.sweep is not None:  # its first case that loads
                cases = expand(scn)
                good = [c.scenario for c in cases if c.scenario is not None]
                if not good:
                    raise ScenarioError([e for c in cases for e in c.errors])
                scn = good[0]
            # as `rlfj run` runs it (the record kept as its criteria read it; the report once:
            # its kernels do not depend on the scenario), then as the library's default does
            run_scenario(scn, Path(tmp) / f"cli{k}", report=k == 0, memory_limit_mb=0.0)
            run_scenario(scn, Path(tmp) / f"run{k}", report=False)
            done.append((scn.spec.name, time.perf_counter() - t0))
    trajectory_blocks()
    return done
