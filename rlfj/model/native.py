"""DART's link step called from compiled code, without Python or pybind11 in between.

A step of the links is a handful of DART calls (set the joint forces, the forward dynamics,
the two integrators, read the new positions and velocities). Made from Python through dartpy,
each call costs a pybind11 dispatch and, for the vector ones, an Eigen copy into a new numpy
array: on a small arm, as much as DART's own work. dartpy's extension module
exports DART's C++ symbols, so the same functions can be called directly: their addresses are
looked up once (``ctypes``), the C++ objects' addresses are read from the pybind11 wrappers,
and a numba kernel (:func:`link_step`) calls them through function pointers. The functions
are DART's own and so are the states: a step made here is the step dartpy makes, bit for bit
(the tests compare them).

What is called, per degree of freedom ``DegreeOfFreedom::setForce``, ``getPosition``,
``getVelocity``, and per step either ``Skeleton::computeForwardDynamics``,
``integrateVelocities``, ``integratePositions`` (the unconstrained step, see
:meth:`rlfj.model.plant.FlexibleJointPlant.unconstrained_link_step`) or ``World::step(true)``.

Reading an object's address relies on pybind11's instance layout (the value pointer right
after the Python object header, for a class with one registered C++ type). A wrong layout
would make the first native call read or call through a wrong address, and could crash the
process, so that layout is first checked in a child process (:func:`layout_checked`): the
child builds a small arm and makes every check below on it. A child that crashes, fails or
finds an address that does not check out means the fallback: the calls go through dartpy.
The child runs once per dartpy build (its version, its extension module's file, Python's
version and the machine: what fixes the binding's layout); its verdict is cached on disk
(:func:`layout_cache_dir`), so later processes read it. Every address is also checked before
use in the run's own process: the skeleton's and the world's against their dartpy getters
(the number of degrees of freedom, the time step), each degree of freedom's by a force
written through it and read back through dartpy. When a symbol is missing or a check fails,
:func:`native_links` returns None and the loop makes the same calls through dartpy (set
``RLFJ_NATIVE_DART=0`` to force that).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import os
import platform
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from typing import Any

import dartpy as dart
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from numpy.typing import NDArray

from rlfj._accel.jit import kernel

I64 = NDArray[np.int64]
F64 = NDArray[np.float64]

#: the C++ functions, in the order of :attr:`NativeLinks.fns`
SYMBOLS = (
    "_ZN4dart8dynamics15DegreeOfFreedom8setForceEd",
    "_ZN4dart8dynamics8Skeleton22computeForwardDynamicsEv",
    "_ZN4dart8dynamics8Skeleton19integrateVelocitiesEd",
    "_ZN4dart8dynamics8Skeleton18integratePositionsEd",
    "_ZNK4dart8dynamics15DegreeOfFreedom11getPositionEv",
    "_ZNK4dart8dynamics15DegreeOfFreedom11getVelocityEv",
    "_ZN4dart10simulation5World4stepEb",
)
SET_FORCE, FORWARD_DYNAMICS, INTEGRATE_VELOCITIES, INTEGRATE_POSITIONS = 0, 1, 2, 3
GET_POSITION, GET_VELOCITY, WORLD_STEP = 4, 5, 6
#: the model's functions, in the order of :attr:`NativeDynamics.fns`
DYNAMICS_SYMBOLS = (
    "_ZN4dart8dynamics15DegreeOfFreedom11setPositionEd",
    "_ZN4dart8dynamics15DegreeOfFreedom11setVelocityEd",
    "_ZNK4dart8dynamics8Skeleton13getMassMatrixEv",
    "_ZNK4dart8dynamics8Skeleton27getCoriolisAndGravityForcesEv",
    "_ZNK4dart8dynamics8Skeleton16getGravityForcesEv",
)
#: the bits of :func:`dynamics_at`'s ``which``
MASS, BIAS, GRAVITY = 1, 2, 4
_GET_DOF = "_ZN4dart8dynamics8Skeleton6getDofEm"
_NUM_DOFS = "_ZNK4dart8dynamics8Skeleton10getNumDofsEv"
_TIME_STEP = "_ZNK4dart10simulation5World11getTimeStepEv"

#: the environment variable that turns the native step off ("0")
ENV = "RLFJ_NATIVE_DART"


@dataclass(frozen=True)
class NativeLinks:
    """What :func:`link_step` needs: the functions' addresses (:data:`SYMBOLS` order), the
    skeleton's, the world's and each degree of freedom's address, and whether the step is the
    unconstrained one (``bare``) or ``World::step``."""

    fns: I64
    skeleton: int
    world: int
    dofs: I64
    bare: bool


@functools.cache
def _library() -> ctypes.CDLL | None:
    try:
        return ctypes.CDLL(dart.__file__)
    except OSError:
        return None


def _address(lib: ctypes.CDLL, name: str) -> int | None:
    try:
        fn = getattr(lib, name)
    except AttributeError:
        return None
    return ctypes.cast(fn, ctypes.c_void_p).value


def _addresses(
    symbols: tuple[str, ...], helpers: tuple[str, ...]
) -> tuple[ctypes.CDLL, list[int]] | None:
    """dartpy's library and the addresses of ``symbols``, or None when the native calls are
    turned off (:data:`ENV`), the child's check of the binding's layout did not pass
    (:func:`layout_checked`) or the library, one of ``symbols`` or one of the ``helpers`` the
    checks call is missing."""
    if os.environ.get(ENV, "1") == "0":
        return None
    if not _probing and not layout_checked():
        return None
    lib = _library()
    if lib is None:
        return None
    fns = [_address(lib, s) for s in symbols]
    if any(a is None for a in fns) or any(_address(lib, s) is None for s in helpers):
        return None
    return lib, [a for a in fns if a is not None]


def _function(lib: ctypes.CDLL, name: str, restype: Any, *argtypes: Any) -> Any:
    fn = getattr(lib, name)
    fn.restype = restype
    fn.argtypes = list(argtypes)
    return fn


#: the dartpy releases whose binding layout (pybind11) and symbols this module was checked on
DARTPY_MAJOR = "6"


def _value_pointer(obj: Any) -> int:
    """The C++ object a pybind11 wrapper holds (its simple layout: the value pointer follows
    the Python object header); 0 for an object that is not such a wrapper (another binding
    library, another dartpy major version), whose memory is then never read."""
    if type(type(obj)).__name__ != "pybind11_type" or not _dartpy_version().startswith(
        DARTPY_MAJOR + "."
    ):
        return 0
    return int(ctypes.c_void_p.from_address(id(obj) + object.__basicsize__).value or 0)


@functools.cache
def _dartpy_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("dartpy")
    except PackageNotFoundError:
        return str(getattr(dart, "__version__", ""))


def native_links(skeleton: Any, world: Any, bare: bool) -> NativeLinks | None:
    """The native step of ``skeleton`` in ``world`` (the unconstrained step when ``bare``,
    else ``World::step``), or None when it is turned off, a symbol is missing or an address
    does not check out (the loop then calls DART through dartpy)."""
    found = _addresses(SYMBOLS, (_GET_DOF, _NUM_DOFS, _TIME_STEP))
    if found is None:
        return None
    lib, fns = found
    wld = _value_pointer(world)
    checked = _checked_skeleton(lib, skeleton)
    if not wld or checked is None:
        return None
    c_f64, c_u64 = ctypes.c_double, ctypes.c_uint64
    if _function(lib, _TIME_STEP, c_f64, c_u64)(wld) != world.getTimeStep():
        return None
    skel, dofs = checked
    return NativeLinks(np.array(fns, dtype=np.int64), skel, wld, dofs, bare)


def _checked_skeleton(lib: ctypes.CDLL, skeleton: Any) -> tuple[int, I64] | None:
    """The skeleton's address and each degree of freedom's, checked: the number of degrees of
    freedom read natively is dartpy's, and a force written through each degree of freedom's
    address reads back through dartpy; None otherwise."""
    skel = _value_pointer(skeleton)
    if not skel:
        return None
    c_u64 = ctypes.c_uint64
    n = int(skeleton.getNumDofs())
    if _function(lib, _NUM_DOFS, c_u64, c_u64)(skel) != n:
        return None
    get_dof = _function(lib, _GET_DOF, c_u64, c_u64, c_u64)
    dofs = np.array([get_dof(skel, i) for i in range(n)], dtype=np.int64)
    if not _forces_check_out(lib, skeleton, dofs):
        return None
    return skel, dofs


@dataclass(frozen=True)
class NativeDynamics:
    """What :func:`dynamics_at` needs: the functions' addresses (:data:`DYNAMICS_SYMBOLS`
    order), the skeleton's and each degree of freedom's address."""

    fns: I64
    skeleton: int
    dofs: I64

    def packed(self) -> F64:
        """The addresses as one float64 array (functions, skeleton, degrees of freedom), for a
        compiled law that keeps all its state in one float arena (:func:`dynamics_at_packed`).
        A user-space address has at most 48 significant bits on the 64-bit machines dartpy
        ships for, so a float64 holds it exactly (checked here)."""
        ints = np.concatenate([self.fns, [self.skeleton], self.dofs]).astype(np.int64)
        out = ints.astype(np.float64)
        if not np.array_equal(out.astype(np.int64), ints) or np.any(ints >= 2**53):
            raise ValueError("an address does not fit a float64 exactly")
        return out


def packed_size(n: int) -> int:
    """The length of :meth:`NativeDynamics.packed` for ``n`` degrees of freedom."""
    return len(DYNAMICS_SYMBOLS) + 1 + n


def native_dynamics(skeleton: Any) -> NativeDynamics | None:
    """M(q), h(q, q_dot) and g(q) of ``skeleton`` for compiled code, or None (as
    :func:`native_links`). Checked against dartpy's at the skeleton's state, which it leaves
    as it was."""
    found = _addresses(DYNAMICS_SYMBOLS, (_GET_DOF, _NUM_DOFS))
    if found is None:
        return None
    lib, fns = found
    checked = _checked_skeleton(lib, skeleton)
    if checked is None:
        return None
    skel, dofs = checked
    n = len(dofs)
    out = NativeDynamics(np.array(fns, dtype=np.int64), skel, dofs)
    q = np.array(skeleton.getPositions(), dtype=float)
    qd = np.array(skeleton.getVelocities(), dtype=float)
    M, h, g = np.zeros((n, n)), np.zeros(n), np.zeros(n)
    dynamics_at(out.fns, out.skeleton, out.dofs, q, qd, M, h, g, MASS | BIAS | GRAVITY)
    ok = (
        np.array_equal(M, np.asarray(skeleton.getMassMatrix()))
        and np.array_equal(h, np.asarray(skeleton.getCoriolisAndGravityForces()))
        and np.array_equal(g, np.asarray(skeleton.getGravityForces()))
    )
    return out if ok else None


def _forces_check_out(lib: ctypes.CDLL, skeleton: Any, dofs: I64) -> bool:
    """Each degree of freedom's address is the one dartpy's index names: a distinct force
    written through it reads back through dartpy (the skeleton's forces restored after)."""
    saved = np.array(skeleton.getForces(), dtype=float)
    set_force = _function(lib, SYMBOLS[SET_FORCE], None, ctypes.c_uint64, ctypes.c_double)
    probe = 0.5 + np.arange(len(dofs), dtype=float)
    for d, f in zip(dofs, probe, strict=True):
        set_force(int(d), float(f))
    ok = bool(np.array_equal(np.asarray(skeleton.getForces(), dtype=float), probe))
    skeleton.setForces(saved)
    return ok


# -- the check of the binding's layout, in a child process, once per dartpy build ------------

#: True in the child that checks the layout (its native calls are the check itself)
_probing = False

#: the program the child runs (:func:`probe_layout`); it prints one JSON line
PROBE = "from rlfj.model.native import probe_layout; probe_layout()"

#: how long the child may take (it imports dartpy and numba); a child that takes longer is
#: not waited for: the fallback for this process, nothing cached
PROBE_TIMEOUT_S = 120.0

#: a two-link arm for the child's check
_PROBE_URDF = """<?xml version="1.0"?>
<robot name="rlfj_layout_probe">
  <link name="base"/>
  <link name="a"><inertial><origin xyz="0.5 0 0"/><mass value="1.0"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.08" iyz="0" izz="0.08"/></inertial></link>
  <link name="b"><inertial><origin xyz="0.5 0 0"/><mass value="1.0"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.08" iyz="0" izz="0.08"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
    <axis xyz="0 1 0"/><limit lower="-6" upper="6" effort="100" velocity="10"/></joint>
  <joint name="j2" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="1 0 0"/><axis xyz="0 1 0"/><limit lower="-6" upper="6" effort="100" velocity="10"/>
  </joint>
</robot>
"""


def build_key() -> dict[str, Any]:
    """What fixes the binding's layout: dartpy's version, its extension module's file (path,
    size, modification time: another build of dartpy, another pybind11), Python's version and
    the machine."""
    path = str(getattr(dart, "__file__", ""))
    try:
        st = os.stat(path)
        size, mtime = st.st_size, st.st_mtime_ns
    except OSError:
        size, mtime = -1, -1
    return {
        "dartpy": _dartpy_version(),
        "extension": [path, size, mtime],
        "python": sys.version,
        "machine": platform.machine(),
    }


def layout_cache_dir() -> str:
    """The folder of the cached verdicts: ``NUMBA_CACHE_DIR`` when set (beside numba's cache
    of the kernels), else the user's cache folder (``$XDG_CACHE_HOME/rlfj`` or
    ``~/.cache/rlfj``), else one in the temporary directory."""
    numba_dir = os.environ.get("NUMBA_CACHE_DIR")
    if numba_dir:
        return os.path.join(numba_dir, "rlfj-native")
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "rlfj")


