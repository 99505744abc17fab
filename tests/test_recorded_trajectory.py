"""`trajectory: {type: recorded, signal: joints}` (issue 28, item 4): recorded link positions
q_rec(t) become x_d(t) = L[h(q_rec(t))] through the task's forward kinematics h.

The recording is rlfj's own run of the planar two-link arm (run.mcap at full rate, and the same
q as a ROS 2 MCAP's /joint_states under other joint names); x_d is checked against the planar
arm's closed-form forward kinematics, the link lengths read from robots/planar2.urdf, and
against the stated filter |H(f)|^2 = 1/(1 + (f/f_s)^8) on the mirror-extended signal written
out here with numpy's FFT.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from rlfj.cli import cli
from rlfj.errors import ScenarioError
from rlfj.scenario.load import load_scenario
from tests.recorded_logs import JOINT_STATE_MSGDEF, write_yaml

ROOT = Path(__file__).resolve().parent.parent
URDF = ROOT / "robots" / "planar2.urdf"
SMOOTHING_HZ = 20.0
RECORDED_S = 1.0  # the recording: 0 <= t < 1 s


def _link_lengths() -> tuple[float, float]:
    """l1 = |origin of j2| (link1's frame to link2's), l2 = |origin of ee_fixed|, from the URDF."""
    joints = {j.get("name"): j for j in ET.parse(URDF).getroot().iter("joint")}

    def length(name: str) -> float:
        xyz = [float(v) for v in joints[name].find("origin").get("xyz").split()]  # type: ignore[union-attr]
        return float(np.hypot(xyz[0], xyz[1]))

    assert [float(v) for v in joints["j1"].find("origin").get("xyz").split()] == [0, 0, 0]  # type: ignore[union-attr]
    return length("j2"), length("ee_fixed")


def _fk(q: np.ndarray) -> np.ndarray:
    """x = (l1 cos q1 + l2 cos(q1 + q2), l1 sin q1 + l2 sin(q1 + q2)), (N, 2)."""
    l1, l2 = _link_lengths()
    a, b = q[:, 0], q[:, 0] + q[:, 1]
    return np.stack([l1 * np.cos(a) + l2 * np.cos(b), l1 * np.sin(a) + l2 * np.sin(b)], axis=1)


def _fk_velocity(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """ẋ = J(q) q̇ of the planar arm, (N, 2)."""
    l1, l2 = _link_lengths()
    a, b = q[:, 0], q[:, 0] + q[:, 1]
    ad, bd = qd[:, 0], qd[:, 0] + qd[:, 1]
    return np.stack(
        [-l1 * np.sin(a) * ad - l2 * np.sin(b) * bd, l1 * np.cos(a) * ad + l2 * np.cos(b) * bd],
        axis=1,
    )


def _smoothed(x: np.ndarray, fs: float, fc: float, order: int) -> np.ndarray:
    """The stated smoothing, written out: mirror-extend (period 2N), multiply the spectrum by
    H(f) (i 2 pi f)^order with |H|^2 = 1/(1 + (f/fc)^8), transform back."""
    n = len(x)
    ext = np.concatenate([x, x[::-1]])
    f = np.fft.rfftfreq(2 * n, 1.0 / fs)
    gain = (2j * np.pi * f) ** order / np.sqrt(1.0 + (f / fc) ** 8)
    if order % 2:
        gain[-1] = 0.0
    return np.fft.irfft(np.fft.rfft(ext, axis=0) * gain[:, None], n=2 * n, axis=0)[:n]


def _base() -> dict:
    data = yaml.safe_load((ROOT / "scenarios" / "planar2_circle.yaml").read_text())
    data["robot"]["urdf"] = str(URDF)
    data["criteria"] = []
    return data


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 1 s run of the planar arm from rest to rest (a quintic segment over 0.8 s), its
    run.mcap at every control sample (10 kHz): (folder, the run's own result)."""
    from rlfj import run_scenario

    tmp = tmp_path_factory.mktemp("recorded_joints")
    data = _base()
    data["name"] = "recorded_motion"
    data["trajectory"] = {
        "type": "waypoints",
        "axes": ["x", "y"],
        "times": [0.0, 0.8],
        "points": [[1.5, 0.6], [1.4, 0.75]],
    }
    data["simulation"]["duration"] = RECORDED_S
    data["outputs"] = {"mcap": {"rate_hz": None}}
    ref = run_scenario(write_yaml(tmp / "ref.yaml", data), tmp / "ref")
    assert (tmp / "ref" / "run.mcap").is_file()
    return tmp, ref


def _replay(tmp: Path, trajectory: dict, duration: float = 1.3, name: str = "replay") -> Path:
    data = _base()
    data["name"] = name
    data["trajectory"] = trajectory
    data["simulation"]["duration"] = duration
    data["criteria"] = [{"name": "tracking", "type": "error_ball", "after": 0.3, "radius": 0.01}]
    return write_yaml(tmp / f"{name}.yaml", data)


