"""Goal-state estimation by virtual servoing on the target database (docs/method.md §5, (5.5))."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uvsopt.errors import InputError, InputTypeError
from uvsopt.memory import VisualMotorDatabase
from uvsopt.planning import (
    GOAL_STATUSES,
    FeaturePredictor,
    GoalSettings,
    estimate_goal_state,
)

A = np.array([[120.0, 10.0], [-20.0, 100.0], [90.0, -60.0], [15.0, 130.0]])
OFFSET = np.array([300.0, 240.0, 350.0, 260.0])


def linear_database(lo=-1.0, hi=1.0, n=600, seed=0) -> VisualMotorDatabase:
    rng = np.random.default_rng(seed)
    Q = rng.uniform(lo, hi, (n, 2))
    db = VisualMotorDatabase(2, 4)
    db.extend(Q, OFFSET + Q @ A.T)
    return db


LINEAR = linear_database()
LINEAR_PREDICTOR = FeaturePredictor(LINEAR, k=20)


@settings(max_examples=15, deadline=None)
@given(
    q_goal=st.tuples(st.floats(-0.8, 0.8), st.floats(-0.8, 0.8)),
    q_start=st.tuples(st.floats(-0.8, 0.8), st.floats(-0.8, 0.8)),
)
def test_a_linear_map_gives_the_goal_exactly(q_goal, q_start):
    q_goal = np.array(q_goal)
    est = estimate_goal_state(LINEAR, q_start, OFFSET + A @ q_goal,
                              settings=GoalSettings(tol=1e-3), predictor=LINEAR_PREDICTOR)
    assert est.status == "converged" and est.ok
    np.testing.assert_allclose(est.q_goal, q_goal, atol=1e-5)
    np.testing.assert_allclose(est.s, OFFSET + A @ q_goal, atol=1e-3)
    np.testing.assert_allclose(est.J, A, atol=1e-6)
    assert est.n_snaps == 0
    assert est.image_error <= 1e-3


def test_goal_on_the_synthetic_world_is_within_a_degree(world):
    q_goal = world.q_goal
    for dbs, tol in ((world.clean, 0.02), (world.outliers, 0.03)):
        est = estimate_goal_state(dbs[0], world.q_start, world.target_features(q_goal),
                                  q_lower=world.lower, q_upper=world.upper,
                                  settings=GoalSettings(k=30))
        assert est.status == "converged"
        assert np.abs(est.q_goal - q_goal).max() < tol  # 0.02 rad = 1.1 degrees
        assert est.image_error < 1.0


def test_a_lost_goal_point_is_left_out(world):
    s_goal = world.target_features(world.q_goal).copy()
    s_goal[2:4] = np.nan
    est = estimate_goal_state(world.clean[0], world.q_start, s_goal,
                              settings=GoalSettings(k=30))
    assert est.status == "converged"
    assert np.abs(est.q_goal - world.q_goal).max() < 0.03
    assert np.isfinite(est.s).all()


def test_a_goal_beyond_the_memory_snaps_and_does_not_converge():
    db = linear_database(lo=-0.5, hi=0.5, n=500)
    predictor = FeaturePredictor(db, k=20)
    est = estimate_goal_state(db, [0.0, 0.0], OFFSET + A @ np.array([1.2, 0.0]),
                              predictor=predictor)
    assert est.status in ("stalled", "max_iter")
    assert not est.ok
    assert est.n_snaps > 0
    # The best it can do is the edge of the memory (plus the radius it predicts beyond it).
    assert est.q_goal[0] <= 0.5 + predictor.exploration_radius
    assert est.q_goal[0] > 0.4
    assert est.image_error > 50.0


def two_islands() -> VisualMotorDatabase:
    """A linear world explored in two islands 1.5 rad apart (nothing stored between them)."""
    rng = np.random.default_rng(3)
    Q = np.vstack([rng.uniform(-0.3, 0.3, (300, 2)), rng.uniform(1.2, 1.8, (300, 2))])
    db = VisualMotorDatabase(2, 4)
    db.extend(Q, OFFSET + Q @ A.T)
    return db


def test_a_goal_on_the_other_island_is_found_by_a_restart_only():
    db = two_islands()
    predictor = FeaturePredictor(db, k=20)
    q_goal = np.array([1.55, 1.4])
    s_goal = OFFSET + A @ q_goal
    once = estimate_goal_state(db, [0.0, 0.0], s_goal, predictor=predictor,
                               settings=GoalSettings(tol=1e-3))
    assert not once.ok and once.restarts == 0
    assert np.abs(once.q_goal).max() < 0.3 + predictor.exploration_radius  # stuck on island 1
    again = estimate_goal_state(db, [0.0, 0.0], s_goal, predictor=predictor,
                                settings=GoalSettings(tol=1e-3, restarts=2))
    assert again.ok and again.restarts == 2
    np.testing.assert_allclose(again.q_goal, q_goal, atol=1e-5)
    assert again.iterations > once.iterations


def test_a_converged_first_estimate_is_not_restarted():
    est = estimate_goal_state(LINEAR, [0.0, 0.0], OFFSET + A @ np.array([0.3, -0.2]),
                              settings=GoalSettings(tol=1e-3, restarts=5),
                              predictor=LINEAR_PREDICTOR)
    assert est.ok and est.restarts == 0


def test_the_servo_stays_within_the_joint_limits():
    est = estimate_goal_state(LINEAR, [0.0, 0.0], OFFSET + A @ np.array([0.7, 0.0]),
                              q_lower=[-0.5, -0.5], q_upper=[0.5, 0.5],
                              predictor=LINEAR_PREDICTOR)
    assert np.all(np.abs(est.q_goal) <= 0.5 + 1e-12)
    assert est.status in GOAL_STATUSES and est.status != "converged"


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"s_goal": np.zeros(3)}, InputError, r"s_goal must have shape \(4,\)"),
        ({"s_goal": np.full(4, np.nan)}, InputError, "at least one tracked point"),
        ({"q_start": [0.0]}, InputError, "q_start"),
        ({"q_lower": [-1.0, -1.0]}, InputError, "given together"),
        ({"settings": {"tol": 1.0}}, InputTypeError, "GoalSettings"),
        ({"predictor": "memory"}, InputTypeError, "FeaturePredictor"),
    ],
)
def test_bad_inputs_name_the_argument(kwargs, error, match):
    args = {"q_start": [0.0, 0.0], "s_goal": OFFSET}
    args.update(kwargs)
    q_start, s_goal = args.pop("q_start"), args.pop("s_goal")
    with pytest.raises(error, match=match):
        estimate_goal_state(LINEAR, q_start, s_goal, **args)


def test_a_predictor_of_another_database_is_refused(world):
    with pytest.raises(InputError, match="predictor must be built on target_db"):
        estimate_goal_state(world.clean[0], world.q_start, world.target_features(world.q_goal),
                            predictor=LINEAR_PREDICTOR)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"gain": 0.0}, "gain"), ({"max_iter": 0}, "max_iter"), ({"estimator": "x"}, "estimator"),
     ({"restarts": -1}, "restarts")],
)
def test_bad_goal_settings_name_the_setting(kwargs, match):
    with pytest.raises(InputError, match=match):
        GoalSettings(**kwargs)
