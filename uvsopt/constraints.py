"""Image-space and joint-space constraint margins, computed from readings only.

One implementation serves the QP servo step (which needs each margin's gradient to linearise
it with an estimated Jacobian) and the planner (which needs to know whether a state violates a
constraint). Nothing here knows the camera, the depth or the scene geometry: the inputs are
image features ``s = [u1, v1, u2, v2, ...]`` in pixels and joint readings ``q`` in radians.

Sign convention: every margin is *positive when the constraint is satisfied* and measured in
the constraint's natural unit (pixels for image margins, radians for joint margins), so
"margin >= safety distance" is the uniform test.

Image coordinates: ``u`` to the right, ``v`` down; the image plane is the continuous rectangle
``[0, width] x [0, height]`` (so the margins are symmetric about the image centre; the pixel
centre convention ``[-0.5, width - 0.5]`` differs by half a pixel, far below the 10 px safety
distances used).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive
from uvsopt.errors import InputError

__all__ = [
    "Margins",
    "PolygonDistance",
    "Violations",
    "border_distances",
    "fov_margins",
    "joint_margins",
    "occlusion_margins",
    "polygon_signed_distance",
    "signed_distance_unchecked",
    "signed_distances_batch",
    "smallest_margin",
    "violations",
]

Array = NDArray[np.float64]

_FOV_SIDES = ("left", "right", "top", "bottom")


@dataclass(frozen=True)
class Margins:
    """Constraint margins and their gradients.

    Attributes
    ----------
    values : ndarray, shape (c,)
        Margin of each constraint; positive when satisfied. NaN where it cannot be evaluated
        (an untracked point).
    grad : ndarray, shape (c, M) or (c, N)
        ``d values / d s`` for image margins (``s`` the target features), ``d values / d q`` for
        joint margins.
    names : tuple of str, length c
        One readable name per constraint, e.g. ``"fov:p2:left"``, ``"vov:obstacle:p0"``,
        ``"jlim:q1:upper"``.
    grad_obstacle : ndarray, shape (c, M_o), or None
        For occlusion margins, ``d values / d s_obstacle``: the obstacle's image moves too.
    """

    values: Array
    grad: Array
    names: tuple[str, ...]
    grad_obstacle: Array | None = None


class PolygonDistance(NamedTuple):
    """Signed distances of points to a polygon, with gradients (unpacks as a 3-tuple).

    Attributes
    ----------
    d : ndarray, shape (m,)
        Signed distance to the boundary in pixels; negative inside the polygon (for a line:
        negative on the occupied side).
    grad_points : ndarray, shape (m, 2)
        ``d d_i / d p_i``.
    grad_polygon : ndarray, shape (m, V, 2)
        ``d d_i / d polygon[k]`` for every vertex ``k``.
    """

    d: Array
    grad_points: Array
    grad_polygon: Array


@dataclass(frozen=True)
class Violations:
    """Which of the planner's constraints (docs/method.md section 5) a state violates.

    Attributes
    ----------
    fov : bool
        Some tracked target coordinate is less than ``zeta_fov`` inside the image border.
    vov : bool
        Some tracked target point is within ``zeta_vov`` of an obstacle's image polygon, or
        covered by it.
    jlim : bool
        Some joint is outside its limits shrunk by the joint margin.
    min_fov_margin, min_vov_margin : float
        Smallest margin in pixels over the tracked points (``inf`` when nothing was checked).
    min_joint_margin : float
        Smallest joint margin in radians (``inf`` when no joints were given).
    n_untracked : int
        Target points that were NaN and therefore not checked.
    n_untracked_obstacles : int
        Obstacles with an untracked (NaN) vertex, whose polygon is undefined and not checked.
    """

    fov: bool
    vov: bool
    jlim: bool
    min_fov_margin: float
    min_vov_margin: float
    min_joint_margin: float
    n_untracked: int = 0
    n_untracked_obstacles: int = 0

    @property
    def any(self) -> bool:
        """Whether any constraint is violated (the sample is *occupied*)."""
        return self.fov or self.vov or self.jlim


def _features(s: Any, name: str) -> Array:
    arr = as_array(s, name, shape=(None,), allow_nan=True)
    if arr.size == 0 or arr.size % 2:
        raise InputError(
            f"{name} must hold [u1, v1, u2, v2, ...] (an even, non-zero length), "
            f"got length {arr.size}"
        )
    return arr


def _image_size(image_size: Any) -> tuple[float, float]:
    size = as_array(image_size, "image_size", shape=(2,))
    if (size <= 0).any():
        raise InputError(f"image_size must be (width, height) > 0 in pixels, got {tuple(size)}")
    return float(size[0]), float(size[1])


def border_distances(u: Array, v: Array, width: float, height: float) -> Array:
    """The FOV margins of points at ``(u, v)`` (each shape (m,)): ``(m, 4)`` pixels.

    Columns: ``u`` (left), ``width - u`` (right), ``v`` (top), ``height - v`` (bottom). The
    one formula behind :func:`fov_margins`, the QP's rows and the loop's measured margins.
    """
    out = np.empty((len(u), 4))  # (np.stack's checks cost more than the arithmetic)
    out[:, 0] = u
    np.subtract(width, u, out=out[:, 1])
    out[:, 2] = v
    np.subtract(height, v, out=out[:, 3])
    return out


def smallest_margin(x: Array, *, empty: float = float("nan")) -> float:
    """The smallest of the margins ``x`` (any shape) that are not NaN; ``empty`` if none is.

    Untracked points have NaN margins and are left out (an infinite margin is a real one: a
    point at infinity is off the image); with no margin left there is nothing to report
    (``empty``, NaN by default; :func:`violations` uses infinity, "nothing near").
    """
    x = x[~np.isnan(x)]
    return float(np.min(x)) if x.size else float(empty)


def fov_margins(s: Any, image_size: Any) -> Margins:
    """Signed distance of every target coordinate to the image border (field of view).

    Four margins per point ``i``, in this order: ``u_i`` (left), ``width - u_i`` (right),
    ``v_i`` (top), ``height - v_i`` (bottom). Per coordinate rather than per point so that each
    margin is linear in ``s`` and the QP's linearisation is exact.

    Parameters
    ----------
    s : array_like, shape (M,)
        Target features ``[u1, v1, ...]`` in pixels; NaN marks an untracked point.
    image_size : array_like, shape (2,)
        ``(width, height)`` in pixels.

    Returns
    -------
    Margins
        ``values`` (4m,) in pixels (NaN for untracked points), ``grad`` (4m, M) with entries
        +-1 (constant, so finite even for untracked points).
    """
    s = _features(s, "s")
    width, height = _image_size(image_size)
    u, v = s[0::2], s[1::2]
    values = border_distances(u, v, width, height).reshape(-1)
    grad, names = _fov_structure(s.size // 2)
    return Margins(values=values, grad=grad.copy(), names=names)


@functools.lru_cache(maxsize=32)
def _fov_structure(m: int) -> tuple[Array, tuple[str, ...]]:
    # Constant for a given number of points; cached because the servo asks every step.
    grad = np.zeros((4 * m, 2 * m))
    rows, cols = 4 * np.arange(m), 2 * np.arange(m)
    grad[rows, cols] = 1.0
    grad[rows + 1, cols] = -1.0
    grad[rows + 2, cols + 1] = 1.0
    grad[rows + 3, cols + 1] = -1.0
    grad.flags.writeable = False
    names = tuple(f"fov:p{i}:{side}" for i in range(m) for side in _FOV_SIDES)
    return grad, names


def _line_distance(p: Array, o1: Array, o2: Array) -> PolygonDistance:
    m = p.shape[0]
    Du, Dv = o2[0] - o1[0], o2[1] - o1[1]
    L2 = Du * Du + Dv * Dv
    if not L2 > 0.0:
        nan = np.full((m,), np.nan)
        return PolygonDistance(nan, np.full((m, 2), np.nan), np.full((m, 2, 2), np.nan))
    L = np.sqrt(L2)
    # With u right and v down, the occupied side is to the LEFT of o1 -> o2; (-Dv, Du)/L is the
    # unit normal pointing to the free side, which equals l = o1 x o2 (homogeneous) normalised.
    n = np.array([-Dv / L, Du / L])
    wu, wv = p[:, 0] - o1[0], p[:, 1] - o1[1]
    d = wu * n[0] + wv * n[1]
    t = (wu * Du + wv * Dv) / L2
    grad_points = np.tile(n, (m, 1))
    # Envelope theorem on d = n . (p - o1 - t D), t the foot of the perpendicular.
    grad_polygon = np.empty((m, 2, 2))
    grad_polygon[:, 0, :] = -(1.0 - t)[:, None] * n
    grad_polygon[:, 1, :] = -t[:, None] * n
    return PolygonDistance(d, grad_points, grad_polygon)


@functools.lru_cache(maxsize=32)
def _next_vertex(V: int) -> NDArray[np.intp]:
    """Each vertex's successor around a polygon of V vertices (read-only)."""
    nxt = np.arange(1, V + 1) % V
    nxt.flags.writeable = False
    return nxt


