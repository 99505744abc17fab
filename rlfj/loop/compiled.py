"""The compiled body of the simulation loop, for controllers with a compiled law.

One physics step of the loop is DART's calls (:class:`rlfj.model.plant.LinkStepper`:
``set_forces``, the links' step, reading the new positions and velocities) and one call of the
loop kernel. Where DART's functions can be called natively (:mod:`rlfj.model.native`, the
usual case), :func:`native_run` makes both in compiled code, step after step, and returns to
Python only for the rare work (a batch's flush, a fault's edge, a Python law) or every
:data:`POLL_SAMPLES` samples; otherwise Python makes DART's calls through dartpy and calls the
loop kernel once per step. The loop kernel does everything else of that step: the rotors and the
coupling (:func:`rlfj.model.plant.plant_kernel`, or its variant with the fault terms), and,
when the step ends at a control sample, that sample: the disturbance torques, the measurement
and its faults, the controller's compiled law (:class:`rlfj.controllers.base.CompiledLaw`),
the command faults, the true task signals (when the law's are not those), the sample's row of
the recorder matrix, its J_a for the batched sigma_min, the link poses on the pose clock, and
the loop's divergence and representation checks.

The loop kernel is compiled once per law (:func:`loop_body`): the law is a global of that copy
of :func:`_fused_step`, so the call is direct and numba may inline it. It takes five arguments:
DART's two arrays, one float array F and one int array I holding everything else
(:class:`LoopArrays`; the counters in I are advanced by the kernel), and the recorder's matrix.
I starts with a header of named slots declared once (:class:`Header`, numbered by :data:`H`:
``I[H.K_NEXT]``), counters and the offsets of the regions of I and F; every slot is read and
written by its name. With the law's task signals (``SHARED``), the kernel reads e, the frame's
origin and J_a at the offsets of the law's own layout (``H.LAW_E``, ``H.LAW_FP``,
``H.LAW_J``), whatever law it is.
Per batch of samples Python fills what does not depend on the state: x_d (the trajectories'
vectorised ``sample_many``), the disturbance torques and the noise draws of the faults
(:meth:`rlfj.model.faults.FaultSet.fill`). A fault's start or end stops the kernel before that
sample (code :data:`EDGE`); Python then fires the edges on the owners of the state and the
kernel resumes with the sample.

:func:`rlfj.loop.sim.simulate` uses it when the controller offers a compiled law, and as the
*hybrid* body otherwise: the kernel then stops at each control sample (code :data:`LAW`),
Python calls the controller's ``update`` and copies its command and diagnostics into F
(:func:`python_law_for`), and the kernel resumes with the rest of the sample. The Python loop
there is the reference, and the tests check that the bodies record the same run bit for bit.

Each recorder column has a source, by group name (:meth:`LoopArrays.sources`): an index into F
(the plant state, the law's arena, the loop's task signals, the faults' state, ||e||, p_d) or,
for x_d, an offset within the sample's row of the x_d block.
"""

from __future__ import annotations

import functools
import hashlib
import math
import types
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from rlfj._accel.arena import ArenaLayout, at, mat
from rlfj._accel.jit import kernel
from rlfj.controllers.base import CompiledLaw, Measurement, Reference
from rlfj.controllers.cg_kernel import CG_ARENA, cg_update
from rlfj.loop.kernels import LOOP_TASK, norm, task_signals
from rlfj.loop.record import Layout
from rlfj.loop.run import LoopRun, Stop
from rlfj.model.kinematics import PITCH_LIMIT
from rlfj.model.kinematics_kernels import W_P, W_R, WORK_STRIDE, chain_fk
from rlfj.model.native import link_step
from rlfj.model.plant import LinkStepper, plant_kernel, plant_kernel_external

if TYPE_CHECKING:
    from rlfj.model.faults import FaultSet

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

_LE, _LFP, _LJ = (LOOP_TASK.coeffs(a) for a in ("e", "frame_pos", "J"))
_LEND = LOOP_TASK.end_coeffs()
#: the task-signal groups and their fields (in the law's arena or in LOOP_TASK)
TASK_GROUPS = {"x": "x", "x_dot": "x_dot", "e": "e", "e_dot": "e_dot", "p": "frame_pos"}
_PLANT_GROUPS = ("theta", "theta_dot", "phi", "phi_dot", "tau_J", "K")
_DESIRED_GROUPS = ("x_d", "x_d_dot", "x_d_ddot")

# -- the loop's integers (I) and floats (F) ---------------------------------------------------


