"""Robot logs made from rlfj's own open-loop runs, as a real robot's driver would record them.

The run is simulated at 40 kHz (dt = 2.5e-5 s: the semi-implicit Euler step's own lag of the
damping term, a K error of about D ω² dt / 2, stays well below the intervals), the command
updated and the state recorded every step; the "robot"
samples it at 1 kHz with jitter: sample k is the physics step nearest k ms plus a random
offset of up to ±0.3 ms, stamped with that step's exact time. Positions are quantised to an
encoder's resolution; the recorded torque carries white noise. The messages are
``sensor_msgs/msg/JointState``: /joint_states (link q) and /motor_states (motor θ, effort u).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from rlfj.tools.excitation import design

ROBOTS = Path(__file__).resolve().parent.parent / "robots"
JOINT_STATE_MSGDEF = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
T0_NS = 1_700_000_000_000_000_000  # the robot's clock at the first sample


@dataclass
class Truth:
    joints: tuple[str, ...]
    K: np.ndarray
    D: np.ndarray
    B: np.ndarray

    def critical(self) -> np.ndarray:
        return 2.0 * np.sqrt(self.K * self.B)


def experiment_yaml(
    urdf: str,
    joints: tuple[str, ...],
    truth: Truth,
    q0: list[float],
    link_inertia: np.ndarray,
    duration: float = 3.0,
    name: str = "ident",
    dt: float = 2.5e-5,
) -> dict:
    exc = design(
        joints,
        truth.K,
        truth.B,
        link_inertia,
        torque_bound=[50.0] * len(joints),
        motion_bound=[0.3] * len(joints),
    )
    signals = [s for e in exc for s in e.signals()]
    return {
        "name": name,
        "robot": {
            "urdf": str(ROBOTS / urdf),
            "gravity": [0.0, 0.0, 0.0],
            "joints": {
                "default": {"stiffness": 100.0, "damping": 0.0, "rotor_inertia": 0.1},
                **{
                    j: {
                        "stiffness": float(truth.K[i]),
                        "damping": float(truth.D[i]),
                        "rotor_inertia": float(truth.B[i]),
                    }
                    for i, j in enumerate(joints)
                },
            },
            "initial": {"q": list(q0)},
        },
        "task": {"frame": "ee", "coordinates": ["x", "y"]}
        if urdf == "planar2.urdf"
        else {
            "frame": "tool0",
            "coordinates": ["x", "y", "z", "roll", "pitch", "yaw"],
            "augment": [{"name": "j3", "type": "joint", "joint": "joint3"}],
        },
        "controller": {"type": "open_loop", "rate": 1.0 / dt, "signals": signals},
        "simulation": {"duration": duration, "dt": dt},
    }


def draw_truth(
    rng: np.random.Generator, joints: tuple[str, ...], link_inertia: np.ndarray, f_max: float = 40.0
) -> Truth:
    """K log-uniform in [10, 1e4] N m/rad (at most what puts the locked-rotor frequency
    √(K/M_jj)/2π at ``f_max``: a stiffer joint on a light link is not excited by a 1 kHz log),
    B log-uniform in [0.02, 0.5] kg m², damping ratio uniform in [0, 0.1] of 2√(K B)."""
    n = len(joints)
    B = np.exp(rng.uniform(np.log(0.02), np.log(0.5), n))
    kmax = np.minimum(1e4, (2 * math.pi * f_max) ** 2 / (1.0 / B + 1.0 / link_inertia))
    K = np.exp(rng.uniform(np.log(10.0), np.log(np.maximum(kmax, 10.0)), n))
    zeta = rng.uniform(0.0, 0.1, n)
    return Truth(joints, K, zeta * 2.0 * np.sqrt(K * B), B)


def sample_run(
    frame,
    joints,
    rng: np.random.Generator,
    rate_hz: float = 1000.0,
    jitter_s: float = 3e-4,
    quant_rad: float = 2 * math.pi / 2**20,
    torque_noise: float = 0.01,
):
    """(stamps ns, q, θ, u) sampled from a run's frame as the robot's driver would."""
    t = frame.index.to_numpy(dtype=float)
    dt = float(np.median(np.diff(t)))
    n_out = int((t[-1] - t[0]) * rate_hz)
    nominal = t[0] + np.arange(n_out) / rate_hz + 2e-3
    want = nominal + rng.uniform(-jitter_s, jitter_s, n_out)
    idx = np.clip(np.round((want - t[0]) / dt).astype(int), 0, len(t) - 1)
    idx = np.maximum.accumulate(idx)
    q = frame[[f"theta.{j}" for j in joints]].to_numpy()[idx]
    th = frame[[f"phi.{j}" for j in joints]].to_numpy()[idx]
    u = frame[[f"u.{j}" for j in joints]].to_numpy()[idx]
    q = np.round(q / quant_rad) * quant_rad
    th = np.round(th / quant_rad) * quant_rad
    u_rms = np.sqrt(np.mean(u**2, axis=0))
    u = u + rng.normal(0.0, 1.0, u.shape) * torque_noise * u_rms
    stamps = T0_NS + np.round(t[idx] * 1e9).astype(np.int64)
    return stamps, q, th, u


def _msg(stamp: int, names, pos, eff=None) -> dict:
    return {
        "header": {
            "stamp": {"sec": int(stamp // 1_000_000_000), "nanosec": int(stamp % 1_000_000_000)},
            "frame_id": "",
        },
        "name": list(names),
        "position": [float(v) for v in pos],
        "velocity": [],
        "effort": [] if eff is None else [float(v) for v in eff],
    }


def write_ros2_mcap(path: Path, stamps, names, q, th, u, motor_suffix: str = "") -> Path:
    """/joint_states (q) and /motor_states (θ, effort u) as sensor_msgs/msg/JointState."""
    from mcap_ros2.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE_MSGDEF)
        mnames = [n + motor_suffix for n in names]
        for k, st in enumerate(stamps):
            lt = int(st) + 150_000  # received 0.15 ms after the stamp
            w.write_message(
                "/joint_states", schema, _msg(st, names, q[k]), log_time=lt, publish_time=lt
            )
            w.write_message(
                "/motor_states",
                schema,
                _msg(st, mnames, th[k], u[k]),
                log_time=lt + 1000,
                publish_time=lt + 1000,
            )
        w.finish()
    return path


def write_rosbag2(path: Path, stamps, names, q, th, u) -> Path:
    """The same two topics as a ROS 2 bag directory written by rosbags."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=9) as w:
        cj = w.add_connection("/joint_states", JointState.__msgtype__, typestore=ts)
        cm = w.add_connection("/motor_states", JointState.__msgtype__, typestore=ts)
        empty = np.zeros(0)
        for k, st in enumerate(stamps):
            h = Header(
                stamp=Time(sec=int(st // 1_000_000_000), nanosec=int(st % 1_000_000_000)),
                frame_id="",
            )
            mj = JointState(
                header=h,
                name=list(names),
                position=np.asarray(q[k], float),
                velocity=empty,
                effort=empty,
            )
            mm = JointState(
                header=h,
                name=list(names),
                position=np.asarray(th[k], float),
                velocity=empty,
                effort=np.asarray(u[k], float),
            )
            w.write(cj, int(st) + 150_000, ts.serialize_cdr(mj, JointState.__msgtype__))
            w.write(cm, int(st) + 151_000, ts.serialize_cdr(mm, JointState.__msgtype__))
    return path


def write_yaml(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path
