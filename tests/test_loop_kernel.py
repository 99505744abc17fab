"""The compiled loop body (rlfj.loop.compiled) against the Python loop, its reference.

Both loops run the same scenario; every recorded signal, the sample times, the status and the
events must agree bit for bit (both take x_d from the same batched evaluation and run the same
compiled controller update; the compiled body steps DART's links without the world, which is
bit-identical). The link poses come from DART in the Python loop and from the compiled chain
in the compiled body: they agree to rounding.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rlfj.controllers.cg_kernel import ARENA_FIELDS, arena_size, unpack
from rlfj.loop.compiled import arena_offsets
from rlfj.loop.record import Group, standard_layout
from rlfj.runner import build, run_scenario
from rlfj.scenario.load import load_scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


def test_arena_views_follow_the_field_table():
    for n in (1, 2, 7):
        arena = np.arange(arena_size(n), dtype=float)
        views = unpack(arena, n)
        offs = arena_offsets(n)  # the compiled code's offsets
        assert len(views) == len(ARENA_FIELDS)
        start = 0  # the table's, summed here
        for (name, kind), v in zip(ARENA_FIELDS, views, strict=True):
            size = n if kind == "v" else n * n if kind == "m" else int(kind)
            assert v.size == size, name
            assert v.reshape(-1)[0] == start == offs[name], name  # starts where the table says
            assert np.shares_memory(v, arena), name
            start += size
        assert sum(v.size for v in views) == arena.size


def test_mat_is_the_reshaped_slice_of_the_same_memory():
    """rlfj._accel.arena.mat(a, s, r, c), the kernels' view, against numpy's
    a[s : s + r c].reshape(r, c): the same values, shape and strides, and writes reach a."""
    from rlfj._accel.arena import mat
    from rlfj._accel.jit import kernel

    @kernel
    def through(a, s, r, c, out):  # pragma: no cover - compiled
        m = mat(a, s, r, c)
        for i in range(r):
            for j in range(c):
                out[i * c + j] = m[i, j]
        m[r - 1, c - 1] = -1.0
        return m.shape[0] * 1000 + m.shape[1] * 10 + m.strides[0] // 8

    for s, r, c in ((0, 1, 1), (3, 4, 5), (7, 2, 9), (11, 5, 2)):
        a = np.random.default_rng(s).standard_normal(60)
        expect = a[s : s + r * c].reshape(r, c).copy()
        out = np.zeros(r * c)
        assert through(a, s, r, c, out) == r * 1000 + c * 10 + c
        np.testing.assert_array_equal(out.reshape(r, c), expect)
        assert a[s + r * c - 1] == -1.0
        assert a[s + r * c] != -1.0 and (s == 0 or a[s - 1] != -1.0)


def test_a_group_nobody_feeds_is_recorded_as_zeros_by_both_bodies():
    """The compiled body's gather map takes every group from its source by name; a group of
    the layout that nothing feeds is zeros, as the Python loop records it."""
    from rlfj.loop.record import Recorder
    from rlfj.loop.sim import simulate

    scn = load_scenario(SCENARIOS / "planar2_circle.yaml", ["simulation.duration=0.01"])
    rows = {}
    for compiled in (True, False):
        b = build(scn)
        b.controller.reset(scn.spec.controller, np.random.default_rng(0))
        joints = list(b.layout.joints)
        layout = standard_layout(
            joints, list(b.layout.coordinates), list(b.layout.links),
            extra=[Group("T_d_dot", tuple(joints)), Group("tau_fault", tuple(joints))],
        )  # fmt: skip
        rec = Recorder(layout, 100, 20)
        loop = simulate(
            b.plant, b.controller, b.desired, b.task_true, rec, [],
            duration=0.01, decimation=b.decimation, pose_every=10,
            pose_links=list(range(len(layout.links))), compiled_body=compiled,
        )  # fmt: skip
        assert loop.body == ("compiled" if compiled else "python")
        rows[compiled] = rec.matrix[: rec.n].copy()
        assert not rec.block("tau_fault", 0, rec.n).any()
        assert rec.block("T_d_dot", 0, rec.n).any()
    np.testing.assert_array_equal(rows[True], rows[False])


def test_block_evaluation_of_the_desired_task_matches_sample_by_sample():
    b = build(load_scenario(SCENARIOS / "iiwa14_waypoints_arm_angle.yaml"))
    ts = np.linspace(0.0, 5.0, 237)
    block = b.desired.evaluate_block(ts, np.zeros((300, 5, b.plant.n)))
    assert block.shape == (237, 5, b.plant.n)
    for k in (0, 50, 120, 236):
        np.testing.assert_allclose(block[k], b.desired.evaluate(ts[k]), rtol=1e-12, atol=1e-12)


CASES = [
    ("planar2_circle.yaml", ["simulation.duration=0.6"]),
    # four physics steps per control sample
    ("planar2_circle.yaml", ["simulation.duration=0.3", "controller.rate=2500.0"]),
    ("planar3_circle_elbow.yaml", ["simulation.duration=0.3"]),
    ("iiwa14_waypoints_arm_angle.yaml", ["simulation.duration=0.25"]),
    # diverges (the torque loop is too slow at 1 kHz): both loops stop at the same sample
    ("planar2_circle.yaml", ["simulation.duration=2.0", "controller.rate=1000.0"]),
]


@pytest.mark.parametrize(("name", "sets"), CASES, ids=[f"{n}:{s[-1]}" for n, s in CASES])
def test_compiled_body_records_the_python_loops_run(name, sets):
    scn = load_scenario(SCENARIOS / name, sets)
    fast = run_scenario(scn, write_outputs=False)
    ref = run_scenario(scn, write_outputs=False, compiled_body=False)
    assert fast.loop.body == "compiled"
    assert ref.loop.body == "python"
    assert fast.status == ref.status
    assert fast.loop.samples == ref.loop.samples
    assert fast.loop.physics_steps == ref.loop.physics_steps
    assert [(e.kind, e.name) for e in fast.loop.events] == [
        (e.kind, e.name) for e in ref.loop.events
    ]
    n = ref.loop.samples
    np.testing.assert_array_equal(fast.recorder.t[:n], ref.recorder.t[:n])
    # the same x_d, the same compiled kinematics and law, DART's same step: bit for bit
    for g in ref.layout.groups:
        np.testing.assert_array_equal(fast.signal(g.name), ref.signal(g.name), err_msg=g.name)
    rf, rr = fast.recorder, ref.recorder
    assert rf.n_pose == rr.n_pose
    np.testing.assert_array_equal(rf.pose_t[: rf.n_pose], rr.pose_t[: rr.n_pose])
    np.testing.assert_allclose(rf.poses[: rf.n_pose], rr.poses[: rr.n_pose], atol=1e-9)
    for c_fast, c_ref in zip(fast.criteria, ref.criteria, strict=True):
        assert c_fast.passed == c_ref.passed
        if c_ref.value is None:  # no samples in the criterion's window
            assert c_fast.value is None
        else:
            assert c_fast.value == pytest.approx(c_ref.value, rel=1e-6, abs=1e-12)


def test_sigma_min_closed_form_matches_svd():
    from rlfj.loop.run import _sigma_min

    rng = np.random.default_rng(3)
    for n in (1, 2, 3):
        J = rng.normal(size=(200, n, n))
        J[0] = 0.0  # all zero
        J[1, :, 0] = J[1, :, -1]  # rank deficient
        J[2] *= 1e-9
        ref = np.linalg.svd(J, compute_uv=False)[:, -1]
        np.testing.assert_allclose(_sigma_min(J), ref, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize(
    "kwargs",
    [{"batch_size": 7}, {"batch_size": 64, "memory_limit_mb": 0.01}],
    ids=["small_batches", "long_run_live_block"],
)
def test_compiled_body_across_batch_boundaries_and_with_a_live_block(kwargs):
    """Small batches move the x_d block, the J_a block and the flush often; a run over its
    memory limit recycles the recorder's live block (only what the criteria read is kept)."""
    scn = load_scenario(
        SCENARIOS / "planar2_circle.yaml", ["simulation.duration=0.05", "controller.rate=5000.0"]
    )
    fast = run_scenario(scn, write_outputs=False, **kwargs)
    ref = run_scenario(scn, write_outputs=False, compiled_body=False, **kwargs)
    assert fast.loop.body == "compiled"
    assert fast.loop.samples == ref.loop.samples == 250
    assert fast.recorder.keeps_everything == ("memory_limit_mb" not in kwargs)
    for name, b in ref.recorder.retained().items():
        a = fast.signal(name)
        scale = max(1.0, float(np.abs(b).max()))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * scale, err_msg=name)


