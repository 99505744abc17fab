"""A run's outcome: its status, the ``expect: fail`` rule and the summary ``summary.json`` holds.

Everyone who decides or reads how a run (or a suite's case) ended uses these: the loop and the
runner write them, the suite, ``compare``, the report, the sinks and the CLI read them.

* :class:`Status`: how a loop, a run or a case ended. A ``str`` enum, so that a status compares
  equal to its value (``Status.PASSED == "passed"``) and is written to JSON, MCAP metadata and
  text as that value.
* :func:`expected_outcome_met`: the rule a suite counts a run by. ``expect: pass``: the run
  passed; ``expect: fail``: a criterion failed or the run diverged (an interrupted or timed-out
  run proves neither).
* :class:`RunSummary`: ``summary.json``, typed. :meth:`RunSummary.to_dict` gives the file's keys
  in the file's order; keys it does not know are kept (:attr:`RunSummary.extra`) and written
  back after the known ones.

This module imports nothing of rlfj's, so that every layer can import it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from enum import StrEnum
from typing import Any

__all__ = [
    "COMPLETED_RUN",
    "CriterionResult",
    "FAILURE_SHOWN",
    "NO_VERDICT",
    "RUN_STATUSES",
    "ErrorKind",
    "Expect",
    "RunSummary",
    "Status",
    "expected_outcome_met",
]


class Status(StrEnum):
    """How a simulation loop, a run or a suite's case ended.

    The loop ends ``completed``, ``diverged`` (a non-finite signal), ``failed`` (a singular
    task Jacobian), ``interrupted`` (a signal, Ctrl-C) or ``timeout`` (its wall-clock budget).
    A run turns ``completed`` into ``passed`` or ``failed`` by its criteria and keeps the other
    statuses (:data:`RUN_STATUSES`). A suite's case adds ``error`` (it could not run: a bad
    scenario, a crash, over its time limit) and ``running`` (in ``case.json`` while it runs).
    """

    COMPLETED = "completed"
    PASSED = "passed"
    FAILED = "failed"
    DIVERGED = "diverged"
    INTERRUPTED = "interrupted"
    TIMEOUT = "timeout"
    ERROR = "error"
    RUNNING = "running"

    @classmethod
    def of(cls, value: Any) -> Status | Any:
        """``value`` as a :class:`Status` when it is one's value, else ``value`` unchanged (a
        summary read from a file may hold anything)."""
        try:
            return cls(value)
        except ValueError:
            return value


#: the statuses a run's summary holds
RUN_STATUSES = (
    Status.PASSED,
    Status.FAILED,
    Status.DIVERGED,
    Status.INTERRUPTED,
    Status.TIMEOUT,
)
#: a run that ran to its end: its criteria decided between these
COMPLETED_RUN = (Status.PASSED, Status.FAILED)
#: what an ``expect: fail`` scenario asks for: a criterion failed or the run diverged
FAILURE_SHOWN = (Status.FAILED, Status.DIVERGED)
#: a suite's case that gave no verdict: it could not run, or was stopped
NO_VERDICT = (Status.ERROR, Status.TIMEOUT, Status.INTERRUPTED)


class Expect(StrEnum):
    """A scenario's ``expect``: what the run must show."""

    PASS = "pass"
    FAIL = "fail"


class ErrorKind(StrEnum):
    """Why a suite's case has no verdict (``error_kind`` in ``case.json`` and ``suite.json``)."""

    CRASH = "crash"  # the worker died
    TIMEOUT = "timeout"  # over the case's wall-clock limit
    BAD_SCENARIO = "bad_scenario"  # the scenario did not load
    INTERRUPTED = "interrupted"  # the suite was stopped
    EXCEPTION = "exception"  # the run raised


def expected_outcome_met(expect: str, status: str) -> bool:
    """Whether a run did what its scenario expects: ``expect: fail``: a criterion failed or the
    run diverged (:data:`FAILURE_SHOWN`); otherwise: the run passed. An interrupted or
    timed-out run proves neither."""
    if expect == Expect.FAIL:
        return status in FAILURE_SHOWN
    return status == Status.PASSED


@dataclass(frozen=True)
class RunSummary:
    """What ``summary.json`` holds, in its order.

    :meth:`from_dict` takes any summary dict: a key it lacks gets the default below (a suite's
    or a test's partial summary reads like a whole one), a key it does not know goes to
    :attr:`extra`. ``RunSummary.from_dict(d).to_dict() == d``, key order included, for every
    summary a run writes.
    """

    scenario: str = ""
    passed: bool = False
    status: str = ""  # a Status (RUN_STATUSES) for a run's summary
    message: str = ""  # why the run stopped, if it did
    expect: str = Expect.PASS
    #: as written by the run (None: not recorded); :attr:`met` applies the rule when it is not
    expected_outcome_met: bool | None = None
    criteria: list[dict[str, Any]] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)
    timing: dict[str, Any] = field(default_factory=dict)
    theory: list[dict[str, Any]] = field(default_factory=list)
    scenario_sha256: str = ""
    scenario_file: str = ""
    events: list[dict[str, Any]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    stability: dict[str, Any] | None = None  # the closed-loop prediction, when there is one
    extra: dict[str, Any] = field(default_factory=dict)  # keys this version does not know

    #: optional keys: left out of :meth:`to_dict` when None
    _OPTIONAL = ("expected_outcome_met", "stability")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunSummary:
        names = _KEYS
        known = {k: v for k, v in data.items() if k in names}
        if "status" in known:
            known["status"] = Status.of(known["status"])
        extra = {k: v for k, v in data.items() if k not in names}
        return cls(**known, extra=extra)

    def to_dict(self) -> dict[str, Any]:
        """The summary as ``summary.json`` holds it (statuses as their plain values)."""
        out: dict[str, Any] = {}
        for name in _KEYS:
            v = getattr(self, name)
            if v is None and name in self._OPTIONAL:
                continue
            out[name] = _plain(v)
        for k, v in self.extra.items():
            out.setdefault(k, v)
        return out

    @property
    def met(self) -> bool:
        """Whether the run did what its scenario expects: as recorded, else by
        :func:`expected_outcome_met`."""
        if self.expected_outcome_met is not None:
            return bool(self.expected_outcome_met)
        return expected_outcome_met(self.expect, self.status)

    @property
    def expects_failure(self) -> bool:
        return self.expect == Expect.FAIL


#: the summary's keys, in ``summary.json``'s order
_KEYS = tuple(f.name for f in fields(RunSummary) if f.name != "extra")


def _plain(v: Any) -> Any:
    """A status (or an expect) as its plain ``str`` value: JSON and ``==`` see no difference,
    ``type`` and ``repr`` do."""
    return str(v) if isinstance(v, StrEnum) else v


@dataclass(frozen=True)
class CriterionResult:
    """One criterion's verdict on a run: its value over its window against its limit."""

    name: str
    type: str
    passed: bool
    value: float | None  # None: the window held no samples
    limit: float
    margin: float | None  # limit - value (negative: violated by that much)
    worst_time: float | None  # time of the largest value in the window
    signal: str | None = None
    window: tuple[float, float | None] = (0.0, None)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["window"] = {"after": self.window[0], "before": self.window[1]}
        return d
