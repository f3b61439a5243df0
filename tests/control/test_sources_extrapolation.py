"""MemorySource's extrapolation rule: where the fit extrapolates a point, its reading stands.

A memory of a linear world ``s = A q + b`` (4 points) in which point 1 is untracked wherever
``q0 > 0`` (beyond an image border): at a query with ``q0 > 0`` the neighbours that tracked
point 1 all lie on one side of it, those that tracked the others surround it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from uvsopt.control.sources import MemorySource
from uvsopt.errors import InputError
from uvsopt.memory import VisualMotorDatabase

RNG = np.random.default_rng(7)
A = RNG.normal(0.0, 200.0, (8, 3))
B = np.array([300.0, 200.0, 340.0, 200.0, 340.0, 240.0, 300.0, 240.0])


def world(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, float) @ A.T + B


@dataclass
class Fit:
    """The field of a fit that the extrapolation rule reads."""

    outlier_points: np.ndarray


def memory(n: int = 3000, border: bool = True) -> VisualMotorDatabase:
    rng = np.random.default_rng(1)
    Q = rng.uniform(-0.15, 0.15, (n, 3))
    S = world(Q) + rng.normal(0.0, 0.3, (n, 8))
    if border:
        S[Q[:, 0] > 0.0, 2:4] = np.nan
    db = VisualMotorDatabase(3, 8)
    db.extend(Q, S)
    return db


def test_only_the_point_whose_tracked_neighbours_lie_to_one_side_is_kept():
    src = MemorySource(memory(), k=60, grow=False, extrapolation_sd=1.5)
    every = np.ones(4, bool)
    # inside: every point's tracked neighbours surround the query
    inside = src.extrapolation_keep(np.array([-0.08, 0.0, 0.0]), [Fit(every)],
                                    [world(np.array([-0.08, 0.0, 0.0]))])[0]
    assert not inside.any()
    # beyond the border (q0 = 0.02, the K = 60 ball about 0.05 wide): point 1's tracked
    # neighbours (q0 <= 0, 14 of 60) lie to one side
    q = np.array([0.02, 0.0, 0.0])
    beyond = src.extrapolation_keep(q, [Fit(every)], [world(q)])[0]
    assert beyond.tolist() == [False, True, False, False]
    # only labelled, tracked points are ever kept
    lab = np.array([True, False, True, True])
    assert not src.extrapolation_keep(q, [Fit(lab)], [world(q)])[0].any()
    s = world(q)
    s[2:4] = np.nan
    assert not src.extrapolation_keep(q, [Fit(every)], [s])[0].any()


def test_the_distance_is_the_mahalanobis_one_of_the_tracked_neighbours():
    """Known answer: the keep flag flips where the query's distance from the tracked
    neighbours' mean, in their standard deviations, crosses the setting."""
    db = memory()
    q = np.array([0.01, 0.0, 0.0])
    idx, _ = db.neighbours(q, 60)
    rows = np.isfinite(db.s[idx, 2:4]).all(axis=1)
    d = db.q[idx][rows] - q
    m = d.mean(axis=0)
    dist = float(np.sqrt(m @ np.linalg.solve(np.cov(d, rowvar=False), m)))
    assert 1.0 < dist < 5.0  # a query just beyond the border
    every = np.ones(4, bool)
    for sd, kept in ((0.95 * dist, True), (1.05 * dist, False)):
        src = MemorySource(db, k=60, grow=False, extrapolation_sd=sd)
        assert bool(src.extrapolation_keep(q, [Fit(every)], [world(q)])[0][1]) is kept


def test_the_estimate_keeps_and_stores_a_reading_the_fit_extrapolates():
    """A reading of point 1 offset 6 px beyond the border (a curved map's bend, as the fit
    sees it): replaced (and stored as NaN) without the rule, kept and stored with it; the
    same offset on point 0, which the memory surrounds, is replaced either way."""
    q = np.array([0.02, 0.0, 0.0])
    out = {}
    for sd in (None, 1.5):
        db = memory()
        n0 = len(db)
        src = MemorySource(db, k=60, grow=True, extrapolation_sd=sd)
        s = world(q)
        s[2] += 6.0
        s[0] += 6.0
        est = src.estimate(q, s)
        out[sd] = (est.replaced.tolist(), est.s, db.s[n0:])
    replaced, s_used, stored = out[None]
    assert replaced == [True, True, False, False]
    assert np.isnan(stored[0, 0:4]).all()
    replaced, s_used, stored = out[1.5]
    assert replaced == [True, False, False, False]
    assert s_used[2] == pytest.approx(world(q)[2] + 6.0)
    assert stored[0, 2] == pytest.approx(world(q)[2] + 6.0) and np.isnan(stored[0, 0])


def test_without_labels_or_one_sided_neighbours_the_rule_changes_nothing():
    rng = np.random.default_rng(5)
    qs = rng.uniform(-0.1, 0.1, (15, 3))
    noise = rng.normal(0.0, 0.3, (15, 8))
    ests = []
    for sd in (None, 1.5):
        src = MemorySource(memory(border=False), k=60, grow=True, extrapolation_sd=sd)
        ests.append([src.estimate(q, world(q) + e) for q, e in zip(qs, noise, strict=True)])
    for a, b in zip(*ests, strict=True):
        np.testing.assert_array_equal(a.replaced, b.replaced)
        np.testing.assert_allclose(a.J, b.J, rtol=0, atol=1e-9)


def test_bad_settings_are_refused():
    db = memory(n=50)
    with pytest.raises(InputError, match="extrapolation_sd"):
        MemorySource(db, extrapolation_sd=0.0)
    with pytest.raises(InputError, match="extrapolation_sd"):
        MemorySource(db).extrapolation_keep(np.zeros(3), [Fit(np.ones(4, bool))],
                                            [world(np.zeros(3))])
