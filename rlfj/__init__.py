"""rlfj: simulate and regression-test controllers of rigid-link, flexible-joint robot arms."""

__version__ = "0.1.0"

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


def __getattr__(name: str):  # lazy: `import rlfj` (and `rlfj --help`) imports nothing heavy
    if name in ("RunSummary", "Status"):
        from rlfj.verdicts import outcome

        return getattr(outcome, name)
    if name in ("Scenario", "load_scenario"):
        from rlfj.scenario import load

        return getattr(load, name)
    if name in ("run_scenario", "RunResult"):
        from rlfj import runner

        return getattr(runner, name)
    if name == "read_run":
        from rlfj.outputs.io import read_run

        return read_run
    raise AttributeError(name)
