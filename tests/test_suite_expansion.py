"""extends, --set, sweeps (grid, zip, random), case names and keys, collecting, shards, resolve."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from rlfj.cli import cli
from rlfj.errors import ScenarioError, UsageError
from rlfj.scenario.load import load_scenario, parse_override
from rlfj.tools.suite.expansion import case_key, collect, expand, find_files, select_shard

from .conftest import ROBOTS, SCENARIOS

PLANAR = SCENARIOS / "planar2_circle.yaml"


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def child(tmp_path: Path, body: str, name: str = "child.yaml", sub: str = "sub") -> Path:
    """A scenario in tmp_path/sub that extends the shipped planar scenario."""
    return write(tmp_path / sub / name, f"extends: {PLANAR}\n{body}")


# --------------------------------------------------------------------------- extends


def test_extends_deep_merges_the_child_wins_and_lists_are_replaced(tmp_path):
    f = child(
        tmp_path,
        "name: child\ncontroller:\n  gains: {beta: 200.0}\n"
        "criteria:\n  - {name: t, type: error_ball, radius: 0.1}\n",
    )
    scn = load_scenario(f)
    base = load_scenario(PLANAR)
    g = scn.spec.controller.gains
    assert scn.spec.name == "child" and g.beta == 200.0
    assert g.k1 == base.spec.controller.gains.k1 and g.sigma == base.spec.controller.gains.sigma
    assert [c.name for c in scn.spec.criteria] == ["t"]  # the list is replaced, not merged
    assert scn.spec.trajectory == base.spec.trajectory
    # robot.urdf was relative to the base file: it still names the same file
    assert scn.resolve_path(scn.spec.robot.urdf) == (ROBOTS / "planar2.urdf").resolve()


def test_extends_is_relative_to_the_child_and_chains(tmp_path):
    shutil.copy(PLANAR, tmp_path / "base.yaml")
    (tmp_path / "robots").mkdir()
    shutil.copy(ROBOTS / "planar2.urdf", tmp_path / "robots" / "planar2.urdf")
    write(
        tmp_path / "base.yaml",
        (tmp_path / "base.yaml").read_text().replace("../robots/", "robots/"),
    )
    write(tmp_path / "a" / "mid.yaml", "extends: ../base.yaml\nsimulation: {duration: 1.0}\n")
    f = write(tmp_path / "a" / "b" / "leaf.yaml", "extends: ../mid.yaml\nname: leaf\n")
    scn = load_scenario(f)
    assert scn.spec.simulation.duration == 1.0 and scn.spec.simulation.dt == 1e-4
    assert scn.resolve_path(scn.spec.robot.urdf) == (tmp_path / "robots" / "planar2.urdf")


def test_extends_errors_keep_file_line_col(tmp_path):
    f = child(tmp_path, "name: child\ncontroller:\n  gains: {beta: 200.0, betta: 3}\n")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(f)
    [item] = exc.value.items
    assert item.format() == (
        f"{f}:4:24: controller.gains.betta: unknown key 'betta' (did you mean 'beta'?)"
    )


def test_an_error_in_the_base_is_reported_in_the_base_file(tmp_path):
    base = write(
        tmp_path / "base.yaml",
        PLANAR.read_text().replace("k1: 0.1", "k1: -0.1").replace("../robots/", f"{ROBOTS}/"),
    )
    f = write(tmp_path / "c.yaml", "extends: base.yaml\nname: c\n")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(f)
    [item] = exc.value.items
    line = next(i for i, t in enumerate(base.read_text().splitlines(), 1) if "k1: -0.1" in t)
    assert item.file == str(base) and item.line == line and item.path == "controller.gains.k1"


def test_extends_cycles_and_missing_bases_are_errors(tmp_path):
    write(tmp_path / "a.yaml", "extends: b.yaml\nname: a\n")
    write(tmp_path / "b.yaml", "extends: a.yaml\nname: b\n")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(tmp_path / "a.yaml")
    [item] = exc.value.items  # only the cycle: no flood of missing keys
    assert item.path == "extends" and "extends cycle: a.yaml -> b.yaml -> a.yaml" in item.message
    assert item.file.endswith("b.yaml") and (item.line, item.col) == (1, 10)
    write(tmp_path / "c.yaml", "name: c\nextends: nowhere.yaml\n")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(tmp_path / "c.yaml")
    [item] = exc.value.items
    assert (item.line, item.col, item.path) == (2, 10, "extends")
    assert "cannot extend 'nowhere.yaml': file not found" in item.message
    write(tmp_path / "d.yaml", "name: d\nextends: [x]\n")
    with pytest.raises(ScenarioError, match="expected the path of a base scenario file"):
        load_scenario(tmp_path / "d.yaml")


def test_files_without_extends_keep_their_hash():
    # extends and sweep are not part of the resolved scenario: existing hashes do not move
    scn = load_scenario(PLANAR)
    assert "extends" not in scn.resolved_yaml() and "sweep" not in scn.resolved_yaml()


# --------------------------------------------------------------------------- --set


def test_set_overrides_parse_values_as_yaml():
    scn = load_scenario(
        PLANAR,
        [
            "controller.gains.beta=[1e3, 2e3, 3e3]",
            "simulation.seed=7",
            "criteria.0.radius=0.01",
            "description=hello world",
        ],
    )
    assert scn.spec.controller.gains.beta == [1000.0, 2000.0, 3000.0]
    assert scn.spec.simulation.seed == 7 and scn.spec.criteria[0].radius == 0.01
    assert scn.spec.description == "hello world"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "controller.gains.k1=abc",
            "<overrides>: controller.gains.k1: expected a number, got 'abc'",
        ),
        ("controller.gains.kk=1", "<overrides>: controller.gains.kk: unknown key 'kk'"),
        (
            "criteria.9.radius=1",
            "<overrides>: criteria.9.radius: cannot set: criteria.9: no item 9",
        ),
        (
            "simulation.duration.x=1",
            "<overrides>: simulation.duration.x: cannot set: simulation.duration is 11.5, "
            "not a mapping",
        ),
        ("no-equals-sign", "<overrides>: expected key.path=value, got 'no-equals-sign'"),
        ("x=!!python/object:os.system", "YAML tag !!python/object:os.system is not allowed"),
    ],
)
def test_override_errors_name_the_overrides_and_key(override, message):
    """The library names the parameter (``<overrides>``); the CLI says ``--set`` (below)."""
    with pytest.raises(ScenarioError) as exc:
        load_scenario(PLANAR, [override])
    assert message in str(exc.value)


def test_run_and_validate_take_set(tmp_path):
    runner = CliRunner()
    res = runner.invoke(cli, ["validate", str(PLANAR), "--set", "controller.gains.beta=-1"])
    assert res.exit_code == 2
    assert "--set: controller.gains.beta: must be greater than 0, got -1" in res.output
    res = runner.invoke(cli, ["run", str(PLANAR), "--set", "simulation.dt=abc"])
    assert res.exit_code == 2 and "--set: simulation.dt: expected a number" in res.output
    assert parse_override("a.b=1").path == ("a", "b")


# --------------------------------------------------------------------------- sweeps


def sweep_file(tmp_path: Path, sweep: str, name: str = "sw") -> Path:
    return child(tmp_path, f"name: {name}\nsimulation: {{duration: 0.3}}\nsweep:\n{sweep}")


def test_grid_is_the_cartesian_product_with_names_that_say_the_values(tmp_path):
    f = sweep_file(
        tmp_path,
        "  grid:\n    controller.gains.beta: [200, 2000.0, 20000]\n"
        "    robot.joints.default.stiffness: [80.0, 1.0e2]\n",
    )
    cases = collect([f])
    assert [c.name for c in cases] == [
        "sw-beta_200-stiffness_80",
        "sw-beta_200-stiffness_100",
        "sw-beta_2000-stiffness_80",
        "sw-beta_2000-stiffness_100",
        "sw-beta_20000-stiffness_80",
        "sw-beta_20000-stiffness_100",
    ]
    c = cases[3]
    assert c.values == {"controller.gains.beta": 2000.0, "robot.joints.default.stiffness": 100.0}
    assert c.scenario.spec.controller.gains.beta == 2000.0
    assert c.scenario.spec.robot.joints.default.stiffness == 100.0
    assert c.scenario.spec.name == c.name and c.scenario.spec.sweep is None
    assert len({c.key for c in cases}) == 6


def test_zip_pairs_items_and_random_draws_are_seeded(tmp_path):
    f = sweep_file(
        tmp_path,
        "  zip:\n    controller.gains.beta: [200, 2000]\n    controller.gains.epsilon: [10, 1]\n",
    )
    cases = collect([f])
    assert [c.name for c in cases] == ["sw-beta_200-epsilon_10", "sw-beta_2000-epsilon_1"]
    assert cases[1].scenario.spec.controller.gains.epsilon == 1
    rnd = (
        "  random:\n    count: 4\n    seed: 3\n    params:\n"
        "      controller.gains.beta: {distribution: log_uniform, low: 100, high: 10000}\n"
        "      controller.gains.k2: {distribution: normal, mean: 2.0, std: 0.1}\n"
        "      simulation.duration: {distribution: uniform, low: 0.2, high: 0.4}\n"
    )
    a, b = collect([sweep_file(tmp_path, rnd)]), collect([sweep_file(tmp_path, rnd)])
    assert [c.values for c in a] == [c.values for c in b] and len(a) == 4
    rng = np.random.default_rng(3)
    beta0 = float(np.exp(rng.uniform(np.log(100), np.log(10000))))
    k20 = float(rng.normal(2.0, 0.1))
    assert a[0].values["controller.gains.beta"] == beta0
    assert a[0].values["controller.gains.k2"] == k20
    assert a[0].name == f"sw-r0-beta_{beta0:.4g}-k2_{k20:.4g}-duration_" + format(
        a[0].values["simulation.duration"], ".4g"
    )
    assert all(100 <= c.values["controller.gains.beta"] < 10000 for c in a)
    other_seed = collect([sweep_file(tmp_path, rnd.replace("seed: 3", "seed: 4"))])
    assert [c.values for c in other_seed] != [c.values for c in a]


def test_a_sweep_sets_expect_per_point_outside_the_name_and_values(tmp_path):
    f = sweep_file(
        tmp_path,
        "  zip:\n    controller.gains.beta: [200, 2000]\n    expect: [fail, pass]\n",
    )
    cases = collect([f])
    assert [c.name for c in cases] == ["sw-beta_200", "sw-beta_2000"]
    assert [c.values for c in cases] == [
        {"controller.gains.beta": 200},
        {"controller.gains.beta": 2000},
    ]
    assert [c.scenario.spec.expect for c in cases] == ["fail", "pass"]
    assert [c.scenario.spec.controller.gains.beta for c in cases] == [200, 2000]
    bad = sweep_file(tmp_path, "  zip:\n    controller.gains.beta: [200]\n    expect: [maybe]\n")
    (case,) = collect([bad])
    assert case.bad and "expect" in case.errors[0].format()


def test_the_shipped_beta_study_says_which_point_is_meant_to_miss():
    cases = collect([SCENARIOS / "sweeps" / "planar2_beta.yaml"])
    assert [(c.name, c.scenario.spec.expect) for c in cases] == [
        ("planar2_beta-beta_200", "fail"),
        ("planar2_beta-beta_2000", "pass"),
        ("planar2_beta-beta_20000", "pass"),
    ]


def test_validate_checks_every_sweep_point(tmp_path):
    f = sweep_file(tmp_path, "  grid:\n    controller.gains.beta: [200, -5]\n")
    res = CliRunner().invoke(cli, ["validate", str(f)])
    assert res.exit_code == 2
    assert f"{f}:6:34: controller.gains.beta: must be greater than 0, got -5" in res.output
    good = sweep_file(tmp_path, "  grid:\n    controller.gains.beta: [200, 5]\n", name="g")
    res = CliRunner().invoke(cli, ["validate", str(good), str(PLANAR)])
    assert res.exit_code == 0 and res.output == f"{good}: ok\n{PLANAR}: ok\n"


def test_a_bad_sweep_value_is_a_bad_case_at_its_list_item(tmp_path):
    f = sweep_file(tmp_path, "  grid:\n    controller.gains.beta: [200, -5, oops]\n")
    cases = collect([f])
    assert [c.bad for c in cases] == [False, True, True]
    [item] = cases[1].errors
    text = f.read_text().splitlines()
    line = next(i for i, t in enumerate(text, 1) if "[200, -5" in t)
    assert (item.file, item.line, item.col) == (str(f), line, text[line - 1].index("-5") + 1)
    assert item.path == "controller.gains.beta" and "must be greater than 0" in item.message
    f2 = sweep_file(tmp_path, "  grid:\n    controller.gains.betta: [1]\n")
    [bad] = collect([f2])
    assert "unknown key 'betta'" in bad.errors[0].message and bad.errors[0].line == 6


def test_sweep_schema_errors(tmp_path):
    f = sweep_file(
        tmp_path, "  zip:\n    controller.gains.beta: [1, 2]\n    controller.gains.epsilon: [1]\n"
    )
    [bad] = collect([f])
    assert bad.bad and "the lists must have equal lengths" in bad.errors[0].message
    f = sweep_file(tmp_path, "  grid: {}\n")
    assert "give 'grid', 'zip' and/or 'random'" in collect([f])[0].errors[0].message
    f = sweep_file(tmp_path, "  random: {count: 2, params: {a.b: {distribution: gamma}}}\n")
    assert "unknown distribution 'gamma'" in str(collect([f])[0].errors)


def test_case_key_ignores_names_and_file_locations_but_not_values(tmp_path):
    a = load_scenario(PLANAR)
    moved = tmp_path / "elsewhere" / "renamed.yaml"
    write(
        moved,
        PLANAR.read_text()
        .replace("../robots/planar2.urdf", str(ROBOTS / "planar2.urdf"))
        .replace("name: planar2_circle", "name: renamed"),
    )
    assert case_key(load_scenario(moved)) == case_key(a)
    assert case_key(load_scenario(PLANAR, ["controller.gains.beta=200"])) != case_key(a)
    # the robot file's contents are part of the key
    urdf = tmp_path / "robot.urdf"
    urdf.write_text((ROBOTS / "planar2.urdf").read_text() + "\n<!-- changed -->\n")
    write(moved, moved.read_text().replace(str(ROBOTS / "planar2.urdf"), str(urdf)))
    assert case_key(load_scenario(moved)) != case_key(a)


def test_collect_directories_globs_shards_and_unique_names(tmp_path):
    write(tmp_path / "d" / "one.yaml", f"extends: {PLANAR}\nname: same\n")
    write(tmp_path / "d" / "deeper" / "two.yml", f"extends: {PLANAR}\nname: same\n")
    write(tmp_path / "d" / "_base.yaml", "name: partial\n")  # a base: skipped in directories
    write(tmp_path / "d" / "notes.txt", "not a scenario")
    assert [p.name for p in find_files([tmp_path / "d"])] == ["two.yml", "one.yaml"]
    assert [p.name for p in find_files([str(tmp_path / "d" / "*.yaml")])] == [
        "_base.yaml",
        "one.yaml",
    ]
    cases = collect([tmp_path / "d", tmp_path / "d" / "one.yaml", tmp_path / "missing.yaml"])
    assert [c.name for c in cases] == ["same", "same-2", "missing"]
    assert cases[2].bad and "file not found" in cases[2].errors[0].message
    assert [c.name for c in select_shard(cases, "1/2")] == ["same", "missing"]
    assert [c.name for c in select_shard(cases, "2/2")] == ["same-2"]
    with pytest.raises(UsageError):
        select_shard(cases, "3/2")
    with pytest.raises(UsageError, match="no scenario files"):
        find_files([tmp_path / "d" / "deeper" / "*.json"])


def test_resolve_prints_the_frozen_cases(tmp_path):
    f = sweep_file(tmp_path, "  grid:\n    controller.gains.beta: [200, 2000]\n")
    res = CliRunner().invoke(cli, ["resolve", str(f), "--set", "simulation.seed=5"])
    assert res.exit_code == 0, res.output
    docs = list(yaml.safe_load_all(res.output))
    assert [d["name"] for d in docs] == ["sw-beta_200", "sw-beta_2000"]
    assert [d["controller"]["gains"]["beta"] for d in docs] == [200.0, 2000.0]
    assert all(d["simulation"]["duration"] == 0.3 and d["simulation"]["seed"] == 5 for d in docs)
    assert "sweep" not in docs[0] and "extends" not in docs[0]
    assert docs[0]["controller"]["gains"]["lambda"] == 50.0  # defaults and aliases resolved
    assert f"# key {expand(load_scenario(f, ['simulation.seed=5']))[0].key}" in res.output
    bad = sweep_file(tmp_path, "  grid:\n    controller.gains.beta: [abc]\n")
    res = CliRunner().invoke(cli, ["resolve", str(bad)])
    assert res.exit_code == 2 and f"{bad}:6:29: controller.gains.beta: expected" in res.output


def test_run_refuses_a_sweep(tmp_path):
    f = sweep_file(tmp_path, "  grid:\n    controller.gains.beta: [200, 2000]\n")
    res = CliRunner().invoke(cli, ["run", str(f)])
    assert res.exit_code == 2 and "has a sweep of 2 cases; run them with `rlfj suite" in res.output


def test_a_single_run_of_a_sweep_is_a_library_error_that_names_no_command(tmp_path):
    from rlfj.errors import SweepNotAllowedError
    from rlfj.scenario.single import single_scenario

    f = sweep_file(tmp_path, "  grid:\n    controller.gains.beta: [200, 2000, 20000]\n")
    with pytest.raises(SweepNotAllowedError) as info:
        single_scenario(f)
    assert (info.value.path, info.value.cases) == (str(f), 3)
    assert "rlfj suite" not in str(info.value) and "--" not in str(info.value)
    assert single_scenario(PLANAR).spec.sweep is None


def test_the_shipped_beta_sweep_resolves():
    cases = collect([SCENARIOS / "sweeps" / "planar2_beta.yaml"])
    assert [c.values["controller.gains.beta"] for c in cases] == [200.0, 2000.0, 20000.0]
    assert all(not c.bad for c in cases)
    # the sweep file raises k_a (see its comment) and restates both criteria
    assert all(c.scenario.spec.controller.gains.ka == 5.0 for c in cases)
    assert [k.name for k in cases[0].scenario.spec.criteria] == ["tracking", "torque"]


def test_a_wall_timeout_is_a_budget_not_part_of_the_key(monkeypatch):
    from rlfj.tools.suite.executors import case_limit_s

    a = load_scenario(PLANAR)
    b = load_scenario(PLANAR, ["simulation.wall_timeout=5"])
    assert case_key(a) == case_key(b)
    [case] = expand(b)
    assert case_limit_s(case, 100.0) == 5.0 and case_limit_s(case, 2.0) == 2.0
    monkeypatch.delenv("RLFJ_CASE_TIMEOUT_S", raising=False)
    assert case_limit_s(expand(a)[0], None) == 60.0 + 40.0 * 11.5
    monkeypatch.setenv("RLFJ_CASE_TIMEOUT_S", "12")
    assert case_limit_s(expand(a)[0], None) == 12.0
