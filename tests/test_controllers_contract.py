"""One contract for every registered controller (built-ins and ``rlfj.controllers`` entry points).

Each controller runs its ``example_config()`` on the planar demo arm for a short closed loop:
commands have the joint shape and are finite, two runs with the same seed are identical, the
diagnostics fit the recorded layout, the controller's context holds no plant, and it computes
the same commands when fed *copies* of the measurement as the simulation loop gets when it
passes its live arrays (it uses nothing of the plant beyond the measurement).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from rlfj.controllers.base import (
    Controller,
    Measurement,
    Reference,
    controller_factory,
    registered_controllers,
)
from rlfj.model.plant import FlexibleJointPlant
from rlfj.runner import build, run_scenario
from rlfj.scenario.load import load_scenario_text

from .conftest import ROBOTS, SCENARIOS

DURATION = 0.15
NAMES = sorted(registered_controllers())


def _scenario(name: str):
    data = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
    data["robot"]["urdf"] = str(ROBOTS / "planar2.urdf")
    cfg = controller_factory(name).example_config()
    assert cfg is not None, f"{name}: example_config() must give a controller section"
    data["controller"] = cfg
    data["simulation"] = {"duration": DURATION, "dt": 1e-4, "seed": 3}
    data["criteria"] = []
    return load_scenario_text(yaml.safe_dump(data), SCENARIOS / f"contract_{name}.yaml")


def _closed_loop_with_copies(scn) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Run the loop by hand, handing the controller copies of everything."""
    b = build(scn)
    plant = b.plant
    ctrl = b.controller
    ctrl.reset(scn.spec.controller, np.random.default_rng(scn.spec.simulation.seed))
    n_steps = int(round(DURATION / plant.dt))
    us, diags = [], []
    step = 0
    groups = {g.name: g.width for g in b.layout.groups}
    # x_d as the loop takes it: evaluated a batch of samples at a time (run_scenario's default
    # batch of 1000), which agrees with desired.evaluate(t) to rounding
    times = np.arange(n_steps) * plant.dt
    xd = np.concatenate(
        [
            b.desired.evaluate_block(times[k : k + 1000], np.zeros((1000, 5, plant.n)))
            for k in range(0, n_steps, 1000)
        ]
    )
    for k in (0, n_steps // 2, n_steps - 1):
        np.testing.assert_allclose(xd[k], b.desired.evaluate(times[k]), rtol=1e-12, atol=1e-12)
    while step < n_steps:
        t = step * plant.dt
        derivs = xd[step].copy()
        meas = Measurement(
            plant.theta.copy(), plant.theta_dot.copy(), plant.phi.copy(), plant.phi_dot.copy()
        )
        before = (plant.theta.copy(), plant.phi.copy(), np.asarray(plant.skeleton.getPositions()))
        cmd = ctrl.update(t, meas, Reference(derivs))
        # the update touched neither the plant's state nor its skeleton
        np.testing.assert_array_equal(plant.theta, before[0])
        np.testing.assert_array_equal(plant.phi, before[1])
        np.testing.assert_array_equal(np.asarray(plant.skeleton.getPositions()), before[2])
        u = np.asarray(cmd.u)
        assert u.shape == (plant.n,) and u.dtype == np.float64
        assert np.all(np.isfinite(u))
        for name, value in cmd.diagnostics.items():
            if name in groups:
                assert np.asarray(value).size == groups[name], name
            assert np.all(np.isfinite(value)), name
        us.append(u.copy())
        diags.append({k: np.array(v, dtype=float) for k, v in cmd.diagnostics.items()})
        for _ in range(b.decimation):
            plant.step(u)
            step += 1
            if step >= n_steps:
                break
    return np.array(us), {k: np.array([d[k] for d in diags]) for k in diags[0]} if diags else {}


def _reachable(obj, depth=0, seen=None):
    """Objects reachable from a controller through attributes, dataclass fields and containers."""
    seen = set() if seen is None else seen
    if id(obj) in seen or depth > 6:
        return
    seen.add(id(obj))
    yield obj
    children = []
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        children = [getattr(obj, f.name) for f in dataclasses.fields(obj)]
    elif isinstance(obj, dict):
        children = list(obj.values())
    elif isinstance(obj, (list, tuple)):
        children = list(obj)
    elif (
        hasattr(obj, "__dict__")
        and not isinstance(obj, type)
        and type(obj).__module__.startswith(("rlfj", "rlfj_"))
    ):
        children = list(vars(obj).values())
    for c in children:
        yield from _reachable(c, depth + 1, seen)


#: the controllers with a compiled law (rlfj.controllers.base.CompiledLaw)
COMPILED = {
    "colbaugh_gallegos",
    "rigid_pbac",
    "open_loop",
    "feedback_linearization",
    "pd_gravity",
    "singular_perturbation",
    "task_pd",
}


def test_the_registry_lists_builtins_and_the_example_plugin():
    names = registered_controllers()
    for builtin in (
        "colbaugh_gallegos",
        "rigid_pbac",
        "pd_gravity",
        "singular_perturbation",
        "feedback_linearization",
        "open_loop",
    ):
        assert names[builtin] == "built-in"
    assert "task_pd" in names, "the example plugin (examples/) is installed by `make test`"
    assert names["task_pd"].startswith("entry point")


@pytest.mark.parametrize("name", NAMES)
def test_controller_contract(name):
    scn = _scenario(name)
    cls = controller_factory(name)
    assert issubclass(cls, Controller)

    u1, d1 = _closed_loop_with_copies(scn)
    u2, d2 = _closed_loop_with_copies(scn)
    # determinism under a seed: the same commands and diagnostics, bit for bit
    np.testing.assert_array_equal(u1, u2)
    for k in d1:
        np.testing.assert_array_equal(d1[k], d2[k])

    # the simulation loop hands the controller its live arrays; the commands are the same
    result = run_scenario(scn, write_outputs=False, compiled_body=False)
    assert result.status in ("passed", "failed")
    np.testing.assert_array_equal(result.signal("u"), u1)
    # a controller with a compiled law runs in the compiled loop body, the others in the
    # hybrid body: the same commands
    fast = run_scenario(scn, write_outputs=False)
    # the others run in the hybrid body: compiled, with their update called from Python
    assert fast.loop.body == ("compiled" if name in COMPILED else "hybrid")
    np.testing.assert_array_equal(fast.signal("u"), u1)

    # the context holds no plant, and no kinematic model that mirrors the plant's skeleton
    b = build(scn)
    plant_skel = b.plant.skeleton
    for obj in _reachable(b.controller):
        assert not isinstance(obj, FlexibleJointPlant), f"{name} can reach the plant"
        assert obj is not plant_skel
        if type(obj).__name__ in ("Kinematics", "Dynamics"):
            assert obj._own_state, f"{name} holds a kinematic model that mirrors the plant"


def test_unknown_controller_types_are_rejected_with_suggestions(tmp_path, planar_yaml):
    from rlfj.errors import ScenarioError

    from .conftest import write_scenario

    planar_yaml["controller"] = {"type": "pd_gravty", "rate": 1000.0}
    p = write_scenario(tmp_path, planar_yaml)
    with pytest.raises(ScenarioError) as err:
        from rlfj.scenario.load import load_scenario

        load_scenario(p)
    (item,) = err.value.items
    assert item.path == "controller.type"
    assert "unknown controller type 'pd_gravty' (did you mean 'pd_gravity'?)" in item.message


def test_a_module_class_type_loads_the_class_and_its_spec_is_checked(tmp_path, planar_yaml):
    from rlfj.errors import ScenarioError

    from .conftest import write_scenario

    planar_yaml["controller"] = {
        "type": "rlfj_example_controller:TaskPD",
        "rate": 1000.0,
        "kp": 100.0,
        "kd": 10.0,
        "kv": 5.0,
    }
    planar_yaml["simulation"]["duration"] = 0.05
    p = write_scenario(tmp_path, planar_yaml)
    result = run_scenario(p, write_outputs=False)
    assert result.signal("F_task").shape[1] == 2
    planar_yaml["controller"]["kp"] = -1.0
    p = write_scenario(tmp_path, planar_yaml)
    with pytest.raises(ScenarioError, match="controller.kp"):
        run_scenario(p, write_outputs=False)
    planar_yaml["controller"]["type"] = "rlfj_example_controller:Nope"
    p = write_scenario(tmp_path, planar_yaml)
    with pytest.raises(ScenarioError, match="cannot load 'rlfj_example_controller:Nope'"):
        run_scenario(p, write_outputs=False)


def test_in_the_json_schema_a_controller_section_matches_one_member():
    from rlfj.controllers.base import BUILTIN_MODULES
    from rlfj.scenario.load import json_schema

    s = json_schema()
    members = [m["$ref"].rsplit("/", 1)[1] for m in s["properties"]["controller"]["oneOf"]]
    assert members[-1] == "PluginController"
    consts = set()
    for name in members[:-1]:
        t = s["$defs"][name]["properties"]["type"]
        consts.add(t.get("const", (t.get("enum") or [None])[0]))
    assert consts == set(BUILTIN_MODULES)
    plugin_type = s["$defs"]["PluginController"]["properties"]["type"]
    assert set(plugin_type["not"]["enum"]) == set(BUILTIN_MODULES)
