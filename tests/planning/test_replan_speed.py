"""The faster re-plan paths against the one-state-at-a-time checks they replace.

A new obstacle's checks batched (a still one by ``free_batch``, a moving one's swept image by
:func:`hull_distances_batch`) must give :meth:`ObstacleModel.free`'s verdicts; a planning
space with batched further checks must label samples and judge states as one that calls the
checks state by state; the memory's sample labels shared by :meth:`VisualMotorSpace.with_checks`
must not change a plan made on it; :meth:`VisualMotorSpace.states_batch` is :meth:`state` row by
row; the follower's batched checks are its per-state checks.
"""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.constraints import signed_distance_unchecked
from uvsopt.planning import UVSPlannerSettings, VisualMotorSpace, plan
from uvsopt.planning.obstacle_model import (
    ObstacleModel,
    ObstacleModelSettings,
    hull_distances_batch,
    swept_polygon,
)
from uvsopt.planning.search import regrown
from uvsopt.problem import VisualMotorProblem

FAST = UVSPlannerSettings(k=30)


def test_hull_distances_are_the_swept_polygons_distances():
    rng = np.random.default_rng(3)
    B, V, m = 300, 4, 6
    centre = rng.uniform(100, 500, (B, 1, 2))
    poly = centre + rng.uniform(-40, 40, (B, V, 2))
    shift = rng.uniform(-60, 60, (B, 1, 2))  # swept_polygon keeps an unmoved polygon as it is
    cloud = np.concatenate([poly, poly + shift], axis=1)
    # Points near, inside and far from the hulls, and a lost (NaN) point.
    pts = centre + rng.uniform(-120, 120, (B, m, 2))
    pts[0, 1] = np.nan
    d, proper = hull_distances_batch(pts, cloud)
    assert proper.all()
    inside = 0
    for b in range(B):
        hull = swept_polygon(poly[b], np.tile(shift[b, 0], V), 1)
        for k in range(m):
            if np.isnan(pts[b, k]).any():
                assert np.isnan(d[b, k])
                continue
            want = signed_distance_unchecked(pts[b, k][None], hull).d[0]
            assert d[b, k] == pytest.approx(want, abs=1e-9), (b, k)
            inside += want < 0
    assert 0 < inside < B * m  # both sides were exercised


def test_a_hull_without_interior_is_reported():
    line = np.array([[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]])
    _, proper = hull_distances_batch(np.array([[[5.0, 0.0]]]), line)
    assert not proper[0]


def fitted_model(velocity: np.ndarray, horizon: int = 30) -> ObstacleModel:
    """A model of a square obstacle (4 vertices, 3 joints) fitted from exact readings."""
    J = np.array([[300.0, -40.0, 10.0], [20.0, 250.0, -30.0], [310.0, -35.0, 12.0],
                  [25.0, 255.0, -28.0], [305.0, -45.0, 8.0], [15.0, 245.0, -33.0],
                  [295.0, -38.0, 11.0], [22.0, 248.0, -31.0]])
    a = np.array([300.0, 200.0, 340.0, 200.0, 340.0, 240.0, 300.0, 240.0])
    model = ObstacleModel(3, 4, ObstacleModelSettings(delta=0.02, trust_radius=0.25,
                                                      horizon_steps=horizon))
    rng = np.random.default_rng(0)
    q = np.zeros(3)
    for t in range(40):
        q = q + rng.normal(0, 0.02, 3)
        model.observe(t, q, a + J @ q + velocity * t)
    assert model.ready
    return model


@pytest.mark.parametrize("speed", [0.0, 1.0])
def test_free_states_are_the_per_state_verdicts(speed):
    v = speed * np.tile([1.0, -0.6], 4)
    model = fitted_model(v)
    assert model.sweeps == (speed > 0)
    rng = np.random.default_rng(1)
    B = 400
    q = model.q_ref + rng.normal(0, 0.12, (B, 3))  # inside and beyond the trust radius
    s = rng.uniform(150, 500, (B, 8))
    s[3, 2:4] = np.nan
    zeta = rng.uniform(5, 20, B)
    got = model.free_states(q, s, zeta)
    want = np.array([model.free(q[b], s[b], float(zeta[b])) for b in range(B)])
    np.testing.assert_array_equal(got, want)
    assert 0 < want.sum() < B  # both verdicts occur


