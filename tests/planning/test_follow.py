"""plan_and_servo and its parts: intermediate goals, following, statuses.

The closed-loop tests run on the synthetic world of conftest.py: an arm object implements the
loop's Arm and Camera protocols with the world's true maps plus tracker noise; the planner and
the servo see only the databases and those readings, and every executed step is judged against
the true maps.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uvsopt.control.loop import LoopSettings
from uvsopt.control.qp import QPSettings
from uvsopt.errors import InputError, InputTypeError
from uvsopt.planning import UVSPlannerSettings, VisualMotorSpace, plan
from uvsopt.planning.follow import (
    FOLLOW_STATUSES,
    FollowSettings,
    PlanAndServoResult,
    follow_plan,
    intermediate_goals,
    plan_and_servo,
)

FAST = UVSPlannerSettings(k=30)
# The loop's steps are bounded by the QP's dq_max; the image of the test world moves about
# 200 px/rad, so 0.05 rad steps move a point at most ~10 px.
QP = QPSettings(lam=0.3, dq_max=0.05)


@pytest.fixture(scope="module")
def space(world):
    dt, do = world.clean
    return VisualMotorSpace.from_databases(dt, [do], world.lower, world.upper, world.image, FAST)


def copies(pair):
    return pair[0].copy(), [pair[1].copy()]


# ------------------------------------------------------------------------------- goals


def test_intermediate_goals_of_a_straight_line():
    s = np.c_[np.arange(11) * 10.0, np.zeros(11)]  # one point moving 10 px per waypoint
    assert intermediate_goals(s, 30.0).tolist() == [3, 6, 9, 10]
    assert intermediate_goals(s, 5.0).tolist() == list(range(1, 11))  # never stands still
    assert intermediate_goals(s, 1000.0).tolist() == [10]
    assert intermediate_goals(s[:1], 10.0).size == 0


def test_a_detour_is_not_cut_short():
    # Out 60 px and back: goals are kept on the way out and back, so no waypoint of the detour
    # is farther than the spacing from the goal before it (the servo's chord cannot cut it).
    s = np.array([[0.0, 0.0], [20, 0], [40, 0], [60, 0], [40, 0], [20, 0], [0, 1]])
    assert intermediate_goals(s, 25.0).tolist() == [1, 2, 5, 6]


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 30), st.floats(1.0, 50.0), st.integers(0, 10**6))
def test_every_waypoint_between_goals_is_within_the_spacing(W, spacing, seed):
    rng = np.random.default_rng(seed)
    s = np.cumsum(rng.normal(0.0, 8.0, (W, 4)), axis=0)
    idx = intermediate_goals(s, spacing)
    assert idx[-1] == W - 1 and (np.diff(idx) > 0).all() and idx[0] >= 1
    prev = 0
    for j in idx:
        moved = np.linalg.norm((s[prev + 1 : j + 1] - s[prev]).reshape(-1, 2, 2), axis=2).max(1)
        # Only a single waypoint that alone moves farther may exceed the spacing.
        assert (moved[:-1] <= spacing).all() and (moved[-1] <= spacing or j == prev + 1)
        prev = j


# ------------------------------------------------------------------------------- the whole call


def test_plan_and_servo_reaches_the_goal_without_covering_the_target(world, toy_arm, space):
    arm = toy_arm(world.q_start)
    s_goal = world.target_features(world.q_goal)
    res = plan_and_servo(arm, arm, *copies(world.clean), s_goal, world.lower, world.upper,
                         world.image, planner=FAST, qp=QP, rng=0, space=space)
    assert isinstance(res, PlanAndServoResult)
    assert res.status == "converged" and res.converged, res.reason
    assert res.plan.solved and len(res.goals) >= 2 and res.skipped_goals == 0
    # The whole execution is one log: a row per step, the start first, the last at the goal.
    visited = np.array(arm.visited)
    np.testing.assert_allclose(res.q, visited)
    assert res.q.shape == (res.steps + 1, 3) and res.error_px.shape == (res.steps + 1,)
    assert res.segment[0] == 0 and res.segment[-1] == len(res.goals)
    assert (np.diff(res.segment) >= 0).all() and len(res.segments) == len(res.goals) + 1
    assert np.abs(arm.q - world.q_goal).max() < 0.01
    assert np.sqrt(np.mean((world.target_features(arm.q) - s_goal) ** 2)) < 1.0
    # Judged by the true maps: the target was never covered, the direct path would have been.
    margins = [world.true_violations(q).min_vov_margin for q in visited]
    assert min(margins) > 0.0
    assert res.planning_time > 0 and res.follow_time > 0
    assert res.total_time >= res.planning_time + res.follow_time


def test_the_memory_grows_only_when_asked(world, toy_arm, space):
    s_goal = world.target_features(world.q_goal)
    for grow in (True, False):
        dt, dos = copies(world.clean)
        n0 = len(dt)
        arm = toy_arm(world.q_start, seed=1)
        res = plan_and_servo(arm, arm, dt, dos, s_goal, world.lower, world.upper, world.image,
                             planner=FAST, qp=QP, rng=0, space=space, grow=grow)
        assert res.converged
        assert (len(dt) > n0) == grow and len(dos[0]) == len(dt)


def test_no_plan_leaves_the_arm_where_it_was(world, toy_arm, space):
    q_goal = np.array([0.15, 0.0, 0.0])  # the obstacle covers a corner of the target there
    arm = toy_arm(world.q_start)
    res = plan_and_servo(arm, arm, *copies(world.clean), world.target_features(q_goal),
                         world.lower, world.upper, world.image, planner=FAST, qp=QP, rng=0,
                         space=space)
    assert res.status == "no_plan" and "invalid_goal" in res.reason
    assert res.steps == 0 and len(arm.visited) == 1 and res.segments == []
    assert res.status in FOLLOW_STATUSES


def test_the_servo_keeps_the_planner_margins(world, toy_arm, space, monkeypatch):
    # The QP's own margins are replaced by the planner's, so both keep the same constraints.
    import uvsopt.planning.follow as follow

    built = []

    class Spy(follow.QPServo):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            built.append(self.settings)

    monkeypatch.setattr(follow, "QPServo", Spy)
    arm = toy_arm(world.q_start)
    planner = dataclasses.replace(FAST, zeta_vov=12.0, zeta_fov=11.0, joint_margin=0.04)
    res = plan_and_servo(arm, arm, *copies(world.clean), world.target_features(world.q_goal),
                         world.lower, world.upper, world.image, planner=planner,
                         qp=dataclasses.replace(QP, zeta_vov=30.0, influence_vov=60.0), rng=0)
    assert res.plan.solved
    (used,) = built
    assert (used.zeta_vov, used.zeta_fov, used.joint_margin) == (12.0, 11.0, 0.04)
    assert used.influence_vov == 60.0 and used.lam == QP.lam  # the rest is the caller's


def test_callbacks_count_the_steps_of_the_whole_execution(world, toy_arm, space):
    arm = toy_arm(world.q_start)
    seen = []
    res = plan_and_servo(arm, arm, *copies(world.clean), world.target_features(world.q_goal),
                         world.lower, world.upper, world.image, planner=FAST, qp=QP, rng=0,
                         space=space, callbacks=[lambda t, q, s: seen.append((t, q.copy()))])
    assert res.converged
    assert [t for t, _ in seen] == list(range(res.steps))
    np.testing.assert_allclose(np.array([q for _, q in seen]), res.q[1:])


def test_follow_plan_follows_a_plan_made_before(world, toy_arm, space):
    from uvsopt.control.loop import MemorySource
    from uvsopt.control.qp import QPServo

    dt, dos = copies(world.clean)
    s_goal = world.target_features(world.q_goal)
    p = plan(dt, dos, world.q_start, s_goal, world.lower, world.upper, world.image, FAST,
             rng=0, space=space)
    arm = toy_arm(world.q_start)
    servo = QPServo(3, 8, world.lower, world.upper, world.image, obstacle_sizes=[3], settings=QP)
    res = follow_plan(arm, arm, p, s_goal, MemorySource(dt, dos, k=30), servo)
    assert isinstance(res, PlanAndServoResult) and res.converged and res.plan is p
    assert res.planning_time == p.total_time
    assert min(world.true_violations(q).min_vov_margin for q in arm.visited) > 0.0


def test_follow_plan_refuses_an_unsolved_plan(world, toy_arm, space):
    from uvsopt.control.loop import MemorySource
    from uvsopt.control.qp import QPServo

    dt, do = world.clean
    q_goal = np.array([0.15, 0.0, 0.0])
    p = plan(dt, [do], world.q_start, world.target_features(q_goal), world.lower, world.upper,
             world.image, FAST, rng=0, space=space)
    assert not p.solved
    arm = toy_arm(world.q_start)
    servo = QPServo(3, 8, world.lower, world.upper, world.image, obstacle_sizes=[3])
    with pytest.raises(InputError, match="the_plan must be solved"):
        follow_plan(arm, arm, p, world.target_features(q_goal), MemorySource(dt, [do]), servo)
    with pytest.raises(InputTypeError, match="the_plan must be a uvsopt.Plan"):
        follow_plan(arm, arm, "plan", world.target_features(q_goal), MemorySource(dt, [do]),
                    servo)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"planner": "fast"}, InputTypeError, "planner must be a UVSPlannerSettings"),
        ({"qp": {}}, InputTypeError, "qp must be a QPSettings"),
        ({"follow": 3}, InputTypeError, "follow must be a FollowSettings"),
    ],
)
def test_bad_settings_name_the_argument(world, toy_arm, kwargs, error, match):
    arm = toy_arm(world.q_start)
    with pytest.raises(error, match=match):
        plan_and_servo(arm, arm, *copies(world.clean), world.target_features(world.q_goal),
                       world.lower, world.upper, world.image, **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"spacing_px": 0.0}, InputError, "spacing_px"),
        ({"pass_px": -1.0}, InputError, "pass_px"),
        ({"segment_steps": 0}, InputError, "segment_steps"),
        ({"segment_steps": 2.5}, InputTypeError, "segment_steps"),
        ({"final": {"max_steps": 10}}, InputTypeError, "final must be a uvsopt.LoopSettings"),
    ],
)
def test_bad_follow_settings_name_the_setting(kwargs, error, match):
    with pytest.raises(error, match=match):
        FollowSettings(**kwargs)


def test_follow_settings_keep_their_final_loop_settings():
    f = FollowSettings(final=LoopSettings(max_steps=50, tol_px=0.5))
    assert f.final.max_steps == 50 and f.final.tol_px == 0.5
