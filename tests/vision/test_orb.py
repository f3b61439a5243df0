"""ORB keypoints and matches: a known image motion recovered, cross-check and ratio test."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.sim.render import make_texture
from uvsopt.vision.orb import OrbKeypoints, detect_orb, match_orb


def test_matches_follow_a_known_homography():
    tex = make_texture((640, 480), rng=np.random.default_rng(3))
    H = np.array([[0.95, 0.08, 20.0], [-0.06, 1.02, 10.0], [1e-5, 2e-5, 1.0]])
    warped = cv2.warpPerspective(tex, H, (640, 480))
    a, b = detect_orb(tex, 1500), detect_orb(warped, 1500)
    assert len(a) > 500 and len(b) > 500
    pairs = match_orb(a, b)
    assert len(pairs) > 200
    pa = np.column_stack([a.pts[pairs[:, 0]], np.ones(len(pairs))]) @ H.T
    err = np.linalg.norm(pa[:, :2] / pa[:, 2:] - b.pts[pairs[:, 1]], axis=1)
    assert np.mean(err < 3.0) > 0.9
    # cross-checked: each keypoint of b is matched at most once
    assert len(np.unique(pairs[:, 1])) == len(pairs)
    loose = match_orb(a, b, cross_check=False)
    assert len(loose) >= len(pairs)
    strict = match_orb(a, b, ratio=0.5)
    assert len(strict) < len(pairs)


def test_no_keypoints_in_a_blank_image():
    kp = detect_orb(np.zeros((120, 160), np.uint8))
    assert isinstance(kp, OrbKeypoints) and len(kp) == 0
    assert len(match_orb(kp, kp)) == 0


def test_bad_input():
    kp = detect_orb(np.zeros((120, 160), np.uint8))
    with pytest.raises(InputError, match="ratio"):
        match_orb(kp, kp, ratio=0.0)
    with pytest.raises(InputError, match="OrbKeypoints"):
        match_orb(kp, "x")  # type: ignore[arg-type]
