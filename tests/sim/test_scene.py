import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.sim.scene import Obstacle, Scene, planar_points, points_in_polygon


def test_planar_points_square_has_edge_size_and_lies_in_plane():
    P = planar_points("square", np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]), 0.2)
    assert P.shape == (4, 3)
    np.testing.assert_allclose(P[:, 2], 1.0)
    edges = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    np.testing.assert_allclose(edges, 0.2)
    np.testing.assert_allclose(P.mean(axis=0), [0.0, 0.0, 1.0], atol=1e-12)


def test_points_in_polygon_triangle():
    tri = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]])
    pts = np.array([[1.0, 1.0], [3.0, 3.0], [-0.1, 1.0], [0.5, 3.0]])
    np.testing.assert_array_equal(points_in_polygon(pts, tri), [True, False, False, True])


def test_ground_truth_occlusion_along_ray():
    target = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]])
    board = planar_points("square", np.array([0.0, 0.0, 0.5]), np.array([0, 0, 1.0]), 0.2)
    scene = Scene(target, (Obstacle(board),))
    np.testing.assert_array_equal(scene.occluded(np.zeros(3)), [True, False])
    # Seen from beyond the target, the board is behind the point: nothing is hidden.
    np.testing.assert_array_equal(scene.occluded(np.array([0.0, 0.0, 2.0])), [False, False])


def test_line_obstacle_hides_nothing_but_is_tracked():
    obs = Obstacle(np.array([[0.0, 0.0, 0.5], [0.1, 0.0, 0.5]]))
    scene = Scene(np.array([[0.0, 0.0, 1.0]]), (obs,))
    assert not scene.occluded(np.zeros(3)).any()
    assert obs.tracked == (0, 1)


def test_bad_obstacle_tracked_index():
    with pytest.raises(InputError, match="obstacle.tracked"):
        Obstacle(np.zeros((3, 3)), tracked=(0, 5))


def test_unknown_shape():
    with pytest.raises(InputError, match="shape must be one of"):
        planar_points("hexagon", np.zeros(3), np.array([0, 0, 1.0]), 0.1)
