"""The local detour round an obstacle with no memory, back onto the plan.

On the synthetic world of conftest.py (its target memory only: free space is the image border
and the joint limits), a straight plan crosses a ball of joint space that a further check
forbids (a stand-in for a new obstacle's predicted image); the detour must avoid it and
rejoin the plan.
"""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.planning import UVSPlannerSettings, VisualMotorSpace
from uvsopt.planning.detour import DetourSettings, detour
from uvsopt.planning.result import Plan

CENTRE = np.array([0.0, 0.0, 0.0])
RADIUS = 0.08


@pytest.fixture(scope="module")
def space(world):
    dt, _ = world.clean
    return VisualMotorSpace.from_databases(dt, [], world.lower, world.upper, world.image,
                                           UVSPlannerSettings(k=30))


def straight_plan(space, a, b, n=13):
    q = np.linspace(a, b, n)
    states = [space.state(x) for x in q]
    assert all(s is not None for s in states)
    return Plan(status="exact_solution", q=q, s=np.array([s.f for s in states]),
                J=np.array([s.J for s in states]), s_obstacles=(), J_obstacles=(), q_goal=q[-1],
                planning_time=0.0, search_time=0.0, shortcut_time=0.0, iterations=0,
                tree_sizes=(0, 0), raw_waypoints=n, trees=(), planner="test")


def ball_free(q, s):
    return float(np.linalg.norm(q - CENTRE)) > RADIUS


def test_the_detour_avoids_the_new_obstacle_and_rejoins_the_plan(space):
    old = straight_plan(space, np.array([-0.3, 0.0, 0.0]), np.array([0.3, 0.0, 0.0]))
    checked = space.with_checks([ball_free])
    assert any(checked.state(x) is None for x in old.q)  # the old plan is unsafe
    q_now = old.q[2]
    rejoin = [k for k in range(3, old.n_waypoints - 1) if checked.state(old.q[k]) is not None
              and old.q[k][0] > CENTRE[0] + RADIUS]
    new = detour(checked, old, q_now, rejoin, DetourSettings(max_checks=2000), rng=0)
    assert new is not None and new.solved and new.planner == "detour"
    assert np.allclose(new.q[0], q_now)
    assert np.allclose(new.q[-1], old.q[-1])  # the same goal
    # It ends with the old plan's rest from one of the rejoin waypoints (the shortest path).
    assert any(np.allclose(new.q[-(old.n_waypoints - k):], old.q[k:]) for k in rejoin)
    # Every state of the new path (edges sampled finely) keeps out of the ball.
    for a, b in zip(new.q[:-1], new.q[1:], strict=True):
        for u in np.linspace(0, 1, 11):
            assert np.linalg.norm(a + u * (b - a) - CENTRE) > RADIUS - 1e-9
    # Its predictions are the space's at its joints.
    for i in (1, len(new.q) // 2):
        st = checked.state(new.q[i])
        assert np.allclose(new.s[i], st.f[: len(new.s[i])])
        assert new.J.shape[1:] == old.J.shape[1:]
    assert 0 < new.iterations <= 2000


def test_no_detour_within_the_budget_or_round_a_wall(space):
    old = straight_plan(space, np.array([-0.3, 0.0, 0.0]), np.array([0.3, 0.0, 0.0]))
    checked = space.with_checks([ball_free])
    rejoin = [9, 10]
    assert detour(checked, old, old.q[2], rejoin, DetourSettings(max_checks=3), rng=0) is None
    # A wall across joint 0: every path from q0 < 0 to q0 > 0 crosses it.
    wall = space.with_checks([lambda q, s: abs(q[0]) > 0.05])
    assert detour(wall, old, old.q[2], rejoin, DetourSettings(), rng=0) is None
    # An invalid start has no detour.
    assert detour(checked, old, CENTRE, rejoin, DetourSettings(), rng=0) is None


def test_the_search_is_deterministic_and_bounded_by_checks(space):
    old = straight_plan(space, np.array([-0.3, 0.0, 0.0]), np.array([0.3, 0.0, 0.0]))
    checked = space.with_checks([ball_free])
    a = detour(checked, old, old.q[2], [9], DetourSettings(max_checks=2000), rng=3)
    b = detour(checked, old, old.q[2], [9], DetourSettings(max_checks=2000), rng=3)
    assert a is not None and b is not None
    assert np.array_equal(a.q, b.q) and a.iterations == b.iterations


@pytest.mark.parametrize("kw", [{"radii": ()}, {"radii": (-0.1,)}, {"max_checks": 0},
                                {"n_random": -1}, {"resolution": 0.0}])
def test_bad_settings_are_refused(kw):
    with pytest.raises(ValueError):
        DetourSettings(**kw)


def ball_screen(q, s):
    return np.linalg.norm(q - CENTRE, axis=1) > RADIUS


def test_the_batched_screen_gives_the_same_detour_as_the_checks_one_by_one(space):
    old = straight_plan(space, np.array([-0.3, 0.0, 0.0]), np.array([0.3, 0.0, 0.0]))
    checked = space.with_checks([ball_free])
    plain = detour(checked, old, old.q[2], [9, 10], DetourSettings(max_checks=2000), rng=0)
    screened = detour(checked, old, old.q[2], [9, 10], DetourSettings(max_checks=2000), rng=0,
                      screen=ball_screen)
    assert plain is not None and screened is not None
    assert np.array_equal(plain.q, screened.q) and plain.iterations == screened.iterations
    for a, b in zip(screened.q[:-1], screened.q[1:], strict=True):
        for u in np.linspace(0, 1, 11):
            assert np.linalg.norm(a + u * (b - a) - CENTRE) > RADIUS - 1e-9
    # A screen that passes nothing leaves nothing to check.
    assert detour(checked, old, old.q[2], [9, 10], rng=0,
                  screen=lambda q, s: np.zeros(len(q), bool)) is None
