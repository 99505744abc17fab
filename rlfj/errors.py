"""One exception hierarchy for everything rlfj reports to a user.

The CLI turns :class:`ScenarioError` and :class:`UsageError` into exit code 2, and every other
:class:`RlfjError` into exit code 1 with its message (never a traceback).
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass


class RlfjError(Exception):
    """Base class of every error rlfj raises on purpose."""


@dataclass(frozen=True)
class ErrorItem:
    """One problem in one file: ``FILE:LINE:COL: dotted.key.path: message``."""

    file: str
    line: int | None
    col: int | None
    path: str
    message: str

    def format(self) -> str:
        where = self.file
        if self.line is not None:
            where += f":{self.line}"
            if self.col is not None:
                where += f":{self.col}"
        key = f" {self.path}:" if self.path else ""
        return f"{where}:{key} {self.message}"


class ScenarioError(RlfjError):
    """A scenario (or a file it references) is invalid. Carries every problem found at once."""

    def __init__(self, items: Sequence[ErrorItem]):
        self.items = list(items)
        super().__init__("\n".join(item.format() for item in self.items))


class UsageError(RlfjError):
    """A call is wrong (exit code 2): ``option`` names the parameter it is about (the library
    words the message for Python; the CLI names its own flag for it, ``--option-name``)."""

    def __init__(self, message: str, option: str | None = None):
        super().__init__(f"{option}: {message}" if option else message)
        self.option = option
        self.reason = message


class SweepNotAllowedError(UsageError):
    """A single run was given a scenario with a sweep (``cases`` of them, in the file ``path``)."""

    def __init__(self, path: str, cases: int):
        super().__init__(
            f"{path}: the scenario has a sweep of {cases} cases; a single run takes one "
            "(run them as a suite, rlfj.tools.suite.run_suite, "
            "or each of rlfj.scenario.sweep.expand)"
        )
        self.path, self.cases = path, cases


class NoExampleConfigError(UsageError):
    """A controller named by its type alone has no ``example_config()`` to run with: its section
    has to come from a file."""

    def __init__(self, controller: str):
        super().__init__(
            f"controller '{controller}' has no example_config(); give its section from a file "
            f"({controller}=FILE, a file with a controller section)",
            option="controller",
        )
        self.controller = controller


class ModelError(RlfjError):
    """A robot description cannot be turned into a plant (bad URDF, unknown names, ...).

    ``key`` is the dotted scenario key the problem belongs to (``robot.joints.j3``), when there
    is one: the runner then reports it at that key's line and column.
    """

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key


class LogError(RlfjError):
    """A run log (MCAP) cannot be read. ``option`` names the parameter that would read what it
    can anyway (``recover``), when there is one: the CLI names its own flag for it."""

    def __init__(self, message: str, option: str | None = None):
        super().__init__(message)
        self.option = option


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """Return ``" (did you mean 'x'?)"`` for the closest candidate, or a list of valid names."""
    options = sorted(set(candidates))
    close = difflib.get_close_matches(name, options, n=1)
    if close:
        return f" (did you mean '{close[0]}'?)"
    if options and len(options) <= 12:
        return " (valid: " + ", ".join(options) + ")"
    return ""
