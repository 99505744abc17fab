"""rlfj identify and the recorded-log readers (issue 28).

Accuracy: logs made by rlfj's own open-loop runs at drawn K, D, B (tests/recorded_logs.py),
sampled at 1 kHz with jitter, quantised, with torque noise, written as ROS 2 MCAP or a rosbags
bag; the identified values are compared with the drawn ones. Bad logs: each defect's one line.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from rlfj.cli import cli
from rlfj.outputs.recorded import (
    RecordedLogError,
    Stream,
    align,
    load_log_map,
    read_recorded,
)
from rlfj.scenario.load import load_scenario
from rlfj.tools.excitation import link_inertias
from rlfj.tools.identify import identify_log, lowpass_derivatives
from tests.recorded_logs import (
    JOINT_STATE_MSGDEF,
    Truth,
    draw_truth,
    experiment_yaml,
    sample_run,
    write_ros2_mcap,
    write_rosbag2,
    write_yaml,
)

PLANAR = ("planar2.urdf", ("j1", "j2"), [0.0, 1.5])
IIWA = (
    "iiwa14.urdf",
    tuple(f"joint{i}" for i in range(1, 8)),
    [0.0, 0.7, 0.0, -1.5, 0.0, 0.94, 0.0],
)


def _trial(tmp: Path, robot, seed: int, duration: float = 3.0):
    """(truth, log samples) of one open-loop run at drawn parameters."""
    from rlfj import run_scenario

    urdf, joints, q0 = robot
    n = len(joints)
    probe = experiment_yaml(
        urdf, joints, Truth(joints, np.full(n, 100.0), np.zeros(n), np.full(n, 0.1)), q0, np.ones(n)
    )
    M = link_inertias(load_scenario(write_yaml(tmp / "probe.yaml", probe)))
    rng = np.random.default_rng(seed)
    truth = draw_truth(rng, joints, M)
    data = experiment_yaml(urdf, joints, truth, q0, M, duration=duration, name=f"exp{seed}")
    path = write_yaml(tmp / f"exp{seed}.yaml", data)
    run = run_scenario(path, write_outputs=False)
    assert run.status == "passed"
    return truth, path, sample_run(run.to_pandas(), joints, rng)


def _check(truth: Truth, fits, hits: list[bool]) -> None:
    for i, j in enumerate(truth.joints):
        f = fits[j]
        K, B, D = (f[p] for p in ("stiffness", "rotor_inertia", "damping"))
        assert abs(K["value"] / truth.K[i] - 1) < 0.05, (j, K, truth.K[i])
        assert abs(B["value"] / truth.B[i] - 1) < 0.10, (j, B, truth.B[i])
        assert abs(D["value"] - truth.D[i]) < 0.10 * truth.critical()[i], (j, D, truth.D[i])
        for est, true in ((K, truth.K[i]), (B, truth.B[i]), (D, truth.D[i])):
            lo, hi = est["ci95"]
            hits.append(lo <= true <= hi)


@pytest.mark.slow
def test_identify_recovers_drawn_parameters_from_ros2_mcap(tmp_path):
    """2 and 7 joints, K from 10 to 1e4, damping 0-10 % of critical: K within 5 %, B within
    10 %, D within 10 % of critical, and the 95 % intervals hold the truth in >= 90 % of cases."""
    hits: list[bool] = []
    trials = [(PLANAR, s) for s in range(6)] + [(IIWA, s) for s in range(2)]
    ks = []
    for robot, seed in trials:
        truth, _, (st, q, th, u) = _trial(tmp_path, robot, seed)
        log = write_ros2_mcap(
            tmp_path / f"log{seed}_{len(truth.joints)}.mcap", st, truth.joints, q, th, u
        )
        rec = read_recorded(log, truth.joints)
        ident = identify_log(rec)
        assert ident.accepted, ident.refusals()
        _check(truth, {j: f.to_json() for j, f in ident.joints.items()}, hits)
        ks += list(truth.K)
    assert min(ks) < 30 and max(ks) > 3000  # the draws span the range
    coverage = sum(hits) / len(hits)
    print(f"95 % interval coverage: {sum(hits)} of {len(hits)} ({coverage:.3f})")
    assert coverage >= 0.9, f"coverage {coverage:.3f} of {len(hits)}"


def test_cli_identifies_from_a_rosbag2_directory(tmp_path):
    """The same through `rlfj identify --json` on a bag folder written by rosbags, with the
    joints named differently in the log; the written scenario carries the values."""
    truth, scn, (st, q, th, u) = _trial(tmp_path, PLANAR, 3)
    bag = write_rosbag2(tmp_path / "bag", st, ("shoulder", "elbow"), q, th, u)
    lmap = tmp_path / "map.yaml"
    lmap.write_text(
        "link:   {topic: /joint_states, field: position}\n"
        "motor:  {topic: /motor_states, field: position}\n"
        "torque: {topic: /motor_states, field: effort}\n"
        "names:  {j1: shoulder, j2: elbow}\n"
    )
    out = tmp_path / "sub" / "identified.yaml"
    res = CliRunner().invoke(
        cli,
        [
            "identify",
            str(bag),
            "--scenario",
            str(scn),
            "--map",
            str(lmap),
            "--out",
            str(out),
            "--report-dir",
            str(tmp_path / "rep"),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    hits: list[bool] = []
    _check(truth, data["joints"], hits)
    assert sum(hits) >= 5
    assert any("repeated" in s or "interval" in s for s in data["alignment"])
    assert "identify:" in res.stderr
    spec = load_scenario(out).spec
    K2 = spec.robot.joints.overrides()["j2"].stiffness
    assert K2 == pytest.approx(truth.K[1], rel=0.05)
    html = (tmp_path / "rep" / "identify.html").read_text()
    assert "θ predicted" in html and "<svg" in html


# --------------------------------------------------------------------------- the parts


def test_filter_derivatives_match_the_closed_form():
    """L[d^k/dt^k sin(ωt)] = |H(f)| ω^k sin(ωt + kπ/2) away from the ends."""
    fs, fc, f = 1000.0, 50.0, 7.0
    t = np.arange(3000) / fs
    w = 2 * math.pi * f
    x = np.sin(w * t)
    H = 1 / math.sqrt(1 + (f / fc) ** 8)
    y0, y1, y2 = lowpass_derivatives(x, fs, fc, (0, 1, 2))
    mid = slice(300, 2700)
    assert np.allclose(y0[mid], H * x[mid], atol=2e-3)
    assert np.allclose(y1[mid], H * w * np.cos(w * t[mid]), atol=2e-3 * w)
    assert np.allclose(y2[mid], -H * w * w * x[mid], atol=2e-3 * w * w)


def _streams(t_link, t_motor, f=lambda t: np.sin(3 * t)):
    ns = lambda t: np.round(np.asarray(t) * 1e9).astype(np.int64)  # noqa: E731
    return [
        Stream("link", "topic '/a' field 'position'", ns(t_link), f(np.asarray(t_link))[:, None]),
        Stream(
            "motor", "topic '/b' field 'position'", ns(t_motor), 2 * f(np.asarray(t_motor))[:, None]
        ),
    ]


def test_alignment_states_duplicates_gaps_and_rates():
    t_link = np.arange(0, 2.0, 1e-3)
    t_link = np.concatenate([t_link[:500], t_link[500:501], t_link[500:1000], t_link[1100:]])
    t_motor = np.arange(0, 2.0, 2e-3) + 3e-4
    log = align(_streams(t_link, t_motor), ("j1",), Path("x.mcap"))
    text = "\n".join(log.steps)
    assert "1 repeated stamp(s)" in text and "1 gap(s)" in text and "cubic spline" in text
    assert log.rate_hz == pytest.approx(1000.0)
    inside = (log.t + log.t0_s > 0.999) & (log.t + log.t0_s < 1.1)
    assert not log.valid[inside].any() and log.valid[~inside].all()
    tt = log.t + log.t0_s
    assert np.allclose(log.signals["link"][:, 0][log.valid], np.sin(3 * tt[log.valid]), atol=1e-6)
    assert np.allclose(log.signals["motor"][:, 0], 2 * np.sin(3 * tt), atol=1e-6)


def _small_mcap(path: Path, stamps, names=("j1",), topics=("/joint_states", "/motor_states")):
    from mcap_ros2.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        sc = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE_MSGDEF)
        for i, st in enumerate(stamps):
            s = int(st)
            lt = 10**9 + i * 10**6  # received in order; the header stamps may not be
            msg = {
                "header": {"stamp": {"sec": s // 10**9, "nanosec": s % 10**9}, "frame_id": ""},
                "name": list(names),
                "position": [math.sin(s * 1e-9)] * len(names),
                "velocity": [],
                "effort": [0.1] * len(names),
            }
            for tp in topics:
                w.write_message(tp, sc, msg, log_time=lt, publish_time=lt)
        w.finish()
    return path


@pytest.fixture
def planar_scenario(tmp_path):
    n = 2
    data = experiment_yaml(
        "planar2.urdf",
        ("j1", "j2"),
        Truth(("j1", "j2"), np.full(n, 100.0), np.zeros(n), np.full(n, 0.1)),
        [0.0, 1.5],
        np.ones(n),
    )
    return write_yaml(tmp_path / "s.yaml", data)


def _one_line(res, *words):
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    for w in words:
        assert w in lines[0], lines[0]
    assert "Traceback" not in res.output


def test_bad_log_missing_topic(tmp_path, planar_scenario):
    log = _small_mcap(
        tmp_path / "a.mcap", 1e9 + np.arange(500) * 1e6, ("j1", "j2"), ("/joint_states",)
    )
    res = CliRunner().invoke(cli, ["identify", str(log), "--scenario", str(planar_scenario)])
    _one_line(res, "a.mcap", "no topic '/motor_states'", "motor positions")


def test_bad_log_missing_joint(tmp_path, planar_scenario):
    log = _small_mcap(tmp_path / "b.mcap", 1e9 + np.arange(500) * 1e6, ("j1", "j3"))
    res = CliRunner().invoke(cli, ["identify", str(log), "--scenario", str(planar_scenario)])
    _one_line(res, "b.mcap", "no joint 'j2'", "/joint_states")


def test_bad_log_too_short(tmp_path, planar_scenario):
    log = _small_mcap(tmp_path / "c.mcap", 1e9 + np.arange(20) * 1e6, ("j1", "j2"))
    res = CliRunner().invoke(cli, ["identify", str(log), "--scenario", str(planar_scenario)])
    _one_line(res, "c.mcap", "too short")


def test_bad_log_clock_goes_backwards(tmp_path, planar_scenario):
    st = 1e9 + np.arange(2000) * 1e6
    st[300] = st[290]
    log = _small_mcap(tmp_path / "d.mcap", st, ("j1", "j2"))
    res = CliRunner().invoke(cli, ["identify", str(log), "--scenario", str(planar_scenario)])
    _one_line(res, "d.mcap", "non-monotonic clock", "sample 300")


def test_bad_map_key_names_file_and_line(tmp_path, planar_scenario):
    m = tmp_path / "m.yaml"
    m.write_text("link: {topic: /joint_states}\nmotr: {topic: /motor_states}\n")
    with pytest.raises(
        RecordedLogError, match=r"m.yaml:2: motr: unknown key \(did you mean 'motor'\?\)"
    ):
        load_log_map(m)


def test_refusal_names_joint_parameter_and_missing_excitation(tmp_path, planar_scenario):
    """A stiff joint whose link never resists (θ = q): the spring is never deflected."""
    fs = 1000.0
    t = np.arange(3000) / fs
    rng = np.random.default_rng(1)
    th = np.column_stack([np.sin(2 * np.pi * 3 * t), np.sin(2 * np.pi * 5 * t)])
    u = 0.2 * (-((2 * np.pi * np.array([3, 5])) ** 2)) * th + rng.normal(0, 0.01, th.shape)
    stamps = 10**9 + np.round(t * 1e9).astype(np.int64)
    log = write_ros2_mcap(tmp_path / "r.mcap", stamps, ("j1", "j2"), th, th, u)
    res = CliRunner().invoke(
        cli,
        [
            "identify",
            str(log),
            "--scenario",
            str(planar_scenario),
            "--report-dir",
            str(tmp_path / "r"),
        ],
    )
    assert res.exit_code == 1, res.output
    assert "refused: joint 'j1'" in res.output and "stiffness" in res.output
    assert "spring deflection" in res.output
    data = json.loads((tmp_path / "r" / "identify.json").read_text())
    assert data["accepted"] is False and data["refusals"]


def test_csv_with_a_column_map(tmp_path):
    t = np.arange(0, 1.0, 1e-3)
    import pandas as pd

    pd.DataFrame(
        {"time_ms": t * 1e3, "q_a": np.sin(t), "m_a": 2 * np.sin(t), "u_a": np.cos(t)}
    ).to_csv(tmp_path / "log.csv", index=False)
    m = tmp_path / "map.yaml"
    m.write_text(
        "link: {columns: 'q_{joint}'}\nmotor: {columns: 'm_{joint}'}\ntorque: "
        "{columns: 'u_{joint}'}\n"
        "names: {j1: a}\ntime: time_ms\ntime_unit: ms\n"
    )
    log = read_recorded(tmp_path / "log.csv", ("j1",), m)
    assert log.rate_hz == pytest.approx(1000.0)
    assert np.allclose(log.signal("motor", "j1"), 2 * np.sin(log.t + log.t0_s), atol=1e-9)
    assert np.allclose(log.signal("torque", "j1"), np.cos(log.t + log.t0_s), atol=1e-9)


def test_foxglove_json_joint_states(tmp_path):
    from mcap.writer import Writer

    p = tmp_path / "fox.mcap"
    with p.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("foxglove.JointStates", "jsonschema", b"{}")
        chans = {
            tp: w.register_channel(tp, "json", sid) for tp in ("/joint_states", "/motor_states")
        }
        for k in range(200):
            ns = 5 * 10**9 + k * 10**6
            for tp, c in chans.items():
                scale = 1.0 if tp == "/joint_states" else 3.0
                msg = {
                    "timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9},
                    "joints": [{"name": "j1", "position": scale * k * 1e-3, "effort": 0.5}],
                }
                w.add_message(c, log_time=ns, data=json.dumps(msg).encode(), publish_time=ns)
        w.finish()
    log = read_recorded(p, ("j1",))
    assert "foxglove.JointStates" in log.steps[0]
    assert np.allclose(log.signal("motor", "j1"), 3 * (log.t + log.t0_s - 5.0), atol=1e-9)
    assert np.allclose(log.signal("torque", "j1"), 0.5)


# --------------------------------------------------------------------------- the experiment


@pytest.mark.slow
def test_init_identification_writes_an_experiment_within_limits_and_torque_bound(tmp_path):
    """`rlfj init URDF --identification`: the iiwa under gravity, held by the motor-side PD,
    stays inside its joint limits and the torque bound, and every joint is excited enough for
    identify (accepted from the simulated run's own log)."""
    from rlfj import run_scenario
    from rlfj.model.urdf import read_urdf

    urdf = Path(__file__).resolve().parent.parent / "robots" / "iiwa14.urdf"
    exp = tmp_path / "exp.yaml"
    res = CliRunner().invoke(
        cli, ["init", str(urdf), "--identification", "--torque-bound", "300", "--out", str(exp)]
    )
    assert res.exit_code == 0, res.output
    spec = load_scenario(exp, ["simulation.duration=3.0"]).spec
    assert spec.controller.type == "open_loop" and spec.controller.hold is not None
    shapes = {s.shape for s in spec.controller.signals}
    assert "sine" in shapes
    run = run_scenario(load_scenario(exp, ["simulation.duration=3.0"]), tmp_path / "run")
    assert run.passed, run.message
    q = run.signal("theta")
    info = read_urdf(urdf)
    for i, j in enumerate(run.layout.joints):
        uj = info.joint(j)
        assert uj.lower <= q[:, i].min() and q[:, i].max() <= uj.upper, j
    assert np.abs(run.signal("u")).max() <= 300.0
    res = CliRunner().invoke(
        cli,
        [
            "identify",
            str(tmp_path / "run"),
            "--scenario",
            str(exp),
            "--report-dir",
            str(tmp_path / "rep"),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    for j, f in data["joints"].items():
        true = spec.robot.joints.overrides()[j]
        assert f["stiffness"]["value"] == pytest.approx(true.stiffness, rel=0.05), j
        assert f["rotor_inertia"]["value"] == pytest.approx(true.rotor_inertia, rel=0.10), j


def test_motor_hold_adds_the_pd_torque(tmp_path):
    """u = offset + kp (phi_h - phi) - kd phi_dot at every recorded sample (the run's own
    measurement), and the motor settles at phi_h."""
    from rlfj import run_scenario

    n = 2
    data = experiment_yaml(
        "planar2.urdf",
        ("j1", "j2"),
        Truth(("j1", "j2"), np.full(n, 500.0), np.full(n, 2.0), np.full(n, 0.1)),
        [0.0, 1.5],
        np.ones(n),
        duration=2.0,
        dt=1e-4,
    )
    data["controller"]["signals"] = [{"joint": "j2", "shape": "constant", "offset": 0.3}]
    data["controller"]["hold"] = {"kp": [40.0, 30.0], "kd": [8.0, 5.0], "phi": [0.2, 1.2]}
    run = run_scenario(write_yaml(tmp_path / "h.yaml", data), write_outputs=False)
    f = run.to_pandas()
    phi = f[["phi.j1", "phi.j2"]].to_numpy()
    phid = f[["phi_dot.j1", "phi_dot.j2"]].to_numpy()
    u = f[["u.j1", "u.j2"]].to_numpy()
    want = np.array([40.0, 30.0]) * (np.array([0.2, 1.2]) - phi) - np.array([8.0, 5.0]) * phid
    want[:, 1] += 0.3
    assert np.allclose(u, want, atol=1e-9)
    assert abs(phi[-1, 0] - 0.2) < 0.02 and abs(phi[-1, 1] - (1.2 + 0.3 / 30.0)) < 0.02


@pytest.mark.slow
def test_the_whole_loop_experiment_log_identify_tune_run(tmp_path):
    """The experiment (rlfj init --identification) run on a "robot" whose joints differ from
    the guess, its log a ROS 2 bag, rlfj identify onto the shipped planar circle, rlfj tune for
    the identified joints, and the tuned scenario passes its criteria."""
    import yaml

    from rlfj import run_scenario

    root = Path(__file__).resolve().parent.parent
    scn = tmp_path / "circle.yaml"
    text = (root / "scenarios" / "planar2_circle.yaml").read_text()
    scn.write_text(text.replace("../robots/planar2.urdf", str(root / "robots" / "planar2.urdf")))
    exp = tmp_path / "exp.yaml"
    res = CliRunner().invoke(
        cli,
        [
            "init",
            str(root / "robots" / "planar2.urdf"),
            "--identification",
            "--guess",
            str(scn),
            "--out",
            str(exp),
        ],
    )
    assert res.exit_code == 0, res.output
    # the robot: the truth is not the guess (K = 100, D = 0, B = 0.05 typed in the scenario)
    robot = yaml.safe_load(exp.read_text())
    truth = {"j1": (130.0, 0.3, 0.06), "j2": (75.0, 0.2, 0.04)}  # K, D, B
    for j, (K, D, B) in truth.items():
        robot["robot"]["joints"][j] = {"stiffness": K, "damping": D, "rotor_inertia": B}
    robot["simulation"]["duration"] = 6.0
    real = write_yaml(tmp_path / "robot.yaml", robot)
    run = run_scenario(real, write_outputs=False)
    assert run.passed, run.message
    st, q, th, u = sample_run(run.to_pandas(), ("j1", "j2"), np.random.default_rng(7))
    bag = write_rosbag2(tmp_path / "bag", st, ("j1", "j2"), q, th, u)
    ident = tmp_path / "identified.yaml"
    res = CliRunner().invoke(
        cli,
        [
            "identify",
            str(bag),
            "--scenario",
            str(scn),
            "--out",
            str(ident),
            "--report-dir",
            str(tmp_path / "rep"),
        ],
    )
    assert res.exit_code == 0, res.output
    joints = load_scenario(ident).spec.robot.joints.overrides()
    for j, (K, _, B) in truth.items():
        assert joints[j].stiffness == pytest.approx(K, rel=0.05)
        assert joints[j].rotor_inertia == pytest.approx(B, rel=0.10)
    tuned = tmp_path / "tuned.yaml"
    res = CliRunner().invoke(
        cli,
        [
            "tune",
            str(ident),
            "--out",
            str(tuned),
            "--budget",
            "8",
            "--jobs",
            "1",
            "--report-dir",
            str(tmp_path / "tune"),
        ],
    )
    assert tuned.exists(), res.output
    final = run_scenario(tuned, tmp_path / "final")
    assert final.passed, final.message


# --------------------------------------------------------------------------- recordings


def _short_experiment(tmp_path, name="ref"):
    data = experiment_yaml(
        "planar2.urdf",
        ("j1", "j2"),
        Truth(("j1", "j2"), np.array([200.0, 120.0]), np.array([0.5, 0.3]), np.array([0.05, 0.04])),
        [0.0, 1.5],
        np.array([1.74, 0.33]),
        duration=1.5,
        name=name,
        dt=1e-4,
    )
    return data


def test_matches_recording_passes_on_its_own_log_and_fails_at_20_percent_stiffness(tmp_path):
    from rlfj import run_scenario

    data = _short_experiment(tmp_path)
    data["outputs"] = {"mcap": {"rate_hz": None}}  # the recording: every control sample
    ref = run_scenario(write_yaml(tmp_path / "ref.yaml", data), tmp_path / "ref")
    assert (tmp_path / "ref" / "run.mcap").exists()
    data["name"] = "check"
    data["criteria"] = [
        {
            "name": "same_motion",
            "type": "matches_recording",
            "signal": "theta",
            "recording": "ref/run.mcap",
            "tolerance": 1e-3,
            "after": 0.1,
        }
    ]
    check = write_yaml(tmp_path / "check.yaml", data)
    same = run_scenario(check, write_outputs=False)
    assert same.passed, same.criteria
    assert same.criteria[0].value == pytest.approx(0.0, abs=1e-12)
    stiffer = [f"robot.joints.{j}.stiffness={1.2 * k}" for j, k in (("j1", 200.0), ("j2", 120.0))]
    changed = run_scenario(check, write_outputs=False, overrides=stiffer)
    assert not changed.passed
    # the value is the largest deviation, computed here independently
    q_ref = ref.signal("theta")
    q_new = changed.signal("theta")
    t = changed.t
    mask = t >= 0.1
    assert changed.criteria[0].value == pytest.approx(np.abs(q_new - q_ref)[mask].max(), rel=1e-9)


def test_compare_recorded_gives_rms_max_and_lag(tmp_path):
    """A run against its own motion recorded 4 ms late and 1 % larger (a ROS 2 MCAP): the lag
    is found, rms and max are those of the difference, compare.html overlays them."""
    from rlfj import run_scenario

    data = _short_experiment(tmp_path)
    run = run_scenario(write_yaml(tmp_path / "ref.yaml", data), tmp_path / "ref")
    f = run.to_pandas()
    t = f.index.to_numpy()
    sel = np.arange(0, len(t), 10)  # 1 kHz
    late = np.maximum(sel - 40, 0)  # the robot's signals 4 ms (40 steps) behind its stamps
    joints = ("j1", "j2")
    q = f[[f"theta.{j}" for j in joints]].to_numpy()[late]
    th = f[[f"phi.{j}" for j in joints]].to_numpy()[late]
    u = f[[f"u.{j}" for j in joints]].to_numpy()[late]
    stamps = 10**9 + np.round(t[sel] * 1e9).astype(np.int64)
    log = write_ros2_mcap(tmp_path / "rec.mcap", stamps, joints, 1.01 * q, th, u)
    res = CliRunner().invoke(
        cli,
        ["compare", str(tmp_path / "ref"), "--recorded", str(log), "--out", str(tmp_path / "cmp")],
    )
    assert res.exit_code == 0, res.output
    data = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    rows = {(r["signal"], r["joint"]): r for r in data["signals"]}
    for j in joints:
        assert rows[("phi", j)]["lag_s"] == pytest.approx(0.004, abs=2e-4)
        assert rows[("theta", j)]["lag_s"] == pytest.approx(0.004, abs=2e-4)
    html = (tmp_path / "cmp" / "compare.html").read_text()
    assert html.count("<svg") == len(data["signals"])
    # with the lag taken out (offset 4 ms) the motor signals match and q is off by 1 %
    res = CliRunner().invoke(
        cli,
        [
            "compare",
            str(tmp_path / "ref"),
            "--recorded",
            str(log),
            "--time-offset",
            "0.004",
            "--out",
            str(tmp_path / "cmp2"),
        ],
    )
    data = json.loads((tmp_path / "cmp2" / "compare.json").read_text())
    rows = {(r["signal"], r["joint"]): r for r in data["signals"]}
    dt_rec = 1e-3
    for i, j in enumerate(joints):
        # what is left is linear interpolation between the 1 kHz samples: dt^2/8 max |phi''|
        acc = np.abs(np.diff(f[f"phi_dot.{j}"].to_numpy()) / 1e-4).max()
        assert rows[("phi", j)]["max"] <= 1.1 * dt_rec**2 / 8 * acc + 1e-9
        want = 0.01 * np.abs(q[:, i]).max()
        assert rows[("theta", j)]["max"] == pytest.approx(want, rel=0.02)


def test_recorded_trajectory_follows_a_recorded_motion_and_holds_after_it(tmp_path):
    """x_d of `trajectory: {type: recorded}` from a run's x_d: the same path and rate (checked
    against the circle's closed-form x_d and ẋ_d), and held past the recording's end."""
    import yaml

    from rlfj import run_scenario

    root = Path(__file__).resolve().parent.parent
    base = yaml.safe_load((root / "scenarios" / "planar2_circle.yaml").read_text())
    base["robot"]["urdf"] = str(root / "robots" / "planar2.urdf")
    base["simulation"]["duration"] = 3.0
    base["criteria"] = []
    ref = run_scenario(write_yaml(tmp_path / "ref.yaml", base), tmp_path / "ref")
    rec = dict(base, name="replay")
    rec["trajectory"] = {
        "type": "recorded",
        "file": "ref/run.mcap",
        "group": "x_d",
        "axes": ["x", "y"],
        "smoothing_hz": 20.0,
    }
    rec["simulation"] = dict(base["simulation"], duration=3.5)
    run = run_scenario(write_yaml(tmp_path / "replay.yaml", rec), write_outputs=False)
    t = run.t
    xd = run.signal("x_d")
    xdd = run.signal("x_d_dot")
    ref_xd, ref_xdd = ref.signal("x_d"), ref.signal("x_d_dot")
    m = len(ref.t)
    assert np.allclose(t[:m], ref.t)
    mid = (t[:m] > 0.3) & (t[:m] < 2.7)
    assert np.abs(xd[:m][mid] - ref_xd[mid]).max() < 1e-5
    assert np.abs(xdd[:m][mid] - ref_xdd[mid]).max() < 1e-3
    after = t > 3.01
    assert mid.any() and np.allclose(xd[after], xd[after][0]) and np.allclose(xdd[after], 0.0)


def test_rotor_friction_regressors(tmp_path):
    """Rotor viscous and Coulomb friction (the plant's motor friction fault) come back with
    --friction both, and K, B, D stay within their bounds."""
    from rlfj import run_scenario

    data = _short_experiment(tmp_path, name="friction")
    data["simulation"]["duration"] = 3.0
    data["faults"] = [{"type": "friction", "side": "motor", "viscous": 0.2, "coulomb": 0.05}]
    run = run_scenario(write_yaml(tmp_path / "f.yaml", data), write_outputs=False)
    joints = ("j1", "j2")
    st, q, th, u = sample_run(run.to_pandas(), joints, np.random.default_rng(3))
    log = write_ros2_mcap(tmp_path / "f.mcap", st, joints, q, th, u)
    res = CliRunner().invoke(
        cli,
        [
            "identify",
            str(log),
            "--scenario",
            str(tmp_path / "f.yaml"),
            "--friction",
            "both",
            "--report-dir",
            str(tmp_path / "rep"),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    fits = json.loads(res.stdout)["joints"]
    K, D, B = {"j1": 200.0, "j2": 120.0}, {"j1": 0.5, "j2": 0.3}, {"j1": 0.05, "j2": 0.04}
    for j in joints:
        f = fits[j]
        assert f["stiffness"]["value"] == pytest.approx(K[j], rel=0.05)
        assert f["rotor_inertia"]["value"] == pytest.approx(B[j], rel=0.10)
        assert abs(f["damping"]["value"] - D[j]) < 0.1 * 2 * math.sqrt(K[j] * B[j])
        assert f["motor_viscous"]["value"] == pytest.approx(0.2, rel=0.1)
        assert f["motor_coulomb"]["value"] == pytest.approx(0.05, rel=0.2)
