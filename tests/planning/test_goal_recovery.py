"""Recovering a goal estimate predicted inside a margin (uvsopt.planning.goal_recovery) and its
hook in plan_and_servo, on the synthetic world of conftest.py judged by its true maps."""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.control.qp import QPSettings
from uvsopt.errors import InputError, InputTypeError
from uvsopt.planning import UVSPlannerSettings, plan
from uvsopt.planning.follow import plan_and_servo
from uvsopt.planning.goal_recovery import (
    GoalRecoverySettings,
    plan_with_goal_recovery,
    recover_goal,
)
from uvsopt.problem import VisualMotorProblem

FAST = UVSPlannerSettings(k=30)
QP = QPSettings(lam=0.3, dq_max=0.05)


def _goal(world, space, lo, hi, seed=0):
    """Joints whose true image is predicted [lo, hi) px from the obstacle there (target in view)."""
    for q in np.random.default_rng(seed).uniform(0.2, 0.7, (4000, 3)):
        c = space.check_image(world.target_features(q), q)
        if (c.violations is not None and c.reason == "vov"
                and lo <= c.violations.min_vov_margin < hi
                and c.violations.min_fov_margin > 40):
            return q
    raise AssertionError("no such goal in the test world")


def test_a_goal_inside_the_occlusion_margin_moves_to_the_nearest_free_state(world, space):
    q_goal = _goal(world, space, 2.0, 8.0)
    s_goal = world.target_features(q_goal)
    settings = GoalRecoverySettings(radii=(0.02, 0.05, 0.1, 0.2), samples=64, extra_px=3.0)
    rec = recover_goal(space, q_goal, s_goal, settings, rng=0)
    assert rec.status == "recovered" and rec.ok and rec.reason == "vov"
    np.testing.assert_array_equal(rec.q_estimate, q_goal)
    # On a sphere of the settings, predicted free with the extra margin, and free in truth.
    assert any(rec.distance_rad == pytest.approx(r, abs=1e-9) for r in settings.radii)
    chk = space.check(rec.q_goal)
    assert chk.valid and chk.violations.min_vov_margin >= 10.0 + 3.0
    assert not world.true_violations(rec.q_goal, slack=1.0).any
    # Close in the image too: a short final servo, not a different view.
    assert rec.predicted_error_px < 40.0
    assert rec.candidates > 1 and rec.metrics()["goal_recovery_status"] == "recovered"


