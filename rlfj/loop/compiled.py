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
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from rlfj._accel.arena import ArenaLayout, at
from rlfj._accel.jit import kernel
from rlfj.controllers.base import CompiledLaw, Measurement, Reference
from rlfj.controllers.cg_kernel import CG_ARENA, TWO_PI, cg_update
from rlfj.loop.record import Layout
from rlfj.model.kinematics import PITCH_LIMIT
from rlfj.model.kinematics_kernels import W_P, W_R, WORK_STRIDE, chain_fk, task_eval
from rlfj.model.link_thread import WINDOW as LINK_WINDOW
from rlfj.model.link_thread import LinkPipeline, LinkThread, await_state, finish, post, post_command
from rlfj.model.native import link_step
from rlfj.model.plant import LinkStepper, plant_kernel, plant_kernel_external

if TYPE_CHECKING:
    from rlfj.loop.sim import LoopRun, Stop
    from rlfj.model.faults import FaultSet

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

#: the loop's own task signals (true state), when the law's are not those
LOOP_TASK = ArenaLayout(
    ("x", "v"),
    ("J", "m"),
    ("Jdot", "m"),
    ("x_dot", "v"),
    ("e", "v"),
    ("e_dot", "v"),
    ("frame_pos", 3),
    ("angular", "v"),
)
#: sigma_min's Jacobi state (rlfj.loop.sim.LoopRun's; in F for the kernel, its values after it)
SIGMA_STATE = ArenaLayout(("V", "m"), ("work", "m"), ("norms", "v"))
_SVV, _SVW, _SVN = (SIGMA_STATE.coeffs(a) for a in ("V", "work", "norms"))
_SVEND = SIGMA_STATE.end_coeffs()
_LX, _LJ, _LJD, _LXD = (LOOP_TASK.coeffs(a) for a in ("x", "J", "Jdot", "x_dot"))
_LE, _LED, _LFP, _LANG = (LOOP_TASK.coeffs(a) for a in ("e", "e_dot", "frame_pos", "angular"))
#: the task-signal groups and their fields (in the law's arena or in LOOP_TASK)
TASK_GROUPS = {"x": "x", "x_dot": "x_dot", "e": "e", "e_dot": "e_dot", "p": "frame_pos"}
_PLANT_GROUPS = ("theta", "theta_dot", "phi", "phi_dot", "tau_J", "K")
_DESIRED_GROUPS = ("x_d", "x_d_dot", "x_d_ddot")

# -- the loop's integers (I) and floats (F) ---------------------------------------------------
# I holds the counters the kernel advances and the offsets of the regions of I and F.
K_NEXT = 0  # index of the next control sample
STEP = 1  # physics steps done
N_STEPS = 2
DECIMATION = 3
POSE_EVERY = 4
FLUSHED = 5  # samples handed to the sinks (Python updates it at each flush)
BASE = 6  # absolute sample index of the recorder matrix's first row (live block)
XD_START = 7  # sample index of the x_d block's first row
BATCH = 8
N_EE = 9
FIRST = 10  # 1: compute the next sample without a physics step before it (start, after edges)
CI, TI, GATHER, EE = 11, 12, 13, 14  # offsets in I
CI_LEN, TI_LEN, GATHER_LEN = 15, 16, 17
CF, WORK, VEC, XD, JB = 18, 19, 20, 21, 22  # offsets in F
CF_LEN, WORK_LEN, VEC_LEN = 23, 24, 25
POSE_LINKS, N_POSE_LINKS, POSE_BUF = 26, 27, 28  # offsets in I, count, offset in F
NDOF, PSTATE, ARENA, ARENA_LEN = 29, 30, 31, 32  # n; offsets in F of the plant state, arena
U_LAW = 33  # offset of the law's u in its arena
SHARED = 34  # 1: the law's arena holds the task signals; 0: the loop computes them (TASK)
TASK, TCI, TTI, TCF, TWORK = 35, 36, 37, 38, 39  # true kinematics: offsets in F, I, I, F, F
TCI_LEN, TTI_LEN, TCF_LEN, TWORK_LEN = 40, 41, 42, 43
NEXT_EDGE = 44  # sample index of the next fault start or end (Python fires it)
EXTERNAL = 45  # 1: the plant steps with the fault terms (EXT)
EXT, BLOB, DIST = 46, 47, 48  # offsets in F: plant fault terms, the faults' state, disturbances
N_DIST, N_MEAS, N_CMD = 49, 50, 51  # disturbance flag, measurement ops, command ops
OPS, NOISE = 52, 53  # offset in I of the fault ops, in F of the noise blocks
PY_LAW = 54  # 1: the law is the controller's update, called from Python (code LAW)
PHASE = 55  # 1: resume a sample after Python ran the law
# DART's link step on a thread of its own (rlfj.model.link_thread): 1 while the loop posts it;
# the word of the step posted and not yet finished (0: none); the hand-over's address; the
# last word posted; steps the loop took back and posts, in the current window
OVERLAP, IN_FLIGHT, SYNC, WORD, TAKEN, POSTS = 56, 57, 58, 59, 60, 61
SIGMA_HERE = 62  # 1: sigma_min(J_a) of each sample computed by the kernel (while DART steps)
SV = 63  # offset in F of sigma_min's Jacobi state (SIGMA_STATE), then its values (batch + 1)
PIPELINE = 64  # 1 while the pipelined link thread steps the plant (0: the loop takes it back)
N_POSE = 65  # link poses recorded so far (the recorder's n_pose while the kernel runs)
POLL = 66  # samples a native run makes at most before it returns to Python
HEADER = 67

#: bits of the code the loop kernel returns
SAMPLE, POSE, FLUSH, NONFINITE, REPRESENTATION, DONE, EDGE, LAW = 1, 2, 4, 8, 16, 32, 64, 128

