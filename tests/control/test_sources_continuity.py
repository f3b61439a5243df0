"""MemorySource's continuity rule: a reading that continues a trusted reading outvotes the label.

The known answers use a linear world ``s = A q + b`` (4 points): the innovation of a reading
that follows the world is zero up to noise, one that jumps, freezes or drifts is not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from uvsopt.control.sources import MemorySource
from uvsopt.errors import InputError
from uvsopt.memory import VisualMotorDatabase

RNG = np.random.default_rng(0)
A = RNG.normal(0.0, 200.0, (8, 3))
B = np.array([300.0, 200.0, 340.0, 200.0, 340.0, 240.0, 300.0, 240.0])


def world(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, float) @ A.T + B


@dataclass
class Fit:
    """The fields of a fit that the continuity rule reads."""

    J: np.ndarray
    outlier_points: np.ndarray


def source(gate: float | None = 3.0) -> MemorySource:
    db = VisualMotorDatabase(3, 8)
    q = RNG.uniform(-0.1, 0.1, (50, 3))
    db.extend(q, world(q))
    return MemorySource(db, k=20, grow=False, continuity_px=gate)


def labels(*points: int) -> np.ndarray:
    lab = np.zeros(4, bool)
    lab[list(points)] = True
    return lab


def walk(steps: int, step: float = 0.004) -> np.ndarray:
    return np.cumsum(np.full((steps, 3), step), axis=0)


def test_a_continuous_reading_is_kept_against_its_label_and_a_jump_is_not():
    src = source()
    qs = walk(12)
    kept = []
    for t, q in enumerate(qs):
        s = world(q) + RNG.normal(0.0, 0.5, 8)
        if t >= 8:
            s[2:4] += 12.0  # point 1 jumps to a look-alike at step 8 and stays there
        lab = labels() if t == 0 else labels(0, 1)  # the fit agrees only at the first reading
        kept.append(src.continuity_keep(q, [Fit(A, lab)], [s])[0])
    kept = np.array(kept)
    assert not kept[0].any()
    assert kept[1:, 0].all()  # the biased-memory case: point 0 keeps its reading throughout
    assert kept[1:8, 1].all() and not kept[8:, 1].any()  # the jump is never kept again
    assert not kept[:, 2:].any()  # never labelled, never "kept"


def test_a_frozen_reading_is_dropped_once_it_leaves_the_explained_motion():
    src = source(gate=3.0)
    qs = walk(20)
    frozen = world(qs[0])[0:2]
    moved = []
    for t, q in enumerate(qs):
        s = world(q)
        if t > 0:
            s[0:2] = frozen
        lab = labels() if t == 0 else labels(0)
        keep = src.continuity_keep(q, [Fit(A, lab)], [s])[0]
        moved.append((np.linalg.norm(world(q)[0:2] - frozen), bool(keep[0])))
    # kept exactly while the true point has moved no more than the gate from its frozen image
    for dist, keep in moved[1:]:
        assert keep == (dist <= 3.0), (dist, keep)
    assert any(k for _, k in moved[1:]) and not all(k for _, k in moved[1:])


def test_a_point_labelled_from_its_first_reading_or_after_a_loss_is_not_kept():
    src = source()
    qs = walk(6)
    out = []
    for t, q in enumerate(qs):
        s = world(q)
        if t == 2:
            s[0:2] = np.nan  # lost for a frame
        lab = labels(1) if t < 1 else labels(0, 1)
        out.append(src.continuity_keep(q, [Fit(A, lab)], [s])[0])
    out = np.array(out)
    assert not out[:, 1].any()  # labelled from the start: no trusted reading to continue
    assert out[1, 0] and not out[2:, 0].any()  # trust lost with the frame, not regained


def test_the_estimate_keeps_and_stores_a_well_tracked_point_where_the_memory_is_biased():
    """A memory whose point 0 is stored 8 px off beyond q0 > 0.05: a servo walking into that
    region keeps the true reading (and stores it) with the rule, and replaces it without."""
    rng = np.random.default_rng(3)
    Q = rng.uniform(-0.15, 0.15, (3000, 3))
    S = world(Q) + rng.normal(0.0, 0.3, (3000, 8))
    S[Q[:, 0] > 0.05, 0] += 8.0
    results = {}
    for gate in (None, 3.0):
        db = VisualMotorDatabase(3, 8)
        db.extend(Q, S)
        src = MemorySource(db, k=60, grow=True, continuity_px=gate)
        used, n0 = [], len(db)
        for q in np.linspace([0.0, 0.0, 0.0], [0.12, 0.0, 0.0], 25):
            est = src.estimate(q, world(q))
            used.append((q[0], est.s[0] - world(q)[0], bool(est.replaced[0])))
        results[gate] = (used, db.s[n0:, 0] - world(db.q[n0:])[:, 0])
    deep = [(d, r) for q0, d, r in results[None][0] if q0 > 0.1]
    assert all(r for _, r in deep) and all(d > 5.0 for d, _ in deep)  # replaced, ~8 px off
    deep = [(d, r) for q0, d, r in results[3.0][0] if q0 > 0.1]
    assert not any(r for _, r in deep) and all(abs(d) < 1e-9 for d, _ in deep)
    stored = results[3.0][1]
    assert np.isfinite(stored).all() and np.abs(stored).max() < 1e-9  # learnt, not NaN


def test_bad_settings_are_refused():
    db = VisualMotorDatabase(3, 8)
    with pytest.raises(InputError, match="continuity_px"):
        MemorySource(db, continuity_px=-1.0)
    with pytest.raises(InputError, match="continuity_px"):
        MemorySource(db).continuity_keep(np.zeros(3), [Fit(A, labels())], [world(np.zeros(3))])
