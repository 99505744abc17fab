"""Open-loop motor torques, for validation and identification runs.

u(t) = table(t) + sum of the named signal shapes of each joint [+ kp (phi_h - phi_m) - kd phi_m_dot,
the optional motor-side ``hold``]. The table is a CSV file (a
``t`` column and one column per joint, by joint name; without a header, the columns are t
then the joints in order) or inline ``t`` / ``u`` rows; between rows it is interpolated
linearly or held, and held at its ends. The measurement is used by the hold alone.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from rlfj._accel.arena import ArenaLayout, at
from rlfj._accel.jit import kernel
from rlfj.controllers.base import (
    Command,
    CompiledLaw,
    Controller,
    ControllerContext,
    Measurement,
    Reference,
)
from rlfj.errors import ModelError, did_you_mean
from rlfj.scenario import schema

#: the law's one field; the constants follow: has_table, hold, rows N, signals m, the table's
#: t (N) and its columns u_j (n x N, joint by joint), then 9 values per signal (joint, shape,
#: start, offset, amplitude, frequency, frequency_end, sweep, phase), then has_hold and, with
#: it, kp (n), kd (n), phi_h (n)
ARENA = ArenaLayout(("u", "v"))
_U, _P = ARENA.coeffs("u"), ARENA.end_coeffs()
SHAPES = ("constant", "step", "sine", "square", "chirp")
SIGNAL_WIDTH = 9


def read_torque_csv(path: Path, joints: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(t (N,), u (N, n)) from a CSV table; columns by joint name when there is a header."""
    try:
        lines = path.read_text().splitlines()
        rows = [r for r in csv.reader(lines) if r and any(c.strip() for c in r)]
    except OSError as exc:
        raise ModelError(
            f"controller.table.file: cannot read {path}: {exc}", key="controller.table.file"
        ) from None
    if not rows:
        raise ModelError(f"controller.table.file: {path} is empty", key="controller.table.file")
    header = [c.strip() for c in rows[0]]
    try:
        float(header[0])
        cols = ["t", *joints]
        body = rows
    except ValueError:
        cols, body = header, rows[1:]
    if "t" not in cols:
        raise ModelError(
            f"controller.table.file: {path} has no 't' column", key="controller.table.file"
        )
    for c in cols:
        if c != "t" and c not in joints:
            raise ModelError(
                f"controller.table.file: column '{c}' of {path} is not a joint"
                f"{did_you_mean(c, joints)}",
                key="controller.table.file",
            )
    try:
        data = np.array([[float(v) for v in r] for r in body], dtype=float)
    except ValueError as exc:
        raise ModelError(
            f"controller.table.file: {path}: {exc}", key="controller.table.file"
        ) from None
    if data.ndim != 2 or data.shape[1] != len(cols):
        raise ModelError(
            f"controller.table.file: {path}: every row needs {len(cols)} values",
            key="controller.table.file",
        )
    t = data[:, cols.index("t")]
    if np.any(np.diff(t) <= 0):
        raise ModelError(
            f"controller.table.file: {path}: t must be strictly increasing",
            key="controller.table.file",
        )
    u = np.zeros((len(t), len(joints)))
    for i, c in enumerate(cols):
        if c != "t":
            u[:, joints.index(c)] = data[:, i]
    return t, u


def shape_value(s: Any, t: float) -> float:
    """The value of one named signal shape at time t (see rlfj.scenario.schema.SignalShape)."""
    tau = t - s.start
    if s.shape == "constant":
        return s.offset
    if tau < 0:
        return s.offset if s.shape != "step" else s.offset
    if s.shape == "step":
        return s.offset + s.amplitude
    if s.shape in ("sine", "square"):
        v = math.sin(2.0 * math.pi * s.frequency * tau + s.phase)
        if s.shape == "square":
            v = 1.0 if v >= 0 else -1.0
        return s.offset + s.amplitude * v
    # chirp: instantaneous frequency f0 + (f1 - f0) tau / sweep, held at f1 after the sweep
    f0 = s.frequency
    f1 = s.frequency if s.frequency_end is None else s.frequency_end
    T = s.sweep if s.sweep is not None else 1.0
    if tau <= T:
        ph = 2.0 * math.pi * (f0 * tau + 0.5 * (f1 - f0) * tau * tau / T)
    else:
        ph = 2.0 * math.pi * (f0 * T + 0.5 * (f1 - f0) * T + f1 * (tau - T))
    return s.offset + s.amplitude * math.sin(ph + s.phase)


