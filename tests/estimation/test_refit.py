"""The curvature refit of the first-order fit (``curvature="refit"``): known answers, the
second world's clean efficiency, robustness kept, one-step prediction on a curved map."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.estimation import jacobian_error, local_estimate, local_estimate_batch

# The second, independently built world of the curved-neighbourhood tests (not tuned on).
_spec = importlib.util.spec_from_file_location("_curved_world",
                                               Path(__file__).with_name("test_curved.py"))
assert _spec is not None and _spec.loader is not None
world = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(world)


def _quadratic_map(rng, N=3, M=8):
    A = rng.normal(0, 300, (M, N))
    H = rng.normal(0, 400, (M, N, N))
    H = H + H.transpose(0, 2, 1)

    def f(Q):
        return 300 + Q @ A.T + 0.25 * np.einsum("pi,mij,pj->pm", Q, H, Q)

    def jac(q):
        return A + 0.5 * np.einsum("mij,j->mi", H, q)

    return f, jac


def test_exact_on_a_noiseless_quadratic_map():
    """Known answer: on an exactly second-order map the refit's Jacobian is exact, the
    first-order fit's is off by the curvature over the one-sided neighbourhood."""
    rng = np.random.default_rng(0)
    f, jac = _quadratic_map(rng)
    q = np.array([0.05, -0.02, 0.1])
    q_nb = q + rng.uniform(0.0, 0.3, (100, 3))  # all on one side of the query
    est = local_estimate(q, f(q[None])[0], q_nb, f(q_nb), curvature="refit")
    lin = local_estimate(q, f(q[None])[0], q_nb, f(q_nb))
    assert est.ok and not est.outlier_points.any()
    np.testing.assert_allclose(est.J, jac(q), rtol=1e-7, atol=1e-6)
    assert jacobian_error(jac(q), lin.J) > 0.05


@pytest.mark.parametrize("spread", [0.1, 0.3])
def test_second_world_within_5_percent_of_least_squares(spread):
    """Clean efficiency on the world the estimator was not tuned on, both spreads."""
    nu, nu_ls = [], []
    for q, s, q_nb, s_nb in world.neighbourhoods(spread):
        J = world.true_jacobian(q)
        nu.append(jacobian_error(J, local_estimate(q, s, q_nb, s_nb, curvature="refit").J))
        nu_ls.append(jacobian_error(J, local_estimate(q, s, q_nb, s_nb, estimator="ls").J))
    assert np.median(nu) <= 1.05 * np.median(nu_ls)


def test_curved_map_smaller_one_step_prediction_error():
    """Known answer from the world's own kinematics: the image motion of a 0.05 rad step is
    predicted by ``J dq`` better with the refit than with the first-order fit of the same
    K = 100 rows, at queries on the edge of the wide (±0.3 rad, curved) memory, whose
    neighbourhoods are one-sided (as a point near the image border is seen only in the
    neighbours on one side)."""
    rng = np.random.default_rng(0)
    Q, S = world.database(0.3, 3000, rng)
    err: dict[str, list[float]] = {"none": [], "refit": []}
    for _ in range(25):
        q = world.Q0 + rng.uniform(-0.3, 0.3, 3)
        k = rng.integers(3)
        q[k] = world.Q0[k] + 0.3 * rng.choice([-1.0, 1.0])
        s = world.features(q) + rng.normal(0.0, 0.5, 8)
        idx = np.argsort(np.linalg.norm(Q - q, axis=1))[:100]
        dq = rng.normal(size=3)
        dq *= 0.05 / np.linalg.norm(dq)
        true_ds = world.features(q + dq) - world.features(q)
        for c in err:
            J = local_estimate(q, s, Q[idx], S[idx], curvature=c).J
            err[c].append(float(np.abs(J @ dq - true_ds).max()))
    assert np.median(err["refit"]) < 0.7 * np.median(err["none"])


def test_clean_query_on_curved_neighbourhoods_is_not_called_an_outlier_more_often():
    fp = {"none": 0, "refit": 0}
    for q, s, q_nb, s_nb in world.neighbourhoods(0.3, queries=40, seed=2):
        for c in fp:
            fp[c] += int(local_estimate(q, s, q_nb, s_nb, curvature=c).outlier_points.sum())
    assert fp["refit"] <= fp["none"]


def test_offset_outliers_still_detected_and_replaced():
    rng = np.random.default_rng(3)
    det, err = [], []
    for q, s, q_nb, s_nb in world.neighbourhoods(0.3, queries=15, seed=1):
        bad = s_nb.copy()
        rows = rng.choice(len(bad), 30, replace=False)
        bad[rows, 0:2] += 100.0 * np.array([0.6, 0.8])
        s_bad = s.copy()
        s_bad[2:4] += 100.0
        est = local_estimate(q, s_bad, q_nb, bad, curvature="refit")
        det.append(np.mean(~est.fit.inliers[rows, 0]))
        assert est.outlier_points[1]
        err.append(np.linalg.norm(est.s[2:4] - world.features(q)[2:4]))
    assert np.mean(det) >= 0.98
    assert np.median(err) <= 1.0


def test_batch_equals_single_queries():
    nbs = world.neighbourhoods(0.3, queries=6)
    Q, S = np.array([n[0] for n in nbs]), np.array([n[1] for n in nbs])
    Qn, Sn = np.array([n[2] for n in nbs]), np.array([n[3] for n in nbs])
    S[2, 0:2] += 80.0  # one outlier point: labelled and replaced in both paths
    batch = local_estimate_batch(Q, S, Qn, Sn, curvature="refit")
    for b in range(len(nbs)):
        one = local_estimate(Q[b], S[b], Qn[b], Sn[b], curvature="refit")
        np.testing.assert_allclose(batch.J[b], one.J, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(batch.s[b], one.s, rtol=1e-9, atol=1e-9)
        assert (batch.outlier_points[b] == one.outlier_points).all()
    assert batch.outlier_points[2, 0]


def test_least_squares_and_too_few_rows_are_left_first_order():
    """Least squares is the first-order baseline (no refit); with fewer rows than three per
    second-order unknown the first-order fit is kept exactly."""
    q, s, q_nb, s_nb = world.neighbourhoods(0.3, queries=1)[0]
    a = local_estimate(q, s, q_nb, s_nb, estimator="ls", curvature="refit")
    b = local_estimate(q, s, q_nb, s_nb, estimator="ls")
    np.testing.assert_array_equal(a.J, b.J)
    few = local_estimate(q, s, q_nb[:25], s_nb[:25], curvature="refit")  # 26 rows < 30
    ref = local_estimate(q, s, q_nb[:25], s_nb[:25])
    np.testing.assert_array_equal(few.J, ref.J)


def test_bad_arguments():
    q, s, q_nb, s_nb = world.neighbourhoods(0.1, queries=1)[0]
    with pytest.raises(InputError, match="curvature"):
        local_estimate(q, s, q_nb, s_nb, curvature="cubic")
    with pytest.raises(InputError, match="model"):
        local_estimate(q, s, q_nb, s_nb, curvature="refit", model="auto")