class Header(NamedTuple):
    """The named slots at the start of I, declared once, in this order: :data:`H` numbers them
    (``I[H.K_NEXT]``), and numba folds each ``H.<name>`` into the kernels as a constant. The
    counters are advanced by the kernel; the ``offset`` slots say where a region of I or F
    starts (their sizes are set by :class:`LoopArrays`)."""

    K_NEXT: int  # index of the next control sample
    STEP: int  # physics steps done
    N_STEPS: int  # physics steps of the run
    DECIMATION: int  # physics steps per control sample
    POSE_EVERY: int  # control samples between recorded link poses
    FLUSHED: int  # samples handed to the sinks (Python updates it at each flush)
    BASE: int  # absolute sample index of the recorder matrix's first row (live block)
    XD_START: int  # sample index of the x_d block's first row
    BATCH: int  # samples per batch (rows of the x_d and J_a blocks)
    N_EE: int  # (world axis, task index) pairs that form p_d
    FIRST: int  # 1: compute the next sample without a physics step before it (start, edges)
    CI: int  # offset in I: the law's kinematics' ints
    TI: int  # offset in I: the law's task's ints
    GATHER: int  # offset in I: the recorder's gather map
    EE: int  # offset in I: the p_d pairs
    CI_LEN: int
    TI_LEN: int
    GATHER_LEN: int
    CF: int  # offset in F: the law's kinematics' floats
    WORK: int  # offset in F: the law's kinematics' work
    VEC: int  # offset in F: the loop's own values (LOOP_VEC: ||e||, p_d, a zero)
    XD: int  # offset in F: the x_d block (batch, 5, n)
    JB: int  # offset in F: the J_a block (batch + 1, n, n), read by the flush's sigma_min
    CF_LEN: int
    WORK_LEN: int
    VEC_LEN: int
    POSE_LINKS: int  # offset in I: the links whose poses are recorded
    N_POSE_LINKS: int  # their count
    POSE_BUF: int  # offset in F: the last POSE sample's link poses (7 per link)
    NDOF: int  # n
    PSTATE: int  # offset in F: the plant's state (8, n)
    ARENA: int  # offset in F: the law's arena
    ARENA_LEN: int
    U_LAW: int  # offset of the law's u in its arena (its layout's)
    SHARED: int  # 1: the law's arena holds the task signals; 0: the loop computes them (TASK)
    LAW_E: int  # offset of the law's e in its arena (its layout's; with SHARED)
    LAW_FP: int  # offset of the law's frame_pos in its arena (its layout's; with SHARED)
    LAW_J: int  # offset of the law's J in its arena (its layout's; with SHARED)
    TASK: int  # offset in F: the loop's own task signals (LOOP_TASK)
    TCI: int  # offset in I: the true kinematics' ints
    TTI: int  # offset in I: the true task's ints
    TCF: int  # offset in F: the true kinematics' floats
    TWORK: int  # offset in F: the true kinematics' work
    TCI_LEN: int
    TTI_LEN: int
    TCF_LEN: int
    TWORK_LEN: int
    NEXT_EDGE: int  # sample index of the next fault start or end (Python fires it)
    EXTERNAL: int  # 1: the plant steps with the fault terms (EXT)
    EXT: int  # offset in F: the plant's fault terms (5, n)
    BLOB: int  # offset in F: the faults' state
    DIST: int  # offset in F: the disturbance torques of the batch (batch, 2, n)
    N_DIST: int  # 1: the faults have disturbance torques
    N_MEAS: int  # measurement ops
    N_CMD: int  # command ops
    OPS: int  # offset in I: the fault ops (rows of OP_WIDTH)
    NOISE: int  # offset in F: the noise blocks
    PY_LAW: int  # 1: the law is the controller's update, called from Python (code LAW)
    PHASE: int  # 1: resume a sample after Python ran the law
    N_POSE: int  # link poses recorded so far (the recorder's n_pose while the kernel runs)
    POLL: int  # samples a native run makes at most before it returns to Python


#: each slot of :class:`Header` numbered by its place in the declaration
H = Header(*range(len(Header._fields)))
#: the header's length: I's regions start after it
HEADER = len(H)

#: F's first value: the physics step dt [s]
DT = 0

#: the loop's own values in F (at ``I[H.VEC]``): ||e||, p_d, and a zero (the source of a group
#: nobody feeds, and sigma_min's until the flush)
LOOP_VEC = ArenaLayout(("e_norm", 1), ("p_d", 3), ("zero", 1))
V_E_NORM, V_P_D, V_ZERO = (LOOP_VEC.offset(f, 0) for f in ("e_norm", "p_d", "zero"))

#: bits of the code the loop kernel returns
SAMPLE, POSE, FLUSH, NONFINITE, REPRESENTATION, DONE, EDGE, LAW = 1, 2, 4, 8, 16, 32, 64, 128


class OpRow(NamedTuple):
    """The fields of a fault op (a row of I, :meth:`rlfj.model.faults.FaultSet.program`), in
    this order: ``I[op + OP.ACTIVE]``."""

    KIND: int  # OP_BIAS .. OP_DELAY
    SIGNAL: int  # the measured signal's row (theta, theta_dot, phi, phi_dot)
    FIRST_JOINT: int
    JOINTS: int
    STATE: int  # the fault's state, an offset in the faults' blob
    ACTIVE: int  # its active flag, an offset in the blob
    AUX: int  # delay: N; noise: the offset of its block


#: each field of :class:`OpRow` numbered
OP = OpRow(*range(len(OpRow._fields)))
OP_WIDTH = len(OP)
#: fault op kinds
OP_BIAS, OP_NOISE, OP_QUANT, OP_DROPOUT, OP_SATURATION, OP_DELAY = 1, 2, 3, 4, 5, 6


