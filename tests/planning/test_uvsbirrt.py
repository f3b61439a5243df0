"""UVSBiRRT, UVSRRT, the feature predictor and the planning space.

Known answers come from exactly linear visual-motor maps; the planning tests judge every path
against the true maps of the synthetic world in conftest.py (the planner sees only databases).
"""

from __future__ import annotations

import numpy as np
import ompl.base as ob
import ompl.geometric as og
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uvsopt.constraints import violations
from uvsopt.errors import InputError, InputTypeError
from uvsopt.memory import VisualMotorDatabase
from uvsopt.planning import (
    PLAN_STATUSES,
    UVSRRT,
    FeaturePredictor,
    UVSBiRRT,
    UVSPlannerSettings,
    VisualMotorSpace,
    plan,
)
from uvsopt.planning import ompl_adapter as oa

# Small neighbourhoods keep the 1,200-sample test world fast and local.
FAST = UVSPlannerSettings(k=30)

# Ground-truth slack (pixels) of the dense segment checks: the planner guarantees the margins of
# its *predicted* features; the truth differs by the prediction error (about 1 px here) plus at
# most max_image_step between checked steps (the source's zeta is a safety distance, not the limit).
SLACK = 3.0


def linear_databases(n=400, seed=0):
    """Target and obstacle databases of exactly linear maps s = a + A q, o = b + B q."""
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-1, 1, (n, 2))
    A = np.array([[100.0, 20.0], [-30.0, 90.0], [60.0, -40.0], [10.0, 120.0]])
    B = np.array([[150.0, 0.0], [0.0, 140.0], [150.0, 10.0], [5.0, 140.0]])
    a = np.array([300.0, 250.0, 350.0, 260.0])
    b = np.array([100.0, 100.0, 160.0, 110.0])
    dt = VisualMotorDatabase(2, 4)
    dt.extend(Q, a + Q @ A.T)
    do = VisualMotorDatabase(2, 4)
    do.extend(Q, b + Q @ B.T)
    return dt, do, (a, A, b, B)


@pytest.fixture(scope="module")
def spaces(world):
    """Planning spaces over the world's databases, shared so their estimate caches fill once."""
    return {
        name: VisualMotorSpace.from_databases(dbs[0], [dbs[1]], world.lower, world.upper,
                                              world.image, FAST)
        for name, dbs in (("clean", world.clean), ("outliers", world.outliers),
                          ("band", world.band))
    }


def assert_path_free(world, result, band=False):
    """Every waypoint and every segment (11 points each) is free in the true world."""
    assert result.q.shape[0] >= 2
    worst_fov = worst_vov = np.inf
    for a, b in zip(result.q[:-1], result.q[1:], strict=True):
        for t in np.linspace(0.0, 1.0, 11):
            q = a + t * (b - a)
            v = world.true_violations(q, band=band, slack=SLACK)
            assert not v.any, f"true violation at q = {q}: {v}"
            worst_fov = min(worst_fov, v.min_fov_margin)
            worst_vov = min(worst_vov, v.min_vov_margin)
    return worst_fov, worst_vov


# ------------------------------------------------------------------------------- prediction


def test_prediction_is_exact_on_a_linear_map():
    dt, do, (a, A, b, B) = linear_databases()
    pred = FeaturePredictor(dt, [do], k=20)
    rng = np.random.default_rng(3)
    for q in rng.uniform(-0.8, 0.8, (20, 2)):
        p = pred.predict(q)
        assert p.ok
        np.testing.assert_allclose(p.s, a + A @ q, atol=1e-7)
        np.testing.assert_allclose(p.J, A, atol=1e-7)
        np.testing.assert_allclose(p.s_obstacles[0], b + B @ q, atol=1e-7)
        np.testing.assert_allclose(p.J_obstacles[0], B, atol=1e-7)


