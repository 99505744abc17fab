"""Faults: each type's effect on the plant, the measurement or the command; their schedule and
events; seeded streams and determinism; windowed criteria; ``expect: fail``; the shipped
fault scenarios."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from pydantic import TypeAdapter

from rlfj.controllers.base import Command, Measurement
from rlfj.errors import ScenarioError
from rlfj.loop.record import Event
from rlfj.model.faults import FaultSet, TorqueDisturbance, build_faults
from rlfj.runner import build, run_scenario
from rlfj.scenario.load import load_scenario, load_scenario_text
from rlfj.scenario.schema import Fault

from .conftest import SCENARIOS, write_scenario

FAULT = TypeAdapter(Fault)
G = 9.81
DT_C = 1e-4  # control period of the planar scenario (10 kHz)


def spec(**kw):
    return FAULT.validate_python(kw)


@pytest.fixture(scope="module")
def base_yaml() -> dict:
    return yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())


def short(base: dict, duration: float, faults: list[dict], **top) -> dict:
    d = copy.deepcopy(base)
    d["simulation"]["duration"] = duration
    d["faults"] = faults
    d["criteria"] = top.pop("criteria", [])
    d.update(top)
    return d


@pytest.fixture
def built(base_yaml, tmp_path):
    """A freshly built planar2 run (plant at rest at the circle's start), without faults."""
    return build(load_scenario(write_scenario(tmp_path, short(base_yaml, 0.1, []))))


class Recording:
    """A stand-in controller for FaultSet.bind: records what it measures, commands ``u_of_k``."""

    def __init__(self, n: int, u_of_k=None):
        self.seen: list[np.ndarray] = []
        self.u = np.zeros(n)
        self.u_of_k = u_of_k
        self.cmd = Command(self.u, {})

    def __call__(self, t, meas: Measurement, ref) -> Command:
        self.seen.append(np.concatenate([np.array(a, copy=True) for a in meas]))
        if self.u_of_k is not None:
            self.u[:] = self.u_of_k(len(self.seen) - 1)
        return self.cmd


def bound(built, specs, seed=0, u_of_k=None):
    fs = build_faults([spec(**s) for s in specs], built.plant, built.model.joint_names, seed, DT_C)
    events: list[Event] = []
    ctrl = Recording(built.plant.n, u_of_k)
    meas, control = fs.bind(built.plant, ctrl, events.append)
    return fs, meas, control, ctrl, events


# --------------------------------------------------------------------------- plant faults


def ee_and_joint_positions(plant):
    kin = plant.kinematics
    p_ee = kin.position(kin.body_index("ee"))
    p_j2 = kin.position(kin.body_index("link2"))  # joint j2 is link2's origin
    return p_ee, p_j2


def test_payload_changes_darts_gravity_torque_by_m_g_r(built):
    plant = built.plant
    g0 = plant.gravity_torques().copy()
    M0 = plant.mass_matrix().copy()
    fs, _, control, _, events = bound(
        built, [dict(type="payload", at=0.0, until=0.2, link="ee", mass=0.5, com=[0.0, 0.0, 0.0])]
    )
    control(0.0, None, None)
    p_ee, p_j2 = ee_and_joint_positions(plant)
    # gravity -y: a point mass m at p adds m g (p_x - joint_x) to each joint's gravity torque
    expected = g0 + 0.5 * G * np.array([p_ee[0], p_ee[0] - p_j2[0]])
    np.testing.assert_allclose(plant.gravity_torques(), expected, rtol=1e-9, atol=1e-12)
    # and the inertia: M gains m J_p^T J_p of the point
    assert plant.mass_matrix()[0, 0] == pytest.approx(
        M0[0, 0] + 0.5 * (p_ee[0] ** 2 + p_ee[1] ** 2)
    )
    control(0.2, None, None)  # the payload is put down again
    np.testing.assert_allclose(plant.gravity_torques(), g0, rtol=1e-12)
    assert [e.kind for e in events] == ["fault_start", "fault_end"]


def test_payload_offset_com_moves_the_body_com(built):
    plant = built.plant
    g0 = plant.gravity_torques().copy()
    _, _, control, _, _ = bound(
        built, [dict(type="payload", link="link2", mass=2.0, com=[0.25, 0.0, 0.0])]
    )
    control(0.0, None, None)
    R = plant.kinematics.rotation(plant.kinematics.body_index("link2"))
    p = plant.kinematics.position(plant.kinematics.body_index("link2")) + R @ [0.25, 0, 0]
    _, p_j2 = ee_and_joint_positions(plant)
    np.testing.assert_allclose(
        plant.gravity_torques(), g0 + 2.0 * G * np.array([p[0], p[0] - p_j2[0]]), rtol=1e-9
    )


def test_stiffness_scale_changes_tau_j_and_is_restored(built):
    plant = built.plant
    defl = plant.phi - plant.theta
    _, _, control, _, events = bound(
        built, [dict(type="stiffness", at=0.1, until=0.3, joint="j2", scale=0.5)]
    )
    control(0.0, None, None)
    np.testing.assert_allclose(plant.tau_J, 100.0 * defl)
    control(0.1, None, None)
    np.testing.assert_allclose(plant.tau_J, [100.0 * defl[0], 50.0 * defl[1]])
    assert plant.K.tolist() == [100.0, 50.0]
    control(0.3, None, None)
    assert plant.K.tolist() == [100.0, 100.0]
    assert [(e.t, e.kind) for e in events] == [(0.1, "fault_start"), (0.3, "fault_end")]


def test_damping_scale_variant(built):
    plant = built.plant
    plant.set_damping(0, 2.0)
    plant.phi_dot[:] = [1.0, 0.0]
    _, _, control, _, _ = bound(built, [dict(type="stiffness", joint="j1", damping=0.25)])
    control(0.0, None, None)
    assert plant.D[0] == 0.5
    assert plant.tau_J[0] == pytest.approx(100.0 * (plant.phi[0] - plant.theta[0]) + 0.5 * 1.0)


def one_step_rates(built, specs):
    """theta_dot, phi_dot after one physics step from rest with u = tau_J (rotors balanced)."""
    plant = built.plant
    plant.reset(built.theta0)
    _, _, control, _, _ = bound(built, specs, u_of_k=lambda k: plant.tau_J)
    command = control(0.0, None, None)
    plant.step(command.u)
    return plant.theta_dot.copy(), plant.phi_dot.copy()


def test_link_side_disturbance_shows_in_link_acceleration(built):
    M = built.plant.mass_matrix()
    base_td, base_pd = one_step_rates(built, [dict(type="delay", samples=1, at=5.0)])  # no-op
    td, pd = one_step_rates(
        built, [dict(type="torque_disturbance", joint="j1", side="link", magnitude=5.0)]
    )
    qdd = (td - base_td) / built.plant.dt
    np.testing.assert_allclose(qdd, np.linalg.solve(M, [5.0, 0.0]), rtol=1e-6)
    np.testing.assert_allclose(pd, base_pd, atol=1e-15)


def test_motor_side_disturbance_accelerates_the_rotor(built):
    base_td, base_pd = one_step_rates(built, [dict(type="delay", samples=1, at=5.0)])
    td, pd = one_step_rates(
        built, [dict(type="torque_disturbance", joint="j2", side="motor", magnitude=-2.0)]
    )
    # B phi_dd = u + d - tau_J, B = 0.05
    np.testing.assert_allclose((pd - base_pd) / built.plant.dt, [0.0, -2.0 / 0.05], rtol=1e-12)
    np.testing.assert_allclose(td, base_td, atol=1e-15)


def test_disturbance_shapes():
    rng = np.random.default_rng(0)
    j = np.array([0])

    def dist(shape, **kw):
        return TorqueDisturbance(
            "d",
            1.0,
            None,
            j,
            "link",
            shape,
            kw.pop("magnitude", 2.0),
            kw.pop("period", None),
            kw.pop("duty", 0.5),
            kw.pop("frequency", None),
            kw.pop("std", None),
            rng,
            "",
        )

    pulse = dist("pulse", period=0.1, duty=0.25)
    assert [pulse.value(t) for t in (1.0, 1.02, 1.03, 1.099, 1.1, 1.126)] == [2, 2, 0, 0, 2, 0]
    sine = dist("sinusoid", frequency=2.0)
    assert sine.value(1.125) == pytest.approx(2.0)  # a quarter period after 'at'
    assert sine.value(1.0) == pytest.approx(0.0)
    noise = dist("white_noise", magnitude=1.0, std=0.5)
    draws = np.array([noise.value(0.0)[0] for _ in range(20000)])
    assert draws.mean() == pytest.approx(1.0, abs=0.02)
    assert draws.std() == pytest.approx(0.5, rel=0.03)


def test_motor_friction_viscous_decay_and_coulomb_stick(built):
    plant = built.plant
    _, _, control, _, _ = bound(
        built,
        [
            dict(type="friction", side="motor", viscous=0.5, coulomb=0.0, joint="j1"),
            dict(type="friction", side="motor", coulomb=0.2, joint="j2"),
        ],
    )
    control(0.0, None, None)
    # spin the rotors with u = tau_J so only friction acts on them
    plant.phi_dot[:] = [1.0, 0.1]
    u = plant.tau_J.copy()
    for _ in range(10):
        u[:] = plant.tau_J
        plant.step(u)
    a = plant.dt / 0.05
    assert plant.phi_dot[0] == pytest.approx((1.0 / (1.0 + 0.5 * a)) ** 10, rel=1e-12)
    # Coulomb: |v| falls by c dt/B = 4e-4 per step while moving ...
    assert plant.phi_dot[1] == pytest.approx(0.1 - 10 * 0.2 * a, rel=1e-9)
    for _ in range(300):
        u[:] = plant.tau_J
        plant.step(u)
    assert plant.phi_dot[1] == 0.0  # ... and then it sticks, without chattering


def test_link_friction_uses_darts_joint_friction(built):
    plant = built.plant
    _, _, control, _, _ = bound(
        built, [dict(type="friction", side="link", viscous=3.0, joint="j2", at=0.0, until=1.0)]
    )
    control(0.0, None, None)
    assert plant.skeleton.getDof(1).getDampingCoefficient() == 3.0
    assert plant.skeleton.getDof(0).getDampingCoefficient() == 0.0
    control(1.0, None, None)
    assert plant.skeleton.getDof(1).getDampingCoefficient() == 0.0


# --------------------------------------------------------------------------- measurement faults


def test_measurement_faults_corrupt_only_what_the_controller_sees(built):
    plant = built.plant
    true = [a.copy() for a in (plant.theta, plant.theta_dot, plant.phi, plant.phi_dot)]
    fs, meas, control, ctrl, _ = bound(
        built, [dict(type="sensor_bias", signal="phi", joint="j1", value=0.002)]
    )
    control(0.0, None, None)
    assert meas.phi is not plant.phi
    np.testing.assert_array_equal(meas.phi, true[2] + [0.002, 0.0])
    for a, b in zip((plant.theta, plant.theta_dot, plant.phi, plant.phi_dot), true, strict=True):
        np.testing.assert_array_equal(a, b)
    assert {g.name for g in fs.groups()} >= {
        "theta_meas",
        "theta_dot_meas",
        "phi_meas",
        "phi_dot_meas",
    }


def test_noise_statistics_match_std(built):
    plant = built.plant
    _, meas, control, _, _ = bound(
        built, [dict(type="sensor_noise", signal="theta_dot", std=1.0e-3)]
    )
    n = 5000
    err = np.empty((n, 2))
    for k in range(n):
        control(k * DT_C, None, None)
        err[k] = meas.theta_dot - plant.theta_dot
    assert np.abs(err.mean(axis=0)).max() < 4 * 1e-3 / math.sqrt(n)
    np.testing.assert_allclose(err.std(axis=0), 1e-3, rtol=0.05)
    assert abs(np.corrcoef(err[:-1, 0], err[1:, 0])[0, 1]) < 0.05  # white: new draw per sample
    assert abs(np.corrcoef(err[:, 0], err[:, 1])[0, 1]) < 0.05  # independent per joint


def test_quantization_grid(built):
    plant = built.plant
    r = 1e-3
    _, meas, control, _, _ = bound(built, [dict(type="quantization", signal="theta", resolution=r)])
    for k, shift in enumerate(np.linspace(0, 0.01, 37)):
        plant.theta[:] = built.theta0 + shift
        control(k * DT_C, None, None)
        counts = meas.theta / r
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
        assert np.abs(meas.theta - plant.theta).max() <= r / 2 + 1e-15


def test_dropout_holds_the_last_value(built):
    plant = built.plant
    _, meas, control, _, events = bound(
        built, [dict(type="dropout", signal="theta", joint="j2", at=2 * DT_C, until=5 * DT_C)]
    )
    seen = []
    for k in range(7):
        plant.theta[:] = [0.1 * k, 0.2 * k]
        control(k * DT_C, None, None)
        seen.append(meas.theta.copy())
    seen = np.array(seen)
    np.testing.assert_allclose(seen[:, 0], 0.1 * np.arange(7))  # j1 unaffected
    np.testing.assert_allclose(seen[:, 1], [0.0, 0.2, 0.2, 0.2, 0.2, 1.0, 1.2])
    assert [e.kind for e in events] == ["fault_start", "fault_end"]


# --------------------------------------------------------------------------- command faults


def test_saturation_caps_u_and_rate(built):
    def u_of_k(k):
        return np.array([100.0 if k >= 3 else 0.0, -30.0])

    fs, _, control, _, _ = bound(
        built, [dict(type="actuator_saturation", max_abs=50.0, max_rate=2.0e5)], u_of_k=u_of_k
    )
    us = np.array([control(k * DT_C, None, None).u.copy() for k in range(8)])
    step = 2.0e5 * DT_C  # 20 N m per control sample
    np.testing.assert_allclose(us[:, 0], [0, 0, 0, 20, 40, 50, 50, 50])
    np.testing.assert_allclose(us[:, 1], [-20, -30, -30, -30, -30, -30, -30, -30])
    np.testing.assert_allclose(fs.u_cmd, [100.0, -30.0])  # the command itself is kept
    assert step == 20.0


def test_delay_shifts_u_by_n_samples(built):
    _, _, control, _, _ = bound(
        built, [dict(type="delay", samples=3)], u_of_k=lambda k: np.array([k + 1.0, -(k + 1.0)])
    )
    us = np.array([control(k * DT_C, None, None).u.copy() for k in range(8)])
    np.testing.assert_array_equal(us[:, 0], [0, 0, 0, 1, 2, 3, 4, 5])
    np.testing.assert_array_equal(us[:, 1], -us[:, 0])


# --------------------------------------------------------------------------- the shared contract

ONE_OF_EACH = [
    dict(type="payload", link="ee", mass=0.5),
    dict(type="stiffness", joint="j2", scale=0.5),
    dict(
        type="torque_disturbance",
        joint="j1",
        side="link",
        shape="sinusoid",
        magnitude=1.0,
        frequency=5.0,
    ),
    dict(type="torque_disturbance", side="motor", shape="white_noise", std=0.5),
    dict(type="sensor_noise", signal="theta", std=1e-4),
    dict(type="sensor_bias", signal="phi", joint="j1", value=0.002),
    dict(type="quantization", signal="phi_dot", resolution=1e-3),
    dict(type="dropout", signal="theta", at=0.001, until=0.002),
    dict(type="actuator_saturation", max_abs=20.0),
    dict(type="delay", samples=2),
    dict(type="friction", side="motor", viscous=0.1, coulomb=0.5),
    dict(type="friction", side="link", viscous=0.1, coulomb=0.5),
]


@pytest.mark.parametrize("fault", ONE_OF_EACH, ids=lambda f: f"{f['type']}-{f.get('side', '')}")
def test_every_fault_type_contract(base_yaml, tmp_path, fault):
    """Shapes, finiteness, events and determinism under a seed for every fault type."""

    def trace():
        b = build(load_scenario(write_scenario(tmp_path, short(base_yaml, 0.1, []))))
        fs, meas, control, _, events = bound(
            b, [fault], seed=7, u_of_k=lambda k: b.plant.tau_J + 1.0
        )
        rows = []
        for k in range(30):
            u = control(k * DT_C, None, None).u
            assert u.shape == (2,)
            b.plant.step(u)
            rows.append(np.concatenate([*meas, u, b.plant.theta, b.plant.phi]))
        return fs, np.array(rows), events

    fs, a, events = trace()
    _, b, _ = trace()
    assert np.isfinite(a).all()
    np.testing.assert_array_equal(a, b)
    assert events and events[0].kind == "fault_start"
    assert all(g.width == 2 for g in fs.groups())


def test_no_faults_bind_is_the_identity(built):
    fs = FaultSet([], built.model.joint_names)
    update = Recording(2)
    meas, control = fs.bind(built.plant, update, lambda ev: None)
    assert control is update
    assert meas.theta is built.plant.theta
    assert type(built.plant).step is built.plant.step.__func__  # the plain step, no fault terms
    assert fs.groups() == []


# --------------------------------------------------------------------------- streams, runs


def test_adding_a_fault_does_not_change_another_faults_noise(built):
    def noise(specs):
        _, meas, control, _, _ = bound(built, specs, seed=3)
        out = []
        for k in range(50):
            control(k * DT_C, None, None)
            out.append(meas.theta - built.plant.theta)
        return np.array(out)

    one = noise([dict(type="sensor_noise", signal="theta", std=1e-3)])
    two = noise(
        [
            dict(type="sensor_noise", signal="theta", std=1e-3),
            dict(type="sensor_noise", signal="phi", std=1e-3),
            dict(type="torque_disturbance", shape="white_noise", std=1.0),
        ]
    )
    np.testing.assert_array_equal(one, two)
    _, meas, control, _, _ = bound(
        built, [dict(type="sensor_noise", signal="theta", std=1e-3)], seed=4
    )
    control(0.0, None, None)
    assert not np.array_equal(meas.theta - built.plant.theta, one[0])


NOISY = [
    dict(type="sensor_noise", signal="theta", std=1e-4),
    dict(
        type="torque_disturbance",
        at=0.05,
        until=0.1,
        joint="j1",
        side="link",
        shape="white_noise",
        std=2.0,
    ),
    dict(
        name="kick",
        type="torque_disturbance",
        at=0.1,
        until=0.12,
        joint="j1",
        side="link",
        magnitude=20.0,
    ),
]


@pytest.fixture(scope="module")
def noisy_runs(base_yaml, tmp_path_factory):
    """The same noisy scenario run twice into MCAP logs, and once with a second noise fault."""
    tmp = tmp_path_factory.mktemp("noisy")
    crit = [
        {"name": "before_kick", "type": "error_ball", "before": 0.1, "radius": 0.01},
        {"name": "kick_window", "type": "error_ball", "after": 0.1, "before": 0.2, "radius": 1e-9},
    ]
    data = short(base_yaml, 0.2, NOISY, criteria=crit)
    data["outputs"] = {"mcap": {"rate_hz": None}}  # every control sample, byte for byte
    path = write_scenario(tmp, data)
    runs = [run_scenario(path, tmp / f"run{i}", report=False) for i in range(2)]
    more = write_scenario(
        tmp,
        short(base_yaml, 0.2, NOISY + [dict(type="sensor_noise", signal="phi_dot", std=1e-3)]),
        "more.yaml",
    )
    runs.append(run_scenario(more, write_outputs=False))
    return runs


def test_two_runs_record_identical_arrays(noisy_runs):
    a, b, _ = noisy_runs
    assert a.recorder.n == b.recorder.n == 2000
    for name in a.recorder.data:
        np.testing.assert_array_equal(a.signal(name), b.signal(name), err_msg=name)
    assert not np.array_equal(a.signal("theta_meas"), a.signal("theta"))  # the noise is there


def mcap_messages(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [
            (ch.topic, m.log_time, m.data)
            for _, ch, m in make_reader(f).iter_messages(log_time_order=True)
        ]


def test_two_runs_write_byte_identical_mcap_messages(noisy_runs):
    a, b, _ = noisy_runs
    ma = mcap_messages(a.out_dir / "run.mcap")
    mb = mcap_messages(b.out_dir / "run.mcap")
    assert len(ma) > 2000
    assert ma == mb
    events = [m for m in ma if m[0] == "/events" and b"rlfj/fault_" in m[2]]
    assert len(events) == 5  # noise start, white noise start/end, kick start/end
    assert sum(m[0] == "/events" for m in ma) == 7  # and the run's start and its verdict


def test_second_noise_fault_keeps_the_first_noise(noisy_runs):
    a, _, c = noisy_runs
    # theta differs between the runs (the controller saw other data), the theta noise doesn't
    assert not np.array_equal(a.signal("theta"), c.signal("theta"))
    noise_a = a.signal("theta_meas") - a.signal("theta")
    noise_c = c.signal("theta_meas") - c.signal("theta")
    np.testing.assert_allclose(noise_a, noise_c, rtol=0, atol=1e-15)
    np.testing.assert_allclose(noise_a.std(), 1e-4, rtol=0.05)


def test_events_in_loop_result_and_summary(noisy_runs):
    a, _, _ = noisy_runs
    got = [(e["kind"], e["name"], round(e["t"], 9)) for e in a.summary["events"]]
    assert got == [
        ("fault_start", "faults[0].sensor_noise", 0.0),
        ("fault_start", "faults[1].torque_disturbance", 0.05),
        ("fault_end", "faults[1].torque_disturbance", 0.1),
        ("fault_start", "kick", 0.1),
        ("fault_end", "kick", 0.12),
    ]
    assert [e.kind for e in a.loop.events] == [g[0] for g in got]
    d = a.signal("tau_dist_link")
    t = a.t
    np.testing.assert_array_equal(d[(t > 0.1 + 1e-9) & (t < 0.12 - 1e-9), 0], 20.0)
    assert np.all(d[t >= 0.12 - 1e-9] == 0.0)
    assert d[(t >= 0.05) & (t < 0.1 - 1e-9), 0].std() == pytest.approx(2.0, rel=0.15)


@pytest.fixture(scope="module")
def clean_run(base_yaml, tmp_path_factory):
    path = write_scenario(tmp_path_factory.mktemp("clean"), short(base_yaml, 0.2, []))
    return run_scenario(path, write_outputs=False)


def test_the_kick_reaches_the_plant_through_the_loop(noisy_runs, clean_run):
    a, _, _ = noisy_runs
    t = a.t
    gap = np.abs(a.signal("theta_dot") - clean_run.signal("theta_dot")).max(axis=1)
    before = gap[t < 0.05 - 1e-9].max()  # only the measurement noise differs
    after = gap[(t >= 0.12 - 1e-9)].max()  # the noise torque and the 20 N m kick acted
    assert after > 100 * before, (before, after)
    assert "theta_meas" not in clean_run.recorder.data  # no fault, no extra groups


def test_windowed_criteria_see_the_kick(noisy_runs):
    a, _, _ = noisy_runs
    by = {c["name"]: c for c in a.summary["criteria"]}
    assert by["before_kick"]["passed"]
    assert by["before_kick"]["window"] == {"after": 0.0, "before": 0.1}
    k = by["kick_window"]
    assert not k["passed"] and 0.1 <= k["worst_time"] < 0.2
    # the windows are the same samples a direct computation takes
    e, t = a.signal("e_norm")[:, 0], a.t
    assert k["value"] == pytest.approx(e[(t >= 0.1 - 1e-9) & (t < 0.2 - 1e-9)].max())
    assert a.status == "failed" and a.summary["expected_outcome_met"] is False


@pytest.mark.parametrize(
    ("expect", "radius", "met"),
    [("pass", 1.0, True), ("pass", 1e-9, False), ("fail", 1e-9, True), ("fail", 1.0, False)],
)
def test_expect_fail_semantics(base_yaml, tmp_path, expect, radius, met):
    crit = [{"name": "ball", "type": "error_ball", "radius": radius}]
    d = short(
        base_yaml,
        0.01,
        [dict(type="actuator_saturation", max_abs=5.0)],
        criteria=crit,
        expect=expect,
    )
    r = run_scenario(write_scenario(tmp_path, d), write_outputs=False)
    assert r.summary["expect"] == expect
    assert r.summary["expected_outcome_met"] is met
    assert r.passed is (radius == 1.0)  # `passed` stays the criteria verdict
    assert np.abs(r.signal("u")).max() <= 5.0
    assert np.abs(r.signal("u_cmd")).max() > 5.0


# --------------------------------------------------------------------------- invalid specs


def scenario_text(base: dict, faults_yaml: str) -> str:
    d = copy.deepcopy(base)
    d["robot"]["urdf"] = str((SCENARIOS / d["robot"]["urdf"]).resolve())
    return yaml.safe_dump(d, sort_keys=False) + "faults:\n" + faults_yaml


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ("{type: dropout, signal: theta, at: 2.0, until: 1.5}", "'until' (1.5) must be later"),
        ("{type: sensor_noise, signal: theta, std: -1.0}", "must be at least 0"),
        ("{type: torque_disturbance, shape: pulse, magnitude: 1.0}", "needs 'period'"),
        ("{type: actuator_saturation}", "give 'max_abs' and/or 'max_rate'"),
        ("{type: sensor_nois, signal: theta, std: 1.0}", "did you mean 'sensor_noise'"),
        ("{type: sensor_bias, signal: phi, value: 1.0, extra: 2}", "extra"),
    ],
)
def test_schema_errors_have_file_and_line(base_yaml, fault, message):
    text = scenario_text(base_yaml, "  - {type: delay, samples: 2}\n  - " + fault + "\n")
    line = text.count("\n", 0, text.index(fault.split(",")[0])) + 1
    with pytest.raises(ScenarioError) as err:
        load_scenario_text(text, "s.yaml")
    items = err.value.items
    assert len(items) == 1, str(err.value)
    assert items[0].line == line and items[0].path.startswith("faults.1")
    assert message in items[0].message