class LoopArrays:
    """I, F and the Python views into them (x_d block, J_a block, fault blocks) of one run of
    the compiled body. The kernel works on copies of the state of the plant, the law and the
    faults, in F; :meth:`copy_back` returns them to their owners and :meth:`copy_in` takes
    them again (around the faults' edges, which Python fires)."""

    def __init__(
        self,
        plant_state: F64,
        law: CompiledLaw,
        law_kinematics: tuple[I64, F64, I64, F64],
        true_kinematics: tuple[I64, F64, I64, F64],
        layout: Layout,
        ee: Sequence[tuple[int, int]],
        pose_links: Sequence[int],
        n: int,
        *,
        n_steps: int,
        decimation: int,
        pose_every: int,
        batch_size: int,
        dt: float,
        shared: bool,
        faults: FaultSet | None = None,
        external: F64 | None = None,
    ):
        ci, cf, ti, work = law_kinematics
        tci, tcf, tti, twork = true_kinematics
        prog = faults.program(n, batch_size) if faults else None
        ops = prog.ops if prog is not None else np.zeros(0, np.int64)
        ee_arr = np.asarray(ee, dtype=np.int64).reshape(-1)
        links = np.asarray(pose_links, dtype=np.int64).reshape(-1)
        ints = [ci, ti, tci, tti, ee_arr, links, ops]
        width = layout.width
        I = np.zeros(HEADER + sum(a.size for a in ints) + width, dtype=np.int64)  # noqa: E741
        o = HEADER
        for key, a in zip((H.CI, H.TI, H.TCI, H.TTI, H.EE, H.POSE_LINKS, H.OPS), ints, strict=True):
            I[key] = o
            I[o : o + a.size] = a
            o += a.size
        I[H.GATHER] = o
        I[H.CI_LEN], I[H.TI_LEN], I[H.TCI_LEN], I[H.TTI_LEN] = ci.size, ti.size, tci.size, tti.size
        I[H.N_STEPS], I[H.DECIMATION] = n_steps, decimation
        I[H.POSE_EVERY], I[H.BATCH] = pose_every, batch_size
        I[H.N_EE] = len(ee_arr) // 2
        I[H.N_POSE_LINKS] = links.size
        I[H.FIRST] = 1
        I[H.NDOF], I[H.ARENA_LEN], I[H.U_LAW] = n, law.arena.size, law.layout.offset("u", n)
        I[H.SHARED] = int(shared)
        if shared:  # the task signals the loop records and checks: the law's own fields
            for key, name in ((H.LAW_E, "e"), (H.LAW_FP, "frame_pos"), (H.LAW_J, "J")):
                I[key] = law.layout.offset(name, n)
        I[H.NEXT_EDGE] = -1
        I[H.POLL] = POLL_SAMPLES
        arrays = {
            H.PSTATE: plant_state.size,
            H.ARENA: law.arena.size,
            H.CF: cf.size,
            H.WORK: work.size,
            H.TCF: tcf.size,
            H.TWORK: twork.size,
            H.TASK: LOOP_TASK.size(n),
            H.VEC: LOOP_VEC.size(n),
            H.XD: batch_size * 5 * n,
            H.JB: (batch_size + 1) * n * n,
            H.POSE_BUF: links.size * 7,
            H.EXT: 5 * n,
            H.BLOB: 0 if prog is None else prog.blob.size,
            H.DIST: 0 if prog is None else batch_size * 2 * n,
            H.NOISE: 0 if prog is None else prog.noise_size,
        }
        F = np.zeros(1 + sum(arrays.values()))
        F[DT] = dt
        o = 1
        for key, size in arrays.items():
            I[key] = o
            o += size
        self.I, self.F = I, F
        for key, fa in ((H.CF, cf), (H.WORK, work), (H.TCF, tcf), (H.TWORK, twork)):
            F[I[key] : I[key] + fa.size] = fa
        I[H.CF_LEN], I[H.WORK_LEN], I[H.VEC_LEN] = cf.size, work.size, LOOP_VEC.size(n)
        I[H.TCF_LEN], I[H.TWORK_LEN] = tcf.size, twork.size
        # the state the kernel keeps, and its owners (copy_in / copy_back)
        self.pstate = self.view(H.PSTATE, plant_state.size).reshape(plant_state.shape)
        self.arena = self.view(H.ARENA, law.arena.size)
        self._pairs: list[tuple[F64, F64]] = [(plant_state, self.pstate), (law.arena, self.arena)]
        if external is not None:
            I[H.EXTERNAL] = 1
            self._pairs.append((external, self.view(H.EXT, 5 * n).reshape(5, n)))
        self.program = prog
        if prog is not None:
            self._pairs.append((prog.blob, self.view(H.BLOB, prog.blob.size)))
            I[H.N_DIST], I[H.N_MEAS], I[H.N_CMD] = prog.n_dist, prog.n_meas, prog.n_cmd
            self.dist_block = self.view(H.DIST, batch_size * 2 * n).reshape(batch_size, 2, n)
            self.noise_blocks = [
                self.view(H.NOISE, size, start).reshape(batch_size, -1)
                for start, size in prog.noise_slots
            ]
        self.copy_in()
        self.xd_block = self.view(H.XD, batch_size * 5 * n).reshape(batch_size, 5, n)
        self.J_block = self.view(H.JB, (batch_size + 1) * n * n).reshape(batch_size + 1, n, n)
        #: the link poses of the last POSE sample, rows (x, y, z, qx, qy, qz, qw)
        self.pose_buf = self.view(H.POSE_BUF, links.size * 7).reshape(links.size, 7)
        self.n, self.law = n, law

    def set_angular(self, angular: F64) -> None:
        """Which task coordinates are angles (their errors wrap), for the loop's task signals."""
        task = self.view(H.TASK, LOOP_TASK.size(self.n))
        LOOP_TASK.views(task, self.n)["angular"][:] = angular

    def view(self, key: int, size: int, start: int = 0) -> F64:
        o = int(self.I[key]) + start
        return self.F[o : o + size]

    def sources(self, names: Sequence[str]) -> dict[str, tuple[str, int, int]]:
        """Where each recorded group lives: group -> (region, start, width), region ``F`` (an
        index into F) or ``xd`` (a row offset in the x_d block); groups not here: no source."""
        n, I, law = self.n, self.I, self.law  # noqa: E741
        out: dict[str, tuple[str, int, int]] = {}
        for r, g in enumerate(_PLANT_GROUPS):
            out[g] = ("F", int(I[H.PSTATE]) + r * n, n)
        for r, g in enumerate(_DESIRED_GROUPS):
            out[g] = ("xd", r * n, n)

        def field(layout: ArenaLayout, base: int, ref: str | tuple[str, int]) -> tuple:
            name, elem = (ref, None) if isinstance(ref, str) else ref
            o = base + layout.offset(name, n)
            w = layout.width(name, n)
            return ("F", o, w) if elem is None else ("F", o + elem, 1)

        arena0 = int(I[H.ARENA])
        for g, ref in law.groups.items():
            out[g] = field(law.layout, arena0, ref)
        out["u"] = field(law.layout, arena0, "u")
        for g, ref in TASK_GROUPS.items():
            if I[H.SHARED]:
                out[g] = field(law.layout, arena0, ref)
            else:
                out[g] = field(LOOP_TASK, int(I[H.TASK]), ref)
        vec = int(I[H.VEC])
        out["e_norm"] = ("F", vec + V_E_NORM, 1)
        out["p_d"] = ("F", vec + V_P_D, 3)
        out["sigma_min"] = ("F", vec + V_ZERO, 1)  # (filled at the flush)
        if self.program is not None:
            blob = int(I[H.BLOB])
            for g, (start, w) in self.program.groups.items():
                if g == "u_cmd":
                    out[g] = field(law.layout, arena0, "u")
                elif g in ("tau_dist_link", "tau_dist_motor"):
                    out[g] = ("F", int(I[H.EXT]) + (0 if g.endswith("link") else n), n)
                elif g not in ("K", "u"):
                    out[g] = ("F", blob + start, w)
            if self.program.n_cmd:
                out["u"] = ("F", blob + self.program.groups["u"][0], n)
        return {g: out[g] for g in names if g in out}

    def set_gather(self, layout: Layout) -> None:
        """The gather map of the recorder's columns: each group from its source, zeros for a
        group nobody feeds (as the Python loop records it)."""
        src = self.sources([g.name for g in layout.groups])
        zero = int(self.I[H.VEC]) + V_ZERO
        idx: list[int] = []
        for g in layout.groups:
            region, start, w = src.get(g.name, ("F", zero, 0))
            if w != g.width:
                idx.extend([zero] * g.width)
            elif region == "xd":
                idx.extend(-(1 + start + c) for c in range(w))
            else:
                idx.extend(range(start, start + w))
        g0 = int(self.I[H.GATHER])
        self.I[g0 : g0 + len(idx)] = idx
        self.I[H.GATHER_LEN] = len(idx)

    def copy_in(self) -> None:
        """The owners' state into F (at the start, and after Python fired a fault's edge)."""
        for owner, mine in self._pairs:
            mine[...] = owner

    def copy_back(self) -> None:
        """The state as the kernel left it, to its owners."""
        for owner, mine in self._pairs:
            owner[...] = mine


