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

from rlfj._accel.arena import ArenaLayout
from rlfj.controllers.base import CompiledLaw, Measurement, Reference
from rlfj.controllers.colbaugh_gallegos import ColbaughGallegos
from rlfj.runner import build, run_scenario
from rlfj.scenario.load import load_scenario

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
