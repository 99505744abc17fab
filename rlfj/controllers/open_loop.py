"""Open-loop motor torques, for validation and identification runs.

u(t) = table(t) + sum of the named signal shapes of each joint. The table is a CSV file (a
``t`` column and one column per joint, by joint name; without a header, the columns are t
then the joints in order) or inline ``t`` / ``u`` rows; between rows it is interpolated
linearly or held, and held at its ends. The measurement is not used.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from rlfj.controllers.base import (
    Command,
    Controller,
    ControllerContext,
    Measurement,
    Reference,
    register,
)
from rlfj.errors import ModelError, did_you_mean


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


@register("open_loop")
class OpenLoop(Controller):
    def __init__(self, context: ControllerContext):
        super().__init__(context)
        self.u = np.zeros(self.n)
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
        self.u[...] = 0.0

    def update(self, t: float, measurement: Measurement, reference: Reference) -> Command:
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
        return self._cmd
