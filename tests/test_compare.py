"""Cross-controller comparison: the library (figures checked against the recorded signals), the
HTML page, and ``rlfj compare`` in its three forms."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from rlfj.cli import cli
from rlfj.scenario.load import load_scenario
from rlfj.tools.compare import (
    METRICS,
    Comparison,
    compare_controllers,
    compare_run_dirs,
    controller_section,
    figures,
    write_comparison,
)

from .conftest import SCENARIOS

WRONG = SCENARIOS / "compare" / "planar2_wrong_model"


def test_figures_against_hand_computed_values():
    t = np.arange(5) * 0.1
    e = np.array([0.0, 3.0, 4.0, 1.0, 2.0])
    u = np.array([[1.0, -2.0], [0.0, 0.0], [3.0, 0.0], [0.0, -4.0], [1.0, 1.0]])
    crit = [{"type": "signal_bound", "value": 9.0}, {"type": "error_ball", "value": 2.5}]
    f = figures(t, e, u, crit, (12.0, 20.0))
    assert f["rms_error"] == pytest.approx(np.sqrt(30.0 / 5))
    assert (f["max_error"], f["final_error"], f["error_ball"]) == (4.0, 2.0, 2.5)
    assert f["max_abs_u"] == 4.0
    assert f["effort"] == pytest.approx((5 + 9 + 16 + 2) * 0.1)  # sum ||u_k||^2 / rate
    assert (f["update_us"], f["update_us_p95"]) == (12.0, 20.0)
    # no error_ball criterion: max ||e|| over the last quarter of the run
    assert figures(t, e, u, [])["error_ball"] == 2.0


@pytest.fixture(scope="module")
def comparison() -> Comparison:
    return compare_controllers(
        WRONG / "pd_gravity.yaml",
        ["pd_gravity", "feedback_linearization", "rigid_pbac"],
        duration=0.4,
    )


def test_one_scenario_under_several_controllers(comparison):
    labels = [e.label for e in comparison.entries]
    assert labels == ["pd_gravity", "feedback_linearization", "rigid_pbac"]
    pd, fl, rigid = comparison.entries
    for e in comparison.entries:
        assert set(METRICS) <= set(e.metrics)
        assert e.metrics["update_us"] is not None and e.metrics["update_us"] > 0
        assert "replay differs" not in e.message  # the timing replay reproduced the commands
        assert e.metrics["max_error"] == pytest.approx(float(np.max(e.e_norm)))
    # the scenario's wrong model is handed to the other model-based controller too
    scn = load_scenario(WRONG / "pd_gravity.yaml")
    _, section = controller_section(scn, "feedback_linearization")
    assert section["model"]["joints"]["default"]["stiffness"] == 70.0
    assert "model" not in controller_section(scn, "rigid_pbac")[1]
    # ignoring the flexibility costs far more than a wrong model
    assert rigid.metrics["max_abs_u"] > 100 * pd.metrics["max_abs_u"]
    table = comparison.table()
    assert table.splitlines()[0].split()[:3] == ["run", "controller", "status"]
    assert "µs/update" in table and "∫u² dt" in table


def test_the_html_page_is_self_contained_with_both_plots(comparison, tmp_path):
    paths = write_comparison(comparison, tmp_path)
    page = paths["html"].read_text()
    assert page.count("<svg") == 2
    # nothing is fetched: no scripts, stylesheets, images or links to elsewhere
    for pattern in ("<script", "<link", "<img", 'src="', 'href="http'):
        assert pattern not in page
    data = json.loads(paths["json"].read_text())
    assert [e["label"] for e in data["entries"]] == [
        "pd_gravity",
        "feedback_linearization",
        "rigid_pbac",
    ]
    assert data["deltas"][0]["metric"] == "rms_error"
    assert paths["md"].read_text().startswith("# ")


def test_cli_compare_a_scenario_across_controllers(tmp_path):
    runner = CliRunner()
    out = tmp_path / "cmp"
    res = runner.invoke(
        cli,
        [
            "compare",
            str(SCENARIOS / "compare" / "pd_gravity_circle.yaml"),
            "--controller",
            "pd_gravity,singular_perturbation",
            "--duration",
            "0.3",
            "--no-timing",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert lines[0].split()[0] == "run"
    assert lines[1].split()[:2] == ["pd_gravity", "pd_gravity"]
    assert lines[2].split()[:2] == ["singular_perturbation", "singular_perturbation"]
    assert lines[-1] == f"wrote {out / 'compare.html'}"
    assert (out / "compare.json").is_file()


def test_cli_compare_two_run_dirs_prints_deltas(tmp_path):
    from rlfj.runner import run_scenario

    dirs = []
    for name in ("pd_gravity", "singular_perturbation"):
        d = tmp_path / name
        scn = load_scenario(SCENARIOS / "compare" / "planar2_exact" / f"{name}.yaml")
        from rlfj.tools.compare import _with_duration

        run_scenario(_with_duration(scn, 0.3), d, report=False)
        dirs.append(d)
    cmp = compare_run_dirs(dirs)
    assert [e.controller for e in cmp.entries] == ["pd_gravity", "singular_perturbation"]
    assert cmp.entries[0].metrics["update_us"] is None  # not measured for finished runs
    res = CliRunner().invoke(cli, ["compare", *map(str, dirs), "--out", str(tmp_path / "c")])
    assert res.exit_code == 0, res.output
    assert "change singular_perturbation vs pd_gravity:" in res.output
    assert "rms ||e||" in res.output.split("change")[1]
    assert (tmp_path / "c" / "compare.html").read_text().count("<svg") == 2


@pytest.mark.parametrize(
    "args, message",
    [
        (["one.yaml"], "give two or more run folders or scenario files"),
        (["a.yaml", "b.yaml", "--controller", "pd_gravity"], "exactly one SCENARIO"),
    ],
)
def test_cli_compare_usage_errors_exit_2(args, message, tmp_path):
    for a in args:
        if a.endswith(".yaml"):
            (tmp_path / a).write_text("name: x\n")
    res = CliRunner().invoke(
        cli, ["compare", *[str(tmp_path / a) if a.endswith(".yaml") else a for a in args]]
    )
    assert res.exit_code == 2
    assert message in res.output


def test_cli_compare_unknown_controller_exits_2():
    res = CliRunner().invoke(
        cli, ["compare", str(SCENARIOS / "planar2_circle.yaml"), "--controller", "pd_gravty"]
    )
    assert res.exit_code == 2
    assert "did you mean 'pd_gravity'" in res.output


def test_a_controller_without_an_example_config_needs_a_file(monkeypatch):
    from rlfj.controllers.base import controller_factory
    from rlfj.errors import NoExampleConfigError

    plain = type("Plain", (controller_factory("pd_gravity"),), {})
    monkeypatch.setattr(plain, "example_config", classmethod(lambda cls: None))
    monkeypatch.setattr("rlfj.controllers.base.controller_factory", lambda name: plain)
    scn = load_scenario(SCENARIOS / "compare" / "pd_gravity_circle.yaml")
    with pytest.raises(NoExampleConfigError) as info:
        controller_section(scn, "plain")
    assert info.value.controller == "plain" and info.value.option == "controller"
    assert "--controller" not in str(info.value)
    res = CliRunner().invoke(
        cli, ["compare", str(SCENARIOS / "planar2_circle.yaml"), "--controller", "plain"]
    )
    assert res.exit_code == 2
    assert res.output == (
        "error: controller 'plain' has no example_config(); pass --controller plain=FILE "
        "with a controller section\n"
    )


def test_cli_compare_scenario_files_as_written(tmp_path):
    files = [
        SCENARIOS / "compare" / "planar2_exact" / f"{n}.yaml" for n in ("pd_gravity", "rigid_pbac")
    ]
    res = CliRunner().invoke(
        cli,
        ["compare", *map(str, files), "--duration", "0.3", "--no-timing", "--out", str(tmp_path)],
    )
    assert res.exit_code == 0, res.output
    rows = [line.split() for line in res.output.splitlines()[1:3]]
    assert [r[0] for r in rows] == ["planar2_exact_pd_gravity", "planar2_exact_rigid_pbac"]
    # rigid_pbac is expected to fail: it does, so it is not flagged
    assert rows[1][2] in ("failed", "diverged") and "(!)" not in rows[1]
    data = json.loads((tmp_path / "compare.json").read_text())
    assert [e["as_expected"] for e in data["entries"]] == [True, True]


def test_all_expands_to_the_scenarios_controller_then_every_registered_one(monkeypatch):
    import rlfj.tools.compare as cmp_mod
    from rlfj.controllers.base import registered_controllers

    refs: list[str] = []
    monkeypatch.setattr(cmp_mod, "controller_section", lambda scn, ref: (refs.append(ref), {}))
    monkeypatch.setattr(cmp_mod, "_with_controller", lambda scn, section: scn)
    monkeypatch.setattr("rlfj.runner.run_scenario", lambda *a, **k: None)  # nothing is run
    monkeypatch.setattr(cmp_mod, "_entry_from_result", lambda *a: None)
    compare_controllers(SCENARIOS / "compare" / "pd_gravity_circle.yaml", ["all", "pd_gravity"])
    others = sorted(n for n in registered_controllers() if n != "pd_gravity")
    assert refs == ["pd_gravity", *others]