def _polygon_distance(p: Array, poly: Array) -> PolygonDistance:
    m, V = p.shape[0], poly.shape[0]
    nxt = _next_vertex(V)
    au, av = poly[:, 0], poly[:, 1]
    bu, bv = au[nxt], av[nxt]
    Eu, Ev = bu - au, bv - av
    L2 = Eu * Eu + Ev * Ev
    inv_L2 = np.divide(1.0, L2, out=np.zeros(V), where=L2 > 0)
    pu, pv = p[:, 0:1], p[:, 1:2]
    wu, wv = pu - au, pv - av  # (m, V)
    t = np.minimum(np.maximum((wu * Eu + wv * Ev) * inv_L2, 0.0), 1.0)
    du, dv = wu - t * Eu, wv - t * Ev  # p minus the closest point of each edge
    r2 = du * du + dv * dv
    k = r2.argmin(axis=1)
    idx = np.arange(m)
    r = np.sqrt(r2[idx, k])
    tk = t[idx, k]

    # Even-odd crossing test: correct for non-convex simple polygons.
    straddles = (av > pv) != (bv > pv)
    dEv = np.where(Ev != 0, Ev, 1.0)
    crosses = straddles & (pu < au + (pv - av) * Eu / dEv)
    inside = np.logical_xor.reduce(crosses, axis=1)  # an odd number of crossings
    sign = np.where(inside, -1.0, 1.0)

    on_boundary = r <= 1e-12
    r_safe = np.where(on_boundary, 1.0, r)
    grad_points = np.empty((m, 2))
    grad_points[:, 0] = sign * du[idx, k] / r_safe
    grad_points[:, 1] = sign * dv[idx, k] / r_safe
    if on_boundary.any():
        # On the boundary d = 0 and its gradient is the nearest edge's outward unit normal.
        orient = 1.0 if np.sum(au * bv - bu * av) >= 0 else -1.0
        kb = k[on_boundary]
        nu, nv = orient * Ev[kb], -orient * Eu[kb]
        nlen = np.hypot(nu, nv)
        nlen[nlen == 0] = 1.0
        grad_points[on_boundary, 0] = nu / nlen
        grad_points[on_boundary, 1] = nv / nlen

    # Envelope theorem: d depends on the nearest edge's endpoints through the closest point
    # c = a_k + t (b_k - a_k), with t held at its optimum.
    grad_polygon = np.zeros((m, V, 2))
    grad_polygon[idx, k] = -(1.0 - tk)[:, None] * grad_points
    grad_polygon[idx, nxt[k]] += -tk[:, None] * grad_points
    return PolygonDistance(sign * r, grad_points, grad_polygon)