def _cache_file(key: dict[str, Any], folder: str) -> str:
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return os.path.join(folder, f"native-layout-{digest}.json")


def _read_verdict(key: dict[str, Any]) -> bool | None:
    for folder in (layout_cache_dir(), _FALLBACK_DIR):
        try:
            with open(_cache_file(key, folder), encoding="utf-8") as f:
                data = json.load(f)
        except (OSError, ValueError):
            continue
        if isinstance(data, dict) and data.get("key") == key and isinstance(data.get("ok"), bool):
            return bool(data["ok"])
    return None


def _write_verdict(key: dict[str, Any], ok: bool, reason: str) -> None:
    """The verdict into the cache (written whole, then renamed into place); a folder that
    cannot be written: the next one, else nothing is cached."""
    text = json.dumps({"key": key, "ok": ok, "reason": reason}, sort_keys=True)
    for folder in (layout_cache_dir(), _FALLBACK_DIR):
        try:
            os.makedirs(folder, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=".native-layout-")
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            os.replace(tmp, _cache_file(key, folder))
            return
        except OSError:
            continue


_FALLBACK_DIR = os.path.join(tempfile.gettempdir(), f"rlfj-cache-{os.getuid()}")


def _run_probe() -> tuple[bool | None, str]:
    """Run the check in a child process: (True, ...) when it passed, (False, why) when it
    failed or crashed, (None, why) when it could not be told (no child, too slow)."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    env.pop(ENV, None)
    try:
        out = subprocess.run(
            [sys.executable, "-c", PROBE],
            cwd=root,  # (the rlfj this process runs, whatever folder it was started in)
            env=env,
            capture_output=True,
            text=True,
            timeout=PROBE_TIMEOUT_S,
            stdin=subprocess.DEVNULL,
        )
    except subprocess.TimeoutExpired:
        return None, f"the check took more than {PROBE_TIMEOUT_S:g} s"
    except OSError as exc:
        return None, f"no child process: {exc}"
    if out.returncode < 0:
        return False, f"the check crashed (signal {-out.returncode})"
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or [""])[-1]
        return False, f"the check failed (exit code {out.returncode}): {last}"
    try:
        verdict = json.loads(out.stdout.strip().splitlines()[-1])
        return bool(verdict["ok"]), str(verdict.get("reason", ""))
    except (ValueError, IndexError, KeyError, TypeError):
        return False, "the check printed no verdict"


@functools.cache
def layout_checked() -> bool:
    """Whether the native calls may read dartpy's objects (pybind11's instance layout, as
    :func:`_value_pointer` reads it, holds for this dartpy build): the cached verdict for this
    build (:func:`build_key`), else a child process's check (:func:`probe_layout`), cached.
    Once per process; False means the fallback (dartpy's calls)."""
    key = build_key()
    cached = _read_verdict(key)
    if cached is not None:
        return cached
    ok, reason = _run_probe()
    if ok is None:
        return False
    _write_verdict(key, ok, reason)
    return ok


def probe_layout() -> None:
    """In the child (:data:`PROBE`): every native read and call the run makes, on a small arm
    in a world: the skeleton's and the world's addresses, the degrees of freedom's, a step
    made natively against dartpy's, and the model's M, h and g against dartpy's. Prints
    ``{"ok": ..., "reason": ...}``; a wrong layout may crash it instead, which the parent
    counts as a failure."""
    global _probing
    _probing = True
    loader = dart.utils.DartLoader()
    opts = loader.getOptions()
    opts.mDefaultRootJointType = dart.utils.DartLoaderRootJointType.FIXED
    loader.setOptions(opts)
    skel = loader.parseSkeletonString(_PROBE_URDF, "file:///rlfj_layout_probe.urdf")
    world = dart.simulation.World()
    world.setTimeStep(1e-3)
    world.addSkeleton(skel)
    skel.setPositions(np.array([0.3, -0.4]))
    skel.setVelocities(np.array([0.1, 0.2]))
    reason = ""
    ok = native_dynamics(skel) is not None
    if not ok:
        reason = "the model's functions do not check out"
    for bare in (True, False):
        if ok and native_links(skel, world, bare) is None:
            ok, reason = False, "an address does not check out"
    print(json.dumps({"ok": ok, "reason": reason}))
    sys.stdout.flush()


# -- calls through a function pointer, from numba -------------------------------------------


@intrinsic
def _call(typingctx: Any, fn: Any, this: Any) -> Any:
    """``void fn(this)``."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        fnty = ir.FunctionType(ir.VoidType(), [ir.IntType(64)])
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [args[1]])
        return context.get_dummy_value()

    return types.void(types.int64, types.int64), codegen


@intrinsic
def _call_f64(typingctx: Any, fn: Any, this: Any, x: Any) -> Any:
    """``void fn(this, double x)``."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        fnty = ir.FunctionType(ir.VoidType(), [ir.IntType(64), ir.DoubleType()])
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [args[1], args[2]])
        return context.get_dummy_value()

    return types.void(types.int64, types.int64, types.float64), codegen


