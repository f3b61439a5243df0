"""Tests of the simulated camera image and the blob tracker (uvsopt.sim.render)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uvsopt.errors import InputError, InputTypeError, UvsoptError
from uvsopt.sim.render import (
    BlobTracker,
    BlobTrackerSettings,
    RenderStyle,
    detect_blobs,
    make_texture,
    render_image,
    render_textured,
)

BG = np.array(RenderStyle().background)
TARGET = np.array(RenderStyle().target_colour)
OBST = np.array(RenderStyle().obstacle_colour)
SIMILAR = (10, 205, 240)  # every channel within the tracker's default tolerance (40) of TARGET
NO_DOTS = np.zeros((0, 2))


def square(cx: float, cy: float, half: float) -> np.ndarray:
    return np.array(
        [[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half],
         [cx - half, cy + half]]
    )


def coverage(img: np.ndarray, colour: np.ndarray) -> np.ndarray:
    """Per-pixel fraction of ``colour`` over the background, read from the green channel."""
    return (img[..., 1].astype(float) - BG[1]) / (colour[1] - BG[1])


# --------------------------------------------------------------------------- rendering


def test_empty_image_is_background_with_width_height_order():
    img = render_image(NO_DOTS, [], (64, 48))
    assert img.shape == (48, 64, 3)
    assert img.dtype == np.uint8
    assert (img == BG).all()


def test_hard_edged_dot_covers_the_gauss_circle_count():
    # pixel centres (j, i) with (j - 50)^2 + (i - 30)^2 <= 36: Gauss's circle problem gives 113
    img = render_image([[50.0, 30.0]], [], (100, 60), style=RenderStyle(antialias=False))
    assert (img == TARGET).all(axis=2).sum() == 113
    assert (img[30, 50] == TARGET).all()
    assert (img[30, 57] == BG).all()


def test_antialiased_dot_area_is_pi_r_squared():
    img = render_image([[50.3, 30.6]], [], (100, 60))
    # edges move out by at most 1/8 px (documented fill rule): area within 2 pi r / 8 of pi r^2
    assert abs(coverage(img, TARGET).sum() - np.pi * 36) < 2 * np.pi * 6 / 8


def test_nan_rows_and_invisible_dots_are_not_drawn():
    dots = np.array([[20.0, 20.0], [np.nan, np.nan], [60.0, 20.0]])
    img = render_image(dots, [], (80, 40), target_visible=np.array([True, True, False]))
    assert (img[20, 20] == TARGET).all()
    assert (img[20, 60] == BG).all()


def test_pixel_aligned_square_fills_exactly_its_pixels():
    img = render_image(NO_DOTS, [square(14.5, 14.5, 5.0)], (30, 30))  # pixels 10..19
    inside = (img == OBST).all(axis=2)
    assert inside[10:20, 10:20].all()
    assert inside.sum() == 100
    assert (img[:, :9] == BG).all() and (img[:, 21:] == BG).all()
    a = coverage(img, OBST)
    assert abs(a.sum() - 100.0) < 40 / 8  # perimeter / 8: the documented fill-rule bound


def test_obstacle_is_drawn_over_the_target():
    img = render_image([[30.0, 30.0]], [square(30.0, 30.0, 10.0)], (60, 60))
    assert (img[30, 30] == OBST).all()
    assert not (img == TARGET).all(axis=2).any()


def test_two_vertex_obstacle_is_a_bar_of_the_style_width():
    img = render_image(NO_DOTS, [[[20.0, 50.0], [120.0, 50.0]]], (140, 100))
    assert (img[48:53, 70] == OBST).all()  # |dy| <= 2 < 2.5
    assert (img[45, 70] == BG).all() and (img[55, 70] == BG).all()
    # a slanted bar: on its mid-line it is solid, 4 px off it (> 2.5 + 1 px rim) background
    img = render_image(NO_DOTS, [[[20.0, 20.0], [80.0, 80.0]]], (100, 100))
    assert (img[50, 50] == OBST).all()
    off = np.array([50.0, 50.0]) + 4.0 * np.array([1.0, -1.0]) / np.sqrt(2)
    assert (img[int(round(off[1])), int(round(off[0]))] == BG).all()


def test_far_off_vertices_are_clipped_not_overflowed():
    # a half-plane u < 50.3 given by vertices a billion pixels away
    big = [[-1e9, -1e9], [50.3, -1e9], [50.3, 1e9], [-1e9, 1e9]]
    img = render_image(NO_DOTS, [big], (100, 20))
    assert (img[:, :50] == OBST).all()
    assert (img[:, 52:] == BG).all()
    assert 0.7 < coverage(img, OBST)[10, 50] < 0.9  # pixel 50 spans [49.5, 50.5]: 0.8 covered


def test_depth_order_puts_the_nearer_obstacle_on_top():
    red, green = (0, 0, 255), (0, 255, 0)
    obstacles = [square(20.0, 20.0, 10.0), square(30.0, 20.0, 10.0)]
    img = render_image(NO_DOTS, obstacles, (60, 40), obstacle_colours=[red, green])
    assert tuple(img[20, 25]) == green
    img = render_image(
        NO_DOTS, obstacles, (60, 40), obstacle_colours=[red, green], depth_order=[1, 0]
    )
    assert tuple(img[20, 25]) == red
    assert (render_image(NO_DOTS, [], (8, 8), depth_order=[]) == BG).all()


# --------------------------------------------------------------------------- textured target


def quadrant_texture() -> np.ndarray:
    tex = np.zeros((64, 64, 3), np.uint8)
    tex[:32, :32] = (255, 0, 0)
    tex[:32, 32:] = (0, 255, 0)
    tex[32:, :32] = (0, 0, 255)
    tex[32:, 32:] = (255, 255, 255)
    return tex


def test_texture_on_an_axis_aligned_quad_is_copied_pixel_for_pixel():
    tex = quadrant_texture()
    corners = [[99.5, 49.5], [163.5, 49.5], [163.5, 113.5], [99.5, 113.5]]
    img = render_textured(corners, (200, 150), texture=tex)
    assert np.abs(img[50:114, 100:164].astype(int) - tex).max() <= 1
    assert (img[:48] == BG).all() and (img[:, 166:] == BG).all()


def test_texture_on_a_parallelogram_follows_the_affine_map():
    tex = quadrant_texture()
    o, ex, ey = np.array([60.0, 40.0]), np.array([80.0, 20.0]), np.array([-10.0, 70.0])
    corners = np.array([o, o + ex, o + ex + ey, o + ey])
    img = render_textured(corners, (200, 150), texture=tex)
    # quadrant centres sit at a quarter and three quarters along each edge direction
    for (fx, fy), colour in [((0.25, 0.25), (255, 0, 0)), ((0.75, 0.25), (0, 255, 0)),
                             ((0.25, 0.75), (0, 0, 255)), ((0.75, 0.75), (255, 255, 255))]:
        u, v = o + fx * ex + fy * ey
        assert tuple(img[int(round(v)), int(round(u))]) == colour


def test_default_texture_is_seeded_and_has_orb_features():
    assert (make_texture(rng=3) == make_texture(rng=3)).all()
    assert not (make_texture(rng=3) == make_texture(rng=4)).all()
    corners = [[150.0, 100.0], [470.0, 120.0], [450.0, 380.0], [170.0, 360.0]]
    img = render_textured(corners, (640, 480), rng=0)
    keypoints = cv2.ORB_create(nfeatures=500).detect(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    assert len(keypoints) >= 100


def test_edge_on_target_shows_only_background():
    img = render_textured([[10.0, 10.0], [50.0, 10.0], [50.0, 10.0], [10.0, 10.0]], (60, 30))
    assert (img == BG).all()


# --------------------------------------------------------------------------- tracking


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
        (lambda: render_image(np.zeros((3, 3)), [], (64, 48)), InputError, "target_px"),
        (lambda: render_image(NO_DOTS, [[[1.0, 2.0]]], (64, 48)), InputError, r"obstacles_px\[0\]"),
        (lambda: render_image(NO_DOTS, [[[0, 0], [np.nan, 1], [2, 2]]], (64, 48)), InputError,
         r"obstacles_px\[0\] must be finite"),
        (lambda: render_image(NO_DOTS, square(1, 1, 1), (64, 48)), InputError, "list of"),
        (lambda: render_image(NO_DOTS, [], (64,)), InputTypeError, "image_size"),
        (lambda: render_image(NO_DOTS, [], (0, 48)), InputError, "image_size"),
        (lambda: render_image([[1.0, 1.0]], [], (64, 48), target_visible=[1]), InputError,
         "target_visible"),
        (lambda: render_image(NO_DOTS, [square(5, 5, 2)], (64, 48), depth_order=[1]),
         InputError, "depth_order"),
        (lambda: render_image(NO_DOTS, [square(5, 5, 2)], (64, 48), obstacle_colours=[]),
         InputError, "obstacle_colours"),
        (lambda: RenderStyle(target_colour=(0, 0, 300)), InputError, "target_colour"),
        (lambda: RenderStyle(dot_radius_px=0.0), InputError, "dot_radius_px"),
        (lambda: render_textured(np.zeros((3, 2)), (64, 48)), InputError, "corners_px"),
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
