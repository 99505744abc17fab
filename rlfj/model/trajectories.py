"""Desired task-space trajectories x_d(t) and their first four time derivatives, in closed form.

The controllers need x_d, ẋ_d, ẍ_d and x⃛_d (eqs. (4), (5): F_d and its derivative Ḟ_d), and
feedback linearisation needs x_d⁽⁴⁾ as well. Every trajectory gives all five exactly.

A trajectory gives some task coordinates, named by :attr:`Trajectory.axes`; coordinates it does
not give are held by a :class:`Constant`. :meth:`Trajectory.derivatives` gives one instant: it uses
plain ``math`` on floats and writes into a caller-owned ``(5, k)`` array, so it allocates no
arrays. The loop takes x_d a batch of control samples at a time, by
:meth:`Trajectory.sample_into`, which writes the block of many times straight into the columns of
the caller's array: the built-in trajectories do that in one compiled kernel each
(:mod:`rlfj.model.trajectory_kernels`, the same arithmetic as their ``derivatives``).
:meth:`Trajectory.sample` and :meth:`Trajectory.sample_many` are conveniences for tests and plots.

Time before zero is treated as zero: ``derivatives(t)`` for ``t < 0`` returns the values at
``t = 0`` (for a path with ``ramp = 0`` that includes the full-speed velocity).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from bisect import bisect_right
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from rlfj.errors import ModelError
from rlfj.model import trajectory_kernels as tk
from rlfj.scenario import schema

if TYPE_CHECKING:
    from rlfj.model.kinematics import TaskSpace

__all__ = [
    "Constant",
    "CircleTrajectory",
    "FigureEightTrajectory",
    "RecordedTrajectory",
    "Trajectory",
    "TrajectorySample",
    "WaypointsTrajectory",
    "make_trajectory",
    "TRAJECTORY_TYPES",
]

#: Number of rows in a derivative block: x_d and its 1st..4th time derivatives.
ORDERS = 5


class TrajectorySample(NamedTuple):
    """x_d and its first four time derivatives at one instant, each of shape ``(k,)``."""

    x: np.ndarray
    xd: np.ndarray
    xdd: np.ndarray
    xddd: np.ndarray
    xdddd: np.ndarray


class Trajectory(ABC):
    """A desired path x_d(t) in ``len(axes)`` task coordinates, with exact derivatives.

    Subclasses implement :meth:`derivatives` (scalar time, in place) and :meth:`sample_many`
    (vectorised over times); :meth:`sample_into` (the loop's blocks) scatters the latter unless a
    subclass does better.
    """

    axes: tuple[str, ...]

    @property
    def dim(self) -> int:
        """k, the number of task coordinates this trajectory gives."""
        return len(self.axes)

    @abstractmethod
    def derivatives(self, t: float, out: np.ndarray) -> None:
        """Write x_d(t) and its 1st..4th time derivatives into ``out[0..4, :k]``.

        ``out`` must be a float64 array of shape ``(5, k)``; it is overwritten entirely.
        """

    @abstractmethod
    def sample_many(self, t: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`derivatives`: for times of shape ``(N,)`` return ``(N, 5, k)``."""

    def sample_into(self, t: np.ndarray, out: np.ndarray, idx: np.ndarray) -> None:
        """:meth:`sample_many` into a caller's block: ``out[i, :, idx[j]]`` (rows x_d, ẋ_d, ...)
        of coordinate j at ``t[i]``, for float64 times ``t`` (N,), an (M >= N, 5, n) float64
        ``out`` and int64 columns ``idx`` (k,); other columns are left alone.

        The built-in trajectories write it in one compiled kernel, without allocating."""
        out[: len(t), :, idx] = self.sample_many(t)

    def sample(self, t: float) -> TrajectorySample:
        """x_d and its derivatives at ``t`` as a :class:`TrajectorySample` (allocates)."""
        out = np.empty((ORDERS, self.dim))
        self.derivatives(t, out)
        return TrajectorySample(*(row.copy() for row in out))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(axes={self.axes!r})"


def _times(t: np.ndarray) -> np.ndarray:
    """Times as the kernels take them: a contiguous float64 (N,) array."""
    return np.ascontiguousarray(t, dtype=float).reshape(-1)


def _compiled_many(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    """:meth:`Trajectory.sample_many` of a built-in trajectory: its kernel into a new array."""
    t = _times(t)
    out = np.empty((t.size, ORDERS, traj.dim))
    traj.sample_into(t, out, np.arange(traj.dim, dtype=np.int64))
    return out


def _check_axes(axes: Sequence[str], k: int | None = None) -> tuple[str, ...]:
    axes = tuple(axes)
    if not axes:
        raise ValueError("a trajectory needs at least one axis")
    if len(set(axes)) != len(axes):
        raise ValueError(f"trajectory axes must be distinct, got {list(axes)}")
    if k is not None and len(axes) != k:
        raise ValueError(f"expected {k} axes, got {len(axes)}: {list(axes)}")
    return axes


# --------------------------------------------------------------------------- constant


class Constant(Trajectory):
    """x_d(t) = value for all t; every derivative is zero.

    Holds the task coordinates (and augmentations) that no trajectory gives at their initial value.
    """

    def __init__(self, axes: Sequence[str], value: Sequence[float] | np.ndarray):
        self.axes = _check_axes(axes)
        v = np.ascontiguousarray(value, dtype=float).reshape(-1)
        if v.shape != (len(self.axes),):
            raise ValueError(f"value has {v.size} entries, axes has {len(self.axes)}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"value must be finite, got {v.tolist()}")
        self.value = v
        self._block = np.zeros((ORDERS, len(self.axes)))
        self._block[0] = v

    def derivatives(self, t: float, out: np.ndarray) -> None:
        out[...] = self._block

    def sample_many(self, t: np.ndarray) -> np.ndarray:
        return _compiled_many(self, t)

    def sample_into(self, t: np.ndarray, out: np.ndarray, idx: np.ndarray) -> None:
        tk.constant_block(self.value, t, out, idx)


# --------------------------------------------------------------------------- angle profile


class AngleProfile:
    """The phase a(t) of the periodic paths and its 1st..4th derivatives.

    The rate ȧ rises from 0 to ω over the ramp time T as ȧ = ω s(u), s(u) = 10u³ − 15u⁴ + 6u⁵,
    u = t/T, so for 0 ≤ t < T

        a    = a₀ + ωT (5/2 u⁴ − 3u⁵ + u⁶)
        ȧ    = ω (10u³ − 15u⁴ + 6u⁵)
        ä    = ω/T  (30u² − 60u³ + 30u⁴)
        a⃛    = ω/T² (60u − 180u² + 120u³)
        a⁽⁴⁾ = ω/T³ (60 − 360u + 360u²)

    and for t ≥ T: a = a₀ + ωT/2 + ω(t − T), ȧ = ω, higher derivatives zero. With T = 0 the rate
    is ω from t = 0. s'(1) = s''(1) = 0, so a, ȧ, ä and a⃛ are continuous at t = T; a⁽⁴⁾ jumps
    from 60ω/T³ to 0 there (and from 0 to 60ω/T³ at t = 0 if the path were extended backwards).
    """

    __slots__ = (
        "a0", "omega", "ramp", "_inv_ramp", "_c0", "_c2", "_c3", "_c4", "_a_ramp_end", "params"
    )  # fmt: skip

    def __init__(self, angular_velocity: float, ramp: float, start_angle: float):
        if not math.isfinite(angular_velocity) or not math.isfinite(start_angle):
            raise ValueError("angular_velocity and start_angle must be finite")
        if not (ramp >= 0.0 and math.isfinite(ramp)):
            raise ValueError(f"ramp must be a finite time >= 0, got {ramp!r}")
        self.a0 = float(start_angle)
        self.omega = float(angular_velocity)
        self.ramp = float(ramp)
        w, T = self.omega, self.ramp
        self._inv_ramp = 1.0 / T if T > 0.0 else 0.0
        self._c0 = w * T  # a
        self._c2 = w / T if T > 0.0 else 0.0  # ä
        self._c3 = w / (T * T) if T > 0.0 else 0.0  # a⃛
        self._c4 = w / (T * T * T) if T > 0.0 else 0.0  # a⁽⁴⁾
        self._a_ramp_end = self.a0 + 0.5 * w * T
        #: the constants in the kernels' layout (:data:`rlfj.model.trajectory_kernels.PROFILE`)
        self.params = np.array(
            [
                *(self.a0, self.omega, self.ramp, self._inv_ramp),
                *(self._c0, self._c2, self._c3, self._c4, self._a_ramp_end),
            ]
        )

    def __call__(self, t: float) -> tuple[float, float, float, float, float]:
        """a(t), ȧ, ä, a⃛, a⁽⁴⁾ (the compiled :func:`rlfj.model.trajectory_kernels.phase`, which the
        blocks use too)."""
        return tk.phase(self.params, float(t))  # type: ignore[no-any-return]


def _unit_phasor_derivs(
    a: float, a1: float, a2: float, a3: float, a4: float
) -> tuple[float, float, float, float, float, float, float, float, float, float]:
    """cos a(t), sin a(t) and their 1st..4th time derivatives (Faà di Bruno).

    d^k/dt^k e^{i a} = e^{i a} (Q_k + i P_k) with
    P₁ = ȧ, Q₁ = 0; P₂ = ä, Q₂ = −ȧ²; P₃ = a⃛ − ȧ³, Q₃ = −3ȧä;
    P₄ = a⁽⁴⁾ − 6ȧ²ä, Q₄ = ȧ⁴ − 4ȧa⃛ − 3ä².
    Returns (cos, sin, dcos, dsin, ..., d⁴cos, d⁴sin).
    """
    return tk.unit_phasor(a, a1, a2, a3, a4)  # type: ignore[no-any-return]


# --------------------------------------------------------------------------- circle


class CircleTrajectory(Trajectory):
    """A circle in the plane of two task coordinates.

    x_d(t) = c + r (cos a(t), sin a(t)), the first axis taking the cosine; a(t) is the ramped phase
    of :class:`AngleProfile` (rate ω after ``ramp`` seconds, so the speed is then r|ω|). At t = 0
    the point is c + r (cos a₀, sin a₀). x_d⁽⁴⁾ jumps at t = ramp (a⁽⁴⁾ does); lower orders are
    continuous.
    """

    def __init__(
        self,
        center: Sequence[float],
        radius: float,
        angular_velocity: float,
        axes: Sequence[str] = ("x", "y"),
        ramp: float = 0.0,
        start_angle: float = 0.0,
    ):
        self.axes = _check_axes(axes, 2)
        if len(center) != 2:
            raise ValueError(f"center needs 2 values, got {len(center)}")
        if not (radius > 0.0 and math.isfinite(radius)):
            raise ValueError(f"radius must be positive and finite, got {radius!r}")
        self.center = (float(center[0]), float(center[1]))
        self.radius = float(radius)
        self.phase = AngleProfile(angular_velocity, ramp, start_angle)
        self._params = np.array([*self.phase.params, *self.center, self.radius])

    @classmethod
    def from_spec(cls, spec: schema.Circle) -> CircleTrajectory:
        return cls(
            center=spec.center,
            radius=spec.radius,
            angular_velocity=spec.angular_velocity,
            axes=spec.axes,
            ramp=spec.ramp,
            start_angle=spec.start_angle,
        )

    def derivatives(self, t: float, out: np.ndarray) -> None:
        c0, s0, c1, s1, c2, s2, c3, s3, c4, s4 = _unit_phasor_derivs(*self.phase(t))
        r = self.radius
        out[0, 0] = self.center[0] + r * c0
        out[0, 1] = self.center[1] + r * s0
        out[1, 0] = r * c1
        out[1, 1] = r * s1
        out[2, 0] = r * c2
        out[2, 1] = r * s2
        out[3, 0] = r * c3
        out[3, 1] = r * s3
        out[4, 0] = r * c4
        out[4, 1] = r * s4

    def sample_many(self, t: np.ndarray) -> np.ndarray:
        return _compiled_many(self, t)

    def sample_into(self, t: np.ndarray, out: np.ndarray, idx: np.ndarray) -> None:
        tk.circle_block(self._params, t, out, idx)


# --------------------------------------------------------------------------- figure eight


class FigureEightTrajectory(Trajectory):
    """A 1:2 Lissajous figure eight in the plane of two task coordinates.

    x_d(t) = c + (W/2 · sin a(t), H/2 · sin 2a(t)), W = ``width`` and H = ``height`` being the full
    extents along the first and second axis; a(t) is the ramped phase of :class:`AngleProfile`.
    The path crosses itself at the centre c (a = 0, π) and one lap takes Δa = 2π. With a₀ = 0 it
    starts at c heading into the (+, +) quadrant.
    """

    def __init__(
        self,
        center: Sequence[float],
        width: float,
        height: float,
        angular_velocity: float,
        axes: Sequence[str] = ("x", "y"),
        ramp: float = 0.0,
        start_angle: float = 0.0,
    ):
        self.axes = _check_axes(axes, 2)
        if len(center) != 2:
            raise ValueError(f"center needs 2 values, got {len(center)}")
        for name, v in (("width", width), ("height", height)):
            if not (v > 0.0 and math.isfinite(v)):
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        self.center = (float(center[0]), float(center[1]))
        self.width = float(width)
        self.height = float(height)
        self.phase = AngleProfile(angular_velocity, ramp, start_angle)
        self._hw = 0.5 * self.width
        self._hh = 0.5 * self.height
        self._params = np.array([*self.phase.params, *self.center, self._hw, self._hh])

    @classmethod
    def from_spec(cls, spec: schema.FigureEight) -> FigureEightTrajectory:
        return cls(
            center=spec.center,
            width=spec.width,
            height=spec.height,
            angular_velocity=spec.angular_velocity,
            axes=spec.axes,
            ramp=spec.ramp,
            start_angle=spec.start_angle,
        )

    def derivatives(self, t: float, out: np.ndarray) -> None:
        a, a1, a2, a3, a4 = self.phase(t)
        _, x0, _, x1, _, x2, _, x3, _, x4 = _unit_phasor_derivs(a, a1, a2, a3, a4)
        _, y0, _, y1, _, y2, _, y3, _, y4 = _unit_phasor_derivs(
            2.0 * a, 2.0 * a1, 2.0 * a2, 2.0 * a3, 2.0 * a4
        )
        hw, hh = self._hw, self._hh
        out[0, 0] = self.center[0] + hw * x0
        out[0, 1] = self.center[1] + hh * y0
        out[1, 0] = hw * x1
        out[1, 1] = hh * y1
        out[2, 0] = hw * x2
        out[2, 1] = hh * y2
        out[3, 0] = hw * x3
        out[3, 1] = hh * y3
        out[4, 0] = hw * x4
        out[4, 1] = hh * y4

    def sample_many(self, t: np.ndarray) -> np.ndarray:
        return _compiled_many(self, t)

    def sample_into(self, t: np.ndarray, out: np.ndarray, idx: np.ndarray) -> None:
        tk.figure_eight_block(self._params, t, out, idx)


# --------------------------------------------------------------------------- waypoints

_Vec = list[float]
_Segment = tuple[float, float, _Vec, _Vec, _Vec, _Vec, _Vec, _Vec]


class WaypointsTrajectory(Trajectory):
    """Quintic segments through ``points`` at ``times``, at rest (ẋ = ẍ = 0) at every waypoint.

    On segment i, with h = tᵢ₊₁ − tᵢ, τ = (t − tᵢ)/h and Δ = pᵢ₊₁ − pᵢ:

        x_d = pᵢ + Δ s(τ),  s(τ) = 10τ³ − 15τ⁴ + 6τ⁵,   x_d⁽ⁿ⁾ = Δ s⁽ⁿ⁾(τ) / hⁿ,

    s' = 30τ² − 60τ³ + 30τ⁴, s'' = 60τ − 180τ² + 120τ³, s''' = 60 − 360τ + 360τ²,
    s⁽⁴⁾ = −360 + 720τ.
    x_d, ẋ_d, ẍ_d are continuous; x⃛_d and x_d⁽⁴⁾ jump at the waypoints. Before ``times[0]`` the
    first point is held, after ``times[-1]`` the last, with all derivatives zero.
    """

    def __init__(
        self,
        axes: Sequence[str],
        times: Sequence[float],
        points: Sequence[Sequence[float]] | np.ndarray,
    ):
        self.axes = _check_axes(axes)
        k = len(self.axes)
        tt = np.asarray(times, dtype=float).reshape(-1)
        pp = np.asarray(points, dtype=float)
        if tt.size < 2:
            raise ValueError(f"waypoints need at least 2 times, got {tt.size}")
        if pp.shape != (tt.size, k):
            raise ValueError(
                f"points must have shape ({tt.size}, {k}) for {tt.size} times and axes "
                f"{list(self.axes)}, got {pp.shape}"
            )
        if not (np.all(np.isfinite(tt)) and np.all(np.isfinite(pp))):
            raise ValueError("waypoint times and points must be finite")
        if np.any(np.diff(tt) <= 0.0):
            raise ValueError(f"waypoint times must be strictly increasing, got {tt.tolist()}")
        self.times = np.ascontiguousarray(tt)
        self.points = np.ascontiguousarray(pp)
        self._t: list[float] = tt.tolist()
        h = np.diff(tt)
        d = np.diff(pp, axis=0)
        self._first: list[float] = pp[0].tolist()
        self._last: list[float] = pp[-1].tolist()
        # Per segment: 1/h and Δ/hʳ for r = 0..4, (n_seg,) and (n_seg, 5, k), for the kernel;
        # the scalar path has the same numbers as lists
        self._inv_h = 1.0 / h
        self._rates = np.array([[d[i] / h[i] ** r for r in range(ORDERS)] for i in range(h.size)])
        # Per segment: (t_i, 1/h, p_i, Δ, Δ/h, Δ/h², Δ/h³, Δ/h⁴), each vector a list of floats.
        self._segments: list[_Segment] = []
        for i in range(tt.size - 1):
            d0, d1, d2, d3, d4 = self._rates[i].tolist()
            self._segments.append(
                (float(tt[i]), float(self._inv_h[i]), pp[i].tolist(), d0, d1, d2, d3, d4)
            )
        self._range = range(k)

    @classmethod
    def from_spec(cls, spec: schema.Waypoints) -> WaypointsTrajectory:
        return cls(axes=spec.axes, times=spec.times, points=spec.points)

    def _hold(self, p: list[float], out: np.ndarray) -> None:
        out[1:] = 0.0
        for j in self._range:
            out[0, j] = p[j]

    def derivatives(self, t: float, out: np.ndarray) -> None:
        i = bisect_right(self._t, t) - 1
        if i < 0:
            self._hold(self._first, out)
            return
        if i >= len(self._segments):
            self._hold(self._last, out)
            return
        t0, inv_h, p, d0, d1, d2, d3, d4 = self._segments[i]
        s0, s1, s2, s3, s4 = tk.quintic((t - t0) * inv_h)
        for j in self._range:
            out[0, j] = p[j] + d0[j] * s0
            out[1, j] = d1[j] * s1
            out[2, j] = d2[j] * s2
            out[3, j] = d3[j] * s3
            out[4, j] = d4[j] * s4

    def sample_many(self, t: np.ndarray) -> np.ndarray:
        return _compiled_many(self, t)

    def sample_into(self, t: np.ndarray, out: np.ndarray, idx: np.ndarray) -> None:
        tk.waypoints_block(self.times, self._inv_h, self.points, self._rates, t, out, idx)


# --------------------------------------------------------------------------- recorded


class RecordedTrajectory(Trajectory):
    """x_d from a recorded task signal or recorded joint positions (``trajectory: {type:
    recorded}``).

    With ``signal: joints`` the recording's link-side positions q_i, aligned onto a uniform grid
    (:func:`rlfj.outputs.recorded.read_recorded`), become the task signal x_i = h(q_i) through
    the scenario's forward kinematics h (:class:`rlfj.model.kinematics.TaskSpace`; angular
    coordinates unwrapped along the recording), and are then smoothed as a task signal is.

    The recording (t_i, x_i) is put on a uniform grid at its median rate (a not-a-knot cubic
    spline through its own stamps), mirror-extended and passed through the zero-phase low-pass
    |H(f)|² = 1/(1 + (f/f_s)^8), f_s = ``smoothing_hz``
    (:func:`rlfj.model.filters.lowpass_derivatives`);
    x_d and its 1st..4th derivatives are L[x] and (i2πf)^k L[x] on that grid, linear between grid
    samples. The mirror extension makes the odd derivatives zero at both ends. Outside the
    recording, x_d holds its first or last value with zero derivatives.
    """

    def __init__(
        self,
        axes: Sequence[str],
        t: np.ndarray,
        x: np.ndarray,
        smoothing_hz: float,
        time_offset: float = 0.0,
    ):
        from scipy.interpolate import CubicSpline

        from rlfj.model.filters import lowpass_derivatives

        self.axes = _check_axes(axes, x.shape[1])
        t = np.asarray(t, dtype=float)
        if t.size < 4 or np.any(np.diff(t) <= 0):
            raise ValueError("a recorded trajectory needs at least 4 samples at increasing times")
        dt = float(np.median(np.diff(t)))
        grid = t[0] + np.arange(int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1) * dt
        xs = CubicSpline(t, x, axis=0)(grid)
        self.grid = grid - t[0] - time_offset  # run time of each grid sample
        self.rows = np.stack(lowpass_derivatives(xs, 1.0 / dt, smoothing_hz, (0, 1, 2, 3, 4)))
        self.smoothing_hz = float(smoothing_hz)

    @classmethod
    def from_spec(
        cls, spec: Any, base_dir: Any = None, task: TaskSpace | None = None
    ) -> RecordedTrajectory:
        """The trajectory of a ``recorded`` spec; ``signal: joints`` needs the scenario's
        ``task`` (its forward kinematics h; the kinematic model is moved)."""
        from rlfj.outputs.recorded import read_task_signal

        p = _beside(spec.file, base_dir)
        if getattr(spec, "signal", "task") == "joints":
            if task is None:
                raise ValueError("a recorded joint signal needs the task space (task=...)")
            return cls.from_joint_positions(spec, p, base_dir, task)
        t, x = read_task_signal(p, spec.axes, spec.columns, spec.group, spec.time, spec.time_unit)
        return cls(spec.axes, t, x, spec.smoothing_hz, spec.time_offset)

    @classmethod
    def from_joint_positions(
        cls, spec: Any, path: Path, base_dir: Any, task: TaskSpace
    ) -> RecordedTrajectory:
        """x_d = L[h(q_rec)]: the link positions q_rec of the recording ``path`` (its log map
        ``spec.map``: a file or inline keys) through the task's forward kinematics h, on the
        recording's grid, then the smoothing of the task signal. A problem is a
        :class:`~rlfj.errors.ModelError` at its scenario key (``trajectory.map...``,
        ``trajectory.file``, ``trajectory.axes``)."""
        from rlfj.outputs.recorded import RecordedLogError, detect_format, read_recorded

        lmap = _joint_log_map(spec.map, base_dir)
        axes = list(task.names) if spec.axes is None else list(spec.axes)
        for a in axes:
            if a not in task.names:
                raise ModelError(
                    f"trajectory axis '{a}' is not a task coordinate ({', '.join(task.names)})",
                    key="trajectory.axes",
                )
        try:
            fmt = detect_format(path)
            if fmt in ("csv", "parquet") and lmap is None:
                raise ModelError(
                    f"a {fmt.upper()} recording needs a log map with the link columns "
                    '(map: {link: {columns: "q_{joint}"}, time: t})',
                    key="trajectory.map",
                )
            log = read_recorded(path, task.joint_names, lmap, require=("link",), roles=("link",))
        except RecordedLogError as exc:
            raise ModelError(str(exc), key="trajectory.file") from None
        if not log.valid.all():
            bad = np.flatnonzero(~log.valid)
            raise ModelError(
                f"{path}: the link positions have gaps (no samples over {log.t[bad[0]]:.4g} .. "
                f"{log.t[bad[-1]]:.4g} s of the recording): a recorded joint trajectory needs an "
                "unbroken recording",
                key="trajectory.file",
            )
        q = log.signals["link"]
        x = np.empty((q.shape[0], len(task.names)))
        J = np.zeros((task.n, task.n))
        zero = np.zeros(task.n)
        for i in range(q.shape[0]):
            task.kin.set_state(np.ascontiguousarray(q[i]), zero)
            task.evaluate(x[i], J)
        cols = [list(task.names).index(a) for a in axes]
        x = x[:, cols]
        angular = np.asarray(task.angular)[cols]
        if angular.any():  # a recorded rotation through +-pi is one motion, not a jump
            x[:, angular] = np.unwrap(x[:, angular], axis=0)
        return cls(axes, log.t, x, spec.smoothing_hz, spec.time_offset)

    def sample_many(self, t: np.ndarray) -> np.ndarray:
        t = _times(t)
        out = np.empty((t.size, ORDERS, self.dim))
        g = self.grid
        for k in range(ORDERS):
            for j in range(self.dim):
                out[:, k, j] = np.interp(t, g, self.rows[k, :, j])
        outside = (t < g[0]) | (t > g[-1])
        out[outside, 1:, :] = 0.0
        return out

    def derivatives(self, t: float, out: np.ndarray) -> None:
        out[...] = self.sample_many(np.array([t]))[0]

    def sample_into(self, t: np.ndarray, out: np.ndarray, idx: np.ndarray) -> None:
        vals = self.sample_many(t)
        for j in range(self.dim):
            out[: len(t), :, idx[j]] = vals[:, :, j]


def _beside(file: str, base_dir: Any) -> Path:
    """``file`` relative to the scenario's folder ``base_dir`` (an absolute one as it is)."""
    p = Path(file)
    return p if p.is_absolute() or base_dir is None else Path(base_dir) / p


def _joint_log_map(m: Any, base_dir: Any) -> Any:
    """The log map of a recorded joint signal: a YAML file (relative to the scenario) or the
    map's keys inline (an error at the key it is about: ``trajectory.map.link.field``)."""
    from rlfj.outputs.recorded import RecordedLogError, load_log_map, log_map_from

    if m is None:
        return None
    try:
        if isinstance(m, str):
            lmap = load_log_map(_beside(m, base_dir))
        else:
            lmap = log_map_from(m, "trajectory.map")
    except RecordedLogError as exc:
        words = str(exc)
        if isinstance(m, str):
            raise ModelError(words, key="trajectory.map") from None
        sub, _, why = words.removeprefix("trajectory.map: ").partition(": ")
        key = "trajectory.map" if sub.startswith("(") else f"trajectory.map.{sub}"
        raise ModelError(why, key=key) from None
    if lmap.link is None:
        raise ModelError(
            "the log map gives no link positions q (map key 'link', e.g. "
            "{link: {topic: /joint_states, field: position}})",
            key="trajectory.map",
        )
    return lmap


# --------------------------------------------------------------------------- factory

#: ``trajectory.type`` -> the class that builds it from its schema spec.
TRAJECTORY_TYPES: dict[str, Callable[[Any], Trajectory]] = {
    "circle": CircleTrajectory.from_spec,
    "figure_eight": FigureEightTrajectory.from_spec,
    "waypoints": WaypointsTrajectory.from_spec,
    "recorded": RecordedTrajectory.from_spec,
}


def make_trajectory(spec: Any, base_dir: Any = None, task: TaskSpace | None = None) -> Trajectory:
    """Build the trajectory a validated scenario ``trajectory:`` spec describes (``base_dir``:
    the scenario's folder, where a recorded trajectory's file is looked up; ``task``: the task
    space whose forward kinematics turns recorded joint positions into x_d)."""
    kind = getattr(spec, "type", None)
    if kind == "recorded":
        return RecordedTrajectory.from_spec(spec, base_dir, task)
    try:
        build = TRAJECTORY_TYPES[kind]  # type: ignore[index]
    except KeyError:
        raise TypeError(
            f"unknown trajectory spec {type(spec).__name__} (type={kind!r}); "
            f"valid types: {', '.join(sorted(TRAJECTORY_TYPES))}"
        ) from None
    return build(spec)