@intrinsic
def _call_bool(typingctx: Any, fn: Any, this: Any, flag: Any) -> Any:
    """``void fn(this, bool flag)`` (``flag`` an int64, passed as C++'s one-byte bool)."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        i8 = ir.IntType(8)
        fnty = ir.FunctionType(ir.VoidType(), [ir.IntType(64), i8])
        flag = builder.trunc(args[2], i8)
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [args[1], flag])
        return context.get_dummy_value()

    return types.void(types.int64, types.int64, types.int64), codegen


@intrinsic
def _get_f64(typingctx: Any, fn: Any, this: Any) -> Any:
    """``double fn(this)``."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        fnty = ir.FunctionType(ir.DoubleType(), [ir.IntType(64)])
        return builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [args[1]])

    return types.float64(types.int64, types.int64), codegen


@intrinsic
def _get_i64(typingctx: Any, fn: Any, this: Any) -> Any:
    """``T* fn(this)`` (a pointer or reference returned), as an int64."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        fnty = ir.FunctionType(ir.IntType(64), [ir.IntType(64)])
        return builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [args[1]])

    return types.int64(types.int64, types.int64), codegen


@intrinsic
def _load_i64(typingctx: Any, address: Any) -> Any:
    """The int64 at ``address``."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        i64 = ir.IntType(64)
        return builder.load(builder.inttoptr(args[0], i64.as_pointer()))

    return types.int64(types.int64), codegen