@settings(max_examples=25, deadline=None)
@given(idx=st.integers(0, 399))
def test_prediction_at_a_sample_is_its_robust_reading(idx):
    dt, do, _ = linear_databases()
    pred = FeaturePredictor(dt, [do], k=20)
    s_rob, J_rob, ok = pred.sample_estimates(np.array([idx]))
    p = pred.predict(dt.q[idx])
    assert ok[0] and p.ok
    np.testing.assert_array_equal(np.concatenate([p.s, p.s_obstacles[0]]), s_rob[0])
    # Clean readings have no outliers: the robust reading is the reading.
    np.testing.assert_allclose(s_rob[0, :4], dt.s[idx], atol=1e-9)


def test_prediction_replaces_a_corrupted_reading():
    dt, _, (a, A, _, _) = linear_databases()
    s = np.array(dt.s)
    s[7, 0] += 100.0  # type 2: offset
    s[9, 2:4] = np.nan  # type 1: lost
    bad = VisualMotorDatabase(2, 4)
    bad.extend(dt.q, s)
    pred = FeaturePredictor(bad, k=20)
    for i in (7, 9):
        np.testing.assert_allclose(pred.predict(dt.q[i]).s, a + A @ dt.q[i], atol=1e-6)


def test_predictions_beside_failed_fits_are_finite():
    # Point 1 is never tracked where q0 > 0.5: fits deep in there fail, those near the border
    # do not, and predictions along the border blend both kinds of neighbour.
    dt, _, (a, A, _, _) = linear_databases(n=800)
    Q, S = np.asarray(dt.q), np.array(dt.s)
    S[Q[:, 0] > 0.5, 2:4] = np.nan
    db = VisualMotorDatabase(2, 4)
    db.extend(Q, S)
    pred = FeaturePredictor(db, k=20)
    _, _, ok = pred.sample_estimates(np.arange(len(db)))
    assert not ok.all() and ok.any()
    rng = np.random.default_rng(8)
    n_ok = 0
    for q in np.column_stack([rng.uniform(0.4, 0.9, 200), rng.uniform(-0.9, 0.9, 200)]):
        p = pred.predict(q)
        if p.ok:
            n_ok += 1
            assert np.isfinite(p.s).all() and np.isfinite(p.J).all()
            np.testing.assert_allclose(p.s, a + A @ q, atol=1e-6)
    assert n_ok > 50


def test_prediction_outside_the_explored_region_is_refused():
    dt, do, _ = linear_databases()
    pred = FeaturePredictor(dt, [do], k=20, exploration_radius=0.2)
    far = pred.predict([1.5, 0.0])  # 0.5 rad beyond the sampled box
    assert far.status == "outside" and not far.ok
    assert np.isnan(far.s).all()
    assert far.nearest_distance > 0.2
    space = VisualMotorSpace(pred, [-2, -2], [2, 2], (640, 480))
    assert not space.is_valid([1.5, 0.0])
    assert space.check([1.5, 0.0]).reason == "outside"


def test_default_radius_scales_with_the_neighbourhood():
    dt, _, _ = linear_databases(n=400)
    small = FeaturePredictor(dt, k=10).exploration_radius
    large = FeaturePredictor(dt, k=100).exploration_radius
    # Uniform samples in 2-D: the K-neighbourhood radius grows like sqrt(K).
    assert 0.0 < small < large
    assert large / small == pytest.approx(np.sqrt(100 / 10), rel=0.3)


def test_space_check_agrees_with_violations_on_the_predicted_features(world, spaces):
    space = spaces["clean"]
    rng = np.random.default_rng(4)
    for q in rng.uniform(-0.9, 0.9, (30, 3)):
        c = space.check(q)
        if c.violations is None:
            continue
        p = c.prediction
        v = violations(p.s, p.s_obstacles, world.image, 10.0, 10.0, q=q, lower=world.lower,
                       upper=world.upper, joint_margin=0.05)
        assert c.valid == (not v.any)
        assert space.is_valid(q) == c.valid


