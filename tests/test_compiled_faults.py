"""Every fault type in the compiled loop body against the Python loop, bit for bit.

The compiled body fires a fault's start and end in Python (on the owners of the state, with
the same code as the Python loop), takes the disturbance torques and the noise draws of a
batch from the faults' own functions and streams, and does the rest of each sample (the
measurement faults, the command faults, the plant's fault terms) in compiled code. Each case
here has its window edges inside the run and, with small batches, inside a batch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rlfj.scenario.load import load_scenario

from .same_run import assert_same_run, both_bodies

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"

FAULTS = {
    "payload": "{type: payload, link: ee, mass: 0.5, at: 0.02, until: 0.06}",
    "stiffness": "{type: stiffness, joint: j2, scale: 0.5, at: 0.01, until: 0.05}",
    "stiffness_damping": "{type: stiffness, damping: 3.0, at: 0.01}",
    "disturbance_sinusoid": "{type: torque_disturbance, joint: j1, side: link, "
    "shape: sinusoid, magnitude: 1.0, frequency: 5.0, at: 0.01, until: 0.07}",
    "disturbance_white_noise": "{type: torque_disturbance, side: motor, shape: white_noise, "
    "std: 0.5, at: 0.0155}",
    "disturbance_pulse": "{type: torque_disturbance, side: link, shape: pulse, magnitude: 3.0, "
    "period: 0.01, duty: 0.3, at: 0.015}",
    "disturbance_step": "{type: torque_disturbance, joint: j2, side: motor, shape: step, "
    "magnitude: 2.0, at: 0.03}",
    "friction_motor": "{type: friction, side: motor, viscous: 0.1, coulomb: 0.5, at: 0.01}",
    "friction_link": "{type: friction, side: link, viscous: 0.1, coulomb: 0.5, at: 0.02, "
    "until: 0.05}",
    "sensor_noise": "{type: sensor_noise, signal: theta, std: 1.0e-4, at: 0.0123, until: 0.05}",
    "sensor_bias": "{type: sensor_bias, signal: phi, joint: j1, value: 0.002, at: 0.01, "
    "until: 0.04}",
    "quantization": "{type: quantization, signal: phi_dot, resolution: 1.0e-3}",
    "dropout": "{type: dropout, signal: theta, joint: j2, at: 0.001, until: 0.02}",
    "saturation": "{type: actuator_saturation, max_abs: 20.0, max_rate: 1.0e5, until: 0.06}",
    "delay": "{type: delay, samples: 2, at: 0.02}",
}


def _scenario(faults: list[str], duration: float = 0.08):
    return load_scenario(
        SCENARIOS / "planar2_circle.yaml",
        [f"simulation.duration={duration}", f"faults=[{', '.join(faults)}]"],
    )


@pytest.mark.parametrize("kind", list(FAULTS))
def test_each_fault_type_runs_compiled_as_the_python_loop_runs_it(kind):
    fast, ref = both_bodies(_scenario([FAULTS[kind]]), batch_size=97)
    assert_same_run(fast, ref)
    assert [e.kind for e in ref.loop.events][:1] == ["fault_start"]


def test_every_fault_at_once_with_batches_that_split_the_windows():
    scn = _scenario(list(FAULTS.values()))
    for batch in (7, 1000):
        fast, ref = both_bodies(scn, batch_size=batch)
        assert_same_run(fast, ref)
    # the faults did something: the measured theta is not the true one, u is not u_cmd
    assert not np.array_equal(ref.signal("theta_meas"), ref.signal("theta"))
    assert not np.array_equal(ref.signal("u_cmd"), ref.signal("u"))
    assert np.abs(ref.signal("tau_dist_link")).max() > 0


def test_a_fault_on_the_7dof_arm_with_measurement_faults_records_the_true_task_signals():
    """With measurement faults the controller's task signals are not the truth: both bodies
    record the loop's own (the compiled kinematics at the true state)."""
    scn = load_scenario(
        SCENARIOS / "iiwa14_waypoints_arm_angle.yaml",
        [
            "simulation.duration=0.05",
            "faults=[{type: sensor_noise, signal: theta, std: 1.0e-5}, "
            "{type: torque_disturbance, joint: joint2, side: link, shape: step, magnitude: 5.0, "
            "at: 0.01}]",
        ],
    )
    fast, ref = both_bodies(scn)
    assert_same_run(fast, ref)


@pytest.mark.parametrize(
    ("name", "duration"),
    [
        ("delay_beyond_gains.yaml", None),  # diverges: both stop at the same sample
        ("noisy_encoders.yaml", 0.3),
        ("impulse_disturbance.yaml", 0.3),
        ("payload_pickup.yaml", 0.3),
        ("saturated_actuator.yaml", 0.3),
        ("stiffness_drop.yaml", 0.3),
    ],
)
@pytest.mark.slow
def test_the_shipped_fault_scenarios(name, duration):
    sets = [] if duration is None else [f"simulation.duration={duration}"]
    scn = load_scenario(SCENARIOS / "faults" / name, sets)
    fast, ref = both_bodies(scn)
    assert_same_run(fast, ref)
    if duration is None:
        assert ref.status == "diverged"
