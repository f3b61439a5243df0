"""The planner's batched validity checks against the one-state checks they replace.

``VisualMotorSpace.free_batch`` must give ``check``'s verdict on every state, and a walk that
checks its steps in batches must end where a walk that checks every step ends.
"""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.memory import VisualMotorDatabase
from uvsopt.planning import FeaturePredictor, UVSPlannerSettings, VisualMotorSpace
from uvsopt.planning import search as search_module

FAST = UVSPlannerSettings(k=30)


@pytest.fixture(scope="module")
def space(world):
    dt, do = world.clean
    return VisualMotorSpace.from_databases(dt, [do], world.lower, world.upper, world.image, FAST)


def _verdicts(space, qs):
    rows = []
    for q in qs:
        out, _, _ = space.predictor.predict_unchecked(q)
        if out is not None:
            rows.append((q, out[0], space.check(q)))
    return rows


@pytest.mark.parametrize(("zeta_fov", "joint_margin"), [(10.0, 0.05), (90.0, 0.4)])
def test_free_batch_is_checks_verdict_on_every_state(world, space, zeta_fov, joint_margin):
    # Wide margins make the FOV and joint-limit checks decide too.
    space = VisualMotorSpace(space.predictor, world.lower, world.upper, world.image,
                             zeta_fov=zeta_fov, joint_margin=joint_margin)
    qs = np.random.default_rng(3).uniform(-0.95, 0.95, (400, 3))
    rows = _verdicts(space, qs)
    reasons = {c.reason for _, _, c in rows}
    assert {"free", "vov"} <= reasons and len(rows) > 200
    if joint_margin > 0.1:
        assert {"fov", "jlim"} <= reasons
    free = space.free_batch(np.array([q for q, _, _ in rows]), np.array([f for _, f, _ in rows]))
    assert free.tolist() == [c.valid for _, _, c in rows]


def test_free_batch_on_obstacles_never_fully_seen():
    rng = np.random.default_rng(0)
    Q = rng.uniform(-1, 1, (300, 2))
    dt = VisualMotorDatabase(2, 4)
    dt.extend(Q, np.column_stack([300 + 50 * Q[:, 0], 200 + 50 * Q[:, 1],
                                  340 + 50 * Q[:, 0], 200 + 50 * Q[:, 1]]))
    verdicts = []
    for known_u in (320.0, -500.0, 900.0):
        o = np.column_stack([known_u + 10 * Q[:, 0], 100 + 10 * Q[:, 1],
                             np.full((len(Q), 2), np.nan)])
        do = VisualMotorDatabase(2, 4)
        do.extend(Q, o)
        sp = VisualMotorSpace(FeaturePredictor(dt, [do], k=20), [-1.5, -1.5], [1.5, 1.5],
                              (640, 480))
        for q in rng.uniform(-0.8, 0.8, (20, 2)):
            c = sp.check(q)
            f = np.concatenate([c.prediction.s, *c.prediction.s_obstacles])
            assert sp.free_batch(q[None], f[None])[0] == c.valid
            verdicts.append(c.reason)
    assert "untracked" in verdicts and "free" in verdicts


@pytest.mark.parametrize("check_every", [1, 3, None])
def test_batched_walks_end_where_step_by_step_walks_end(space, check_every):
    rng = np.random.default_rng(5)
    starts = [q for q in rng.uniform(-0.9, 0.9, (60, 3)) if space.state(q) is not None][:12]
    targets = rng.uniform(-0.9, 0.9, (len(starts), 3))
    outcomes = set()
    for q0, qt in zip(starts, targets, strict=True):
        start = space.state(q0)
        out, _, _ = space.predictor.predict_unchecked(qt)
        if out is None:
            continue
        s_t = out[0][: space.predictor.n_features]
        ref = search_module._walk(space, start, s_t, qt, FAST, 40, check_every=1)
        got = search_module._walk(space, start, s_t, qt, FAST, 40, check_every=check_every)
        outcomes.add(ref[0])
        if check_every is None:
            # Unchecked: the same steps, the reference's prefix when it was trapped by a check.
            assert len(got[1]) >= len(ref[1])
        else:
            assert got[0] == ref[0] and len(got[1]) == len(ref[1])
        for a, b in zip(got[1], ref[1], strict=False):
            np.testing.assert_array_equal(a.q, b.q)
        assert all(space.state(st.q) is not None for st in ref[1])
    assert "trapped" in outcomes