@intrinsic
def _load_f64(typingctx: Any, address: Any) -> Any:
    """The double at ``address``."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        return builder.load(builder.inttoptr(args[0], ir.DoubleType().as_pointer()))

    return types.float64(types.int64), codegen


@kernel
def _vector_into(ref, out):  # pragma: no cover - compiled
    """An ``Eigen::VectorXd`` (data pointer, size) at ``ref`` into ``out``."""
    data = _load_i64(ref)
    for i in range(out.size):
        out[i] = _load_f64(data + 8 * i)


@kernel
def dynamics_at(fns, skel, dofs, q, qd, M, h, g, which):  # pragma: no cover - compiled
    """The model's state set to (``q``, ``qd``), then, as the bits of ``which`` ask
    (:data:`MASS` | :data:`BIAS` | :data:`GRAVITY`), M(q) into ``M``, h(q, q_dot) =
    C(q, q_dot) q_dot + g(q) into ``h``, g(q) into ``g``: DART's ``getMassMatrix``,
    ``getCoriolisAndGravityForces``, ``getGravityForces`` (Eigen's storage: the data pointer,
    then the rows; column-major)."""
    n = dofs.size
    for i in range(n):
        _call_f64(fns[0], dofs[i], q[i])
        _call_f64(fns[1], dofs[i], qd[i])
    if which & 1:
        ref = _get_i64(fns[2], skel)
        data = _load_i64(ref)
        rows = _load_i64(ref + 8)
        for j in range(n):
            for i in range(n):
                M[i, j] = _load_f64(data + 8 * (j * rows + i))
    if which & 2:
        _vector_into(_get_i64(fns[3], skel), h)
    if which & 4:
        _vector_into(_get_i64(fns[4], skel), g)


@kernel
def dynamics_at_packed(handle, q, qd, M, h, g, which):  # pragma: no cover - compiled
    """:func:`dynamics_at` with the addresses of :meth:`NativeDynamics.packed` (``handle``:
    that array, or a view of it in a law's arena)."""
    nf = 5  # len(DYNAMICS_SYMBOLS)
    n = q.size
    for i in range(n):
        d = np.int64(handle[nf + 1 + i])
        _call_f64(np.int64(handle[0]), d, q[i])
        _call_f64(np.int64(handle[1]), d, qd[i])
    skel = np.int64(handle[nf])
    if which & 1:
        ref = _get_i64(np.int64(handle[2]), skel)
        data = _load_i64(ref)
        rows = _load_i64(ref + 8)
        for j in range(n):
            for i in range(n):
                M[i, j] = _load_f64(data + 8 * (j * rows + i))
    if which & 2:
        _vector_into(_get_i64(np.int64(handle[3]), skel), h)
    if which & 4:
        _vector_into(_get_i64(np.int64(handle[4]), skel), g)


@kernel
def link_step(fns, skel, world, dofs, bare, force, pos, vel, dt):  # pragma: no cover - compiled
    """One step of the links under the joint forces ``force``, DART's calls made natively
    (``bare``: the unconstrained step, else ``World::step(true)``); the new positions and
    velocities into ``pos``, ``vel``."""
    n = dofs.size
    for i in range(n):
        _call_f64(fns[0], dofs[i], force[i])
    if bare:
        _call(fns[1], skel)
        _call_f64(fns[2], skel, dt)
        _call_f64(fns[3], skel, dt)
    else:
        _call_bool(fns[6], world, 1)
    for i in range(n):
        pos[i] = _get_f64(fns[4], dofs[i])
        vel[i] = _get_f64(fns[5], dofs[i])
