import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.sim.camera import CameraMount, PinholeCamera, rpy_matrix, transform


def test_known_point_projects_to_known_pixel():
    cam = PinholeCamera(fx=500.0, fy=400.0, cx=320.0, cy=240.0)
    # x/z = 0.1, y/z = -0.05 -> u = 500 * 0.1 + 320, v = 400 * -0.05 + 240
    px = cam.project(np.array([[0.2, -0.1, 2.0]]))
    np.testing.assert_allclose(px, [[370.0, 220.0]])


def test_point_behind_camera_is_nan():
    cam = PinholeCamera()
    px = cam.project(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]))
    assert np.isnan(px[0]).all()
    np.testing.assert_allclose(px[1], [cam.cx, cam.cy])


def test_project_world_uses_camera_pose():
    cam = PinholeCamera(fx=600.0, fy=600.0, cx=320.0, cy=240.0)
    # Camera at (1, 2, 3) looking along world -z (rotation of pi about x): world point
    # (1.1, 2, 2) is 1 m in front, 0.1 m to the right.
    T = transform(np.array([1.0, 2.0, 3.0]), np.array([np.pi, 0.0, 0.0]))
    px = cam.project_world(np.array([[1.1, 2.0, 2.0]]), T)
    np.testing.assert_allclose(px, [[380.0, 240.0]], atol=1e-9)


def test_fov_margin_and_in_image():
    cam = PinholeCamera(width=640, height=480)
    px = np.array([[0.0, 100.0], [320.0, 240.0], [650.0, 10.0], [5.0, 470.0]])
    np.testing.assert_allclose(cam.fov_margin(px), [0.0, 240.0, -10.0, 5.0])
    np.testing.assert_array_equal(cam.in_image(px), [True, True, False, True])
    np.testing.assert_array_equal(cam.in_image(px, margin=10), [False, True, False, False])


def test_rpy_matrix_is_rotation_and_matches_axis_rotations():
    R = rpy_matrix(np.array([0.3, -0.2, 1.1]))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    c, s = np.cos(1.1), np.sin(1.1)
    np.testing.assert_allclose(rpy_matrix(np.array([0, 0, 1.1])),
                               [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-12)


def test_mount_transform():
    T = CameraMount(xyz=(0.0, 0.1, 0.2)).link_from_camera
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.1, 0.2])


@pytest.mark.parametrize(
    "kwargs, match",
    [({"fx": -1.0}, "camera.fx"), ({"width": 0}, "camera.width"), ({"fy": "a"}, "camera.fy")],
)
def test_bad_intrinsics(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        PinholeCamera(**kwargs)


def test_bad_points_shape_names_argument():
    with pytest.raises(InputError, match=r"points_cam must have shape \(any, 3\)"):
        PinholeCamera().project(np.zeros((4, 2)))
