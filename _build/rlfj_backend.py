"""rlfj's build backend: setuptools', and an editable install fills numba's cache.

Every PEP 517 hook is setuptools' own (``setuptools.build_meta``), except two of the editable
ones (PEP 660, ``pip install -e .``):

- :func:`get_requires_for_build_editable` adds what the warm-up runs on to setuptools'
  requirements: rlfj's runtime dependencies (``[project].dependencies``), with numba, llvmlite
  and numpy pinned to the versions installed in the environment being installed into, when
  there are any (:data:`PINNED`). A kernel's cache is keyed on the Python version, the CPU,
  the source files and numba's version, and rlfj's kernels add numpy's and llvmlite's
  (``rlfj.jit.DEPENDENCY_VERSIONS``): a kernel compiled with other versions than the
  installed ones would be unused, so the warm-up runs on the installed ones.
  When the target environment already has every runtime dependency in a version rlfj
  accepts (a re-install, an upgrade of rlfj alone), nothing is added: the warm-up runs on the
  installed packages themselves (:func:`target_has`), and the install costs no second copy of
  the dependencies.
- :func:`build_editable` builds setuptools' editable wheel, then runs ``rlfj warmup`` over
  every shipped scenario (``scenarios/**/*.yaml``, as ``make`` does) in a new process that
  imports rlfj from the source tree (on the build environment's packages, or on the target's
  when it has them all): numba caches the kernels where the installed editable package (whose
  modules are the same source files) looks for them, the source tree's ``rlfj/__pycache__``
  folders, or ``NUMBA_CACHE_DIR`` when that is set. The first ``rlfj run`` then compiles
  nothing.

The warm-up never fails the install: on any error one warning line goes to stderr (pip shows
a backend's output with ``-v``) and the wheel is returned; the first run then compiles the
kernels itself, or ``rlfj warmup`` fills the cache later. ``RLFJ_INSTALL_WARMUP=0`` turns the
warm-up (and its requirements) off. A wheel or an sdist (``build_wheel``, ``build_sdist``) is
setuptools' alone: a wheel must not carry one machine's cache.

pip runs the hooks with the target environment's interpreter but the build environment's
``sys.path`` (a ``sitecustomize`` on ``PYTHONPATH`` swaps the target's site-packages for the
build environment's); ``python -I`` ignores ``PYTHONPATH``, so a child started that way sees
the target's site-packages, which is how the installed versions are read
(:func:`installed_versions`). Under pip's ``--use-feature venv-isolation`` the hooks run in a
separate venv, nothing is found and nothing is pinned: both environments then resolve the
same newest versions, as they do for a fresh venv.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from setuptools import build_meta as _setuptools
from setuptools.build_meta import *  # noqa: F403  (every hook setuptools has)

__all__ = list(_setuptools.__all__)

#: set to 0 (or false, no, off) to install without filling numba's cache
SKIP_ENV = "RLFJ_INSTALL_WARMUP"
#: the packages whose installed version a cached kernel depends on
PINNED = ("numba", "llvmlite", "numpy")
#: the longest the warm-up may take before the install goes on without it
TIMEOUT_S = 1800.0

_INSTALLED = """
import json, sys
from importlib import metadata
out = {}
for name in sys.argv[1:]:
    try:
        out[name] = metadata.version(name)
    except metadata.PackageNotFoundError:
        pass
print(json.dumps(out))
"""


def warmup_enabled(environ: Mapping[str, str] = os.environ) -> bool:
    """Whether an editable build fills numba's cache (:data:`SKIP_ENV` not turned off)."""
    return environ.get(SKIP_ENV, "1").strip().lower() not in ("0", "false", "no", "off")


def installed_versions(names: Iterable[str] = PINNED) -> dict[str, str]:
    """The versions of ``names`` installed for this interpreter outside the build environment
    (a ``python -I`` child: no ``PYTHONPATH``, no user site); {} when that fails."""
    try:
        out = subprocess.run(
            [sys.executable, "-I", "-c", _INSTALLED, *names],
            capture_output=True, text=True, timeout=120, check=True,
        )  # fmt: skip
        found = json.loads(out.stdout.strip().splitlines()[-1])
    except (OSError, ValueError, IndexError, subprocess.SubprocessError):
        return {}
    return {str(k): str(v) for k, v in found.items()}


def _requirement_class() -> Any:
    try:
        from packaging.requirements import Requirement
    except ImportError:  # a setuptools that still vendors it out of sight
        from setuptools.extern.packaging.requirements import Requirement  # type: ignore
    return Requirement


def pinned(dependencies: Iterable[str], installed: Mapping[str, str]) -> list[str]:
    """``dependencies`` with each of :data:`PINNED` pinned (``==``) to its ``installed``
    version when that is a public release its own specifier accepts (else the target's would
    be upgraded, to what the build environment resolves too); llvmlite, numba's own
    dependency, is added pinned beside a pinned numba."""
    Requirement = _requirement_class()
    out: list[str] = []
    pins: set[str] = set()
    for text in dependencies:
        req = Requirement(text)
        name = req.name.lower().replace("_", "-")
        version = installed.get(name)
        if name in PINNED and version is not None and _accepts(req, version):
            extras = f"[{','.join(sorted(req.extras))}]" if req.extras else ""
            marker = f"; {req.marker}" if req.marker else ""
            out.append(f"{req.name}{extras}=={version}{marker}")
            pins.add(name)
        else:
            out.append(text)
    llvmlite = installed.get("llvmlite")
    if "numba" in pins and llvmlite is not None and _public(llvmlite):
        out.append(f"llvmlite=={llvmlite}")
    return out


