"""Local estimate at a query: the K+1 fit, outlier labels of the query, replacement, batches."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uvsopt.errors import InputError
from uvsopt.estimation import (
    BatchEstimate,
    LocalEstimate,
    jacobian_error,
    local_estimate,
    local_estimate_batch,
)


def smooth_map(Q: np.ndarray) -> np.ndarray:
    """A smooth nonlinear map R^3 -> R^8 (four image points), pixels."""
    Q = np.atleast_2d(Q)
    a, b, c = Q[:, 0], Q[:, 1], Q[:, 2]
    base = np.array([300.0, 200, 400, 200, 400, 300, 300, 300])
    lin = np.stack([600 * a + 50 * b, -500 * b + 80 * c, 620 * a - 40 * c, -480 * b + 30 * a,
                    580 * a + 60 * c, -510 * b - 20 * a, 610 * a + 90 * b, -490 * b + 70 * c],
                   axis=1)
    curv = 300 * np.stack([a * b, b * c, a * a, c * c, a * c, b * b, a * b, c * a], axis=1)
    return base + lin + curv


def smooth_jacobian(q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    return np.stack([(smooth_map(q + e) - smooth_map(q - e))[0] / (2 * h)
                     for e in np.eye(3) * h], axis=1)


def neighbourhood(rng, K=100, radius=0.03, noise=0.5):
    q = rng.uniform(-0.2, 0.2, 3)
    q_nb = q + rng.uniform(-radius, radius, size=(K, 3))
    s_true = smooth_map(q)[0]
    return (q, s_true + rng.normal(0, noise, 8), q_nb,
            smooth_map(q_nb) + rng.normal(0, noise, (K, 8)), s_true)


def test_exact_affine_data_is_reproduced():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(8, 3)) * 400
    q = rng.normal(size=3)
    q_nb = q + rng.normal(size=(30, 3)) * 0.02
    s0 = rng.uniform(100, 500, 8)
    s_nb = s0 + (q_nb - q) @ J.T
    est = local_estimate(q, s0, q_nb, s_nb)
    assert isinstance(est, LocalEstimate) and est.ok and est.status == "ok"
    np.testing.assert_allclose(est.J, J, atol=1e-9 * np.abs(J).max())
    np.testing.assert_allclose(est.s, s0, rtol=1e-12)
    assert est.outlier_points.shape == (4,) and not est.outlier_points.any()
    assert est.fit.weights.shape == (31, 4)  # the neighbours, then the query
    none = local_estimate(q, None, q_nb, s_nb)
    np.testing.assert_allclose(none.s, s0, atol=1e-9)  # the prediction at q
    assert none.fit.weights.shape == (30, 4) and not none.outlier_points.any()


@pytest.mark.parametrize("replacement", ["transfer", "median"])
@pytest.mark.parametrize("kind", ["offset", "lost", "nan", "swap"])
def test_corrupted_query_point_is_labelled_and_replaced(kind, replacement):
    rng = np.random.default_rng(1)
    q, s, q_nb, s_nb, s_true = neighbourhood(rng)
    bad = s.copy()
    point = 1 if kind == "swap" else 0
    if kind == "offset":
        bad[0:2] += [100.0, 0.0]
    elif kind == "lost":
        bad[0:2] = 0.0
    elif kind == "nan":
        bad[0:2] = np.nan
    else:
        bad[2:4] = bad[0:2]
    # and 30 % of the neighbours corrupted the same way
    idx = rng.choice(100, 30, replace=False)
    s_bad = s_nb.copy()
    s_bad[idx, 2 * point : 2 * point + 2] += 100.0
    est = local_estimate(q, bad, q_nb, s_bad, replacement=replacement)
    assert est.ok
    expect = np.zeros(4, dtype=bool)
    expect[point] = True
    np.testing.assert_array_equal(est.outlier_points, expect)
    np.testing.assert_array_equal(est.s[np.repeat(~expect, 2)], bad[np.repeat(~expect, 2)])
    err = np.linalg.norm(est.s[2 * point : 2 * point + 2] - s_true[2 * point : 2 * point + 2])
    # transfer predicts to within the noise; the median of the neighbours only to within
    # their spread (tens of pixels here)
    assert err < (1.5 if replacement == "transfer" else 40.0)
    assert not est.fit.inliers[idx, point].any()
    J = smooth_jacobian(q)
    assert jacobian_error(J, est.J) / np.linalg.norm(J) < 0.03


def test_transfer_is_more_accurate_than_the_median():
    rng = np.random.default_rng(2)
    errs = {"transfer": [], "median": []}
    for _ in range(20):
        q, s, q_nb, s_nb, s_true = neighbourhood(rng)
        bad = s.copy()
        bad[4:6] += 100.0
        for repl in errs:
            est = local_estimate(q, bad, q_nb, s_nb, replacement=repl)
            errs[repl].append(np.linalg.norm(est.s[4:6] - s_true[4:6]))
    assert np.median(errs["transfer"]) < 0.2 * np.median(errs["median"])


def test_prediction_without_a_query_reading():
    rng = np.random.default_rng(3)
    q, _, q_nb, s_nb, s_true = neighbourhood(rng)
    est = local_estimate(q, None, q_nb, s_nb)
    assert est.ok and np.linalg.norm(est.s - s_true) < 2.0


def test_whole_vector_labels_every_point_of_an_outlier_query():
    rng = np.random.default_rng(4)
    q, s, q_nb, s_nb, _ = neighbourhood(rng)
    bad = s.copy()
    bad[6:8] += 100.0
    est = local_estimate(q, bad, q_nb, s_nb, pointwise=False)
    assert est.outlier_points.tolist() == [True] * 4
    assert est.fit.weights.shape == (101,)


def test_too_few_neighbours_gives_the_status_and_nan():
    rng = np.random.default_rng(5)
    q, s, q_nb, s_nb, _ = neighbourhood(rng, K=3)  # 4 rows for 4 unknowns per coordinate
    est = local_estimate(q, s, q_nb, s_nb)
    assert est.status == "too_few_neighbours" and not est.ok
    assert np.isnan(est.J).all()
    np.testing.assert_array_equal(est.s, s)  # a failed fit labels and replaces nothing
    assert not est.outlier_points.any()


@pytest.mark.parametrize("replacement", ["transfer", "median"])
@pytest.mark.parametrize("with_s", [True, False])
def test_batch_equals_a_loop(replacement, with_s):
    rng = np.random.default_rng(6)
    B = 150  # more than one chunk
    data = [neighbourhood(rng) for _ in range(B)]
    Q = np.stack([d[0] for d in data])
    S = np.stack([d[1] for d in data])
    Q_nb = np.stack([d[2] for d in data])
    S_nb = np.stack([d[3] for d in data])
    S_nb[:, :30, 0:2] += 100.0  # outliers
    S[::3, 2:4] += 100.0  # outlier queries
    S_nb[5, 10:90, 4:6] = np.nan  # a mostly lost point
    S_nb[7, :, 6:8] = np.nan  # a point lost everywhere: that point fails
    S[9, 0:2] = np.nan
    S_arg = S if with_s else None
    batch = local_estimate_batch(Q, S_arg, Q_nb, S_nb, replacement=replacement)
    assert isinstance(batch, BatchEstimate)
    assert batch.J.shape == (B, 8, 3) and batch.s.shape == (B, 8)
    assert batch.outlier_points.shape == (B, 4) and batch.status.shape == (B,)
    for b in range(B):
        one = local_estimate(Q[b], None if S_arg is None else S[b], Q_nb[b], S_nb[b],
                             replacement=replacement)
        np.testing.assert_allclose(batch.J[b], one.J, rtol=1e-9, atol=1e-9, equal_nan=True)
        np.testing.assert_allclose(batch.s[b], one.s, rtol=1e-9, atol=1e-9, equal_nan=True)
        np.testing.assert_array_equal(batch.outlier_points[b], one.outlier_points)
        assert batch.status[b] == one.status
    assert batch.status[7] == "too_few_neighbours" and not batch.ok[7]
    assert batch.ok.sum() == B - 1


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_local_estimate_is_equivariant_and_order_free(seed):
    rng = np.random.default_rng(seed)
    q, s, q_nb, s_nb, _ = neighbourhood(rng, K=60)
    s_nb[:15, 2:4] += 100.0
    a = local_estimate(q, s, q_nb, s_nb)
    perm = rng.permutation(60)
    b = local_estimate(q, s, q_nb[perm], s_nb[perm])
    np.testing.assert_allclose(b.J, a.J, rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(b.s, a.s, rtol=1e-12)
    A = rng.normal(size=(3, 3))
    while np.linalg.cond(A) > 50:
        A = rng.normal(size=(3, 3))
    c = local_estimate(A @ q, s, q_nb @ A.T, s_nb)
    np.testing.assert_allclose(c.J, a.J @ np.linalg.inv(A), rtol=1e-6,
                               atol=1e-7 * np.abs(a.J).max())


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda q, s, qn, sn: local_estimate(q[:2], s, qn, sn), r"q_nb must have shape \(any, 2\)"),
        (lambda q, s, qn, sn: local_estimate(q, s[:6], qn, sn), r"s must have shape \(8,\)"),
        (lambda q, s, qn, sn: local_estimate(q, s, qn, sn[:5]), r"s_nb must have shape \(100,"),
        (lambda q, s, qn, sn: local_estimate(q * np.nan, s, qn, sn), "q must not contain NaN"),
        (lambda q, s, qn, sn: local_estimate(q, s, qn, sn, replacement="mean"),
         "replacement must be one of"),
        (lambda q, s, qn, sn: local_estimate(q, s, qn, sn, k=5), "unknown keyword argument"),
        (lambda q, s, qn, sn: local_estimate(q, s, qn, sn, estimator="x"), "estimator must be"),
        (lambda q, s, qn, sn: local_estimate_batch(q, s, qn, sn), r"Q must have shape"),
        (lambda q, s, qn, sn: local_estimate_batch(q[None], s[None], qn, sn),
         r"Q_nb must have shape \(1, any, 3\)"),
    ],
)
def test_bad_input_names_the_argument(call, match):
    rng = np.random.default_rng(7)
    q, s, q_nb, s_nb, _ = neighbourhood(rng)
    with pytest.raises(InputError, match=match):
        call(q, s, q_nb, s_nb)


def test_inputs_are_not_modified():
    rng = np.random.default_rng(8)
    q, s, q_nb, s_nb, _ = neighbourhood(rng)
    s[0:2] = np.nan
    s_nb[:10, 2:4] = np.nan
    copies = [a.copy() for a in (q, s, q_nb, s_nb)]
    local_estimate(q, s, q_nb, s_nb)
    local_estimate_batch(q[None], s[None], q_nb[None], s_nb[None], pointwise=False)
    for a, b in zip((q, s, q_nb, s_nb), copies, strict=True):
        np.testing.assert_array_equal(a, b)


def test_no_neighbours_is_a_status():
    for s in (None, np.ones(4)):
        est = local_estimate(np.zeros(2), s, np.zeros((0, 2)), np.zeros((0, 4)))
        assert est.status == "too_few_neighbours" and np.isnan(est.J).all()


@pytest.mark.parametrize("pointwise", [False, True])
def test_neighbours_beyond_the_float_range_are_left_out(pointwise):
    # q_k - q = -2e308 is not a float: those neighbours carry nothing and get weight 0; the
    # others (differences ~1e300, representable) follow an exact affine map, recovered.
    rng = np.random.default_rng(9)
    q = np.array([1e308, 0.0])
    q_nb = q + rng.normal(size=(30, 2)) * 1e300
    J = rng.normal(size=(4, 2)) * 1e-298
    s_nb = 300.0 + (q_nb - q) @ J.T
    bad = np.arange(30) % 5 == 0
    q_nb[bad, 0] = -1e308
    s_nb[bad] = 1e4
    est = local_estimate(q, np.full(4, 300.0), q_nb, s_nb, pointwise=pointwise)
    assert est.status == "ok"
    np.testing.assert_allclose(est.J, J, rtol=1e-6, atol=0)
    w = est.fit.weights[:30]
    assert (w[bad] == 0).all() and (w[~bad] > 0).all()


def test_neighbours_without_features_are_refused():
    with pytest.raises(InputError, match="s_nb must have at least one feature column"):
        local_estimate(np.zeros(2), None, np.eye(2), np.zeros((2, 0)), pointwise=False)
