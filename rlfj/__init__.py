"""rlfj: simulate and regression-test controllers of rigid-link, flexible-joint robot arms."""

__version__ = "0.1.0"

from rlfj.scenario.load import Scenario, load_scenario  # noqa: E402
from rlfj.verdicts.outcome import RunSummary, Status  # noqa: E402

__all__ = [
    "RunResult",
    "RunSummary",
    "Scenario",
    "Status",
    "__version__",
    "load_scenario",
    "read_run",
    "run_scenario",
]


def __getattr__(name: str):  # lazy: importing rlfj must not import dartpy
    if name in ("run_scenario", "RunResult"):
        from rlfj import runner

        return getattr(runner, name)
    if name == "read_run":
        from rlfj.outputs.io import read_run

        return read_run
    raise AttributeError(name)
