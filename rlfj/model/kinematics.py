"""Task space: x = h_a(theta), x_dot = J_a theta_dot (the paper's eq. (2)), and the initial IK.

The task coordinates are the end-effector coordinates p (eq. (1), m of them) chosen in the
scenario (``task.coordinates``), augmented with n - m kinematic functions for redundant arms
(configuration control, Seraji 1989), so that J_a is square:

* ``x``, ``y``, ``z``: a world coordinate of the task frame's origin. J row: the linear row of
  the frame's world Jacobian; J_dot row: the same row of its classical time derivative.
* ``roll``, ``pitch``, ``yaw``: the ZYX Euler angles of the task frame, R = Rz(yaw) Ry(pitch)
  Rx(roll), roll = atan2(R21, R22), pitch = -asin(R20), yaw = atan2(R10, R00). The rows are
  the *analytic* Jacobian (angle rates, not angular velocity): with omega = J_w theta_dot the
  frame's world angular velocity, omega = E(rpy) rpy_dot and

      E^-1 = [[ c_y/c_p,   s_y/c_p,  0],
              [-s_y,       c_y,      0],
              [ c_y t_p,   s_y t_p,  1]]       (c_y = cos yaw, t_p = tan pitch, ...)

      J_rpy = E^-1 J_w,   J_rpy_dot = (d E^-1/dt) J_w + E^-1 J_w_dot,

  where d E^-1/dt = (dE^-1/dpitch) pitch_dot + (dE^-1/dyaw) yaw_dot with rpy_dot = J_rpy
  theta_dot. det E = cos(pitch): the representation is singular at pitch = +-pi/2, and
  :meth:`TaskSpace.representation_problem` reports when a run gets within
  :data:`PITCH_LIMIT` of it. Errors in these coordinates are wrapped to (-pi, pi]
  (:meth:`TaskSpace.error`).

Augmentations (``task.augment``):

* ``joint``: h = theta_j, one actuated joint angle. J row: the unit row e_j; J_dot row: zero.
* ``link_coordinate``: h = one world coordinate (x, y or z) of a link origin. Rows: that link's
  linear world Jacobian row and the row of its classical time derivative.
* ``arm_angle``: the angle psi of the shoulder-elbow-wrist plane about the shoulder-wrist line,
  measured from the plane that contains that line and the world vertical v = (0, 0, 1) (the
  self-motion parameter of 7-DOF S-R-S arms). With s, e, w the world positions of the three link
  origins, d = w - s, u = d/|d|, b = e - s:

      X = v.b - (v.u)(b.u)          (the elbow offset, seen along the reference plane)
      Y = (u x v).b                 (... along the reference plane's normal)
      psi = atan2(Y, X)

  psi grows when the elbow turns right-handedly about u (from the shoulder towards the wrist).
  Its J row is (X grad Y - Y grad X) / (X^2 + Y^2), with grad X = dX/db J_b + dX/dd J_d,
  J_b = J_e - J_s, J_d = J_w - J_s (linear Jacobians of the origins), and

      dX/db = v - (v.u)u,  dY/db = u x v,
      dX/dd = P (-(v.u) b - (b.u) v) / |d|,  dY/dd = P (v x b) / |d|,  P = I - u u^T;

  its J_dot row is the exact time derivative of that expression (see the reference
  ``arm_angle`` beside the kernel's tests, tests/kinematics_reference.py). psi
  is undefined when the arm is stretched (the elbow on the shoulder-wrist line) or the
  shoulder-wrist line is vertical; there X = Y = 0 and J_a loses rank, which the singularity
  stop of the loop catches.

All evaluations go through a :class:`rlfj.model.robot.Kinematics` object, so a controller
evaluates them at the *measured* state on its own copy of the skeleton.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rlfj.errors import ModelError, did_you_mean
from rlfj.model import kinematics_kernels as kk
from rlfj.model.kinematics_kernels import arm_angle, rpy_rows, task_eval
from rlfj.model.robot import Kinematics, UnsupportedJointError

F64 = NDArray[np.float64]

POSITION = ("x", "y", "z")
ORIENTATION = ("roll", "pitch", "yaw")
#: the run fails when |cos(pitch)| of the task frame falls below this (ZYX singularity)
PITCH_LIMIT = 1e-2
#: the world vertical of the arm angle's reference plane
VERTICAL = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class _Row:
    kind: str  # "pos" | "rpy" | "joint" | "arm_angle"
    body: int = -1  # body index ("pos": the link; "rpy": the task frame)
    index: int = 0  # 0..2 for "pos"/"rpy" (x,y,z / roll,pitch,yaw); joint index for "joint"
    bodies: tuple[int, int, int] = (-1, -1, -1)  # shoulder, elbow, wrist for "arm_angle"


def wrap_angle(a: F64 | float) -> F64 | float:
    """Wrap angles to (-pi, pi]."""
    return math.pi - np.mod(math.pi - a, 2.0 * math.pi)


def rpy_from_rotation(R: F64) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


class TaskSpace:
    """The n task coordinates of a scenario (end-effector coordinates + augmentation).

    ``names`` are the coordinate names (``x``, ``roll``, ... then the augmentation names);
    ``angular`` marks the coordinates whose errors wrap to (-pi, pi].
    """

    def __init__(
        self,
        kin: Kinematics,
        joint_names: Sequence[str],
        frame: str,
        coordinates: Sequence[str],
        augment: Sequence[object] = (),
    ):
        self.kin = kin
        self.joint_names = tuple(joint_names)
        self.n = len(self.joint_names)
        self.frame = frame
        frame_idx = self._body(frame, "task.frame")
        rows: list[_Row] = []
        names: list[str] = []
        for c in coordinates:
            if c in POSITION:
                rows.append(_Row("pos", frame_idx, POSITION.index(c)))
            elif c in ORIENTATION:
                rows.append(_Row("rpy", frame_idx, ORIENTATION.index(c)))
            else:
                raise ModelError(
                    f"task.coordinates: unknown coordinate '{c}'"
                    f"{did_you_mean(c, POSITION + ORIENTATION)}",
                    key="task.coordinates",
                )
            names.append(c)
        for k, aug in enumerate(augment):
            atype = getattr(aug, "type", "")
            aname = getattr(aug, "name", "")
            key = f"task.augment.{k}"  # messages start with the key they belong to
            of = f" (augmentation '{aname}')"
            if aname in names:
                raise ModelError(
                    f"{key}.name: '{aname}' is already a task coordinate", key=f"{key}.name"
                )
            if atype == "joint":
                jname = getattr(aug, "joint", "")
                if jname not in self.joint_names:
                    raise ModelError(
                        f"{key}.joint: unknown actuated joint '{jname}'{of}"
                        f"{did_you_mean(jname, self.joint_names)}",
                        key=f"{key}.joint",
                    )
                rows.append(_Row("joint", -1, self.joint_names.index(jname)))
            elif atype == "link_coordinate":
                link = self._body(getattr(aug, "link", ""), f"{key}.link", of)
                rows.append(_Row("pos", link, POSITION.index(getattr(aug, "coordinate", "x"))))
            elif atype == "arm_angle":
                sew = tuple(
                    self._body(getattr(aug, part, ""), f"{key}.{part}", of)
                    for part in ("shoulder", "elbow", "wrist")
                )
                rows.append(_Row("arm_angle", bodies=sew))  # type: ignore[arg-type]
            else:
                raise ModelError(f"{key}.type: '{atype}' is not supported{of}", key=f"{key}.type")
            names.append(aname)
        self.names = tuple(names)
        self.m = len(coordinates)
        if len(rows) != self.n:
            need = self.n - self.m
            raise ModelError(
                f"task.augment: the arm has {self.n} actuated joints "
                f"({', '.join(self.joint_names)}) and task.coordinates gives {self.m}, so "
                f"task.augment needs {need} entr{'y' if need == 1 else 'ies'}; "
                f"it has {len(rows) - self.m}"
                if need >= 0
                else f"task.coordinates: the task has {self.m} coordinates but the arm has only "
                f"{self.n} actuated joints ({', '.join(self.joint_names)})",
                key="task.augment" if need >= 0 else "task.coordinates",
            )
        self._rows = tuple(rows)
        bodies: set[int] = set()
        for r in rows:
            if r.kind in ("pos", "rpy"):
                bodies.add(r.body)
            elif r.kind == "arm_angle":
                bodies.update(r.bodies)
        self._bodies = sorted(bodies)
        self._has_rpy = any(r.kind == "rpy" for r in rows)
        self._rot_bodies = frozenset(r.body for r in rows if r.kind == "rpy")
        self._needs_rates = any(r.kind in ("rpy", "arm_angle") for r in rows)
        self.frame_index = frame_idx
        self.frame_position = np.zeros(3)  # world origin of the frame at the last evaluate()
        # scratch rows of the compiled orientation / arm-angle kernels
        self._zeros = np.zeros(self.n)
        self._rpy = np.zeros(3)
        self._Jr = np.zeros((3, self.n))
        self._Jrd = np.zeros((3, self.n))
        self._row = np.zeros(self.n)
        self._row_d = np.zeros(self.n)
        self.angular = np.array([r.kind in ("rpy", "arm_angle") for r in rows], dtype=bool)
        self._angular_idx = np.nonzero(self.angular)[0]
        self._x_scratch = np.zeros(self.n)
        # the compiled path (compute()): one numba call from the chain arrays and a task program
        # (kernel_args holds empty arrays when not compiled)
        args = self._kernel_program()
        self.compiled: bool = args is not None
        self.kernel_args: tuple[NDArray[np.int64], F64, NDArray[np.int64], F64] = (
            args
            if args is not None
            else (np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64), np.zeros(0))
        )
        self._Jd_dummy = np.zeros((self.n, self.n))

    def _kernel_program(self) -> tuple[NDArray[np.int64], F64, NDArray[np.int64], F64] | None:
        """(ci, cf, ti, work) of :func:`rlfj.model.kinematics_kernels.task_eval` for this task, or
        None when the skeleton has joints the kernels do not model."""
        chain = getattr(self.kin, "chain_arrays", None)
        if chain is None:
            return None
        try:
            ci, cf = chain()
        except UnsupportedJointError:
            return None
        n = self.n
        if int(ci[1]) != n:
            return None
        slots = list(self._bodies)
        slot = {b: k for k, b in enumerate(slots)}
        n_bodies = int(ci[0])
        joff = (n_bodies + 1) * kk.WORK_STRIDE
        soff = joff + 12 * n * len(slots)
        header = [0] * kk.TI_HEADER
        header[kk.TI_N] = n
        header[kk.TI_FRAME] = self.frame_index
        header[kk.TI_NBODY] = max([self.frame_index, *slots]) + 1
        header[kk.TI_NSLOT] = len(slots)
        header[kk.TI_RPY] = int(self._has_rpy)
        header[kk.TI_JAC] = joff
        header[kk.TI_SCRATCH] = soff
        prog: list[int] = header + slots
        kinds = {
            "pos": kk.ROW_POS,
            "rpy": kk.ROW_RPY,
            "joint": kk.ROW_JOINT,
            "arm_angle": kk.ROW_ARM_ANGLE,
        }
        for r in self._rows:
            body = slot.get(r.body, -1)
            sew = [slot[b] for b in r.bodies] if r.kind == "arm_angle" else [-1, -1, -1]
            prog += [kinds[r.kind], body, r.index, *sew]
        ti = np.array(prog, dtype=np.int64)
        work = np.zeros(kk.work_size(n_bodies, n, len(slots)))
        return ci, cf, ti, work

    def compute(self, q: F64, qd: F64, x: F64, J: F64, Jdot: F64 | None = None) -> float:
        """Fill x = h_a(q), J = J_a(q) and (optionally) J_dot at the state (q, q_dot) given
        here, and :attr:`frame_position`; return |cos pitch| of the task frame (the value
        :meth:`representation_problem` compares with :data:`PITCH_LIMIT`), +inf without rpy
        coordinates. One compiled call (:func:`rlfj.model.kinematics_kernels.task_eval`); the same
        numbers as :meth:`evaluate`, which it falls back to for skeletons it cannot model."""
        if self.compiled:
            a = self.kernel_args
            if Jdot is None:
                return task_eval(
                    a[0], a[1], a[2], a[3], q, qd, False, x, J, self._Jd_dummy, self.frame_position
                )
            return task_eval(a[0], a[1], a[2], a[3], q, qd, True, x, J, Jdot, self.frame_position)
        return self._compute_reference(q, qd, x, J, Jdot)

    def _compute_reference(self, q: F64, qd: F64, x: F64, J: F64, Jdot: F64 | None) -> float:
        kin = self.kin
        if kin.owns_state:  # else it mirrors the plant, which is at this state already
            kin.set_state(q, qd)
        self.evaluate(x, J, Jdot)
        if self.frame_index not in self._bodies:
            self.frame_position[:] = kin.position(self.frame_index)
        if not self._has_rpy:
            return math.inf
        R = kin.rotation(self.frame_index)
        return math.hypot(R[0, 0], R[1, 0])

    def _body(self, name: str, key: str, context: str = "") -> int:
        if name not in self.kin.body_names:
            raise ModelError(
                f"{key}: unknown link '{name}'{context}{did_you_mean(name, self.kin.body_names)}",
                key=key,
            )
        return self.kin.body_index(name)

    # -- evaluation ---------------------------------------------------------------------

    def evaluate(self, x: F64, J: F64, Jdot: F64 | None = None) -> None:
        """Fill x = h_a(theta), J = J_a(theta) and (optionally) J_dot = dJ_a/dt at the
        kinematic model's current state."""
        kin = self.kin
        want_d = Jdot is not None
        cache: dict[int, tuple[F64, F64, F64 | None]] = {}
        rot: dict[int, F64] = {}
        for b in self._bodies:
            if b in self._rot_bodies:
                T = kin.transform(b)
                rot[b] = T[:3, :3]
                pos = T[:3, 3]
            else:
                pos = kin.position(b)
            cache[b] = (
                pos,
                kin.jacobian(b),
                kin.jacobian_deriv(b) if want_d else None,
            )
        fp = cache.get(self.frame_index)
        if fp is not None:  # the task frame's world origin, for the record (no second query)
            self.frame_position[:] = fp[0]
        theta_dot = kin.velocities() if (want_d and self._needs_rates) else None
        rpy_cache: tuple | None = None
        for i, r in enumerate(self._rows):
            kind = r.kind
            if kind == "pos":
                p, Jw, Jwd = cache[r.body]
                x[i] = p[r.index]
                J[i] = Jw[3 + r.index]
                if Jdot is not None:
                    assert Jwd is not None
                    Jdot[i] = Jwd[3 + r.index]
            elif kind == "rpy":
                if rpy_cache is None:  # compiled (reference: tests/kinematics_reference.py)
                    _, Jw, Jwd = cache[r.body]
                    rpy_rows(
                        rot[r.body],
                        Jw[:3],
                        Jw[:3] if Jwd is None else Jwd[:3],
                        self._zeros if theta_dot is None else theta_dot,
                        want_d,
                        self._rpy,
                        self._Jr,
                        self._Jrd,
                    )
                    rpy_cache = (self._rpy, self._Jr, self._Jrd)
                rpy, Jr, Jrd = rpy_cache
                x[i] = rpy[r.index]
                J[i] = Jr[r.index]
                if Jdot is not None:
                    Jdot[i] = Jrd[r.index]
            elif kind == "joint":
                x[i] = kin.joint_position(r.index)
                J[i] = 0.0
                J[i, r.index] = 1.0
                if Jdot is not None:
                    Jdot[i] = 0.0
            else:  # arm_angle
                (ps, Js, Jsd), (pe, Je, Jed), (pw, Jw_, Jwd_) = (cache[b] for b in r.bodies)
                row, row_d = (
                    self._row,
                    self._row_d,
                )  # compiled (reference: tests/kinematics_reference.py)
                psi = arm_angle(
                    ps,
                    pe,
                    pw,
                    Js[3:],
                    Je[3:],
                    Jw_[3:],
                    Js[3:] if Jsd is None else Jsd[3:],
                    Je[3:] if Jed is None else Jed[3:],
                    Jw_[3:] if Jwd_ is None else Jwd_[3:],
                    self._zeros if theta_dot is None else theta_dot,
                    VERTICAL,
                    want_d and theta_dot is not None,
                    row,
                    row_d,
                )
                x[i] = psi
                J[i] = row
                if Jdot is not None:
                    Jdot[i] = row_d

    def error(self, x_d: F64, x: F64, out: F64) -> F64:
        """e = x_d - x into ``out``, with angle coordinates wrapped to (-pi, pi]."""
        np.subtract(x_d, x, out=out)
        idx = self._angular_idx
        if idx.size:
            out[idx] = wrap_angle(out[idx])
        return out

    def representation_problem(self, x: F64) -> str | None:
        """A message when x is within :data:`PITCH_LIMIT` of the ZYX-angle singularity
        (pitch = +-pi/2, where roll and yaw are not defined), else None."""
        if not self._has_rpy:
            return None
        kin = self.kin
        R = kin.rotation(self.frame_index)
        cp = math.hypot(R[0, 0], R[1, 0])
        if cp < PITCH_LIMIT:
            _, pitch, _ = rpy_from_rotation(R)
            return (
                f"the task frame '{self.frame}' reached pitch = {pitch:.4f} rad, within "
                f"{PITCH_LIMIT:g} of the roll/pitch/yaw singularity at pitch = +-pi/2 "
                "(roll and yaw are undefined there); choose an orientation away from it"
            )
        return None

    def world_position(self) -> F64:
        """World position of the task frame origin."""
        return self.kin.position(self.frame_index)

    def at(self, q: F64, qd: F64 | None = None) -> tuple[F64, F64, F64]:
        """(x, J_a, J_a_dot) at (q, q_dot) — moves the kinematic model (convenience, allocates)."""
        self.kin.set_state(np.asarray(q, float), np.zeros(self.n) if qd is None else qd)
        x = np.zeros(self.n)
        J = np.zeros((self.n, self.n))
        Jd = np.zeros((self.n, self.n))
        self.evaluate(x, J, Jd)
        return x, J, Jd