@pytest.fixture(scope="module")
def base(world):
    dt, do = world.outliers
    return VisualMotorSpace.from_databases(dt, [do], world.lower, world.upper, world.image, FAST)


def wall(q, s):
    return bool(s[0] < 330.0)


def wall_batch(q, s):
    return s[:, 0] < 330.0


def test_batched_further_checks_judge_as_the_per_state_ones(base):
    one = base.with_checks([wall])
    many = base.with_checks([wall], wall_batch)
    rng = np.random.default_rng(2)
    q = rng.uniform(-0.9, 0.9, (200, 3))
    f, J, ok = base.predictor.predict_batch_unchecked(q)
    np.testing.assert_array_equal(one.free_batch(q[ok], f[ok]), many.free_batch(q[ok], f[ok]))
    np.testing.assert_array_equal(one.occupied(), many.occupied())
    assert 0 < many.occupied().sum() < base.predictor.n_samples
    # The memory's own labels are not changed by the further checks.
    assert not base.occupied()[many.occupied() & ~one.occupied()].any()
    assert (base.occupied() <= many.occupied()).all()


def test_states_batch_is_state_row_by_row(base):
    checked = base.with_checks([wall], wall_batch)
    rng = np.random.default_rng(4)
    q = np.vstack([rng.uniform(-0.95, 0.95, (120, 3)), rng.uniform(1.3, 2.0, (5, 3))])
    f, J, valid = checked.states_batch(q)
    for b in range(len(q)):
        st = checked.state(q[b])
        assert valid[b] == (st is not None), b
        if st is not None:
            np.testing.assert_allclose(f[b], st.f, rtol=0, atol=1e-9)
            np.testing.assert_allclose(J[b], st.J, rtol=0, atol=1e-9)
    assert 0 < valid.sum() < len(q)


def ball(q, s):
    return bool(np.linalg.norm(q - np.array([0.0, 0.1, 0.1])) > 0.25)


def ball_batch(q, s):
    return np.linalg.norm(q - np.array([0.0, 0.1, 0.1]), axis=1) > 0.25


def test_a_plan_on_shared_labels_is_the_plan_on_a_fresh_space(world):
    dt, do = world.clean
    problem = VisualMotorProblem(dt, [do], world.lower, world.upper, world.image)
    q0, qg = world.q_start, world.q_goal
    s_goal = world.target_features(qg)
    used = VisualMotorSpace.from_problem(problem, FAST)
    # The space has planned before and labelled samples: a re-plan's space shares those.
    assert plan(problem, q0, s_goal, FAST, q_goal=qg, rng=5, space=used).solved
    assert (used._memory_label >= 0).any()
    shared = plan(problem, q0, s_goal, FAST, q_goal=qg, rng=7,
                  space=used.with_checks([ball], ball_batch))
    fresh = plan(problem, q0, s_goal, FAST, q_goal=qg, rng=7,
                 space=VisualMotorSpace.from_problem(problem, FAST).with_checks([ball]))
    assert shared.status == fresh.status == "exact_solution"
    np.testing.assert_allclose(shared.q, fresh.q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(shared.s, fresh.s, rtol=0, atol=1e-9)


def test_samples_near_are_the_samples_within_the_radius(base):
    pred = base.predictor
    pts = np.array([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1]])
    got = pred.samples_near(pts, 0.25)
    d = np.linalg.norm(pred.q[:, None, :] - pts[None], axis=2).min(axis=1)
    np.testing.assert_array_equal(got, np.flatnonzero(d <= 0.25))
    assert 0 < got.size < pred.n_samples


def test_a_space_sampling_only_near_draws_only_those_samples(base):
    checked = base.with_checks([wall], wall_batch)
    pool = base.predictor.samples_near(np.zeros((1, 3)), 0.3)
    local = checked.sampling_only(pool)
    draw = local.free_sampler(np.random.default_rng(0))
    got = {draw() for _ in range(200)}
    assert None not in got and got <= set(pool.tolist())
    # Its labels are the checked space's (shared), and every drawn sample is free there.
    assert not checked.occupied(sorted(got)).any()
    # No free sample in the pool: the sampler says so at once (a local search that fails).
    blocked = base.with_checks([lambda q, s: False], lambda q, s: np.zeros(len(q), bool))
    assert blocked.sampling_only(pool).free_sampler(np.random.default_rng(0))() is None
    with pytest.raises(ValueError, match="samples"):
        base.sampling_only([])


