"""The planner's batched predictions and straight shortcut segments against their definitions.

``FeaturePredictor.predict_batch_unchecked`` must predict what ``predict_unchecked`` predicts
row by row; a shortcut segment must lie on the straight joint-space line, keep the walk's step
bounds and end exactly at its ends; a shortened path must be free and no longer; the batched
checks must apply the checks of obstacles with no memory.
"""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.constraints import violations
from uvsopt.planning import UVSPlannerSettings, VisualMotorSpace, plan
from uvsopt.planning import search as search_module
from uvsopt.problem import VisualMotorProblem

FAST = UVSPlannerSettings(k=30)


@pytest.fixture(scope="module")
def space(world):
    dt, do = world.outliers  # failed fits and lost points: the uncommon rows too
    return VisualMotorSpace.from_databases(dt, [do], world.lower, world.upper, world.image, FAST)


def test_batched_predictions_are_the_one_by_one_predictions(space):
    pred = space.predictor
    rng = np.random.default_rng(0)
    # Inside the explored box, beyond it (refused), and exactly at stored samples.
    q = np.vstack([rng.uniform(-0.95, 0.95, (150, 3)), rng.uniform(1.3, 2.0, (10, 3)),
                   pred.q[:10]])
    f, J, ok = pred.predict_batch_unchecked(q)
    assert f.shape == (len(q), pred.readings.shape[1]) and J.shape == f.shape + (3,)
    for b in range(len(q)):
        out, _, status = pred.predict_unchecked(q[b])
        assert ok[b] == (out is not None), b
        if out is not None:
            np.testing.assert_allclose(f[b], out[0], rtol=0, atol=1e-9)
            np.testing.assert_allclose(J[b], out[1], rtol=0, atol=1e-9)
        else:
            assert np.isnan(f[b]).all()
    assert 10 <= (~ok).sum() < 40 and ok[-10:].all()
    assert pred.predict_batch_unchecked(np.empty((0, 3)))[2].shape == (0,)


def _states(space, qs):
    return [st for st in (space.state(np.asarray(q, float)) for q in qs) if st is not None]


def test_a_segment_is_straight_dense_enough_and_between_its_ends(space):
    a, b = _states(space, [[-0.6, 0.3, 0.0], [0.5, 0.4, 0.3]])
    states = search_module._segment(space, a, b, FAST, 500)
    assert states is not None and len(states) >= 10
    q = np.array([st.q for st in states])
    t = (q - a.q) @ (b.q - a.q) / ((b.q - a.q) @ (b.q - a.q))
    np.testing.assert_allclose(a.q + t[:, None] * (b.q - a.q), q, atol=1e-12)
    assert (np.diff(t) > 0).all() and 0 < t[0] and t[-1] < 1
    chain = [a, *states, b]
    M = space.predictor.n_features
    for x, y in zip(chain[:-1], chain[1:], strict=True):
        assert np.abs(y.q - x.q).max() <= FAST.max_step + 1e-12
        # The walk's step rule would not shrink any of these steps.
        assert search_module._image_step_scale(y.f - x.f, M, FAST.max_image_step) >= 1 - 1e-9
    for st in states:  # the states are the predictor's at their joints
        out, _, _ = space.predictor.predict_unchecked(st.q)
        np.testing.assert_allclose(st.f, out[0], atol=1e-9)


def test_a_segment_too_long_or_leaving_the_memory_is_refused(space):
    a, b = _states(space, [[-0.6, 0.3, 0.0], [0.5, 0.4, 0.3]])
    assert search_module._segment(space, a, b, FAST, 3) is None
    far = a._replace(q=np.array([1.8, 1.8, 1.8]))  # beyond the exploration radius
    assert search_module._segment(space, a, far, FAST, 500) is None


def test_the_motion_ratio_is_the_inverse_step_scale():
    rng = np.random.default_rng(2)
    for _ in range(50):
        motion = rng.normal(0, rng.uniform(0.5, 20), 14)
        scale = search_module._image_step_scale(motion, 8, 5.0)
        assert search_module._motion_ratio(motion, 8, 5.0) == pytest.approx(1 / scale)
    batch = rng.normal(0, 8, (6, 14))
    expected = max(1 / search_module._image_step_scale(m, 8, 5.0) for m in batch)
    assert search_module._motion_ratio(batch, 8, 5.0) == pytest.approx(expected)


def test_shortcuts_keep_a_free_path_no_longer_with_the_step_bounds(world, space):
    # The unshortened path the search finds, its waypoints as states.
    dt, do = world.outliers
    raw = plan(VisualMotorProblem(dt, [do], world.lower, world.upper, world.image),
               world.q_start, world.target_features(world.q_goal),
               UVSPlannerSettings(k=30, shortcut=False),
               q_goal=world.q_goal, rng=1, space=space)
    assert raw.solved
    path = _states(space, raw.q)
    assert len(path) == len(raw.q) > 10
    corners = path
    c = float(np.linalg.norm(corners[0].J[:8]) / np.sqrt(3))
    before = search_module._length(space, path, c)
    settings = UVSPlannerSettings(k=30, shortcut_attempts=60)
    short = search_module._shortcut(space, path, settings, np.random.default_rng(0),
                                    lambda: False, c)
    after = search_module._length(space, short, c)
    assert after < 0.9 * before
    np.testing.assert_array_equal(short[0].q, path[0].q)
    np.testing.assert_array_equal(short[-1].q, path[-1].q)
    assert all(space.state(st.q) is not None for st in short)
    for x, y in zip(short[:-1], short[1:], strict=True):
        assert np.abs(y.q - x.q).max() <= FAST.max_step * 1.0001
        assert search_module._motion_ratio(y.f - x.f, 8, FAST.max_image_step) <= 1.0001
    # Judged by the true maps: every waypoint keeps the margins (slack for the prediction).
    assert not any(world.true_violations(st.q, slack=3.0).any for st in short)


