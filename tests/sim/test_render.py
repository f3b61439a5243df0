"""Tests of the simulated camera image (uvsopt.sim.render)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from uvsopt.errors import InputError, InputTypeError
from uvsopt.sim.render import (
    RenderStyle,
    make_texture,
    render_image,
    render_textured,
)

BG = np.array(RenderStyle().background)
TARGET = np.array(RenderStyle().target_colour)
OBST = np.array(RenderStyle().obstacle_colour)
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
    ],
)
def test_bad_input_names_the_argument(call, error, match):
    with pytest.raises(error, match=match):
        call()



def test_blob_tracker_moved_to_vision_with_a_deprecated_alias():
    import uvsopt.sim.render as render
    from uvsopt.vision import BlobTracker

    with pytest.warns(DeprecationWarning, match="uvsopt.vision"):
        assert render.BlobTracker is BlobTracker
    with pytest.raises(AttributeError, match="no_such_name"):
        render.no_such_name  # noqa: B018
