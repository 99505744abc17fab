"""The fixed-step simulation loop: physics at ``dt``, control every ``decimation`` steps.

The loop is the hot path. Everything it touches per step is bound before the loop starts:
no dict lookups by string, no sink calls per sample (sinks get blocks of ``batch_size``
samples), no allocation beyond what numpy's small-array arithmetic does. A controller with a
compiled law (``compiled_law()``, the paper's controller) runs without faults in the compiled
loop body of :mod:`rlfj.loop_kernel`, where Python makes only DART's calls per step; the
Python loop here is the general case and the reference the tests compare that body with.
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
from rlfj.faults import FaultSet
from rlfj.kinematics import TaskSpace
from rlfj.loop_kernel import (
    BASE,
    DONE,
    FLUSH,
    FLUSHED,
    K_NEXT,
    NONFINITE,
    POSE,
    REPRESENTATION,
    SAMPLE,
    STEP,
    XD_START,
    LoopArrays,
    arena_views,
    build_gather,
    norm,
)
from rlfj.loop_kernel import fused_step as fused
from rlfj.record import Event, Recorder
from rlfj.robot.plant import FlexibleJointPlant
from rlfj.sinks.base import Sink
from rlfj.trajectories import Trajectory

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
        for tr in ([trajectory] if trajectory is not None else []) + list(extra):
            idx = np.array([list(names).index(a) for a in tr.axes])
            k = len(idx)
            if k and np.array_equal(idx, np.arange(idx[0], idx[0] + k)):
                # contiguous coordinates: the trajectory writes into x_d directly
                self._parts.append((tr, self.derivs[:, idx[0] : idx[0] + k], idx, False))
            else:
                self._parts.append((tr, np.zeros((5, k)), idx, True))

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
        """x_d and its derivatives at many times at once: ``out[k]`` (5, n) for ``t[k]``
        (each trajectory's vectorised ``sample_many``; held coordinates as in :meth:`evaluate`).
        ``out`` has at least ``len(t)`` rows; returns ``out[:len(t)]``."""
        m = len(t)
        block = out[:m]
        block[:] = 0.0
        block[:, 0, :] = self._hold
        for tr, _, idx, _ in self._parts:
            block[:, :, idx] = tr.sample_many(t)
        return block


@dataclass
class LoopResult:
    status: str  # "completed" | "diverged" | "interrupted" | "timeout"
    message: str = ""
    samples: int = 0
    physics_steps: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    events: list[Event] = field(default_factory=list)
    body: str = "python"  # the loop body that ran: "compiled" (rlfj.loop_kernel) or "python"


class Interrupted(Exception):
    """Raised (e.g. by a SIGTERM handler) to stop the loop cleanly."""


def simulate(
    plant: FlexibleJointPlant,
    controller: Controller,
    desired: DesiredTask,
    task_true: TaskSpace,
    recorder: Recorder,
    sinks: Sequence[Sink],
    *,
    duration: float,
    decimation: int,
    pose_every: int,
    pose_links: Sequence[int],
    batch_size: int = 1000,
    wall_budget_s: float | None = None,
    ee_axes: Sequence[tuple[int, int]] = (),
    on_sample: Callable[[int], None] | None = None,
    singularity_threshold: float = 0.0,
    faults: FaultSet | None = None,
    stop: Sequence[bool] = (False,),
    compiled_body: bool = True,
) -> LoopResult:
    """Run the closed loop for ``duration`` seconds of simulated time.

    ``ee_axes`` maps world axes (0..2) of the task frame to task-coordinate indices, used to
    form the desired world position p_d. The recorder is filled row by row; sinks receive
    :class:`rlfj.record.Batch` blocks. ``faults`` (bound here, before the loop) corrupt what the
    controller measures, filter its command and change the plant; their start and end events go
    to the sinks and to :attr:`LoopResult.events`. Without faults the loop does no extra work.
    ``stop`` is polled after every control sample: once ``stop[0]`` is true (a signal handler
    sets it) the loop ends with status ``interrupted`` and the sinks get everything recorded.
    With ``compiled_body`` (default) a controller with a compiled law runs in the compiled loop
    body (:mod:`rlfj.loop_kernel`) when nothing else needs Python between steps; ``False``
    forces the Python loop (the reference).
    """
    dt = plant.dt
    n_steps = int(round(duration / dt))
    n = plant.n
    t_rec = recorder.t

    x = np.zeros(n)
    J = np.zeros((n, n))
    x_dot = np.zeros(n)
    e = np.zeros(n)
    e_dot = np.zeros(n)
    meas = Measurement(plant.theta, plant.theta_dot, plant.phi, plant.phi_dot)
    ref = Reference(desired.derivs)
    events: list[Event] = []

    def emit(ev: Event) -> None:
        events.append(ev)
        for s in sinks:
            s.event(ev)

    control: Callable[[float, Measurement, Reference], Any] = controller.update
    fault_sources: dict[str, F64] = {}
    if faults:
        meas, control = faults.bind(plant, controller.update, emit)
        fault_sources = faults.record_sources(plant)

    # The controller evaluated the kinematics at the measurement; when that is the true state
    # (no measurement faults), record its arrays rather than evaluating them a second time.
    shared = controller.task_signals if meas.theta is plant.theta else None
    if shared is not None:
        x, J, x_dot, e, e_dot, frame_pos = shared
    else:
        frame_pos = task_true.frame_position

    u_rec = np.zeros(n)
    e_norm_buf = np.zeros(1)
    p_d_buf = np.zeros(3)
    fixed_sources: dict[str, F64] = {
        "theta": plant.theta,
        "theta_dot": plant.theta_dot,
        "phi": plant.phi,
        "phi_dot": plant.phi_dot,
        "tau_J": plant.tau_J,
        "x": x,
        "x_dot": x_dot,
        "x_d": desired.derivs[0],
        "x_d_dot": desired.derivs[1],
        "x_d_ddot": desired.derivs[2],
        "e": e,
        "e_dot": e_dot,
        "u": u_rec,
        "e_norm": e_norm_buf,
        "p": frame_pos,
        "p_d": p_d_buf,
        **fault_sources,
    }

    def row_sources(diagnostics: dict[str, F64]) -> list[F64]:
        """One 1-D source per layout group, in column order (zeros for groups nobody feeds), so
        a whole sample is written with one np.concatenate into the recorder's matrix row."""
        out = []
        for g in recorder.layout.groups:
            src = fixed_sources.get(g.name)
            if src is None:
                src = diagnostics.get(g.name)
            if src is None or src.size != g.width:
                src = np.zeros(g.width)  # sigma_min is filled at flush, from the batched SVD
            out.append(src.reshape(-1))
        return out

    matrix = recorder.matrix
    concatenate = np.concatenate
    ee_world = [a for a, _ in ee_axes]
    ee_task = [i for _, i in ee_axes]
    kin = task_true.kin
    svd = np.linalg.svd
    check_rep = task_true.representation_problem if task_true.angular.any() else None
    isfinite = math.isfinite

    status, message = "completed", ""
    k_sample = 0
    step = 0
    flushed = 0
    flushed_pose = 0
    wall0 = time.perf_counter()
    row: list[F64] | None = None
    u = np.zeros(n)

    # -- the compiled loop body (rlfj.loop_kernel), when nothing needs Python between steps --
    compiled: LoopArrays | None = None
    law = getattr(controller, "compiled_law", None)
    if compiled_body and law is not None and shared is not None and not faults and not on_sample:
        arena = law()
        gather = build_gather(recorder.layout, n) if arena is not None else None
        if arena is not None and gather is not None:
            arrays = LoopArrays(
                plant._state,
                arena,
                controller.context.task.kernel_args,
                gather,
                list(zip(ee_world, ee_task, strict=True)),
                pose_links,
                n,
                n_steps=n_steps,
                decimation=decimation,
                pose_every=pose_every,
                batch_size=batch_size,
                dt=dt,
            )
            compiled = arrays
    # J_a of the samples since the last flush (sigma_min is computed there, batched)
    J_block = np.zeros((batch_size + 1, n, n)) if compiled is None else compiled.J_block
    singular: list[tuple[str, str]] = []

    def flush(upto: int, known_finite: bool = False) -> tuple[str, str] | None:
        """Hand the samples up to ``upto`` to the sinks, after sigma_min and the divergence
        check (skipped when the compiled body has already checked every value of the block:
        ``known_finite``); returns (status, message) when the run must stop."""
        nonlocal flushed, flushed_pose
        m = upto - flushed
        newly_singular = False
        if m > 0:  # sigma_min(J_a) of the block, in one batched SVD
            block = J_block[:m]
            ok = np.isfinite(block).all(axis=(1, 2))
            sig = np.full(m, math.nan)
            if ok.any():
                sig[ok] = _sigma_min(block[ok])
            recorder.block("sigma_min", flushed, upto)[:, 0] = sig
            low = np.nonzero(sig < singularity_threshold)[0]
            if low.size and not singular:
                r = int(low[0])
                # the run stops at the first singular sample: keep it, drop what followed
                upto = flushed + r + 1
                recorder.n = upto
                th = recorder.block("theta", upto - 1, upto)[0]
                singular.append(
                    (
                        "failed",
                        _singular_message(
                            float(t_rec[upto - 1]),
                            float(sig[r]),
                            singularity_threshold,
                            th,
                            block[r],
                            None,
                        ),
                    )
                )
                newly_singular = True
        bad = None if known_finite else _first_nonfinite(recorder, flushed, upto)
        if bad is not None:
            row, col = bad
            recorder.n = row
            t_bad = float(t_rec[row])
            msg = f"non-finite {col} at t = {t_bad:.6g} s"
            ev = Event(t_bad, "diverged", col, msg)
            emit(ev)
            upto = row
        npose = recorder.n_pose
        while npose > 0 and recorder.pose_t[npose - 1] > (t_rec[upto - 1] if upto else -1):
            npose -= 1
        recorder.n_pose = npose
        if upto > flushed or npose > flushed_pose:
            batch = recorder.batch(flushed, upto, flushed_pose, npose)
            for s in sinks:
                s.write(batch)
        flushed, flushed_pose = upto, npose
        recorder.retire(upto)  # a long run recycles its live block once the sinks have it
        if bad is not None:
            return "diverged", msg
        if singular:
            if newly_singular:
                ev = Event(float(t_rec[upto - 1]), "singular", "sigma_min", singular[0][1])
                emit(ev)
            return singular[0]
        return None

    # -- how a run stops at a control sample, the same in both loop bodies --------------------
    def stop_singular_representation(t: float, theta: F64, J: F64, x: F64) -> tuple[str, str]:
        """The task frame reached the roll/pitch/yaw singularity."""
        message = _singular_message(
            t,
            float(svd(J, compute_uv=False)[-1]),
            singularity_threshold,
            theta,
            J,
            task_true.representation_problem(x),
        )
        emit(Event(t, "singular", "sigma_min", message))
        return "failed", message

    def stop_overflowing_command(t: float, u: F64) -> tuple[str, str]:
        """|u| so large that u.u overflows, with every recorded value still finite."""
        j = int(np.argmax(np.abs(u)))
        col = f"u.{recorder.layout.joints[j]}"
        message = f"non-finite {col}**2 (|u| = {abs(u[j]):.3g}) at t = {t:.6g} s"
        emit(Event(t, "diverged", col, message))
        return "diverged", message

    def run_compiled(arrays: LoopArrays) -> tuple[str, str]:
        """The loop with each physics step's work after DART's in one compiled call
        (:func:`rlfj.loop_kernel.fused_step`): the same samples, rows and checks as the
        Python loop below. Python makes DART's calls per step, and per batch of samples the
        flush, the next x_d block, and the sample times."""
        nonlocal step
        I, F = arrays.I, arrays.F  # noqa: E741
        pstate = arrays.pstate  # the kernel's copies; copied back at the end
        set_forces, world_step = plant._skel_set_forces, plant._world_step
        get_pos, get_vel = plant._skel_positions, plant._skel_velocities
        integrate_velocities: Callable[[float], None]
        integrate_positions: Callable[[float], None]
        bare = plant.unconstrained_link_step()
        if bare is None:  # the world has constraints to solve: its whole step
            forward_dynamics, integrate_velocities, integrate_positions = world_step, _pass, _pass
        else:
            forward_dynamics, integrate_velocities, integrate_positions = bare
        tau = pstate[4]  # tau_J
        xd_block = arrays.xd_block
        views = arena_views(arrays.arena, n)
        poses, pose_t = recorder.poses, recorder.pose_t
        stamped = 0  # samples whose time is in t_rec
        budget = wall_budget_s or 0.0

        def refill(k0: int) -> None:
            I[XD_START] = k0
            fill_xd(k0, xd_block)

        def flush_c(known_finite: bool = False) -> tuple[str, str] | None:
            nonlocal stamped
            k = int(I[K_NEXT])
            t_rec[stamped:k] = (np.arange(stamped, k) * decimation) * dt  # = step * dt
            stamped = k
            recorder.n = k
            out = flush(k, known_finite)
            I[FLUSHED], I[BASE] = flushed, recorder.base
            return out

        refill(0)
        code = fused(pstate[0], pstate[1], F, I, matrix)
        try:
            while True:
                if code > SAMPLE:  # anything but a plain sample: the rare work, in Python
                    if code & DONE:
                        step = int(I[STEP])
                        return "completed", ""
                    kr = int(I[K_NEXT]) - 1
                    t = (kr * decimation) * dt
                    if code & POSE and recorder.n_pose < recorder.pose_capacity:
                        poses[recorder.n_pose] = arrays.pose_buf  # computed by the kernel
                        pose_t[recorder.n_pose] = t
                        recorder.n_pose += 1
                    if code & (NONFINITE | REPRESENTATION):
                        out = flush_c()
                        if out is not None:  # diverged or singular already, and said so
                            return out
                        if code & REPRESENTATION:
                            return stop_singular_representation(
                                t, pstate[0], views["J"], views["x"]
                            )
                        return stop_overflowing_command(t, views["u"])
                    if stop[0]:  # after the sample, before its flush, as the Python loop
                        return "interrupted", f"interrupted at t = {t:.6g} s"
                    if code & FLUSH:  # every sample so far was finite (else NONFINITE above)
                        out = flush_c(known_finite=True)
                        if out is not None:
                            return out
                        if wall_budget_s is not None and time.perf_counter() - wall0 > budget:
                            return (
                                "timeout",
                                f"wall-clock budget of {wall_budget_s:g} s exceeded at "
                                f"t = {t:.6g} s",
                            )
                        refill(int(I[K_NEXT]))
                elif code and stop[0]:  # polled after every control sample
                    kr = int(I[K_NEXT]) - 1
                    return "interrupted", f"interrupted at t = {(kr * decimation) * dt:.6g} s"
                # -- one physics step with the command held ---------------------------------
                set_forces(tau)
                forward_dynamics()  # World::step's work for this skeleton (or World::step)
                integrate_velocities(dt)
                integrate_positions(dt)
                code = fused(get_pos(), get_vel(), F, I, matrix)
        finally:
            arrays.copy_back()
            step = int(I[STEP])
            plant.steps = step
            k = int(I[K_NEXT])
            if stamped < k:  # samples since the last flush (a flush may have cut the run short)
                t_rec[stamped:k] = (np.arange(stamped, k) * decimation) * dt
                recorder.n = k
            last_row = k - 1 - int(I[XD_START])
            if 0 <= last_row < batch_size:  # x_d of the last sample, as the Python loop leaves it
                desired.derivs[:] = xd_block[last_row]

    # x_d of a batch of samples at once (the trajectories' vectorised evaluation), for both loop
    # bodies alike: the same x_d values, whichever body runs
    n_samples_total = (n_steps + decimation - 1) // decimation

    def fill_xd(k0: int, block: F64) -> None:
        k1 = min(k0 + batch_size, n_samples_total)
        if k1 > k0:
            ts = (np.arange(k0, k1) * decimation) * dt  # = step * dt of each sample
            desired.evaluate_block(ts.astype(float), block)

    xd_py = np.zeros((batch_size, 5, n)) if compiled is None else np.zeros((0, 5, n))
    xd_start = -batch_size  # the Python loop's block starts empty

    errstate = np.errstate(over="ignore", invalid="ignore")  # divergence is detected explicitly
    errstate.__enter__()
    try:
        while compiled is None and step < n_steps:
            t = step * dt
            # -- control sample -----------------------------------------------------------
            i_xd = k_sample - xd_start
            if i_xd >= batch_size:
                xd_start, i_xd = k_sample, 0
                fill_xd(xd_start, xd_py)
            desired.derivs[:] = xd_py[i_xd]  # x_d(t), as desired.evaluate(t) gives it
            command = control(t, meas, ref)
            u = command.u
            if row is None:
                row = row_sources(command.diagnostics)
            if shared is None:  # true task-space signals, for the record and the criteria
                task_true.evaluate(x, J)
                np.dot(J, plant.theta_dot, out=x_dot)
                task_true.error(desired.derivs[0], x, e)
                np.subtract(desired.derivs[1], x_dot, out=e_dot)
            kr = k_sample
            t_rec[kr] = t
            u_rec[:] = u
            e_norm_buf[0] = norm(e)
            p_d_buf[:] = frame_pos
            for a, i in zip(ee_world, ee_task, strict=True):
                p_d_buf[a] = desired.derivs[0, i]
            concatenate(row, out=matrix[kr - recorder.base])
            J_block[kr - flushed] = J  # sigma_min(J_a) of the block is computed at its flush
            if kr % pose_every == 0 and recorder.n_pose < recorder.pose_capacity:
                kin.poses_into(pose_links, recorder.poses[recorder.n_pose])
                recorder.pose_t[recorder.n_pose] = t
                recorder.n_pose += 1
            k_sample += 1
            recorder.n = k_sample
            if on_sample is not None:
                on_sample(kr)
            if check_rep is not None and check_rep(x) is not None:
                out = flush(k_sample)
                if out is not None:  # diverged or singular already, and said so
                    status, message = out
                    break
                status, message = stop_singular_representation(t, plant.theta, J, x)
                break
            if not isfinite(float(u @ u)) or not isfinite(float(plant.theta @ plant.theta)):
                out = flush(k_sample)
                if out is None:  # |u| so large that u.u overflows: diverged all the same
                    status, message = stop_overflowing_command(t, u)
                else:
                    status, message = out
                break
            if stop[0]:
                status, message = "interrupted", f"interrupted at t = {t:.6g} s"
                break
            if k_sample - flushed >= batch_size:
                out = flush(k_sample)
                if out is not None:
                    status, message = out
                    break
                if wall_budget_s is not None and time.perf_counter() - wall0 > wall_budget_s:
                    status = "timeout"
                    message = f"wall-clock budget of {wall_budget_s:g} s exceeded at t = {t:.6g} s"
                    break
            # -- physics steps with the command held ---------------------------------------
            for _ in range(decimation):
                plant.step(u)
                step += 1
                if step >= n_steps:
                    break
        if compiled is not None:
            status, message = run_compiled(compiled)
    except (KeyboardInterrupt, Interrupted):
        status, message = "interrupted", f"interrupted at t = {plant.time:.6g} s"
    finally:
        errstate.__exit__(None, None, None)
    if status in ("completed", "interrupted", "timeout", "failed"):
        out = flush(recorder.n)
        if out is not None:
            status, message = out
    return LoopResult(
        status=status,
        message=message,
        samples=recorder.n,
        physics_steps=plant.steps,
        sim_time_s=plant.steps * dt
        if status == "completed" or recorder.n == 0
        else min(plant.steps * dt, float(t_rec[recorder.n - 1]) + decimation * dt),
        wall_time_s=time.perf_counter() - wall0,
        events=events,
        body="python" if compiled is None else "compiled",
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


def _pass(dt: float) -> None:
    """Nothing (stands in for DART's integrators when World::step does the whole step)."""


def _sigma_min(J: F64) -> F64:
    """Smallest singular value of each matrix of a (m, n, n) stack: closed form for n <= 2
    (sigma_min = |det| / sigma_max, sigma_max^2 = (F + sqrt(F^2 - 4 det^2)) / 2 with F the
    squared Frobenius norm), a batched SVD otherwise."""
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
    return np.asarray(np.linalg.svd(J, compute_uv=False)[:, -1], dtype=float)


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
