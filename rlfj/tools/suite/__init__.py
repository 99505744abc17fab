"""Suites: many scenarios and sweep points, run on a process pool or a Dask cluster, compared with
a baseline, reported as suite.json, suite.md and JUnit XML.

- :mod:`rlfj.tools.suite.expansion`: paths -> cases (each sweep by :mod:`rlfj.scenario.sweep`),
shards
- :mod:`rlfj.tools.suite.executors`: the local pool and the Dask executor; ``case.json`` per case
- :mod:`rlfj.tools.suite.baselines`: per-metric tolerances and directions, keyed by the case hash
- :mod:`rlfj.tools.suite.junit`, :mod:`rlfj.tools.suite.summary`, :mod:`rlfj.tools.suite.progress`:
the outputs
"""

from rlfj.tools.suite.baselines import Baseline, Tolerance
from rlfj.tools.suite.executors import CaseResult, DaskExecutor, LocalExecutor
from rlfj.tools.suite.expansion import Case, case_key, collect, expand, frozen_yaml
from rlfj.tools.suite.run import SuiteResult, run_cases, run_suite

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