def arena_offsets(n: int) -> dict[str, int]:
    """Start of each field of the paper's controller's arena by name."""
    return CG_ARENA.offsets(n)


def arena_views(arena: F64, n: int) -> dict[str, F64]:
    """The fields of the paper's controller's arena by name (views)."""
    return CG_ARENA.views(arena, n)


# -- kernels ------------------------------------------------------------------------------------


@kernel
def _poses(ci, cf, q, work, I, F):  # noqa: E741  # pragma: no cover - compiled
    """World poses of the pose links at q into F's pose buffer: the chain's forward kinematics
    of every body, each rotation as a unit quaternion (x, y, z, w), w >= 0, by the same
    branches as :func:`rlfj.model.robot._quat_xyzw`."""
    chain_fk(ci, cf, q, q, q.size < 0, ci[0], work)  # False, not a literal (see cg_update)
    out = I[H.POSE_BUF]
    for m in range(I[H.N_POSE_LINKS]):
        o = WORK_STRIDE * I[I[H.POSE_LINKS] + m]
        r = out + 7 * m
        for a in range(3):
            F[r + a] = work[o + W_P + a]
        R00, R01, R02 = work[o + W_R], work[o + W_R + 1], work[o + W_R + 2]
        R10, R11, R12 = work[o + W_R + 3], work[o + W_R + 4], work[o + W_R + 5]
        R20, R21, R22 = work[o + W_R + 6], work[o + W_R + 7], work[o + W_R + 8]
        tr = R00 + R11 + R22
        if tr > 0:
            s = 2.0 * math.sqrt(tr + 1.0)
            qx, qy, qz, qw = (R21 - R12) / s, (R02 - R20) / s, (R10 - R01) / s, 0.25 * s
        elif R00 > R11 and R00 > R22:
            s = 2.0 * math.sqrt(1.0 + R00 - R11 - R22)
            qx, qy, qz, qw = 0.25 * s, (R01 + R10) / s, (R02 + R20) / s, (R21 - R12) / s
        elif R11 > R22:
            s = 2.0 * math.sqrt(1.0 + R11 - R00 - R22)
            qx, qy, qz, qw = (R01 + R10) / s, 0.25 * s, (R12 + R21) / s, (R02 - R20) / s
        else:
            s = 2.0 * math.sqrt(1.0 + R22 - R00 - R11)
            qx, qy, qz, qw = (R02 + R20) / s, (R12 + R21) / s, 0.25 * s, (R10 - R01) / s
        if qw < 0:
            qx, qy, qz, qw = -qx, -qy, -qz, -qw
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        F[r + 3] = qx / norm
        F[r + 4] = qy / norm
        F[r + 5] = qz / norm
        F[r + 6] = qw / norm


@kernel
def measure(F, I, pstate, row):  # noqa: E741  # pragma: no cover - compiled
    """The measurement of a sample with its faults: the true theta .. phi_dot into the blob's
    measured rows (its first 4 n values), then each active measurement op in order (bias,
    noise of the sample's row of the fault's block, quantization, dropout)."""
    n = I[H.NDOF]
    blob = I[H.BLOB]
    for r in range(4):
        for i in range(n):
            F[blob + r * n + i] = pstate[r, i]
    for m in range(I[H.N_MEAS]):
        op = I[H.OPS] + OP_WIDTH * m
        if F[blob + I[op + OP.ACTIVE]] == 0.0:  # not active
            continue
        kind, j0, cnt, st = (
            I[op + OP.KIND],
            I[op + OP.FIRST_JOINT],
            I[op + OP.JOINTS],
            blob + I[op + OP.STATE],
        )
        y = blob + I[op + OP.SIGNAL] * n + j0
        if kind == OP_BIAS:
            for i in range(cnt):
                F[y + i] += F[st]
        elif kind == OP_NOISE:
            nb = I[H.NOISE] + I[op + OP.AUX] + row * cnt
            for i in range(cnt):
                F[y + i] += F[nb + i]
        elif kind == OP_QUANT:
            r = F[st]
            for i in range(cnt):
                F[y + i] = r * np.rint(F[y + i] / r)
        else:  # OP_DROPOUT: the value held when it started
            for i in range(cnt):
                F[y + i] = F[st + i]


@kernel
def filter_command(F, I, u, ua):  # noqa: E741  # pragma: no cover - compiled
    """The command faults, in order, on the applied torque (F[ua:ua+n], a copy of ``u``): an
    active saturation limits the rate, then |u|, and remembers what it applied; a delay line
    keeps every command and, active, applies the one of N samples before."""
    n = I[H.NDOF]
    blob = I[H.BLOB]
    for i in range(n):
        F[ua + i] = u[i]
    for m in range(I[H.N_MEAS], I[H.N_MEAS] + I[H.N_CMD]):
        op = I[H.OPS] + OP_WIDTH * m
        active = F[blob + I[op + OP.ACTIVE]] != 0.0
        st = blob + I[op + OP.STATE]
        if I[op + OP.KIND] == OP_SATURATION:
            if active:
                max_abs, max_step = F[st], F[st + 1]
                for i in range(I[op + OP.FIRST_JOINT], I[op + OP.FIRST_JOINT] + I[op + OP.JOINTS]):
                    v = F[ua + i]
                    if not math.isnan(max_step):
                        p = F[st + 2 + i]
                        if v < p - max_step:
                            v = p - max_step
                        if v > p + max_step:
                            v = p + max_step
                    if not math.isnan(max_abs):
                        if v < -max_abs:
                            v = -max_abs
                        if v > max_abs:
                            v = max_abs
                    F[ua + i] = v
            for i in range(n):
                F[st + 2 + i] = F[ua + i]
        else:  # OP_DELAY: the line (N + 1 rows) after its counter
            N = I[op + OP.AUX]
            k = int(F[st])
            line = st + 1
            for i in range(n):
                F[line + (k % (N + 1)) * n + i] = F[ua + i]
            if active:
                src = line + ((k - N) % (N + 1)) * n
                for i in range(n):
                    F[ua + i] = F[src + i]
            F[st] = k + 1.0