def signed_distance_unchecked(p: Array, poly: Array) -> PolygonDistance:
    """:func:`polygon_signed_distance` of float arrays ``p`` (m, 2), ``poly`` (V, 2), unchecked.

    The QP's and the loop's fast path: the caller guarantees the shapes.
    """
    m, V = p.shape[0], poly.shape[0]
    if np.isnan(poly).any():
        return PolygonDistance(
            np.full((m,), np.nan), np.full((m, 2), np.nan), np.full((m, V, 2), np.nan)
        )
    out = _line_distance(p, poly[0], poly[1]) if V == 2 else _polygon_distance(p, poly)
    lost = np.isnan(p).any(axis=1)
    if lost.any():
        out.d[lost] = np.nan
        out.grad_points[lost] = np.nan
        out.grad_polygon[lost] = np.nan
    return out


def signed_distances_batch(p: Array, poly: Array) -> Array:
    """Signed distances only, of ``B`` point sets to ``B`` polygons at once, unchecked.

    The planner's fast path (no gradients): ``d[b]`` equals
    ``signed_distance_unchecked(p[b], poly[b]).d`` (the same formulas, batched).

    Parameters
    ----------
    p : ndarray, shape (B, m, 2)
        Image points; a NaN row gives a NaN distance.
    poly : ndarray, shape (B, V, 2)
        Vertices in order, ``V >= 2`` (2: a line, see :func:`polygon_signed_distance`), no NaN.

    Returns
    -------
    ndarray, shape (B, m)
    """
    au, av = poly[:, None, :, 0], poly[:, None, :, 1]  # (B, 1, V)
    pu, pv = p[:, :, 0:1], p[:, :, 1:2]  # (B, m, 1)
    if poly.shape[1] == 2:
        Du, Dv = au[..., 1] - au[..., 0], av[..., 1] - av[..., 0]  # (B, 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            L = np.sqrt(Du * Du + Dv * Dv)
            d = ((p[:, :, 0] - au[..., 0]) * -Dv + (p[:, :, 1] - av[..., 0]) * Du) / L
        return np.where(L > 0.0, d, np.nan)
    bu, bv = np.roll(au, -1, axis=2), np.roll(av, -1, axis=2)
    Eu, Ev = bu - au, bv - av
    L2 = Eu * Eu + Ev * Ev
    inv_L2 = np.divide(1.0, L2, out=np.zeros_like(L2), where=L2 > 0)
    wu, wv = pu - au, pv - av  # (B, m, V)
    t = np.minimum(np.maximum((wu * Eu + wv * Ev) * inv_L2, 0.0), 1.0)
    du, dv = wu - t * Eu, wv - t * Ev
    r = np.sqrt((du * du + dv * dv).min(axis=2))
    straddles = (av > pv) != (bv > pv)
    dEv = np.where(Ev != 0, Ev, 1.0)
    crosses = straddles & (pu < au + (pv - av) * Eu / dEv)
    inside = (crosses.sum(axis=2) % 2) == 1
    return np.where(inside, -r, r)