def test_the_candidate_is_the_closest_in_the_image_among_the_free_ones(world, space):
    q_goal = _goal(world, space, 2.0, 8.0, seed=1)
    s_goal = world.target_features(q_goal)
    settings = GoalRecoverySettings(radii=(0.1,), samples=32, extra_px=0.0)
    rec = recover_goal(space, q_goal, s_goal, settings, rng=3)
    # The same directions drawn again: no free one is closer to the goal image.
    u = np.random.default_rng(3).standard_normal((32, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    cands = np.clip(q_goal + 0.1 * u, world.lower + FAST.joint_margin,
                    world.upper - FAST.joint_margin)
    errs = [np.sqrt(np.nanmean(np.sum((space.predictor.predict(q).s - s_goal).reshape(-1, 2) ** 2,
                                      axis=1)))
            for q in cands if space.check(q).valid]
    assert rec.status == "recovered"
    assert rec.predicted_error_px == pytest.approx(min(errs), rel=1e-9)


def test_a_safe_goal_is_not_moved(world, space):
    q_goal = world.q_goal
    s_goal = world.target_features(q_goal)
    assert space.check_image(s_goal, q_goal).valid
    rec = recover_goal(space, q_goal, s_goal, rng=0)
    assert rec.status == "not_needed" and rec.distance_rad == 0.0 and rec.reason == "free"
    np.testing.assert_array_equal(rec.q_goal, q_goal)


def test_a_goal_image_that_passes_is_recovered_when_the_state_is_predicted_unsafe(world, space):
    # The goal image is a safe one, but the estimate's own predicted image is not: the
    # planner's validity check of the goal state would refuse it.
    s_goal = world.target_features(world.q_goal)
    for q in np.random.default_rng(5).uniform(-0.9, 0.9, (4000, 3)):
        if space.check_image(s_goal, q).valid and space.check(q).reason in ("fov", "vov"):
            break
    else:
        raise AssertionError("no such state in the test world")
    rec = recover_goal(space, q, s_goal, rng=0)
    assert rec.status != "not_needed" and rec.reason in ("fov", "vov")
    if rec.status == "recovered":
        assert space.check(rec.q_goal).valid


def test_a_goal_deep_inside_with_a_tiny_radius_is_unrecoverable(world, space):
    q_goal = _goal(world, space, -40.0, -10.0)
    rec = recover_goal(space, q_goal, world.target_features(q_goal),
                       GoalRecoverySettings(radii=(1e-3,), samples=16), rng=0)
    assert rec.status == "unrecoverable" and not rec.ok and rec.candidates == 17
    np.testing.assert_array_equal(rec.q_goal, q_goal)


def test_plan_with_goal_recovery_plans_where_plan_refuses(world, problem, space):
    # deeper inside the 10 px occlusion margin than the planner's own goal-side tolerance,
    # which plans a goal at most GOAL_TOLERANCE_PX inside through its nearest free state
    from uvsopt.planning.goal_side import GOAL_TOLERANCE_PX

    q_goal = _goal(world, space, 1.0, 10.0 - GOAL_TOLERANCE_PX - 0.5)
    s_goal = world.target_features(q_goal)
    refused = plan(problem, world.q_start, s_goal, FAST, rng=0, space=space)
    assert refused.status == "invalid_goal"
    p, rec = plan_with_goal_recovery(problem, world.q_start, s_goal, FAST, rng=0, space=space)
    assert rec is not None and rec.status == "recovered"
    assert p.solved and p.goal is not None and p.goal.ok
    np.testing.assert_allclose(rec.q_estimate, p.goal.q_goal)
    np.testing.assert_allclose(p.q[-1], rec.q_goal)
    np.testing.assert_allclose(p.q[0], world.q_start)


def test_plan_with_goal_recovery_on_a_safe_goal_is_plan(world, problem, space):
    s_goal = world.target_features(world.q_goal)
    ref = plan(problem, world.q_start, s_goal, FAST, rng=0, space=space)
    p, rec = plan_with_goal_recovery(problem, world.q_start, s_goal, FAST, rng=0, space=space)
    assert rec is not None and rec.status == "not_needed"
    assert p.solved and ref.solved
    np.testing.assert_allclose(p.q, ref.q)


def test_plan_and_servo_recovers_the_goal_only_when_asked(world, toy_arm, problem, space):
    # A goal image 1-5.5 px from the obstacle (deeper inside the 10 px margin than the
    # planner's goal-side tolerance): the servo cannot reach it inside the margin, but it gets
    # there round the triangle and stops at the margin, never occluding.
    from uvsopt.planning.goal_side import GOAL_TOLERANCE_PX

    q_goal = _goal(world, space, 1.0, 10.0 - GOAL_TOLERANCE_PX - 0.5)
    s_goal = world.target_features(q_goal)
    dt, do = world.clean

    def fresh():
        return VisualMotorProblem(dt.copy(), [do.copy()], world.lower, world.upper, world.image)

    arm = toy_arm(world.q_start)
    off = plan_and_servo(arm, arm, fresh(), s_goal, planner=FAST, qp=QP, rng=0)
    assert off.status == "no_plan" and off.plan.status == "invalid_goal"
    assert off.goal_recovery is None
    arm = toy_arm(world.q_start)
    res = plan_and_servo(arm, arm, fresh(), s_goal, planner=FAST, qp=QP, rng=0,
                         recover_goal=True)
    assert res.goal_recovery is not None and res.goal_recovery.status == "recovered"
    assert res.plan.solved and res.status != "no_plan"
    assert not any(world.true_violations(q, slack=10.0).vov for q in arm.visited)
    # The final servo went on from the recovered state toward the goal image.
    assert res.error_px[-1] < np.linalg.norm(
        space.predictor.predict(res.goal_recovery.q_goal).s - s_goal)


@pytest.mark.parametrize(("kwargs", "error", "match"), [
    ({"radii": ()}, InputError, "radii"),
    ({"radii": (0.1, 0.05)}, InputError, "increase"),
    ({"radii": (-0.1,)}, InputError, "radii"),
    ({"samples": 0}, InputError, "samples"),
    ({"samples": 2.5}, (InputError, InputTypeError), "samples"),
    ({"extra_px": -1.0}, InputError, "extra_px"),
])
def test_bad_goal_recovery_settings_name_the_setting(kwargs, error, match):
    with pytest.raises(error, match=match):
        GoalRecoverySettings(**kwargs)


def test_bad_space_is_refused(world):
    with pytest.raises(InputTypeError, match="space"):
        recover_goal("space", world.q_goal, world.target_features(world.q_goal))
