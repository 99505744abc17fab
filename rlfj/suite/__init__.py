"""Suites: many scenarios and sweep points, run on a process pool or a Dask cluster, compared with
a baseline, reported as suite.json, suite.md and JUnit XML.

- :mod:`rlfj.suite.expansion`: paths -> cases (each sweep by :mod:`rlfj.scenario.sweep`), shards
- :mod:`rlfj.suite.executors`: the local pool and the Dask executor; ``case.json`` per case
- :mod:`rlfj.suite.baselines`: per-metric tolerances and directions, keyed by the case hash
- :mod:`rlfj.suite.junit`, :mod:`rlfj.suite.summary`, :mod:`rlfj.suite.progress`: the outputs
"""

from rlfj.suite.baselines import Baseline, Tolerance
from rlfj.suite.executors import CaseResult, DaskExecutor, LocalExecutor
from rlfj.suite.expansion import Case, case_key, collect, expand, frozen_yaml
from rlfj.suite.run import SuiteResult, run_cases, run_suite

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
