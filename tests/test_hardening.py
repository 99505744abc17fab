"""Hardening (issue 9): divergence, the wall-clock budget, the integration-step warning,
Ctrl-C / SIGTERM during `rlfj run`, and determinism of the MCAP message data.

Every check reads the run's own files back (``rerun mcap check``, ``rerun rrd verify``,
``rlfj.read_run``, mcap's reader) or recomputes the expected value independently (a bare loop
of controller and plant for the first non-finite sample, the planar arm's closed-form mass
matrix for the inertia each joint sees). Nothing asserts on wall-clock time.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

import rlfj
from rlfj.cli import format_verdict
from rlfj.controllers.base import Measurement, Reference
from rlfj.errors import ScenarioError
from rlfj.loop.record import Batch
from rlfj.outputs.sinks.base import RunInfo, RunOutcome, Sink
from rlfj.runner import build, integration_warnings, run_scenario
from rlfj.scenario.load import load_scenario, load_scenario_text

from .conftest import ROOT, SCENARIOS, write_scenario

BIN = Path(sys.executable).parent
RLFJ = BIN / "rlfj"
RERUN = BIN / "rerun"
PLANAR = SCENARIOS / "planar2_circle.yaml"


#: run.mcap with every control sample (the default is a 500 Hz stream): the log is checked
#: sample for sample
FULL_RATE_LOG = {"mcap": {"rate_hz": None}}


def planar(**changes: object) -> dict:
    """The shipped planar scenario with ``key.path: value`` changes."""
    data = yaml.safe_load(PLANAR.read_text())
    for path, value in changes.items():
        node = data
        *parents, last = path.split("__")
        for p in parents:
            node = node[p]
        node[last] = value
    return data


def mcap_check(path: Path) -> None:
    res = subprocess.run(
        [str(RERUN), "mcap", "check", str(path)], capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stdout + res.stderr


def rrd_verify(path: Path) -> None:
    res = subprocess.run(
        [str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stdout + res.stderr


def messages(path: Path) -> list[tuple[str, int, int, int, bytes]]:
    """Every message of an MCAP log in file order: topic, sequence, log and publish time, bytes."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [
            (ch.topic, m.sequence, m.log_time, m.publish_time, bytes(m.data))
            for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
        ]


