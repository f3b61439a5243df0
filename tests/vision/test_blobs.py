"""Tests of the colour-blob tracker (uvsopt.vision.blobs) on images drawn by uvsopt.sim.render."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uvsopt.errors import InputError, InputTypeError, UvsoptError
from uvsopt.sim.render import (
    RenderStyle,
    render_image,
)
from uvsopt.vision.blobs import BlobTracker, BlobTrackerSettings, detect_blobs

# Every channel within the tracker's default tolerance (40) of the target's colour.
SIMILAR = (10, 205, 240)
NO_DOTS = np.zeros((0, 2))


def square(cx: float, cy: float, half: float) -> np.ndarray:
    return np.array(
        [[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half],
         [cx - half, cy + half]]
    )







@settings(max_examples=25, deadline=None)
@given(offsets=st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1)), min_size=4, max_size=4))
def test_rendered_dots_are_recovered_to_a_fifth_of_a_pixel(offsets):
    true = np.array([[40.0, 30.0], [120.0, 30.0], [40.0, 90.0], [120.0, 90.0]]) + offsets
    img = render_image(true, [], (160, 120))
    tracker = BlobTracker(4)
    tracker.reset(np.round(true).ravel())  # clicked to the nearest pixel
    s = tracker.track(img).reshape(-1, 2)
    assert np.linalg.norm(s - true, axis=1).max() < 0.2


def test_coverage_weighted_centre_beats_the_binary_mask():
    # the binary mask's centroid is off by up to ~0.2 px for a 6 px dot; weighting the
    # anti-aliased rim by its coverage is what makes the tracker sub-pixel
    rng = np.random.default_rng(11)
    errors = []
    for _ in range(200):
        c = rng.uniform(20.0, 40.0, 2)
        errors.append(np.linalg.norm(detect_blobs(render_image([c], [], (60, 60)))[0] - c))
    assert max(errors) < 0.1


def test_hard_edged_dots_are_recovered_to_the_quantisation_bound():
    rng = np.random.default_rng(5)
    style = RenderStyle(antialias=False)
    for _ in range(20):
        c = rng.uniform(20.0, 40.0, 2)
        centre = detect_blobs(render_image([c], [], (60, 60), style=style))
        assert np.linalg.norm(centre[0] - c) < 0.5


def test_hidden_dot_reads_nan_and_the_others_stay_accurate():
    true = np.array([[30.0, 30.0], [90.3, 30.7]])
    img = render_image(true, [square(30.0, 30.0, 12.0)], (120, 60))
    tracker = BlobTracker(2)
    tracker.reset(true.ravel())
    s = tracker.track(img)
    assert np.isnan(s[:2]).all()
    assert np.linalg.norm(s[2:] - true[1]) < 0.2


def test_similar_coloured_obstacle_over_a_dot_is_locked_onto():
    dot, obstacle = np.array([[60.0, 60.0]]), [square(64.0, 60.0, 12.0)]  # covers the dot
    tracker = BlobTracker(1)
    tracker.reset(dot.ravel())
    s = tracker.track(render_image(dot, obstacle, (120, 120), obstacle_colours=[SIMILAR]))
    # the reading is the obstacle's centre: an offset outlier of 4 px, not a lost point
    assert np.linalg.norm(s - [64.0, 60.0]) < 0.2
    tracker.reset(dot.ravel())
    s = tracker.track(render_image(dot, obstacle, (120, 120)))
    assert np.isnan(s).all()


def test_similar_coloured_obstacle_touching_a_dot_drags_its_centre():
    c = np.array([60.37, 60.21])
    obstacle = [np.array([[4.0, -20.0], [30.0, -20.0], [30.0, 20.0], [4.0, 20.0]]) + c]
    tracker = BlobTracker(1)
    tracker.reset(c)
    s = tracker.track(render_image([c], obstacle, (120, 120), obstacle_colours=[SIMILAR]))
    assert s[0] - c[0] > 3.0  # merged with the obstacle's blob: offset towards it
    # a dissimilar obstacle only hides the segment beyond the chord at d = 4 px from the centre:
    # the visible part's centroid moves by -A x / (pi r^2 - A) (segment area A, centroid x)
    r, d = 6.0, 4.0
    A = r * r * np.arccos(d / r) - d * np.sqrt(r * r - d * d)
    x = 2.0 / 3.0 * (r * r - d * d) ** 1.5 / A
    tracker.reset(c)
    s = tracker.track(render_image([c], obstacle, (120, 120)))
    # tolerance: the dot/obstacle rim pixels (half a pixel column) are not attributed
    assert abs((s[0] - c[0]) - (-A * x / (np.pi * r * r - A))) < 0.35
    assert abs(s[1] - c[1]) < 0.1


def test_jump_beyond_the_gate_is_lost_and_reacquired_near_where_it_was_lost():
    tracker = BlobTracker(1, BlobTrackerSettings(max_jump_px=40.0))
    tracker.reset([50.0, 50.0])
    assert np.isfinite(tracker.track(render_image([[89.0, 50.0]], [], (200, 100)))).all()
    assert np.isnan(tracker.track(render_image([[130.0, 50.0]], [], (200, 100)))).all()
    s = tracker.track(render_image([[100.0, 60.0]], [], (200, 100)))
    assert np.linalg.norm(s - [100.0, 60.0]) < 0.2  # within 40 px of (89, 50), last seen


def test_two_points_crossing_in_one_frame_swap():
    tracker = BlobTracker(2)
    tracker.reset([100.0, 100.0, 100.0, 140.0])
    # each moves 28 px towards and past the other: the swapped pairing costs 12 + 12 px, the true
    # one 28 + 28 px, so the minimum-distance association swaps them
    s = tracker.track(render_image([[100.0, 128.0], [100.0, 112.0]], [], (200, 200)))
    assert np.allclose(s, [100.0, 112.0, 100.0, 128.0], atol=0.2)


def test_assignment_prefers_tracking_more_points():
    # point 0 could take either blob; the blob near point 1 must go to point 1
    tracker = BlobTracker(2, BlobTrackerSettings(max_jump_px=30.0))
    tracker.reset([50.0, 50.0, 90.0, 50.0])
    s = tracker.track(render_image([[75.0, 50.0], [30.0, 50.0]], [], (120, 100)))
    assert np.allclose(s, [30.0, 50.0, 75.0, 50.0], atol=0.2)


def test_blobs_outside_the_area_range_are_ignored():
    img = render_image(
        NO_DOTS, [square(20.0, 20.0, 1.0), square(60.0, 20.0, 6.0)], (120, 40),
        obstacle_colours=[SIMILAR, SIMILAR],
    )
    found = detect_blobs(img, BlobTrackerSettings(min_area_px=10.0, max_area_px=100.0))
    assert len(found) == 0  # 4 px^2 and 144 px^2
    found = detect_blobs(img, BlobTrackerSettings(min_area_px=1.0, max_area_px=1000.0))
    assert len(found) == 2


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (lambda: BlobTrackerSettings(colour_tolerance=-1), InputError, "colour_tolerance"),
        (lambda: BlobTrackerSettings(min_area_px=50.0, max_area_px=10.0), InputError,
         "max_area_px"),
        (lambda: BlobTracker(0), InputError, "n_points"),
        (lambda: BlobTracker(2).reset([1.0, 2.0, 3.0]), InputError, r"s_init must have shape"),
        (lambda: BlobTracker(1).reset([np.nan, 2.0]), InputError, "s_init"),
        (lambda: detect_blobs(np.zeros((10, 10), np.uint8)), InputError, "image"),
        (lambda: detect_blobs(np.zeros((10, 10, 3))), InputTypeError, "uint8"),
    ],
)
def test_bad_input_names_the_argument(call, error, match):
    with pytest.raises(error, match=match):
        call()


def test_track_before_reset_says_what_to_do():
    with pytest.raises(UvsoptError, match="reset"):
        BlobTracker(1).track(np.zeros((10, 10, 3), np.uint8))

