"""Projective resection, triangulation and structure against cameras and points drawn at random."""

import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.projective import (
    project,
    projective_structure,
    resect,
    resect_batch,
    resection_residual,
    triangulate,
)


def camera(rng):
    """A finite camera looking down +z at points about 1 unit away (normalised units)."""
    a = rng.normal(0, 0.2, 3)
    K = np.array([[1.0, 0.0, 0.05], [0.0, 1.1, -0.02], [0.0, 0.0, 1.0]])
    cx, sx = np.cos(a), np.sin(a)
    R = (np.array([[1, 0, 0], [0, cx[0], -sx[0]], [0, sx[0], cx[0]]])
         @ np.array([[cx[1], 0, sx[1]], [0, 1, 0], [-sx[1], 0, cx[1]]])
         @ np.array([[cx[2], -sx[2], 0], [sx[2], cx[2], 0], [0, 0, 1]]))
    C = rng.normal(0, 0.2, 3)
    return K @ np.hstack([R, -(R @ C)[:, None]])


def points(rng, n):
    X = np.column_stack([rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(1.5, 3.0, n)])
    return np.column_stack([X, np.ones(n)])


def same_up_to_scale(A, B):
    a, b = A.ravel() / np.linalg.norm(A), B.ravel() / np.linalg.norm(B)
    return min(np.linalg.norm(a - b), np.linalg.norm(a + b))


def test_resection_recovers_the_camera_and_needs_six_points():
    rng = np.random.default_rng(0)
    P, X = camera(rng), points(rng, 8)
    y = project(P, X)
    assert same_up_to_scale(resect(X, y), P) < 1e-9
    assert resection_residual(X, y) < 1e-9
    assert resect(X[:5], y[:5]) is None


def test_batched_resection_equals_one_at_a_time_and_marks_degenerate_sets():
    rng = np.random.default_rng(1)
    X = points(rng, 7)
    Ps = [camera(rng) for _ in range(3)]
    Y = np.array([project(P, X) for P in Ps])
    Y[2, 0] = np.nan
    out = resect_batch(X, Y)
    for b in range(2):
        assert same_up_to_scale(out[b], Ps[b]) < 1e-9
    assert np.isnan(out[2]).all()


def test_triangulation_recovers_points_seen_by_known_cameras():
    rng = np.random.default_rng(2)
    Ps = [camera(rng) for _ in range(3)]
    X = points(rng, 5)
    Xh = triangulate(Ps, [project(P, X) for P in Ps])
    assert np.allclose(Xh / Xh[:, 3:], X, atol=1e-8)


def test_structure_transfers_a_new_point_into_a_new_view_exactly():
    # Only images: the structure of 7 points from 10 views; a new view's camera resected
    # from the 7 points' images; a new point triangulated in 3 of the old views; its image
    # in the new view equals the true one (projective transfer needs no calibration).
    rng = np.random.default_rng(3)
    X, cams = points(rng, 7), [camera(rng) for _ in range(11)]
    views = np.array([project(P, X) for P in cams[:10]])
    Xs, Ps, rms = projective_structure(views)
    assert rms < 1e-6
    new = points(rng, 1)
    Xn = triangulate(list(Ps[:3]), [project(P, new) for P in cams[:3]])
    P_new = resect(Xs, project(cams[10], X))
    assert np.allclose(project(P_new, Xn), project(cams[10], new), atol=1e-5)


@pytest.mark.parametrize("shape", [(2, 7, 2), (5, 5, 2), (5, 7, 3)])
def test_structure_refuses_too_few_views_or_points(shape):
    with pytest.raises(InputError, match="views must have shape"):
        projective_structure(np.zeros(shape))


def test_structure_refuses_nan():
    views = np.zeros((4, 7, 2))
    views[0, 0, 0] = np.nan
    with pytest.raises(InputError, match="finite"):
        projective_structure(views)
