"""A sink fed a decimated stream: every k-th control sample, and a selection of the groups.

The loop hands every sink every control sample (and the criteria and metrics read the full
record in the loop's process); a file need not hold them all. ``Decimated(sink, every)`` gives
``sink`` the samples whose index i (counted from the run's first sample, across batches) has
i mod ``every`` = 0, the link poses thinned to at most the same rate, and, with ``groups``, only
those groups of the layout (in layout order; the sink is started with that smaller layout).
The sink's :class:`~rlfj.outputs.sinks.base.RunInfo` says the rate it gets
(``sample_rate_hz`` = control rate / ``every``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from rlfj.loop.record import Batch, Event, Layout, batch_matrix
from rlfj.outputs.sinks.base import RunInfo, RunOutcome, Sink


def decimation_for(control_rate_hz: float, rate_hz: float | None) -> int:
    """k of a stream at ``rate_hz`` from samples at ``control_rate_hz``: max(1, round(ratio));
    None (every sample) gives 1."""
    if rate_hz is None or rate_hz >= control_rate_hz:
        return 1
    return max(1, int(round(control_rate_hz / rate_hz)))


def select_layout(layout: Layout, groups: Sequence[str] | None) -> Layout:
    """``layout`` with only ``groups`` (kept in layout order); None keeps every group."""
    if groups is None:
        return layout
    keep = set(groups)
    return replace(layout, groups=tuple(g for g in layout.groups if g.name in keep))


class Thinning:
    """The decimation of one stream: every ``every``-th control sample (counted from the run's
    first, across batches), the poses (recorded every ``pose_every`` control samples) at most
    as often, and only ``groups`` (None: all). :meth:`start` gives the sink's RunInfo,
    :meth:`batch` each thinned batch (a copy: the input may be recycled), or None when it
    keeps nothing of a batch."""

    def __init__(
        self, every: int = 1, pose_every: int = 1, groups: Sequence[str] | None = None
    ) -> None:
        if every < 1 or pose_every < 1:
            raise ValueError("every and pose_every must be >= 1")
        self.every = int(every)
        self.pose_keep = max(1, int(round(every / pose_every)))
        self.groups = None if groups is None else tuple(groups)
        self._n = 0  # control samples seen
        self._np = 0  # poses seen

    @property
    def passthrough(self) -> bool:
        return self.every == 1 and self.pose_keep == 1 and self.groups is None

    def start(self, info: RunInfo) -> RunInfo:
        self._n = self._np = 0
        self._full = info.layout
        self._layout = select_layout(info.layout, self.groups)
        cols = info.layout.slices()
        picked = [np.arange(cols[g.name].start, cols[g.name].stop) for g in self._layout.groups]
        self._columns = (
            None
            if self.groups is None
            else (np.concatenate(picked) if picked else np.zeros(0, dtype=np.intp))
        )
        rate = info.sample_rate_hz or info.control_rate_hz
        return replace(info, layout=self._layout, sample_rate_hz=rate / self.every)

    def batch(self, batch: Batch, first: int | None = None, stride: int = 1) -> Batch | None:
        """The kept part of ``batch``; its samples are the control samples ``first``,
        ``first + stride``, ... (default: the ones after the last batch, one by one)."""
        m, mp = len(batch.t), len(batch.pose_t)
        start = self._n if first is None else first
        rows = np.flatnonzero((start + stride * np.arange(m)) % self.every == 0)
        prow = np.flatnonzero((self._np + np.arange(mp)) % self.pose_keep == 0)
        self._n = start + stride * m
        self._np += mp
        if rows.size == 0 and prow.size == 0:
            return None
        block = batch_matrix(batch, self._full)[rows]  # a copy of the kept rows
        if self._columns is not None:
            block = block[:, self._columns]
        block = np.ascontiguousarray(block)
        data = {name: block[:, s] for name, s in self._layout.slices().items()}
        return Batch(
            t=batch.t[rows],
            data=data,
            pose_t=batch.pose_t[prow],
            poses=batch.poses[prow],
            matrix=block,
        )


class Decimated(Sink):
    """``sink`` fed a :class:`Thinning` of the stream (``every``, ``pose_every``, ``groups``).
    A writer process (:class:`rlfj.outputs.sinks.process.SinkProcess`) thins the stream as it
    takes it off the pipe (``thinning`` and ``sink``), before the sink's thread sees it."""

    def __init__(
        self,
        sink: Sink,
        every: int = 1,
        pose_every: int = 1,
        groups: Sequence[str] | None = None,
    ) -> None:
        self.sink = sink
        self.thinning = Thinning(every, pose_every, groups)

    def start(self, info: RunInfo) -> None:
        self.sink.start(self.thinning.start(info))

    def write(self, batch: Batch) -> None:
        if self.thinning.passthrough:
            self.sink.write(batch)
            return
        thin = self.thinning.batch(batch)
        if thin is not None:
            self.sink.write(thin)

    def event(self, ev: Event) -> None:
        self.sink.event(ev)

    def flush(self) -> None:
        self.sink.flush()

    def finish(self, outcome: RunOutcome) -> None:
        self.sink.finish(outcome)


@dataclass(frozen=True)
class Stream:
    """A sink to be built (``make``, which may import what the sink needs) and the thinning of
    its stream: called, a :class:`Decimated` sink; a writer process builds ``make()`` on the
    sink's own thread and thins the stream itself (so the loop's blocks are free at once,
    while the sink still imports)."""

    make: Callable[[], Sink]
    every: int = 1
    pose_every: int = 1
    groups: tuple[str, ...] | None = None

    def thinning(self) -> Thinning:
        return Thinning(self.every, self.pose_every, self.groups)

    def __call__(self) -> Sink:
        return Decimated(self.make(), self.every, self.pose_every, self.groups)