def test_the_nearest_samples_of_nearby_queries_are_the_trees(world):
    dt, do = world.clean
    space = VisualMotorSpace.from_databases(dt, [do], world.lower, world.upper, world.image,
                                            FAST)
    pred = space.predictor
    rng = np.random.default_rng(6)
    # Walk-like runs of small steps, with jumps between them (the kept neighbourhood is
    # reused, then refreshed).
    q, cached = rng.uniform(-0.9, 0.9, 3), 0
    for i in range(600):
        q = rng.uniform(-0.9, 0.9, 3) if i % 40 == 0 else q + rng.normal(0, 0.02, 3)
        was = pred._near_centre
        d, idx = pred._nearest(q)
        cached += was is not None and pred._near_centre is was
        want_d, want_idx = pred._kdtree.query(q, k=len(idx))
        np.testing.assert_array_equal(idx, want_idx)
        np.testing.assert_array_equal(d, want_d)  # the same arithmetic, bit for bit
    assert cached > 300  # most queries were answered without the tree


def test_a_regrown_goal_tree_keeps_exactly_its_valid_nodes(world):
    dt, do = world.clean
    problem = VisualMotorProblem(dt, [do], world.lower, world.upper, world.image)
    space = VisualMotorSpace.from_problem(problem, FAST)
    s_goal = world.target_features(world.q_goal)
    first = plan(problem, world.q_start, s_goal, FAST, q_goal=world.q_goal, rng=5, space=space)
    assert first.solved and first.tree_sizes[1] > 3
    q, parent = first.trees[1]
    # A new obstacle round a node halfway along the tree (not at its root).
    centre = q[len(q) // 2]
    checked = space.with_checks(
        [lambda x, s: bool(np.linalg.norm(x - centre) > 0.05)],
        lambda x, s: np.linalg.norm(x - centre, axis=1) > 0.05)
    root = checked.state(np.asarray(world.q_goal, float))
    tree = regrown(checked, root, lambda a, b: a, first.trees[1])
    # A node is kept when it and all its ancestors are valid now; the kept ones keep their
    # parents.
    valid = np.array([checked.state(x) is not None for x in q])
    keep = valid.copy()
    for i in range(1, len(q)):
        keep[i] &= keep[parent[i]]
    assert tree.n == keep.sum() and tree.n < len(q)  # the ball removed some
    np.testing.assert_array_equal(tree.q[: tree.n], q[keep])
    old_index = np.flatnonzero(keep)
    for i in range(1, tree.n):
        assert old_index[tree.parent[i]] == parent[old_index[i]]
    # Another root: the root alone.
    other = checked.state(np.asarray(world.q_start, float))
    assert regrown(checked, other, lambda a, b: a, first.trees[1]).n == 1
    # A plan started from it reaches the goal and is free in the checked space.
    again = plan(problem, world.q_start, s_goal, FAST, q_goal=world.q_goal, rng=6,
                 space=checked, goal_tree=first.trees[1])
    assert again.solved
    assert all(checked.state(x) is not None for x in again.q)


def test_rows_predicted_together_are_the_single_predictions_bit_for_bit(world):
    dt, do = world.outliers  # failed fits and lost points: the uncommon rows too
    space = VisualMotorSpace.from_databases(dt, [do], world.lower, world.upper, world.image,
                                            FAST)
    pred = space.predictor
    rng = np.random.default_rng(8)
    q = np.vstack([rng.uniform(-0.95, 0.95, (150, 3)), rng.uniform(1.3, 2.0, (5, 3)),
                   pred.q[:5]])
    f, J, ok = pred.predict_rows_unchecked(q)
    for b in range(len(q)):
        out, _, _ = pred.predict_unchecked(q[b])
        assert ok[b] == (out is not None), b
        if out is not None:
            np.testing.assert_array_equal(f[b], out[0])
            np.testing.assert_array_equal(J[b], out[1])
    assert 0 < ok.sum() < len(q)
