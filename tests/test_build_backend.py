"""The build backend (_build/rlfj_backend.py): setuptools' hooks, and an editable build that
fills numba's cache so that the first run after `pip install -e .` compiles nothing."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path
from types import ModuleType

import pytest
from setuptools import build_meta

from tests.test_warmup import _COUNT_COMPILES, COMPILE_LISTENER

ROOT = Path(__file__).resolve().parent.parent
BACKEND = ROOT / "_build" / "rlfj_backend.py"


def _backend() -> ModuleType:
    spec = importlib.util.spec_from_file_location("rlfj_backend", BACKEND)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _project_copy(dest: Path, scenarios: dict[str, str]) -> Path:
    """What the editable build reads (pyproject, README, the backend, the package without
    bytecode or cache) and ``scenarios`` (name: text) under ``dest/scenarios``."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("pyproject.toml", "README.md", "MANIFEST.in"):
        shutil.copy2(ROOT / name, dest / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info")
    for name in ("_build", "rlfj", "robots"):
        shutil.copytree(ROOT / name, dest / name, ignore=ignore)
    (dest / "scenarios").mkdir()
    for name, text in scenarios.items():
        (dest / "scenarios" / name).write_text(text)
    return dest


#: a PEP 517 front end's call of one hook of a backend (a module name), in the project's
#: folder, with backend-path first on sys.path (as pip runs it); prints what the hook returned
_HOOK = """
import importlib, json, sys
sys.path.insert(0, "_build")
hook = getattr(importlib.import_module(sys.argv[1]), sys.argv[2])
print(json.dumps(hook(*sys.argv[3:])))
"""


def _hook(
    project: Path,
    env: dict[str, str],
    name: str,
    *args: str,
    backend: str = "rlfj_backend",
    python: str = sys.executable,
) -> tuple[object, str]:
    out = subprocess.run(
        [python, "-c", _HOOK, backend, name, *args],
        cwd=project, env=env, capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


def _env(cache: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "RLFJ_"))}
    env.pop("PYTHONPATH", None)
    env.update(NUMBA_CACHE_DIR=str(cache), **extra)
    return env


def _warnings(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("rlfj: warning:")]


def test_every_setuptools_hook_is_exported_and_the_non_editable_ones_are_setuptools_own():
    backend = _backend()
    assert set(build_meta.__all__) <= set(backend.__all__)
    for name in build_meta.__all__:
        assert hasattr(backend, name), name
    for name in ("build_wheel", "build_sdist", "get_requires_for_build_wheel"):
        assert getattr(backend, name) is getattr(build_meta, name)  # no warm-up in a wheel
    assert backend.build_editable is not build_meta.build_editable


def _setuptools_site(tmp_path: Path) -> Path:
    """A folder with this environment's setuptools alone (what pip's build environment has)."""
    import setuptools

    lib = tmp_path / "lib"
    lib.mkdir()
    installed = Path(setuptools.__file__).parent.parent
    names = ["setuptools", "pkg_resources", "_distutils_hack"]  # the last two: some versions
    names += [p.name for p in installed.glob("setuptools-*.dist-info")]  # its commands
    for name in names:
        if (installed / name).is_dir():
            os.symlink(installed / name, lib / name)
    return lib


def test_the_requires_hook_adds_the_runtime_dependencies_only_when_the_target_lacks_them(
    tmp_path: Path,
) -> None:
    """Into this environment, which has every runtime dependency: setuptools' requirements
    alone (the warm-up runs on the installed packages). Into a fresh venv, which has none:
    setuptools' requirements, then [project].dependencies as written (nothing installed to
    pin them to). With the warm-up off: setuptools' alone."""
    project = _project_copy(tmp_path / "project", {})
    env = _env(tmp_path / "cache")
    got, _ = _hook(project, env, "get_requires_for_build_editable")
    own, _ = _hook(project, env, "get_requires_for_build_editable", backend="setuptools.build_meta")
    assert isinstance(got, list) and isinstance(own, list)
    assert got == own
    fresh = tmp_path / "fresh"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(fresh)], check=True)
    python = str(fresh / "bin" / "python")
    lib = _setuptools_site(tmp_path)
    fenv = _env(tmp_path / "cache", PYTHONPATH=str(lib), PYTHONNOUSERSITE="1")
    got, _ = _hook(project, fenv, "get_requires_for_build_editable", python=python)
    own, _ = _hook(
        project, fenv, "get_requires_for_build_editable", backend="setuptools.build_meta",
        python=python,
    )  # fmt: skip
    assert isinstance(got, list) and isinstance(own, list)
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert got == [*own, *deps]
    off, _ = _hook(
        project, {**fenv, "RLFJ_INSTALL_WARMUP": "0"}, "get_requires_for_build_editable",
        python=python,
    )  # fmt: skip
    assert off == own


