"""The sink protocol: writers the simulation loop feeds in batches.

Lifecycle (like mcap's writer): ``start(info)`` once, ``write(batch)`` for each block of control
samples, ``event(ev)`` for discrete events, ``flush()`` when the loop has ended (optional),
``finish(outcome)`` exactly once, also when the run diverged or was interrupted. A sink must
leave a valid, finished file after ``finish``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rlfj.loop.record import Batch, Event, Layout

if TYPE_CHECKING:
    from rlfj.model.urdf import UrdfInfo


@dataclass(frozen=True)
class RunInfo:
    """Everything a sink needs to know before the first sample."""

    scenario_name: str
    scenario_yaml: str  # the fully resolved scenario, YAML text
    scenario_sha256: str
    layout: Layout
    urdf_path: Path
    urdf_text: str
    package_dirs: dict[str, Path]
    versions: dict[str, str]  # rlfj, dartpy, numpy, python, ...
    criteria: list[dict[str, Any]]  # the scenario's criteria as plain dicts
    control_rate_hz: float
    duration_s: float
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)  # world gravity [m/s²]: "down" in views
    #: ``urdf_text`` parsed (rlfj.model.urdf.read_urdf), when the caller has it: a sink that
    #: reads the URDF takes its tree instead of parsing the text again
    urdf: UrdfInfo | None = None
    #: the rate of the samples this sink is given, when it is not every control sample (a
    #: decimated stream, :class:`rlfj.outputs.sinks.decimate.Decimated`); None: control_rate_hz
    sample_rate_hz: float | None = None


@dataclass(frozen=True)
class RunOutcome:
    """How a run ended: the summary written to ``summary.json``."""

    status: str  # a Status: one of RUN_STATUSES
    passed: bool
    summary: dict[str, Any] = field(default_factory=dict)


class Sink(ABC):
    @classmethod  # noqa: B027 - optional hook
    def preload(cls) -> None:
        """Import or build once per process what this kind of sink's first write would (default:
        nothing). A :class:`~rlfj.outputs.sinks.process.SinkProcess` calls it before it forks, so
        that
        the writer of every run inherits it instead of paying for it again."""

    @abstractmethod
    def start(self, info: RunInfo) -> None: ...

    @abstractmethod
    def write(self, batch: Batch) -> None: ...

    def event(self, ev: Event) -> None:  # noqa: B027 - optional hook
        """Record a discrete event (default: ignore)."""

    def flush(self) -> None:  # noqa: B027 - optional hook
        """No more samples will come: write out what is buffered (default: nothing). The runner
        calls it when the loop ends, before it evaluates the criteria for ``finish``."""

    @abstractmethod
    def finish(self, outcome: RunOutcome) -> None: ...


def remove_earlier_output(path: Path) -> None:
    """Remove an earlier run's file at ``path`` as a sink starts (it writes ``<path>.part`` and
    renames it at ``finish``). Renaming over an existing file would cost the end of the run: the
    old file's blocks are freed there and ext4 writes the new file out at once, while the run
    waits; removed at the start, that work overlaps the simulation."""
    path.unlink(missing_ok=True)