@kernel(inline="always")
def _shape(a, o, t):  # pragma: no cover - compiled
    """:func:`shape_value` of the signal whose 9 constants start at a[o], at time t."""
    shape, t0, off, amp = a[o + 1], a[o + 2], a[o + 3], a[o + 4]
    tau = t - t0
    if shape == 0.0:  # constant
        return off
    if tau < 0:
        return off
    if shape == 1.0:  # step
        return off + amp
    freq = a[o + 5]
    if shape == 2.0 or shape == 3.0:  # sine, square
        v = math.sin(2.0 * math.pi * freq * tau + a[o + 8])
        if shape == 3.0:
            v = 1.0 if v >= 0 else -1.0
        return off + amp * v
    f0, f1, T = freq, a[o + 6], a[o + 7]
    if tau <= T:
        ph = 2.0 * math.pi * (f0 * tau + 0.5 * (f1 - f0) * tau * tau / T)
    else:
        ph = 2.0 * math.pi * (f0 * T + 0.5 * (f1 - f0) * T + f1 * (tau - T))
    return off + amp * math.sin(ph + a[o + 8])


@kernel(inline="always")
def _interp(x, a, xp, fp, N):  # pragma: no cover - compiled
    """np.interp(x, a[xp:xp+N], a[fp:fp+N]) for one x, by numpy's own steps (the ends held, an
    exact knot returned as is, the other form of the line when the first is not a number)."""
    if x < a[xp]:
        return a[fp]
    if x > a[xp + N - 1]:
        return a[fp + N - 1]
    lo, hi = 0, N - 1  # the last knot j with a[xp + j] <= x
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if a[xp + mid] <= x:
            lo = mid
        else:
            hi = mid
    j = hi if a[xp + hi] <= x else lo
    if j == N - 1 or a[xp + j] == x:
        return a[fp + j]
    slope = (a[fp + j + 1] - a[fp + j]) / (a[xp + j + 1] - a[xp + j])
    r = slope * (x - a[xp + j]) + a[fp + j]
    if math.isnan(r):
        r = slope * (x - a[xp + j + 1]) + a[fp + j + 1]
        if math.isnan(r) and a[fp + j] == a[fp + j + 1]:
            r = a[fp + j]
    return r


@kernel
def open_loop_law(ci, cf, ti, work, theta, theta_dot, phi, phi_dot, xd, t, a):  # pragma: no cover
    """u(t) = table(t) + the signal shapes, on the arena ``a`` (:data:`ARENA`). The measurement
    is not used. Returns +inf (no orientation evaluated)."""
    n = theta.shape[0]
    ou, P = at(_U, n), at(_P, n)
    has_table, hold, N, m = a[P], a[P + 1], int(a[P + 2]), int(a[P + 3])
    xp = P + 4
    cols = xp + N
    for j in range(n):
        a[ou + j] = 0.0
    if has_table != 0.0:
        if hold != 0.0:  # the last row with t_k <= t (np.searchsorted(..., "right") - 1)
            k = 0
            for r in range(N):
                if a[xp + r] <= t:
                    k = r
            for j in range(n):
                a[ou + j] = a[cols + j * N + k]
        else:
            for j in range(n):
                a[ou + j] = _interp(t, a, xp, cols + j * N, N)
    sig = cols + n * N
    for s in range(m):
        o = sig + SIGNAL_WIDTH * s
        j = int(a[o])
        a[ou + j] += _shape(a, o, t)
    h = sig + SIGNAL_WIDTH * m
    if a[h] != 0.0:  # the motor-side hold
        for j in range(n):
            a[ou + j] += (
                a[h + 1 + j] * (a[h + 1 + 2 * n + j] - phi[j]) - a[h + 1 + n + j] * phi_dot[j]
            )
    return math.inf


