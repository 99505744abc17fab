"""Suites: many scenarios and sweep points, run on a process pool or a Dask cluster, compared with
a baseline, reported as suite.json, suite.md and JUnit XML.

- :mod:`rlfj.tools.suite.expansion`: paths -> cases (each sweep by :mod:`rlfj.scenario.sweep`),
shards
- :mod:`rlfj.tools.suite.executors`: the local pool and the Dask executor; ``case.json`` per case
- :mod:`rlfj.tools.suite.pool`: the local pool's fork server, which `rlfj suite` starts first
- :mod:`rlfj.tools.suite.baselines`: per-metric tolerances and directions, keyed by the case hash
- :mod:`rlfj.tools.suite.junit`, :mod:`rlfj.tools.suite.summary`, :mod:`rlfj.tools.suite.progress`:
the outputs
"""

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rlfj.tools.suite.baselines import Baseline, Tolerance
    from rlfj.tools.suite.executors import CaseResult, DaskExecutor, LocalExecutor
    from rlfj.tools.suite.expansion import Case, case_key, collect, expand, frozen_yaml
    from rlfj.tools.suite.run import SuiteResult, run_cases, run_suite

#: where each public name lives: loaded on first use, so that importing a submodule (the pool's
#: fork server, :mod:`rlfj.tools.suite.pool`, which `rlfj suite` starts before anything else)
#: does not import the schema and the rest
_WHERE = {
    "Baseline": "baselines",
    "Tolerance": "baselines",
    "CaseResult": "executors",
    "DaskExecutor": "executors",
    "LocalExecutor": "executors",
    "Case": "expansion",
    "case_key": "expansion",
    "collect": "expansion",
    "expand": "expansion",
    "frozen_yaml": "expansion",
    "SuiteResult": "run",
    "run_cases": "run",
    "run_suite": "run",
}

__all__ = [
    "Baseline",
    "Case",
    "CaseResult",
    "DaskExecutor",
    "LocalExecutor",
    "SuiteResult",
    "Tolerance",
    "case_key",
    "collect",
    "expand",
    "frozen_yaml",
    "run_cases",
    "run_suite",
]


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f"{__name__}.{where}"), name)
    globals()[name] = value
    return value