#: fault ops (rows of OP_WIDTH ints in I): kind, signal, first joint, joints, state offset in
#: the faults' blob, active-flag offset in the blob, aux (delay: N; noise: block offset)
OP_WIDTH = 7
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
        for key, a in zip((CI, TI, TCI, TTI, EE, POSE_LINKS, OPS), ints, strict=True):
            I[key] = o
            I[o : o + a.size] = a
            o += a.size
        I[GATHER] = o
        I[CI_LEN], I[TI_LEN], I[TCI_LEN], I[TTI_LEN] = ci.size, ti.size, tci.size, tti.size
        I[N_STEPS], I[DECIMATION] = n_steps, decimation
        I[POSE_EVERY], I[BATCH] = pose_every, batch_size
        I[N_EE] = len(ee_arr) // 2
        I[N_POSE_LINKS] = links.size
        I[FIRST] = 1
        I[NDOF], I[ARENA_LEN], I[U_LAW] = n, law.arena.size, law.layout.offset("u", n)
        I[SHARED] = int(shared)
        I[NEXT_EDGE] = -1
        I[POLL] = POLL_SAMPLES
        arrays = {
            PSTATE: plant_state.size,
            ARENA: law.arena.size,
            CF: cf.size,
            WORK: work.size,
            TCF: tcf.size,
            TWORK: twork.size,
            TASK: LOOP_TASK.size(n),
            VEC: 5,
            XD: batch_size * 5 * n,
            JB: (batch_size + 1) * n * n,
            SV: SIGMA_STATE.size(n) + batch_size + 1,
            POSE_BUF: links.size * 7,
            EXT: 5 * n,
            BLOB: 0 if prog is None else prog.blob.size,
            DIST: 0 if prog is None else batch_size * 2 * n,
            NOISE: 0 if prog is None else prog.noise_size,
        }
        F = np.zeros(1 + sum(arrays.values()))
        F[0] = dt
        o = 1
        for key, size in arrays.items():
            I[key] = o
            o += size
        self.I, self.F = I, F
        for key, fa in ((CF, cf), (WORK, work), (TCF, tcf), (TWORK, twork)):
            F[I[key] : I[key] + fa.size] = fa
        I[CF_LEN], I[WORK_LEN], I[VEC_LEN] = cf.size, work.size, 5
        I[TCF_LEN], I[TWORK_LEN] = tcf.size, twork.size
        # the state the kernel keeps, and its owners (copy_in / copy_back)
        self.pstate = self.view(PSTATE, plant_state.size).reshape(plant_state.shape)
        self.arena = self.view(ARENA, law.arena.size)
        self._pairs: list[tuple[F64, F64]] = [(plant_state, self.pstate), (law.arena, self.arena)]
        if external is not None:
            I[EXTERNAL] = 1
            self._pairs.append((external, self.view(EXT, 5 * n).reshape(5, n)))
        self.program = prog
        if prog is not None:
            self._pairs.append((prog.blob, self.view(BLOB, prog.blob.size)))
            I[N_DIST], I[N_MEAS], I[N_CMD] = prog.n_dist, prog.n_meas, prog.n_cmd
            self.dist_block = self.view(DIST, batch_size * 2 * n).reshape(batch_size, 2, n)
            self.noise_blocks = [
                self.view(NOISE, size, start).reshape(batch_size, -1)
                for start, size in prog.noise_slots
            ]
        self.copy_in()
        self.xd_block = self.view(XD, batch_size * 5 * n).reshape(batch_size, 5, n)
        self.J_block = self.view(JB, (batch_size + 1) * n * n).reshape(batch_size + 1, n, n)
        #: sigma_min's Jacobi state and values (rlfj.loop.sim.LoopRun's, kept here for the kernel)
        self.sigma_state = SIGMA_STATE.views(self.view(SV, SIGMA_STATE.size(n)), n)
        self.sigma_out = self.view(SV, batch_size + 1, SIGMA_STATE.size(n))
        #: the link poses of the last POSE sample, rows (x, y, z, qx, qy, qz, qw)
        self.pose_buf = self.view(POSE_BUF, links.size * 7).reshape(links.size, 7)
        self.n, self.law = n, law

    def set_angular(self, angular: F64) -> None:
        """Which task coordinates are angles (their errors wrap), for the loop's task signals."""
        task = self.view(TASK, LOOP_TASK.size(self.n))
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
            out[g] = ("F", int(I[PSTATE]) + r * n, n)
        for r, g in enumerate(_DESIRED_GROUPS):
            out[g] = ("xd", r * n, n)

        def field(layout: ArenaLayout, base: int, ref: str | tuple[str, int]) -> tuple:
            name, elem = (ref, None) if isinstance(ref, str) else ref
            o = base + layout.offset(name, n)
            w = layout.width(name, n)
            return ("F", o, w) if elem is None else ("F", o + elem, 1)

        arena0 = int(I[ARENA])
        for g, ref in law.groups.items():
            out[g] = field(law.layout, arena0, ref)
        out["u"] = field(law.layout, arena0, "u")
        for g, ref in TASK_GROUPS.items():
            if I[SHARED]:
                out[g] = field(law.layout, arena0, ref)
            else:
                out[g] = field(LOOP_TASK, int(I[TASK]), ref)
        vec = int(I[VEC])
        out["e_norm"], out["p_d"], out["sigma_min"] = (
            ("F", vec, 1),
            ("F", vec + 1, 3),
            ("F", vec + 4, 1),
        )
        if self.program is not None:
            blob = int(I[BLOB])
            for g, (start, w) in self.program.groups.items():
                if g == "u_cmd":
                    out[g] = field(law.layout, arena0, "u")
                elif g in ("tau_dist_link", "tau_dist_motor"):
                    out[g] = ("F", int(I[EXT]) + (0 if g.endswith("link") else n), n)
                elif g not in ("K", "u"):
                    out[g] = ("F", blob + start, w)
            if self.program.n_cmd:
                out["u"] = ("F", blob + self.program.groups["u"][0], n)
        return {g: out[g] for g in names if g in out}

    def set_gather(self, layout: Layout) -> None:
        """The gather map of the recorder's columns: each group from its source, zeros for a
        group nobody feeds (as the Python loop records it)."""
        src = self.sources([g.name for g in layout.groups])
        zero = int(self.I[VEC]) + 4
        idx: list[int] = []
        for g in layout.groups:
            region, start, w = src.get(g.name, ("F", zero, 0))
            if w != g.width:
                idx.extend([zero] * g.width)
            elif region == "xd":
                idx.extend(-(1 + start + c) for c in range(w))
            else:
                idx.extend(range(start, start + w))
        g0 = int(self.I[GATHER])
        self.I[g0 : g0 + len(idx)] = idx
        self.I[GATHER_LEN] = len(idx)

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
def norm(v):  # pragma: no cover - compiled
    """Euclidean norm, summed in order (both loop bodies record ||e|| with this)."""
    s = 0.0
    for i in range(v.shape[0]):
        s += v[i] * v[i]
    return math.sqrt(s)