def test_an_obstacle_out_of_view_is_no_obstacle(world, spaces):
    q = np.array([0.9, 0.0, 0.0])  # the obstacle's image is entirely right of the image
    assert (world.obstacle_features(q)[0::2] > world.image[0]).all()
    assert not world.true_violations(q).any
    c = spaces["clean"].check(q)
    # Vertices seen by some neighbours are extrapolated (off the image, where they are); the
    # others are untracked, and an obstacle with an untracked vertex is not checked.
    o = c.prediction.s_obstacles[0]
    assert np.isnan(o).any()
    assert (o[0::2][np.isfinite(o[0::2])] > world.image[0]).all()
    assert np.isfinite(c.prediction.s).all()
    assert c.valid and c.reason == "free"
    assert c.violations.n_untracked_obstacles == 1


@pytest.mark.parametrize(("known_u", "reason"), [(320.0, "untracked"), (-500.0, "free")])
def test_an_obstacle_with_a_vertex_never_seen_is_checked_only_when_out_of_view(known_u, reason):
    dt, _, _ = linear_databases()
    Q = np.asarray(dt.q)
    # A line obstacle whose second vertex was never tracked; its first sits near known_u.
    o = np.column_stack([known_u + 10 * Q[:, 0], 100 + 10 * Q[:, 1], np.full((len(Q), 2),
                                                                             np.nan)])
    do = VisualMotorDatabase(2, 4)
    do.extend(Q, o)
    space = VisualMotorSpace(FeaturePredictor(dt, [do], k=20), [-1.5, -1.5], [1.5, 1.5],
                             (640, 480))
    c = space.check([0.1, 0.1])
    assert np.isnan(c.prediction.s_obstacles[0][2:]).all()
    assert c.reason == reason and c.valid == (reason == "free")


def test_occupied_labels_match_the_truth_on_most_samples(world, spaces):
    dt, _ = world.clean
    occupied = spaces["clean"].occupied()
    truth = np.array([world.true_violations(q).any for q in dt.q])
    assert occupied.shape == (len(dt),)
    assert occupied.any() and not occupied.all()
    # Free where the truth is occupied: only where a noisy reading sits on a margin's boundary.
    assert np.mean(~occupied & truth) < 0.005
    # Occupied where the truth is free: also where the obstacle is partly out of view and the
    # memory cannot vouch for the occlusion (conservative by design).
    assert np.mean(occupied & ~truth) < 0.05


# ------------------------------------------------------------------------------- input checks


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"max_iterations": 0}, InputError, "max_iterations"),
        ({"gain": -1.0}, InputError, "gain"),
        ({"epsilon": 0.0}, InputError, "epsilon"),
        ({"k": 2.5}, InputTypeError, "k must be an int"),
        ({"estimator": "tukey"}, InputError, "estimator"),
        ({"metric": "cosine"}, InputError, "metric"),
        ({"goal_bias": 1.5}, InputError, "goal_bias"),
        ({"shortcut": 1}, InputTypeError, "shortcut"),
        ({"exploration_radius": -0.1}, InputError, "exploration_radius"),
        ({"goal": {"tol": 1}}, InputTypeError, "GoalSettings"),
    ],
)
def test_bad_settings_name_the_setting(kwargs, error, match):
    with pytest.raises(error, match=match):
        UVSPlannerSettings(**kwargs)


def test_misaligned_obstacle_database_is_refused():
    dt, do, _ = linear_databases()
    other = VisualMotorDatabase(2, 4)
    other.extend(np.asarray(do.q)[::-1], np.asarray(do.s)[::-1])
    with pytest.raises(InputError, match=r"obstacle_dbs\[0\] must be aligned on q"):
        FeaturePredictor(dt, [other])
    with pytest.raises(InputTypeError, match="wrap one in a list"):
        FeaturePredictor(dt, do)


