"""What a run records: the signal layout, the preallocated recorder, and batches for sinks.

Every control sample records one row of every signal *group*. A group has a name (``theta``)
and labels (joint names, task coordinate names, ...); its scalar columns are named
``group.label`` (``theta.j1``, ``e.x``, ``A.x.y``) or just ``group`` for a scalar group
(``e_norm``). Link poses for 3-D views are recorded on their own, slower clock.

The loop writes rows into preallocated arrays; sinks receive :class:`Batch` views of a block of
rows, never one call per sample.
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Group:
    """One signal group: ``name`` and the labels of its columns (empty tuple: a scalar)."""

    name: str
    labels: tuple[str, ...]
    unit: str = ""
    doc: str = ""

    @property
    def width(self) -> int:
        return max(1, len(self.labels))

    @property
    def columns(self) -> list[str]:
        if not self.labels:
            return [self.name]
        return [f"{self.name}.{label}" for label in self.labels]


@dataclass(frozen=True)
class Layout:
    """The ordered groups of a run, the joint and task names, and the links with poses."""

    groups: tuple[Group, ...]
    joints: tuple[str, ...]
    coordinates: tuple[str, ...]
    links: tuple[str, ...]  # links whose world poses are recorded (for 3-D views)

    def group(self, name: str) -> Group:
        for g in self.groups:
            if g.name == name:
                return g
        raise KeyError(name)

    @property
    def columns(self) -> list[str]:
        return [c for g in self.groups for c in g.columns]

    @functools.cached_property
    def width(self) -> int:
        """The number of scalar columns: every group side by side."""
        return sum(g.width for g in self.groups)

    def slices(self) -> dict[str, slice]:
        """Each group's columns in the (N, width) array of every group side by side (a new
        dict each call, of slices worked out once per layout: the loop's batches ask for
        them)."""
        return dict(self._slices)

    @functools.cached_property
    def _slices(self) -> dict[str, slice]:
        out, col = {}, 0
        for g in self.groups:
            out[g.name] = slice(col, col + g.width)
            col += g.width
        return out


def standard_layout(
    joints: Sequence[str],
    coordinates: Sequence[str],
    links: Sequence[str],
    extra: Sequence[Group] = (),
) -> Layout:
    """The groups every run records (controllers and faults may add ``extra`` groups)."""
    j = tuple(joints)
    c = tuple(coordinates)
    mat = tuple(f"{a}.{b}" for a in c for b in c)
    groups = [
        Group("theta", j, "rad", "link angles"),
        Group("theta_dot", j, "rad/s", "link rates"),
        Group("phi", j, "rad", "motor angles (link side)"),
        Group("phi_dot", j, "rad/s", "motor rates"),
        Group(
            "tau_J", j, "N m", "joint (spring + damper) torque K(phi-theta)+D(phi_dot-theta_dot)"
        ),
        Group("u", j, "N m", "motor torque command"),
        Group("x", c, "", "task coordinates h_a(theta)"),
        Group("x_dot", c, "", "task rates J_a theta_dot"),
        Group("x_d", c, "", "desired task coordinates"),
        Group("x_d_dot", c, "", "desired task rates"),
        Group("x_d_ddot", c, "", "desired task accelerations"),
        Group("e", c, "", "tracking error x_d - x"),
        Group("e_dot", c, "", "tracking error rate"),
        Group("e_norm", (), "", "||e||"),
        Group("sigma_min", (), "", "smallest singular value of J_a"),
        Group("p", ("x", "y", "z"), "m", "end-effector (task frame) world position"),
        Group("p_d", ("x", "y", "z"), "m", "desired world position (x_d where given, else p)"),
        Group("T", j, "N m", "measured link torque K_hat(phi - theta)"),
        Group("T_d", j, "N m", "desired link torque J_a^T F_d"),
        Group("E", j, "N m", "torque error T_d - T"),
        Group("s", j, "N m/s", "weighted torque error E_dot + lambda E"),
        Group("w", c, "", "filter state w"),
        Group("f", c, "", "adaptive term f"),
        Group("A", mat, "", "adaptive gain A"),
        Group("B", mat, "", "adaptive gain B"),
        Group("w_norm", (), "", "||w||"),
        Group("f_norm", (), "", "||f||"),
        Group("A_norm", (), "", "||A||_F"),
        Group("B_norm", (), "", "||B||_F"),
    ]
    names = {g.name for g in groups}
    for g in extra:
        if g.name not in names:
            groups.append(g)
            names.add(g.name)
    return Layout(tuple(groups), j, c, tuple(links))


@dataclass
class Batch:
    """A block of consecutive control samples (views into the recorder, do not keep)."""

    t: F64  # (N,) simulation time [s]
    data: dict[str, F64]  # group name -> (N, width)
    pose_t: F64  # (M,) times of the link poses
    poses: F64  # (M, L, 7): translation xyz, quaternion xyzw, world frame
    # (N, columns): every group side by side in layout order, when the producer holds them so
    # (the recorder does; ``data``'s arrays are then its column slices); see :func:`batch_matrix`
    matrix: F64 | None = None


def batch_matrix(batch: Batch, layout: Layout) -> F64:
    """``batch``'s samples as one (N, columns) array in ``layout``'s order (its ``matrix`` when
    it has one, else the groups concatenated)."""
    m = batch.matrix
    if m is not None and m.shape == (len(batch.t), layout.width):
        return m
    return np.concatenate([batch.data[g.name] for g in layout.groups], axis=1)


@dataclass
class Event:
    """A discrete event (fault activation or end, divergence, ...)."""

    t: float
    kind: str  # "fault_start", "fault_end", "diverged", ...
    name: str
    detail: str = ""


class _MatrixPool:
    """The record matrix of a finished run, kept for the next run of the same shape once
    nothing references it any more (its pages are mapped already: a new matrix is mapped page
    by page as the loop first writes it, which costs the loop of a 5 s 7-DOF run, 50 MB of
    record, about 5 ms). A matrix is reused only when this pool holds its last reference (no
    recorder, no signal's view, no copy of a batch's), so no one can see it change. It is not
    zeroed: the loops write every column of a row before anything reads the row, as a long
    run's recycled live block already relies on. One matrix of at most :data:`MAX_BYTES`."""

    MAX_BYTES = 64 << 20

    def __init__(self) -> None:
        self._kept: NDArray[np.float64] | None = None

    def take(self, shape: tuple[int, int]) -> NDArray[np.float64]:
        m = self._kept
        # references: this pool's, the local name's and getrefcount's own argument
        if m is not None and m.shape == shape and sys.getrefcount(m) == 3:
            return m
        self._kept = None  # (a matrix still in use, or of another shape: let it go)
        del m
        m = np.zeros(shape)
        if m.nbytes <= self.MAX_BYTES:
            self._kept = m
        return m

    def kept(self) -> list[NDArray[np.float64]]:
        """The matrix kept for the next run, if any."""
        return [] if self._kept is None else [self._kept]

    def forget(self) -> None:
        """In a forked child: never reuse the parent's matrix (a writer forked ahead of a run
        does not even map its pages, :func:`pooled_matrices`); the reference is kept, unused,
        so that nothing frees what the child may not have."""
        if self._kept is not None:
            _FORGOTTEN.append(self._kept)
            self._kept = None


