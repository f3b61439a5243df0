"""A colour-blob tracker: dot centres by colour threshold and sub-pixel centroid, gated association.

The tracker recovers dot centres from an image by colour threshold, connected components and a
sub-pixel centroid, and associates them with the previous frame's points inside a gate.
Tracking failures then arise from the image itself, as on a real robot: a similar-coloured
obstacle creates a blob the tracker can lock onto, a jump larger than the gate loses the point,
and two points that cross can swap.

Pixel convention (OpenCV's): the pixel in row ``i`` and column ``j`` has its centre at
``(u, v) = (j, i)``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from uvsopt._validation import as_array, check_positive
from uvsopt.errors import InputError, InputTypeError, UvsoptError
from uvsopt.vision.images import Colour, Image, check_colour, check_image

__all__ = ["BlobTrackerSettings", "detect_blobs", "BlobTracker"]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]


@dataclass(frozen=True)
class BlobTrackerSettings:
    """Settings of the colour-blob tracker.

    Attributes
    ----------
    target_colour : (int, int, int)
        (B, G, R) colour of the dots; the default matches ``RenderStyle``.
    colour_tolerance : int
        A pixel belongs to a blob when every channel is within this of ``target_colour``
        (a box in BGR). Anti-aliased rims beyond it still weigh in the sub-pixel centroid.
    min_area_px, max_area_px : float
        Connected components outside this area range are not blobs (specks; large
        same-coloured regions).
    max_jump_px : float
        Gate: a blob farther than this from a point's last known position cannot be that point.
    """

    target_colour: Colour = (0, 220, 255)
    colour_tolerance: int = 40
    min_area_px: float = 5.0
    max_area_px: float = 2000.0
    max_jump_px: float = 40.0

    def __post_init__(self) -> None:
        check_colour(self.target_colour, "settings.target_colour")
        check_positive(self.colour_tolerance, "settings.colour_tolerance", integer=True)
        check_positive(self.min_area_px, "settings.min_area_px", allow_zero=True)
        check_positive(self.max_area_px, "settings.max_area_px")
        check_positive(self.max_jump_px, "settings.max_jump_px")
        if self.max_area_px < self.min_area_px:
            raise InputError(
                f"settings.max_area_px ({self.max_area_px}) must be >= settings.min_area_px "
                f"({self.min_area_px})"
            )


def _refined_centroid(
    image: Image,
    labels: NDArray[np.int32],
    k: int,
    stats: NDArray[np.int32],
    target: Array,
    tol: int,
) -> Array:
    """Sub-pixel centre of blob ``k``: centroid weighted by each pixel's estimated coverage.

    A pixel's coverage alpha solves colour = alpha * target + (1 - alpha) * background, with the
    background the median colour just outside the blob. The binary mask alone loses the
    anti-aliased rim and is off by up to ~0.2 px for a 6 px dot; the weighted centroid is within
    ~0.05 px.
    """
    x, y, w, h = (int(t) for t in stats[k, :4])
    H, W = labels.shape
    x0, y0, x1, y1 = max(x - 3, 0), max(y - 3, 0), min(x + w + 3, W), min(y + h + 3, H)
    lab = labels[y0:y1, x0:x1]
    own = (lab == k).astype(np.uint8)
    rim = cv2.dilate(own, np.ones((3, 3), np.uint8), iterations=2).astype(bool)
    ring = (lab == 0) & ~rim
    fallback = np.array([x + (w - 1) / 2.0, y + (h - 1) / 2.0])
    ys, xs = np.nonzero(own)
    binary = np.array([xs.mean() + x0, ys.mean() + y0]) if len(xs) else fallback
    if ring.sum() < 4:
        return binary
    patch = image[y0:y1, x0:x1].astype(np.float64)
    background = np.median(patch[ring], axis=0)
    d = target - background
    dd = float(d @ d)
    if dd < 1e2:  # background the colour of the target: coverage is unobservable
        return binary
    alpha = np.clip((patch - background) @ d / dd, 0.0, 1.0)
    # a pixel off the target-background line (an obstacle's colour, or its blend with the dot)
    # is not part of the dot, however its projection on that line falls
    off_line = patch - background - alpha[..., None] * d
    alpha[np.einsum("ijk,ijk->ij", off_line, off_line) > float(tol) ** 2] = 0.0
    # the rim may reach into a neighbouring blob: only this blob's pixels and background count
    alpha[~(rim & ((lab == 0) | own.astype(bool)))] = 0.0
    total = alpha.sum()
    if total <= 0.0:
        return binary
    gy, gx = np.mgrid[y0:y1, x0:x1]
    return np.array([(alpha * gx).sum() / total, (alpha * gy).sum() / total])


def detect_blobs(image: Any, settings: BlobTrackerSettings | None = None) -> Array:
    """Centres of the target-coloured blobs in an image.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR image.
    settings : BlobTrackerSettings, optional
        Colour, tolerance and area range. Default ``BlobTrackerSettings()``.

    Returns
    -------
    ndarray, shape (B, 2)
        Sub-pixel centres (u, v) of the B blobs found, in pixels, in no particular order.
    """
    settings = BlobTrackerSettings() if settings is None else settings
    img = check_image(image)
    target = np.asarray(settings.target_colour, np.int32)
    tol = settings.colour_tolerance
    lo = np.clip(target - tol, 0, 255).astype(np.uint8)
    hi = np.clip(target + tol, 0, 255).astype(np.uint8)
    mask = cv2.inRange(img, lo, hi)
    n, cc_labels, cc_stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    labels = np.asarray(cc_labels, np.int32)
    stats = np.asarray(cc_stats, np.int32)
    centres = []
    for k in range(1, n):
        area = stats[k, cv2.CC_STAT_AREA]
        if settings.min_area_px <= area <= settings.max_area_px:
            centres.append(
                _refined_centroid(img, labels, k, stats, target.astype(np.float64), tol)
            )
    return np.array(centres, np.float64).reshape(-1, 2)


class BlobTracker:
    """Tracks m coloured dots from frame to frame by blob detection and gated association.

    Each frame, the blobs of the target colour are found (:func:`detect_blobs`) and assigned to
    the points one-to-one, minimising the total distance to each point's last known position
    (Hungarian method), with a blob farther than ``max_jump_px`` never assigned. A point with no
    blob in its gate reads NaN; it keeps its last known position, so it is re-acquired when a blob
    reappears within the gate of where it was lost (e.g. after an occlusion).

    Parameters
    ----------
    n_points : int
        Number m of tracked points.
    settings : BlobTrackerSettings, optional
        Default ``BlobTrackerSettings()``.

    Attributes
    ----------
    s_ : ndarray, shape (2m,) or None
        The last reading ``[u1, v1, u2, v2, ...]`` (NaN: not tracked); None before ``reset``.
    last_seen_ : ndarray, shape (m, 2) or None
        Where each point was last tracked: the centre of its search gate.
    blobs_ : ndarray, shape (B, 2) or None
        The blobs found in the last frame.

    Examples
    --------
    >>> import numpy as np, cv2
    >>> img = np.full((240, 320, 3), 40, np.uint8)
    >>> _ = cv2.circle(img, (101, 99), 6, (0, 220, 255), -1)
    >>> tracker = BlobTracker(1)
    >>> tracker.reset([100.0, 100.0])
    >>> s = tracker.track(img)   # close to [101.0, 99.0]
    """

    def __init__(self, n_points: int, settings: BlobTrackerSettings | None = None) -> None:
        check_positive(n_points, "n_points", integer=True)
        settings = BlobTrackerSettings() if settings is None else settings
        if not isinstance(settings, BlobTrackerSettings):
            raise InputTypeError(
                f"settings must be a BlobTrackerSettings, got {type(settings).__name__}"
            )
        self.n_points = int(n_points)
        self.settings = settings
        self.s_: Array | None = None
        self.last_seen_: Array | None = None
        self.blobs_: Array | None = None

    def reset(self, s_init: Any) -> None:
        """Start tracking from known positions (the user clicks the dots in the first image).

        Parameters
        ----------
        s_init : array_like, shape (2m,)
            Initial positions ``[u1, v1, u2, v2, ...]`` in pixels, all finite.
        """
        s = as_array(s_init, "s_init", (2 * self.n_points,), copy=True)
        self.s_ = s
        self.last_seen_ = s.reshape(-1, 2).copy()
        self.blobs_ = None

    def track(self, image: Any) -> Array:
        """Read the image features of the next frame.

        Parameters
        ----------
        image : ndarray, shape (H, W, 3), uint8
            BGR camera image.

        Returns
        -------
        ndarray, shape (2m,)
            ``[u1, v1, u2, v2, ...]`` in pixels; NaN for a point with no blob in its gate.
        """
        if self.last_seen_ is None:
            raise UvsoptError(
                "BlobTracker.track called before reset(s_init): give the start points first"
            )
        blobs = detect_blobs(image, self.settings)
        self.blobs_ = blobs
        m = self.n_points
        s = np.full((m, 2), np.nan)
        if len(blobs):
            gate = float(self.settings.max_jump_px)
            dist = np.linalg.norm(self.last_seen_[:, None, :] - blobs[None, :, :], axis=2)
            # an out-of-gate pair costs more than any set of in-gate pairs, so the assignment
            # first maximises the number of points tracked, then minimises the total jump
            big = gate * (m + 1) + 1.0
            rows, cols = linear_sum_assignment(np.where(dist <= gate, dist, big))
            keep = dist[rows, cols] <= gate
            s[rows[keep]] = blobs[cols[keep]]
        tracked = np.isfinite(s[:, 0])
        self.last_seen_[tracked] = s[tracked]
        if not tracked.all():
            logger.debug("blob tracker lost points %s", np.flatnonzero(~tracked).tolist())
        self.s_ = s.reshape(-1)
        return self.s_.copy()