def test_bad_plan_inputs_name_the_argument(world):
    dt, do = world.clean
    with pytest.raises(InputError, match=r"q_start must have shape \(3,\)"):
        plan(dt, [do], [0.0, 0.0], world.target_features(world.q_goal), world.lower,
             world.upper, world.image, FAST)
    with pytest.raises(InputError, match="s_goal"):
        plan(dt, [do], world.q_start, np.full(8, np.nan), world.lower, world.upper,
             world.image, FAST)
    with pytest.raises(InputError, match="algorithm"):
        plan(dt, [do], world.q_start, world.target_features(world.q_goal), world.lower,
             world.upper, world.image, FAST, algorithm="prm")


# ------------------------------------------------------------------------------- planning


def test_the_direct_path_occludes(world):
    # The problem is worth planning: the straight joint path covers the target.
    qs = np.linspace(world.q_start, world.q_goal, 100)
    assert not world.true_violations(world.q_start).any
    assert not world.true_violations(world.q_goal).any
    assert any(world.true_violations(q).vov for q in qs)


def test_uvsbirrt_finds_an_occlusion_free_path(world, spaces):
    dt, do = world.clean
    s_goal = world.target_features(world.q_goal)
    result = plan(dt, [do], world.q_start, s_goal, world.lower, world.upper, world.image, FAST,
                  rng=0, space=spaces["clean"])
    assert result.status == "exact_solution" and result.solved
    assert result.planner == "UVSBiRRT"
    np.testing.assert_array_equal(result.q[0], world.q_start)
    np.testing.assert_array_equal(result.q[-1], result.q_goal)
    assert np.abs(result.q_goal - world.q_goal).max() < 0.02
    assert_path_free(world, result)
    # Waypoints carry what the servo needs, and the predictions are close to the truth.
    W = result.n_waypoints
    assert result.s.shape == (W, 8) and result.J.shape == (W, 8, 3)
    assert result.s_obstacles[0].shape == (W, 6) and result.J_obstacles[0].shape == (W, 6, 3)
    assert np.abs(result.s - world.target_features(result.q)).max() < 3.0
    assert np.abs(result.s_obstacles[0] - world.obstacle_features(result.q)).max() < 3.0
    assert result.planning_time > 0 and result.total_time >= result.planning_time
    assert sum(result.tree_sizes) == sum(t[0].shape[0] for t in result.trees)


def test_outliers_in_a_fifth_of_the_database_do_not_break_it(world, spaces):
    dt, do = world.outliers
    s_goal = world.target_features(world.q_goal)
    result = plan(dt, [do], world.q_start, s_goal, world.lower, world.upper, world.image, FAST,
                  rng=1, space=spaces["outliers"])
    assert result.status == "exact_solution"
    assert np.abs(result.q_goal - world.q_goal).max() < 0.03
    assert_path_free(world, result)


def test_single_tree_uvsrrt_finds_a_free_path(world, spaces):
    dt, do = world.clean
    result = plan(dt, [do], world.q_start, world.target_features(world.q_goal), world.lower,
                  world.upper, world.image, FAST, algorithm="uvsrrt", rng=2,
                  space=spaces["clean"])
    assert result.status == "exact_solution"
    assert result.planner == "UVSRRT" and result.tree_sizes[1] == 0
    assert_path_free(world, result)


def test_joint_metric_also_plans(world, spaces):
    dt, do = world.clean
    settings_ = UVSPlannerSettings(k=30, metric="joint")
    result = plan(dt, [do], world.q_start, world.target_features(world.q_goal), world.lower,
                  world.upper, world.image, settings_, rng=3, space=spaces["clean"])
    assert result.status == "exact_solution"
    assert_path_free(world, result)


def test_same_seed_same_path(world, spaces):
    dt, do = world.clean
    s_goal = world.target_features(world.q_goal)
    runs = [
        plan(dt, [do], world.q_start, s_goal, world.lower, world.upper, world.image, FAST, rng=7)
        for _ in range(2)
    ]
    assert runs[0].solved
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_array_equal(runs[0].s, runs[1].s)
    assert runs[0].tree_sizes == runs[1].tree_sizes
    # On the shared space, whose caches other tests filled in other batches, the same search
    # to rounding.
    warm = plan(dt, [do], world.q_start, s_goal, world.lower, world.upper, world.image, FAST,
                rng=7, space=spaces["clean"])
    assert warm.tree_sizes == runs[0].tree_sizes
    np.testing.assert_allclose(warm.q, runs[0].q, rtol=0, atol=1e-9)


