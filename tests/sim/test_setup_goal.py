"""The random goal draw: its acceptance conditions hold for what it returns."""

import numpy as np
import pytest

from uvsopt.errors import ScenarioError
from uvsopt.scenario import load_scenario
from uvsopt.sim.setup import build_world, random_goal, task_goal


@pytest.fixture(scope="module")
def demo():
    cfg = load_scenario("occlusion_demo_pixels", {"pixels.enabled": False})
    world, q0 = build_world(cfg)
    return cfg, world, q0


def test_a_goal_drawn_with_obstacles_in_view_shows_every_tracked_vertex(demo):
    cfg, world, q0 = demo
    for seed in range(3):
        q = random_goal(world, q0, np.random.default_rng(seed), (0.0, 1000.0), 40.0,
                        box=[0.2] * 4, obstacles_in_view=True)
        for so in world.true_obstacle_features(q):
            assert world.camera.in_image(so.reshape(-1, 2)).all()
        assert np.min(world.ground_truth(q).fov_margin_px) >= 40.0


def test_the_obstacle_condition_refuses_goals_the_plain_draw_accepts(demo):
    """Some goals of the plain draw hide a vertex; with the condition none does."""
    cfg, world, q0 = demo
    hidden = 0
    for seed in range(30):
        q = random_goal(world, q0, np.random.default_rng(seed), (0.0, 1000.0), 40.0,
                        box=[0.2] * 4)
        hidden += not all(world.camera.in_image(so.reshape(-1, 2)).all()
                          for so in world.true_obstacle_features(q))
    assert hidden > 0


def test_the_shipped_task_table_draws_a_goal_whose_straight_path_covers_a_point(demo):
    from uvsopt.sim.setup import _straight_path_occlusion  # noqa: PLC2701 (sim side, same package)

    cfg, world, q0 = demo
    q = task_goal(world, q0, cfg["task"], np.random.default_rng(0))
    lo, hi = cfg["task"]["goal_path_occlusion_px"]
    assert lo <= _straight_path_occlusion(world, q0, q) <= hi
    gt = world.ground_truth(q)
    assert gt.occlusion_margin_px >= cfg["task"]["goal_occlusion_margin_px"]


def test_too_few_goal_draws_are_refused_naming_the_key(demo):
    cfg, world, q0 = demo
    with pytest.raises(ScenarioError, match="task.goal_draws"):
        task_goal(world, q0, {**cfg["task"], "goal_draws": 10}, np.random.default_rng(0))
