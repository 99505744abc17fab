"""The compiled-law protocol (rlfj.controllers.base.CompiledLaw): a controller declares its
kernel and its state layout, and the loop's compiled body calls that kernel.

The example plugin (examples/rlfj-example-controller) has a compiled law: it runs through the
compiled body and records what the Python loop, which calls its ``update``, records, bit for
bit; its kernel agrees with its numpy reference on DART's kinematics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rlfj_example_controller as plugin

from rlfj._accel.arena import ArenaLayout, at
from rlfj._accel.jit import kernel
from rlfj.controllers.base import Command, CompiledLaw, Measurement, Reference
from rlfj.controllers.colbaugh_gallegos import ColbaughGallegos
from rlfj.model.kinematics_kernels import task_eval
from rlfj.runner import build, run_scenario
from rlfj.scenario.load import load_scenario
from rlfj.verdicts.criteria import evaluate_criteria

from .same_run import assert_same_run, both_bodies

ROOT = Path(__file__).resolve().parent.parent
PLUGIN_SCENARIO = ROOT / "examples" / "rlfj-example-controller" / "scenario.yaml"


@pytest.mark.slow
def test_the_example_plugin_runs_its_own_kernel_in_the_compiled_body():
    scn = load_scenario(PLUGIN_SCENARIO, ["simulation.duration=0.5"])
    fast, ref = both_bodies(scn)
    assert_same_run(fast, ref)
    assert fast.status == ref.status
    # the plugin's law, not the paper's: its diagnostic F_task = Kp e + Kd e_dot, recorded
    e, e_dot = ref.signal("e"), ref.signal("e_dot")
    np.testing.assert_allclose(
        fast.signal("F_task"), 100.0 * e + 10.0 * e_dot, rtol=1e-12, atol=1e-12
    )
    assert not fast.signal("T_d").any()  # a group the plugin does not feed: zeros, as in Python


def test_the_plugin_kernel_matches_its_numpy_reference():
    scn = load_scenario(PLUGIN_SCENARIO, ["simulation.duration=0.1"])
    b = build(scn)
    ctrl = b.controller
    ctrl.reset(scn.spec.controller, np.random.default_rng(0))
    rng = np.random.default_rng(5)
    n = b.plant.n
    for _ in range(20):
        th = b.theta0 + rng.uniform(-0.3, 0.3, n)
        meas = Measurement(th, rng.normal(size=n), th + 0.01, rng.normal(size=n))
        xd = rng.normal(size=(5, n)) * 0.1 + np.array([1.2, 0.6])
        fast = ctrl.update(0.0, meas, Reference(xd)).u.copy()
        F_fast = ctrl.F.copy()
        slow = ctrl.update_reference(0.0, meas, Reference(xd)).u.copy()
        np.testing.assert_allclose(fast, slow, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(F_fast, ctrl.F, rtol=1e-10, atol=1e-10)


def test_a_subclass_that_changes_update_runs_its_update_not_the_inherited_law():
    """A compiled law stands for one ``update``: a subclass that overrides it gets the Python
    loop, never the parent's kernel on its arrays."""
    calls = []

    class Scaled(ColbaughGallegos):
        def update(self, t, measurement, reference):
            calls.append(t)
            cmd = super().update(t, measurement, reference)
            cmd.u *= 0.5
            return cmd

    scn = load_scenario(ROOT / "scenarios" / "planar2_circle.yaml", ["simulation.duration=0.01"])
    b = build(scn)
    ctrl = Scaled(b.controller.context)
    ctrl.reset(scn.spec.controller, np.random.default_rng(0))
    from rlfj.loop.record import Recorder
    from rlfj.loop.sim import simulate

    rec = Recorder(b.layout, 200, 30)
    loop = simulate(
        b.plant, ctrl, b.desired, b.task_true, rec, [],
        duration=0.01, decimation=b.decimation, pose_every=10,
        pose_links=list(range(len(b.layout.links))),
    )  # fmt: skip
    assert loop.body == "python"
    assert len(calls) == loop.samples == 100