def test_shortcuts_never_lengthen_the_path(world, spaces):
    dt, do = world.clean
    s_goal = world.target_features(world.q_goal)
    kwargs = dict(rng=11, space=spaces["clean"])
    raw = plan(dt, [do], world.q_start, s_goal, world.lower, world.upper, world.image,
               UVSPlannerSettings(k=30, shortcut=False), **kwargs)
    short = plan(dt, [do], world.q_start, s_goal, world.lower, world.upper, world.image,
                 UVSPlannerSettings(k=30, shortcut_attempts=40), **kwargs)
    assert raw.solved and short.solved
    # The search is the same (shortcuts draw after it); only the path is shortened.
    assert raw.tree_sizes == short.tree_sizes
    assert short.raw_waypoints == raw.n_waypoints

    def length(p):
        return np.linalg.norm(np.diff(p.s, axis=0), axis=1).sum()

    assert length(short) <= length(raw) + 1e-9
    assert_path_free(world, short)


def test_disconnected_free_space_fails_without_an_exception(world, spaces):
    dt, do = world.band
    q_goal = np.array([0.6, 0.0, 0.0])
    result = plan(dt, [do], world.q_start, world.target_features(q_goal), world.lower,
                  world.upper, world.image, UVSPlannerSettings(k=30, max_iterations=60),
                  q_goal=q_goal, rng=0, space=spaces["band"])
    assert result.status == "failure"
    assert result.n_waypoints == 0 and result.q.shape == (0, 3)
    assert result.iterations == 60


def test_occluded_goal_is_an_invalid_goal(world, spaces):
    dt, do = world.clean
    q_goal = np.array([0.15, 0.0, 0.0])  # the obstacle covers a top corner of the target
    assert world.true_violations(q_goal).vov
    result = plan(dt, [do], world.q_start, world.target_features(q_goal), world.lower,
                  world.upper, world.image, FAST, rng=0, space=spaces["clean"])
    assert result.status == "invalid_goal"
    assert result.goal is not None  # the estimate is reported even so
    assert result.n_waypoints == 0


def test_occluded_start_is_an_invalid_start(world, spaces):
    dt, do = world.clean
    q_start = np.array([-0.15, 0.0, 0.0])
    assert world.true_violations(q_start).vov
    result = plan(dt, [do], q_start, world.target_features(world.q_goal), world.lower,
                  world.upper, world.image, FAST, q_goal=world.q_goal, rng=0,
                  space=spaces["clean"])
    assert result.status == "invalid_start"
    assert set(PLAN_STATUSES) >= {result.status}


# ------------------------------------------------------------------------------- OMPL


def _simple_setup(world, space, planner_cls=UVSBiRRT, max_iterations=2000, rng=0):
    state_space = oa.joint_state_space(world.lower, world.upper)
    ss = og.SimpleSetup(state_space)
    ss.setStateValidityChecker(oa.validity_checker(space.is_valid, 3))
    si = ss.getSpaceInformation()
    planner = planner_cls(si, space, UVSPlannerSettings(k=30, max_iterations=max_iterations),
                          rng=rng)
    ss.setPlanner(planner)
    return ss, si, planner, state_space


