"""The fixed-step simulation loop: physics at ``dt``, control every ``decimation`` steps.

The loop is the hot path. Everything it touches per step is bound before the loop starts:
no dict lookups by string, no sink calls per sample (sinks get blocks of ``batch_size``
samples), no allocation beyond what numpy's small-array arithmetic does. A controller with a
compiled law (:class:`rlfj.controllers.base.CompiledLaw`) runs, with or without faults, in
the compiled loop body of :mod:`rlfj.loop.compiled`, where Python makes only DART's calls per
step; any other controller runs in its hybrid form (``update`` called from Python at each
control sample). :class:`PythonBody` here is the general case and the reference the tests
compare those bodies with. What they share (the clocks, x_d, the flush, how a run stops) is
:class:`LoopRun`.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rlfj.controllers.base import Controller, Measurement, Reference
from rlfj.loop.compiled import norm, sigma_min_stack
from rlfj.loop.record import Event, Recorder
from rlfj.model.faults import FaultSet
from rlfj.model.kinematics import PITCH_LIMIT, TaskSpace
from rlfj.model.plant import FlexibleJointPlant
from rlfj.model.trajectories import Trajectory
from rlfj.model.trajectory_kernels import constant_block
from rlfj.outputs.sinks.base import Sink
from rlfj.verdicts.outcome import Status

F64 = NDArray[np.float64]


class DesiredTask:
    """x_d and its derivatives for every task coordinate, as a (5, n) array.

    Coordinates the trajectory gives come from it, and those of ``extra`` trajectories (the
    augmentations' own ``desired:``) from them; every other coordinate is held at ``hold`` (its
    initial value), with zero derivatives.
    """

    def __init__(
        self,
        names: Sequence[str],
        trajectory: Trajectory | None,
        hold: F64,
        extra: Sequence[Trajectory] = (),
    ):
        n = len(names)
        self.derivs = np.zeros((5, n))
        self.derivs[0] = hold
        self._hold = np.array(hold, dtype=float)
        self.trajectory = trajectory
        self._parts = []
        given = np.zeros(n, dtype=bool)
        for tr in ([trajectory] if trajectory is not None else []) + list(extra):
            idx = np.array([list(names).index(a) for a in tr.axes], dtype=np.int64)
            given[idx] = True
            k = len(idx)
            if k and np.array_equal(idx, np.arange(idx[0], idx[0] + k)):
                # contiguous coordinates: the trajectory writes into x_d directly
                self._parts.append((tr, self.derivs[:, idx[0] : idx[0] + k], idx, False))
            else:
                self._parts.append((tr, np.zeros((5, k)), idx, True))
        #: the coordinates no trajectory gives, and their held values
        self._held = np.flatnonzero(~given).astype(np.int64)
        self._held_value = np.ascontiguousarray(self._hold[self._held])

    def given_mask(self) -> F64:
        mask = np.zeros(self.derivs.shape[1])
        for _, _, idx, _ in self._parts:
            mask[idx] = 1.0
        return mask

    def evaluate(self, t: float) -> F64:
        for tr, buf, idx, scatter in self._parts:
            tr.derivatives(t, buf)
            if scatter:
                self.derivs[:, idx] = buf
        return self.derivs

    def evaluate_block(self, t: F64, out: F64) -> F64:
        """x_d and its derivatives at many times at once: ``out[k]`` (5, n) for ``t[k]``, as
        :meth:`evaluate` gives them. Each trajectory writes its columns of the block itself
        (:meth:`rlfj.model.trajectories.Trajectory.sample_into`: a compiled kernel for the built-in
        ones), the held coordinates theirs. ``out`` is a float64 array with at least
        ``len(t)`` rows; returns ``out[:len(t)]``."""
        t = np.ascontiguousarray(t, dtype=float)
        if self._held.size:
            constant_block(self._held_value, t, out, self._held)
        for tr, _, idx, _ in self._parts:
            tr.sample_into(t, out, idx)
        return out[: len(t)]


@dataclass
class LoopResult:
    status: str  # "completed" | "diverged" | "interrupted" | "timeout"
    message: str = ""
    samples: int = 0
    physics_steps: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    events: list[Event] = field(default_factory=list)
    #: the loop body that ran: "compiled" (rlfj.loop.compiled), "hybrid" (the compiled body with
    #: the controller's update called from Python) or "python"
    body: str = "python"
    #: how the loop called DART's link step: "native" (:mod:`rlfj.model.native`, from
    #: compiled code) or "dartpy"
    dart_calls: str = "dartpy"
    link_thread_steps: int = 0  # link steps made on DART's thread (rlfj.model.link_thread)
    link_thread_starts: int = 0  # times DART's link thread was started (rlfj.model.link_thread)
    link_thread_refused: int = 0  # of those, ended at once: its probe found no second core
    link_thread_posts: int = 0  # link steps posted to it (the loop made those it did not take;
    # the pipelined thread makes every step it is given: its steps)


class Interrupted(Exception):
    """Raised (e.g. by a SIGTERM handler) to stop the loop cleanly."""


Stop = tuple[str, str]  # (status, message) of a run that must end


@dataclass
class LoopOptions:
    """How :func:`simulate` runs: the clocks (``duration`` [s], ``decimation`` physics steps per
    control sample, link poses every ``pose_every`` samples of ``pose_links``), the batch of
    samples handed to the sinks, the wall-clock budget, ``ee_axes`` (world axis, task index)
    pairs that form p_d, the singularity threshold of sigma_min(J_a), the faults, the stop flag
    (``stop[0]``, polled after control samples: every one in the Python loop, at most
    :data:`rlfj.loop.compiled.POLL_SAMPLES` apart in the compiled body), ``compiled_body``
    (False: the Python loop, the reference) and ``link_thread``: None keeps DART's link steps in
    the loop's thread; else the compiled body asks it at its returns to Python until it says
    the other core is free, then makes them on a thread of their own, beside the control
    samples, which then compute sigma_min(J_a) themselves (:mod:`rlfj.model.link_thread`;
    the same states and record)."""

    duration: float
    decimation: int
    pose_every: int
    pose_links: Sequence[int]
    batch_size: int = 1000
    wall_budget_s: float | None = None
    ee_axes: Sequence[tuple[int, int]] = ()
    singularity_threshold: float = 0.0
    faults: FaultSet | None = None
    stop: Sequence[bool] = (False,)
    compiled_body: bool = True
    link_thread: Callable[[], bool] | None = None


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
    if body is not None:
        result.link_thread_steps = body.link_steps
        result.link_thread_posts = body.link_posts
        result.link_thread_starts = body.link_starts
        result.link_thread_refused = body.link_refusals
    return result


class LoopRun:
    """What both loop bodies share: the run's parts, its clocks, the events, the x_d blocks,
    the flush to the sinks (sigma_min, divergence, singularity) and how a run stops."""

    def __init__(
        self,
        plant: FlexibleJointPlant,
        controller: Controller,
        desired: DesiredTask,
        task_true: TaskSpace,
        recorder: Recorder,
        sinks: Sequence[Sink],
        opts: LoopOptions,
    ):
        self.plant, self.controller, self.desired = plant, controller, desired
        self.task_true, self.recorder, self.sinks, self.opts = task_true, recorder, sinks, opts
        self.dt = plant.dt
        self.n = plant.n
        self.n_steps = int(round(opts.duration / self.dt))
        self.n_samples = (self.n_steps + opts.decimation - 1) // opts.decimation
        self.events: list[Event] = []
        self.flushed = 0
        self.flushed_pose = 0
        self.singular: list[Stop] = []
        self.J_block = np.zeros((opts.batch_size + 1, self.n, self.n))
        # sigma_min's Jacobi state: the right singular vectors of the last sample, work
        self._sv_V = np.eye(self.n)
        self._sv_work = np.zeros((self.n, self.n))
        self._sv_norms = np.zeros(self.n)
        self._sv_out = np.zeros(opts.batch_size + 1)
        #: the thread that computes sigma_min while the compiled body goes on (while it runs)
        self.ahead: SigmaAhead | None = None
        self._sigma_from = 0  # rows of the J_a block whose sigma_min is in _sv_out already
        # fill_xd's sample steps and times: k decimation from the batch's first sample, and dt
        self._xd_offsets = np.arange(opts.batch_size, dtype=np.int64) * opts.decimation
        self._xd_steps = np.zeros(opts.batch_size, dtype=np.int64)
        self._xd_times = np.zeros(opts.batch_size)
        self.wall0 = time.perf_counter()
        # the measurement and the control function (the controller's own without faults)
        self.meas = Measurement(plant.theta, plant.theta_dot, plant.phi, plant.phi_dot)
        self.control: Callable[[float, Measurement, Reference], Any] = controller.update
        self.fault_sources: dict[str, F64] = {}
        faults = opts.faults
        if faults:
            self.meas, self.control = faults.bind(plant, controller.update, self.emit)
            self.fault_sources = faults.record_sources(plant)
        #: the controller's task signals are the truth (no measurement faults): record them
        self.shared = controller.task_signals if self.meas.theta is plant.theta else None

    def emit(self, ev: Event) -> None:
        self.events.append(ev)
        for s in self.sinks:
            s.event(ev)

    def sample_time(self, k: int) -> float:
        return (k * self.opts.decimation) * self.dt  # = step * dt of the sample

    def fill_xd(self, k0: int, block: F64) -> None:
        """x_d of the samples from k0 on, a batch at once (:meth:`DesiredTask.evaluate_block`):
        both loop bodies take x_d from here, so they see the same values. The sample times are
        (k decimation) dt, as :meth:`sample_time` gives them."""
        m = min(k0 + self.opts.batch_size, self.n_samples) - k0
        if m > 0:
            steps = self._xd_steps[:m]
            np.add(self._xd_offsets[:m], k0 * self.opts.decimation, out=steps)
            ts = np.multiply(steps, self.dt, out=self._xd_times[:m])
            self.desired.evaluate_block(ts, block)

    def over_budget(self, t: float) -> Stop | None:
        budget = self.opts.wall_budget_s
        if budget is not None and time.perf_counter() - self.wall0 > budget:
            return Status.TIMEOUT, f"wall-clock budget of {budget:g} s exceeded at t = {t:.6g} s"
        return None

    # -- the flush: sigma_min, divergence, the sinks ------------------------------------------

    def flush(self, upto: int, known_finite: bool = False) -> Stop | None:
        """Hand the samples up to ``upto`` to the sinks, after sigma_min and the divergence
        check (skipped when the compiled body has already checked every value of the block:
        ``known_finite``); returns (status, message) when the run must stop."""
        rec = self.recorder
        upto, newly_singular = self._sigma_min(upto)
        bad = None if known_finite else _first_nonfinite(rec, self.flushed, upto)
        msg = ""
        if bad is not None:
            row, col = bad
            rec.n = row
            t_bad = float(rec.t[row])
            msg = f"non-finite {col} at t = {t_bad:.6g} s"
            self.emit(Event(t_bad, "diverged", col, msg))
            upto = row
        npose = rec.n_pose
        while npose > 0 and rec.pose_t[npose - 1] > (rec.t[upto - 1] if upto else -1):
            npose -= 1
        rec.n_pose = npose
        if self.sinks and (upto > self.flushed or npose > self.flushed_pose):
            batch = rec.batch(self.flushed, upto, self.flushed_pose, npose)
            for s in self.sinks:
                s.write(batch)
        self.flushed, self.flushed_pose = upto, npose
        rec.retire(upto)  # a long run recycles its live block once the sinks have it
        if bad is not None:
            return Status.DIVERGED, msg
        if self.singular:
            if newly_singular:
                t_s = float(rec.t[upto - 1])
                self.emit(Event(t_s, "singular", "sigma_min", self.singular[0][1]))
            return self.singular[0]
        return None

    def _sigma_min(self, upto: int) -> tuple[int, bool]:
        """sigma_min(J_a) of the samples since the last flush, in one pass; the run stops
        at the first singular sample (kept, what followed dropped): (new upto, newly singular)."""
        rec, m = self.recorder, upto - self.flushed
        if m <= 0:
            return upto, False
        block = self.J_block[:m]
        sig = rec.block("sigma_min", self.flushed, upto)[:, 0]
        if self.n <= 2:
            ok = np.isfinite(block).all(axis=(1, 2))
            sig[:] = math.nan
            if ok.any():
                sig[ok] = _sigma_min(block[ok])
        else:  # Jacobi, started from the last sample's singular vectors
            if self.ahead is not None:  # most of the batch done beside the loop already
                self.ahead.feed(m)
                self.ahead.wait()
            else:  # (rows a thread did before it stopped are done)
                self.sigma_rows(self._sigma_from, m)
            self._sigma_from = 0
            sig[:] = self._sv_out[:m]
        threshold = self.opts.singularity_threshold
        low = np.nonzero(sig < threshold)[0]
        if not low.size or self.singular:
            return upto, False
        r = int(low[0])
        upto = self.flushed + r + 1
        rec.n = upto
        th = rec.block("theta", upto - 1, upto)[0]
        t = float(rec.t[upto - 1])
        message = _singular_message(t, float(sig[r]), threshold, th, block[r], None)
        self.singular.append((Status.FAILED, message))
        return upto, True

    def share_sigma_state(self, V: F64, work: F64, norms: F64, out: F64) -> None:
        """sigma_min's Jacobi state and values kept in these arrays (a compiled body's, whose
        kernel may compute rows too), taking their current values."""
        V[:], work[:], norms[:], out[:] = self._sv_V, self._sv_work, self._sv_norms, self._sv_out
        self._sv_V, self._sv_work, self._sv_norms, self._sv_out = V, work, norms, out

    def start_sigma_ahead(self) -> SigmaAhead | None:
        """For a loop body that hands over its rows as it goes (the compiled body): sigma_min
        on a thread of its own (:class:`SigmaAhead`; Jacobi, for three coordinates or more).
        Where no thread can be started, the flushes compute it, as in the Python body."""
        if self.n > 2:
            try:
                self.ahead = SigmaAhead(self)
            except RuntimeError:  # "can't start new thread"
                self.ahead = None
        return self.ahead

    def stop_sigma_ahead(self) -> None:
        """The thread's rows done, the thread ended: the flushes compute the rest here."""
        if self.ahead is not None:
            self._sigma_from = self.ahead.stop()
            self.ahead = None

    def sigma_done_upto(self, rows: int, compute: bool = False) -> None:
        """The first ``rows`` rows of the J_a block have their sigma_min (``compute``: the
        ones not done yet are computed here first, in order)."""
        if compute:
            self.sigma_rows(self._sigma_from, rows)
        self._sigma_from = rows

    def sigma_rows(self, lo: int, hi: int) -> None:
        """sigma_min of rows lo..hi of the J_a block into the same rows of ``_sv_out``."""
        sigma_min_stack(
            self.J_block[lo:hi], self._sv_V, self._sv_work, self._sv_norms, self._sv_out[lo:hi], lo
        )

    # -- how a run stops at a control sample, the same in both loop bodies --------------------

    def stop_singular_representation(self, t: float, theta: F64, J: F64, x: F64) -> Stop:
        """The task frame reached the roll/pitch/yaw singularity."""
        message = _singular_message(
            t,
            float(np.linalg.svd(J, compute_uv=False)[-1]),
            self.opts.singularity_threshold,
            theta,
            J,
            self.task_true.representation_problem(x),
        )
        self.emit(Event(t, "singular", "sigma_min", message))
        return Status.FAILED, message

    def stop_overflowing(self, t: float, u: F64, theta: F64) -> Stop:
        """|u| (or |theta|) so large that u.u (theta.theta) overflows, with every recorded
        value still finite."""
        name, v = ("u", u) if not math.isfinite(float(u @ u)) else ("theta", theta)
        j = int(np.argmax(np.abs(v)))
        col = f"{name}.{self.recorder.layout.joints[j]}"
        message = f"non-finite {col}**2 (|{name}| = {abs(v[j]):.3g}) at t = {t:.6g} s"
        self.emit(Event(t, "diverged", col, message))
        return Status.DIVERGED, message

    def after_check(self, t: float, representation: bool, state: tuple) -> Stop:
        """The run stops at this sample: the representation's singularity or a non-finite
        value (``state``: theta, J, x, u of the sample); flushed first, so a divergence or a
        singular J_a found there is what the run reports."""
        out = self.flush(self.recorder.n)
        if out is not None:  # diverged or singular already, and said so
            return out
        theta, J, x, u = state
        if representation:
            return self.stop_singular_representation(t, theta, J, x)
        return self.stop_overflowing(t, u, theta)

    def finish(self, status: str, message: str, body: str) -> LoopResult:
        """The last flush and the result."""
        rec, plant, dt = self.recorder, self.plant, self.dt
        if status in (Status.COMPLETED, Status.INTERRUPTED, Status.TIMEOUT, Status.FAILED):
            out = self.flush(rec.n)
            if out is not None:
                status, message = out
        if status == Status.COMPLETED or rec.n == 0:
            sim_time = plant.steps * dt
        else:
            sim_time = min(plant.steps * dt, float(rec.t[rec.n - 1]) + self.opts.decimation * dt)
        return LoopResult(
            status=status,
            message=message,
            samples=rec.n,
            physics_steps=plant.steps,
            sim_time_s=sim_time,
            wall_time_s=time.perf_counter() - self.wall0,
            events=self.events,
            body=body,
        )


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
    (:func:`rlfj.loop.compiled.task_signals`, the compiled body's own) when the task space has
    them, else by DART's."""

    def __init__(self, task: TaskSpace, n: int):
        from rlfj.loop.compiled import LOOP_TASK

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
        from rlfj.loop.compiled import task_signals

        if self.compiled:
            ci, cf, ti, work = self.task.kernel_args
            return float(task_signals(ci, cf, ti, work, theta, theta_dot, xd, self.arena))
        x, J, x_dot, e, e_dot, _ = self.arrays
        self.task.evaluate(x, J)
        np.dot(J, theta_dot, out=x_dot)
        self.task.error(xd[0], x, e)
        np.subtract(xd[1], x_dot, out=e_dot)
        return math.inf


def _singular_message(
    t: float, sigma: float, threshold: float, theta: F64, J: F64, representation: str | None
) -> str:
    """Why the run stopped at a singular configuration (J_a or the angle representation)."""
    q = np.array2string(
        np.asarray(theta), precision=4, separator=", ", max_line_width=1 << 30
    )  # one line, however many joints
    if representation is not None:
        return f"singular task representation at t = {t:.6g} s, theta = {q}: {representation}"
    rank = int(np.sum(np.linalg.svd(J, compute_uv=False) >= threshold))
    return (
        f"J_a is singular at t = {t:.6g} s: sigma_min(J_a) = {sigma:.3g} < "
        f"task.singularity_threshold = {threshold:g} (rank {rank} of {J.shape[0]} at that "
        f"threshold), theta = {q}"
    )


class SigmaAhead:
    """sigma_min(J_a) of the samples the compiled body has recorded since the last flush,
    computed on a thread of its own while the loop goes on: the body hands over the rows it
    has made each time it returns to Python (:meth:`feed`), and the flush waits only for the
    last ones (:meth:`wait`). The rows are taken in order with the same Jacobi state, so the
    values are those of the whole batch at once, bit for bit; the run stops where it did
    (the flush still finds the first singular sample before it hands the batch on). The
    kernel releases the interpreter lock, so the thread runs on the other core."""

    def __init__(self, run: LoopRun):
        self._run = run
        self._fed = run._sigma_from  # (rows before it are done: a thread that came later)
        self._jobs: queue.Queue[tuple[int, int] | None] = queue.Queue()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._serve, name="rlfj-sigma-min", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while True:
            job = self._jobs.get()
            try:
                if job is None:
                    return
                if self._error is None:
                    self._run.sigma_rows(*job)
            except BaseException as exc:  # noqa: BLE001 - raised again by wait()
                self._error = exc
            finally:
                self._jobs.task_done()

    def feed(self, rows: int, at_least: int = 1) -> None:
        """Rows up to ``rows`` of the J_a block are recorded: compute the new ones (when there
        are ``at_least`` of them: a hand-over costs the loop a few microseconds)."""
        if rows - self._fed >= at_least:
            self._jobs.put((self._fed, rows))
            self._fed = rows

    def wait(self) -> None:
        """Wait for every row fed so far (the next batch starts at row 0)."""
        self._jobs.join()
        self._fed = 0
        if self._error is not None:
            raise self._error

    def stop(self) -> int:
        """End the thread once the rows fed are done; returns how many rows of the block that
        is (their values are in the run's ``_sv_out``)."""
        done = self._fed
        self._jobs.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error
        return done


def _sigma_min(J: F64) -> F64:
    """Smallest singular value of each matrix of a (m, n, n) stack: closed form for n <= 2
    (sigma_min = |det| / sigma_max, sigma_max^2 = (F + sqrt(F^2 - 4 det^2)) / 2 with F the
    squared Frobenius norm), one-sided Jacobi otherwise (:func:`sigma_min_stack`)."""
    n = J.shape[1]
    if n == 1:
        return np.abs(J[:, 0, 0])
    if n == 2:
        a, b, c, d = J[:, 0, 0], J[:, 0, 1], J[:, 1, 0], J[:, 1, 1]
        fro = a * a + b * b + c * c + d * d
        det = np.abs(a * d - b * c)
        smax = np.sqrt(0.5 * (fro + np.sqrt(np.maximum(fro * fro - 4.0 * det * det, 0.0))))
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.asarray(np.where(smax > 0, det / smax, 0.0), dtype=float)
    out = np.zeros(J.shape[0])
    J = np.ascontiguousarray(J, dtype=float)
    sigma_min_stack(J, np.eye(n), np.zeros((n, n)), np.zeros(n), out, 0)
    return out


def _first_nonfinite(rec: Recorder, start: int, stop: int) -> tuple[int, str] | None:
    """(row, column name) of the first non-finite value in rows [start, stop), or None."""
    best: tuple[int, str] | None = None
    for g in rec.layout.groups:
        block = rec.block(g.name, start, stop)
        ok = np.isfinite(block)
        if ok.all():
            continue
        rows = np.nonzero(~ok.all(axis=1))[0]
        row = start + int(rows[0])
        if best is None or row < best[0]:
            col = int(np.nonzero(~ok[rows[0]])[0][0])
            best = (row, g.columns[col])
    return best