def polygon_signed_distance(points: Any, polygon: Any) -> PolygonDistance:
    """Signed distance of image points to an obstacle polygon's boundary, with gradients.

    Parameters
    ----------
    points : array_like, shape (m, 2)
        Image points ``(u, v)`` in pixels; a NaN row gives NaN outputs for that point.
    polygon : array_like, shape (V, 2)
        Vertices in order (either orientation, convex or not, simple). ``V >= 3``: a polygon,
        the distance is negative inside. ``V == 2``: the line through the two points, with the
        occupied side to the LEFT of ``o1 -> o2`` in image coordinates (``u`` right, ``v``
        down), i.e. ``d = (l . p)`` with ``l = o1 x o2`` in homogeneous coordinates normalised
        (docs/method.md §5): positive on the free side. A NaN vertex (or coincident line points)
        gives NaN outputs.

    Returns
    -------
    PolygonDistance
        ``(d (m,), grad_points (m, 2), grad_polygon (m, V, 2))``. Where the nearest boundary
        feature is not unique (on the medial axis) the gradient of one nearest edge is returned.

    Examples
    --------
    >>> square = [[0, 0], [10, 0], [10, 10], [0, 10]]
    >>> float(polygon_signed_distance([[5, 2]], square).d[0])
    -2.0
    """
    p = as_array(points, "points", shape=(None, 2), allow_nan=True)
    poly = as_array(polygon, "polygon", shape=(None, 2), allow_nan=True)
    V = poly.shape[0]
    if V < 2:
        raise InputError(
            f"polygon must have at least 2 vertices (2 = a line, >= 3 = a polygon), got {V}"
        )
    return signed_distance_unchecked(p, poly)


def occlusion_margins(s_target: Any, s_obstacle: Any, *, label: str = "obstacle") -> Margins:
    """Signed distance of every target point to one obstacle's image polygon (visual occlusion).

    Parameters
    ----------
    s_target : array_like, shape (M,)
        Target features ``[u1, v1, ...]`` in pixels; NaN marks an untracked point.
    s_obstacle : array_like, shape (2V,)
        The obstacle's tracked vertices ``[u1, v1, ..., uV, vV]`` in order; ``V == 2`` is a line
        (see :func:`polygon_signed_distance` for its sign convention).
    label : str
        Obstacle name used in the constraint names ``"vov:<label>:p<i>"``.

    Returns
    -------
    Margins
        ``values`` (m,) in pixels, negative when the point is covered; ``grad`` (m, M) with the
        point's two entries on its own columns; ``grad_obstacle`` (m, 2V).
    """
    s_t = _features(s_target, "s_target")
    s_o = _features(s_obstacle, "s_obstacle")
    if s_o.size < 4:
        raise InputError(
            f"s_obstacle must hold at least 2 vertices (2 = a line, >= 3 = a polygon), "
            f"got {s_o.size // 2}"
        )
    m = s_t.size // 2
    res = signed_distance_unchecked(s_t.reshape(m, 2), s_o.reshape(-1, 2))
    grad = np.zeros((m, 2 * m))
    rows = np.arange(m)
    grad[rows, 2 * rows] = res.grad_points[:, 0]
    grad[rows, 2 * rows + 1] = res.grad_points[:, 1]
    names = tuple(f"vov:{label}:p{i}" for i in range(m))
    return Margins(
        values=res.d, grad=grad, names=names, grad_obstacle=res.grad_polygon.reshape(m, -1)
    )