def test_recorded_joint_positions_become_x_d_through_the_forward_kinematics(recording):
    """x_d(t) = L[h(q_rec)](t): at several times within 1e-4 m of the closed-form h(q_rec)
    (the filter's accuracy on this motion: what it takes off is the joints' ringing above
    20 Hz), and to 1e-9 of the stated filter applied to h(q_rec) here; ẋ_d likewise against
    J(q_rec) q̇_rec and the filter's derivative; held past the recording's end; a run tracking
    it passes a 1 cm error ball."""
    from rlfj import run_scenario

    tmp, ref = recording
    path = _replay(
        tmp,
        {
            "type": "recorded",
            "signal": "joints",
            "file": "ref/run.mcap",
            "smoothing_hz": SMOOTHING_HZ,
        },
    )
    run = run_scenario(path, write_outputs=False)
    assert run.status == "passed", run.criteria
    q, qd = ref.signal("theta"), ref.signal("theta_dot")
    m = len(ref.t)
    assert np.allclose(run.t[:m], ref.t)
    xd, xdd = run.signal("x_d")[:m], run.signal("x_d_dot")[:m]
    fs = 1.0 / float(np.median(np.diff(ref.t)))
    x_rec = _fk(q)
    assert np.ptp(x_rec, axis=0).min() > 0.1  # the recording moves in x and y
    at = np.searchsorted(ref.t, [0.02, 0.2, 0.4, 0.5, 0.6, 0.75, 0.9, 0.98])
    assert np.abs(xd[at] - x_rec[at]).max() < 1e-4
    assert np.abs(xd - _smoothed(x_rec, fs, SMOOTHING_HZ, 0)).max() < 1e-9
    v_rec = _fk_velocity(q, qd)
    assert np.abs(v_rec).max() > 0.2
    mid = at[1:-1]  # (the mirror extension makes ẋ_d zero at both ends)
    assert np.abs(xdd[mid] - v_rec[mid]).max() < 0.01
    # (at the last sample, the recording's end, the held ẋ_d = 0 takes over)
    assert np.abs(xdd[:-1] - _smoothed(x_rec, fs, SMOOTHING_HZ, 1)[:-1]).max() < 1e-7
    after = run.t > RECORDED_S + 0.01
    assert after.sum() > 100
    assert np.allclose(run.signal("x_d")[after], xd[-1], atol=1e-12)
    assert np.allclose(run.signal("x_d_dot")[after], 0.0)


def test_a_ros2_joint_states_topic_with_a_log_map_gives_the_same_x_d(recording):
    """The same q as /joint_states of a ROS 2 MCAP (1 kHz, joints named shoulder and elbow,
    no /motor_states), read through an inline log map: x_d at the run's t = 0.3 .. 0.7 s,
    0.25 s of recording time offset, is the closed-form h(q_rec(t + 0.25)) to 1e-4 m."""
    from mcap_ros2.writer import Writer

    from rlfj.model.build import build

    tmp, ref = recording
    q = ref.signal("theta")[::10]
    t = ref.t[::10]
    t0 = 1_700_000_000_000_000_000
    with (tmp / "bag.mcap").open("wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE_MSGDEF)
        for k, tk in enumerate(t):
            st = t0 + int(round(tk * 1e9))
            msg = {
                "header": {"stamp": {"sec": st // 10**9, "nanosec": st % 10**9}, "frame_id": ""},
                "name": ["elbow", "shoulder"],  # in the log's own order
                "position": [float(q[k, 1]), float(q[k, 0])],
                "velocity": [],
                "effort": [],
            }
            w.write_message("/joint_states", schema, msg, log_time=st, publish_time=st)
        w.finish()
    path = _replay(
        tmp,
        {
            "type": "recorded",
            "signal": "joints",
            "file": "bag.mcap",
            "map": {
                "link": {"topic": "/joint_states", "field": "position"},
                "names": {"j1": "shoulder", "j2": "elbow"},
            },
            "axes": ["x", "y"],
            "time_offset": 0.25,
            "smoothing_hz": SMOOTHING_HZ,
        },
        name="from_bag",
    )
    built = build(load_scenario(path))
    times = np.array([0.3, 0.4, 0.5, 0.6, 0.7])
    xd = np.array([built.desired.evaluate(float(s))[0].copy() for s in times])
    rec = np.searchsorted(ref.t, times + 0.25)
    assert np.abs(xd - _fk(ref.signal("theta")[rec])).max() < 1e-4


def test_a_task_only_key_with_a_joint_signal_is_one_line_exit_2(recording):
    tmp, _ = recording
    path = _replay(
        tmp,
        {
            "type": "recorded",
            "signal": "joints",
            "file": "ref/run.mcap",
            "columns": "q_{axis}",
        },
        name="bad_combination",
    )
    line = next(
        i for i, s in enumerate(path.read_text().splitlines(), 1) if s.strip().startswith("columns")
    )
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    assert [(i.line, i.path) for i in exc.value.items] == [(line, "trajectory.columns")]
    res = CliRunner().invoke(cli, ["validate", str(path)])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{path.name}:{line}:" in lines[0], res.stderr
    assert "trajectory.columns: only with signal: task" in lines[0]


def test_a_bad_key_of_an_inline_log_map_is_one_line_at_its_own_line(recording):
    tmp, _ = recording
    path = _replay(
        tmp,
        {
            "type": "recorded",
            "signal": "joints",
            "file": "ref/run.mcap",
            "map": {"link": {"topic": "theta", "fild": "position"}},
        },
        name="bad_map",
    )
    line, col = next(
        (i, s.index("position") + 1)  # the value's line and column
        for i, s in enumerate(path.read_text().splitlines(), 1)
        if s.strip().startswith("fild")
    )
    res = CliRunner().invoke(cli, ["validate", str(path)])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert lines == [
        f"{path}:{line}:{col}: trajectory.map.link.fild: unknown key (did you mean 'field'?)"
    ], res.stderr