class OpenLoop(Controller):
    Spec = schema.OpenLoop  # the section, validated as the scenario loads

    def __init__(self, context: ControllerContext):
        super().__init__(context)
        self._arena = np.zeros(ARENA.size(self.n))
        self.u = ARENA.views(self._arena, self.n)["u"]
        self._cmd = Command(self.u, {})

    @classmethod
    def example_config(cls) -> dict[str, Any]:
        return {
            "type": "open_loop",
            "rate": 1000.0,
            "table": {"t": [0.0, 1.0], "u": [[18.0, 2.0], [18.0, 2.0]]},
            "signals": [{"joint": "j2", "shape": "sine", "amplitude": 0.5, "frequency": 1.0}],
        }

    def reset(self, spec: Any, rng: np.random.Generator) -> None:
        joints = tuple(self.context.joint_names)
        self._t: np.ndarray | None = None
        table = spec.table
        if table is not None:
            if table.file is not None:
                base = self.context.base_dir or Path.cwd()
                p = Path(table.file)
                self._t, self._u = read_torque_csv(p if p.is_absolute() else base / p, joints)
            else:
                self._t = np.asarray(table.t, dtype=float)
                self._u = np.asarray(table.u, dtype=float)
                if self._u.ndim != 2 or self._u.shape[1] != len(joints):
                    raise ModelError(
                        f"controller.table.u: every row needs {len(joints)} values (one per joint:"
                        f" {', '.join(joints)})",
                        key="controller.table.u",
                    )
            self._hold = table.interpolation == "hold"
        self._signals = []
        for s in spec.signals:
            if s.joint not in joints:
                raise ModelError(
                    f"controller.signals: unknown joint '{s.joint}'{did_you_mean(s.joint, joints)}",
                    key="controller.signals",
                )
            self._signals.append((joints.index(s.joint), s))
        self._motor_hold: np.ndarray | None = None
        if spec.hold is not None:
            h = spec.hold
            if len(h.kp) != len(joints):
                raise ModelError(
                    f"controller.hold: kp, kd and phi need {len(joints)} values (one per joint: "
                    f"{', '.join(joints)})",
                    key="controller.hold",
                )
            self._motor_hold = np.array([h.kp, h.kd, h.phi], dtype=float)
        self._pack()

    def _pack(self) -> None:
        """The arena: u, then the constants of :data:`ARENA`'s comment."""
        n = self.n
        table = self._t is not None
        N = 0 if self._t is None else len(self._t)
        head = [1.0 if table else 0.0, 1.0 if table and self._hold else 0.0, float(N)]
        parts = [np.zeros(n), np.array([*head, float(len(self._signals))])]
        if self._t is not None:
            parts += [self._t, np.ascontiguousarray(self._u.T).reshape(-1)]
        for j, s in self._signals:
            f1 = s.frequency if s.frequency_end is None else s.frequency_end
            T = s.sweep if s.sweep is not None else 1.0
            parts.append(
                np.array(
                    [j, SHAPES.index(s.shape), s.start, s.offset, s.amplitude, s.frequency, f1, T,
                     s.phase],
                    dtype=float,
                )
            )  # fmt: skip
        if self._motor_hold is None:
            parts.append(np.zeros(1))
        else:
            parts += [np.ones(1), self._motor_hold.reshape(-1)]
        self._arena = np.concatenate(parts)
        self.u = ARENA.views(self._arena, n)["u"]
        self._cmd = Command(self.u, {})

    def compiled_law(self) -> CompiledLaw | None:
        return CompiledLaw(open_loop_law, self._arena, ARENA, {}, OpenLoop.update)

    def update(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        """u(t), compiled (:func:`open_loop_law`); :meth:`update_reference` in numpy."""
        th, thd, ph, phd = measurement
        e = _EMPTY
        open_loop_law(e[0], e[1], e[2], e[3], th, thd, ph, phd, reference.derivs, t, self._arena)
        return self._cmd

    def update_reference(self, t: float, measurement: Measurement, reference: Reference) -> Command:
        u = self.u
        if self._t is not None:
            tt = self._t
            if self._hold:
                k = max(0, int(np.searchsorted(tt, t, side="right")) - 1)
                u[:] = self._u[k]
            else:
                for j in range(self.n):
                    u[j] = np.interp(t, tt, self._u[:, j])
        else:
            u[...] = 0.0
        for j, s in self._signals:
            u[j] += shape_value(s, t)
        if self._motor_hold is not None:
            kp, kd, ph = self._motor_hold
            u += kp * (ph - measurement[2]) - kd * measurement[3]
        return self._cmd


_EMPTY = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64), np.zeros(0))
