"""A goal predicted just inside a margin is planned to through its nearest free goal-side state.

Known answers on the synthetic world: goals whose predicted occlusion margin falls 0.5-3 px
short of the safety distance get a free goal-side state near them and a plan that ends there;
a goal deeper inside the margin (or truly occluded) stays an invalid goal.
"""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.planning import UVSPlannerSettings, VisualMotorSpace, plan
from uvsopt.planning.goal_side import GOAL_TOLERANCE_PX, goal_side_state
from uvsopt.problem import VisualMotorProblem

FAST = UVSPlannerSettings(k=30)


@pytest.fixture(scope="module")
def space(world):
    dt, do = world.clean
    return VisualMotorSpace.from_databases(dt, [do], world.lower, world.upper, world.image, FAST)


def _goals_by_shortfall(space, lo, hi, n=3):
    """Joint vectors whose predicted occlusion margin is ``lo``-``hi`` px short of zeta_vov."""
    out = []
    for q in np.random.default_rng(7).uniform(-0.6, 0.6, (3000, 3)):
        c = space.check(q)
        if c.reason == "vov" and not c.violations.fov and not c.violations.jlim:
            short = space.zeta_vov - c.violations.min_vov_margin
            if lo <= short <= hi:
                out.append((q, c.prediction.s))
        if len(out) == n:
            break
    assert len(out) == n
    return out


def test_a_goal_just_inside_the_margin_gets_a_nearby_free_goal_side_state(space):
    for q, s in _goals_by_shortfall(space, 0.5, 3.0):
        side = goal_side_state(space, q, s)
        assert side is not None
        assert side.reason == "vov" and 0.5 <= side.shortfall_px <= 3.0
        assert space.check(side.q).valid
        assert side.distance == pytest.approx(np.linalg.norm(side.q - q))
        assert 0 < side.distance < 0.3
        # Nearer to the goal than any free stored sample among its neighbours.
        idx = space.predictor.nearest_samples(q, 32)
        free = idx[~space.occupied(idx)]
        assert side.distance <= np.linalg.norm(space.predictor.q[free] - q, axis=1).min() + 1e-12


def test_a_goal_deeper_inside_or_free_has_no_goal_side_state(space):
    for q, s in _goals_by_shortfall(space, GOAL_TOLERANCE_PX + 1.0, 30.0):
        assert goal_side_state(space, q, s) is None
        assert goal_side_state(space, q, s, tolerance_px=40.0) is not None
    q_free = np.array([0.6, 0.05, 0.2])
    assert space.check(q_free).valid
    assert goal_side_state(space, q_free, space.check(q_free).prediction.s) is None


def test_the_plan_ends_at_the_goal_side_state(world, space):
    dt, do = world.clean
    problem = VisualMotorProblem(dt, [do], world.lower, world.upper, world.image)
    (q, s), = _goals_by_shortfall(space, 0.5, 3.0, n=1)
    result = plan(problem, world.q_start, s, FAST, q_goal=q, rng=0, space=space)
    assert result.status == "exact_solution" and result.goal_side is not None
    np.testing.assert_array_equal(result.q[-1], result.goal_side.q)
    np.testing.assert_array_equal(result.q[0], world.q_start)
    assert all(space.check(x).valid for x in result.q)
    # A goal deeper inside the margin is refused.
    deep = _goals_by_shortfall(space, GOAL_TOLERANCE_PX + 1.0, 30.0, n=1)[0]
    refused = plan(problem, world.q_start, deep[1], FAST, q_goal=deep[0], rng=0, space=space)
    assert refused.status == "invalid_goal" and refused.goal_side is None