#: a Jacobi sweep whose largest coupling (cos^2 of the angle between two columns) was below
#: this is the last: the columns' norms are then exact to it, below rounding
_JACOBI_LAST2 = 1e-16
#: a pair coupled less than this (cos^2) is left alone (rotating it would change the norms by
#: that fraction)
_JACOBI_SKIP2 = 1e-20
#: below this |tan 2 angle| a rotation is computed to first order in the angle (its error,
#: the angle's cube, ~1e-12 of it, is corrected by the next sweep)
_SMALL_ANGLE = 1e-4
#: samples between re-orthonormalizations of the carried singular vectors
_REORTHO_EVERY = 8


@kernel
def sigma_min_stack(J, V, A, nrm, out, k0):  # pragma: no cover - compiled
    """Smallest singular value of each (n, n) matrix of the stack ``J`` into ``out`` (NaN for
    a matrix with a non-finite entry), by one-sided Jacobi (Hestenes): the columns of
    A = J V are made orthogonal by plane rotations, which are accumulated into V; the
    singular values are then the columns' norms. ``V`` (n x n, row p the p-th right singular
    vector) carries the vectors from one matrix to the next: J_a changes little between
    control samples, so A starts nearly orthogonal and two sweeps finish it. ``A`` is n x n
    work (row p the p-th column of J V). Jacobi's singular values are accurate to a few units
    in the last place, small ones included (Demmel & Veselic 1992). ``nrm`` (n) is work.
    ``k0`` is the first matrix's index in its batch: V is orthonormalized again at every
    :data:`_REORTHO_EVERY`-th index, so a batch taken in pieces gives the values it gives
    whole."""
    m = J.shape[0]
    n = J.shape[1]
    for k in range(m):
        finite = True
        for i in range(n):
            for j in range(n):
                if not math.isfinite(J[k, i, j]):
                    finite = False
        if not finite:
            out[k] = math.nan
            continue
        if (k0 + k) % _REORTHO_EVERY == 0:
            _orthonormalize(V)
        for p in range(n):
            for i in range(n):
                s = 0.0
                for c in range(n):
                    s += J[k, i, c] * V[p, c]
                A[p, i] = s
        for p in range(n):  # the columns' squared norms, kept up to date by the rotations
            s = 0.0
            for i in range(n):
                s += A[p, i] * A[p, i]
            nrm[p] = s
        for _sweep in range(60):
            largest = 0.0
            for p in range(n - 1):
                for q in range(p + 1, n):
                    gamma = 0.0
                    for i in range(n):
                        gamma += A[p, i] * A[q, i]
                    alpha = nrm[p]
                    beta = nrm[q]
                    g2 = gamma * gamma
                    ab = alpha * beta
                    if ab > 0.0 and g2 > largest * ab:
                        largest = g2 / ab
                    if not g2 > _JACOBI_SKIP2 * ab:  # changes the norms by that: nothing
                        continue
                    gap = beta - alpha
                    if abs(gamma) < _SMALL_ANGLE * abs(gap):
                        # tan of the angle to first order (exact to its cube), cos to second
                        t = gamma / gap
                        cs = 1.0 - 0.5 * t * t
                    else:
                        zeta = gap / (2.0 * gamma)
                        t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                        cs = 1.0 / math.sqrt(1.0 + t * t)
                    sn = cs * t
                    for i in range(n):
                        a = A[p, i]
                        b = A[q, i]
                        A[p, i] = cs * a - sn * b
                        A[q, i] = sn * a + cs * b
                    for i in range(n):
                        a = V[p, i]
                        b = V[q, i]
                        V[p, i] = cs * a - sn * b
                        V[q, i] = sn * a + cs * b
                    nrm[p] = alpha - t * gamma
                    nrm[q] = beta + t * gamma
            if not largest > _JACOBI_LAST2:  # (NaN: nothing more to do either)
                break
        smin = math.inf
        for p in range(n):  # the norms afresh (the updates above drift by rounding)
            s = 0.0
            for i in range(n):
                s += A[p, i] * A[p, i]
            if s < smin:
                smin = s
        out[k] = math.sqrt(smin)


@kernel
def _orthonormalize(V):  # pragma: no cover - compiled
    """V's rows made orthonormal again (modified Gram-Schmidt, twice), against the drift of
    accumulated rotations; the identity if that fails (V was not of full rank)."""
    n = V.shape[0]
    ok = True
    for _rep in range(2):
        for j in range(n):
            for c in range(j):
                d = 0.0
                for i in range(n):
                    d += V[c, i] * V[j, i]
                for i in range(n):
                    V[j, i] -= d * V[c, i]
            s = 0.0
            for i in range(n):
                s += V[j, i] * V[j, i]
            if not (s > 1e-12):
                ok = False
                break
            s = math.sqrt(s)
            for i in range(n):
                V[j, i] /= s
        if not ok:
            break
    if not ok:
        for i in range(n):
            for j in range(n):
                V[i, j] = 1.0 if i == j else 0.0