def solve_ik(
    task: TaskSpace,
    q0: F64,
    x_target: F64,
    mask: F64 | None = None,
    damping: float = 1e-3,
    tol: float = 1e-10,
    max_iter: int = 500,
    compiled: bool = False,
) -> F64:
    """Damped least squares from ``q0`` to h_a(q) = x_target on the coordinates where
    ``mask`` is 1 (all by default, i.e. the full augmented task):

        dq = J^T (J J^T + lambda^2 I)^-1 (x_target - h_a(q)),   lambda^2 = damping^2 (1 + |r|),

    with angle residuals wrapped and steps limited to 0.5 rad. Raises ModelError naming the
    coordinates it could not reach. ``compiled``: h_a and J_a from the compiled kinematics
    (:meth:`TaskSpace.compute`, equal to DART's to rounding, several times faster), where the
    task has them; else from DART's (:meth:`TaskSpace.evaluate`, as the run's initial state)."""
    n = task.n
    q = np.asarray(q0, dtype=float).copy()
    w = None if mask is None else np.asarray(mask, dtype=float)  # None: every coordinate
    x = np.zeros(n)
    J = np.zeros((n, n))
    r = np.zeros(n)
    zero = np.zeros(n)
    eye = np.eye(n)
    err = np.inf
    fast = compiled and task.compiled
    for _ in range(max_iter):
        if fast:
            task.compute(q, zero, x, J)
        else:
            task.kin.set_state(q, zero)
            task.evaluate(x, J)
        task.error(x_target, x, r)
        if w is not None:
            r *= w
        err = math.sqrt(r.dot(r))  # np.linalg.norm's own sum, without its checks
        if err < tol:
            return q
        Jw = J if w is None else J * w[:, None]
        lam2 = damping**2 * (1.0 + err)
        dq = Jw.T @ np.linalg.solve(Jw @ Jw.T + lam2 * eye, r)
        step = math.sqrt(dq.dot(dq))
        if step > 0.5:
            dq *= 0.5 / step
        q = q + dq
    if err > 1e-6:
        worst = "; ".join(
            f"{name}: want {x_target[i]:.4g}, got {x[i]:.4g}"
            for i, name in enumerate(task.names)
            if abs(r[i]) > 1e-6
        )
        raise ModelError(
            f"initial IK failed: cannot reach x_d(0) from initial.q (residual {err:.3g}; "
            f"{worst}); move initial.q closer, or change the trajectory or the held or desired "
            "values"
        )
    task.kin.set_state(q, np.zeros(n))
    return q
