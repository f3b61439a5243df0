"""ORB task points and the per-frame tracker: known transfers on rendered views, and RANSAC
against planted wrong matches.

The views are painted by the OpenCV textured-views renderer (plane homographies, exact for
planes, no GL needed), so the truth of every pixel is known.
"""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.sim.camera import PinholeCamera
from uvsopt.sim.poses import goal_pose
from uvsopt.sim.render import make_texture
from uvsopt.sim.textured_views import front_hits, render_view_camera
from uvsopt.vision.orb_tracker import (
    OrbTrackerSettings,
    OrbTrifocalTracker,
    orb_task_points,
)

CAM = PinholeCamera()
# a wall at 1 m and two boards turned by +-45 degrees in front of it (start camera = world)
QUADS = [
    np.array([[-0.8, -0.6, 1.0], [0.8, -0.6, 1.0], [0.8, 0.6, 1.0], [-0.8, 0.6, 1.0]]),
    np.array([[-0.1766, -0.08, 0.6934], [-0.0634, -0.08, 0.8066], [-0.0634, 0.08, 0.8066],
              [-0.1766, 0.08, 0.6934]]),
    np.array([[0.0734, -0.06, 0.7566], [0.1866, -0.06, 0.6434], [0.1866, 0.10, 0.6434],
              [0.0734, 0.10, 0.7566]]),
]
TEXTURES = [make_texture((1024, 1024), rng=np.random.default_rng([0, 20 + i]))
            for i in range(3)]
START = np.eye(4)
GOAL = goal_pose(START, [0.0, 0.0, 0.0], [5.4, 5.4, -5.4])
MID = goal_pose(START, [2.0, -1.0, 1.0], [3.0, 2.0, -2.0])


def view(pose: np.ndarray) -> np.ndarray:
    return np.asarray(render_view_camera(CAM, pose, QUADS, TEXTURES))


@pytest.fixture(scope="module")
def task():
    return orb_task_points(view(START), view(GOAL), OrbTrackerSettings(), seed=0)


def truth(points, pose: np.ndarray) -> np.ndarray:
    """True pixels (n, 2) in ``pose`` of the surface points under the task's start pixels."""
    rays = np.column_stack([points.x_start, np.ones(points.n_points)]) @ np.linalg.inv(CAM.K).T
    X = front_hits(START[:3, 3], rays, QUADS)
    return CAM.project_world(X, pose)


def test_task_points_are_true_start_goal_correspondences(task):
    assert task.n_points == 80
    err = np.linalg.norm(truth(task, GOAL) - task.x_goal, axis=1)
    # ORB keypoints sit on their pyramid level's grid: a pixel or two at the coarser levels
    assert np.mean(err < 3.0) >= 0.95
    assert np.median(err) < 1.0
    assert task.fundamental_inliers <= task.matches


def test_task_points_keep_the_border():
    pts = orb_task_points(view(START), view(GOAL), OrbTrackerSettings(border_px=100.0))
    for x in (pts.x_start, pts.x_goal):
        assert x.min() >= 100.0 and np.all(x.max(axis=0) <= [539.0, 379.0])
    with pytest.raises(InputError, match="border_px"):
        orb_task_points(view(START), view(GOAL), OrbTrackerSettings(border_px=300.0))


def test_tracker_finds_the_task_points_and_transfers_them(task):
    tracker = OrbTrifocalTracker(task, rng=0)
    s = tracker.track(view(MID)).reshape(-1, 2)
    st = tracker.last
    true_mid = truth(task, MID)
    genuine = np.linalg.norm(truth(task, GOAL) - task.x_goal, axis=1) < 3.0
    seen = np.isfinite(s).all(axis=1)
    assert st is not None and st.inliers == seen.sum() >= 50
    err = np.linalg.norm(s[seen] - true_mid[seen], axis=1)
    assert np.all(err < 3.0)  # every reported point is a true match
    # the trifocal transfer (fitted camera applied to the start-goal structure) of every
    # genuine point, reported or not, lands near its true pixel
    te = np.linalg.norm(st.transfer[genuine] - true_mid[genuine], axis=1)
    assert np.median(te) < 1.0 and np.max(te) < 3.0


def test_tracker_at_the_goal_reports_the_goal_pixels(task):
    tracker = OrbTrifocalTracker(task, rng=0)
    s = tracker.track(view(GOAL)).reshape(-1, 2)
    seen = np.isfinite(s).all(axis=1)
    assert seen.sum() >= 0.9 * task.n_points
    np.testing.assert_allclose(s[seen], task.x_goal[seen], atol=1e-9)


def test_ransac_rejects_planted_wrong_matches(task):
    tracker = OrbTrifocalTracker(task, rng=1)
    true_mid = truth(task, MID)
    rng = np.random.default_rng(2)
    n = task.n_points
    wrong = rng.choice(n, n // 3, replace=False)  # a third of the points get a wrong match
    px = true_mid + rng.normal(0.0, 0.3, (n, 2))
    px[wrong] += rng.uniform(8.0, 80.0, (len(wrong), 2)) * rng.choice([-1, 1], (len(wrong), 2))
    # and a second, true candidate for some wrong ones: the inlier must be the true one
    extra = wrong[:5]
    point = np.concatenate([np.arange(n), extra])
    cand = np.vstack([px, true_mid[extra]])
    P, inl = tracker.fit_transfer(point, cand)
    assert P is not None
    good = np.ones(len(point), bool)
    good[wrong] = False
    genuine = np.linalg.norm(truth(task, GOAL) - task.x_goal, axis=1) < 3.0
    # no wrong candidate accepted; nearly every true one of a genuine point kept
    assert not inl[~good].any()
    assert inl[good & genuine[point]].mean() > 0.9
    assert len(np.unique(point[inl])) == inl.sum()  # at most one candidate per point


def test_bad_input_names_the_argument(task):
    with pytest.raises(InputError, match="ratio"):
        OrbTrackerSettings(ratio=1.5)
    with pytest.raises(InputError, match="min_inliers"):
        OrbTrackerSettings(min_inliers=3)
    with pytest.raises(InputError, match="points"):
        OrbTrifocalTracker("not a task")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="point"):
        OrbTrifocalTracker(task).fit_transfer([0, 1, 2, 3, 4, 500], np.zeros((6, 2)))
    blank = np.zeros((480, 640, 3), np.uint8)
    with pytest.raises(InputError, match="ORB matches"):
        orb_task_points(blank, blank)
