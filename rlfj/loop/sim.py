"""The fixed-step simulation loop: physics at ``dt``, control every ``decimation`` steps.

The loop is the hot path. Everything it touches per step is bound before the loop starts:
no dict lookups by string, no sink calls per sample (sinks get blocks of ``batch_size``
samples), no allocation beyond what numpy's small-array arithmetic does. A controller with a
compiled law (:class:`rlfj.controllers.base.CompiledLaw`) runs, with or without faults, in
the compiled loop body of :mod:`rlfj.loop.compiled`, where Python makes only DART's calls per
step; any other controller runs in its hybrid form (``update`` called from Python at each
control sample). :class:`PythonBody` here is the general case and the reference the tests
compare those bodies with. What they share (the clocks, x_d, the flush, how a run stops) is
:class:`rlfj.loop.run.LoopRun`; the kernels both call are in :mod:`rlfj.loop.kernels`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rlfj.controllers.base import Controller, Reference
from rlfj.loop.kernels import LOOP_TASK, norm, task_signals
from rlfj.loop.record import Recorder
from rlfj.loop.run import (
    DesiredTask,
    Interrupted,
    LoopOptions,
    LoopResult,
    LoopRun,
    Stop,
)
from rlfj.model.kinematics import PITCH_LIMIT, TaskSpace
from rlfj.model.plant import FlexibleJointPlant
from rlfj.outputs.sinks.base import Sink
from rlfj.verdicts.outcome import Status

__all__ = [
    "DesiredTask",
    "Interrupted",
    "LoopOptions",
    "LoopResult",
    "LoopRun",
    "PythonBody",
    "Stop",
    "simulate",
]

F64 = NDArray[np.float64]


def simulate(
    plant: FlexibleJointPlant,
    controller: Controller,
    desired: DesiredTask,
    task_true: TaskSpace,
    recorder: Recorder,
    sinks: Sequence[Sink],
    **options: Any,
) -> LoopResult:
    """Run the closed loop for ``duration`` seconds of simulated time (``options``: the fields
    of :class:`LoopOptions`).

    The recorder is filled row by row; sinks receive :class:`rlfj.loop.record.Batch` blocks. Faults
    (bound here, before the loop) corrupt what the controller measures, filter its command and
    change the plant; their start and end events go to the sinks and to
    :attr:`LoopResult.events`. Without faults the loop does no extra work. Once ``stop[0]`` is
    true (a signal handler sets it) the loop ends with status ``interrupted`` and the sinks get
    everything recorded. A controller with a compiled law runs in the compiled loop body
    (:mod:`rlfj.loop.compiled`), faults and all; ``compiled_body=False`` forces the Python loop.
    """
    from rlfj.loop.compiled import CompiledBody

    run = LoopRun(plant, controller, desired, task_true, recorder, sinks, LoopOptions(**options))
    body = CompiledBody.for_run(run) if run.opts.compiled_body else None
    with np.errstate(over="ignore", invalid="ignore"):  # divergence is detected explicitly
        try:
            status, message = body.run() if body is not None else PythonBody(run).run()
        except (KeyboardInterrupt, Interrupted):
            status, message = Status.INTERRUPTED, f"interrupted at t = {plant.time:.6g} s"
    name = "python" if body is None else "hybrid" if body.hybrid else "compiled"
    result = run.finish(status, message, name)
    if body is not None and body.native_calls:
        result.dart_calls = "native"
    return result


class PythonBody:
    """The loop in Python: the general case and the reference of the compiled body."""

    def __init__(self, run: LoopRun):
        self.run_ = run
        plant, n = run.plant, run.n
        self.u_rec = np.zeros(n)
        self.e_norm = np.zeros(1)
        self.p_d = np.zeros(3)
        self.truth = _TrueTask(run.task_true, n)
        if run.shared is not None:
            x, J, x_dot, e, e_dot, frame_pos = run.shared
        else:
            x, J, x_dot, e, e_dot, frame_pos = self.truth.arrays
        self.x, self.J, self.e, self.frame_pos = x, J, e, frame_pos
        self.fixed_sources: dict[str, F64] = {
            "theta": plant.theta,
            "theta_dot": plant.theta_dot,
            "phi": plant.phi,
            "phi_dot": plant.phi_dot,
            "tau_J": plant.tau_J,
            "x": x,
            "x_dot": x_dot,
            "x_d": run.desired.derivs[0],
            "x_d_dot": run.desired.derivs[1],
            "x_d_ddot": run.desired.derivs[2],
            "e": e,
            "e_dot": e_dot,
            "u": self.u_rec,
            "e_norm": self.e_norm,
            "p": frame_pos,
            "p_d": self.p_d,
            **run.fault_sources,
        }
        self.row: list[F64] | None = None
        self.ref = Reference(run.desired.derivs)
        self.xd = np.zeros((run.opts.batch_size, 5, n))
        self.xd_start = -run.opts.batch_size  # the block starts empty
        tt = run.task_true
        self.check_rep = tt.representation_problem if tt.angular.any() else None

    def row_sources(self, diagnostics: dict[str, F64]) -> list[F64]:
        """One 1-D source per layout group, in column order (zeros for groups nobody feeds), so
        a whole sample is written with one np.concatenate into the recorder's matrix row."""
        out = []
        for g in self.run_.recorder.layout.groups:
            src = self.fixed_sources.get(g.name)
            if src is None:
                src = diagnostics.get(g.name)
            if src is None or src.size != g.width:
                src = np.zeros(g.width)  # sigma_min is filled at the flush
            out.append(src.reshape(-1))
        return out

    def sample(self, k: int, t: float) -> tuple[F64, bool]:
        """Control sample k at time t: the command, the true task signals, the recorded row,
        J_a and the poses; returns (u, the representation's singularity reached)."""
        run = self.run_
        rec, desired, plant = run.recorder, run.desired, run.plant
        i_xd = k - self.xd_start
        if i_xd >= run.opts.batch_size:
            self.xd_start, i_xd = k, 0
            run.fill_xd(k, self.xd)
        desired.derivs[:] = self.xd[i_xd]  # x_d(t), as desired.evaluate(t) gives it
        command = run.control(t, run.meas, self.ref)
        u = command.u
        if self.row is None:
            self.row = self.row_sources(command.diagnostics)
        cpitch = math.inf
        if run.shared is None:  # true task-space signals, for the record and the criteria
            cpitch = self.truth.evaluate(plant.theta, plant.theta_dot, desired.derivs)
        rec.t[k] = t
        self.u_rec[:] = u
        self.e_norm[0] = norm(self.e)
        self.p_d[:] = self.frame_pos
        for a, i in run.opts.ee_axes:
            self.p_d[a] = desired.derivs[0, i]
        np.concatenate(self.row, out=rec.matrix[k - rec.base])
        run.J_block[k - run.flushed] = self.J  # sigma_min(J_a) is computed at the flush
        if k % run.opts.pose_every == 0 and rec.n_pose < rec.pose_capacity:
            self.truth.task.kin.poses_into(run.opts.pose_links, rec.poses[rec.n_pose])
            rec.pose_t[rec.n_pose] = t
            rec.n_pose += 1
        rec.n = k + 1
        if self.truth.compiled and run.shared is None:
            return u, cpitch < PITCH_LIMIT
        return u, self.check_rep is not None and self.check_rep(self.x) is not None

    def run(self) -> Stop:
        run = self.run_
        plant, opts = run.plant, run.opts
        step, k = 0, 0
        while step < run.n_steps:
            t = step * run.dt
            u, representation = self.sample(k, t)
            k += 1
            finite = math.isfinite(float(u @ u)) and math.isfinite(float(plant.theta @ plant.theta))
            if representation or not finite:
                return run.after_check(t, representation, (plant.theta, self.J, self.x, u))
            if opts.stop[0]:
                return Status.INTERRUPTED, f"interrupted at t = {t:.6g} s"
            if k - run.flushed >= opts.batch_size:
                out = run.flush(k) or run.over_budget(t)
                if out is not None:
                    return out
            for _ in range(opts.decimation):  # physics steps with the command held
                plant.step(u)
                step += 1
                if step >= run.n_steps:
                    break
        return Status.COMPLETED, ""