#: the law the loop kernel calls: each copy of :func:`_fused_step` made by :func:`loop_body`
#: has its own (a global of that copy, resolved when numba compiles it)
law: Any = None


def _fused_step(pos, vel, F, I, matrix):  # noqa: E741  # pragma: no cover - compiled
    """Finish one physics step (DART has moved the links to ``pos``, ``vel``) and, when it ends
    at a control sample, compute and record that sample. With ``I[H.FIRST]`` it only computes the
    next sample. Returns a :data:`SAMPLE` | :data:`POSE` | ... bit set."""
    n = I[H.NDOF]
    pstate = mat(F, I[H.PSTATE], 8, n)
    arena = F[I[H.ARENA] : I[H.ARENA] + I[H.ARENA_LEN]]
    ext = mat(F, I[H.EXT], 5, n)
    ou = I[H.U_LAW]
    ua = I[H.BLOB] + 4 * n  # the applied torque, after the command faults
    u = arena[ou : ou + n] if I[H.N_CMD] == 0 else F[ua : ua + n]
    resume = I[H.PHASE] == 1  # Python has just run the law of this sample
    if resume:
        I[H.PHASE] = 0
    elif I[H.FIRST] == 1:
        I[H.FIRST] = 0
    else:  # the command held over this step: u of the previous sample
        if I[H.EXTERNAL] == 1:
            plant_kernel_external(pos, vel, u, pstate, ext, F[DT])
        else:
            plant_kernel(pos, vel, u, pstate, F[DT])
        step = I[H.STEP] + 1
        I[H.STEP] = step
        if step >= I[H.N_STEPS]:
            return DONE
        if step % I[H.DECIMATION] != 0:
            return 0
    k = I[H.K_NEXT]
    if k == I[H.NEXT_EDGE] and not resume:  # a fault starts or ends here: Python fires it first
        I[H.FIRST] = 1
        return EDGE
    row = k - I[H.XD_START]
    xd = mat(F, I[H.XD] + row * 5 * n, 5, n)
    t = (k * I[H.DECIMATION]) * F[DT]
    cpitch = math.inf
    if not resume:
        if I[H.N_DIST] != 0:  # the disturbance torques of this sample, held over its period
            d = I[H.DIST] + row * 2 * n
            for i in range(n):
                ext[0, i] = F[d + i]
                ext[1, i] = F[d + n + i]
        mp = pstate
        if I[H.N_MEAS] != 0:
            measure(F, I, pstate, row)
            mp = mat(F, I[H.BLOB], 4, n)
        if I[H.PY_LAW] == 1:  # the controller's update, in Python, then this call again
            I[H.PHASE] = 1
            return LAW
        ci = I[I[H.CI] : I[H.CI] + I[H.CI_LEN]]
        ti = I[I[H.TI] : I[H.TI] + I[H.TI_LEN]]
        cf = F[I[H.CF] : I[H.CF] + I[H.CF_LEN]]
        work = F[I[H.WORK] : I[H.WORK] + I[H.WORK_LEN]]
        cpitch = law(ci, cf, ti, work, mp[0], mp[1], mp[2], mp[3], xd, t, arena)
    if I[H.N_CMD] != 0:
        filter_command(F, I, arena[ou : ou + n], ua)
    tci = I[I[H.TCI] : I[H.TCI] + I[H.TCI_LEN]]
    tcf = F[I[H.TCF] : I[H.TCF] + I[H.TCF_LEN]]
    if I[H.SHARED] == 1:  # the law's own fields, at its layout's offsets
        oe, ofp, oJ = I[H.LAW_E], I[H.LAW_FP], I[H.LAW_J]
        src = arena
    else:
        src = F[I[H.TASK] : I[H.TASK] + at(_LEND, n)]
        tti = I[I[H.TTI] : I[H.TTI] + I[H.TTI_LEN]]
        twork = F[I[H.TWORK] : I[H.TWORK] + I[H.TWORK_LEN]]
        cpitch = task_signals(tci, tcf, tti, twork, pstate[0], pstate[1], xd, src)
        oe, ofp, oJ = at(_LE, n), at(_LFP, n), at(_LJ, n)
    code = _record(F, I, matrix, k, row, src, oe, ofp, oJ, xd)
    if (k % I[H.POSE_EVERY]) == 0:
        code |= POSE
        _poses(tci, tcf, pstate[0], F[I[H.TWORK] : I[H.TWORK] + I[H.TWORK_LEN]], I, F)
    # the loop's checks: the angle representation's singularity, a non-finite command or state
    uu = 0.0
    tt = 0.0
    for i in range(n):
        uu += u[i] * u[i]
        tt += pstate[0, i] * pstate[0, i]
    if cpitch < PITCH_LIMIT:  # checked first, as the Python loop does
        code |= REPRESENTATION
    elif not ((code & NONFINITE) == 0 and math.isfinite(uu) and math.isfinite(tt)):
        code |= NONFINITE
    if I[H.EXTERNAL] == 1:  # the link force of the next step
        for i in range(n):
            ext[4, i] = pstate[4, i] + ext[0, i]
    return code