def test_compiled_body_hands_the_plant_and_controller_state_back():
    from rlfj.loop.record import Recorder
    from rlfj.loop.sim import simulate

    scn = load_scenario(SCENARIOS / "planar2_circle.yaml", ["simulation.duration=0.02"])
    final = {}
    for compiled in (True, False):
        b = build(scn)
        b.controller.reset(scn.spec.controller, np.random.default_rng(0))
        rec = Recorder(b.layout, 200, 30)
        loop = simulate(
            b.plant, b.controller, b.desired, b.task_true, rec, [],
            duration=0.02, decimation=b.decimation, pose_every=10,
            pose_links=list(range(len(b.layout.links))),
            compiled_body=compiled,
        )  # fmt: skip
        assert loop.body == ("compiled" if compiled else "python")
        assert b.plant.steps == 200 and b.plant.time == pytest.approx(0.02)
        final[compiled] = (b.plant.theta.copy(), b.plant.phi_dot.copy(), b.controller.A.copy())
        assert np.abs(final[compiled][2]).max() > 0  # the adaptive gain moved
    for a, b_ in zip(final[True], final[False], strict=True):
        np.testing.assert_allclose(a, b_, rtol=1e-9, atol=1e-12)


def test_the_per_step_kernels_run_without_numbas_runtime():
    """Every kernel of the step is compiled without NRT (no reference counts on array views),
    and such a kernel cannot allocate: numba refuses to compile it."""
    import numba

    from rlfj._accel.jit import kernel
    from rlfj.controllers import cg_kernel
    from rlfj.loop import compiled as loop_kernel
    from rlfj.loop import kernels as loop_kernels
    from rlfj.model import kinematics_kernels, plant

    hot = [
        loop_kernel.fused_step,
        loop_kernels.norm,
        cg_kernel.cg_update,
        cg_kernel.cg_law,
        kinematics_kernels.task_eval,
        kinematics_kernels.chain_fk,
        plant._plant_kernel,
    ]
    assert all(k.targetoptions.get("_nrt") is False for k in hot)

    @kernel(cache=False)
    def allocates(n):
        return np.zeros(n).sum()

    with pytest.raises(numba.core.errors.TypingError):
        allocates(3)


