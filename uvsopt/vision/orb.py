"""ORB point triplets across three images: features, ratio-test matches, triplets by chaining
(the decision side's perception for the three-view servo: images in, pixels out)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

__all__ = ["orb_triplets"]


def orb_triplets(images: list[Any], n_features: int, ratio: float) -> dict[str, Any]:
    """ORB keypoints in three images, matched 1-2 and 2-3 (ratio test), chained to triplets.

    Returns the triplets' pixels ``x1, x2, x3`` (n, 2) and the keypoint counts.
    """
    orb = cv2.ORB_create(nfeatures=n_features)  # type: ignore[attr-defined]
    found = [orb.detectAndCompute(cv2.cvtColor(im, cv2.COLOR_BGR2GRAY), None) for im in images]
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

    def match(a: int, b: int) -> dict[int, int]:
        da, db = found[a][1], found[b][1]
        if da is None or db is None or len(db) < 2:
            return {}
        out = {}
        for pair in matcher.knnMatch(da, db, k=2):
            if len(pair) == 2 and pair[0].distance < ratio * pair[1].distance:
                out[pair[0].queryIdx] = pair[0].trainIdx
        return out

    m12, m23 = match(0, 1), match(1, 2)
    chain = [(i, j, m23[j]) for i, j in m12.items() if j in m23]
    pts = [np.array([kp.pt for kp in f[0]]).reshape(-1, 2) for f in found]
    idx = np.array(chain, int).reshape(-1, 3)
    return {
        "x1": pts[0][idx[:, 0]], "x2": pts[1][idx[:, 1]], "x3": pts[2][idx[:, 2]],
        "keypoints": [len(f[0]) for f in found], "matches_12": len(m12),
        "matches_23": len(m23),
    }