@kernel
def task_signals(ci, cf, ti, work, theta, theta_dot, xd, a):  # pragma: no cover - compiled
    """The true task signals into ``a`` (:data:`LOOP_TASK`): x, J_a and the task frame's origin
    by the compiled kinematics, x_dot = J_a theta_dot, e = x_d - x (angles wrapped to
    (-pi, pi]) and e_dot = x_d_dot - x_dot. Both loop bodies record these when the controller's
    own are not the truth. Returns task_eval's |cos pitch|."""
    n = theta.shape[0]
    nn = n * n
    ox, oJ, oJd, oxd = at(_LX, n), at(_LJ, n), at(_LJD, n), at(_LXD, n)
    oe, oed, ofp, oang = at(_LE, n), at(_LED, n), at(_LFP, n), at(_LANG, n)
    c = task_eval(
        ci, cf, ti, work, theta, theta_dot, n < 0,  # False, not a literal (see cg_update)
        a[ox : ox + n],
        a[oJ : oJ + nn].reshape((n, n)),
        a[oJd : oJd + nn].reshape((n, n)),
        a[ofp : ofp + 3],
    )  # fmt: skip
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += a[oJ + i * n + j] * theta_dot[j]
        a[oxd + i] = acc
        ei = xd[0, i] - a[ox + i]
        if a[oang + i] != 0.0:
            ei = math.pi - ((math.pi - ei) % TWO_PI)
        a[oe + i] = ei
        a[oed + i] = xd[1, i] - acc
    return c


