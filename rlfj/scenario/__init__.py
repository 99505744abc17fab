"""Scenario files: schema, loading with YAML positions, inheritance and sweeps."""

from rlfj.scenario.load import Scenario, load_scenario
from rlfj.scenario.schema import ScenarioSpec

__all__ = ["Scenario", "ScenarioSpec", "load_scenario"]
