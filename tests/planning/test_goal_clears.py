"""goal_clears_in: when a moving obstacle's estimated image velocity takes it off the goal."""

from __future__ import annotations

import numpy as np

from uvsopt.planning.obstacle_model import ObstacleModel, ObstacleModelSettings
from uvsopt.planning.replan import goal_clears_in

# A square 40 px wide; the camera's joints move it by J (px/rad); it drifts by v px per step.
SQUARE = np.array([[100.0, 100.0], [140.0, 100.0], [140.0, 140.0], [100.0, 140.0]])
J = np.array([[300.0, 20.0], [-10.0, 250.0]])


def _model(v_px: tuple[float, float]) -> tuple[ObstacleModel, np.ndarray]:
    """A model fed noise-free readings along a small motion, and the joints of its last."""
    model = ObstacleModel(2, 4, ObstacleModelSettings(k=40, delta=0.01, horizon_steps=30,
                                                      trust_radius=0.3))
    v = np.asarray(v_px, float)
    rng = np.random.default_rng(0)
    q = np.zeros(2)
    for t in range(30):
        q = q + rng.normal(0.0, 0.01, 2)
        model.observe(t, q, (SQUARE + q @ J.T + t * v).ravel())
    assert model.ready
    return model, q


def test_a_square_drifting_up_clears_a_goal_point_after_the_computed_steps():
    model, q = _model((0.0, -1.0))
    # The goal point is 20 px above the square's bottom edge (y = 140 at the last reading's
    # joints, q = q_goal): 20 + 18 px of clearance are 38 steps at 1 px per step.
    bottom = (SQUARE + q @ J.T + 29 * np.array([0.0, -1.0]))[:, 1].max()
    goal = np.array([120.0, bottom - 20.0])
    k = goal_clears_in([model], q, goal, 14.0, 18.0, 30, 200)
    assert k is not None and abs(k - 38) <= 1
    # Not within a smaller budget.
    assert goal_clears_in([model], q, goal, 14.0, 18.0, 30, 30) is None


def test_a_still_square_on_the_goal_never_clears_and_a_free_goal_needs_no_wait():
    still, q = _model((0.0, 0.0))
    centre = (SQUARE + q @ J.T).mean(axis=0)
    assert goal_clears_in([still], q, centre, 14.0, 18.0, 30, 500) is None
    moving, q2 = _model((0.0, -1.0))
    far = (SQUARE + q2 @ J.T).mean(axis=0) + np.array([200.0, 0.0])
    assert goal_clears_in([moving], q2, far, 14.0, 18.0, 30, 500) is None


def test_the_square_clears_on_the_side_it_leaves_by_and_a_still_blocker_vetoes():
    # Drifting down over a point 5 px below its top edge: the top edge passes it after 5
    # steps, then 18 px of clearance after 23.
    model, q = _model((0.0, 1.0))
    top = (SQUARE + q @ J.T + 29 * np.array([0.0, 1.0]))[:, 1].min()
    goal = np.array([120.0, top + 5.0])
    k = goal_clears_in([model], q, goal, 14.0, 18.0, 30, 100)
    assert k is not None and abs(k - 23) <= 1
    # A still square over the same point as well: no wait helps.
    still, _ = _model((0.0, 0.0))
    assert not still.free(q, goal, 14.0)
    assert goal_clears_in([model, still], q, goal, 14.0, 18.0, 30, 100) is None
