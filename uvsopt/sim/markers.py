"""Fiducial markers on the target plate: AprilTag tag36h11 bitmaps and where each tag sits.

A tag is drawn centred on each target point, so a target point is the centre of its tag's
outer square (the intersection of the square's diagonals, which a pinhole camera maps to the
projection of the point). Tag ``i`` of the target carries the code ``first_id + i``.

The bitmaps come from the family's codes (OpenCV's ``DICT_APRILTAG_36h11``): 6 x 6 data bits
inside a one-cell black border, 8 x 8 cells in all; the tag's corners are the outer corners of
the black border, as AprilTag detectors report them.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive
from uvsopt.errors import InputError

Array = NDArray[np.float64]

#: Cells along a tag36h11 side, black border included.
TAG_CELLS = 8
#: Codes in the tag36h11 family.
N_TAG36H11 = 587


def tag_bitmap(tag_id: int, cell_px: int = 8) -> NDArray[np.uint8]:
    """The grey bitmap (8 c, 8 c) of tag36h11 code ``tag_id``, ``c = cell_px`` texels per cell.

    Black is 0, white 255; row 0 is the tag's top.
    """
    if not isinstance(tag_id, (int, np.integer)) or not 0 <= int(tag_id) < N_TAG36H11:
        raise InputError(f"tag_id must be an int in [0, {N_TAG36H11}), got {tag_id!r}")
    check_positive(cell_px, "cell_px", integer=True)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    cells = cv2.aruco.generateImageMarker(dictionary, int(tag_id), TAG_CELLS, borderBits=1)
    return np.asarray(np.kron(cells, np.ones((cell_px, cell_px), np.uint8)), np.uint8)


@dataclass(frozen=True)
class TagPlacement:
    """One square tag in the world: its code, centre, in-plane axes and side length.

    ``x_axis`` runs along the bitmap's rows (left to right), ``y_axis`` down its columns;
    ``x_axis x y_axis`` points away from the side the tag is seen from.
    """

    tag_id: int
    center: Array   # (3,)
    x_axis: Array   # (3,) unit
    y_axis: Array   # (3,) unit
    size: float     # side of the black square, metres

    @property
    def corners(self) -> Array:
        """World corners (4, 3): top-left, top-right, bottom-right, bottom-left of the bitmap."""
        h = 0.5 * self.size
        signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
        return self.center + h * (signs[:, :1] * self.x_axis + signs[:, 1:] * self.y_axis)


def plate_axes(points: Array, viewpoint: Array) -> tuple[Array, Array, Array]:
    """In-plane axes (x, y) and the away normal of a planar point set seen from ``viewpoint``.

    Parameters
    ----------
    points : array (m, 3)
        Coplanar points, m >= 3 (two points: the plane through them facing the viewpoint).
    viewpoint : array (3,)
        A point on the side the plate is seen from (the start camera's centre).

    Returns
    -------
    x_axis, y_axis, away : arrays (3,)
        Orthonormal; ``x_axis x y_axis = away``, and ``away`` points from the viewpoint's side
        through the plate.
    """
    P = as_array(points, "points", (None, 3))
    C = as_array(viewpoint, "viewpoint", (3,))
    centroid = P.mean(axis=0)
    view = C - centroid
    if len(P) >= 3:
        _, _, Vt = np.linalg.svd(P - centroid)
        normal = Vt[2]
    else:
        d = P[-1] - P[0]
        normal = view - (view @ d) / (d @ d) * d
    if np.linalg.norm(normal) < 1e-12 or abs(normal @ view) < 1e-12:
        raise InputError("points must span a plane that the viewpoint is not in")
    normal = normal / np.linalg.norm(normal)
    away = -normal if normal @ view > 0 else normal
    helper = P[1] - P[0] if len(P) >= 2 else np.array([1.0, 0.0, 0.0])
    x_axis = helper - (helper @ away) * away
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(away, x_axis)
    return x_axis, y_axis, away


def place_tags(
    points: Array, viewpoint: Array, size: float = 0.0, first_id: int = 0
) -> tuple[TagPlacement, ...]:
    """One tag centred on each target point, all in the target's plane and facing the viewpoint.

    Parameters
    ----------
    points : array (m, 3)
        The target points (world).
    viewpoint : array (3,)
        A point the target is seen from (fixes which side the tags face).
    size : float
        Tag side in metres; 0 picks half the smallest distance between two points.
    first_id : int
        Code of the first point's tag; point i carries ``first_id + i``.
    """
    P = as_array(points, "points", (None, 3))
    check_positive(size, "size", allow_zero=True)
    if len(P) < 2:
        raise InputError(f"points must hold at least 2 target points, got {len(P)}")
    if size == 0.0:
        gaps = np.linalg.norm(P[:, None] - P[None], axis=2)[np.triu_indices(len(P), 1)]
        size = 0.5 * float(gaps.min())
    x_axis, y_axis, _ = plate_axes(P, viewpoint)
    return tuple(
        TagPlacement(first_id + i, p.copy(), x_axis, y_axis, float(size)) for i, p in enumerate(P)
    )
