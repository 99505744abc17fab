"""The compiled body of the simulation loop, for controllers with a compiled law.

One physics step of the loop is, in Python, DART's calls (``setForces(tau_J)``, the links'
step — :meth:`rlfj.robot.plant.FlexibleJointPlant.unconstrained_link_step`, or
``world.step()`` — and reading the new positions and velocities) and one call of
:func:`fused_step`, which does everything else of that step in compiled code: the rotors and
the coupling (:func:`rlfj.robot.plant._plant_kernel`), and, when the step ends at a control
sample, the controller's compiled kinematics and law
(:func:`rlfj.controllers.cg_kernel.cg_update`), the sample's row of the recorder matrix, its
J_a for the batched sigma_min, the link poses on the pose clock, and the loop's divergence and
representation checks. x_d comes from a block evaluated ahead with the trajectories'
vectorised ``sample_many``. The kernel takes five arguments: DART's two arrays, one float
array F and one int array I holding everything else (:class:`LoopArrays`; the counters in I
are advanced by the kernel), and the recorder's matrix.

:func:`rlfj.sim.simulate` uses it when the controller offers ``compiled_law()`` and nothing
else needs Python between steps (no faults, no per-sample callback); the Python loop there is
the reference, and the tests check that both record the same run.

Each recorder column has a source: :func:`build_gather` numbers the sources as one logical
vector V = [plant state (5n) | controller arena | x_d, x_d_dot, x_d_ddot (3n) | ||e|| | p_d (3)
| 0] from the recorder's layout, by group name, and :class:`LoopArrays` turns those numbers
into indices into F (x_d ones into offsets within the sample's row of the x_d block), so the
kernel reads every value where it lives.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from rlfj.controllers.cg_kernel import ARENA_FIELDS, arena_size, cg_update, field_offsets, unpack
from rlfj.jit import kernel
from rlfj.kinematics import PITCH_LIMIT
from rlfj.kinematics_kernels import W_P, W_R, WORK_STRIDE, chain_fk
from rlfj.record import Layout
from rlfj.robot.plant import _plant_kernel

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

# group name -> arena field (and element) that feeds it
_ARENA_GROUPS = {
    "u": ("u", None),
    "x": ("x", None),
    "x_dot": ("x_dot", None),
    "e": ("e", None),
    "e_dot": ("e_dot", None),
    "p": ("frame_pos", None),
    "T": ("T", None),
    "T_d": ("T_d", None),
    "T_d_dot": ("T_d_dot", None),
    "E": ("E", None),
    "s": ("s", None),
    "w": ("w", None),
    "f": ("f", None),
    "A": ("A", None),
    "B": ("B", None),
    "w_norm": ("norms", 0),
    "f_norm": ("norms", 1),
    "A_norm": ("norms", 2),
    "B_norm": ("norms", 3),
}
_PLANT_GROUPS = ("theta", "theta_dot", "phi", "phi_dot", "tau_J")
_DESIRED_GROUPS = ("x_d", "x_d_dot", "x_d_ddot")


def arena_offsets(n: int) -> dict[str, int]:
    """Start of each arena field by name (the compiled code's own offsets)."""
    return dict(zip((name for name, _ in ARENA_FIELDS), field_offsets(n), strict=False))


def arena_views(arena: F64, n: int) -> dict[str, F64]:
    """The arena's fields by name (views)."""
    return dict(zip((name for name, _ in ARENA_FIELDS), unpack(arena, n), strict=True))


def build_gather(layout: Layout, n: int) -> I64 | None:
    """Recorder column -> index in the logical source vector V (module docstring), or None when
    the layout has a group that V does not hold (then the Python loop runs)."""
    offs = arena_offsets(n)
    a0 = 5 * n
    d0 = a0 + arena_size(n)
    extra = d0 + 3 * n  # ||e||, p_d (3), zero
    idx: list[int] = []
    for g in layout.groups:
        w = g.width
        if g.name in _PLANT_GROUPS and w == n:
            start = _PLANT_GROUPS.index(g.name) * n
        elif g.name in _DESIRED_GROUPS and w == n:
            start = d0 + _DESIRED_GROUPS.index(g.name) * n
        elif g.name in _ARENA_GROUPS:
            field, elem = _ARENA_GROUPS[g.name]
            start = a0 + offs[field] + (elem or 0)
            kind = dict(ARENA_FIELDS)[field]
            want = 1 if elem is not None else (n if kind == "v" else n * n if kind == "m" else kind)
            if w != want:
                return None
        elif g.name == "e_norm" and w == 1:
            start = extra
        elif g.name == "p_d" and w == 3:
            start = extra + 1
        elif g.name == "sigma_min" and w == 1:
            idx.append(extra + 4)  # filled at the flush, from the batched SVD
            continue
        else:
            return None
        idx.extend(range(start, start + w))
    return np.asarray(idx, dtype=np.int64)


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
FIRST = 10  # 1 until the first sample (which has no physics step before it) is computed
CI, TI, GATHER, EE = 11, 12, 13, 14  # offsets in I
CI_LEN, TI_LEN, GATHER_LEN = 15, 16, 17
CF, WORK, VEC, XD, JB = 18, 19, 20, 21, 22  # offsets in F
CF_LEN, WORK_LEN, VEC_LEN = 23, 24, 25
POSE_LINKS, N_POSE_LINKS, POSE_BUF = 26, 27, 28  # offsets in I, count, offset in F
NDOF, PSTATE, ARENA, ARENA_LEN = 29, 30, 31, 32  # n; offsets in F of the plant state, arena
HEADER = 40

#: bits of the code :func:`fused_step` returns
SAMPLE, POSE, FLUSH, NONFINITE, REPRESENTATION, DONE = 1, 2, 4, 8, 16, 32


class LoopArrays:
    """I, F and the Python views into them (x_d block, J_a block) of one compiled run."""

    def __init__(
        self,
        plant_state: F64,
        arena: F64,
        kernel_args: tuple[I64, F64, I64, F64],
        gather: I64,
        ee: Sequence[tuple[int, int]],
        pose_links: Sequence[int],
        n: int,
        *,
        n_steps: int,
        decimation: int,
        pose_every: int,
        batch_size: int,
        dt: float,
    ):
        ci, cf, ti, work = kernel_args
        ee_arr = np.asarray(ee, dtype=np.int64).reshape(-1)
        links = np.asarray(pose_links, dtype=np.int64).reshape(-1)
        ints = [ci, ti, gather, ee_arr, links]
        I = np.zeros(HEADER + sum(a.size for a in ints), dtype=np.int64)  # noqa: E741
        o = HEADER
        for key, a in zip((CI, TI, GATHER, EE, POSE_LINKS), ints, strict=True):
            I[key] = o
            I[o : o + a.size] = a
            o += a.size
        I[CI_LEN], I[TI_LEN], I[GATHER_LEN] = ci.size, ti.size, gather.size
        I[N_STEPS], I[DECIMATION] = n_steps, decimation
        I[POSE_EVERY], I[BATCH] = pose_every, batch_size
        I[N_EE] = len(ee_arr) // 2
        I[N_POSE_LINKS] = links.size
        I[FIRST] = 1
        sizes = [
            1,
            plant_state.size,
            arena.size,
            cf.size,
            work.size,
            5,
            batch_size * 5 * n,
            (batch_size + 1) * n * n,
            links.size * 7,
        ]
        F = np.zeros(sum(sizes))
        F[0] = dt
        o = 1
        for key, size in zip(
            (PSTATE, ARENA, CF, WORK, VEC, XD, JB, POSE_BUF), sizes[1:], strict=True
        ):
            I[key] = o
            o += size
        I[NDOF], I[ARENA_LEN] = n, arena.size
        F[I[CF] : I[CF] + cf.size] = cf
        F[I[WORK] : I[WORK] + work.size] = work
        I[CF_LEN], I[WORK_LEN], I[VEC_LEN] = cf.size, work.size, 5
        # the gather map over V (build_gather) -> indices into F, x_d as negative indices
        g = gather.astype(np.int64)
        s0, s1, s2 = 5 * n, 5 * n + arena_size(n), 5 * n + arena_size(n) + 3 * n
        F_index = np.where(
            g < s0,
            I[PSTATE] + g,
            np.where(
                g < s1,
                I[ARENA] + (g - s0),
                np.where(g < s2, -(1 + (g - s1)), I[VEC] + (g - s2)),
            ),
        )
        I[I[GATHER] : I[GATHER] + g.size] = F_index
        self.I, self.F = I, F
        # the kernel works on copies of the plant's state and the controller's arena, in F
        # (fewer arguments per call); :meth:`copy_back` returns them to their owners
        self.pstate = F[I[PSTATE] : I[PSTATE] + plant_state.size].reshape(plant_state.shape)
        self.arena = F[I[ARENA] : I[ARENA] + arena.size]
        self.pstate[:] = plant_state
        self.arena[:] = arena
        self._owners = (plant_state, arena)
        self.xd_block = F[I[XD] : I[XD] + batch_size * 5 * n].reshape(batch_size, 5, n)
        self.J_block = F[I[JB] : I[JB] + (batch_size + 1) * n * n].reshape(batch_size + 1, n, n)
        #: the link poses of the last POSE sample, rows (x, y, z, qx, qy, qz, qw)
        self.pose_buf = F[I[POSE_BUF] : I[POSE_BUF] + links.size * 7].reshape(links.size, 7)

    def copy_back(self) -> None:
        """The plant state and the controller arena as the kernel left them, to their owners."""
        plant_state, arena = self._owners
        plant_state[:] = self.pstate
        arena[:] = self.arena


@kernel
def norm(v):  # pragma: no cover - compiled
    """Euclidean norm, summed in order (both loop bodies record ||e|| with this)."""
    s = 0.0
    for i in range(v.shape[0]):
        s += v[i] * v[i]
    return math.sqrt(s)


@kernel
def _poses(ci, cf, q, work, I, F):  # noqa: E741  # pragma: no cover - compiled
    """World poses of the pose links at q into F's pose buffer: the chain's forward kinematics
    of every body, each rotation as a unit quaternion (x, y, z, w), w >= 0, by the same
    branches as :func:`rlfj.robot.model._quat_xyzw`."""
    chain_fk(ci, cf, q, q, False, ci[0], work)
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
def fused_step(pos, vel, F, I, matrix):  # noqa: E741  # pragma: no cover - compiled
    """Finish one physics step (DART has moved the links to ``pos``, ``vel``) and, when it ends
    at a control sample, compute and record that sample. The first call (``I[FIRST]``) only
    computes sample 0. Returns a :data:`SAMPLE` | :data:`POSE` | ... bit set."""
    n = I[NDOF]
    pstate = F[I[PSTATE] : I[PSTATE] + 8 * n].reshape((8, n))
    arena = F[I[ARENA] : I[ARENA] + I[ARENA_LEN]]
    o = field_offsets(n)  # ARENA_FIELDS: x 0, J 1, e 4, u 14, frame_pos 21
    ou, oe, oJ, ofp = o[14], o[4], o[1], o[21]
    u = arena[ou : ou + n]
    if I[FIRST] == 1:
        I[FIRST] = 0
    else:  # the command held over this step: u of the previous sample
        _plant_kernel(pos, vel, u, pstate, F[0])
        step = I[STEP] + 1
        I[STEP] = step
        if step >= I[N_STEPS]:
            return DONE
        if step % I[DECIMATION] != 0:
            return 0
    k = I[K_NEXT]
    xd = F[I[XD] : I[XD] + I[BATCH] * 5 * n].reshape((I[BATCH], 5, n))[k - I[XD_START]]
    ci = I[I[CI] : I[CI] + I[CI_LEN]]
    ti = I[I[TI] : I[TI] + I[TI_LEN]]
    cf = F[I[CF] : I[CF] + I[CF_LEN]]
    work = F[I[WORK] : I[WORK] + I[WORK_LEN]]
    cpitch = cg_update(ci, cf, ti, work, pstate[0], pstate[1], pstate[2], pstate[3], xd, arena)
    # ||e||, p_d and a zero, for the row (the rest of the row is read where it lives in F)
    X = I[VEC]
    F[X] = norm(arena[oe : oe + n])
    for a in range(3):
        F[X + 1 + a] = arena[ofp + a]
    ee = I[EE]
    for m in range(I[N_EE]):
        F[X + 1 + I[ee + 2 * m]] = xd[0, I[ee + 2 * m + 1]]
    F[X + 4] = 0.0
    # the row: gather[c] >= 0 is an index into F (plant state, arena, the values above);
    # gather[c] < 0 is -(1 + r n + i), element (r, i) of this sample's x_d block row
    row = matrix[k - I[BASE]]
    g0 = I[GATHER]
    xb = I[XD] + (k - I[XD_START]) * 5 * n - 1
    z = 0.0  # sum of v * 0: NaN when any recorded value is not finite
    for c in range(I[GATHER_LEN]):
        g = I[g0 + c]
        v = F[g] if g >= 0 else F[xb - g]
        row[c] = v
        z += v * 0.0
    finite = z == 0.0
    jb = I[JB] + (k - I[FLUSHED]) * n * n
    for i in range(n * n):
        F[jb + i] = arena[oJ + i]
    k += 1
    I[K_NEXT] = k
    code = SAMPLE
    if (k - 1) % I[POSE_EVERY] == 0:
        code |= POSE
        _poses(ci, cf, pstate[0], work, I, F)
    if k - I[FLUSHED] >= I[BATCH]:
        code |= FLUSH
    # the loop's checks: the angle representation's singularity, a non-finite command or state
    uu = 0.0
    tt = 0.0
    for i in range(n):
        uu += arena[ou + i] * arena[ou + i]
        tt += pstate[0, i] * pstate[0, i]
    if cpitch < PITCH_LIMIT:  # checked first, as the Python loop does
        code |= REPRESENTATION
    elif not (finite and math.isfinite(uu) and math.isfinite(tt)):
        code |= NONFINITE
    return code