def test_runs_under_simple_setup_and_reports_both_trees(world, spaces):
    oa.quiet()
    ss, si, planner, state_space = _simple_setup(world, spaces["clean"])
    q_goal = np.array([0.6, 0.05, 0.2])
    ss.setStartAndGoalStates(oa.new_state(si, world.q_start), oa.new_state(si, q_goal))
    status = ss.solve(ob.timedPlannerTerminationCondition(10.0))
    assert status.getStatus() == ob.PlannerStatus.EXACT_SOLUTION
    assert ss.haveExactSolutionPath()
    result = planner.result
    path = ss.getSolutionPath()
    Q = np.array([oa.state_values(path.getState(i), 3) for i in range(path.getStateCount())])
    np.testing.assert_allclose(Q, result.q)
    data = ob.PlannerData(si)
    planner.getPlannerData(data)
    n_a, n_b = result.tree_sizes
    assert n_a > 0 and n_b > 0
    assert data.numVertices() == n_a + n_b
    assert data.numEdges() == n_a + n_b - 2  # two trees
    assert data.numStartVertices() == 1 and data.numGoalVertices() == 1
    tags = {data.getVertex(i).getTag() for i in range(data.numVertices())}
    assert tags == {1, 2}
    np.testing.assert_allclose(
        oa.state_values(data.getVertex(data.getStartIndex(0)).getState(), 3), world.q_start
    )
    ss.clear()
    assert planner.result is None
    del ss, si, planner, state_space, path, data


def test_a_10_ms_termination_condition_times_out(world, spaces):
    oa.quiet()
    ss, si, planner, state_space = _simple_setup(world, spaces["band"], max_iterations=10**6)
    q_goal = np.array([0.6, 0.0, 0.0])
    ss.setStartAndGoalStates(oa.new_state(si, world.q_start), oa.new_state(si, q_goal))
    status = ss.solve(ob.timedPlannerTerminationCondition(0.01))
    assert status.getStatus() == ob.PlannerStatus.TIMEOUT
    assert planner.result.status == "timeout"
    assert planner.result.planning_time < 1.0
    assert not ss.haveExactSolutionPath()
    del ss, si, planner, state_space


def test_an_invalid_start_state_is_reported_by_status(world, spaces):
    oa.quiet()
    ss, si, planner, state_space = _simple_setup(world, spaces["clean"], planner_cls=UVSRRT)
    q_start = np.array([-0.15, 0.0, 0.0])
    ss.setStartAndGoalStates(oa.new_state(si, q_start), oa.new_state(si, world.q_goal))
    status = ss.solve(ob.timedPlannerTerminationCondition(1.0))
    assert status.getStatus() == ob.PlannerStatus.INVALID_START
    assert planner.result.status == "invalid_start"
    del ss, si, planner, state_space


def test_planner_checks_its_arguments(world, spaces):
    si = ob.SpaceInformation(oa.joint_state_space(np.array([-1.0, -1]), np.array([1.0, 1])))
    with pytest.raises(InputError, match="one dimension per joint"):
        UVSBiRRT(si, spaces["clean"])
    with pytest.raises(InputTypeError, match="space must be a VisualMotorSpace"):
        UVSBiRRT(si, object())


# ------------------------------------------------------------------------------- step bound


@pytest.mark.parametrize(
    ("motion", "expected"),
    [
        # Target point 0 moves 10 px: halved to 5 px.
        ([6.0, 8.0, 0.0, 0.0], 0.5),
        # Small motion: untouched.
        ([1.0, 0.0, 0.0, 1.0], 1.0),
        # Target still, obstacle vertex moves 40 px: relative motion capped at 2 x 5 px.
        ([0.0, 0.0, 0.0, 0.0, 40.0, 0.0, 0.0, 0.0], 10.0 / 40.0),
        # Target and obstacle move together by 8 px: only the target's bound applies.
        ([8.0, 0.0, 8.0, 0.0, 8.0, 0.0, 8.0, 0.0], 5.0 / 8.0),
    ],
)
def test_step_scale_bounds_target_and_relative_motion(motion, expected):
    from uvsopt.planning.search import _image_step_scale

    motion = np.array(motion)
    scale = _image_step_scale(motion, 4, 5.0)
    assert scale == pytest.approx(expected)
    pts = (scale * motion).reshape(-1, 2)
    assert np.linalg.norm(pts[:2], axis=1).max() <= 5.0 + 1e-12
    if len(pts) > 2:
        rel = pts[:2, None] - pts[None, 2:]
        assert np.linalg.norm(rel, axis=-1).max() <= 10.0 + 1e-12


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"q_lower": [1.0, -1.0], "q_upper": [-1.0, 1.0]}, "q_lower must be < q_upper"),
        ({"q_lower": [-1.0], "q_upper": [1.0]}, r"q_lower must have shape \(2,\)"),
        ({"image_size": (640, 0)}, "image_size"),
        ({"joint_margin": 1.5}, "joint_margin"),
        ({"zeta_fov": -1.0}, "zeta_fov"),
    ],
)
def test_bad_space_inputs_name_the_argument(kwargs, match):
    dt, do, _ = linear_databases()
    args = {"q_lower": [-1.0, -1.0], "q_upper": [1.0, 1.0], "image_size": (640, 480)}
    args.update(kwargs)
    pred = FeaturePredictor(dt, [do], k=20)
    with pytest.raises(InputError, match=match):
        VisualMotorSpace(pred, args.pop("q_lower"), args.pop("q_upper"), args.pop("image_size"),
                         **args)