@kernel
def _poses(ci, cf, q, work, I, F):  # noqa: E741  # pragma: no cover - compiled
    """World poses of the pose links at q into F's pose buffer: the chain's forward kinematics
    of every body, each rotation as a unit quaternion (x, y, z, w), w >= 0, by the same
    branches as :func:`rlfj.model.robot._quat_xyzw`."""
    chain_fk(ci, cf, q, q, q.size < 0, ci[0], work)  # False, not a literal (see cg_update)
    out = I[POSE_BUF]
    for m in range(I[N_POSE_LINKS]):
        o = WORK_STRIDE * I[I[POSE_LINKS] + m]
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
    n = I[NDOF]
    blob = I[BLOB]
    for r in range(4):
        for i in range(n):
            F[blob + r * n + i] = pstate[r, i]
    for m in range(I[N_MEAS]):
        op = I[OPS] + OP_WIDTH * m
        if F[blob + I[op + 5]] == 0.0:  # not active
            continue
        kind, j0, cnt, st = I[op], I[op + 2], I[op + 3], blob + I[op + 4]
        y = blob + I[op + 1] * n + j0
        if kind == OP_BIAS:
            for i in range(cnt):
                F[y + i] += F[st]
        elif kind == OP_NOISE:
            nb = I[NOISE] + I[op + 6] + row * cnt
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
    n = I[NDOF]
    blob = I[BLOB]
    for i in range(n):
        F[ua + i] = u[i]
    for m in range(I[N_MEAS], I[N_MEAS] + I[N_CMD]):
        op = I[OPS] + OP_WIDTH * m
        active = F[blob + I[op + 5]] != 0.0
        st = blob + I[op + 4]
        if I[op] == OP_SATURATION:
            if active:
                max_abs, max_step = F[st], F[st + 1]
                for i in range(I[op + 2], I[op + 2] + I[op + 3]):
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
            N = I[op + 6]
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
    at a control sample, compute and record that sample. With ``I[FIRST]`` it only computes the
    next sample. Returns a :data:`SAMPLE` | :data:`POSE` | ... bit set."""
    n = I[NDOF]
    pstate = F[I[PSTATE] : I[PSTATE] + 8 * n].reshape((8, n))
    arena = F[I[ARENA] : I[ARENA] + I[ARENA_LEN]]
    ext = F[I[EXT] : I[EXT] + 5 * n].reshape((5, n))
    ou = I[U_LAW]
    ua = I[BLOB] + 4 * n  # the applied torque, after the command faults
    u = arena[ou : ou + n] if I[N_CMD] == 0 else F[ua : ua + n]
    resume = I[PHASE] == 1  # Python has just run the law of this sample
    if resume:
        I[PHASE] = 0
    elif I[FIRST] == 1:
        I[FIRST] = 0
    else:  # the command held over this step: u of the previous sample
        if I[EXTERNAL] == 1:
            plant_kernel_external(pos, vel, u, pstate, ext, F[0])
        else:
            plant_kernel(pos, vel, u, pstate, F[0])
        step = I[STEP] + 1
        I[STEP] = step
        if step >= I[N_STEPS]:
            return DONE
        if step % I[DECIMATION] != 0:
            return 0
    k = I[K_NEXT]
    if k == I[NEXT_EDGE] and not resume:  # a fault starts or ends here: Python fires it first
        I[FIRST] = 1
        return EDGE
    row = k - I[XD_START]
    xd = F[I[XD] : I[XD] + I[BATCH] * 5 * n].reshape((I[BATCH], 5, n))[row]
    t = (k * I[DECIMATION]) * F[0]
    cpitch = math.inf
    if not resume:
        if I[N_DIST] != 0:  # the disturbance torques of this sample, held over its period
            d = I[DIST] + row * 2 * n
            for i in range(n):
                ext[0, i] = F[d + i]
                ext[1, i] = F[d + n + i]
        mp = pstate
        if I[N_MEAS] != 0:
            measure(F, I, pstate, row)
            mp = F[I[BLOB] : I[BLOB] + 4 * n].reshape((4, n))
        if I[PY_LAW] == 1:  # the controller's update, in Python, then this call again
            I[PHASE] = 1
            return LAW
        if I[OVERLAP] == 1:  # the next link step, made on DART's thread while this sample is
            if I[EXTERNAL] == 1:  # its force (as below; final now)
                for i in range(n):
                    ext[4, i] = pstate[4, i] + ext[0, i]
            w = I[WORD] + 2
            I[WORD] = w
            I[IN_FLIGHT] = w
            post(I[SYNC], w)
        ci = I[I[CI] : I[CI] + I[CI_LEN]]
        ti = I[I[TI] : I[TI] + I[TI_LEN]]
        cf = F[I[CF] : I[CF] + I[CF_LEN]]
        work = F[I[WORK] : I[WORK] + I[WORK_LEN]]
        cpitch = law(ci, cf, ti, work, mp[0], mp[1], mp[2], mp[3], xd, t, arena)
    if I[N_CMD] != 0:
        filter_command(F, I, arena[ou : ou + n], ua)
    tci = I[I[TCI] : I[TCI] + I[TCI_LEN]]
    tcf = F[I[TCF] : I[TCF] + I[TCF_LEN]]
    if I[SHARED] == 1:
        oe, ofp, oJ = at(_CG_E, n), at(_CG_FP, n), at(_CG_J, n)  # the law's fields
        src = arena
    else:
        src = F[I[TASK] : I[TASK] + at(_LEND, n)]
        tti = I[I[TTI] : I[TTI] + I[TTI_LEN]]
        twork = F[I[TWORK] : I[TWORK] + I[TWORK_LEN]]
        cpitch = task_signals(tci, tcf, tti, twork, pstate[0], pstate[1], xd, src)
        oe, ofp, oJ = at(_LE, n), at(_LFP, n), at(_LJ, n)
    code = _record(F, I, matrix, k, row, src, oe, ofp, oJ, xd)
    if I[SIGMA_HERE] == 1:
        _sigma_row(F, I, n, k - I[FLUSHED])
    if (k % I[POSE_EVERY]) == 0:
        code |= POSE
        _poses(tci, tcf, pstate[0], F[I[TWORK] : I[TWORK] + I[TWORK_LEN]], I, F)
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
    if I[EXTERNAL] == 1:  # the link force of the next step
        for i in range(n):
            ext[4, i] = pstate[4, i] + ext[0, i]
    return code


@kernel
def _record(F, I, matrix, k, row, src, oe, ofp, oJ, xd):  # noqa: E741  # pragma: no cover
    """Sample k's row of the recorder matrix (and ||e||, p_d, its J_a for sigma_min), e, the
    frame's origin and J_a at ``oe``, ``ofp``, ``oJ`` of ``src``; advances K_NEXT. Returns
    SAMPLE (| FLUSH at the batch's end, | NONFINITE when a recorded value is not finite)."""
    n = I[NDOF]
    X = I[VEC]
    F[X] = norm(src[oe : oe + n])
    for a in range(3):
        F[X + 1 + a] = src[ofp + a]
    ee = I[EE]
    for m in range(I[N_EE]):
        F[X + 1 + I[ee + 2 * m]] = xd[0, I[ee + 2 * m + 1]]
    F[X + 4] = 0.0
    # gather[c] >= 0 is an index into F; gather[c] < 0 is -(1 + r n + i), element (r, i) of
    # this sample's x_d block row
    out = matrix[k - I[BASE]]
    g0 = I[GATHER]
    xb = I[XD] + row * 5 * n - 1
    z = 0.0  # sum of v * 0: NaN when any recorded value is not finite
    for c in range(I[GATHER_LEN]):
        g = I[g0 + c]
        v = F[g] if g >= 0 else F[xb - g]
        out[c] = v
        z += v * 0.0
    jb = I[JB] + (k - I[FLUSHED]) * n * n
    for i in range(n * n):
        F[jb + i] = src[oJ + i]
    I[K_NEXT] = k + 1
    code = SAMPLE
    if k + 1 - I[FLUSHED] >= I[BATCH]:
        code |= FLUSH
    if z != 0.0:
        code |= NONFINITE
    return code


@kernel
def _sigma_row(F, I, n, r):  # noqa: E741  # pragma: no cover - compiled
    """sigma_min of row r of the J_a block, as the flush computes it (the same Jacobi state)."""
    nn = n * n
    jb = I[JB] + r * nn
    V, W, N = I[SV] + at(_SVV, n), I[SV] + at(_SVW, n), I[SV] + at(_SVN, n)
    out = I[SV] + at(_SVEND, n) + r
    sigma_min_stack(
        F[jb : jb + nn].reshape((1, n, n)),
        F[V : V + nn].reshape((n, n)),
        F[W : W + nn].reshape((n, n)),
        F[N : N + n],
        F[out : out + 1],
        r,
    )


@kernel
def _keep_pose(F, I, poses, pose_t, code):  # noqa: E741  # pragma: no cover - compiled
    """A POSE sample's link poses (the kernel's pose buffer) into the recorder's ``poses`` and
    ``pose_t`` while there is room, as the Python side would record them; returns ``code``
    without POSE."""
    if (code & POSE) == 0:
        return code
    m = I[N_POSE]
    if m < poses.shape[0]:
        b = I[POSE_BUF]
        for j in range(I[N_POSE_LINKS]):
            for c in range(7):
                poses[m, j, c] = F[b + 7 * j + c]
        pose_t[m] = ((I[K_NEXT] - 1) * I[DECIMATION]) * F[0]  # (LoopRun.sample_time)
        I[N_POSE] = m + 1
    return code & ~POSE


_CG_E, _CG_FP, _CG_J = (CG_ARENA.coeffs(a) for a in ("e", "frame_pos", "J"))
_LEND = LOOP_TASK.end_coeffs()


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


#: rows of J_a handed to the sigma_min thread at a time (sim.SigmaAhead)
SIGMA_ROWS = 192

#: samples the native run makes at most before it returns to Python (which polls the stop
#: flag a signal handler sets: a handler runs only when compiled code has returned; a stop
#: asked for while Python did a sample's rare work ends the run at the next sample)
POLL_SAMPLES = 256

#: times a run starts DART's link thread again after it fell behind, and the samples between
LINK_RETRIES, LINK_RETRY_SAMPLES = 3, 4096

#: whether the link thread steps the rotors too, for a plant without fault terms
#: (:class:`rlfj.model.link_thread.LinkPipeline`); else the loop posts it each link step
PIPELINED = True

#: the loop kernel a copy of :func:`_native_run` drives (a global of each copy)
fused: Any = None


def _native_run(F, I, matrix, fns, skel, world, dofs, bare, force, pos, vel, kept, poses, pose_t):  # noqa: E741, E501  # pragma: no cover
    """Physics steps, each DART's link step made natively (:func:`rlfj.model.native.link_step`)
    and finished by the loop kernel, until the kernel returns more than a plain sample or
    :data:`POLL_SAMPLES` samples have passed; returns the kernel's last code. A step the
    kernel posted to DART's thread (``I[IN_FLIGHT]``) is finished instead
    (:func:`rlfj.model.link_thread.finish`); a window in which the loop took back more than
    half of them ends the posting (``I[OVERLAP]`` 0)."""
    dt = F[0]
    samples = 0
    while True:
        w = I[IN_FLIGHT]
        if w == 0:
            link_step(fns, skel, world, dofs, bare, force, pos, vel, dt)
        else:
            I[IN_FLIGHT] = 0
            I[TAKEN] += finish(I[SYNC], w, fns, skel, world, dofs, bare, force, pos, vel, dt, kept)
            I[POSTS] += 1
            if I[POSTS] >= LINK_WINDOW:
                if 2 * I[TAKEN] > I[POSTS]:
                    I[OVERLAP] = 0
                I[POSTS] = 0
                I[TAKEN] = 0
        code = _keep_pose(F, I, poses, pose_t, fused(pos, vel, F, I, matrix))
        if code > SAMPLE:
            return code
        if code != 0:
            samples += 1
            if samples >= I[POLL]:
                return code


def _native_run_pipelined(F, I, matrix, sync, snap, held, ubuf, pos, vel, poses, pose_t):  # noqa: E741, E501  # pragma: no cover
    """The control samples of a run whose plant the pipelined link thread steps
    (:class:`rlfj.model.link_thread.LinkPipeline`): per sample its state taken from the
    thread (the force DART holds there into ``held``), the sample computed by the loop kernel
    and its command posted, until the kernel returns more than a plain sample (a sample that
    stops the run or a fault's edge: before its command is posted) or :data:`POLL_SAMPLES`
    samples have passed. The kernel's sigma_min of the sample is computed after its command
    is posted, while the thread makes the next link step. A POSE sample's link poses go
    straight into the recorder (:func:`_keep_pose`). A state that does not come ends the
    pipeline (``I[PIPELINE]`` 0, returns 0): the loop makes the steps from its last sample
    on."""
    n = I[NDOF]
    p0 = I[PSTATE]
    ou, ua = I[ARENA] + I[U_LAW], I[BLOB] + 4 * n
    samples = 0
    while True:
        k = I[K_NEXT]
        step = min(k * I[DECIMATION], I[N_STEPS])
        if not await_state(sync, step, I[DECIMATION]):
            I[PIPELINE] = 0
            return 0
        for r in range(5):
            for i in range(n):
                F[p0 + r * n + i] = snap[r, i]
        for i in range(n):
            held[i] = snap[5, i]
        I[STEP] = step
        if step >= I[N_STEPS]:
            return DONE
        I[FIRST] = 1  # (the kernel computes the sample, its step made)
        sigma = I[SIGMA_HERE]  # (sigma_min after the command is posted: off the thread's wait)
        I[SIGMA_HERE] = 0
        code = fused(pos, vel, F, I, matrix)
        I[SIGMA_HERE] = sigma
        if code & EDGE:  # (before the sample)
            return code
        if not code & (NONFINITE | REPRESENTATION):
            o = ou if I[N_CMD] == 0 else ua
            post_command(sync, ubuf, F[o : o + n], k)
        if sigma == 1:
            _sigma_row(F, I, n, k - I[FLUSHED])
        code = _keep_pose(F, I, poses, pose_t, code)
        if code > SAMPLE:
            return code
        samples += 1
        if samples >= I[POLL]:
            return code


@functools.cache
def native_run_pipelined(law_kernel: Any) -> Callable[..., int]:
    """:func:`_native_run_pipelined` for one law's loop kernel (as :func:`native_run`)."""
    body = loop_body(law_kernel)
    name = "_native_run_pipelined" + body.py_func.__name__.removeprefix("_fused_step")  # type: ignore[attr-defined]
    return _kernel_copy(_native_run_pipelined, name, fused=body)  # type: ignore[no-any-return]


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
        rows = arrays.view(BLOB, 4 * n) if I[N_MEAS] else arrays.pstate[:4].reshape(-1)
        self.meas = Measurement(*(rows[r * n : (r + 1) * n] for r in range(4)))
        self.ref = Reference(run.desired.derivs)
        self.copies: list[tuple[F64, F64]] | None = None
        self.u_view = law.layout.views(arrays.arena, n)["u"]
        #: whether DART's link step was called natively (at the start of the run)
        self.native_calls = False
        #: DART's link step of the run (asked again at a fault's edge)
        self.stepper: LinkStepper | None = None
        #: DART's thread while the link steps are made on it (:meth:`overlap`)
        self.link: LinkThread | LinkPipeline | None = None
        self.link_steps = 0  # link steps DART's thread made
        self.link_posts = 0  # link steps posted to it (made by it, or taken back by the loop)
        self.link_starts = 0  # times a link thread was started
        self.link_refusals = 0  # link threads ended at once: the probe found no second core
        self._retries, self._retry_at = 0, 0  # (after the thread fell behind)
        self._no_second_core = False  # (then no link thread is started again in this run)
        self._ask_overlap = run.opts.link_thread is not None and not self.hybrid

    def call_law(self) -> None:
        """The controller's update at the next sample (the hybrid body), its u and diagnostics
        into the arena (the diagnostics' arrays bound at the first sample, as the Python loop
        binds its row)."""
        run, arrays, I = self.run_, self.arrays, self.arrays.I  # noqa: E741
        k = int(I[K_NEXT])
        run.desired.derivs[:] = arrays.xd_block[k - int(I[XD_START])]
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
        arrays.I[PY_LAW] = int(law.kernel is python_law)
        run.J_block = arrays.J_block  # the flush's sigma_min reads the kernel's J_a
        st = arrays.sigma_state
        run.share_sigma_state(st["V"], st["work"], st["norms"], arrays.sigma_out)
        return cls(run, law, arrays)

    def refill(self, k0: int) -> None:
        """x_d and the faults' blocks of the batch from sample k0."""
        run, arrays = self.run_, self.arrays
        arrays.I[XD_START] = k0
        run.fill_xd(k0, arrays.xd_block)
        if self.faults is not None:
            k1 = min(k0 + run.opts.batch_size, run.n_samples)
            ts = (np.arange(k0, k1) * run.opts.decimation) * run.dt
            self.faults.fill(ts.astype(float), arrays.dist_block, arrays.noise_blocks)

    def next_edge(self, k: int) -> None:
        f = self.faults
        self.arrays.I[NEXT_EDGE] = -1 if f is None else f.next_edge_sample(k, self.run_.sample_time)

    def stamp(self, known_finite: bool = False) -> Stop | None:
        """The sample times so far into the recorder, and the flush."""
        run, I = self.run_, self.arrays.I  # noqa: E741
        k = int(I[K_NEXT])
        run.recorder.t[self.stamped : k] = (
            np.arange(self.stamped, k) * run.opts.decimation
        ) * run.dt
        self.stamped = k
        run.recorder.n = k
        self.sigma_done()
        out = run.flush(k, known_finite)
        I[FLUSHED], I[BASE] = run.flushed, run.recorder.base
        I[N_POSE] = run.recorder.n_pose  # (a flush may drop the poses past a cut)
        return out

    def fire_edge(self, s: LinkStepper) -> LinkStepper:
        """A fault starts or ends at the next sample: fired on the owners of the state (the
        plant's skeleton given the links' state first), which the kernel then takes again;
        DART's step may have changed (link friction, a payload's inertia): asked again."""
        arrays = self.arrays
        s.hand_back()
        arrays.copy_back()
        assert self.faults is not None
        k = int(arrays.I[K_NEXT])
        self.faults.fire_edges(self.run_.sample_time(k))
        arrays.copy_in()
        self.next_edge(k + 1)
        self.stepper = self.run_.plant.link_stepper()
        return self.stepper

    def settle_links(self) -> None:
        """DART's links where the loop is, for what reads the plant's skeleton next: a step made
        ahead on the link thread undone (the thread ended), and the plant's skeleton given the
        state of the copy the loop steps (:meth:`LinkStepper.hand_back`)."""
        I = self.arrays.I  # noqa: E741
        if self.link is not None:
            pstate = self.arrays.pstate
            self.link.settle(int(I[IN_FLIGHT]), pstate[0], pstate[1])
            I[IN_FLIGHT] = 0
            self.end_overlap()
        if self.stepper is not None:
            self.stepper.hand_back()

    def rare(self, code: int) -> Stop | None:
        """The work of a sample that is more than a plain sample, in Python."""
        run, arrays = self.run_, self.arrays
        rec, I = run.recorder, arrays.I  # noqa: E741
        t = run.sample_time(int(I[K_NEXT]) - 1)
        if code & POSE and rec.n_pose < rec.pose_capacity:  # (a sample computed from here)
            rec.poses[rec.n_pose] = arrays.pose_buf  # computed by the kernel
            rec.pose_t[rec.n_pose] = t
            rec.n_pose += 1
            I[N_POSE] = rec.n_pose
        if code & (NONFINITE | REPRESENTATION):
            out = self.stamp()  # the flush finds a non-finite value (or a singular J_a) first
            if out is not None:
                return out
            src = CG_ARENA if I[SHARED] else LOOP_TASK
            base = arrays.arena if I[SHARED] else arrays.view(TASK, LOOP_TASK.size(run.n))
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
            self.refill(int(I[K_NEXT]))
        return None

    def run(self) -> Stop:
        run, arrays = self.run_, self.arrays
        I, F, matrix, fused = arrays.I, arrays.F, run.recorder.matrix, self.fused  # noqa: E741
        pstate, dt, stop = arrays.pstate, run.dt, run.opts.stop
        rec = run.recorder
        poses, pose_t = rec.poses, rec.pose_t  # (the kernel records the link poses)
        I[N_POSE] = rec.n_pose
        s = self.stepper = run.plant.link_stepper()
        force = arrays.view(EXT, 5 * run.n)[4 * run.n :] if I[EXTERNAL] else pstate[4]
        native = native_run(self.law.kernel)
        piped = native_run_pipelined(self.law.kernel)
        self.native_calls = s.native is not None
        pos, vel = np.zeros(run.n), np.zeros(run.n)  # the native step's link state
        kept = np.zeros((2, run.n))  # (the link thread's, once it runs)
        self.refill(0)
        self.next_edge(0)
        # sigma_min on a thread of its own only where no link thread is to come: until that
        # starts, the second core is the closed-loop prediction's (a third busy thread slowed
        # both); the flushes compute it meanwhile, then the kernel (overlap)
        link_to_come = self._ask_overlap and s.native is not None and s.native.bare
        ahead = None if link_to_come else run.start_sigma_ahead()
        code = fused(pstate[0], pstate[1], F, I, matrix)
        try:
            while True:
                if self._ask_overlap or self.link is not None:
                    kept = self.overlap(s, force, pos, vel, kept, code)
                    ahead = run.ahead
                if ahead is not None:  # sigma_min of the rows made so far, beside the loop
                    ahead.feed(int(I[K_NEXT]) - int(I[FLUSHED]), SIGMA_ROWS)
                if code > SAMPLE:  # anything but a plain sample: the rare work, in Python
                    if code & DONE:
                        return "completed", ""
                    if code & LAW:
                        self.call_law()
                        code = fused(pstate[0], pstate[1], F, I, matrix)
                        continue
                    if code & EDGE:
                        if self.link is not None:  # (started again on the new step)
                            self.end_overlap(again=True)
                        s = self.fire_edge(s)
                        code = fused(pstate[0], pstate[1], F, I, matrix)
                        continue
                    out = self.rare(code)
                    if out is not None:
                        return out
                elif code and stop[0]:  # polled after control samples
                    t = run.sample_time(int(I[K_NEXT]) - 1)
                    return "interrupted", f"interrupted at t = {t:.6g} s"
                nl, ln = s.native, self.link
                # (a stop asked for during the rare work: the run ends at the next sample)
                I[POLL] = 1 if stop[0] else POLL_SAMPLES
                if isinstance(ln, LinkPipeline):  # the samples; the steps on DART's thread
                    code = piped(
                        F, I, matrix, ln.address, ln.snap, ln.held, ln.u, pos, vel, poses, pose_t
                    )
                    rec.n_pose = int(I[N_POSE])
                    continue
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
                        kept,
                        poses,
                        pose_t,
                    )
                    rec.n_pose = int(I[N_POSE])
                    continue
                # -- one physics step with the command held, DART called through dartpy ----
                s.set_forces(force)
                s.forward_dynamics()  # World::step's work for this skeleton (or World::step)
                s.integrate_velocities(dt)
                s.integrate_positions(dt)
                code = fused(s.positions(), s.velocities(), F, I, matrix)
        finally:
            self.settle_links()
            run.stop_sigma_ahead()
            self.hand_back()

    def overlap(
        self, s: LinkStepper, force: F64, pos: F64, vel: F64, kept: F64, code: int = SAMPLE
    ) -> F64:
        """At a return to Python: DART's link step moved to a thread of its own once the run's
        ``link_thread`` says the other core is free (for the unconstrained step, called
        natively; the sigma_min thread ended: the kernel computes it) and its probe finds it
        on a core of its own, or that thread ended once it fell behind. For a plant without
        fault terms (and :data:`PIPELINED`) the thread steps the rotors too
        (:class:`LinkPipeline`); else the loop posts it each link step (:class:`LinkThread`).
        A thread that fell behind is tried again later, a few times (the machine may be busy
        for a while); one its probe refuses is not, nor any other in the run. Returns the kept
        forces the native run passes on."""
        I = self.arrays.I  # noqa: E741
        if self.link is not None:
            if I[PIPELINE if self.link.pipelined else OVERLAP] == 0:
                # a thread that fell behind lost its core for milliseconds: tried again later,
                # a few times (each start checked by its probe), sigma_min on a thread of its
                # own meanwhile
                self.end_overlap(again=self._retries < LINK_RETRIES)
                self._retries += 1
                self._retry_at = int(I[K_NEXT]) + LINK_RETRY_SAMPLES
                self.run_.start_sigma_ahead()
            return kept
        nl = s.native
        free = self.run_.opts.link_thread
        if nl is None or not nl.bare or free is None or I[K_NEXT] < self._retry_at:
            return kept
        if self._no_second_core:
            return kept
        if code & (DONE | EDGE | LAW | NONFINITE | REPRESENTATION) or not free():
            return kept
        self._ask_overlap = False
        run = self.run_
        run.stop_sigma_ahead()  # (its thread would hold the core the probe looks for)
        pipelined = PIPELINED and I[EXTERNAL] == 0
        try:
            if pipelined:
                at_u = self.arrays.sources(["u"])["u"][1]
                self.link = LinkPipeline(
                    nl,
                    s.skeleton,
                    self.arrays.pstate,
                    self.arrays.F[at_u : at_u + run.n],
                    int(I[K_NEXT]),
                    int(I[STEP]),
                    int(I[N_STEPS]),
                    int(I[DECIMATION]),
                    int(I[NEXT_EDGE]),
                    run.dt,
                )
            else:
                self.link = LinkThread(nl, s.skeleton, force, pos, vel, run.dt)
        except RuntimeError:  # "can't start new thread": the steps stay here
            self._given_up()
            return kept
        self.link_starts += 1
        if not self.link.probe():  # no core beside this one now: the steps stay here
            self.link.stop()
            self.link = None
            self.link_refusals += 1
            self._given_up()
            return kept
        if pipelined:
            I[PIPELINE] = 1
        else:
            I[SYNC], I[WORD], I[POSTS], I[TAKEN] = self.link.address, -1, 0, 0  # words 1, 3, ...
            I[OVERLAP] = 1
        if run.n > 2:  # sigma_min in the kernel, in the time DART steps (its thread ended)
            run.sigma_done_upto(int(I[K_NEXT]) - int(I[FLUSHED]), compute=True)
            I[SIGMA_HERE] = 1
        return kept if pipelined else self.link.kept

    def _given_up(self) -> None:
        """No link thread for the rest of the run (its probe found no second core, or no
        thread could be started); sigma_min on a thread of its own after all (from the next
        row), which waits instead of spinning."""
        self._no_second_core = True
        self._ask_overlap = False
        self.run_.start_sigma_ahead()

    def sigma_done(self) -> None:
        """Tell the run how many rows of the J_a block have their sigma_min (the kernel's)."""
        I = self.arrays.I  # noqa: E741
        if I[SIGMA_HERE]:
            self.run_.sigma_done_upto(int(I[K_NEXT]) - int(I[FLUSHED]))

    def end_overlap(self, again: bool = False) -> None:
        """The link steps back in the loop's thread (none may be posted and unfinished);
        ``again``: on a thread of their own again at the next return to Python (a fault's edge
        gives DART's step new calls)."""
        assert self.link is not None
        I = self.arrays.I  # noqa: E741
        I[OVERLAP] = I[PIPELINE] = 0
        self.sigma_done()
        I[SIGMA_HERE] = 0  # (the flushes compute the rest)
        self.link.stop()
        self.link_steps += self.link.made
        if self.link.pipelined:  # (it makes every step it is given)
            self.link_posts += self.link.made
        else:
            self.link_posts += (int(I[WORD]) + 1) // 2  # (words 1, 3, ...)
        self.link = None
        self._ask_overlap = again

    def hand_back(self) -> None:
        """The state to its owners, the last sample times, and x_d as the Python loop leaves it."""
        run, arrays = self.run_, self.arrays
        I, rec = arrays.I, run.recorder  # noqa: E741
        arrays.copy_back()
        run.plant.steps = int(I[STEP])
        self.sigma_done()
        k = int(I[K_NEXT])
        if self.stamped < k:  # samples since the last flush (a flush may have cut the run short)
            rec.t[self.stamped : k] = (np.arange(self.stamped, k) * run.opts.decimation) * run.dt
            rec.n = k
        last_row = k - 1 - int(I[XD_START])
        if 0 <= last_row < run.opts.batch_size:
            run.desired.derivs[:] = arrays.xd_block[last_row]


#: the loop kernel of the paper's controller (compiled on first use)
fused_step = loop_body(cg_update)