@kernel
def _record(F, I, matrix, k, row, src, oe, ofp, oJ, xd):  # noqa: E741  # pragma: no cover
    """Sample k's row of the recorder matrix (and ||e||, p_d, its J_a for sigma_min), e, the
    frame's origin and J_a at ``oe``, ``ofp``, ``oJ`` of ``src``; advances H.K_NEXT. Returns
    SAMPLE (| FLUSH at the batch's end, | NONFINITE when a recorded value is not finite)."""
    n = I[H.NDOF]
    X = I[H.VEC]
    F[X + V_E_NORM] = norm(src[oe : oe + n])
    for a in range(3):
        F[X + V_P_D + a] = src[ofp + a]
    ee = I[H.EE]
    for m in range(I[H.N_EE]):
        F[X + V_P_D + I[ee + 2 * m]] = xd[0, I[ee + 2 * m + 1]]
    F[X + V_ZERO] = 0.0
    # gather[c] >= 0 is an index into F; gather[c] < 0 is -(1 + r n + i), element (r, i) of
    # this sample's x_d block row
    out = matrix[k - I[H.BASE]]
    g0 = I[H.GATHER]
    xb = I[H.XD] + row * 5 * n - 1
    z = 0.0  # sum of v * 0: NaN when any recorded value is not finite
    for c in range(I[H.GATHER_LEN]):
        g = I[g0 + c]
        v = F[g] if g >= 0 else F[xb - g]
        out[c] = v
        z += v * 0.0
    jb = I[H.JB] + (k - I[H.FLUSHED]) * n * n
    for i in range(n * n):
        F[jb + i] = src[oJ + i]
    I[H.K_NEXT] = k + 1
    code = SAMPLE
    if k + 1 - I[H.FLUSHED] >= I[H.BATCH]:
        code |= FLUSH
    if z != 0.0:
        code |= NONFINITE
    return code


@kernel
def _keep_pose(F, I, poses, pose_t, code):  # noqa: E741  # pragma: no cover - compiled
    """A POSE sample's link poses (the kernel's pose buffer) into the recorder's ``poses`` and
    ``pose_t`` while there is room, as the Python side would record them; returns ``code``
    without POSE."""
    if (code & POSE) == 0:
        return code
    m = I[H.N_POSE]
    if m < poses.shape[0]:
        b = I[H.POSE_BUF]
        for j in range(I[H.N_POSE_LINKS]):
            for c in range(7):
                poses[m, j, c] = F[b + 7 * j + c]
        pose_t[m] = ((I[H.K_NEXT] - 1) * I[H.DECIMATION]) * F[DT]  # (LoopRun.sample_time)
        I[H.N_POSE] = m + 1
    return code & ~POSE


def _source_stamps(*modules: Any) -> tuple[tuple[str, float, int], ...]:
    """(file, mtime, size) of each module's source: numba's disk cache checks only the file of
    the function it compiles, so the loop kernel's name carries the files of what it calls."""
    import inspect
    import os

    out = []
    for m in modules:
        try:
            path = inspect.getfile(m)
            st = os.stat(path)
        except (TypeError, OSError):
            continue
        out.append((path, st.st_mtime, st.st_size))
    return tuple(out)


@functools.cache
def loop_body(law_kernel: Any) -> Callable[..., int]:
    """The loop kernel for one law: a copy of :func:`_fused_step` whose global ``law`` is
    ``law_kernel``, compiled (and cached on disk) under a name of its own that carries a hash
    of the law's code and of its module's file, so an edited law, a plugin's too, never runs a
    stale loop body (an edit of rlfj's own kernels makes every cache entry stale:
    :func:`rlfj._accel.jit.kernel_sources_stamp`)."""
    import sys

    py = getattr(law_kernel, "py_func", None)
    if py is None:
        raise TypeError(f"CompiledLaw.kernel must be a numba kernel, not {law_kernel!r}")
    code = py.__code__
    module = sys.modules.get(py.__module__)
    stamps = _source_stamps(module) if module is not None else ()
    digest = hashlib.sha256(
        repr((code.co_code, code.co_consts, code.co_names, py.__module__, stamps)).encode()
    ).hexdigest()[:12]
    return _kernel_copy(_fused_step, f"_fused_step_{py.__name__}_{digest}", law=law_kernel)


def _kernel_copy(template: Callable[..., Any], name: str, **globals_: Any) -> Any:
    """A kernel compiled from ``template``'s code under ``name`` (its own entry in numba's
    cache), with some of its globals bound to ``globals_``."""
    glob = dict(template.__globals__)
    glob.update(globals_)
    fn = types.FunctionType(template.__code__, glob, name, None, None)
    fn.__qualname__ = name
    fn.__module__ = __name__
    fn.__doc__ = template.__doc__
    return kernel(fn)


#: samples the native run makes at most before it returns to Python (which polls the stop
#: flag a signal handler sets: a handler runs only when compiled code has returned; a stop
#: asked for while Python did a sample's rare work ends the run at the next sample)
POLL_SAMPLES = 256

#: the loop kernel a copy of :func:`_native_run` drives (a global of each copy)
fused: Any = None


def _native_run(F, I, matrix, fns, skel, world, dofs, bare, force, pos, vel, poses, pose_t):  # noqa: E741, E501  # pragma: no cover
    """Physics steps, each DART's link step made natively (:func:`rlfj.model.native.link_step`)
    and finished by the loop kernel, until the kernel returns more than a plain sample or
    ``I[H.POLL]`` samples have passed; returns the kernel's last code. A POSE sample's link
    poses go straight into the recorder (:func:`_keep_pose`)."""
    dt = F[DT]
    samples = 0
    while True:
        link_step(fns, skel, world, dofs, bare, force, pos, vel, dt)
        code = _keep_pose(F, I, poses, pose_t, fused(pos, vel, F, I, matrix))
        if code > SAMPLE:
            return code
        if code != 0:
            samples += 1
            if samples >= I[H.POLL]:
                return code


@functools.cache
def native_run(law_kernel: Any) -> Callable[..., int]:
    """The native run of one law's loop kernel (:func:`loop_body`): a copy of
    :func:`_native_run` whose global ``fused`` is that kernel, named after it."""
    body = loop_body(law_kernel)
    name = "_native_run" + body.py_func.__name__.removeprefix("_fused_step")  # type: ignore[attr-defined]
    return _kernel_copy(_native_run, name, fused=body)  # type: ignore[no-any-return]


def compiled_body_for(
    law: CompiledLaw,
) -> Callable[..., int]:
    """The loop kernel of a controller's compiled law (the protocol's one entry point)."""
    if not isinstance(law, CompiledLaw):
        raise TypeError(
            f"compiled_law() must return an rlfj.controllers.base.CompiledLaw, not {type(law)}"
        )
    if "u" not in law.layout:
        raise TypeError("a CompiledLaw's layout needs a field 'u' (the command)")
    return loop_body(law.kernel)


