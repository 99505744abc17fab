"""What both loop bodies share: the run's parts and options (:class:`LoopOptions`), its
clocks, x_d (:class:`DesiredTask`), the flush to the sinks with sigma_min(J_a) and the
divergence check, how a run stops (:class:`LoopRun`), and the result (:class:`LoopResult`).

:mod:`rlfj.loop.sim` (the Python reference body, and :func:`~rlfj.loop.sim.simulate`) and
:mod:`rlfj.loop.compiled` (the compiled body) both build on this module; neither imports the
other's internals, and this one imports neither.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rlfj.controllers.base import Controller, Measurement, Reference
from rlfj.loop.kernels import sigma_min_stack
from rlfj.loop.record import Event, Recorder
from rlfj.model.faults import FaultSet
from rlfj.model.kinematics import TaskSpace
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
    :data:`rlfj.loop.compiled.POLL_SAMPLES` apart in the compiled body) and ``compiled_body``
    (False: the Python loop, the reference)."""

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
    #: at most this many times real time (None: as fast as it goes): at each batch the loop
    #: sleeps until the wall clock has caught up with t / realtime (a run watched live)
    realtime: float | None = None


class _Emitter:
    """A run's events, each kept and handed to every sink as it happens."""

    def __init__(self, sinks: Sequence[Sink]):
        self.events: list[Event] = []
        self.sinks = sinks

    def __call__(self, ev: Event) -> None:
        self.events.append(ev)
        for s in self.sinks:
            s.event(ev)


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
        #: where the run's events go (the faults are given this, not the run: through a bound
        #: method they would hold the run, its record included, in a reference cycle that
        #: only the garbage collector frees, long after the run)
        self.emit = _Emitter(sinks)
        self.events: list[Event] = self.emit.events
        self.flushed = 0
        self.flushed_pose = 0
        self.singular: list[Stop] = []
        #: J_a of each sample since the last flush (the compiled body's kernel writes its own)
        self.J_block = np.zeros((opts.batch_size + 1, self.n, self.n))
        # sigma_min's Jacobi state: the right singular vectors of the last sample, work
        self._sv_V = np.eye(self.n)
        self._sv_work = np.zeros((self.n, self.n))
        self._sv_norms = np.zeros(self.n)
        self._sv_out = np.zeros(opts.batch_size + 1)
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
        """At a batch's end (simulated time ``t``): the pacing of ``realtime``, then whether the
        wall-clock budget is spent."""
        pace = self.opts.realtime
        if pace:
            ahead = t / pace - (time.perf_counter() - self.wall0)
            if ahead > 0:
                time.sleep(ahead)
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
            out = self._sv_out[:m]
            sigma_min_stack(block, self._sv_V, self._sv_work, self._sv_norms, out, 0)
            sig[:] = out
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