def test_a_compiled_law_that_breaks_the_protocol_is_an_error_not_a_silent_run():
    scn = load_scenario(PLUGIN_SCENARIO, ["simulation.duration=0.01"])
    b = build(scn)

    class Broken(type(b.controller)):
        def compiled_law(self):
            return np.zeros(3)  # an arena alone, as the old getattr protocol allowed

    ctrl = Broken(b.controller.context)
    ctrl.reset(scn.spec.controller, np.random.default_rng(0))
    from rlfj.loop.record import Recorder
    from rlfj.loop.sim import simulate

    with pytest.raises(TypeError, match="CompiledLaw"):
        simulate(
            b.plant, ctrl, b.desired, b.task_true, Recorder(b.layout, 20, 5), [],
            duration=0.01, decimation=b.decimation, pose_every=10, pose_links=[],
        )  # fmt: skip

    no_u = CompiledLaw(plugin.task_pd_law, np.zeros(4), ArenaLayout(("x", "v")), {}, print)
    from rlfj.loop.compiled import compiled_body_for

    with pytest.raises(TypeError, match="'u'"):
        compiled_body_for(no_u)


def test_arena_layout_offsets_are_the_sums_of_the_sizes_before():
    layout = ArenaLayout(("a", "v"), ("M", "m"), ("k", 3), ("b", "v"))
    for n in (1, 2, 7):
        assert layout.offsets(n) == {"a": 0, "M": n, "k": n + n * n, "b": n + n * n + 3}
        assert layout.size(n) == 2 * n + n * n + 3
        arena = np.arange(layout.size(n), dtype=float)
        v = layout.views(arena, n)
        assert v["M"].shape == (n, n) and v["M"][0, 0] == n
        assert np.shares_memory(v["b"], arena)
    with pytest.raises(ValueError, match="duplicate"):
        ArenaLayout(("a", "v"), ("a", 2))


def test_the_plugin_scenario_passes_in_the_compiled_body():
    result = run_scenario(PLUGIN_SCENARIO, write_outputs=False)
    assert result.loop.body == "compiled"
    assert result.status == "passed"


#: the example plugin's law on a layout of its own: slots before its fields, and the fields in
#: another order than the plugin's and the paper's law's (e, frame_pos and J elsewhere)
REORDERED = ArenaLayout(
    ("pad", 5),
    ("u", "v"),
    ("F_task", "v"),
    ("frame_pos", 3),
    ("e_dot", "v"),
    ("e", "v"),
    ("J", "m"),
    ("x_dot", "v"),
    ("Jdot", "m"),
    ("x", "v"),
)
_RX, _RJ, _RJD, _RXD = (REORDERED.coeffs(a) for a in ("x", "J", "Jdot", "x_dot"))
_RE, _RED, _RFP = (REORDERED.coeffs(a) for a in ("e", "e_dot", "frame_pos"))
_RU, _RF, _RP = REORDERED.coeffs("u"), REORDERED.coeffs("F_task"), REORDERED.end_coeffs()


@kernel
def reordered_pd_law(ci, cf, ti, work, theta, theta_dot, phi, phi_dot, xd, t, a):  # noqa: E501  # pragma: no cover
    """The plugin's task-space PD law (rlfj_example_controller.task_pd_law) on
    :data:`REORDERED`: u = f0 + J_a^T (Kp e + Kd e_dot) - Kv (phi_dot - theta_dot)."""
    n = theta.shape[0]
    nn = n * n
    ox, oJ, oJd, oxd, ofp = at(_RX, n), at(_RJ, n), at(_RJD, n), at(_RXD, n), at(_RFP, n)
    oe, oed, ou, oF, P = at(_RE, n), at(_RED, n), at(_RU, n), at(_RF, n), at(_RP, n)
    c = task_eval(
        ci, cf, ti, work, theta, theta_dot, False,
        a[ox : ox + n],
        a[oJ : oJ + nn].reshape((n, n)),
        a[oJd : oJd + nn].reshape((n, n)),
        a[ofp : ofp + 3],
    )  # fmt: skip
    kp, kd, kv = a[P], a[P + 1], a[P + 2]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += a[oJ + i * n + j] * theta_dot[j]
        a[oxd + i] = acc
        a[oe + i] = xd[0, i] - a[ox + i]
        a[oed + i] = xd[1, i] - acc
        a[oF + i] = kp * a[oe + i] + kd * a[oed + i]
    for j in range(n):
        acc = 0.0
        for i in range(n):
            acc += a[oJ + i * n + j] * a[oF + i]
        a[ou + j] = a[P + 3 + j] + acc - kv * (phi_dot[j] - theta_dot[j])
    return c