def test_a_goal_that_is_not_a_goal_state_is_reported_by_status(world, spaces, caplog):
    oa.quiet()
    ss, si, planner, state_space = _simple_setup(world, spaces["clean"])
    ss.setStartState(oa.new_state(si, world.q_start))
    goals = ob.GoalStates(si)
    goals.addState(oa.new_state(si, world.q_goal))
    ss.setGoal(goals)
    status = ss.solve(ob.timedPlannerTerminationCondition(1.0))
    assert status.getStatus() == ob.PlannerStatus.UNRECOGNIZED_GOAL_TYPE
    assert planner.result is None
    assert "needs a GoalState" in caplog.text
    del ss, si, planner, state_space, goals


def test_a_problem_object_plans_as_the_earlier_signature_does(world):
    from uvsopt.problem import VisualMotorProblem

    dt, do = world.clean
    s_goal = world.target_features(world.q_goal)
    problem = VisualMotorProblem(dt, [do], world.lower, world.upper, world.image,
                                 zeta_fov=FAST.zeta_fov, zeta_vov=FAST.zeta_vov,
                                 joint_margin=FAST.joint_margin)
    new = plan(problem, world.q_start, s_goal, FAST, rng=0)
    with pytest.warns(DeprecationWarning, match="VisualMotorProblem"):
        old = plan(dt, [do], world.q_start, s_goal, world.lower, world.upper, world.image, FAST,
                   rng=0)
    assert new.status == old.status == "exact_solution"
    np.testing.assert_array_equal(new.q, old.q)
    np.testing.assert_array_equal(new.s, old.s)
    # The problem's margins are the ones checked: a wider one changes what is free.
    wide = VisualMotorProblem(dt, [do], world.lower, world.upper, world.image, zeta_fov=1e4)
    assert not VisualMotorSpace.from_problem(wide, FAST).check(world.q_start).valid
    assert VisualMotorSpace.from_problem(problem, FAST).check(world.q_start).valid


@pytest.mark.parametrize("change, name", [
    ({"target_db": "not a database"}, "target_db"),
    ({"obstacle_dbs": "x"}, "obstacle_dbs"),
    ({"q_lower": [0.0, 0.0, 0.0], "q_upper": [0.0, 0.0, 0.0]}, "q_lower"),
    ({"image_size": (640, -1)}, "image_size"),
    ({"zeta_vov": -1.0}, "zeta_vov"),
    ({"q_upper": [1.0, 1.0]}, "q_upper"),
])
def test_a_problem_refuses_bad_input_naming_it(world, change, name):
    from uvsopt.problem import VisualMotorProblem

    dt, do = world.clean
    args = {"target_db": dt, "obstacle_dbs": [do], "q_lower": world.lower,
            "q_upper": world.upper, "image_size": world.image}
    args.update(change)
    with pytest.raises((ValueError, TypeError), match=name):
        VisualMotorProblem(**args)
