"""Recovering a start predicted inside a margin (uvsopt.planning.recovery) and its hook in
plan_and_servo, on the synthetic world of conftest.py judged by its true maps."""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.control.loop import MemorySource
from uvsopt.control.qp import QPSettings
from uvsopt.errors import InputError, InputTypeError
from uvsopt.planning import UVSPlannerSettings, VisualMotorSpace
from uvsopt.planning.follow import FOLLOW_STATUSES, plan_and_servo
from uvsopt.planning.recovery import RecoverySettings, recover_start, recovery_servo
from uvsopt.problem import VisualMotorProblem

FAST = UVSPlannerSettings(k=30)
QP = QPSettings(lam=0.3, dq_max=0.05)


def _start(space, lo, hi, seed=0):
    """A joint vector whose predicted occlusion margin lies in [lo, hi) px (target outside)."""
    for q in np.random.default_rng(seed).uniform(-0.7, 0.7, (4000, 3)):
        c = space.check(q)
        if (c.violations is not None and c.reason == "vov"
                and lo <= c.violations.min_vov_margin < hi
                and c.violations.min_fov_margin > 30):
            return q
    raise AssertionError("no such start in the test world")


def _recover(toy_arm, problem, space, q0, settings=None):
    arm = toy_arm(q0)
    source = MemorySource(problem.target_db, problem.obstacle_dbs, k=30, grow=False)
    rec = recover_start(arm, arm, space, recovery_servo(problem, QP, settings), source,
                        settings, q_limits=problem.limits)
    return arm, rec


def test_a_start_inside_the_occlusion_margin_is_recovered_with_a_short_motion(
        world, toy_arm, problem, space):
    q0 = _start(space, 2.0, 8.0)
    arm, rec = _recover(toy_arm, problem, space, q0)
    assert rec.status == "recovered" and rec.ok and rec.start_reason == "vov"
    assert space.check(arm.q).valid and rec.final_reason == "free"
    assert not world.true_violations(arm.q, slack=1.0).any
    # Predicted margins restored to zeta + extra_px / 2, from below zeta.
    assert rec.start_margins["predicted_min_occlusion_margin_px"] < 10.0
    assert rec.final_margins["predicted_min_occlusion_margin_px"] >= 11.5
    # The smallest motion: a few steps, far less than the distance to a random free state.
    assert 1 <= rec.steps <= 20
    assert rec.motion_rad == pytest.approx(
        np.sum(np.linalg.norm(np.diff(rec.loop.q, axis=0), axis=1)), rel=1e-9, abs=1e-9)
    assert rec.motion_rad < 0.3
    assert rec.loop.q.shape == (rec.steps + 1, 3)
    np.testing.assert_allclose(rec.loop.q[-1], arm.q)
    m = rec.metrics()
    assert m["recovery_status"] == "recovered" and m["recovery_steps"] == rec.steps


def test_a_safe_start_needs_no_step(world, toy_arm, problem, space):
    q0 = world.q_start
    assert space.check(q0).valid
    arm, rec = _recover(toy_arm, problem, space, q0)
    assert rec.status == "not_needed" and rec.steps == 0 and rec.motion_rad == 0.0
    np.testing.assert_array_equal(arm.q, q0)


def test_a_start_deep_inside_with_no_budget_is_unrecoverable(world, toy_arm, problem, space):
    q0 = _start(space, -40.0, -10.0)
    arm, rec = _recover(toy_arm, problem, space, q0, RecoverySettings(max_steps=2))
    assert rec.status == "unrecoverable" and not rec.ok and rec.steps <= 2
    assert "after 2 steps" in rec.reason
    assert not space.check(arm.q).valid


def test_a_start_where_the_memory_predicts_nothing_is_unrecoverable(world, toy_arm, problem):
    # A space that knows only a tiny ball of joint space: every other start is "outside".
    space = VisualMotorSpace.from_problem(problem, UVSPlannerSettings(
        k=30, exploration_radius=1e-3))
    q0 = np.array([0.31, 0.27, -0.2])
    arm, rec = _recover(toy_arm, problem, space, q0)
    assert rec.status == "unrecoverable" and rec.steps == 0 and "outside" in rec.reason


def test_plan_and_servo_recovers_then_plans(world, toy_arm, problem, space):
    q0 = _start(space, 2.0, 8.0, seed=1)
    q_goal = world.q_goal
    dt, do = world.clean
    kept = toy_arm(q0)
    off = plan_and_servo(kept, kept, VisualMotorProblem(dt.copy(), [do.copy()], world.lower,
                                                        world.upper, world.image),
                         world.target_features(q_goal), planner=FAST, qp=QP, q_goal=q_goal,
                         rng=0, recover=False)
    assert off.status == "no_plan" and off.plan.status == "invalid_start"
    assert off.recovery is None
    arm = toy_arm(q0)
    res = plan_and_servo(arm, arm, VisualMotorProblem(dt.copy(), [do.copy()], world.lower,
                                                      world.upper, world.image),
                         world.target_features(q_goal), planner=FAST, qp=QP, q_goal=q_goal,
                         rng=0)
    assert res.recovery is not None and res.recovery.status == "recovered"
    assert res.plan.solved and res.status != "no_plan"
    # Following starts where the recovery ended.
    np.testing.assert_allclose(res.q[0], res.recovery.loop.q[-1])
    assert "unrecoverable_start" in FOLLOW_STATUSES


def test_plan_and_servo_says_when_the_start_cannot_be_recovered(world, toy_arm, problem, space):
    q0 = _start(space, -40.0, -10.0)
    dt, do = world.clean
    arm = toy_arm(q0)
    res = plan_and_servo(arm, arm, VisualMotorProblem(dt.copy(), [do.copy()], world.lower,
                                                      world.upper, world.image),
                         world.target_features(world.q_goal), planner=FAST, qp=QP,
                         q_goal=world.q_goal, rng=0, recovery=RecoverySettings(max_steps=1))
    assert res.status == "unrecoverable_start" and res.plan.status == "invalid_start"
    assert "could not be recovered" in res.reason


@pytest.mark.parametrize(("kwargs", "error", "match"), [
    ({"max_steps": 0}, InputError, "max_steps"),
    ({"extra_px": -1.0}, InputError, "extra_px"),
    ({"stall_steps": 1.5}, (InputError, InputTypeError), "stall_steps"),
])
def test_bad_recovery_settings_name_the_setting(kwargs, error, match):
    with pytest.raises(error, match=match):
        RecoverySettings(**kwargs)
