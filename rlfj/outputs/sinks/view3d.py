"""Where the rerun recording's 3-D view looks from: the arm and its paths framed together.

The recording knows what the viewer cannot guess from the meshes alone: the link origins of the
arm at every recorded pose and the desired and actual end-effector paths. :class:`Points`
keeps a thinned set of them while the run is written; :func:`frame` turns them into a
:class:`Camera` that sees them all, with world axes and a grid scaled to the arm.

Geometry of the fit: the eye looks from ``target + distance · d`` (``d`` a unit direction) at
``target``, the centre of the points' box. With ``r``, ``v`` the eye's right and up axes and a
point ``q`` relative to the target, grown to a ball of radius ``m`` (the meshes around a link
origin), the point lies in the view when ``|q·v| + m ≤ tan(h_v)·(distance − q·d)`` and
``|q·r| + m ≤ tan(h_h)·(distance − q·d)``, ``h_v`` and ``h_h`` half the vertical and horizontal
angles fitted into. ``distance`` is the smallest value that satisfies it for every point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

FOV_Y_DEG = 55.0  # rerun's default vertical field of view of a 3-D view's eye
FIT_FOV_Y_DEG = 46.0  # the vertical angle the points are fitted into (room around them)
ASPECT = 1.3  # the narrowest width / height of the 3-D view the fit allows for
ELEVATION_DEG = 25.0  # the eye's height above the plane normal to "up", seen from the target
AZIMUTH_DEG = 30.0  # the eye's turn about "up" away from across the path's plane
SIDE_AZIMUTH_DEG = 55.0  # the same from the base -> path direction (a path in no plane)
STEEP_ELEVATION_DEG = 35.0  # over a horizontal path plane (low: the tool above it hides less)
MESH_MARGIN = 0.08  # meshes reach past the link origins: by this share of the arm's size
MIN_SIZE_M = 0.05  # an arm smaller than this (or one with no poses) is framed as this size


def nice_length(x: float) -> float:
    """The largest of 1, 2 or 5 times a power of ten that is at most ``x`` (``x > 0``)."""
    exp = math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0**exp <= x * (1 + 1e-9):
            return m * 10.0**exp
    return 10.0**exp  # pragma: no cover - m = 1 always fits


class Points:
    """A thinned record of points (the finite ones near the base) to frame the view on."""

    def __init__(self, per_call: int = 16) -> None:
        self.per_call = per_call
        self._blocks: list[F64] = []

    def add(self, points: F64, center: F64 | None = None, radius: float = math.inf) -> None:
        """Keep up to ``per_call`` evenly spaced rows of ``points`` (N, 3) that are finite and
        lie within ``radius`` of ``center`` (a diverged run's far-away samples would otherwise
        frame nothing), and always the first and the last."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(p) > self.per_call:
            p = p[np.unique(np.linspace(0, len(p) - 1, self.per_call).round().astype(int))]
        keep = np.all(np.isfinite(p), axis=1)
        if center is not None and math.isfinite(radius):
            with np.errstate(invalid="ignore", over="ignore"):
                keep &= np.linalg.norm(p - center, axis=1) <= radius
        if keep.any():
            self._blocks.append(p[keep].copy())

    @property
    def empty(self) -> bool:
        return not self._blocks

    def array(self) -> F64:
        """Every kept point (K, 3)."""
        return np.concatenate(self._blocks) if self._blocks else np.zeros((0, 3))

    def size(self) -> float:
        """The diagonal of the points' axis-aligned box (0 without points)."""
        a = self.array()
        return float(np.linalg.norm(a.max(axis=0) - a.min(axis=0))) if len(a) else 0.0


def chain_reach(origins: F64) -> float:
    """An upper bound on how far a serial arm reaches from its first link origin: the sum of
    the distances between consecutive link origins (a revolute joint keeps each one)."""
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    o = o[np.all(np.isfinite(o), axis=1)]
    if len(o) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(o, axis=0), axis=1).sum())


@dataclass(frozen=True)
class Camera:
    """The eye of the 3-D view (world frame, metres) and the scale of its axes and grid."""

    position: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    axis_length_m: float  # length of the world axes drawn at the base
    grid_spacing_m: float  # spacing of the grid lines
    up_axis: str  # rerun view coordinates with "up" nearest the true up: RFU, RUB, ...


