"""AprilTag detection: the outer corners of each decoded tag, in OpenCV's pixel convention.

Two detectors, the first available is used:

- pupil-apriltags (the AprilTag 3 C library), ``quad_decimate=2``, ``refine_edges=1``: ~5 ms
  per 640 x 480 frame. It puts pixel centres at (j + 0.5, i + 0.5), so 0.5 px is subtracted to
  give OpenCV's convention (pixel (row i, column j) centred at (u, v) = (j, i)), and its corners
  are reordered to OpenCV's (top-left, top-right, bottom-right, bottom-left of the tag).
- OpenCV's ``cv2.aruco.ArucoDetector`` with ``DICT_APRILTAG_36h11`` and sub-pixel corner
  refinement: slower and about three times less precise.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import check_choice
from uvsopt.vision.images import as_grey

__all__ = ["TagDetection", "DETECTORS", "detect_tag_list", "detect_tags", "default_detector"]

Array = NDArray[np.float64]

#: Detector names; "auto" is pupil-apriltags when installed, else OpenCV's aruco module.
DETECTORS = ("auto", "pupil", "aruco")
_FAMILIES = ("tag36h11",)
# pupil-apriltags lists corners counter-clockwise from the tag's bottom-left in its own frame;
# as seen in the image (y down) that is top-right, top-left, bottom-left, bottom-right.
_PUPIL_TO_OPENCV = [1, 0, 3, 2]


@dataclass(frozen=True)
class TagDetection:
    """One decoded tag: its code and outer corners (4, 2), OpenCV order and convention."""

    tag_id: int
    corners: Array
    decision_margin: float = np.nan


@functools.cache
def _pupil(family: str) -> Any:
    from pupil_apriltags import Detector

    return Detector(families=family, nthreads=1, quad_decimate=2.0, refine_edges=1)


@functools.cache
def _aruco(family: str) -> Any:
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(dictionary, params)


@functools.cache
def default_detector() -> str:
    """The detector "auto" resolves to: "pupil" when pupil-apriltags imports, else "aruco"."""
    try:
        import pupil_apriltags  # noqa: F401
    except ImportError:
        return "aruco"
    return "pupil"


def detect_tag_list(
    image: Any, family: str = "tag36h11", detector: str = "auto"
) -> list[TagDetection]:
    """Every decoded tag of an image, a repeated code listed as often as it is seen.

    Parameters
    ----------
    image : ndarray (H, W, 3) BGR or (H, W) grey, uint8
    family : str
        Tag family; "tag36h11".
    detector : str
        "auto", "pupil" or "aruco".

    Returns
    -------
    list of TagDetection
    """
    check_choice(family, "family", _FAMILIES)
    check_choice(detector, "detector", DETECTORS)
    grey = as_grey(image)
    if detector == "auto":
        detector = default_detector()
    if detector == "pupil":
        return [
            TagDetection(int(d.tag_id), np.asarray(d.corners, float)[_PUPIL_TO_OPENCV] - 0.5,
                         float(d.decision_margin))
            for d in _pupil(family).detect(grey)
        ]
    corners, ids, _ = _aruco(family).detectMarkers(grey)
    if ids is None:
        return []
    return [
        TagDetection(int(i), np.asarray(c, float).reshape(4, 2))
        for c, i in zip(corners, ids.ravel(), strict=True)
    ]


def detect_tags(
    image: Any, family: str = "tag36h11", detector: str = "auto"
) -> dict[int, Array]:
    """The outer corners of each decoded tag, by code.

    Parameters
    ----------
    image : ndarray (H, W, 3) BGR or (H, W) grey, uint8
    family : str
        Tag family; "tag36h11".
    detector : str
        "auto" (pupil-apriltags if installed), "pupil" or "aruco".

    Returns
    -------
    dict of int to ndarray (4, 2)
        Corners (u, v) top-left, top-right, bottom-right, bottom-left of the tag as printed, with
        pixel (row i, column j) centred at (j, i). A code seen twice keeps its first detection
        (:func:`detect_tag_list` lists all).

    Examples
    --------
    >>> import numpy as np
    >>> detect_tags(np.zeros((48, 64), np.uint8))
    {}
    """
    found: dict[int, Array] = {}
    for d in detect_tag_list(image, family, detector):
        found.setdefault(d.tag_id, d.corners)
    return found