@kernel
def python_law(ci, cf, ti, work, theta, theta_dot, phi, phi_dot, xd, t, arena):  # pragma: no cover
    """Stands for a controller's ``update`` run from Python (the kernel returns :data:`LAW`
    instead of calling it)."""
    return math.inf


#: groups the loop itself feeds (never a controller's diagnostics)
_LOOP_GROUPS = frozenset(
    {*_PLANT_GROUPS, *_DESIRED_GROUPS, *TASK_GROUPS, "u", "e_norm", "p_d", "sigma_min"}
    | {"u_cmd", "tau_dist_link", "tau_dist_motor"}
    | {f"{s}_meas" for s in ("theta", "theta_dot", "phi", "phi_dot")}
)


def python_law_for(controller: Any, layout: Layout, n: int) -> CompiledLaw:
    """A law for a controller without a compiled one: its ``update`` called from Python at
    every control sample, u and its diagnostics copied into an arena with a field per group of
    the record that the loop does not feed."""
    fields = [(g.name, g.width) for g in layout.groups if g.name not in _LOOP_GROUPS]
    arena_layout = ArenaLayout(("u", "v"), *fields)
    return CompiledLaw(
        python_law,
        np.zeros(arena_layout.size(n)),
        arena_layout,
        {name: name for name, _ in fields},
        type(controller).update,
    )