def test_target_has_reads_the_installed_versions_against_the_specifiers():
    backend = _backend()
    numba = metadata.version("numba")
    assert backend.target_has(["numba>=0.61", "numpy>=2.0", "pyyaml>=6.0"])
    assert not backend.target_has([f"numba>{numba}"])  # installed, but too old for it
    assert not backend.target_has(["rlfj-no-such-package>=1.0"])
    assert not backend.target_has(["not a requirement !"])


#: pip's build environment as its sitecustomize makes it: the interpreter's site-packages
#: gone from sys.path, a folder with setuptools alone in their place
_ISOLATED_SITE = """
import sys
sys.path[:] = [p for p in sys.path if "site-packages" not in p] + [{lib!r}]
"""


def test_installed_versions_sees_the_target_environment_from_an_isolated_build(
    tmp_path: Path,
) -> None:
    """Under a sitecustomize that hides the interpreter's site-packages (pip's legacy build
    isolation), numba is not importable, yet the backend reads the versions installed there."""
    lib = _setuptools_site(tmp_path)
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(_ISOLATED_SITE.format(lib=str(lib)))
    env = _env(tmp_path / "cache", PYTHONPATH=str(site), PYTHONNOUSERSITE="1")
    probe = (
        "import importlib.util, json, sys\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "import rlfj_backend\n"
        "print(json.dumps([importlib.util.find_spec('numba') is None,"
        " rlfj_backend.installed_versions()]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe, str(BACKEND.parent)], env=env, capture_output=True,
        text=True, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    hidden, versions = json.loads(out.stdout.strip().splitlines()[-1])
    assert hidden  # the build environment does not see numba
    assert versions == {n: metadata.version(n) for n in ("numba", "llvmlite", "numpy")}


def test_pins_only_a_public_version_its_own_specifier_accepts():
    backend = _backend()
    deps = ["numba>=0.61", "numpy>=2.0", "dask[distributed]>=2026.11", "pyyaml>=6.0"]
    assert backend.pinned(deps, {}) == deps  # a fresh venv: nothing to pin
    assert backend.pinned(deps, {"numba": "0.68.1", "llvmlite": "0.50.0", "pyyaml": "6.0.1"}) == [
        "numba==0.68.1", "numpy>=2.0", "dask[distributed]>=2026.11", "pyyaml>=6.0",
        "llvmlite==0.50.0",
    ]  # fmt: skip
    # too old (pip upgrades it), or not on an index: as written, and llvmlite unpinned with it
    for numba in ("0.60.0", "0.69.0.dev0", "0.68.1+local"):
        got = backend.pinned(deps, {"numba": numba, "llvmlite": "0.43.0", "numpy": "1.26.4"})
        assert got == deps, numba


@pytest.mark.slow
def test_an_editable_build_leaves_a_cache_from_which_the_demo_compiles_nothing(
    tmp_path: Path,
) -> None:
    """build_editable into an empty NUMBA_CACHE_DIR, in a copy whose one scenario is the demo:
    it returns setuptools' editable wheel and, in a new process, a run of the demo from the
    copy loads every kernel from the cache."""
    demo = (ROOT / "scenarios" / "planar2_circle.yaml").read_text()
    project = _project_copy(tmp_path / "project", {"planar2_circle.yaml": demo})
    cache, wheels = tmp_path / "cache", tmp_path / "wheels"
    wheels.mkdir()
    env = _env(cache)
    name, stderr = _hook(project, env, "build_editable", str(wheels))
    assert isinstance(name, str) and (wheels / name).is_file()
    assert name.startswith("rlfj-") and "editable" in name
    assert not _warnings(stderr), stderr
    assert "1 scenarios warmed up" in stderr and str(cache) in stderr
    out = subprocess.run(
        [sys.executable, "-c", _COUNT_COMPILES, str(project / "scenarios" / "planar2_circle.yaml"),
         str(tmp_path / "run")],
        env={**env, "PYTHONPATH": str(project)}, capture_output=True, text=True, check=True,
        cwd=tmp_path,
    )  # fmt: skip
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["compiled"] == [] and not res["cold"], res
    assert res["body"] == "compiled"


def test_the_opt_out_skips_the_warm_up_and_a_failing_one_does_not_fail_the_build(
    tmp_path: Path,
) -> None:
    """RLFJ_INSTALL_WARMUP=0: the wheel and no cache. A scenario the warm-up cannot load: the
    wheel all the same, no cache, and one warning line that says what failed and what to do."""
    bad = "name: broken\nrobot: {urdf: missing.urdf}\n"
    project = _project_copy(tmp_path / "project", {"broken.yaml": bad})
    for k, extra in enumerate(({"RLFJ_INSTALL_WARMUP": "0"}, {})):
        cache, wheels = tmp_path / f"cache{k}", tmp_path / f"wheels{k}"
        wheels.mkdir()
        name, stderr = _hook(project, _env(cache, **extra), "build_editable", str(wheels))
        assert isinstance(name, str) and (wheels / name).is_file()
        assert not any(cache.rglob("*.nbi"))
        if extra:
            assert "rlfj:" not in stderr, stderr
        else:
            (line,) = _warnings(stderr)
            assert "numba's cache not filled" in line and "broken.yaml" in line, line
            assert "rlfj warmup" in line


@pytest.mark.parametrize("in_target", [False, True], ids=["build_env", "target"])
def test_the_warm_up_runs_rlfj_from_the_source_tree_in_either_environment(
    tmp_path: Path, in_target: bool, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    """fill_cache on the build environment's packages (PYTHONPATH) and on the target's
    (``python -I``): either way the warm-up is the source tree's rlfj (here a copy whose
    warm-up stops at once, saying where it was imported from: one warning line, False), not
    the rlfj this environment has installed."""
    project = _project_copy(tmp_path / "project", {})
    (project / "rlfj" / "warmup.py").write_text(
        (project / "rlfj" / "warmup.py").read_text()
        + '\nraise SystemExit("the source tree\'s rlfj, " + __file__)\n'
    )
    for k, v in _env(tmp_path / "cache").items():
        monkeypatch.setenv(k, v)
    monkeypatch.delenv("PYTHONPATH", raising=False)
    assert _backend().fill_cache(project, in_target=in_target) is False
    (line,) = _warnings(capsys.readouterr().err)
    assert f"the source tree's rlfj, {project}" in line, line


#: a cached kernel called in a new process, numpy's or llvmlite's version as argv[1] says
#: (after numba's import, which checks the real one); prints how many functions numba compiled
_UNDER_VERSIONS = (
    COMPILE_LISTENER
    + """
import llvmlite, numba, numpy
if sys.argv[1] != "-":
    module, version = sys.argv[1].split("=")
    setattr({"numpy": numpy, "llvmlite": llvmlite}[module], "__version__", version)
import mod
assert mod.twice(21.0) == 42.0
print(json.dumps(compiled))
"""
)


@pytest.mark.slow
def test_a_cache_filled_under_another_numpy_or_llvmlite_is_not_used(tmp_path: Path) -> None:
    """numba's index is keyed on numba's version, not on numpy's or llvmlite's; rlfj's kernels
    carry those in their stamp, so a cache written where they differ (a build environment's)
    is recompiled, never loaded."""
    (tmp_path / "mod.py").write_text(
        "from rlfj.jit import kernel\n\n@kernel\ndef twice(x):\n    return 2.0 * x\n"
    )
    env = _env(tmp_path / "cache", PYTHONPATH=os.pathsep.join([str(ROOT), str(tmp_path)]))

    def compiled(versions: str) -> list[str]:
        out = subprocess.run(
            [sys.executable, "-c", _UNDER_VERSIONS, versions], env=env, capture_output=True,
            text=True, cwd=tmp_path,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout.strip().splitlines()[-1])

    assert compiled("-") == ["twice"]  # an empty cache
    assert compiled("-") == []  # from the cache
    assert compiled("numpy=1.26.4") == ["twice"]
    assert compiled("llvmlite=0.43.0") == ["twice"]
