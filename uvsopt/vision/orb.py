"""ORB features and their matches: keypoints, ratio-test and cross-checked matches, triplets
(the decision side's perception for the three-view servo: images in, pixels out)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import check_positive
from uvsopt.errors import InputError
from uvsopt.vision.images import as_grey

__all__ = ["OrbKeypoints", "detect_orb", "match_orb", "orb_triplets"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class OrbKeypoints:
    """ORB keypoints of one image.

    Attributes
    ----------
    pts : ndarray, shape (n, 2)
        Keypoint pixels (u, v), OpenCV's convention (pixel (row i, column j) centred at (j, i)).
    descriptors : ndarray, shape (n, 32) uint8
        Their binary descriptors (256 bits).
    octave : ndarray, shape (n,) int
        Pyramid level each keypoint was found at (0: full resolution).
    """

    pts: Array
    descriptors: NDArray[np.uint8]
    octave: NDArray[np.int_]

    def __len__(self) -> int:
        return len(self.pts)

    def subset(self, idx: Any) -> OrbKeypoints:
        """The keypoints ``idx`` (an index array or boolean mask)."""
        return OrbKeypoints(self.pts[idx], self.descriptors[idx], self.octave[idx])


def detect_orb(image: Any, n_features: int = 2000, *, fast_threshold: int = 20) -> OrbKeypoints:
    """ORB keypoints and descriptors of a BGR or grey uint8 image.

    Parameters
    ----------
    image : ndarray (H, W[, 3]) uint8
    n_features : int
        Most keypoints kept (ORB's own limit).
    fast_threshold : int
        The FAST detector's intensity threshold.

    Returns
    -------
    OrbKeypoints
        Possibly empty.
    """
    check_positive(n_features, "n_features")
    grey = as_grey(image)
    orb = cv2.ORB_create(nfeatures=int(n_features), fastThreshold=int(fast_threshold))  # type: ignore[attr-defined]
    kps, desc = orb.detectAndCompute(grey, None)
    if desc is None or not kps:
        return OrbKeypoints(np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros(0, int))
    return OrbKeypoints(
        np.array([kp.pt for kp in kps], float).reshape(-1, 2),
        np.asarray(desc, np.uint8),
        np.array([kp.octave for kp in kps], int),
    )


def _knn(da: NDArray[np.uint8], db: NDArray[np.uint8], ratio: float) -> dict[int, int]:
    """Query a -> train b: the nearest neighbour when it passes Lowe's ratio test."""
    if len(da) == 0 or len(db) == 0:
        return {}
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    out: dict[int, int] = {}
    if len(db) == 1:
        for m in matcher.match(da, db):
            out[m.queryIdx] = m.trainIdx
        return out
    for pair in matcher.knnMatch(da, db, k=2):
        if len(pair) == 2 and pair[0].distance < ratio * pair[1].distance:
            out[pair[0].queryIdx] = pair[0].trainIdx
    return out


def match_orb(
    a: OrbKeypoints, b: OrbKeypoints, *, ratio: float = 0.8, cross_check: bool = True
) -> NDArray[np.int_]:
    """Matches between two keypoint sets by Hamming distance.

    A match (i, j) has b's keypoint j as the nearest neighbour of a's keypoint i passing the
    ratio test (nearest distance below ``ratio`` times the second nearest); with
    ``cross_check`` i must also be j's nearest neighbour in a (the ratio test is applied one
    way only: a keypoint of a repeated texture may have two near twins in a large set).

    Returns
    -------
    ndarray, shape (n, 2) int
        Index pairs (i in a, j in b), sorted by i.

    Examples
    --------
    >>> import numpy as np
    >>> from uvsopt.vision.orb import detect_orb, match_orb
    >>> rng = np.random.default_rng(0)
    >>> img = (rng.random((240, 320)) * 255).astype(np.uint8)
    >>> img = np.ascontiguousarray(np.kron(img[::4, ::4], np.ones((4, 4), np.uint8)))
    >>> kp = detect_orb(img, 500)
    >>> pairs = match_orb(kp, kp)
    >>> bool(np.all(pairs[:, 0] == pairs[:, 1]))
    True
    """
    if not (isinstance(a, OrbKeypoints) and isinstance(b, OrbKeypoints)):
        raise InputError(
            f"a and b must be OrbKeypoints (from detect_orb), got {type(a).__name__} and "
            f"{type(b).__name__}"
        )
    if not 0.0 < ratio <= 1.0:
        raise InputError(f"ratio must be in (0, 1], got {ratio!r}")
    ab = _knn(a.descriptors, b.descriptors, ratio)
    if cross_check and ab:
        matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        js = np.array(sorted(set(ab.values())), int)
        back = {int(js[m.queryIdx]): m.trainIdx
                for m in matcher.match(b.descriptors[js], a.descriptors)}
        ab = {i: j for i, j in ab.items() if back.get(j) == i}
    pairs = np.array(sorted(ab.items()), int).reshape(-1, 2)
    return pairs


def orb_triplets(images: list[Any], n_features: int, ratio: float) -> dict[str, Any]:
    """ORB keypoints in three images, matched 1-2 and 2-3 (ratio test), chained to triplets.

    Returns the triplets' pixels ``x1, x2, x3`` (n, 2) and the keypoint counts.
    """
    found = [detect_orb(im, n_features) for im in images]
    m12 = dict(map(tuple, match_orb(found[0], found[1], ratio=ratio, cross_check=False)))
    m23 = dict(map(tuple, match_orb(found[1], found[2], ratio=ratio, cross_check=False)))
    chain = [(i, j, m23[j]) for i, j in m12.items() if j in m23]
    idx = np.array(chain, int).reshape(-1, 3)
    return {
        "x1": found[0].pts[idx[:, 0]], "x2": found[1].pts[idx[:, 1]],
        "x3": found[2].pts[idx[:, 2]],
        "keypoints": [len(f) for f in found], "matches_12": len(m12),
        "matches_23": len(m23),
    }