class _TrueTask:
    """The true task signals x, J_a, x_dot, e, e_dot and the frame's origin at the plant's
    state, for a run whose controller's are not those: by the compiled kinematics
    (:func:`rlfj.loop.kernels.task_signals`, the compiled body's own) when the task space has
    them, else by DART's."""

    def __init__(self, task: TaskSpace, n: int):
        self.task = task
        self.compiled = bool(task.compiled)
        self.arena = np.zeros(LOOP_TASK.size(n))
        v = LOOP_TASK.views(self.arena, n)
        v["angular"][:] = task.angular
        self.arrays = (v["x"], v["J"], v["x_dot"], v["e"], v["e_dot"], v["frame_pos"])
        if not self.compiled:
            self.arrays = self.arrays[:5] + (task.frame_position,)

    def evaluate(self, theta: F64, theta_dot: F64, xd: F64) -> float:
        """Fill the arrays; |cos pitch| of the task frame (+inf when not known)."""
        if self.compiled:
            ci, cf, ti, work = self.task.kernel_args
            return float(task_signals(ci, cf, ti, work, theta, theta_dot, xd, self.arena))
        x, J, x_dot, e, e_dot, _ = self.arrays
        self.task.evaluate(x, J)
        np.dot(J, theta_dot, out=x_dot)
        self.task.error(xd[0], x, e)
        np.subtract(xd[1], x_dot, out=e_dot)
        return math.inf
