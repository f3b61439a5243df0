"""The simulated camera image drawn in 2-D with OpenCV (dots, obstacles, textured patches).

The renderer turns already-projected pixel coordinates into a BGR image: target dots on a
background, obstacles drawn over them (an obstacle is closer to the camera than the target),
and textured planar patches by their homography (:func:`draw_textured_quad`), which is also the
fallback of the 3-D renderer (:mod:`uvsopt.sim.renderer`) where no GL context can be had. The
blob tracker that reads the dots back lives in :mod:`uvsopt.vision.blobs`.

Pixel convention (OpenCV's): the pixel in row ``i`` and column ``j`` has its centre at
``(u, v) = (j, i)``, so the image covers ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``. The tracker reports
centres in the same convention, so rendering and tracking a dot returns its coordinates.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, as_rng, check_positive
from uvsopt.errors import InputError, InputTypeError
from uvsopt.vision.images import check_colour, check_image

__all__ = [
    "RenderStyle",
    "render_image",
    "make_texture",
    "render_textured",
    "draw_textured_quad",
    "draw_obstacles",
]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]
Image = NDArray[np.uint8]
Colour = tuple[int, int, int]

# Fixed-point fraction bits for OpenCV drawing: 1/256 px resolution of vertices.
_SHIFT = 8
# Dots and obstacles are rasterised at this many sub-pixels per pixel and averaged down, which
# gives each pixel its covered fraction to 1/64. OpenCV's own anti-aliased drawing is fattened by
# about half a pixel (a circle of radius 6 covers the area of one of radius 6.5) and its polygon
# fill is biased towards the bottom-right; at 8 sub-pixels its inclusive fill rule moves an edge
# outwards by 1/16 px on average, at most 1/8 px.
_SUPERSAMPLE = 8
# A dot is a 64-gon: its area is within 0.2 % of the circle's (radius error 0.1 %).
_UNIT_CIRCLE = np.stack(
    [np.cos(np.linspace(0, 2 * np.pi, 64, endpoint=False)),
     np.sin(np.linspace(0, 2 * np.pi, 64, endpoint=False))],
    axis=1,
)


# --------------------------------------------------------------------------- checks


def _check_image_size(image_size: Any) -> tuple[int, int]:
    ok = (
        isinstance(image_size, (tuple, list, np.ndarray))
        and len(image_size) == 2
        and all(isinstance(n, (int, np.integer)) and not isinstance(n, bool) for n in image_size)
    )
    if not ok:
        raise InputTypeError(
            f"image_size must be (width, height) as two ints, got {image_size!r:.60}"
        )
    width, height = (int(n) for n in image_size)
    if width <= 0 or height <= 0:
        raise InputError(f"image_size must be positive (width, height), got {(width, height)}")
    return width, height


# --------------------------------------------------------------------------- rendering


@dataclass(frozen=True)
class RenderStyle:
    """How the simulated camera image looks. Colours are (B, G, R), as OpenCV stores them.

    Attributes
    ----------
    background : (int, int, int)
        Colour of everything that is neither target nor obstacle.
    target_colour : (int, int, int)
        Colour of the target's dots (what the blob tracker looks for).
    obstacle_colour : (int, int, int)
        Default colour of obstacles (``render_image`` can colour each obstacle on its own).
    dot_radius_px : float
        Radius of each target dot in pixels (constant, whatever the depth).
    line_width_px : float
        Width of an obstacle given by two vertices (a bar seen edge-on, or a cable).
    antialias : bool
        Partial-coverage edges (sub-pixel accurate); False gives hard 0/1 edges.
    """

    background: Colour = (40, 40, 40)
    target_colour: Colour = (0, 220, 255)
    obstacle_colour: Colour = (60, 60, 200)
    dot_radius_px: float = 6.0
    line_width_px: float = 5.0
    antialias: bool = True

    def __post_init__(self) -> None:
        for name in ("background", "target_colour", "obstacle_colour"):
            check_colour(getattr(self, name), f"style.{name}")
        check_positive(self.dot_radius_px, "style.dot_radius_px")
        check_positive(self.line_width_px, "style.line_width_px")
        if not isinstance(self.antialias, bool):
            raise InputTypeError(f"style.antialias must be a bool, got {self.antialias!r}")


def _clip_polygon(P: Array, lo: Array, hi: Array) -> Array:
    """Sutherland-Hodgman clip of a polygon (V, 2) to the box ``lo <= p <= hi``.

    Projected vertices near the camera plane can lie millions of pixels away, which would overflow
    OpenCV's fixed-point coordinates; clipping to a box a little larger than the image keeps the
    visible part exact.
    """
    for axis in (0, 1):
        for bound, inside_is_below in ((lo[axis], False), (hi[axis], True)):
            if len(P) == 0:
                return P
            inside = P[:, axis] <= bound if inside_is_below else P[:, axis] >= bound
            if inside.all():
                continue
            out: list[Array] = []
            for i in range(len(P)):
                cur, prev = P[i], P[i - 1]
                if inside[i] != inside[i - 1]:
                    t = (bound - prev[axis]) / (cur[axis] - prev[axis])
                    out.append(prev + t * (cur - prev))
                if inside[i]:
                    out.append(cur)
            P = np.array(out).reshape(-1, 2)
    return P


def _bar_polygon(p0: Array, p1: Array, width: float) -> Array:
    """The rectangle (4, 2) of the given width whose mid-line is the segment p0-p1."""
    d = p1 - p0
    length = float(np.hypot(d[0], d[1]))
    d = d / length if length > 1e-12 else np.array([1.0, 0.0])
    n = 0.5 * width * np.array([-d[1], d[0]])
    return np.array([p0 + n, p1 + n, p1 - n, p0 - n])


def _polygon_coverage(
    P: Array, width: int, height: int
) -> tuple[NDArray[np.uint8], tuple[slice, slice]]:
    """Coverage (h, w) of each pixel by polygon P (V, 2), 0..255, on its bounding box in the image.

    Returns the coverage and the (rows, cols) slices of the image it applies to; the coverage is
    empty when the polygon misses the image.
    """
    x0 = max(int(np.floor(P[:, 0].min() + 0.5)), 0)
    x1 = min(int(np.floor(P[:, 0].max() + 0.5)) + 1, width)
    y0 = max(int(np.floor(P[:, 1].min() + 0.5)), 0)
    y1 = min(int(np.floor(P[:, 1].max() + 0.5)) + 1, height)
    box = (slice(y0, max(y1, y0)), slice(x0, max(x1, x0)))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 0), np.uint8), box
    F = _SUPERSAMPLE
    fine = np.zeros(((y1 - y0) * F, (x1 - x0) * F), np.uint8)
    # sub-pixel k of the box spans original [x0 - 0.5 + k/F, x0 - 0.5 + (k+1)/F]; its centre sits
    # at sub-pixel coordinate k, hence this map from image to sub-pixel coordinates
    Q = (P - np.array([x0, y0]) + 0.5) * F - 0.5
    pts = np.round(Q * (1 << _SHIFT)).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillPoly(fine, [pts], 255, cv2.LINE_8, _SHIFT)
    coarse = cv2.resize(fine, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    return np.asarray(coarse, np.uint8), box


def _draw_polygon(
    img: Image, P: Array, colour: Colour, antialias: bool, width: int, height: int
) -> None:
    guard = float(max(width, height))
    P = _clip_polygon(P, np.array([-guard, -guard]), np.array([width + guard, height + guard]))
    if len(P) < 3:
        return
    cov, box = _polygon_coverage(P, width, height)
    if cov.size == 0:
        return
    region = img[box]
    fill = np.asarray(colour, np.uint8)
    if not antialias:
        np.copyto(region, fill, where=(cov >= 128)[..., None])
        return
    np.copyto(region, fill, where=(cov == 255)[..., None])
    # only the rim is blended, which keeps a large obstacle as cheap as a small one
    rim = (cov > 0) & (cov < 255)
    a = cov[rim].astype(np.float64)[:, None] / 255.0
    blended = region[rim] * (1.0 - a) + np.asarray(colour, np.float64) * a
    region[rim] = np.rint(blended).astype(np.uint8)


def _check_obstacles(obstacles_px: Any) -> list[Array]:
    if isinstance(obstacles_px, np.ndarray) and obstacles_px.ndim == 2:
        raise InputError(
            f"obstacles_px must be a list of (V, 2) polygons, got one array of shape "
            f"{obstacles_px.shape}; wrap a single obstacle in a list"
        )
    try:
        items = list(obstacles_px)
    except TypeError as e:
        raise InputTypeError(
            f"obstacles_px must be a list of (V, 2) polygons, got {type(obstacles_px).__name__}"
        ) from e
    polygons = []
    for i, poly in enumerate(items):
        name = f"obstacles_px[{i}]"
        P = as_array(poly, name, (None, 2), allow_nan=True)
        if len(P) < 2:
            raise InputError(
                f"{name} must have at least 2 vertices (2: a bar, >= 3: a polygon), got {len(P)}"
            )
        if not np.isfinite(P).all():
            raise InputError(
                f"{name} must be finite; clip the obstacle to the camera's near plane before "
                f"projecting (found non-finite vertices {np.flatnonzero(~np.isfinite(P).all(1))})"
            )
        polygons.append(P)
    return polygons


def _check_depth_order(depth_order: Any, n: int) -> list[int]:
    if depth_order is None:
        return list(range(n))
    order = np.asarray(depth_order)
    if n == 0 and order.size == 0:
        return []
    if order.shape != (n,) or not np.issubdtype(order.dtype, np.integer):
        raise InputError(
            f"depth_order must be {n} ints (one per obstacle), got {depth_order!r:.60}"
        )
    if sorted(order.tolist()) != list(range(n)):
        raise InputError(
            f"depth_order must be a permutation of 0..{n - 1} (farthest obstacle first), got "
            f"{order.tolist()}"
        )
    return order.tolist()


def draw_obstacles(
    img: Image,
    obstacles_px: Any,
    style: RenderStyle,
    obstacle_colours: Sequence[Colour] | None = None,
    depth_order: Sequence[int] | None = None,
) -> None:
    """Paint projected obstacles (each (V, 2) pixels) into ``img`` in place (see render_image)."""
    polygons = _check_obstacles(obstacles_px)
    n = len(polygons)
    if obstacle_colours is None:
        colours = [style.obstacle_colour] * n
    else:
        colours = list(obstacle_colours)
        if len(colours) != n:
            raise InputError(
                f"obstacle_colours must give one colour per obstacle ({n}), got {len(colours)}"
            )
        colours = [check_colour(c, f"obstacle_colours[{i}]") for i, c in enumerate(colours)]
    height, width = img.shape[:2]
    for i in _check_depth_order(depth_order, n):
        P = polygons[i]
        if len(P) == 2:
            P = _bar_polygon(P[0], P[1], style.line_width_px)
        _draw_polygon(img, P, colours[i], style.antialias, width, height)


def render_image(
    target_px: Any,
    obstacles_px: Any,
    image_size: tuple[int, int],
    *,
    target_visible: Any = None,
    style: RenderStyle | None = None,
    obstacle_colours: Sequence[Colour] | None = None,
    depth_order: Sequence[int] | None = None,
) -> Image:
    """Draw the simulated camera image: target dots, then the obstacles over them.

    Parameters
    ----------
    target_px : array_like, shape (m, 2)
        Pixel centres (u, v) of the target's dots; a row with NaN is not drawn.
    obstacles_px : sequence of array_like, each shape (V, 2)
        Projected obstacle outlines. V >= 3: a filled polygon (vertices in order, either
        orientation); V == 2: a bar of width ``style.line_width_px`` along the segment. Obstacles
        are closer to the camera than the target, so they cover its dots. Vertices must be finite:
        clip an obstacle to the near plane before projecting it.
    image_size : (int, int)
        (width, height) of the image in pixels.
    target_visible : array_like of bool, shape (m,), optional
        False for dots not to draw (e.g. behind the camera). Default: all finite rows.
    style : RenderStyle, optional
        Colours, dot radius, anti-aliasing. Default ``RenderStyle()``.
    obstacle_colours : sequence of (B, G, R), optional
        One colour per obstacle; default ``style.obstacle_colour`` for all.
    depth_order : sequence of int, optional
        Drawing order of the obstacles, farthest first (a permutation of their indices), so a
        nearer obstacle covers a farther one. Default: the order given.

    Returns
    -------
    ndarray, shape (H, W, 3), uint8
        The BGR image.

    Examples
    --------
    >>> img = render_image([[320.3, 240.7]], [[[300, 200], [340, 200], [340, 220]]], (640, 480))
    >>> img.shape
    (480, 640, 3)
    """
    style = RenderStyle() if style is None else style
    if not isinstance(style, RenderStyle):
        raise InputTypeError(f"style must be a RenderStyle, got {type(style).__name__}")
    width, height = _check_image_size(image_size)
    S = as_array(target_px, "target_px", (None, 2), allow_nan=True)
    visible = np.isfinite(S).all(axis=1)
    if target_visible is not None:
        mask = np.asarray(target_visible)
        if mask.shape != (len(S),) or mask.dtype != np.bool_:
            raise InputError(
                f"target_visible must be a bool array of shape ({len(S)},), got dtype "
                f"{mask.dtype} shape {mask.shape}"
            )
        visible &= mask
    img = np.empty((height, width, 3), np.uint8)
    img[:] = style.background
    r = float(style.dot_radius_px)
    for u, v in S[visible]:
        # dots that cannot touch the image are skipped: clipping them would be wasted work
        if -0.5 - r < u < width - 0.5 + r and -0.5 - r < v < height - 0.5 + r:
            _draw_polygon(
                img, np.array([u, v]) + r * _UNIT_CIRCLE, style.target_colour, style.antialias,
                width, height,
            )
    draw_obstacles(img, obstacles_px, style, obstacle_colours, depth_order)
    return img


def make_texture(size_px: tuple[int, int] = (256, 256), *, rng: Any = None) -> Image:
    """A random, corner-rich BGR texture for a planar target (ORB and other point features).

    Parameters
    ----------
    size_px : (int, int)
        (width, height) of the texture in pixels.
    rng : numpy.random.Generator, int or None
        Seed or generator; the same seed gives the same texture.

    Returns
    -------
    ndarray, shape (height, width, 3), uint8
    """
    width, height = _check_image_size(size_px)
    gen = as_rng(rng)
    tex = np.empty((height, width, 3), np.uint8)
    tex[:] = (128, 128, 128)
    # rectangles and filled triangles give sharp corners at many scales; ~1 shape per 400 px^2
    n_shapes = max(8, width * height // 400)
    for _ in range(n_shapes):
        colour = tuple(int(c) for c in gen.integers(0, 256, 3))
        kind = gen.integers(0, 3)
        size = gen.uniform(0.02, 0.15) * min(width, height)
        c = gen.uniform((0.0, 0.0), (width, height))
        if kind == 0:
            p0 = np.round(c - size / 2).astype(int)
            p1 = np.round(c + size / 2).astype(int)
            cv2.rectangle(tex, tuple(p0.tolist()), tuple(p1.tolist()), colour, -1)
        elif kind == 1:
            pts = np.round(c + gen.uniform(-size, size, (3, 2))).astype(np.int32)
            cv2.fillPoly(tex, [pts.reshape(-1, 1, 2)], colour)
        else:
            cv2.circle(tex, tuple(np.round(c).astype(int).tolist()), int(size / 2) + 1, colour, -1)
    return tex


def render_textured(
    corners_px: Any,
    image_size: tuple[int, int],
    *,
    texture: Image | None = None,
    obstacles_px: Any = (),
    style: RenderStyle | None = None,
    obstacle_colours: Sequence[Colour] | None = None,
    depth_order: Sequence[int] | None = None,
    rng: Any = None,
) -> Image:
    """Draw a textured planar target (for point-feature trackers such as ORB), then obstacles.

    The texture is mapped onto the image quadrilateral of the target's corners by the plane's
    homography, which is exact for a planar target under a pinhole camera.

    Parameters
    ----------
    corners_px : array_like, shape (4, 2)
        Pixel positions of the texture's corners: top-left, top-right, bottom-right,
        bottom-left of the texture image. All four must be in front of the camera.
    image_size : (int, int)
        (width, height) of the image in pixels.
    texture : ndarray, shape (h, w, 3), uint8, optional
        The target's appearance; default ``make_texture(rng=rng)``.
    obstacles_px, style, obstacle_colours, depth_order
        As in :func:`render_image`.
    rng : numpy.random.Generator, int or None
        Seed for the default texture.

    Returns
    -------
    ndarray, shape (H, W, 3), uint8
    """
    style = RenderStyle() if style is None else style
    if not isinstance(style, RenderStyle):
        raise InputTypeError(f"style must be a RenderStyle, got {type(style).__name__}")
    width, height = _check_image_size(image_size)
    C = as_array(corners_px, "corners_px", (4, 2))
    if texture is None:
        texture = make_texture(rng=rng)
    else:
        texture = check_image(texture, "texture")
    img = np.empty((height, width, 3), np.uint8)
    img[:] = style.background
    img = draw_textured_quad(img, C, texture, antialias=style.antialias)
    draw_obstacles(img, obstacles_px, style, obstacle_colours, depth_order)
    return img


def draw_textured_quad(
    image: Image, corners_px: Any, texture: Any, *, antialias: bool = True
) -> Image:
    """Paint a texture onto the image quadrilateral of its corners, by the plane's homography.

    Exact for a planar patch under a pinhole camera: texel ``(i, j)`` of the texture has its
    centre at ``(j, i)`` and the texture covers ``[-0.5, w - 0.5] x [-0.5, h - 0.5]``, as an image
    does in OpenCV's convention; edges are blended by the covered fraction of each pixel.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8
        The image painted on (not modified; a new image is returned).
    corners_px : array_like, shape (4, 2)
        Image positions of the texture's top-left, top-right, bottom-right and bottom-left
        corners, all in front of the camera.
    texture : ndarray, shape (h, w, 3) or (h, w), uint8
        The patch's appearance (grey is painted as grey BGR).
    antialias : bool
        Bilinear sampling and partial-coverage edges; False: nearest texel, hard edges.

    Returns
    -------
    ndarray, shape (H, W, 3), uint8
    """
    img = check_image(image)
    C = as_array(corners_px, "corners_px", (4, 2))
    if isinstance(texture, np.ndarray) and texture.ndim == 2:
        texture = cv2.cvtColor(texture, cv2.COLOR_GRAY2BGR)
    texture = check_image(texture, "texture")
    height, width = img.shape[:2]
    # signed area of the quad: an edge-on (degenerate) patch shows nothing, and a homography
    # through it would be singular
    x, y = C[:, 0], C[:, 1]
    area = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    if abs(area) < 1.0:
        return img.copy()
    th, tw = texture.shape[:2]
    src = np.array(
        [[-0.5, -0.5], [tw - 0.5, -0.5], [tw - 0.5, th - 0.5], [-0.5, th - 0.5]], np.float32
    )
    H = cv2.getPerspectiveTransform(src, C.astype(np.float32))
    # only the quad's bounding box is warped: a small tag costs what its pixels cost
    x0 = max(int(np.floor(x.min())) - 1, 0)
    y0 = max(int(np.floor(y.min())) - 1, 0)
    x1 = min(int(np.ceil(x.max())) + 2, width)
    y1 = min(int(np.ceil(y.max())) + 2, height)
    if x1 <= x0 or y1 <= y0:
        return img.copy()
    shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    Hb = shift @ H
    size = (x1 - x0, y1 - y0)
    interp = cv2.INTER_LINEAR if antialias else cv2.INTER_NEAREST
    warped = cv2.warpPerspective(texture, Hb, size, flags=interp, borderMode=cv2.BORDER_REPLICATE)
    # bilinear sampling of an all-ones texture with a zero border is 0.5 exactly on the
    # texture's outline, which makes it the coverage of each image pixel
    a = cv2.warpPerspective(np.ones((th, tw), np.float32), Hb, size, flags=cv2.INTER_LINEAR)
    if not antialias:
        a = (a >= 0.5).astype(np.float32)
    out = img.copy()
    region = out[y0:y1, x0:x1]
    blended = region * (1.0 - a[..., None]) + warped * a[..., None]
    out[y0:y1, x0:x1] = np.clip(np.rint(blended), 0, 255).astype(np.uint8)
    return out


# The colour-blob tracker is what a robot runs on its images, so it lives in uvsopt.vision; the
# old names here still resolve, with a DeprecationWarning.
_MOVED = {"BlobTrackerSettings", "detect_blobs", "BlobTracker"}


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        import warnings

        from uvsopt.vision import blobs

        warnings.warn(
            f"uvsopt.sim.render.{name} moved to uvsopt.vision.{name}; import it from there",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(blobs, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
