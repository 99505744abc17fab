"""The scenario's outputs: section and rlfj run --outputs: each file gets every k-th control
sample (k from its rate_hz), the selected groups, or nothing; the criteria and metrics still see
every control sample; bad values are one clear error (exit 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from rlfj.cli import cli
from rlfj.loop.record import Batch, standard_layout
from rlfj.outputs.io import read_run
from rlfj.outputs.sinks.base import RunInfo
from rlfj.outputs.sinks.decimate import Thinning, decimation_for
from rlfj.runner import run_scenario

from .conftest import SCENARIOS, write_scenario


def _short(**outputs) -> dict:
    data = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
    data["simulation"]["duration"] = 0.05
    data["criteria"] = [
        {"name": "torque", "type": "signal_bound", "signal": "u", "max_abs": 1e6},
        {"name": "tracking", "type": "error_ball", "after": 0.01, "radius": 1.0},
    ]
    if outputs:
        data["outputs"] = outputs
    return data


def test_decimation_rounds_to_a_whole_divisor():
    assert decimation_for(10000.0, 500.0) == 20
    assert decimation_for(10000.0, 3000.0) == 3
    assert decimation_for(10000.0, None) == 1
    assert decimation_for(1000.0, 5000.0) == 1


def test_thinning_keeps_every_kth_sample_across_batches_and_the_selected_groups():
    layout = standard_layout(["j1", "j2"], ["x", "y"], ["l1"])
    info = RunInfo("t", "", "0" * 64, layout, None, "", {}, {}, [], 1000.0, 1.0)  # type: ignore[arg-type]
    th = Thinning(every=3, pose_every=2, groups=["u", "e_norm"])
    sub = th.start(info)
    assert [g.name for g in sub.layout.groups] == ["u", "e_norm"]
    assert sub.sample_rate_hz == pytest.approx(1000.0 / 3)
    width = layout.width
    rows = np.arange(23 * width, dtype=float).reshape(23, width)
    cols = layout.slices()
    kept_t, kept_u, kept_pose = [], [], []
    start = 0
    for m in (5, 1, 7, 10):  # batch boundaries that do not line up with k
        block = rows[start : start + m]
        t = (start + np.arange(m)) * 1e-3
        pose_idx = [i for i in range(start, start + m) if i % 2 == 0]
        poses = np.array([[[float(i)] * 7] for i in pose_idx]).reshape(len(pose_idx), 1, 7)
        data = {name: block[:, s] for name, s in cols.items()}
        out = th.batch(Batch(t, data, np.array(pose_idx) * 1e-3, poses, matrix=block))
        if out is not None:
            kept_t += list(out.t)
            kept_u += list(out.data["u"])
            kept_pose += [p[0, 0] for p in out.poses]
            assert set(out.data) == {"u", "e_norm"}
        start += m
    np.testing.assert_array_equal(kept_t, np.arange(0, 23, 3) * 1e-3)
    np.testing.assert_array_equal(np.array(kept_u), rows[::3, cols["u"]])
    # poses every 2nd sample, thinned to every round(3 / 2) = 2nd of them: samples 0, 4, 8, ...
    assert kept_pose == [float(i) for i in range(0, 23, 4)]


def test_each_file_at_its_rate_and_the_verdict_on_every_sample(tmp_path):
    data = _short(mcap={"rate_hz": 1000}, rrd={"enabled": False}, report=False,
                  signals=["u", "e_norm"])  # fmt: skip
    res = run_scenario(write_scenario(tmp_path, data), tmp_path / "run")
    out = tmp_path / "run"
    assert sorted(p.name for p in out.iterdir()) == ["run.mcap", "summary.json"]
    frame = read_run(out / "run.mcap")
    np.testing.assert_array_equal(frame.index.to_numpy(), res.t[::10])  # 10 kHz -> 1 kHz
    assert {c.split(".")[0] for c in frame.columns} == {"u", "e_norm"}
    np.testing.assert_array_equal(frame["e_norm"].to_numpy(), res.signal("e_norm")[::10, 0])
    # the criteria: numpy on every control sample of the run, not the log's tenth
    summary = json.loads((out / "summary.json").read_text())
    by = {c["name"]: c for c in summary["criteria"]}
    u = np.abs(res.signal("u")).max(axis=1)
    assert by["torque"]["value"] == float(u.max())
    e = res.signal("e_norm")[:, 0]
    assert by["tracking"]["value"] == float(e[res.t >= 0.01 - 1e-9].max())
    assert summary["metrics"]["rms_error"] == pytest.approx(float(np.sqrt(np.mean(e**2))))


def test_cli_outputs_none_writes_the_summary_alone(tmp_path):
    path = write_scenario(tmp_path, _short())
    r = CliRunner().invoke(
        cli, ["run", str(path), "--out", str(tmp_path / "o"), "--outputs", "none"]
    )
    assert r.exit_code == 0, r.output
    assert [p.name for p in (tmp_path / "o").iterdir()] == ["summary.json"]
    r = CliRunner().invoke(
        cli, ["run", str(path), "--out", str(tmp_path / "m"), "--outputs", "mcap"]
    )
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["run.mcap", "summary.json"]


def test_cli_rejects_an_unknown_output_kind(tmp_path):
    path = write_scenario(tmp_path, _short())
    r = CliRunner().invoke(cli, ["run", str(path), "--outputs", "mcap,pdf"])
    assert r.exit_code == 2
    assert "--outputs" in r.output and "pdf" in r.output and "mcap, rrd, report" in r.output


def test_an_unknown_signal_is_an_error_at_its_key(tmp_path):
    path = write_scenario(tmp_path, _short(signals=["u", "e_nrom"]))
    r = CliRunner().invoke(cli, ["run", str(path), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    (line,) = [ln for ln in r.output.splitlines() if "outputs.signals.1" in ln]
    assert line.startswith(f"{path}:") and "'e_nrom'" in line and "e_norm" in line
    assert "Traceback" not in r.output
    r = CliRunner().invoke(cli, ["validate", str(path)])  # validate finds it too
    assert r.exit_code == 2 and line in r.output


def test_a_bad_rate_is_a_schema_error(tmp_path):
    path = write_scenario(tmp_path, _short(mcap={"rate_hz": -5}))
    r = CliRunner().invoke(cli, ["validate", "--schema-only", str(path)])
    assert r.exit_code == 2
    assert "outputs.mcap.rate_hz" in r.output
