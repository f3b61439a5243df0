"""The scene: a planar target of m points and planar obstacles, in the world frame.

Ground truth only: the occlusion test here is what *judges* a run, never what drives it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array
from uvsopt.errors import InputError

Array = NDArray[np.float64]

#: Unit-square layouts of the shapes a scenario can name, in the object's own (x, y) plane.
SHAPES: dict[str, Array] = {
    "square": np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]),
    "rectangle": np.array([[-0.5, -0.3], [0.5, -0.3], [0.5, 0.3], [-0.5, 0.3]]),
    "triangle": np.array([[-0.5, -0.4], [0.5, -0.4], [0.0, 0.45]]),
    "line": np.array([[-0.5, 0.0], [0.5, 0.0]]),
    # Six points in general position (no three collinear) for the trifocal experiments.
    "six": np.array([[-0.5, -0.4], [0.45, -0.5], [0.5, 0.35], [-0.1, 0.5], [-0.45, 0.2],
                     [0.15, -0.05]]),
}


def _cross(a: Array, b: Array) -> Array:
    """The cross product of two 3-vectors (``np.cross``'s arithmetic, without its overhead:
    the ground-truth checks call it millions of times)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _plane_basis(normal: Array) -> tuple[Array, Array]:
    n = normal / np.linalg.norm(normal)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _cross(helper, n)
    e1 /= np.linalg.norm(e1)
    return e1, _cross(n, e1)


def planar_points(
    shape: str | Array,
    center: Array,
    normal: Array,
    size: float,
    rotation: float = 0.0,
) -> Array:
    """World points (n, 3) of a planar layout scaled by ``size`` metres about ``center``.

    Parameters
    ----------
    shape : str or array (n, 2)
        A name from :data:`SHAPES` or explicit layout coordinates (unit scale).
    center, normal : array (3,)
        The plane's centre point and normal, world frame.
    size : float
        Edge length in metres of the unit layout.
    rotation : float
        In-plane rotation in radians.
    """
    if isinstance(shape, str):
        if shape not in SHAPES:
            raise InputError(f"shape must be one of {sorted(SHAPES)}, got {shape!r}")
        layout = SHAPES[shape]
    else:
        layout = as_array(shape, "shape", (None, 2))
    c = as_array(center, "center", (3,))
    n = as_array(normal, "normal", (3,))
    if np.linalg.norm(n) < 1e-12:
        raise InputError("normal must be a non-zero vector, got [0, 0, 0]")
    e1, e2 = _plane_basis(n)
    cr, sr = np.cos(rotation), np.sin(rotation)
    xy = layout @ np.array([[cr, sr], [-sr, cr]]) * size
    return c + xy[:, :1] * e1 + xy[:, 1:] * e2


@dataclass(frozen=True)
class Obstacle:
    """A planar obstacle: its polygon (V, 3) in the world and which vertices are tracked.

    For the source's line obstacle (E10) the polygon is a board whose edge is tracked by two
    points: ``tracked = (0, 1)``.
    """

    polygon: Array
    tracked: tuple[int, ...] = ()
    name: str = "obstacle"

    def __post_init__(self) -> None:
        P = as_array(self.polygon, "obstacle.polygon", (None, 3))
        if len(P) < 2:
            raise InputError(f"obstacle.polygon needs >= 2 vertices, got {len(P)}")
        object.__setattr__(self, "polygon", P)
        tracked = tuple(range(len(P))) if not self.tracked else tuple(int(i) for i in self.tracked)
        if any(i < 0 or i >= len(P) for i in tracked):
            raise InputError(
                f"obstacle.tracked must index the {len(P)} vertices, got {list(tracked)}"
            )
        object.__setattr__(self, "tracked", tracked)

    @property
    def tracked_points(self) -> Array:
        """The tracked vertices (n_tracked, 3)."""
        return self.polygon[list(self.tracked)]


@dataclass(frozen=True)
class Scene:
    """A planar target (m, 3) and a list of planar obstacles, world frame."""

    target: Array
    obstacles: tuple[Obstacle, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        object.__setattr__(self, "target", as_array(self.target, "target", (None, 3)))
        object.__setattr__(self, "obstacles", tuple(self.obstacles))

    @property
    def n_points(self) -> int:
        return len(self.target)

    def occluded(self, camera_center: Array) -> NDArray[np.bool_]:
        """Ground truth: whether each target point is hidden by an obstacle from this viewpoint.

        A point is hidden when the segment from the camera centre to it crosses an obstacle's
        polygon (only polygons of three or more vertices have an area that can hide anything).
        """
        C = np.asarray(camera_center, float)
        hidden = np.zeros(self.n_points, bool)
        for obs in self.obstacles:
            if len(obs.polygon) >= 3:
                hidden |= segment_hits_polygon(C, self.target, obs.polygon)
        return hidden


def segment_hits_polygon(origin: Array, ends: Array, polygon: Array) -> NDArray[np.bool_]:
    """Whether each segment origin -> ends[i] crosses the planar polygon (V, 3)."""
    p0 = polygon[0]
    n = _cross(polygon[1] - p0, polygon[2] - p0)
    n /= np.linalg.norm(n)
    d = ends - origin
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((p0 - origin) @ n) / denom
    cand = (np.abs(denom) > 1e-12) & (t > 1e-9) & (t < 1 - 1e-9)
    hits = origin + t[:, None] * d
    e1, e2 = _plane_basis(n)
    poly2 = np.stack([(polygon - p0) @ e1, (polygon - p0) @ e2], axis=1)
    pts2 = np.stack([(hits - p0) @ e1, (hits - p0) @ e2], axis=1)
    return cand & points_in_polygon(pts2, poly2)


def points_in_polygon(points: Array, polygon: Array) -> NDArray[np.bool_]:
    """Even-odd rule: whether each 2-D point (n, 2) lies inside the polygon (V, 2)."""
    x, y = points[:, 0], points[:, 1]
    inside = np.zeros(len(points), bool)
    V = len(polygon)
    for i in range(V):
        (x1, y1), (x2, y2) = polygon[i], polygon[(i + 1) % V]
        crosses = (y1 > y) != (y2 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xi = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (x < xi)
    return inside
