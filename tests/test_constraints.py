"""Tests of uvsopt.constraints: known answers, finite differences and independent references."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from matplotlib.path import Path

from uvsopt.constraints import (
    Margins,
    fov_margins,
    joint_margins,
    occlusion_margins,
    polygon_signed_distance,
    violations,
)
from uvsopt.errors import InputError, InputTypeError

SQUARE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
TRIANGLE = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
# A "U": the notch 4 < u < 6, 2 < v <= 10 is outside.
U_SHAPE = np.array(
    [[0, 0], [10, 0], [10, 10], [6, 10], [6, 2], [4, 2], [4, 10], [0, 10]], dtype=float
)


# ----------------------------------------------------------------------------- field of view


def test_fov_point_on_the_border_has_margin_zero() -> None:
    res = fov_margins([0.0, 100.0, 640.0, 480.0], (640, 480))
    # point 0: left, right, top, bottom; point 1 likewise
    np.testing.assert_array_equal(res.values, [0, 640, 100, 380, 640, 0, 480, 0])
    assert res.names[:4] == ("fov:p0:left", "fov:p0:right", "fov:p0:top", "fov:p0:bottom")
    assert len(res.names) == 8


def test_fov_gradient_is_the_signed_selection_matrix() -> None:
    res = fov_margins([5.0, 7.0], (100, 50))
    np.testing.assert_array_equal(res.grad, [[1, 0], [-1, 0], [0, 1], [0, -1]])
    assert res.grad_obstacle is None


def test_fov_untracked_point_gives_nan_margins_only_for_it() -> None:
    res = fov_margins([np.nan, np.nan, 20.0, 30.0], (100, 50))
    assert np.isnan(res.values[:4]).all()
    np.testing.assert_array_equal(res.values[4:], [20, 80, 30, 20])
    assert np.isfinite(res.grad).all()


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-100, 800), min_size=2, max_size=10).filter(lambda x: len(x) % 2 == 0),
    st.lists(st.floats(-50, 50), min_size=10, max_size=10),
)
def test_fov_margins_are_exactly_linear_in_s(s: list[float], ds: list[float]) -> None:
    s = np.array(s)
    ds = np.array(ds[: s.size])
    a, b = fov_margins(s, (640, 480)), fov_margins(s + ds, (640, 480))
    np.testing.assert_allclose(b.values, a.values + a.grad @ ds, atol=1e-9)


# ------------------------------------------------------------------------- polygon distance


def test_point_inside_a_triangle_is_negative_with_distance_to_the_nearest_edge() -> None:
    # distances from (2, 3): to u = 0 is 2, to v = 0 is 3, to u + v = 10 is 5/sqrt(2)
    res = polygon_signed_distance([[2.0, 3.0]], TRIANGLE)
    assert res.d[0] == pytest.approx(-2.0)
    np.testing.assert_allclose(res.grad_points[0], [-1.0, 0.0], atol=1e-12)
    # nearest to the hypotenuse: (4, 4.5) is 1.5/sqrt(2) from it
    res = polygon_signed_distance([[4.0, 4.5]], TRIANGLE)
    assert res.d[0] == pytest.approx(-1.5 / np.sqrt(2))
    # the gradient of a signed distance is the outward normal of the nearest edge
    np.testing.assert_allclose(res.grad_points[0], [np.sqrt(0.5), np.sqrt(0.5)])


def test_outside_a_square_distance_to_nearest_edge_or_vertex() -> None:
    res = polygon_signed_distance([[15.0, 5.0], [13.0, 14.0], [5.0, -2.0]], SQUARE)
    np.testing.assert_allclose(res.d, [5.0, 5.0, 2.0])
    np.testing.assert_allclose(res.grad_points, [[1, 0], [0.6, 0.8], [0, -1]], atol=1e-12)
    # nearest to vertex (10, 10): only that vertex moves the distance
    np.testing.assert_allclose(res.grad_polygon[1, 2], [-0.6, -0.8])
    np.testing.assert_allclose(np.delete(res.grad_polygon[1], 2, axis=0), 0.0, atol=1e-12)


def test_distance_does_not_depend_on_the_polygon_orientation() -> None:
    pts = [[2.0, 3.0], [15.0, 5.0], [-1.0, -1.0], [5.0, 10.0]]
    a = polygon_signed_distance(pts, SQUARE)
    b = polygon_signed_distance(pts, SQUARE[::-1])
    np.testing.assert_allclose(a.d, b.d)
    np.testing.assert_allclose(a.grad_points, b.grad_points, atol=1e-12)


def test_point_on_the_boundary_has_zero_distance_and_the_outward_normal() -> None:
    for poly in (SQUARE, SQUARE[::-1]):
        res = polygon_signed_distance([[5.0, 0.0], [10.0, 4.0]], poly)
        np.testing.assert_allclose(res.d, 0.0)
        np.testing.assert_allclose(res.grad_points, [[0, -1], [1, 0]], atol=1e-12)


def test_non_convex_polygon_notch_is_outside() -> None:
    res = polygon_signed_distance([[5.0, 6.0], [2.0, 5.0], [5.0, 1.0]], U_SHAPE)
    # in the notch: 1 px from both notch walls; in the left arm: 2 px from u = 0 and from u = 4;
    # under the notch: 1 px from v = 0 and from v = 2
    np.testing.assert_allclose(res.d, [1.0, -2.0, -1.0])


def test_line_occupied_side_is_left_of_o1_to_o2_in_image_coordinates() -> None:
    # o1 -> o2 to the right: "left" on screen is up (v smaller), the occupied side
    res = polygon_signed_distance([[5.0, -3.0], [5.0, 2.0]], [[0.0, 0.0], [10.0, 0.0]])
    np.testing.assert_allclose(res.d, [-3.0, 2.0])
    # o1 -> o2 downwards: "left" on screen is to the right (u larger)
    res = polygon_signed_distance([[3.0, 5.0], [-4.0, 50.0]], [[0.0, 0.0], [0.0, 10.0]])
    np.testing.assert_allclose(res.d, [-3.0, 4.0])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-500, 500), min_size=6, max_size=6))
def test_line_distance_is_the_normalised_homogeneous_line(x: list[float]) -> None:
    o1, o2, p = np.array(x[0:2]), np.array(x[2:4]), np.array(x[4:6])
    assume(np.linalg.norm(o2 - o1) > 1.0)
    line = np.cross(np.r_[o1, 1.0], np.r_[o2, 1.0])  # docs/method.md section 5: l = o1 x o2
    expected = line @ np.r_[p, 1.0] / np.linalg.norm(line[:2])
    res = polygon_signed_distance(p[None], np.stack([o1, o2]))
    assert res.d[0] == pytest.approx(expected, abs=1e-8)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-500, 500), min_size=6, max_size=6))
def test_line_gradients_equal_finite_differences(x: list[float]) -> None:
    line, p = np.array(x[0:4]).reshape(2, 2), np.array(x[4:6])
    assume(np.linalg.norm(line[1] - line[0]) > 1.0)
    res = polygon_signed_distance(p[None], line)
    h = 1e-5
    for k in range(2):
        for j in range(2):
            e = np.zeros((2, 2))
            e[k, j] = h
            fd = (
                polygon_signed_distance(p[None], line + e).d[0]
                - polygon_signed_distance(p[None], line - e).d[0]
            ) / (2 * h)
            assert res.grad_polygon[0, k, j] == pytest.approx(fd, abs=1e-5)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (
            polygon_signed_distance((p + e)[None], line).d[0]
            - polygon_signed_distance((p - e)[None], line).d[0]
        ) / (2 * h)
        assert res.grad_points[0, j] == pytest.approx(fd, abs=1e-6)


def test_nan_points_and_degenerate_obstacles_give_nan() -> None:
    res = polygon_signed_distance([[np.nan, 1.0], [20.0, 5.0]], SQUARE)
    assert np.isnan(res.d[0]) and res.d[1] == pytest.approx(10.0)
    assert np.isnan(res.grad_polygon[0]).all() and np.isfinite(res.grad_polygon[1]).all()
    res = polygon_signed_distance([[1.0, 1.0]], [[0.0, 0.0], [np.nan, 0.0], [0.0, 5.0]])
    assert np.isnan(res.d).all()
    res = polygon_signed_distance([[1.0, 1.0]], [[3.0, 3.0], [3.0, 3.0]])
    assert np.isnan(res.d).all()


@st.composite
def star_polygons(draw: st.DrawFn) -> np.ndarray:
    """Simple polygons (star-shaped about their centre, convex or not), either orientation."""
    V = draw(st.integers(3, 7))
    # gaps between vertex angles with weights in [1, 1.8]: every gap < pi, so the centre is
    # inside and the polygon is simple
    weights = np.array(draw(st.lists(st.floats(1.0, 1.8), min_size=V, max_size=V)))
    angles = draw(st.floats(0, 2 * np.pi)) + 2 * np.pi * np.cumsum(weights) / weights.sum()
    radii = np.array(draw(st.lists(st.floats(20, 80), min_size=V, max_size=V)))
    centre = np.array(draw(st.lists(st.floats(100, 500), min_size=2, max_size=2)))
    poly = centre + radii[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return poly[::-1] if draw(st.booleans()) else poly


def _edge_distances(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    # Dense sampling of the boundary: an independent (approximate) reference for |d|.
    s = np.linspace(0.0, 1.0, 2001)[:, None]
    a, b = poly, np.roll(poly, -1, axis=0)
    return np.array([np.min(np.linalg.norm(ak + s * (bk - ak) - p, axis=1)) for ak, bk in zip(
        a, b, strict=True)])


@settings(max_examples=40, deadline=None)
@given(star_polygons(), st.lists(st.floats(0, 600), min_size=2, max_size=2))
def test_polygon_distance_matches_sampled_boundary_and_inside_test(
    poly: np.ndarray, point: list[float]
) -> None:
    p = np.array(point)
    res = polygon_signed_distance(p[None], poly)
    nearest = _edge_distances(p, poly).min()
    assert abs(res.d[0]) == pytest.approx(nearest, abs=0.1)  # sampling spacing <= 0.08 px
    assume(abs(res.d[0]) > 1e-3)
    assert (res.d[0] < 0) == Path(poly).contains_point(p)


@settings(max_examples=40, deadline=None)
@given(star_polygons(), st.lists(st.floats(0, 600), min_size=2, max_size=2))
def test_polygon_gradients_equal_finite_differences(poly: np.ndarray, point: list[float]) -> None:
    p = np.array(point)
    # closest point of each edge; kinks are the boundary itself and the medial axis (two
    # different boundary points equally near; a vertex shared by two edges is no kink)
    a, b = poly, np.roll(poly, -1, axis=0)
    t = np.clip(np.einsum("kj,kj->k", p - a, b - a) / np.einsum("kj,kj->k", b - a, b - a), 0, 1)
    c = a + t[:, None] * (b - a)
    dist = np.linalg.norm(c - p, axis=1)
    order = np.argsort(dist)
    assume(dist[order[0]] > 1e-2)
    near = dist - dist[order[0]] < 1e-2
    assume(np.linalg.norm(c[near] - c[order[0]], axis=1).max() < 1e-9)
    res = polygon_signed_distance(p[None], poly)
    h = 1e-6

    def d(pp: np.ndarray, pg: np.ndarray) -> float:
        return float(polygon_signed_distance(pp[None], pg).d[0])

    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (d(p + e, poly) - d(p - e, poly)) / (2 * h)
        assert res.grad_points[0, j] == pytest.approx(fd, abs=1e-5)
    for k in range(poly.shape[0]):
        for j in range(2):
            e = np.zeros_like(poly)
            e[k, j] = h
            fd = (d(p, poly + e) - d(p, poly - e)) / (2 * h)
            assert res.grad_polygon[0, k, j] == pytest.approx(fd, abs=1e-5)


@settings(max_examples=30, deadline=None)
@given(star_polygons(), st.lists(st.floats(0, 600), min_size=8, max_size=8))
def test_polygon_distance_is_translation_invariant(poly: np.ndarray, x: list[float]) -> None:
    pts = np.array(x).reshape(4, 2)
    res = polygon_signed_distance(pts, poly)
    np.testing.assert_allclose(res.grad_points + res.grad_polygon.sum(axis=1), 0.0, atol=1e-9)
    shifted = polygon_signed_distance(pts + [13.0, -7.0], poly + [13.0, -7.0])
    np.testing.assert_allclose(shifted.d, res.d, atol=1e-9)


# ---------------------------------------------------------------------- occlusion margins


def test_occlusion_margins_lay_out_the_polygon_gradients() -> None:
    s_target = np.array([15.0, 5.0, 2.0, 3.0, np.nan, np.nan])
    occ = occlusion_margins(s_target, TRIANGLE.ravel(), label="tri")
    ref = polygon_signed_distance(s_target.reshape(3, 2), TRIANGLE)
    np.testing.assert_array_equal(occ.values[:2], ref.d[:2])
    assert np.isnan(occ.values[2])
    assert occ.names == ("vov:tri:p0", "vov:tri:p1", "vov:tri:p2")
    assert occ.grad.shape == (3, 6) and occ.grad_obstacle.shape == (3, 6)
    np.testing.assert_array_equal(occ.grad[0, 0:2], ref.grad_points[0])
    np.testing.assert_array_equal(occ.grad[0, 2:], 0.0)
    np.testing.assert_array_equal(occ.grad[1, 2:4], ref.grad_points[1])
    np.testing.assert_array_equal(occ.grad_obstacle[1], ref.grad_polygon[1].ravel())


# -------------------------------------------------------------------------- joint margins


def test_joint_margins_known_values() -> None:
    res = joint_margins([0.0, 1.0], [-1.0, -2.0], [1.0, 1.5], margin=0.1)
    np.testing.assert_allclose(res.values, [0.9, 2.9, 0.9, 0.4])
    np.testing.assert_array_equal(res.grad, [[1, 0], [0, 1], [-1, 0], [0, -1]])
    assert res.names == ("jlim:q0:lower", "jlim:q1:lower", "jlim:q0:upper", "jlim:q1:upper")
    assert isinstance(res, Margins)


# ----------------------------------------------------------------------------- violations


def test_violations_thresholds_are_the_safety_distances() -> None:
    size = (640, 480)
    assert not violations([10.0, 240.0], image_size=size).fov
    v = violations([9.9, 240.0], image_size=size)
    assert v.fov and v.min_fov_margin == pytest.approx(9.9) and v.any
    tri = (100 + 10 * TRIANGLE).ravel()  # (100,100), (200,100), (100,200)
    far = violations([150.0, 90.0], [tri], size)
    assert not far.vov and far.min_vov_margin == pytest.approx(10.0)
    near = violations([150.0, 90.1], [tri], size)
    assert near.vov and not near.fov and not near.jlim
    covered = violations([120.0, 120.0], [tri], size)
    assert covered.vov and covered.min_vov_margin == pytest.approx(-20.0)


def test_violations_joint_limits_and_untracked_points() -> None:
    size = (640, 480)
    v = violations(
        [np.nan, np.nan, 300.0, 200.0], [[np.nan, 0, 1, 1, 2, 0]], size,
        q=[0.95], lower=[-1.0], upper=[1.0], joint_margin=0.1,
    )
    assert v.jlim and v.min_joint_margin == pytest.approx(-0.05)
    assert not v.fov and not v.vov
    assert v.n_untracked == 1 and v.n_untracked_obstacles == 1
    assert v.min_vov_margin == np.inf
    ok = violations([300.0, 200.0], (), size, q=[0.5], lower=[-1.0], upper=[1.0])
    assert not ok.any and ok.min_joint_margin == pytest.approx(0.5)


# ------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (lambda: fov_margins([1.0, 2.0, 3.0], (640, 480)), InputError, "even"),
        (lambda: fov_margins([1.0, 2.0], (640, -1)), InputError, "image_size"),
        (lambda: fov_margins("abc", (640, 480)), InputTypeError, "s must be"),
        (lambda: polygon_signed_distance([1.0, 2.0], SQUARE), InputError, r"points.*\(any, 2\)"),
        (lambda: polygon_signed_distance([[1.0, 2.0]], [[0.0, 0.0]]), InputError, "2 vertices"),
        (lambda: occlusion_margins([1.0, 2.0], [0.0, 0.0]), InputError, "s_obstacle"),
        (lambda: joint_margins([0.0], [1.0], [-1.0]), InputError, "lower must be < upper"),
        (lambda: joint_margins([0.0], [-1.0], [1.0], 1.5), InputError, "margin"),
        (lambda: joint_margins([0.0, 0.0], [-1.0], [1.0]), InputError, r"lower.*\(2,\)"),
        (lambda: violations([1.0, 2.0]), InputError, "image_size"),
        (lambda: violations([1.0, 2.0], (), (640, 480), q=[0.0]), InputError, "together"),
        (lambda: violations([1.0, 2.0], (), (640, 480), zeta_fov=-1.0), InputError, "zeta_fov"),
    ],
)
def test_bad_input_names_the_argument(call, error, match) -> None:  # noqa: ANN001
    with pytest.raises(error, match=match):
        call()


def test_smallest_margin_leaves_out_only_untracked_points():
    from uvsopt.constraints import smallest_margin

    assert smallest_margin(np.array([3.0, np.nan, 1.5])) == 1.5
    # A point projected to infinity is off the image: its margin counts.
    assert smallest_margin(np.array([3.0, -np.inf, np.nan])) == -np.inf
    assert np.isnan(smallest_margin(np.array([np.nan, np.nan])))
    assert smallest_margin(np.array([]), empty=np.inf) == np.inf


@settings(max_examples=30, deadline=None)
@given(st.lists(star_polygons(), min_size=1, max_size=4), st.integers(0, 2**31 - 1))
def test_batched_signed_distances_equal_the_one_polygon_distances(polys, seed) -> None:
    from uvsopt.constraints import signed_distance_unchecked, signed_distances_batch

    rng = np.random.default_rng(seed)
    V = min(len(p) for p in polys)
    poly = np.array([p[:V] for p in polys])  # the same formulas are compared, simple or not
    if V < 3:
        poly = poly[:, :2]
    pts = rng.uniform(0, 600, (len(polys), 5, 2))
    pts[0, 1] = np.nan
    got = signed_distances_batch(pts, poly)
    for b in range(len(polys)):
        ref = signed_distance_unchecked(pts[b], poly[b]).d
        np.testing.assert_allclose(got[b], ref, rtol=1e-12, atol=1e-9)
    # Lines: the signed distance to the line through the first two vertices.
    lines = signed_distances_batch(pts, poly[:, :2])
    for b in range(len(polys)):
        ref = signed_distance_unchecked(pts[b], poly[b, :2]).d
        np.testing.assert_allclose(lines[b], ref, rtol=1e-12, atol=1e-9)
    assert np.isnan(got[0, 1]) and np.isfinite(got[0, 0])
