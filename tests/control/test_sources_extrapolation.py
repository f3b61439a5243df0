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
STEP = np.array([0.005, 0.0, 0.0])


def world(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, float) @ A.T + B


def bent(q: np.ndarray) -> np.ndarray:
    """The world with point 1 bending away beyond the border (6 px at q0 = 0.02), where the
    memory never saw it: a curved map as a first-order fit from one side sees it."""
    s = world(q)
    s[2] += 15000.0 * max(float(q[0]), 0.0) ** 2
    return s


@dataclass
class Fit:
    """The fields of a fit that the extrapolation rule reads."""

    J: np.ndarray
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


def primed(sd: float, q: np.ndarray, db: VisualMotorDatabase | None = None) -> MemorySource:
    """A source that has seen one clean reading a step before ``q`` (every point trusted)."""
    src = MemorySource(memory() if db is None else db, k=60, grow=False, extrapolation_sd=sd)
    est = src.estimate(q - STEP, world(q - STEP))
    assert not est.replaced.any()
    return src


def test_only_the_point_whose_tracked_neighbours_lie_to_one_side_is_kept():
    every = np.ones(4, bool)
    q = np.array([-0.08, 0.0, 0.0])  # inside: every point's tracked neighbours surround it
    assert not primed(1.5, q).extrapolation_keep(q, [Fit(A, every)], [world(q)])[0].any()
    # beyond the border (q0 = 0.02, the K = 60 ball about 0.05 wide): point 1's tracked
    # neighbours (q0 <= 0, 14 of 60) lie to one side
    q = np.array([0.02, 0.0, 0.0])
    src = primed(1.5, q)
    assert src.extrapolation_keep(q, [Fit(A, every)], [world(q)])[0].tolist() == [
        False, True, False, False]
    # only labelled, tracked points are ever kept
    lab = np.array([True, False, True, True])
    assert not src.extrapolation_keep(q, [Fit(A, lab)], [world(q)])[0].any()
    s = world(q)
    s[2:4] = np.nan
    assert not src.extrapolation_keep(q, [Fit(A, every)], [s])[0].any()


def test_a_reading_that_jumps_is_not_kept():
    every = np.ones(4, bool)
    q = np.array([0.02, 0.0, 0.0])
    src = primed(1.5, q)
    for jump, kept in ((5.0, True), (19.0, True), (21.0, False), (100.0, False)):  # gate 20 px
        s = world(q)
        s[2] += jump
        assert bool(src.extrapolation_keep(q, [Fit(A, every)], [s])[0][1]) is kept, jump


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
        src = primed(sd, q, db)
        assert bool(src.extrapolation_keep(q, [Fit(A, every)], [world(q)])[0][1]) is kept


def test_the_servo_keeps_and_stores_a_bending_point_and_replaces_its_jump():
    """Walking past the border on the bent world: without the rule point 1 is replaced by
    the memory's straight extrapolation (several px off the truth) and not stored; with it
    the reading is used and stored, until a 40 px jump (a tracker fault), which is replaced."""
    qs = [np.array([q0, 0.0, 0.0]) for q0 in np.arange(-0.03, 0.0301, 0.005)]
    runs = {}
    for sd in (None, 1.5):
        db = memory()
        n0 = len(db)
        src = MemorySource(db, k=60, grow=True, extrapolation_sd=sd)
        out = []
        for t, q in enumerate(qs):
            s = bent(q)
            if t == len(qs) - 1:
                s[2] += 40.0
            est = src.estimate(q, s)
            out.append((bool(est.replaced[1]), est.s[2] - bent(q)[2]))
        runs[sd] = (out, db.s[n0:, 2] - np.array([bent(q)[2] for q in db.q[n0:]]))
    out, stored = runs[None]
    assert any(r for r, _ in out[:-1])
    assert max(abs(e) for r, e in out[:-1] if r) > 3.0  # the straight extrapolation's error
    out, stored = runs[1.5]
    assert not any(r for r, _ in out[:-1])
    assert all(abs(e) < 1e-9 for _, e in out[:-1])  # the reading itself
    assert np.isfinite(stored[:-1]).all() and np.abs(stored[:-1]).max() < 1e-9  # learnt
    assert out[-1][0] and np.isnan(stored[-1])  # the jump: replaced, not stored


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
    with pytest.raises(InputError, match="extrapolation_jump_px"):
        MemorySource(db, extrapolation_sd=2.0, extrapolation_jump_px=-1.0)
    with pytest.raises(InputError, match="extrapolation_sd"):
        MemorySource(db).extrapolation_keep(np.zeros(3), [Fit(A, np.ones(4, bool))],
                                            [world(np.zeros(3))])


def test_an_obstacle_memory_not_aligned_with_the_target_uses_its_own_neighbours():
    """An obstacle memory recorded apart from the target's (other joint samples, other size):
    its vertex beyond the border is judged on its own nearest samples."""
    rng = np.random.default_rng(4)
    Qo = rng.uniform(-0.15, 0.15, (2000, 3))
    So = world(Qo) + rng.normal(0.0, 0.3, (2000, 8))
    So[Qo[:, 0] > 0.0, 2:4] = np.nan
    obstacle = VisualMotorDatabase(3, 8)
    obstacle.extend(Qo, So)
    q = np.array([0.02, 0.0, 0.0])
    src = MemorySource(memory(border=False), [obstacle], k=60, grow=False, extrapolation_sd=1.5)
    src.estimate(q - STEP, world(q - STEP), (world(q - STEP),))
    every = np.ones(4, bool)
    keep = src.extrapolation_keep(q, [Fit(A, every), Fit(A, every)], [world(q), world(q)])
    assert keep[0].tolist() == [False] * 4  # the target is tracked on every side
    assert keep[1].tolist() == [False, True, False, False]