@pytest.mark.parametrize(
    ("fault", "key", "hint"),
    [
        ("{type: sensor_bias, signal: phi, joint: j3, value: 1.0}", "joint", "valid: j1, j2"),
        ("{type: stiffness, joint: j_2, scale: 0.5}", "joint", "did you mean 'j2'"),
        ("{type: payload, link: link3, mass: 1.0}", "link", "did you mean 'link2'"),
    ],
)
def test_unknown_names_are_scenario_errors_with_line(base_yaml, tmp_path, fault, key, hint):
    text = scenario_text(base_yaml, "  - {type: delay, samples: 2}\n  - " + fault + "\n")
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ScenarioError) as err:
        run_scenario(p, write_outputs=False)
    (item,) = err.value.items
    assert item.path == f"faults.1.{key}"
    assert item.line == text.count("\n") and item.col is not None
    assert hint in item.message
    assert str(item.line) in str(err.value) and str(p) in str(err.value)


# --------------------------------------------------------------------------- shipped scenarios

FAULT_SCENARIOS = sorted((SCENARIOS / "faults").glob("*.yaml"))


def test_fault_scenarios_are_valid_short_and_state_criteria():
    names = {p.stem for p in FAULT_SCENARIOS}
    assert {
        "payload_pickup",
        "stiffness_drop",
        "impulse_disturbance",
        "noisy_encoders",
        "saturated_actuator",
    } <= names
    expect_fail = []
    for p in FAULT_SCENARIOS:
        s = load_scenario(p).spec
        assert s.name == p.stem
        assert s.faults and s.criteria
        # a lap of the circle (6.28 s) before the fault and windows of a lap after it
        assert s.simulation.duration <= 18.0
        assert any(c.after > 0 or c.before is not None for c in s.criteria), p.name  # windowed
        if s.expect == "fail":
            expect_fail.append(p.stem)
    assert len(expect_fail) == 1


def test_noise_blocks_are_one_stream_however_they_are_cut():
    """A sensor's noise is the generator's draws in order, whatever the batches that take it:
    rows taken in pieces of any size, across block boundaries, scaled, or one by one, equal the
    same generator's draws made at once."""
    from rlfj.model.faults import _NOISE_BLOCK, _NormalBlocks

    m, width, std = 2 * _NOISE_BLOCK + 777, 3, 2.5e-3
    want = np.random.default_rng(42).standard_normal((m, width))
    blocks = _NormalBlocks(np.random.default_rng(42), width)
    got = np.empty((m, width))
    cuts = [0, 1, 999, _NOISE_BLOCK - 3, _NOISE_BLOCK + 5, 2 * _NOISE_BLOCK + 1, m]
    for a, b in zip(cuts, cuts[1:], strict=False):
        blocks.take_into(got[a:b], std)
    np.testing.assert_array_equal(got, std * want)
    one = _NormalBlocks(np.random.default_rng(42), width)
    rows = np.array([one.next().copy() for _ in range(_NOISE_BLOCK + 10)])
    np.testing.assert_array_equal(rows, want[: _NOISE_BLOCK + 10])