def test_batched_checks_apply_the_checks_of_unremembered_obstacles(space):
    rng = np.random.default_rng(4)
    qs = rng.uniform(-0.9, 0.9, (200, 3))
    f, _, ok = space.predictor.predict_batch_unchecked(qs)
    qs, f = qs[ok], f[ok]
    # A "new obstacle" that makes every state with the first target point right of 320 px bad.
    checked = space.with_checks([lambda q, s: bool(s[0] < 320.0)])
    base = space.free_batch(qs, f)
    got = checked.free_batch(qs, f)
    np.testing.assert_array_equal(got, base & (f[:, 0] < 320.0))
    assert base.sum() > got.sum() > 0
    assert [checked.check(q).valid for q in qs] == got.tolist()
    assert [checked.state(q) is not None for q in qs] == got.tolist()


def _occupied_by_definition(space, p):
    """A sample's label from its definition, one sample at a time with ``violations``."""
    pred = space.predictor
    m = pred.n_features
    s_rob, _, ok = pred.sample_estimates(np.array([p]))
    raw, q = pred.readings[p], pred.q[p]

    def viol(f):
        s, obs = pred.split(f)
        return violations(s, obs, space.image_size, space.zeta_fov, space.zeta_vov, q=q,
                          lower=space.q_lower, upper=space.q_upper,
                          joint_margin=space.joint_margin)

    if not ok[0] or np.isnan(raw[:m]).any() or viol(raw).any:
        return True
    v = viol(s_rob[0])
    if v.n_untracked or v.any:
        return True
    w, h, z = space.image_size[0], space.image_size[1], space.zeta_vov
    for s_o in pred.split(s_rob[0])[1]:
        uv = s_o.reshape(-1, 2)
        known = np.isfinite(uv).all(axis=1)
        if not known.all() and ((uv[known, 0] > -z) & (uv[known, 0] < w + z)
                                & (uv[known, 1] > -z) & (uv[known, 1] < h + z)).any():
            return True
    return False


def test_batched_labels_are_the_definition_sample_by_sample(world):
    dt, do = world.outliers
    sp = VisualMotorSpace.from_databases(dt, [do], world.lower, world.upper, world.image, FAST)
    idx = np.arange(0, sp.predictor.n_samples, 3)
    got = sp.occupied(idx)
    expected = [_occupied_by_definition(sp, int(p)) for p in idx]
    assert got.tolist() == expected
    assert 0.1 < got.mean() < 0.9


def test_the_walk_step_is_the_pseudo_inverse_step():
    from uvsopt.control.law import uvs_step_unchecked

    rng = np.random.default_rng(6)
    for k in range(200):
        J = rng.normal(0, 200, (8, 4))
        if k % 4 == 1:
            J[:, 3] = J[:, 2] * 2.0  # rank deficient: the pseudo-inverse's cut-off decides
        s, s_t = rng.uniform(0, 640, 8), rng.uniform(0, 640, 8)
        if k % 4 == 2:
            s[3] = np.nan  # a lost point: its rows are left out
        got = search_module._uvs_step(J, s, s_t, 0.5, 0.05)
        ref = uvs_step_unchecked(J, s, s_t, 0.5, 0.05)
        np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-12)
        assert np.abs(got).max() <= 0.05 + 1e-15
    small = rng.normal(0, 1, (8, 4))
    np.testing.assert_allclose(search_module._uvs_step(small, np.ones(8), np.zeros(8), 0.5, 1e3),
                               uvs_step_unchecked(small, np.ones(8), np.zeros(8), 0.5, 1e3),
                               rtol=1e-8)


def test_fitting_ahead_of_a_walk_changes_no_prediction(world):
    dt, do = world.outliers
    plain = VisualMotorSpace.from_databases(dt, [do], world.lower, world.upper, world.image,
                                            FAST).predictor
    ahead = VisualMotorSpace.from_databases(dt, [do], world.lower, world.upper, world.image,
                                            FAST).predictor
    step = np.array([0.02, -0.01, 0.015])
    q = np.array([-0.6, 0.2, 0.0]) + np.arange(40)[:, None] * step
    for x in q:
        a, _, sa = plain.predict_unchecked(x)
        b, _, sb = ahead.predict_unchecked(x, step)
        assert sa == sb
        if a is not None:
            np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-9)
            np.testing.assert_allclose(b[1], a[1], rtol=0, atol=1e-9)


def test_empty_batches_are_answered(space):
    N, M_all = 3, space.predictor.readings.shape[1]
    assert space.free_batch(np.empty((0, N)), np.empty((0, M_all))).shape == (0,)
    # Samples whose readings are all occupied: labelled without checking their robust version.
    occupied = np.flatnonzero(space.occupied())
    assert space.occupied(occupied[:5]).all()
