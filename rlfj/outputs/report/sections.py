"""Extra report sections: the hook for per-controller content (a theory check, ...).

A *section provider* is a callable ``(run: ReportRun) -> Sequence[Section]``. The report collects
sections from three places, in this order, and renders each below the standard content of both
report.html and report.md:

1. the providers of the run's controller type (``run.controller_type``): the built-in ones named
   by :func:`controller_sections` (``"module:function"`` from the built-ins' list,
   :data:`rlfj.scenario.schema.BUILTINS`, imported only when a log of that controller is
   rendered) and those registered by plugins under the entry-point group
   ``rlfj.report_sections`` with the controller type as the entry point's name;
2. the providers passed to :func:`rlfj.outputs.report.render_report` (``sections=``).

A provider that raises does not lose the report: its failure is shown as a warning section.
Providers see only the log (signals, resolved scenario, criteria), never the live simulation.
"""

from __future__ import annotations

import html
import importlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import entry_points
from types import MappingProxyType
from typing import Literal

from rlfj.outputs.report.data import ReportRun

SectionStatus = Literal["info", "ok", "warn", "fail"]
ENTRY_POINT_GROUP = "rlfj.report_sections"


@dataclass(frozen=True)
class Section:
    """One block of a report.

    ``html`` is a trusted fragment placed inside the section's ``<section>`` (escape any text you
    put in it, e.g. with :func:`html.escape`; no scripts, no external resources). ``markdown`` is
    a few lines for report.md (keep it short: it lands in a CI job summary); empty to omit it.
    """

    title: str
    html: str
    markdown: str = ""
    status: SectionStatus = "info"


SectionProvider = Callable[[ReportRun], Sequence[Section]]


# controller type -> "module:function" of its built-in section provider, e.g.
# "colbaugh_gallegos": "rlfj.outputs.report.theory:colbaugh_gallegos_sections" (from the one list of
# built-in controllers, rlfj.scenario.schema.BUILTINS)
def controller_sections() -> Mapping[str, str]:
    """controller type -> its built-in section provider (``CONTROLLER_SECTIONS``); the schema
    (pydantic) is imported on the first call, not with the report."""
    if not _SECTIONS:
        from rlfj.scenario.schema import BUILTINS

        _SECTIONS.append(
            MappingProxyType(
                {b.type: b.report_sections for b in BUILTINS if b.report_sections is not None}
            )
        )
    return _SECTIONS[0]


_SECTIONS: list[Mapping[str, str]] = []


def __getattr__(name: str) -> object:
    if name == "CONTROLLER_SECTIONS":
        return controller_sections()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _load(target: str) -> SectionProvider:
    module, _, attr = target.partition(":")
    obj = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj  # type: ignore[return-value]


def controller_providers(controller_type: str) -> list[tuple[str, SectionProvider]]:
    """(name, provider) for a controller type: built-in first, then entry points."""
    found: list[tuple[str, SectionProvider]] = []
    if not controller_type:
        return found
    target = controller_sections().get(controller_type)
    if target is not None:
        found.append((target, _load(target)))
    for ep in entry_points(group=ENTRY_POINT_GROUP, name=controller_type):
        found.append((ep.value, ep.load()))
    return found


def collect_sections(run: ReportRun, extra: Sequence[SectionProvider] = ()) -> list[Section]:
    """The extra sections of a run's report (see the module docstring)."""
    out: list[Section] = []
    try:
        providers = controller_providers(run.controller_type)
    except Exception as e:  # an uninstalled or broken plugin must not lose the report
        providers = []
        out.append(_failure(f"controller {run.controller_type!r}", e))
    # the robot's own section, loaded by name as the controllers' are (it builds Sections)
    robot = "rlfj.outputs.report.robot_sections:computed_inertia_sections"
    providers.insert(0, (robot, _load(robot)))
    providers += [(getattr(p, "__qualname__", repr(p)), p) for p in extra]
    for name, provider in providers:
        try:
            sections = list(provider(run))
        except Exception as e:
            out.append(_failure(name, e))
            continue
        for s in sections:
            if not isinstance(s, Section):
                out.append(_failure(name, TypeError(f"returned {type(s).__name__}, not Section")))
                break
            out.append(s)
    return out


def _failure(name: str, exc: BaseException) -> Section:
    text = f"The report section provider {name} failed: {type(exc).__name__}: {exc}"
    return Section(
        title="Section failed",
        html=f"<p>{html.escape(text)}</p>",
        markdown=text,
        status="warn",
    )