def test_sigma_min_at_the_flush_stops_the_run_where_the_python_loop_does():
    """planar3 (three coordinates: sigma_min by Jacobi, at the compiled body's flushes) reaching
    out towards full stretch: with the singularity threshold set just above a new low of its
    sigma_min in the middle of the second batch, both bodies stop at that sample, with the
    same record."""
    path = SCENARIOS / "planar3_circle_elbow.yaml"
    out = "trajectory={type: waypoints, axes: [x, y], times: [0.0, 0.6], points: [[1.55, 0.5], [1.85, 0.6]]}"  # noqa: E501
    sets = ["simulation.duration=0.6", out]
    free = run_scenario(
        path, write_outputs=False, overrides=[*sets, "task.singularity_threshold=0"]
    )
    sig = free.signal("sigma_min")[:, 0]
    low = np.minimum.accumulate(sig)
    lows = np.nonzero(sig[1:] < low[:-1])[0] + 1  # samples below every earlier one
    k = int(lows[(lows > 1100) & (lows < 1900)][0])
    threshold = float(0.5 * (sig[k] + low[k - 1]))
    scn = load_scenario(path, [*sets, f"task.singularity_threshold={threshold!r}"])
    ref = run_scenario(scn, write_outputs=False, compiled_body=False)
    fast = run_scenario(scn, write_outputs=False)
    assert fast.loop.body == "compiled" and ref.loop.body == "python"
    assert fast.status == ref.status == "failed"
    assert fast.loop.samples == ref.loop.samples == k + 1
    assert "J_a is singular" in fast.message and fast.message == ref.message
    for g in ref.layout.groups:
        np.testing.assert_array_equal(fast.signal(g.name), ref.signal(g.name), err_msg=g.name)
    np.testing.assert_array_equal(fast.signal("sigma_min")[:, 0], sig[: k + 1])