class CompiledBody:
    """The Python side of the compiled body: per physics step DART's calls and one call of the
    loop kernel; per batch the flush, the next x_d and fault blocks, the sample times; at a
    fault's edge, the edge (on the owners of the state)."""

    def __init__(self, run: LoopRun, law: CompiledLaw, arrays: LoopArrays):
        self.run_, self.law, self.arrays = run, law, arrays
        self.fused = compiled_body_for(law)
        self.faults = run.opts.faults if run.opts.faults else None
        self.stamped = 0  # samples whose time is in the recorder's t
        self.hybrid = law.kernel is python_law
        #: what a Python law reads: the kernel's copies of the (measured) state, and x_d
        n, I = run.n, arrays.I  # noqa: E741
        rows = arrays.view(H.BLOB, 4 * n) if I[H.N_MEAS] else arrays.pstate[:4].reshape(-1)
        self.meas = Measurement(*(rows[r * n : (r + 1) * n] for r in range(4)))
        self.ref = Reference(run.desired.derivs)
        self.copies: list[tuple[F64, F64]] | None = None
        self.u_view = law.layout.views(arrays.arena, n)["u"]
        #: whether DART's link step was called natively (at the start of the run)
        self.native_calls = False
        #: DART's link step of the run (asked again at a fault's edge)
        self.stepper: LinkStepper | None = None

    def call_law(self) -> None:
        """The controller's update at the next sample (the hybrid body), its u and diagnostics
        into the arena (the diagnostics' arrays bound at the first sample, as the Python loop
        binds its row)."""
        run, arrays, I = self.run_, self.arrays, self.arrays.I  # noqa: E741
        k = int(I[H.K_NEXT])
        run.desired.derivs[:] = arrays.xd_block[k - int(I[H.XD_START])]
        command = run.controller.update(run.sample_time(k), self.meas, self.ref)
        self.u_view[:] = command.u
        if self.copies is None:
            views = self.law.layout.views(arrays.arena, run.n)
            d = command.diagnostics
            self.copies = [
                (views[g], d[g].reshape(-1))
                for g in self.law.groups
                if g in d and d[g].size == views[g].size
            ]
        for dst, src in self.copies:
            dst[:] = src

    @classmethod
    def for_run(cls, run: LoopRun) -> CompiledBody | None:
        """The compiled body of a run, or None when its controller has no compiled law (or a
        subclass changed the ``update`` the law stands for), its task space no compiled
        kinematics, or its record a group the body cannot feed."""
        controller, plant, opts = run.controller, run.plant, run.opts
        law = controller.compiled_law()
        if not run.task_true.compiled:
            return None
        if law is None:  # the hybrid body: the controller's update from Python
            if run.shared is not None:  # its task signals would have to be copied too
                return None
            law = python_law_for(controller, run.recorder.layout, run.n)
        compiled_body_for(law)  # a clear error for a law that breaks the protocol
        if type(controller).update is not law.mirrors:
            return None
        if run.shared is not None and not law.task_signals:
            return None
        arrays = LoopArrays(
            plant.state,
            law,
            controller.context.task.kernel_args,
            run.task_true.kernel_args,
            run.recorder.layout,
            list(opts.ee_axes),
            opts.pose_links,
            run.n,
            n_steps=run.n_steps,
            decimation=opts.decimation,
            pose_every=opts.pose_every,
            batch_size=opts.batch_size,
            dt=run.dt,
            shared=run.shared is not None,
            faults=opts.faults if opts.faults else None,
            external=plant.external if plant.has_external else None,
        )
        arrays.set_angular(np.asarray(run.task_true.angular, dtype=float))
        arrays.set_gather(run.recorder.layout)
        arrays.I[H.PY_LAW] = int(law.kernel is python_law)
        run.J_block = arrays.J_block  # the flush's sigma_min reads the kernel's J_a
        return cls(run, law, arrays)

    def refill(self, k0: int) -> None:
        """x_d and the faults' blocks of the batch from sample k0."""
        run, arrays = self.run_, self.arrays
        arrays.I[H.XD_START] = k0
        run.fill_xd(k0, arrays.xd_block)
        if self.faults is not None:
            k1 = min(k0 + run.opts.batch_size, run.n_samples)
            ts = (np.arange(k0, k1) * run.opts.decimation) * run.dt
            self.faults.fill(ts.astype(float), arrays.dist_block, arrays.noise_blocks)

    def next_edge(self, k: int) -> None:
        f = self.faults
        edge = -1 if f is None else f.next_edge_sample(k, self.run_.sample_time)
        self.arrays.I[H.NEXT_EDGE] = edge

    def stamp(self, known_finite: bool = False) -> Stop | None:
        """The sample times so far into the recorder, and the flush."""
        run, I = self.run_, self.arrays.I  # noqa: E741
        k = int(I[H.K_NEXT])
        run.recorder.t[self.stamped : k] = (
            np.arange(self.stamped, k) * run.opts.decimation
        ) * run.dt
        self.stamped = k
        run.recorder.n = k
        out = run.flush(k, known_finite)
        I[H.FLUSHED], I[H.BASE] = run.flushed, run.recorder.base
        I[H.N_POSE] = run.recorder.n_pose  # (a flush may drop the poses past a cut)
        return out

    def fire_edge(self, s: LinkStepper) -> LinkStepper:
        """A fault starts or ends at the next sample: fired on the owners of the state (the
        plant's skeleton given the links' state first), which the kernel then takes again;
        DART's step may have changed (link friction, a payload's inertia): asked again."""
        arrays = self.arrays
        s.hand_back()
        arrays.copy_back()
        assert self.faults is not None
        k = int(arrays.I[H.K_NEXT])
        self.faults.fire_edges(self.run_.sample_time(k))
        arrays.copy_in()
        self.next_edge(k + 1)
        self.stepper = self.run_.plant.link_stepper()
        return self.stepper

    def settle_links(self) -> None:
        """DART's links where the loop is, for what reads the plant's skeleton next: the plant's
        skeleton given the state of the copy the loop steps (:meth:`LinkStepper.hand_back`)."""
        if self.stepper is not None:
            self.stepper.hand_back()

    def rare(self, code: int) -> Stop | None:
        """The work of a sample that is more than a plain sample, in Python."""
        run, arrays = self.run_, self.arrays
        rec, I = run.recorder, arrays.I  # noqa: E741
        t = run.sample_time(int(I[H.K_NEXT]) - 1)
        if code & POSE and rec.n_pose < rec.pose_capacity:  # (a sample computed from here)
            rec.poses[rec.n_pose] = arrays.pose_buf  # computed by the kernel
            rec.pose_t[rec.n_pose] = t
            rec.n_pose += 1
            I[H.N_POSE] = rec.n_pose
        if code & (NONFINITE | REPRESENTATION):
            out = self.stamp()  # the flush finds a non-finite value (or a singular J_a) first
            if out is not None:
                return out
            src = self.law.layout if I[H.SHARED] else LOOP_TASK
            base = arrays.arena if I[H.SHARED] else arrays.view(H.TASK, LOOP_TASK.size(run.n))
            v = src.views(base, run.n)
            u = arrays.sources(["u"])["u"]
            u_now = arrays.F[u[1] : u[1] + run.n]
            state = (arrays.pstate[0], v["J"], v["x"], u_now)
            self.settle_links()  # (the representation's check reads the plant's skeleton)
            return run.after_check(t, bool(code & REPRESENTATION), state)
        if run.opts.stop[0]:  # after the sample, before its flush, as the Python loop
            return "interrupted", f"interrupted at t = {t:.6g} s"
        if code & FLUSH:  # every sample so far was finite (else NONFINITE above)
            out = self.stamp(known_finite=True) or run.over_budget(t)
            if out is not None:
                return out
            self.refill(int(I[H.K_NEXT]))
        return None

    def run(self) -> Stop:
        run, arrays = self.run_, self.arrays
        I, F, matrix, fused = arrays.I, arrays.F, run.recorder.matrix, self.fused  # noqa: E741
        pstate, dt, stop = arrays.pstate, run.dt, run.opts.stop
        rec = run.recorder
        poses, pose_t = rec.poses, rec.pose_t  # (the kernel records the link poses)
        I[H.N_POSE] = rec.n_pose
        s = self.stepper = run.plant.link_stepper()
        force = arrays.view(H.EXT, 5 * run.n)[4 * run.n :] if I[H.EXTERNAL] else pstate[4]
        native = native_run(self.law.kernel)
        self.native_calls = s.native is not None
        pos, vel = np.zeros(run.n), np.zeros(run.n)  # the native step's link state
        self.refill(0)
        self.next_edge(0)
        code = fused(pstate[0], pstate[1], F, I, matrix)
        try:
            while True:
                if code > SAMPLE:  # anything but a plain sample: the rare work, in Python
                    if code & DONE:
                        return "completed", ""
                    if code & LAW:
                        self.call_law()
                        code = fused(pstate[0], pstate[1], F, I, matrix)
                        continue
                    if code & EDGE:
                        s = self.fire_edge(s)
                        code = fused(pstate[0], pstate[1], F, I, matrix)
                        continue
                    out = self.rare(code)
                    if out is not None:
                        return out
                elif code and stop[0]:  # polled after control samples
                    t = run.sample_time(int(I[H.K_NEXT]) - 1)
                    return "interrupted", f"interrupted at t = {t:.6g} s"
                nl = s.native
                # (a stop asked for during the rare work: the run ends at the next sample)
                I[H.POLL] = 1 if stop[0] else POLL_SAMPLES
                if nl is not None:  # physics steps up to the next rare sample, in compiled code
                    code = native(
                        F,
                        I,
                        matrix,
                        nl.fns,
                        nl.skeleton,
                        nl.world,
                        nl.dofs,
                        nl.bare,
                        force,
                        pos,
                        vel,
                        poses,
                        pose_t,
                    )
                    rec.n_pose = int(I[H.N_POSE])
                    continue
                # -- one physics step with the command held, DART called through dartpy ----
                s.set_forces(force)
                s.forward_dynamics()  # World::step's work for this skeleton (or World::step)
                s.integrate_velocities(dt)
                s.integrate_positions(dt)
                code = fused(s.positions(), s.velocities(), F, I, matrix)
        finally:
            self.settle_links()
            self.hand_back()

    def hand_back(self) -> None:
        """The state to its owners, the last sample times, and x_d as the Python loop leaves it."""
        run, arrays = self.run_, self.arrays
        I, rec = arrays.I, run.recorder  # noqa: E741
        arrays.copy_back()
        run.plant.steps = int(I[H.STEP])
        k = int(I[H.K_NEXT])
        if self.stamped < k:  # samples since the last flush (a flush may have cut the run short)
            rec.t[self.stamped : k] = (np.arange(self.stamped, k) * run.opts.decimation) * run.dt
            rec.n = k
        last_row = k - 1 - int(I[H.XD_START])
        if 0 <= last_row < run.opts.batch_size:
            run.desired.derivs[:] = arrays.xd_block[last_row]


#: the loop kernel of the paper's controller (compiled on first use)
fused_step = loop_body(cg_update)