def _joint_limits(lower: Any, upper: Any, n: int | None = None) -> tuple[Array, Array]:
    lo = as_array(lower, "lower", shape=(n,))
    hi = as_array(upper, "upper", shape=(lo.size,))
    if not (lo < hi).all():
        bad = int(np.flatnonzero(~(lo < hi))[0])
        raise InputError(
            f"lower must be < upper for every joint, got lower[{bad}] = {lo[bad]!r} >= "
            f"upper[{bad}] = {hi[bad]!r}"
        )
    return lo, hi


def joint_margins(q: Any, lower: Any, upper: Any, margin: float = 0.0) -> Margins:
    """Joint-limit margins: distance of each joint to its limits shrunk by ``margin``.

    Parameters
    ----------
    q : array_like, shape (N,)
        Joint readings in radians.
    lower, upper : array_like, shape (N,)
        Joint limits in radians, ``lower < upper``.
    margin : float
        Safety margin in radians (>= 0, less than half of every joint's range).

    Returns
    -------
    Margins
        ``values`` (2N,) = ``[q - (lower + margin), (upper - margin) - q]``; ``grad`` (2N, N) is
        ``d values / d q`` = ``[I; -I]``.
    """
    q = as_array(q, "q", shape=(None,))
    lo, hi = _joint_limits(lower, upper, q.size)
    check_positive(margin, "margin", allow_zero=True)
    if not (2.0 * margin < hi - lo).all():
        raise InputError(
            f"margin must be less than half of every joint's range, got margin = {margin!r} "
            f"with the smallest range {float(np.min(hi - lo))!r}"
        )
    n = q.size
    values = np.concatenate([q - (lo + margin), (hi - margin) - q])
    eye = np.eye(n)
    grad = np.vstack([eye, -eye])
    names = tuple(f"jlim:q{j}:lower" for j in range(n)) + tuple(
        f"jlim:q{j}:upper" for j in range(n)
    )
    return Margins(values=values, grad=grad, names=names)


def violations(
    s_target: Any,
    obstacles: Sequence[Any] = (),
    image_size: Any = None,
    zeta_fov: float = 10.0,
    zeta_vov: float = 10.0,
    q: Any = None,
    lower: Any = None,
    upper: Any = None,
    joint_margin: float = 0.0,
) -> Violations:
    """Check a state against FOV, VOV and JLIM (docs/method.md section 5), from readings only.

    Parameters
    ----------
    s_target : array_like, shape (M,)
        Target features in pixels. Untracked (NaN) points are not checked and are counted in
        ``n_untracked``: replace lost points first (the database's outlier replacement).
    obstacles : sequence of array_like, each shape (2V_k,)
        Tracked vertices of each obstacle's image polygon (``V_k == 2``: a line).
    image_size : array_like, shape (2,)
        ``(width, height)`` in pixels. Required.
    zeta_fov, zeta_vov : float
        Safety distances in pixels (the source's 10 px). FOV is violated when a margin is
        ``< zeta_fov``; VOV when a point is within ``zeta_vov`` of an obstacle or covered.
    q, lower, upper : array_like, shape (N,), optional
        Joint readings and limits; JLIM is checked only when all three are given.
    joint_margin : float
        Safety margin in radians by which the limits are shrunk.

    Returns
    -------
    Violations
    """
    if image_size is None:
        raise InputError("image_size must be given as (width, height) in pixels, got None")
    check_positive(zeta_fov, "zeta_fov", allow_zero=True)
    check_positive(zeta_vov, "zeta_vov", allow_zero=True)
    fov = fov_margins(s_target, image_size)
    n_untracked = int(np.isnan(fov.values[0::4]).sum())
    min_fov = smallest_margin(fov.values, empty=float("inf"))

    min_vov = float("inf")
    n_bad_obstacles = 0
    for k, s_o in enumerate(obstacles):
        s_o = _features(s_o, f"obstacles[{k}]")
        if np.isnan(s_o).any():
            n_bad_obstacles += 1
            continue
        min_vov = min(min_vov, smallest_margin(occlusion_margins(s_target, s_o).values,
                                               empty=float("inf")))

    given = [x is not None for x in (q, lower, upper)]
    if any(given) and not all(given):
        raise InputError("q, lower and upper must be given together to check joint limits")
    min_joint = float("inf")
    if all(given):
        min_joint = float(np.min(joint_margins(q, lower, upper, joint_margin).values))

    return Violations(
        fov=min_fov < zeta_fov,
        vov=min_vov < zeta_vov,
        jlim=min_joint < 0.0,
        min_fov_margin=min_fov,
        min_vov_margin=min_vov,
        min_joint_margin=min_joint,
        n_untracked=n_untracked,
        n_untracked_obstacles=n_bad_obstacles,
    )
