"""Tests of rlfj.scenario.load: YAML with positions, schema errors as FILE:LINE:COL lines.

Every bad scenario is the shipped ``scenarios/planar2_circle.yaml`` with one edit, written to
``tmp_path/scenarios/`` beside a copy of ``robots/planar2.urdf`` so that the relative URDF path and
every line and column of the shipped file stay valid. Line numbers below refer to that file:

    1 name, 4 robot.urdf, 7 robot.joints.default, 15-21 trajectory (17 radius), 22 controller,
    26 controller.gains (flow mapping; k1 at column 11), 28 simulation, 31-33 criteria
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from rlfj.errors import ScenarioError
from rlfj.scenario.load import (
    MAX_ALIAS_NODES,
    MAX_DEPTH,
    MAX_FILE_BYTES,
    Scenario,
    json_schema,
    load_scenario,
    load_scenario_text,
    parse_yaml,
    spec_sha256,
    validate_files,
)

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "scenarios" / "planar2_circle.yaml"
BASE = SHIPPED.read_text()
GAINS_FIELDS = "b, beta, epsilon, f0, gamma, k1, k2, ka, lambda, sigma"


@pytest.fixture
def write(tmp_path: Path):
    """write(old, new, ...) -> the shipped scenario with each ``old`` replaced by ``new``."""
    (tmp_path / "robots").mkdir()
    shutil.copy(ROOT / "robots" / "planar2.urdf", tmp_path / "robots" / "planar2.urdf")
    (tmp_path / "scenarios").mkdir()

    def _write(*edits: str, text: str | None = None, name: str = "s.yaml") -> Path:
        body = BASE if text is None else text
        for old, new in zip(edits[::2], edits[1::2], strict=True):
            assert body.count(old) == 1, f"edit target not unique: {old!r}"
            body = body.replace(old, new)
        p = tmp_path / "scenarios" / name
        p.write_text(body)
        return p

    return _write


def errors(path: Path) -> list[str]:
    """The formatted error lines of loading ``path``, with the file shown as ``F``."""
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    lines = [item.format() for item in info.value.items]
    assert str(info.value) == "\n".join(lines)
    return [line.replace(str(path), "F", 1) for line in lines]


# --------------------------------------------------------------------------- valid files


def test_shipped_scenario_loads():
    sc = load_scenario(SHIPPED)
    assert isinstance(sc, Scenario)
    assert sc.spec.name == "planar2_circle"
    assert sc.spec.controller.gains.lambda_ == 50.0
    assert sc.spec.robot.gravity == (0.0, -9.81, 0.0)
    assert [c.name for c in sc.spec.criteria] == ["tracking", "torque"]
    assert sc.path == SHIPPED.resolve() and sc.text == BASE
    assert sc.resolve_path(sc.spec.robot.urdf) == (ROOT / "robots" / "planar2.urdf").resolve()
    assert sc.sha256 == spec_sha256(sc.spec) and len(sc.sha256) == 64
    assert validate_files([SHIPPED]) == []


def test_sha256_is_of_the_spec_not_the_text(write):
    """Comments, flow style and written-out defaults do not change the hash; a value does."""
    same = write(
        "  radius: 0.3\n",
        "  radius: 3.0e-1   # the same number\n",
        "start_angle: 0.0",
        "start_angle: 0",
    )
    assert load_scenario(same).sha256 == load_scenario(SHIPPED).sha256
    other = write("radius: 0.3", "radius: 0.31", name="other.yaml")
    assert load_scenario(other).sha256 != load_scenario(SHIPPED).sha256


def test_anchors_aliases_and_merge_keys_work(write):
    p = write(
        "{stiffness: 100.0,",
        "{stiffness: &k 100.0,",
        "nominal_stiffness: 100.0",
        "nominal_stiffness: *k",
        "  - {name: tracking, type: error_ball, after: 5.0, radius: 0.002}",
        "  - &ball {name: tracking, type: error_ball, after: 5.0, radius: 0.002}\n"
        "  - {<<: *ball, name: late, after: 5.5}",
    )
    spec = load_scenario(p).spec
    assert spec.controller.nominal_stiffness == 100.0
    late = spec.criteria[1]
    assert (late.name, late.type, late.after, late.radius) == ("late", "error_ball", 5.5, 0.002)


# --------------------------------------------------------------------------- schema errors


def test_unknown_top_level_key(write):
    p = write("description:", "nmae: x\ndescription:")
    assert errors(p) == ["F:2:1: nmae: unknown key 'nmae' (did you mean 'name'?)"]


def test_unknown_nested_key_in_flow_mapping(write):
    p = write("k1: 0.1,", "k1: 0.1, k3: 1.0,")
    assert errors(p) == [f"F:26:20: controller.gains.k3: unknown key 'k3' (valid: {GAINS_FIELDS})"]


def test_unknown_key_in_union_member_and_list_item(write):
    p = write("  ramp: 2.0", "  ramps: 2.0", "max_abs: 1000.0", "max_ab: 1000.0")
    assert errors(p) == [
        "F:20:3: trajectory.ramps: unknown key 'ramps' (did you mean 'ramp'?)",
        "F:33:5: criteria.1.max_abs: required key 'max_abs' is missing",
        "F:33:51: criteria.1.max_ab: unknown key 'max_ab' (did you mean 'max_abs'?)",
    ]


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        (
            "{stifness: 80.0}",
            "F:8:10: robot.joints.j2.stifness: unknown key 'stifness' (did you mean 'stiffness'?)",
        ),
        ("{damping: x}", "F:8:19: robot.joints.j2.damping: expected a number, got 'x'"),
        ("5", "F:8:9: robot.joints.j2: expected a mapping, got 5"),
    ],
)
def test_errors_in_joint_overrides(write, override, expected):
    """Overrides are validated by a validator of ``Joints`` whose errors lose the joint name; the
    loader finds it again. (That validator also stops at the first bad override.)"""
    p = write("    # per-joint", f"    j2: {override}\n    # per-joint")
    assert errors(p) == [expected]


def test_wrong_types_name_the_value(write):
    p = write(
        "radius: 0.3",
        "radius: abc",
        "duration: 11.5",
        "duration: [11.5]",
        "task:\n  frame: ee",
        "task:\n  frame: {link: ee}",
    )
    assert errors(p) == [
        "F:12:10: task.frame: expected a string, got a mapping",
        "F:17:11: trajectory.radius: expected a number, got 'abc'",
        "F:29:13: simulation.duration: expected a number, got a list",
    ]


def test_constraint_errors_name_the_value(write):
    p = write(
        "radius: 0.3",
        "radius: -0.3",
        "coordinates: [x, y]",
        "coordinates: [x, yy]",
        "duration: 11.5",
        "duration: .inf",
        "gravity: [0.0, -9.81, 0.0]",
        "gravity: [0.0, -9.81]",
        "center: [1.2, 0.6]",
        "center: [1.2, 0.6, 0.0]",
    )
    assert errors(p) == [
        "F:5:12: robot.gravity: expected 3 values, got 2",
        "F:13:20: task.coordinates.1: unknown value 'yy' (did you mean 'y'?)",
        "F:16:11: trajectory.center: expected 2 values, got 3",
        "F:17:11: trajectory.radius: must be greater than 0, got -0.3",
        "F:29:13: simulation.duration: must be a finite number, got .inf",
    ]


def test_scalar_or_list_gains_get_one_clear_error(write):
    p = write("sigma: [0.1, 0.1, 0.1]", "sigma: abc", "beta: [2000.0, 2000.0, 2000.0]", "beta: -1")
    assert errors(p) == [
        "F:27:18: controller.gains.sigma: expected a number or a list, got 'abc'",
        "F:27:29: controller.gains.beta: must be greater than 0, got -1",
    ]
    p = write("sigma: [0.1, 0.1, 0.1]", "sigma: [0.1, -1, 0.1]", name="list.yaml")
    assert errors(p) == ["F:27:24: controller.gains.sigma.1: must be greater than 0, got -1"]


def test_bad_type_tag(write):
    p = write("type: circle", "type: circel")
    assert errors(p) == ["F:15:9: trajectory.type: unknown type 'circel' (did you mean 'circle'?)"]
    p = write("type: circle", "type: [circle]", name="list.yaml")
    assert errors(p) == [
        "F:15:9: trajectory.type: expected one of: circle, figure_eight, waypoints, recorded, got "
        "a list"
    ]
    p = write("  type: circle\n", "", name="no_type.yaml")
    assert errors(p) == [
        "F:15:3: trajectory.type: required key 'type' is missing "
        "(one of: circle, figure_eight, waypoints, recorded)"
    ]


def test_missing_required_keys(write):
    p = write("k2: 2.0, ", "", "simulation:\n  duration: 11.5\n  dt: 1.0e-4\n", "")
    assert errors(p) == [
        "F:1:1: simulation: required key 'simulation' is missing",
        "F:26:10: controller.gains.k2: required key 'k2' is missing",
    ]


def test_lambda_is_shown_by_its_alias(write):
    p = write("lambda: 50.0", "lambda: -50.0")
    assert errors(p) == ["F:26:73: controller.gains.lambda: must be greater than 0, got -50.0"]
    p = write("lambda: 50.0", "lamda: 50.0", name="typo.yaml")
    assert errors(p) == [
        "F:26:10: controller.gains.lambda: required key 'lambda' is missing",
        "F:26:65: controller.gains.lamda: unknown key 'lamda' (did you mean 'lambda'?)",
    ]


def test_model_level_check_is_reported_at_the_key_it_names(write):
    p = write("dt: 1.0e-4", "dt: 3.0e-4")
    (line,) = errors(p)
    assert line.startswith("F:24:9: controller.rate: 10000 Hz must divide the physics rate")


def test_duplicate_criterion_name_is_reported_at_the_second_one(write):
    p = write("{name: torque,", "{name: tracking,")
    (line,) = errors(p)
    assert line.startswith("F:33:12: criteria.1.name: criterion name 'tracking' is used twice")


def test_booleans_and_strings_are_not_numbers(write):
    p = write("k1: 0.1", "k1: yes")
    (line,) = errors(p)
    assert "controller.gains.k1" in line
    p = write("k1: 0.1", 'k1: "0.1"')
    (line,) = errors(p)
    assert "controller.gains.k1" in line


def test_joint_override_errors_name_the_joint(write):
    p = write("    # per-joint override", "    j2: {stifness: 80.0}\n    # per-joint override")
    (line,) = errors(p)
    assert ": robot.joints.j2.stifness: unknown key 'stifness'" in line


def test_several_errors_at_once_sorted_by_position(write):
    p = write(
        "name: planar2_circle",
        "name: my scenario",
        "urdf: ../robots/planar2.urdf",
        "urdf: ../robots/nope.urdf",
        "radius: 0.3",
        "radius: big",
        "k1: 0.1, ",
        "",
        "max_abs: 1000.0}",
        "max_abs: 1000.0, colour: red}",
    )
    urdf = p.parent.parent / "robots" / "nope.urdf"
    assert errors(p) == [
        r"F:1:7: name: 'my scenario' does not match the pattern ^[A-Za-z0-9_.\-]+$",
        f"F:4:9: robot.urdf: file not found: {urdf}",
        "F:17:11: trajectory.radius: expected a number, got 'big'",
        "F:26:10: controller.gains.k1: required key 'k1' is missing",
        "F:33:68: criteria.1.colour: unknown key 'colour' (valid: after, before, max_abs, name, "
        "signal, type)",
    ]


# --------------------------------------------------------------------------- YAML 1.1 surprises


@pytest.mark.parametrize(
    ("text", "value"),
    [
        # an exponent without a dot, or unsigned: YAML 1.1 says text, we read floats
        ("1e3", 1000.0),
        ("1E-4", 1e-4),
        ("+5e+2", 500.0),
        ("-2e3", -2000.0),
        ("1.0e3", 1000.0),
        (".5e3", 500.0),
        ("1.0e-4", 1e-4),
        ("e3", "e3"),
        ("1e", "1e"),
        ("'1e3'", "1e3"),
        # kept as YAML 1.1 has them
        ("no", False),
        ("No", False),
        ("off", False),
        ("yes", True),
        ("on", True),
        ("'no'", "no"),
        ("~", None),
        ("", None),
        ("010", 8),
        ("0x1f", 31),
        ("1_000", 1000),
        ("1:30", 90),
        (".inf", float("inf")),
        # dates stay text (no datetime objects in a scenario)
        ("2024-01-01", "2024-01-01"),
    ],
)
def test_yaml_scalars(text, value):
    got = parse_yaml(f"a: {text}")["a"]
    assert got == value and type(got) is type(value)


def test_exponent_floats_validate(write):
    sc = load_scenario(write("dt: 1.0e-4", "dt: 1e-4", "rate: 10000.0", "rate: 1E4"))
    assert sc.spec.simulation.dt == 1e-4 and sc.spec.controller.rate == 10000.0
    assert sc.sha256 == load_scenario(SHIPPED).sha256


def test_yaml_1_1_booleans_and_numbers_give_clear_errors(write):
    p = write("name: planar2_circle", "name: no", "frame: ee", "frame: 1e3")
    assert errors(p) == [
        "F:1:7: name: expected a string, got no (YAML 1.1 reads a bare no as the boolean false; "
        "write 'no' in quotes for the text)",
        "F:12:10: task.frame: expected a string, got the number 1e3 "
        "(write '1e3' in quotes for the text)",
    ]
    assert (
        load_scenario(write("name: planar2_circle", "name: 'no'", name="q.yaml")).spec.name == "no"
    )


def test_non_string_key(write):
    p = write("description:", "on: 1\ndescription:")
    assert errors(p) == [
        "F:2:1: a key must be a string, got on (YAML 1.1 reads a bare on as the boolean true; "
        "write 'on' in quotes for the text)"
    ]


# --------------------------------------------------------------------------- YAML structure


def test_duplicate_keys(write):
    p = write("  radius: 0.3\n", "  radius: 0.3\n  radius: 0.4\n", "k1: 0.1,", "k1: 0.1, k1: 0.2,")
    assert errors(p) == [
        "F:18:3: trajectory.radius: duplicate key 'radius' (lines 17 and 18)",
        "F:27:20: controller.gains.k1: duplicate key 'k1' (twice on line 27)",
    ]


def test_duplicate_top_level_key(write):
    p = write(text=BASE + "name: again\n")
    assert errors(p) == ["F:34:1: name: duplicate key 'name' (lines 1 and 34)"]


def test_yaml_syntax_errors(write):
    p = write("center: [1.2, 0.6]", "center: [1.2, 0.6")
    assert errors(p) == [
        "F:17:9: YAML syntax error: expected ',' or ']', but got ':' "
        "(while parsing a flow sequence started on line 16)"
    ]
    p = write("  radius: 0.3\n", "  radius: 0.3\n\tramp: 1\n", name="tab.yaml")
    assert errors(p) == [
        "F:18:1: YAML syntax error: found character '\\t' that cannot start any token"
    ]
    p = write(text="a: 1\n---\nb: 2\n", name="two.yaml")
    assert errors(p) == [
        "F:2:1: expected a single document in the stream, but found another document"
    ]
    p = write(text="a: *nowhere\n", name="alias.yaml")
    assert errors(p) == ["F:1:4: found undefined alias 'nowhere'"]


@pytest.mark.parametrize(
    ("value", "tag"),
    [
        ("!!python/object/apply:os.system ['touch pwned']", "!!python/object/apply:os.system"),
        ("!!python/name:os.system", "!!python/name:os.system"),
        ("!!python/tuple [1, 2]", "!!python/tuple"),
    ],
)
def test_python_tags_are_rejected(write, tmp_path, value, tag):
    p = write("dt: 1.0e-4", f"dt: {value}")
    assert errors(p) == [
        f"F:30:7: simulation.dt: YAML tag {tag} is not allowed (python tags could run code); "
        "a scenario holds only plain mappings, lists, strings, numbers, booleans and null"
    ]
    assert not (tmp_path / "scenarios" / "pwned").exists() and not Path("pwned").exists()


def test_other_tags(write):
    p = write("frame: ee", "frame: !link ee", "radius: 0.3", "radius: !!binary AAEC")
    assert errors(p) == [
        "F:12:10: task.frame: YAML tag !link is not allowed; a scenario holds only plain mappings, "
        "lists, strings, numbers, booleans and null",
        "F:17:11: trajectory.radius: YAML tag !!binary is not allowed; a scenario holds only plain "
        "mappings, lists, strings, numbers, booleans and null",
    ]
    p = write("frame: ee", "frame: !!str ee", "radius: 0.3", "radius: !!float 0.3", name="ok.yaml")
    assert load_scenario(p).sha256 == load_scenario(SHIPPED).sha256
    p = write("radius: 0.3", "radius: !!float big", name="bad.yaml")
    assert errors(p) == ["F:17:11: trajectory.radius: cannot read 'big' as !!float"]


def test_alias_bomb_is_rejected(write):
    """Nine levels of nine aliases would expand to 9**9 (~387 million) strings."""
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, 10):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    p = write(text="\n".join(lines) + "\n", name="bomb.yaml")
    (line,) = errors(p)
    assert line.startswith(f"F:9:5: aliases expand the document by more than {MAX_ALIAS_NODES}")
    assert "billion laughs" in line


def test_recursive_alias_and_deep_nesting(write):
    p = write(text="a: &a [1, *a]\n", name="loop.yaml")
    assert errors(p) == ["F:1:4: recursive alias: this anchor contains itself"]
    deep = "[" * (MAX_DEPTH + 5) + "]" * (MAX_DEPTH + 5)
    p = write("description:", f"description: {deep}\nx:", name="deep.yaml")
    assert errors(p) == [f"F:2:{13 + MAX_DEPTH}: nesting is deeper than {MAX_DEPTH} levels"]


def test_top_level_must_be_a_mapping(write):
    p = write(text="- name: a\n- name: b\n", name="list.yaml")
    assert errors(p) == ["F:1:1: the top level must be a mapping of scenario keys, got a list"]
    p = write(text="# nothing but a comment\n", name="empty.yaml")
    assert errors(p) == ["F: the file is empty: expected a mapping of scenario keys"]


# --------------------------------------------------------------------------- files


def test_missing_file(tmp_path):
    p = tmp_path / "nope.yaml"
    assert errors(p) == ["F: file not found"]
    assert errors(tmp_path) == ["F: is a directory, not a scenario file"]


def test_big_file_is_rejected(write):
    p = write(text=BASE + ("#" * 1023 + "\n") * (MAX_FILE_BYTES // 1024), name="big.yaml")
    size = p.stat().st_size
    assert size > MAX_FILE_BYTES
    assert errors(p) == [f"F: file is too large ({size} bytes; the limit is 2 MiB)"]


def test_not_utf8(write):
    p = write(name="latin1.yaml")
    p.write_bytes(BASE.replace("paper's", "papers\xe9").encode("latin-1"))
    assert errors(p) == ["F:2: not UTF-8 text (byte 0xe9 cannot be decoded)"]


def test_missing_urdf_file(write):
    p = write("urdf: ../robots/planar2.urdf", "urdf: ../robots/planar3.urdf")
    missing = p.parent.parent / "robots" / "planar3.urdf"
    assert errors(p) == [f"F:4:9: robot.urdf: file not found: {missing}"]
    p = write("urdf: ../robots/planar2.urdf", "urdf: ../robots", name="dir.yaml")
    assert errors(p) == [f"F:4:9: robot.urdf: not a file: {p.parent.parent / 'robots'}"]


def test_urdf_path_is_relative_to_the_scenario_file(write, tmp_path, monkeypatch):
    p = write()
    monkeypatch.chdir(tmp_path / "robots")  # not the scenario's directory
    assert load_scenario(p).resolve_path("../robots/planar2.urdf").is_file()


def test_package_directories_must_exist(write):
    p = write(
        "  gravity:", "  packages: {here: ../robots, gone: ../meshes}\n  gravity:", name="pk.yaml"
    )
    assert errors(p) == [
        f"F:5:37: robot.packages.gone: directory not found: {p.parent.parent / 'meshes'}"
    ]


def test_load_scenario_text_uses_the_path_for_messages_and_relative_files():
    sc = load_scenario_text(BASE, SHIPPED)
    assert sc.sha256 == load_scenario(SHIPPED).sha256
    with pytest.raises(ScenarioError) as info:
        load_scenario_text(BASE.replace("radius: 0.3", "radius: x"), "some/where.yaml")
    assert [i.format() for i in info.value.items][-1] == (
        "some/where.yaml:17:11: trajectory.radius: expected a number, got 'x'"
    )


# --------------------------------------------------------------------------- CLI helpers


def test_validate_files_collects_every_file(write, tmp_path):
    good = write(name="good.yaml")
    bad = write("radius: 0.3", "radius: -1", "ramp: 2.0", "ramp: soon", name="bad.yaml")
    items = validate_files([good, bad, tmp_path / "missing.yaml"])
    assert [(i.file, i.line, i.path) for i in items] == [
        (str(bad), 17, "trajectory.radius"),
        (str(bad), 20, "trajectory.ramp"),
        (str(tmp_path / "missing.yaml"), None, ""),
    ]
    assert validate_files([good, SHIPPED]) == []


def test_json_schema():
    s = json_schema()
    assert s["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert s["title"] == "rlfj scenario"
    assert {"name", "robot", "task", "trajectory", "controller", "simulation", "criteria"} <= set(
        s["properties"]
    )
    assert set(s["required"]) >= {"name", "robot", "task", "controller", "simulation"}
    gains = s["$defs"]["CGGains"]["properties"]
    assert "lambda" in gains and "lambda_" not in gains
    assert s["$defs"]["Robot"]["additionalProperties"] is False
    json.dumps(s)  # plain JSON


def test_every_single_line_deletion_gives_a_positioned_error_or_a_scenario(write):
    """A cheap mutation sweep: no edit of the shipped file may escape as anything but a
    ScenarioError whose items all carry a line (the hypothesis fuzz of issue 9 goes further)."""
    lines = BASE.splitlines(keepends=True)
    for i in range(len(lines)):
        for mutated in (lines[:i] + lines[i + 1 :], [*lines[:i], lines[i].replace(":", " :", 1)]):
            p = write(text="".join(mutated), name=f"m{i}.yaml")
            try:
                load_scenario(p)
            except ScenarioError as exc:
                assert exc.items and all(item.line is not None for item in exc.items), exc
