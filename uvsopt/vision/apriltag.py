"""An AprilTag tracker: tag detection, optical flow between detections, association by code.

Every ``detect_every``-th frame (and every frame while a tag is lost) the tags are detected
(:func:`uvsopt.vision.tags.detect_tag_list`); in between, the last corners are carried to the
new frame by pyramidal Lucas-Kanade optical flow with a forward-backward check. A detection is
taken for a tag when its code matches and its centre lies within ``gate_px`` of where the flow
predicts it; a lost tag is taken back by its code wherever it reappears, unless several tags
carry that code and none is within the gate of where it was last seen (ambiguous: no reading).
A corner the flow cannot follow (covered, blurred away) or that leaves the image is NaN, and so
is the centre of a tag with such a corner.

Outliers therefore come from the image: a corner the flow drags along an obstacle's edge, a
look-alike tag inside the gate, a jump beyond the gate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import check_choice, check_positive
from uvsopt.errors import InputError
from uvsopt.vision.images import as_grey
from uvsopt.vision.tags import DETECTORS, detect_tag_list

__all__ = ["AprilTagTrackerSettings", "AprilTagTracker", "quad_centre"]

Array = NDArray[np.float64]

POINT_KINDS = ("centres", "corners")


@dataclass(frozen=True)
class AprilTagTrackerSettings:
    """Settings of :class:`AprilTagTracker`.

    Attributes
    ----------
    points : str
        "centres": one point per tag (its centre, s has 2 n entries); "corners": its four outer
        corners (8 n entries), top-left, top-right, bottom-right, bottom-left.
    detect_every : int
        Detect every this many frames (1: every frame); optical flow in between.
    gate_px : float
        A detection farther than this from the tag's predicted centre is not that tag.
    detector : str
        "auto", "pupil" or "aruco" (see :mod:`uvsopt.vision.tags`).
    lk_window : int
        Side of the optical-flow window in pixels (odd).
    lk_levels : int
        Pyramid levels of the flow.
    fb_max_px : float
        A corner whose forward-backward flow misses its start by more than this is lost.
    """

    points: str = "centres"
    detect_every: int = 5
    gate_px: float = 30.0
    detector: str = "auto"
    lk_window: int = 21
    lk_levels: int = 3
    fb_max_px: float = 0.5

    def __post_init__(self) -> None:
        check_choice(self.points, "settings.points", POINT_KINDS)
        check_choice(self.detector, "settings.detector", DETECTORS)
        check_positive(self.detect_every, "settings.detect_every", integer=True)
        check_positive(self.gate_px, "settings.gate_px")
        check_positive(self.lk_window, "settings.lk_window", integer=True)
        check_positive(self.lk_levels, "settings.lk_levels", integer=True, allow_zero=True)
        check_positive(self.fb_max_px, "settings.fb_max_px")


def quad_centre(corners: Array) -> Array:
    """The intersection (2,) of a quadrilateral's diagonals (4, 2); NaN if one is missing.

    A pinhole camera maps the centre of a square to this point exactly (it keeps incidence).
    """
    p0, p1, p2, p3 = corners
    d0, d1 = p2 - p0, p3 - p1
    A = np.array([[d0[0], -d1[0]], [d0[1], -d1[1]]])
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    if not np.isfinite(corners).all() or abs(det) < 1e-12:
        return np.full(2, np.nan)
    b = p1 - p0
    t = (b[0] * A[1, 1] - A[0, 1] * b[1]) / det
    return p0 + t * d0


class AprilTagTracker:
    """Tracks the tags of the given codes from frame to frame (one tag per target point).

    Parameters
    ----------
    tag_ids : sequence of int
        The code of point i's tag.
    settings : AprilTagTrackerSettings, optional

    Attributes
    ----------
    corners_ : ndarray (n, 4, 2)
        Each tag's corners in the last frame (NaN: not seen).
    detected_ : bool
        Whether the last frame ran the detector.
    n_frames_ : int
        Frames tracked since the last reset.

    Examples
    --------
    >>> import numpy as np
    >>> tracker = AprilTagTracker([0, 1])
    >>> tracker.track(np.zeros((48, 64), np.uint8))
    array([nan, nan, nan, nan])
    """

    def __init__(
        self, tag_ids: Sequence[int], settings: AprilTagTrackerSettings | None = None
    ) -> None:
        ids = list(tag_ids)
        if not ids or not all(isinstance(i, (int, np.integer)) for i in ids):
            raise InputError(f"tag_ids must be a non-empty sequence of ints, got {tag_ids!r}")
        if len(set(ids)) != len(ids):
            raise InputError(f"tag_ids must be distinct, got {ids}")
        self.tag_ids = tuple(int(i) for i in ids)
        self.settings = AprilTagTrackerSettings() if settings is None else settings
        self.reset()

    @property
    def n_features(self) -> int:
        """M: 2 per tag (centres) or 8 per tag (corners)."""
        return len(self.tag_ids) * (2 if self.settings.points == "centres" else 8)

    def reset(self) -> None:
        """Forget all tracks (the next frame is detected afresh)."""
        n = len(self.tag_ids)
        self.corners_ = np.full((n, 4, 2), np.nan)
        self._last_centre = np.full((n, 2), np.nan)
        self._prev: NDArray[np.uint8] | None = None
        self.detected_ = False
        self.n_frames_ = 0

    def _flow(self, grey: NDArray[np.uint8]) -> Array:
        """The last corners carried into ``grey`` by optical flow (n, 4, 2), NaN where lost."""
        out = np.full_like(self.corners_, np.nan)
        known = np.isfinite(self.corners_).all(axis=2)
        if self._prev is None or not known.any():
            return out
        st = self.settings
        p0 = self.corners_[known].astype(np.float32).reshape(-1, 1, 2)
        win = (st.lk_window, st.lk_window)
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        p1, ok1, _ = cv2.calcOpticalFlowPyrLK(self._prev, grey, p0, None, winSize=win,
                                              maxLevel=st.lk_levels, criteria=crit)
        back, ok2, _ = cv2.calcOpticalFlowPyrLK(grey, self._prev, p1, None, winSize=win,
                                                maxLevel=st.lk_levels, criteria=crit)
        fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
        good = ok1.ravel().astype(bool) & ok2.ravel().astype(bool) & (fb <= st.fb_max_px)
        moved = p1.reshape(-1, 2).astype(float)
        moved[~good] = np.nan
        out[known] = moved
        return out

    def _associate(self, grey: NDArray[np.uint8], predicted: Array) -> Array:
        """Corners (n, 4, 2): each tag's gated detection, else its predicted corners."""
        found = detect_tag_list(grey, detector=self.settings.detector)
        out = predicted.copy()
        for k, tag_id in enumerate(self.tag_ids):
            cands = [d.corners for d in found if d.tag_id == tag_id]
            if not cands:
                continue
            centres = np.array([c.mean(axis=0) for c in cands])
            gate = self.settings.gate_px
            if np.isfinite(predicted[k]).all(axis=1).sum() >= 3:
                # tracked (the flow carried three or four corners): only a detection inside the
                # gate may replace them. With one or two corners left the tag is not tracked any
                # more (they may have slid off it): it is found again as a lost one is.
                dist = np.linalg.norm(centres - np.nanmean(predicted[k], axis=0), axis=1)
                if dist.min() <= gate:
                    out[k] = cands[int(np.argmin(dist))]
            elif len(cands) == 1:
                # lost: the code alone identifies the tag again, wherever it reappears
                out[k] = cands[0]
            elif np.isfinite(self._last_centre[k]).all():
                dist = np.linalg.norm(centres - self._last_centre[k], axis=1)
                if dist.min() <= gate:
                    out[k] = cands[int(np.argmin(dist))]
            # several look-alikes and no track to tell them apart: no reading
        return out

    def track(self, image: Any) -> Array:
        """The features s (M,) of the next frame, NaN for what is not seen.

        Parameters
        ----------
        image : ndarray (H, W, 3) BGR or (H, W) grey, uint8

        Returns
        -------
        ndarray (M,)
        """
        grey = as_grey(image)
        if self._prev is not None and self._prev.shape != grey.shape:
            raise InputError(
                f"image must keep the size of the previous frame {self._prev.shape[::-1]}, got "
                f"{grey.shape[::-1]}; call reset() for a new camera"
            )
        predicted = self._flow(grey)
        lost = ~np.isfinite(predicted).all(axis=(1, 2))
        self.detected_ = self.n_frames_ % self.settings.detect_every == 0 or bool(lost.any())
        corners = self._associate(grey, predicted) if self.detected_ else predicted
        h, w = grey.shape
        with np.errstate(invalid="ignore"):
            outside = ((corners[..., 0] < -0.5) | (corners[..., 0] > w - 0.5)
                       | (corners[..., 1] < -0.5) | (corners[..., 1] > h - 0.5))
        corners[outside] = np.nan
        self.corners_ = corners
        seen = np.asarray(np.isfinite(corners).all(axis=2), bool).any(axis=1)
        self._last_centre[seen] = np.nanmean(corners[seen], axis=1)
        self._prev = grey
        self.n_frames_ += 1
        if self.settings.points == "corners":
            return corners.reshape(-1).copy()
        return np.concatenate([quad_centre(c) for c in corners])