_MATRICES = _MatrixPool()
_FORGOTTEN: list[NDArray[np.float64]] = []
os.register_at_fork(after_in_child=_MATRICES.forget)


def pooled_matrices() -> list[NDArray[np.float64]]:
    """The record matrices this process keeps for its next run. A writer process forked ahead
    of that run (:func:`rlfj.outputs.sinks.process.fork_ahead`) is forked without their pages:
    shared with it, every page the run's loop writes would be copied first."""
    return _MATRICES.kept()


@dataclass
class Recorder:
    """Preallocated arrays for every group; the loop writes sample ``k`` into row
    ``k - base`` of :attr:`matrix` (one call per sample).

    By default every sample of every group stays in memory (``data``). A long run can instead
    keep a *live block* of ``live_rows`` rows that is handed to the sinks and then recycled
    (:meth:`retire`), while only the groups in ``retain`` (what the criteria and metrics need)
    are kept for the whole run; the MCAP log is then the only complete record. Either way
    :meth:`signal` gives a group's full-run array and :meth:`block` a range of absolute rows.
    """

    layout: Layout
    capacity: int
    pose_capacity: int
    live_rows: int | None = None  # None: keep every sample in memory
    retain: frozenset[str] = frozenset()  # with live_rows: groups kept for the whole run
    t: F64 = field(init=False)
    matrix: F64 = field(init=False)
    data: dict[str, F64] = field(init=False)
    pose_t: F64 = field(init=False)
    poses: F64 = field(init=False)
    n: int = 0
    n_pose: int = 0
    base: int = 0  # absolute sample index of the live block's first row
    events: list[Event] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.t = np.zeros(self.capacity)
        rows = self.capacity if self.live_rows is None else min(self.live_rows, self.capacity)
        # one (rows, columns) matrix; each group is a column slice of it, so the loop writes a
        # whole sample with one call (np.concatenate(..., out=matrix[k - base]))
        self.matrix = _MATRICES.take((rows, self.layout.width))
        self.data = {name: self.matrix[:, s] for name, s in self.layout.slices().items()}
        self._history: dict[str, F64] = {}
        if self.live_rows is not None:
            for g in self.layout.groups:
                if g.name in self.retain:
                    self._history[g.name] = np.zeros((self.capacity, g.width))
        self.pose_t = np.zeros(self.pose_capacity)
        self.poses = np.zeros((self.pose_capacity, len(self.layout.links), 7))

    @property
    def keeps_everything(self) -> bool:
        return self.live_rows is None

    def block(self, group: str, start: int, stop: int) -> F64:
        """Rows ``start..stop`` (absolute sample indices, still in the live block) of a group."""
        return self.data[group][start - self.base : stop - self.base]

    def batch(self, start: int, stop: int, pose_start: int, pose_stop: int) -> Batch:
        a, b = start - self.base, stop - self.base
        return Batch(
            t=self.t[start:stop],
            data={k: v[a:b] for k, v in self.data.items()},
            pose_t=self.pose_t[pose_start:pose_stop],
            poses=self.poses[pose_start:pose_stop],
            matrix=self.matrix[a:b],
        )

    def retire(self, upto: int) -> None:
        """Samples before ``upto`` have reached the sinks: keep the retained groups and recycle
        the live block (no-op when everything is kept)."""
        if self.live_rows is None or upto <= self.base:
            return
        m = upto - self.base
        for name, hist in self._history.items():
            hist[self.base : upto] = self.data[name][:m]
        self.base = upto

    def signal(self, group: str) -> F64:
        """The full-run (N, width) array of ``group``."""
        if self.live_rows is None:
            return self.data[group][: self.n]
        self.retire(self.n)
        if group not in self._history:
            from rlfj.errors import RlfjError

            raise RlfjError(
                f"signal '{group}' of this long run was not kept in memory (only "
                f"{', '.join(sorted(self._history))}); read it from run.mcap (rlfj.read_run)"
            )
        return self._history[group][: self.n]

    def retained(self) -> dict[str, F64]:
        """group -> full-run array, for every group kept for the whole run."""
        names = self.data if self.live_rows is None else self._history
        return {g: self.signal(g) for g in names}

    def columns_frame(self):  # -> pandas.DataFrame
        """All recorded samples as a DataFrame indexed by time, one column per scalar signal."""
        import pandas as pd

        cols: dict[str, F64] = {}
        for g in self.layout.groups:
            arr = self.signal(g.name)
            for i, c in enumerate(g.columns):
                cols[c] = arr[:, i]
        return pd.DataFrame(cols, index=pd.Index(self.t[: self.n], name="t"))