def _public(version: str) -> bool:
    """A release an index may have: no local label, no dev segment."""
    try:
        from packaging.version import Version
    except ImportError:
        from setuptools.extern.packaging.version import Version  # type: ignore
    try:
        v = Version(version)
    except ValueError:
        return False
    return v.local is None and not v.is_devrelease


def _accepts(req: Any, version: str) -> bool:
    return _public(version) and req.specifier.contains(version, prereleases=True)


def runtime_dependencies(root: Path) -> list[str]:
    """``[project].dependencies`` of ``root``'s pyproject.toml."""
    with open(root / "pyproject.toml", "rb") as f:
        return list(tomllib.load(f)["project"]["dependencies"])


def warmup_requirements(root: Path) -> list[str]:
    """What the warm-up needs in the build environment: the runtime dependencies, pinned
    (:func:`pinned`) to the target environment's versions; [] when they cannot be read (the
    warm-up then warns)."""
    try:
        return pinned(runtime_dependencies(root), installed_versions())
    except Exception as exc:  # never fail the install for the warm-up
        _warn(f"cannot read the warm-up's requirements ({_one_line(exc)})")
        return []


def target_has(dependencies: Iterable[str]) -> bool:
    """Whether the target environment has every one of ``dependencies`` installed in a
    version its specifier accepts (:func:`installed_versions`); False when that cannot be
    read."""
    Requirement = _requirement_class()
    try:
        reqs = [Requirement(text) for text in dependencies]
    except Exception:
        return False
    installed = installed_versions(r.name for r in reqs)
    return all(
        r.name in installed and r.specifier.contains(installed[r.name], prereleases=True)
        for r in reqs
    )


def _warm_in_target(root: Path) -> bool:
    """The warm-up runs on the target environment's packages (it has them all)."""
    try:
        return target_has(runtime_dependencies(root))
    except Exception:  # never fail the install for the warm-up
        return False


#: ``rlfj warmup`` in a ``python -I`` child (the target's site-packages, not the build
#: environment's), rlfj imported from the source tree argv[1]
_WARMUP_IN_TARGET = """
import runpy, sys
sys.path.insert(0, sys.argv[1])
sys.argv = ["rlfj", "warmup", *sys.argv[2:]]
runpy.run_module("rlfj.cli", run_name="__main__", alter_sys=True)
"""


def shipped_scenarios(root: Path) -> list[Path]:
    """Every scenario under ``root/scenarios`` (the Makefile's warm-up list), in path order."""
    return sorted((root / "scenarios").rglob("*.yaml"), key=str)


def fill_cache(root: Path, timeout_s: float = TIMEOUT_S, in_target: bool = False) -> bool:
    """Run ``rlfj warmup`` over :func:`shipped_scenarios` (none: its built-in arms) in a new
    process that imports rlfj from ``root``, on the build environment's packages or, with
    ``in_target``, on the target environment's; whether it succeeded (else one warning line
    on stderr, never an exception)."""
    t0 = time.perf_counter()
    try:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(root), env.get("PYTHONPATH", "")) if p)
        scenarios = [str(p) for p in shipped_scenarios(root)]  # none: the built-in arms
        if in_target:
            cmd = [sys.executable, "-I", "-c", _WARMUP_IN_TARGET, str(root), *scenarios]
        else:
            cmd = [sys.executable, "-m", "rlfj.cli", "warmup", *scenarios]
        out = subprocess.run(
            cmd, cwd=root, env=env, capture_output=True, text=True, timeout=timeout_s
        )
        if out.returncode != 0:
            lines = (out.stderr or out.stdout).strip().splitlines() or ["no output"]
            raise RuntimeError(f"exit {out.returncode}: {lines[-1]}")
    except Exception as exc:  # never fail the install for the warm-up
        _warn(
            f"numba's cache not filled ({_one_line(exc)}); the first `rlfj run` compiles "
            "the kernels instead, or run `rlfj warmup`"
        )
        return False
    where = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else ""
    count = len(scenarios) or "the built-in"
    seconds = time.perf_counter() - t0
    print(f"rlfj: {count} scenarios warmed up in {seconds:.0f} s; {where}", file=sys.stderr)
    return True


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _warn(message: str) -> None:
    print(f"rlfj: warning: {message}", file=sys.stderr, flush=True)


def get_requires_for_build_editable(config_settings: Any = None) -> list[str]:
    """setuptools' requirements, and the warm-up's (:func:`warmup_requirements`)."""
    requires = list(_setuptools.get_requires_for_build_editable(config_settings))
    if warmup_enabled() and not _warm_in_target(Path.cwd()):
        requires += warmup_requirements(Path.cwd())
    return requires


def build_editable(
    wheel_directory: str, config_settings: Any = None, metadata_directory: str | None = None
) -> str:
    """setuptools' editable wheel, then numba's cache filled (:func:`fill_cache`; on the
    target's packages when it has them all, as :func:`get_requires_for_build_editable` decided
    the same way)."""
    name: str = _setuptools.build_editable(wheel_directory, config_settings, metadata_directory)
    if warmup_enabled():
        fill_cache(Path.cwd(), in_target=_warm_in_target(Path.cwd()))
    return name
