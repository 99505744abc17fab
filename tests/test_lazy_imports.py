"""The small commands import only what they use: `rlfj --help` and `rlfj validate --schema-only`
never load numba, numpy, dartpy or pandas (what the editors' and pre-commit hooks' check and
the help would otherwise wait for), and a run never imports pandas, or matplotlib and rerun in
its own process."""

from __future__ import annotations

import json
import subprocess
import sys

from .conftest import SCENARIOS

HEAVY = ("numba", "numpy", "dartpy", "pandas", "matplotlib", "rerun", "scipy")


def _loaded_after(code: str) -> set[str]:
    """The HEAVY modules in sys.modules after ``code`` ran in a fresh interpreter."""
    probe = (
        f"{code}\nimport json, sys\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    ).stdout
    return set(json.loads(out.strip().splitlines()[-1]))


def test_help_imports_nothing_heavy():
    code = (
        "from click.testing import CliRunner\nfrom rlfj.cli import cli\n"
        "r = CliRunner().invoke(cli, ['--help'])\nassert r.exit_code == 0, r.output"
    )
    assert _loaded_after(code) == set()


def test_validate_schema_only_imports_nothing_heavy():
    path = SCENARIOS / "planar2_circle.yaml"
    code = (
        "from click.testing import CliRunner\nfrom rlfj.cli import cli\n"
        f"r = CliRunner().invoke(cli, ['validate', '--schema-only', {str(path)!r}])\n"
        "assert r.exit_code == 0, r.output\nassert 'ok' in r.output"
    )
    assert _loaded_after(code) == set()


def test_import_rlfj_is_light():
    assert _loaded_after("import rlfj\nrlfj.__version__") == set()
    # the public names are still there, loaded when asked for
    code = "from rlfj import RunSummary, Scenario, Status, load_scenario\nassert Status.PASSED"
    assert "numba" not in _loaded_after(code)


def test_the_writer_process_imports_no_simulation_modules():
    """What the writer process imports for run.mcap, run.rrd and the report (the preloads a
    writer forked ahead runs) includes no numba, dartpy, pydantic or pandas: it is ready
    while the run's process still builds. pyarrow still gives pandas when asked for it."""
    code = (
        "from rlfj.outputs.sinks.kinds import PRELOADS\n"
        "for load in PRELOADS.values(): load()\n"
        "import rerun as rr\n"
        "rr.AnyValues(version='x', rate=1.0)  # what RerunSink.start converts\n"
        "from rlfj.outputs.report import write_report\n"
        "import rlfj.outputs.report.html\n"
        "import json, sys\n"
        "print(json.dumps([m for m in ('numba', 'dartpy', 'pydantic', 'pandas', 'scipy')"
        " if m in sys.modules]))\n"
        "import pyarrow as pa\n"
        "print(type(pa.table({'a': [1.0]}).to_pandas()).__name__)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split("\n")
    assert json.loads(out[0]) == []
    assert out[1] == "DataFrame"