def channels(path: Path) -> list[tuple[str, str, bytes, dict]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [
        (
            c.topic,
            summary.schemas[c.schema_id].name,
            summary.schemas[c.schema_id].data,
            dict(c.metadata),
        )
        for c in sorted(summary.channels.values(), key=lambda c: c.id)
    ]


def leftovers(run_dir: Path) -> list[str]:
    return sorted(p.name for p in run_dir.iterdir() if p.suffix in (".part", ".tmp"))


# --- divergence -------------------------------------------------------------------------------

DIVERGING = {
    "stiffness_1e12": {"robot__joints__default__stiffness": 1e12},
    "gain_ka_1e9": {"controller__gains__ka": 1e9},
}
MESSAGE = re.compile(r"non-finite (?P<signal>\w+)\.(?P<joint>\w+)\S* .*at t = (?P<t>\S+) s")


def first_nonfinite_sample(scenario: Path) -> float:
    """Time of the first control sample at which theta, theta_dot, phi, phi_dot or u is not
    finite: the same controller and plant stepped by hand, with no divergence check."""
    scn = load_scenario(scenario)
    b = build(scn)
    b.controller.reset(scn.spec.controller, np.random.default_rng(scn.spec.simulation.seed))
    pl = b.plant
    meas = Measurement(pl.theta, pl.theta_dot, pl.phi, pl.phi_dot)
    ref = Reference(b.desired.derivs)
    with np.errstate(all="ignore"):
        for _ in range(10_000):
            t = pl.steps * pl.dt
            b.desired.evaluate(t)
            u = b.controller.update(t, meas, ref).u
            state = np.concatenate([pl.theta, pl.theta_dot, pl.phi, pl.phi_dot, u])
            if not np.isfinite(state).all():
                return t
            for _ in range(b.decimation):
                pl.step(u)
    raise AssertionError("never became non-finite")


@pytest.fixture(scope="module", params=list(DIVERGING))
def diverged(request, tmp_path_factory):
    d = tmp_path_factory.mktemp(request.param)
    data = planar(simulation__duration=0.05, **DIVERGING[request.param])
    data["outputs"] = FULL_RATE_LOG
    scenario = write_scenario(d, data)
    result = run_scenario(scenario, d / "run")
    return scenario, result


def test_divergence_stops_within_one_control_step_and_names_time_joint_and_signal(diverged):
    scenario, result = diverged
    assert result.status == "diverged" and not result.passed
    m = MESSAGE.search(result.message)
    assert m, result.message
    assert m["signal"] in {g.name for g in result.layout.groups}
    assert m["joint"] in result.layout.joints
    t_div = float(m["t"])
    period = 1.0 / result.scenario.spec.controller.rate
    t_bad = first_nonfinite_sample(scenario)
    assert t_bad - period - 1e-12 <= t_div <= t_bad + 1e-12
    # the run stopped there: no physics step beyond the control sample after it
    assert result.loop.physics_steps * result.scenario.spec.simulation.dt <= t_div + period + 1e-12
    summary = json.loads((result.out_dir / "summary.json").read_text())
    assert summary["status"] == "diverged" and summary["message"] == result.message
    assert [e["kind"] for e in summary["events"]].count("diverged") == 1


def test_a_diverged_run_leaves_a_valid_mcap_up_to_the_divergence(diverged):
    _, result = diverged
    log = result.out_dir / "run.mcap"
    mcap_check(log)
    rrd_verify(result.out_dir / "run.rrd")
    assert leftovers(result.out_dir) == []
    frame = rlfj.read_run(log)
    t_div = float(MESSAGE.search(result.message)["t"])
    assert len(frame) == result.loop.samples > 0
    assert frame.index[-1] == pytest.approx(t_div, abs=1e-12)
    assert np.isfinite(frame.to_numpy(dtype=float)).all()


def test_unstable_step_is_warned_before_the_run_in_the_summary_and_the_verdict(diverged):
    scenario, result = diverged
    summary = json.loads((result.out_dir / "summary.json").read_text())
    warnings = summary["warnings"]
    if result.scenario.spec.robot.joints.default.stiffness < 1e9:  # the gain case: a sound plant
        assert warnings == []
        return
    # computed at the initial state (the diverged plant's state is garbage by now)
    assert warnings == integration_warnings(build(load_scenario(scenario)).plant, ["j1", "j2"])
    assert [w.split(":")[1].strip() for w in warnings] == ["joint j1", "joint j2"]
    assert all("unstable" in w for w in warnings)
    text = format_verdict(summary)
    assert all(f"warning: {w}" in text for w in warnings)


# --- the integration-step warning --------------------------------------------------------------


def omega_dt(stiffness: float, b_rot: float, inertia: float, dt: float) -> float:
    return math.sqrt(stiffness * (1 / b_rot + 1 / inertia)) * dt


def planar_inertias(q2: float) -> tuple[float, float]:
    """M_11, M_22 of robots/planar2.urdf (two 1 kg, 1 m links, centre at 0.5 m, izz 0.0833)."""
    m, lc, ll, izz = 1.0, 0.5, 1.0, 0.0833
    m22 = izz + m * lc**2
    m11 = 2 * izz + m * lc**2 + m * (ll**2 + lc**2 + 2 * ll * lc * math.cos(q2))
    return m11, m22


@pytest.mark.parametrize(
    ("target", "expect"), [(0.05, None), (1.0, "inaccurate"), (2.5, "unstable")]
)
def test_the_warning_uses_sqrt_k_over_b_and_the_link_inertia(tmp_path, target, expect):
    dt, b_rot = 1e-4, 0.05
    _, m22 = planar_inertias(0.0)
    k2 = (target / dt) ** 2 / (1 / b_rot + 1 / m22)  # joint j2 at omega dt = target
    data = planar()
    data["robot"]["joints"]["j2"] = {"stiffness": k2}
    b = build(load_scenario(write_scenario(tmp_path, data)))
    m11, m22 = planar_inertias(float(b.theta0[1]))
    assert np.diag(b.plant.mass_matrix()) == pytest.approx([m11, m22], rel=1e-3)
    warnings = integration_warnings(b.plant, b.model.joint_names)
    assert omega_dt(100.0, b_rot, m11, dt) < 0.5  # j1 keeps the shipped K = 100
    if expect is None:
        assert warnings == []
        return
    (w,) = warnings
    assert w.startswith("integration: joint j2:")
    assert f"= {omega_dt(k2, b_rot, m22, dt):.3g} " in w
    assert expect in w and ("unstable" in w) == (expect == "unstable")


def test_the_stability_limit_is_where_the_plant_blows_up(tmp_path):
    """Just below omega dt = 2 the spring of the (otherwise held) distal joint rings but stays
    bounded; just above it, it grows without bound: the warning's threshold is the plant's."""
    dt, b_rot = 1e-4, 0.05
    peaks = {}
    for target in (1.9, 2.1):
        _, m22 = planar_inertias(0.0)
        k2 = (target / dt) ** 2 / (1 / b_rot + 1 / m22)
        data = planar(robot__gravity=[0.0, 0.0, 0.0])
        data["robot"]["joints"]["j2"] = {"stiffness": k2}
        b = build(load_scenario(write_scenario(tmp_path, data, f"k{target}.yaml")))
        pl = b.plant
        pl.reset(b.theta0, phi=b.theta0 + np.array([0.0, 1e-6]))  # pluck j2's spring
        u = np.zeros(2)
        peak = 0.0
        with np.errstate(all="ignore"):
            for _ in range(2000):
                pl.step(u)
                peak = max(peak, float(np.abs(pl.phi - pl.theta).max()))
        peaks[target] = peak
        says_unstable = any("unstable" in w for w in integration_warnings(pl, ["j1", "j2"]))
        assert says_unstable == (target > 2)
    assert peaks[1.9] < 1e-4
    assert not peaks[2.1] < 1.0


# --- the wall-clock budget ---------------------------------------------------------------------


@pytest.mark.parametrize("how", ["scenario_key", "argument"])
def test_a_wall_clock_budget_gives_status_timeout_and_valid_outputs(tmp_path, how):
    data = planar(simulation__duration=0.5)
    data["outputs"] = FULL_RATE_LOG
    kwargs = {}
    if how == "scenario_key":
        data["simulation"]["wall_timeout"] = 1e-9
    else:
        kwargs["wall_budget_s"] = 1e-9
    result = run_scenario(
        write_scenario(tmp_path, data), tmp_path / "run", report=False, batch_size=500, **kwargs
    )
    assert result.status == "timeout" and not result.passed
    assert "wall-clock budget of 1e-09 s exceeded at t = " in result.message
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "timeout" and summary["expected_outcome_met"] is False
    log = tmp_path / "run" / "run.mcap"
    mcap_check(log)
    assert leftovers(tmp_path / "run") == []
    frame = rlfj.read_run(log)
    assert len(frame) == 500  # the budget is checked once per batch: the first one is kept
    assert frame.index[-1] == pytest.approx(499e-4)


def test_wall_timeout_must_be_positive():
    text = PLANAR.read_text().replace("  dt: 1.0e-4", "  dt: 1.0e-4\n  wall_timeout: -1")
    with pytest.raises(ScenarioError) as err:
        load_scenario_text(text, PLANAR)
    assert "simulation.wall_timeout" in str(err.value)


# --- interruptions ------------------------------------------------------------------------------


def signals_at_their_defaults() -> None:
    """For a child (``preexec_fn``): SIGINT and SIGTERM at their defaults, whatever this process
    inherited (started with SIGINT ignored, from ``nohup`` or a background job, the child would
    inherit that, and Python keeps an ignored SIGINT ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


@pytest.fixture
def default_signals():
    """This process's SIGINT and SIGTERM as a terminal's program has them (Python's
    KeyboardInterrupt handler, the default action) for the test, and as they were afterwards."""
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    yield
    for s, handler in old.items():
        signal.signal(s, handler)


def wait_for(predicate, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + 180  # a guard against a hang, not a timed assertion
    while not predicate():
        assert proc.poll() is None, f"rlfj run ended before {what}"
        assert time.monotonic() < deadline, f"no {what}"
        time.sleep(0.01)


@pytest.mark.slow
@pytest.mark.parametrize("when", ["SIGINT_at_start", "SIGTERM_in_the_loop"])
def test_a_signal_during_rlfj_run_leaves_complete_files(tmp_path, when):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [
            *(str(RLFJ), "run", str(PLANAR), "--out", str(out)),
            *("--set", "simulation.duration=60"),
            *("--set", "outputs.mcap.rate_hz=null"),  # every sample: the log ends at the stop
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=signals_at_their_defaults,  # Ctrl-C's SIGINT must reach rlfj's handler
    )
    try:
        part = out / "run.mcap.part"
        wait_for(part.exists, proc, "run.mcap.part")
        if when == "SIGINT_at_start":  # Ctrl-C: the terminal signals the process group
            os.killpg(proc.pid, signal.SIGINT)
        else:  # once a chunk of samples has reached the log, the loop is running
            size0 = part.stat().st_size if part.exists() else 0
            wait_for(lambda: part.stat().st_size > max(size0, 20_000), proc, "a chunk")
            # while it runs, nothing is under a final name
            names = sorted(p.name for p in out.iterdir())
            assert "run.mcap.part" in names and all(n.endswith(".part") for n in names), names
            proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr
    assert "INTERRUPTED" in stdout and "interrupted at t = " in stdout
    assert sorted(p.name for p in out.iterdir()) == [
        "report.html",
        "report.md",
        "run.mcap",
        "run.rrd",
        "summary.json",
    ]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["passed"] is False
    mcap_check(out / "run.mcap")
    rrd_verify(out / "run.rrd")
    frame = rlfj.read_run(out / "run.mcap")  # no recover: the log is finished
    t_stop = float(re.search(r"interrupted at t = (\S+) s", summary["message"])[1])
    assert len(frame) >= 1 and frame.index[-1] == pytest.approx(t_stop, abs=1e-9)
    if when == "SIGTERM_in_the_loop":
        assert len(frame) > 1000
    assert np.isfinite(frame.to_numpy(dtype=float)).all()
    assert 'data-status="interrupted"' in (out / "report.html").read_text()


class SignalOnWrite(Sink):
    """Sends this process ``signum`` while the loop hands it its ``at``-th batch."""

    def __init__(self, signum: int, at: int):
        self.signum, self.at, self.batches = signum, at, 0

    def start(self, info: RunInfo) -> None: ...

    def write(self, batch: Batch) -> None:
        self.batches += 1
        if self.batches == self.at:
            os.kill(os.getpid(), self.signum)

    def finish(self, outcome: RunOutcome) -> None: ...


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_in_the_middle_of_writing_a_batch_loses_and_repeats_nothing(
    tmp_path, signum, default_signals
):
    """The signal only asks the loop to stop: the batch being written reaches every sink once,
    the loop ends at the next control sample, and every sink is finished."""
    from rlfj.outputs.sinks.mcap_sink import McapSink
    from rlfj.outputs.sinks.rerun_sink import RerunSink

    out = tmp_path / "run"
    sinks = [McapSink(out / "run.mcap"), SignalOnWrite(signum, 2), RerunSink(out / "run.rrd")]
    result = run_scenario(
        write_scenario(tmp_path, planar(simulation__duration=2.0)),
        out,
        sinks=sinks,
        batch_size=200,
        report=False,
    )
    assert result.status == "interrupted"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers restored
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    frame = rlfj.read_run(out / "run.mcap")
    assert len(frame) == result.loop.samples == 401  # two batches of 200 and the stop sample
    assert frame.index.is_unique and frame.index.is_monotonic_increasing
    assert np.allclose(np.diff(frame.index), 1e-4)
    mcap_check(out / "run.mcap")
    rrd_verify(out / "run.rrd")
    assert leftovers(out) == []


def test_an_ignored_sigint_stays_ignored_and_does_not_stop_the_run(tmp_path, default_signals):
    """A suite's worker ignores SIGINT (Ctrl-C goes to its coordinator): the run leaves it
    ignored, and a SIGINT neither stops the run nor changes the handler."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sinks = [SignalOnWrite(signal.SIGINT, 1)]
    result = run_scenario(
        write_scenario(
            tmp_path,
            planar(
                simulation__duration=0.1,
                criteria=[{"name": "tracking", "type": "error_ball", "radius": 0.05}],
            ),
        ),
        tmp_path / "run",
        sinks=sinks,
        batch_size=200,
        report=False,
    )
    assert result.status == "passed" and result.loop.samples == 1000  # the whole 0.1 s
    assert sinks[0].batches == -(-result.loop.samples // 200)  # every batch reached the sink
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


# --- determinism -------------------------------------------------------------------------------


@pytest.mark.slow
def test_same_scenario_and_seed_give_identical_message_data_in_and_across_processes(tmp_path):
    noisy = SCENARIOS / "faults" / "noisy_encoders.yaml"  # six seeded noise streams
    sets = {"simulation.duration": 0.2, "simulation.seed": 7}
    text = noisy.read_text().replace("  duration: 11.5", "  duration: 0.2\n  seed: 7")
    text += "\noutputs:\n  mcap: {rate_hz: null}\n"  # every control sample in the log
    sets["outputs.mcap.rate_hz"] = "null"
    scn = load_scenario_text(text, noisy)
    assert scn.spec.simulation.seed == 7
    runs = {}
    for name in ("first", "second"):
        run_scenario(scn, tmp_path / name, report=False)
        runs[name] = tmp_path / name / "run.mcap"
    cmd = [str(RLFJ), "run", str(noisy), "--out", str(tmp_path / "process"), "--no-report"]
    for k, v in sets.items():
        cmd += ["--set", f"{k}={v}"]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode in (0, 1), res.stderr
    runs["process"] = tmp_path / "process" / "run.mcap"
    other = load_scenario_text(text.replace("  seed: 7", "  seed: 8"), noisy)
    run_scenario(other, tmp_path / "seed8", report=False)

    base = messages(runs["first"])
    assert len(base) > 2000
    for name in ("second", "process"):
        assert channels(runs[name]) == channels(runs["first"])
        assert messages(runs[name]) == base, name
    # the seed does reach the data: another seed, other messages
    assert messages(tmp_path / "seed8" / "run.mcap") != base


@pytest.mark.slow
def test_serial_and_parallel_suites_give_the_same_message_data_as_a_single_run(tmp_path):
    """Seeded noise in forked workers: --jobs 1, --jobs 2 and a plain run agree byte for byte
    (tests/test_suite_local.py kills a serial suite and resumes it against a parallel one)."""
    from rlfj.tools.suite import run_suite
    from rlfj.tools.suite.progress import PlainProgress

    noisy = SCENARIOS / "faults" / "noisy_encoders.yaml"
    sweep = tmp_path / "noisy.yaml"
    sweep.write_text(
        f"extends: {noisy}\nname: noisy\nsimulation: {{duration: 0.15}}\n"
        "sweep:\n  grid:\n    simulation.seed: [1, 2]\n"
    )
    suites = {}
    for jobs in (1, 2):
        with open(os.devnull, "w") as devnull:
            res = run_suite(
                [sweep],
                out_dir=tmp_path / f"jobs{jobs}",
                jobs=jobs,
                report=False,
                progress=PlainProgress(devnull),
            )
        suites[jobs] = {r.name: Path(r.out_dir) / "run.mcap" for r in res.results}
    assert sorted(suites[1]) == sorted(suites[2]) == ["noisy-seed_1", "noisy-seed_2"]
    text = noisy.read_text().replace("  duration: 11.5", "  duration: 0.15\n  seed: 2")
    # (named as the suite's case: the log's start event names the scenario)
    text = text.replace("name: noisy_encoders", "name: noisy-seed_2")
    run_scenario(load_scenario_text(text, noisy), tmp_path / "single", report=False)
    single = messages(tmp_path / "single" / "run.mcap")
    for name in suites[1]:
        assert messages(suites[1][name]) == messages(suites[2][name]), name
    assert messages(suites[2]["noisy-seed_2"]) == single
    assert messages(suites[2]["noisy-seed_1"]) != single
