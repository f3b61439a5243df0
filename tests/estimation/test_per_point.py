"""Per-point neighbourhoods: a sparsely seen point is fitted on the K nearest samples that
track it; every other point keeps the K nearest samples and its result."""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.estimation import local_estimate, local_estimate_per_point, point_neighbourhoods


def smooth_map(Q: np.ndarray) -> np.ndarray:
    """A smooth, curved map R^3 -> R^8 (four image points), pixels."""
    Q = np.atleast_2d(Q)
    a, b, c = Q[:, 0], Q[:, 1], Q[:, 2]
    base = np.array([300.0, 200, 400, 200, 400, 300, 300, 300])
    lin = np.stack([600 * a + 50 * b, -500 * b + 80 * c, 620 * a - 40 * c, -480 * b + 30 * a,
                    580 * a + 60 * c, -510 * b - 20 * a, 610 * a + 90 * b, -490 * b + 70 * c],
                   axis=1)
    curv = 300 * np.stack([a * b, b * c, a * a, c * c, a * c, b * b, a * b, c * a], axis=1)
    return base + lin + curv


def jacobian(q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    return np.stack([(smooth_map(q + e) - smooth_map(q - e))[0] / (2 * h)
                     for e in np.eye(3) * h], axis=1)


def memory(seed: int, pool: int = 600, seen_near: int = 8, K: int = 100):
    """A query, its pool (nearest first) in which point 1 is out of view in all but
    ``seen_near`` of the K nearest samples (and seen in every farther one)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-0.1, 0.1, 3)
    q_pool = q + rng.uniform(-0.08, 0.08, size=(pool, 3))
    q_pool = q_pool[np.argsort(np.linalg.norm(q_pool - q, axis=1))]
    s_pool = smooth_map(q_pool) + rng.normal(0, 0.5, size=(pool, 8))
    hidden = np.setdiff1d(np.arange(K), rng.choice(K, seen_near, replace=False))
    s_pool[hidden, 2:4] = np.nan
    s_true = smooth_map(q)[0]
    return q, s_true + rng.normal(0, 0.5, 8), s_true, q_pool, s_pool, hidden


def test_point_neighbourhoods_known_answer():
    nan = np.nan
    S = np.array([[1.0, 1, nan, nan], [2, 2, 2, 2], [3, 3, nan, nan], [4, 4, nan, nan],
                  [5, 5, 5, 5]])
    rows, widened = point_neighbourhoods(S, 3, min_seen=2)
    assert widened.tolist() == [False, True]
    # point 1: the two pool rows that track it, nearest first, then the nearest one that
    # does not (left out of its fit as NaN)
    assert rows.tolist() == [[0, 1, 2], [1, 4, 0]]
    rows, widened = point_neighbourhoods(S, 3, min_seen=1)
    assert widened.tolist() == [False, False] and rows.tolist() == [[0, 1, 2]] * 2


def test_sparsely_seen_swapped_point_gets_k_rows_and_the_right_label():
    K = 100
    q, s, s_true, q_pool, s_pool, hidden = memory(3, seen_near=8, K=K)
    # Point 1 reads point 0 (a swap) at the query and in 30 % of the samples that track it.
    s[2:4] = s[0:2]
    tracked1 = np.flatnonzero(np.isfinite(s_pool[:, 2]))
    rng = np.random.default_rng(0)
    bad = rng.choice(tracked1[:K], 30, replace=False)
    s_pool[bad, 2:4] = s_pool[bad, 0:2]

    e = local_estimate_per_point(q, s, q_pool, s_pool, K, min_seen=30, model="auto")
    assert e.widened.tolist() == [False, True, False, False]
    assert e.rows.shape == (4, K)
    np.testing.assert_array_equal(e.rows[1], tracked1[:K])  # K rows, every one tracks it
    np.testing.assert_array_equal(e.rows[0], np.arange(K))
    assert e.outlier_points.tolist() == [False, True, False, False]
    assert not e.shared.outlier_points[1]  # the K nearest alone (9 rows for point 1) miss it
    assert np.linalg.norm(e.s[2:4] - s_true[2:4]) < 1.5
    # its neighbours' labels: the swapped rows found, the clean ones kept
    labels = ~e.inliers[1, :K]
    truth = np.isin(e.rows[1], bad)
    assert labels[truth].mean() >= 0.95
    assert labels[~truth].mean() <= 0.05
    J = jacobian(q)
    assert np.linalg.norm(e.J[2:4] - J[2:4]) / np.linalg.norm(J[2:4]) < 0.05
    assert e.ok


def test_well_seen_points_are_unchanged():
    K = 100
    q, s, _, q_pool, s_pool, _ = memory(5, seen_near=10, K=K)
    s[4:6] += 40.0  # an offset outlier on a well-seen point
    e = local_estimate_per_point(q, s, q_pool, s_pool, K, model="auto")
    ref = local_estimate(q, s, q_pool[:K], s_pool[:K], model="auto")
    keep = np.array([0, 1, 4, 5, 6, 7])
    np.testing.assert_array_equal(e.J[keep], ref.J[keep])
    np.testing.assert_array_equal(e.s[keep], ref.s[keep])
    np.testing.assert_array_equal(e.inliers[[0, 2, 3]], ref.fit.inliers.T[[0, 2, 3]])
    assert e.outlier_points[2] and ref.outlier_points[2]
    np.testing.assert_array_equal(e.shared.J, ref.J)


def test_no_sparse_point_is_exactly_local_estimate():
    K = 100
    q, s, _, q_pool, s_pool, _ = memory(7, seen_near=K, K=K)
    e = local_estimate_per_point(q, s, q_pool, s_pool, K)
    ref = local_estimate(q, s, q_pool[:K], s_pool[:K])
    assert not e.widened.any()
    np.testing.assert_array_equal(e.J, ref.J)
    np.testing.assert_array_equal(e.s, ref.s)
    np.testing.assert_array_equal(e.outlier_points, ref.outlier_points)
    assert e.status == ref.status


def test_prediction_without_a_query_reading():
    K = 100
    q, _, s_true, q_pool, s_pool, _ = memory(9, seen_near=5, K=K)
    e = local_estimate_per_point(q, None, q_pool, s_pool, K)
    assert e.inliers.shape == (4, K)
    assert np.isfinite(e.J).all()
    assert not e.outlier_points.any()


@pytest.mark.parametrize("call, match", [
    (lambda S: point_neighbourhoods(S, 11), "k must be at most"),
    (lambda S: point_neighbourhoods(S[:, :3], 5), "even number"),
    (lambda S: point_neighbourhoods(S, 5, min_seen=0), "min_seen"),
    (lambda S: local_estimate_per_point(np.zeros(3), None, np.zeros((10, 3)), S, 0), "k"),
])
def test_bad_input_names_the_argument(call, match):
    S = np.ones((10, 4))
    with pytest.raises(InputError, match=match):
        call(S)