class ReorderedPD(plugin.TaskPD):
    """The example plugin's controller with its arena laid out as :data:`REORDERED`."""

    def __init__(self, context):
        super().__init__(context)
        n = self.n
        self._arena = np.zeros(REORDERED.size(n) + 3 + n)  # the fields, then kp, kd, kv, f0
        v = REORDERED.views(self._arena, n)
        self.x, self.J, self.Jdot, self.x_dot = v["x"], v["J"], v["Jdot"], v["x_dot"]
        self.e, self.e_dot, self.frame_pos = v["e"], v["e_dot"], v["frame_pos"]
        self.u, self.F = v["u"], v["F_task"]
        self._consts = self._arena[REORDERED.size(n) :]
        self._cmd = Command(self.u, {"F_task": self.F})
        self.task_signals = (self.x, self.J, self.x_dot, self.e, self.e_dot, self.frame_pos)

    def compiled_law(self):
        return CompiledLaw(
            reordered_pd_law, self._arena, REORDERED, {"F_task": "F_task"},
            ReorderedPD.update, task_signals=True,
        )  # fmt: skip

    def update(self, t, measurement, reference):
        theta, theta_dot, phi, phi_dot = measurement
        ci, cf, ti, work = self.context.task.kernel_args
        reordered_pd_law(
            ci, cf, ti, work, theta, theta_dot, phi, phi_dot, reference.derivs, t, self._arena
        )
        return self._cmd


def test_a_law_with_its_own_layout_gives_the_loop_its_own_task_signals():
    """A plugin law whose arena puts e, frame_pos and J elsewhere than the paper's law: the
    compiled body records ||e||, p_d and sigma_min(J_a) from the law's own fields, as the Python
    body does (bit for bit), and the error ball's verdict is the same; ||e|| is the norm of
    x_d - x as recorded, sigma_min that of J_a by LAPACK's SVD at the recorded theta."""
    from rlfj.loop.record import Recorder
    from rlfj.loop.sim import simulate

    duration = 1.2
    ball = "criteria=[{name: ball, type: error_ball, after: 0.5, radius: 0.05}]"
    scn = load_scenario(PLUGIN_SCENARIO, [f"simulation.duration={duration}", ball])
    runs = {}
    for compiled in (True, False):
        b = build(scn)
        ctrl = ReorderedPD(b.controller.context)
        ctrl.reset(scn.spec.controller, np.random.default_rng(0))
        n_samples = int(round(duration * scn.spec.controller.rate))
        rec = Recorder(b.layout, n_samples, n_samples // 10 + 2)
        loop = simulate(
            b.plant, ctrl, b.desired, b.task_true, rec, [],
            duration=duration, decimation=b.decimation, pose_every=10,
            pose_links=list(range(len(b.layout.links))),
            ee_axes=[(0, 0), (1, 1)], compiled_body=compiled,
        )  # fmt: skip
        assert loop.body == ("compiled" if compiled else "python")
        assert loop.samples == n_samples
        runs[compiled] = (b, rec)
    (b, fast), (_, ref) = runs[True], runs[False]
    n = fast.n
    t = fast.t[:n]
    for g in ("e_norm", "p_d", "sigma_min", "e", "x", "p", "u", "theta"):
        np.testing.assert_array_equal(fast.block(g, 0, n), ref.block(g, 0, n), err_msg=g)
    # independent values: ||x_d - x|| of the record, the frame's z in p_d, LAPACK's sigma_min
    e_norm = fast.block("e_norm", 0, n)[:, 0]
    x_d, x = fast.block("x_d", 0, n), fast.block("x", 0, n)
    np.testing.assert_allclose(e_norm, np.linalg.norm(x_d - x, axis=1), rtol=1e-12, atol=1e-15)
    p_d, p = fast.block("p_d", 0, n), fast.block("p", 0, n)
    np.testing.assert_array_equal(p_d[:, :2], x_d)
    np.testing.assert_array_equal(p_d[:, 2], p[:, 2])
    assert e_norm.max() > 1e-3  # (a run that tracks, not a trivial zero)
    theta = fast.block("theta", 0, n)
    task = b.controller.context.task
    sig = fast.block("sigma_min", 0, n)[:, 0]
    for k in range(0, n, 150):
        Jk = np.zeros((2, 2))
        task.kin.set_state(theta[k], np.zeros(2))
        task.evaluate(np.zeros(2), Jk)
        np.testing.assert_allclose(sig[k], np.linalg.svd(Jk, compute_uv=False)[-1], rtol=1e-9)
    verdicts = [
        evaluate_criteria(scn.spec.criteria, t, {g: r.block(g, 0, n) for g in ("e_norm",)})[0]
        for r in (fast, ref)
    ]
    assert verdicts[0].passed == verdicts[1].passed
    assert verdicts[0].value == verdicts[1].value
    assert verdicts[0].value == pytest.approx(e_norm[t >= 0.5].max(), rel=1e-12)
