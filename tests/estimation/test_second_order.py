"""The second-order neighbourhood model (``model="auto"``/``"quadratic"``): known answers."""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.estimation import local_estimate, local_estimate_batch, robust_jacobian

N, M = 3, 8  # joints, features (four image points)


def quadratic_problem(rng, K=100, radius=0.1):
    """Neighbours of a query on an exactly quadratic map: ``s = b + J dq + H (dq_i dq_j)``."""
    J = rng.normal(0.0, 400.0, size=(M, N))
    H = rng.normal(0.0, 800.0, size=(M, N * (N + 1) // 2))
    b = rng.uniform(100.0, 500.0, size=M)
    q = rng.uniform(-0.5, 0.5, N)
    dq = rng.uniform(-radius, radius, size=(K, N))
    iu = np.triu_indices(N)
    s_nb = b + dq @ J.T + (dq[:, iu[0]] * dq[:, iu[1]]) @ H.T
    return q, b.copy(), q + dq, s_nb, J


@pytest.mark.parametrize("model", ["auto", "quadratic"])
@pytest.mark.parametrize("with_nan", [False, True])
def test_exact_quadratic_map_with_outliers_gives_the_exact_jacobian(model, with_nan):
    rng = np.random.default_rng(3)
    q, s, q_nb, s_nb, J = quadratic_problem(rng)
    bad = rng.choice(len(q_nb), 25, replace=False)
    s_nb[bad, 2:4] += rng.choice([-1.0, 1.0], size=(25, 1)) * rng.uniform(60, 120, (25, 2))
    if with_nan:
        s_nb[:6, 6:8] = np.nan  # a point some neighbours did not track
    s[0:2] += 50.0  # the query's first point is an outlier
    est = local_estimate(q, s, q_nb, s_nb, model=model)
    assert est.status == "ok"
    np.testing.assert_allclose(est.J, J, rtol=1e-6, atol=1e-6)
    # Labels: exactly the corrupted rows of point 1, and the query's point 0.
    inl = est.fit.inliers  # (K + 1, m)
    assert not inl[bad, 1].any()
    assert inl[np.setdiff1d(np.arange(len(q_nb)), bad), 1].all()
    assert inl[:-1, [0, 2]].all()
    assert est.outlier_points.tolist() == [True, False, False, False]
    # The replacement lands on the map's value at q (second-order transfer is exact here).
    np.testing.assert_allclose(est.s[0:2], s[0:2] - 50.0, atol=1e-6)


def test_the_first_order_model_is_not_exact_on_the_same_map():
    """The check above can fail: a linear fit of the same neighbourhood is visibly off."""
    rng = np.random.default_rng(3)
    q, s, q_nb, s_nb, J = quadratic_problem(rng)
    est = local_estimate(q, s, q_nb, s_nb, model="linear")
    assert np.abs(est.J - J).max() > 1e-3


def test_auto_equals_linear_on_exactly_linear_data():
    rng = np.random.default_rng(4)
    J = rng.normal(0.0, 400.0, size=(M, N))
    q = rng.uniform(-0.5, 0.5, N)
    dq = rng.uniform(-0.1, 0.1, size=(100, N))
    s_nb = 300.0 + dq @ J.T
    s_nb[:20, 0:2] += 90.0  # outliers
    auto = local_estimate(q, np.full(M, 300.0), q + dq, s_nb, model="auto")
    linear = local_estimate(q, np.full(M, 300.0), q + dq, s_nb, model="linear")
    np.testing.assert_allclose(auto.J, J, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(auto.J, linear.J, rtol=1e-7, atol=1e-7)
    np.testing.assert_array_equal(auto.fit.inliers, linear.fit.inliers)
    fit = robust_jacobian(-dq, 300.0 - s_nb, model="auto", pointwise=True)
    np.testing.assert_allclose(fit.J, J, rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("with_s", [True, False])
def test_auto_batch_equals_a_loop(with_s):
    """The batched second-order path (pair triangles, finished problems dropped) and the
    single-query path give the same numbers."""
    rng = np.random.default_rng(8)
    B = 24
    data = [quadratic_problem(rng, radius=0.2) for _ in range(B)]
    Q = np.stack([d[0] for d in data])
    S = np.stack([d[1] for d in data]) + rng.normal(0, 0.5, (B, M))
    Q_nb = np.stack([d[2] for d in data])
    S_nb = np.stack([d[3] for d in data]) + rng.normal(0, 0.5, (B, 100, M))
    S_nb[:, :35, 2:4] += 100.0  # outliers
    S[::4, 4:6] += 80.0
    S_nb[3, 10:30, 6:8] = np.nan  # not every row valid
    S_nb[5, 40:, 0:2] = np.nan  # too few rows for the second order at one point
    S_arg = S if with_s else None
    batch = local_estimate_batch(Q, S_arg, Q_nb, S_nb, model="auto")
    for b in range(B):
        one = local_estimate(Q[b], None if S_arg is None else S[b], Q_nb[b], S_nb[b],
                             model="auto")
        np.testing.assert_allclose(batch.J[b], one.J, rtol=1e-7, atol=1e-7, equal_nan=True)
        np.testing.assert_allclose(batch.s[b], one.s, rtol=1e-7, atol=1e-7, equal_nan=True)
        np.testing.assert_array_equal(batch.outlier_points[b], one.outlier_points)
        assert batch.status[b] == one.status
    assert batch.ok.all()
