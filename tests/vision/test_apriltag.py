"""Tests of the AprilTag front end (uvsopt.vision): detection, tracking, the video camera.

The frames come from the simulator's renderer (tests may join the two sides); the truth they are
checked against is the projection of the tags' true corners and centres.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from uvsopt.errors import InputError, InputTypeError
from uvsopt.sim.camera import PinholeCamera
from uvsopt.sim.renderer import OpenCVRenderer, make_renderer, pixel_scene
from uvsopt.vision import (
    AprilTagTracker,
    AprilTagTrackerSettings,
    VideoCamera,
    detect_tag_list,
    detect_tags,
    quad_centre,
)

CAMERA = PinholeCamera(fx=612.0, fy=598.0, cx=318.3, cy=243.7, width=640, height=480)
# four tags 0.5 m in front of a camera at the origin looking along +z
TARGET = np.array([[-0.06, -0.04, 0.5], [0.06, -0.04, 0.5], [0.06, 0.04, 0.5],
                   [-0.06, 0.04, 0.5]])


def pose(x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [x, y, 0.0]
    return T


def true_centres(T: np.ndarray) -> np.ndarray:
    return CAMERA.project_world(TARGET, T).ravel()


@pytest.fixture(scope="module")
def scene():
    return pixel_scene(TARGET, (), np.zeros(3), tag_size=0.04)


@pytest.fixture(scope="module")
def renderer(scene):
    r = make_renderer(CAMERA, scene)
    print(f"renderer: {r.backend}")
    yield r
    r.close()


def test_pupil_and_aruco_report_the_same_corners_in_opencv_order(renderer, scene):
    img = renderer.render(pose(0.01, -0.005, 0.3)).image
    for detector in ("pupil", "aruco"):
        found = detect_tags(img, detector=detector)
        assert sorted(found) == [0, 1, 2, 3]
        for tag in scene.tags:
            true = CAMERA.project_world(tag.corners, pose(0.01, -0.005, 0.3))
            # the same corner in the same row: top-left, top-right, bottom-right, bottom-left
            assert np.abs(found[tag.tag_id] - true).max() < 0.45, detector


def test_grey_and_bgr_images_give_the_same_detections(renderer):
    img = renderer.render(pose()).image
    a = detect_tags(img)
    b = detect_tags(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_diagonal_intersection_is_the_projected_centre():
    corners = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0]])
    np.testing.assert_allclose(quad_centre(corners), [2.0, 1.0])
    corners[2] = np.nan
    assert np.isnan(quad_centre(corners)).all()


def test_tracking_a_smooth_motion_stays_within_a_third_of_a_pixel(renderer):
    tracker = AprilTagTracker([0, 1, 2, 3], AprilTagTrackerSettings(detect_every=5))
    errors, detected = [], []
    for k in range(30):
        T = pose(0.002 * k, 0.001 * k, 0.004 * k)
        s = tracker.track(renderer.render(T).image)
        errors.append(np.abs(s - true_centres(T)))
        detected.append(tracker.detected_)
    errors = np.array(errors)
    assert np.isfinite(errors).all()
    assert np.median(errors) < 0.1 and errors.max() < 0.35
    # optical flow carries the tags between detections
    assert sum(detected) == 6


def test_a_covered_tag_reads_nan_and_the_others_stay_accurate(scene):
    # a square board 0.25 m from the camera in front of tag 1 (top right)
    c = TARGET[1] * 0.5
    board = c + np.array([[-0.02, -0.02, 0], [0.02, -0.02, 0], [0.02, 0.02, 0], [-0.02, 0.02, 0]])
    covered = pixel_scene(TARGET, (board,), np.zeros(3), tag_size=0.04)
    r = OpenCVRenderer(CAMERA, covered)
    tracker = AprilTagTracker([0, 1, 2, 3])
    s = tracker.track(r.render(pose()).image).reshape(-1, 2)
    assert np.isnan(s[1]).all()
    np.testing.assert_allclose(s[[0, 2, 3]], true_centres(pose()).reshape(-1, 2)[[0, 2, 3]],
                               atol=0.3)


def test_a_look_alike_tag_is_refused_by_the_gate_once_tracking(scene):
    look_alike = pixel_scene(TARGET, (), np.zeros(3), tag_size=0.04,
                             distractors=(np.array([0.0, 0.0, 0.5]),), distractor_ids=(0,))
    r = OpenCVRenderer(CAMERA, look_alike)
    # two tags with code 0 and no track yet: ambiguous, so no reading for point 0
    fresh = AprilTagTracker([0, 1, 2, 3])
    assert np.isnan(fresh.track(r.render(pose()).image)[:2]).all()
    # a tracker that knows where tag 0 was keeps it, whatever the look-alike
    tracker = AprilTagTracker([0, 1, 2, 3], AprilTagTrackerSettings(detect_every=1))
    tracker.track(OpenCVRenderer(CAMERA, scene).render(pose()).image)
    s = tracker.track(r.render(pose(0.001)).image)
    np.testing.assert_allclose(s, true_centres(pose(0.001)), atol=0.3)


def test_corners_leaving_the_image_read_nan():
    tracker = AprilTagTracker([0, 1, 2, 3], AprilTagTrackerSettings(points="corners"))
    scene = pixel_scene(TARGET, (), np.zeros(3), tag_size=0.04)
    r = OpenCVRenderer(CAMERA, scene)
    s = tracker.track(r.render(pose()).image)
    assert s.shape == (32,) and np.isfinite(s).all()
    # the camera moves right until the left tags leave the image
    for k in range(1, 12):
        s = tracker.track(r.render(pose(0.025 * k)).image)
    corners = s.reshape(4, 4, 2)
    u_true = CAMERA.project_world(scene.tags[0].corners, pose(0.275))[:, 0]
    assert (u_true < 0).all() and np.isnan(corners[0]).all()


def test_video_file_replays_the_live_features_exactly(renderer, tmp_path):
    """A run written losslessly (FFV1) and read back through VideoCamera tracks the same s."""
    path = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (640, 480))
    assert writer.isOpened(), "FFV1 must be available in opencv-python-headless"
    live_tracker = AprilTagTracker([0, 1, 2, 3])
    live = []
    for k in range(12):
        img = renderer.render(pose(0.003 * k, 0.0, 0.01 * k)).image
        writer.write(img)
        live.append(live_tracker.track(img))
    writer.release()
    with VideoCamera(path, AprilTagTracker([0, 1, 2, 3])) as camera:
        replay = [camera.read_features() for _ in range(12)]
        assert np.isnan(camera.read_features()).all() and camera.exhausted_
    np.testing.assert_allclose(replay, live, atol=0.01)


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (lambda: AprilTagTracker([]), InputError, "tag_ids"),
        (lambda: AprilTagTracker([1, 1]), InputError, "distinct"),
        (lambda: AprilTagTrackerSettings(points="edges"), InputError, "points"),
        (lambda: AprilTagTrackerSettings(detect_every=0), InputError, "detect_every"),
        (lambda: detect_tags(np.zeros((4, 4)), detector="pupil"), InputTypeError, "uint8"),
        (lambda: detect_tags(np.zeros((4, 4), np.uint8), family="tag16h5"), InputError,
         "family"),
        (lambda: detect_tag_list(np.zeros((4, 4, 2), np.uint8)), InputError, "image"),
        (lambda: VideoCamera("/no/such/video.avi", AprilTagTracker([0])), InputError, "source"),
        (lambda: VideoCamera(0.5, AprilTagTracker([0])), InputTypeError, "source"),
        (lambda: VideoCamera("x.avi", object()), InputTypeError, "tracker"),
    ],
)
def test_bad_input_names_the_argument(call, error, match):
    with pytest.raises(error, match=match):
        call()


def test_a_frame_of_another_size_says_to_reset():
    tracker = AprilTagTracker([0])
    tracker.track(np.zeros((48, 64), np.uint8))
    with pytest.raises(InputError, match="reset"):
        tracker.track(np.zeros((40, 64), np.uint8))


def test_a_tag_whose_flow_drifted_off_it_is_found_again_by_its_code(scene):
    # Optical flow can keep following some of a tag's corners after they slid onto the
    # background (the rest lost). Such a tag is no longer tracked: its unique detection,
    # however far from the drifted corners, identifies it again.
    r = OpenCVRenderer(CAMERA, scene)
    tracker = AprilTagTracker([0, 1, 2, 3], AprilTagTrackerSettings(detect_every=50))
    tracker.track(r.render(pose()).image)
    drifted = tracker.corners_.copy()
    drifted[0, :2] = drifted[1, :2]  # two corners slid onto tag 1's, beyond the 30 px gate
    drifted[0, 2:] = np.nan          # and two lost
    tracker.corners_ = drifted
    s = tracker.track(r.render(pose(0.001)).image)
    assert tracker.detected_  # a lost corner calls the detector
    np.testing.assert_allclose(s, true_centres(pose(0.001)), atol=0.3)