# right-handed rerun view coordinates whose U is the given axis with the given sign
_VIEW_COORDINATES = {
    (2, 1): "RFU",
    (2, -1): "RBD",
    (1, 1): "RUB",
    (1, -1): "RDF",
    (0, 1): "UBR",
    (0, -1): "DRB",
}


def up_from_gravity(gravity: F64 | tuple[float, float, float]) -> F64:
    """World "up": against gravity, or +z without gravity."""
    g = np.asarray(gravity, dtype=np.float64)
    norm = float(np.linalg.norm(g))
    if not math.isfinite(norm) or norm == 0.0:
        return np.array([0.0, 0.0, 1.0])
    return -g / norm


def _unit(v: F64) -> F64:
    return v / np.linalg.norm(v)


def _rotate_about(v: F64, axis: F64, angle: float) -> F64:
    """Rodrigues' rotation of ``v`` about the unit ``axis`` by ``angle`` [rad]."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * np.dot(axis, v) * (1 - c)


def _horizontal(v: F64, up: F64) -> F64:
    return v - np.dot(v, up) * up


def eye_direction(base: F64, target: F64, path: F64, up: F64) -> F64:
    """The unit direction from the target to the eye.

    The path is looked at across the plane of its two largest principal directions (where it
    shows its largest area), from the side away from the base (the arm then stands behind its
    path, not in front of it), turned by ``AZIMUTH_DEG`` about "up" and raised by
    ``ELEVATION_DEG``; a horizontal path plane is seen from ``STEEP_ELEVATION_DEG`` above. A
    path that is a point or a line is looked at from beside the base -> path direction.
    """
    toward = path.mean(axis=0) if len(path) else target
    h = _horizontal(toward - base, up)
    if np.linalg.norm(h) < 1e-9:
        helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        h = _horizontal(helper, up)
    h = _unit(h)
    azimuth, elevation = SIDE_AZIMUTH_DEG, ELEVATION_DEG
    if len(path) >= 3:
        centred = path - path.mean(axis=0)
        _, sv, vt = np.linalg.svd(centred, full_matrices=False)
        if len(sv) == 3 and sv[1] > 1e-6 * sv[0]:  # not a point or a line
            normal = vt[2]
            n_h = _horizontal(normal, up)
            if np.linalg.norm(n_h) < math.sin(math.radians(35.0)):  # a horizontal plane
                azimuth, elevation = AZIMUTH_DEG, STEEP_ELEVATION_DEG
            else:
                n_h = _unit(n_h)
                h = n_h if np.dot(n_h, h) >= -1e-9 else -n_h
                azimuth = AZIMUTH_DEG
    h = _rotate_about(h, up, math.radians(azimuth))
    el = math.radians(elevation)
    return _unit(math.cos(el) * h + math.sin(el) * up)


def frame(arm: Points, path: Points, base: F64, up: F64) -> Camera:
    """A camera that sees every kept point of the arm (link origins, each grown to a ball for
    the meshes around it) and of the paths, looking from beside the base -> path direction and
    above it by ``ELEVATION_DEG``."""
    base = np.asarray(base, dtype=np.float64)
    up = _unit(np.asarray(up, dtype=np.float64))
    arm_size = max(arm.size(), MIN_SIZE_M)
    size = max(arm_size, path.size())
    pts = np.concatenate([base[None, :], arm.array(), path.array()])
    target = 0.5 * (pts.min(axis=0) + pts.max(axis=0))

    d = eye_direction(base, target, path.array(), up)  # from the target to the eye
    right = _unit(np.cross(-d, up))
    eye_up = np.cross(right, -d)

    t_v = math.tan(math.radians(FIT_FOV_Y_DEG) / 2)
    t_h = ASPECT * t_v
    q = pts - target
    margin = MESH_MARGIN * arm_size
    need = q @ d + np.maximum(
        (np.abs(q @ eye_up) + margin) / t_v, (np.abs(q @ right) + margin) / t_h
    )
    distance = float(max(need.max(), 1e-3))
    position = target + distance * d

    k = int(np.argmax(np.abs(up)))
    sign = 1 if up[k] > 0 else -1
    return Camera(
        position=tuple(float(x) for x in position),  # type: ignore[arg-type]
        target=tuple(float(x) for x in target),  # type: ignore[arg-type]
        up=tuple(float(x) for x in up),  # type: ignore[arg-type]
        axis_length_m=nice_length(0.4 * arm_size),
        grid_spacing_m=nice_length(0.2 * size),
        up_axis=_VIEW_COORDINATES[(k, sign)],
    )
