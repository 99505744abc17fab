"""The one registry of controllers (rlfj.scenario.schema.BUILTINS): the schema's union, the
loader and the theory check all read it, and a controller class declared the way a plugin
declares one (a ``Spec`` model and the hooks of rlfj.controllers.base.Controller) validates,
runs and is checked by theory with no other edit."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from rlfj.controllers.base import (
    BUILTIN_MODULES,
    Command,
    Controller,
    controller_factory,
    registered_controllers,
)
from rlfj.controllers.theory import Finding, theory_check
from rlfj.errors import ScenarioError
from rlfj.runner import run_scenario
from rlfj.scenario import schema
from rlfj.scenario.load import json_schema, load_scenario

from .conftest import write_scenario

BUILTIN_NAMES = [b.type for b in schema.BUILTINS]
PLANT = {"stiffness": [100.0, 100.0], "rotor_inertia": [0.05, 0.05], "joint_names": ["j1", "j2"]}


@pytest.mark.parametrize("entry", schema.BUILTINS, ids=BUILTIN_NAMES)
def test_every_builtin_is_one_entry_that_names_its_model_and_its_class(entry):
    cls = controller_factory(entry.type)
    # the class carries its section's model the way a plugin's does (its Spec hook)
    assert cls.Spec is entry.spec
    assert f"{cls.__module__}:{cls.__qualname__}" == entry.entry_point
    assert BUILTIN_MODULES[entry.type] == cls.__module__
    assert registered_controllers()[entry.type] == "built-in"
    assert schema.BUILTIN_CONTROLLERS[entry.type] == entry.spec.__name__
    # its example section validates into its model as the scenario loads, and Spec keeps it
    section = TypeAdapter(schema.Controller).validate_python(cls.example_config())
    assert type(section) is entry.spec
    assert cls.check_spec(section) is section


def test_the_json_schema_union_is_the_registry_in_order():
    s = json_schema()
    members = [m["$ref"].rsplit("/", 1)[1] for m in s["properties"]["controller"]["oneOf"]]
    assert members == [*(b.spec.__name__ for b in schema.BUILTINS), "PluginController"]
    assert list(BUILTIN_MODULES) == BUILTIN_NAMES
    assert [n for n, where in registered_controllers().items() if where == "built-in"] == (
        BUILTIN_NAMES
    )


@pytest.mark.parametrize("entry", schema.BUILTINS, ids=BUILTIN_NAMES)
def test_the_theory_check_is_the_controller_class_hook(entry, monkeypatch):
    cls = controller_factory(entry.type)
    section = TypeAdapter(schema.Controller).validate_python(cls.example_config())
    assert theory_check(section, PLANT) == cls.theory_findings(section, PLANT)
    mark = Finding("marked", "info", f"the hook of {entry.type}")
    monkeypatch.setattr(cls, "theory_findings", classmethod(lambda c, *a, **k: [mark]))
    assert theory_check(section, PLANT) == [mark]


# --------------------------------------------------------------------------- a new controller


class HoldSpec(BaseModel):
    """The section of :class:`Hold`: u = -kd phi_dot."""

    model_config = ConfigDict(extra="forbid")
    type: str
    rate: float = Field(gt=0)
    model: Any = None
    kd: float = Field(ge=0)


class Hold(Controller):
    """Damps the rotors (u = -kd phi_dot): a controller declared as a plugin declares one."""

    Spec = HoldSpec

    def reset(self, spec: Any, rng: np.random.Generator) -> None:
        self.kd = self.params(spec).kd
        self.u = np.zeros(self.n)

    def update(self, t: float, measurement: Any, reference: Any) -> Command:
        np.multiply(measurement.phi_dot, -self.kd, out=self.u)
        return Command(self.u)

    @classmethod
    def theory_findings(
        cls, spec: Any, plant_params: Any, closed_loop: Any = None
    ) -> list[Finding]:
        kd = cls.check_spec(spec).kd
        return [Finding("damping", "ok" if kd > 0 else "warning", f"kd = {kd:g}", kd, 0.0)]


HOLD = f"{__name__}:Hold"


def test_a_controller_declared_with_the_hook_validates_runs_and_is_checked(tmp_path, planar_yaml):
    planar_yaml["controller"] = {"type": HOLD, "rate": 1000.0, "kd": 2.0}
    planar_yaml["simulation"]["duration"] = 0.02
    planar_yaml["criteria"] = []
    p = write_scenario(tmp_path, planar_yaml)
    assert type(load_scenario(p).spec.controller) is schema.PluginController
    result = run_scenario(p, write_outputs=False)
    assert result.status == "passed"
    u = result.signal("u")
    assert u.shape[1] == 2 and np.isfinite(u).all() and np.abs(u).max() > 0
    assert [f["check"] for f in result.summary["theory"]] == ["damping"]
    # its Spec checks its keys when the run is built
    planar_yaml["controller"]["kd"] = -1.0
    with pytest.raises(ScenarioError, match="controller.kd"):
        run_scenario(write_scenario(tmp_path, planar_yaml), write_outputs=False)


def test_a_builtin_is_one_more_line_of_the_registry():
    """The union is built from the registry: one more entry is one more member, and every
    other section still finds its own."""

    class Hold2(schema.Strict):
        type: Literal["hold2"]
        rate: schema.Positive
        kd: schema.NonNegative

    more = (*schema.BUILTINS, schema.BuiltinController(Hold2, HOLD))
    adapter = TypeAdapter(schema.controller_union(more))
    got = adapter.validate_python({"type": "hold2", "rate": 100.0, "kd": 1.0})
    assert type(got) is Hold2
    pd = adapter.validate_python(controller_factory("pd_gravity").example_config())
    assert type(pd) is schema.PdGravity
    with pytest.raises(ValueError, match="kd"):
        adapter.validate_python({"type": "hold2", "rate": 100.0})
    members = adapter.json_schema()["oneOf"]
    assert len(members) == len(schema.BUILTINS) + 2


def test_the_report_sections_of_builtins_come_from_the_registry():
    from rlfj.outputs.report.sections import CONTROLLER_SECTIONS, controller_providers

    want = {b.type: b.report_sections for b in schema.BUILTINS if b.report_sections}
    assert dict(CONTROLLER_SECTIONS) == want and "colbaugh_gallegos" in want
    for name, target in want.items():
        assert controller_providers(name)[0][0] == target
