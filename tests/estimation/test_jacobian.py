"""Robust Jacobian fit: known answers, a two-link arm with outliers, properties, statuses, input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uvsopt.errors import InputError, InputTypeError
from uvsopt.estimation import (
    ESTIMATORS,
    STATUSES,
    JacobianFit,
    broyden_update,
    jacobian_error,
    orthogonal_jacobian,
    robust_jacobian,
)

ROBUST = [name for name in ESTIMATORS if name != "ls"]

# --- a planar two-link arm seen by a linear pixel map ---------------------------------------

L1_LEN, L2_LEN = 0.5, 0.4
PIX = np.array([[800.0, 120.0], [-60.0, -750.0]])  # any invertible map: px per metre
PIX_OFFSET = np.array([320.0, 240.0])


def arm_features(Q: np.ndarray) -> np.ndarray:
    """Features (P, 4): [end point (u, v), elbow point (u, v)] of joint vectors Q (P, 2)."""
    Q = np.atleast_2d(Q)
    elbow = L1_LEN * np.stack([np.cos(Q[:, 0]), np.sin(Q[:, 0])], axis=1)
    end = elbow + L2_LEN * np.stack([np.cos(Q.sum(1)), np.sin(Q.sum(1))], axis=1)
    return np.hstack([end @ PIX.T + PIX_OFFSET, elbow @ PIX.T + PIX_OFFSET])


def arm_jacobian(q: np.ndarray) -> np.ndarray:
    """Closed-form feature Jacobian (4, 2) of the two-link arm."""
    s1, c1 = np.sin(q[0]), np.cos(q[0])
    s12, c12 = np.sin(q.sum()), np.cos(q.sum())
    J_end = np.array([[-L1_LEN * s1 - L2_LEN * s12, -L2_LEN * s12],
                      [L1_LEN * c1 + L2_LEN * c12, L2_LEN * c12]])
    J_elbow = np.array([[-L1_LEN * s1, 0.0], [L1_LEN * c1, 0.0]])
    return np.vstack([PIX @ J_end, PIX @ J_elbow])


def arm_neighbourhood(rng, K=80, radius=0.02, noise=0.05, q_c=(0.7, 0.9)):
    q_c = np.asarray(q_c, dtype=float)
    q_k = q_c + rng.uniform(-radius, radius, size=(K, 2))
    s_c = arm_features(q_c)[0] + rng.normal(0, noise, 4)
    s_k = arm_features(q_k) + rng.normal(0, noise, (K, 4))
    return q_c, s_c, q_k, s_k


def corrupt(s_k, kind, frac, rng):
    s = s_k.copy()
    idx = rng.choice(len(s), int(round(frac * len(s))), replace=False)
    if kind == "lost_nan":
        s[idx, 0:2] = np.nan
    elif kind == "lost_zero":
        s[idx, 0:2] = 0.0
    elif kind == "offset":
        s[idx, 0:2] += [100.0, 0.0]
    elif kind == "swap":
        s[idx, 2:4] = s[idx, 0:2]
    return s, idx


def test_closed_form_arm_jacobian_matches_finite_differences():
    q = np.array([0.3, -1.1])
    h = 1e-6
    fd = np.stack([(arm_features(q + e) - arm_features(q - e))[0] / (2 * h)
                   for e in np.eye(2) * h], axis=1)
    np.testing.assert_allclose(arm_jacobian(q), fd, rtol=1e-7, atol=1e-6)


# --- the shared check suite ------------------------------------------------------------------


@pytest.mark.parametrize("pointwise", [False, True])
@pytest.mark.parametrize("name", list(ESTIMATORS))
class TestEveryEstimator:
    def test_exact_linear_map_is_recovered(self, name, pointwise):
        rng = np.random.default_rng(1)
        J = rng.normal(size=(6, 3)) * 400
        dq = rng.uniform(-0.05, 0.05, size=(40, 3))
        fit = robust_jacobian(dq, dq @ J.T, name, pointwise=pointwise)
        assert isinstance(fit, JacobianFit)
        assert fit.status == "ok" and fit.ok
        np.testing.assert_allclose(fit.J, J, rtol=0, atol=1e-9 * np.abs(J).max())
        assert fit.J.shape == (6, 3)
        shape = (40, 3) if pointwise else (40,)
        assert fit.weights.shape == shape and fit.inliers.shape == shape
        assert fit.inliers.dtype == bool and fit.inliers.all()
        assert np.all((fit.weights >= 0) & (fit.weights <= 1))
        assert fit.n_iter >= 1 and fit.solve_time >= 0
        assert np.shape(fit.sigma) == ((3,) if pointwise else ())

    def test_two_link_arm_with_noise_only(self, name, pointwise):
        rng = np.random.default_rng(2)
        q_c, s_c, q_k, s_k = arm_neighbourhood(rng)
        fit = robust_jacobian(q_c - q_k, s_c - s_k, name, pointwise=pointwise)
        J = arm_jacobian(q_c)
        assert fit.ok
        assert jacobian_error(J, fit.J) / np.linalg.norm(J) < 0.02

    def test_too_few_neighbours(self, name, pointwise):
        rng = np.random.default_rng(3)
        dq = rng.normal(size=(3, 3))  # N rows: no redundancy, fewer than N + 1
        fit = robust_jacobian(dq, dq @ rng.normal(size=(4, 3)).T, name, pointwise=pointwise)
        assert fit.status == "too_few_neighbours" and not fit.ok
        assert np.isnan(fit.J).all()

    def test_rank_deficient_neighbourhood(self, name, pointwise):
        rng = np.random.default_rng(4)
        dq = rng.normal(size=(30, 3))
        dq[:, 2] = 2 * dq[:, 0] - dq[:, 1]  # joint 3 moves only with joints 1 and 2
        fit = robust_jacobian(dq, dq @ rng.normal(size=(4, 3)).T, name, pointwise=pointwise)
        assert fit.status == "rank_deficient" and not fit.ok
        assert np.isnan(fit.J).all()


@pytest.mark.parametrize("pointwise", [False, True])
@pytest.mark.parametrize("kind", ["lost_nan", "lost_zero", "offset", "swap"])
@pytest.mark.parametrize("name", ROBUST)
def test_two_link_arm_with_30_percent_outliers(name, kind, pointwise):
    rng = np.random.default_rng(5)
    q_c, s_c, q_k, s_k = arm_neighbourhood(rng)
    bad, idx = corrupt(s_k, kind, 0.3, rng)
    fit = robust_jacobian(q_c - q_k, s_c - bad, name, pointwise=pointwise)
    J = arm_jacobian(q_c)
    assert fit.ok
    assert jacobian_error(J, fit.J) / np.linalg.norm(J) < 0.02
    labels = fit.inliers if not pointwise else fit.inliers[:, 1 if kind == "swap" else 0]
    assert not labels[idx].any()  # every corrupted neighbour is labelled an outlier
    assert labels.mean() > 0.6


@pytest.mark.parametrize("kind", ["lost_zero", "offset", "swap"])
def test_least_squares_breaks_down_on_the_same_data(kind):
    """The outlier test can fail: LLS on the same neighbourhoods is far off."""
    rng = np.random.default_rng(5)
    q_c, s_c, q_k, s_k = arm_neighbourhood(rng)
    bad, _ = corrupt(s_k, kind, 0.3, rng)
    J = arm_jacobian(q_c)
    fit = robust_jacobian(q_c - q_k, s_c - bad, "ls")
    assert jacobian_error(J, fit.J) / np.linalg.norm(J) > 0.1


@pytest.mark.parametrize("kind", ["offset", "swap"])
def test_gm_holds_at_45_percent(kind):
    rng = np.random.default_rng(6)
    q_c, s_c, q_k, s_k = arm_neighbourhood(rng, K=100)
    clean = robust_jacobian(q_c - q_k, s_c - s_k, pointwise=True)
    bad, _ = corrupt(s_k, kind, 0.45, rng)
    fit = robust_jacobian(q_c - q_k, s_c - bad, pointwise=True)
    J = arm_jacobian(q_c)
    assert jacobian_error(J, fit.J) <= 1.5 * jacobian_error(J, clean.J) + 1e-9


# --- NaN handling ----------------------------------------------------------------------------


def test_nan_point_is_left_out_of_that_points_fit_only():
    rng = np.random.default_rng(7)
    J = rng.normal(size=(4, 2)) * 100
    dq = rng.normal(size=(20, 2)) * 0.03
    ds = dq @ J.T + rng.normal(0, 0.5, (20, 4))
    ds_nan = ds.copy()
    ds_nan[3, 0:2] = np.nan
    fit = robust_jacobian(dq, ds_nan, "ls", pointwise=True)
    keep = np.arange(20) != 3
    point1 = robust_jacobian(dq[keep], ds[keep, 0:2], "ls").J
    point2 = robust_jacobian(dq, ds[:, 2:4], "ls").J
    np.testing.assert_allclose(fit.J, np.vstack([point1, point2]), rtol=1e-12)
    assert fit.weights[3, 0] == 0 and not fit.inliers[3, 0]
    assert fit.weights[3, 1] == 1 and fit.inliers[3, 1]
    zeros = ds.copy()
    zeros[3, 0:2] = 0.0  # NaN is not the same as a zero reading
    assert not np.allclose(robust_jacobian(dq, zeros, "ls", pointwise=True).J, fit.J)


def test_nan_row_is_left_out_of_the_whole_vector_fit():
    rng = np.random.default_rng(8)
    dq = rng.normal(size=(20, 2))
    ds = dq @ rng.normal(size=(4, 2)).T + rng.normal(0, 0.1, (20, 4))
    ds[5, 3] = np.nan
    fit = robust_jacobian(dq, ds, "ls")
    keep = np.arange(20) != 5
    np.testing.assert_allclose(fit.J, robust_jacobian(dq[keep], ds[keep], "ls").J, rtol=1e-12)
    assert fit.weights[5] == 0 and not fit.inliers[5]


def test_point_lost_everywhere_fails_alone():
    rng = np.random.default_rng(9)
    dq = rng.normal(size=(20, 2))
    J = rng.normal(size=(4, 2))
    ds = dq @ J.T
    ds[2:, 2:4] = np.nan  # point 2 tracked in 2 neighbours only
    fit = robust_jacobian(dq, ds, pointwise=True)
    assert fit.status == "too_few_neighbours"
    np.testing.assert_allclose(fit.J[:2], J[:2], atol=1e-9)
    assert np.isnan(fit.J[2:]).all()


# --- statuses and settings -------------------------------------------------------------------


def test_max_iter_status_keeps_a_usable_jacobian():
    rng = np.random.default_rng(10)
    q_c, s_c, q_k, s_k = arm_neighbourhood(rng)
    bad, _ = corrupt(s_k, "offset", 0.3, rng)
    fit = robust_jacobian(q_c - q_k, s_c - bad, max_iter=1)
    assert fit.status == "max_iter" and fit.ok
    assert np.isfinite(fit.J).all()
    assert set(STATUSES) == {"ok", "max_iter", "too_few_neighbours", "rank_deficient"}


@pytest.mark.parametrize("init", ["lts", "median", "raw"])
@pytest.mark.parametrize("sigma_update", ["mad", "fixed"])
@pytest.mark.parametrize("refine", ["ls", "none"])
def test_every_variant_recovers_a_linear_map(init, sigma_update, refine):
    rng = np.random.default_rng(11)
    J = rng.normal(size=(4, 3)) * 200
    dq = rng.normal(size=(50, 3)) * 0.02
    fit = robust_jacobian(dq, dq @ J.T, init=init, sigma_update=sigma_update, refine=refine)
    np.testing.assert_allclose(fit.J, J, atol=1e-9 * np.abs(J).max())


# --- properties ------------------------------------------------------------------------------


def _noisy_problem(seed: int, K: int = 40, outliers: int = 8):
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(4, 3)) * 300
    dq = rng.uniform(-0.03, 0.03, size=(K, 3))
    ds = dq @ J.T + rng.normal(0, 0.5, (K, 4))
    ds[:outliers, 0:2] += rng.uniform(60, 150, size=(outliers, 2))
    return J, dq, ds


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), pointwise=st.booleans())
def test_permuting_the_neighbours_changes_nothing(seed, pointwise):
    _, dq, ds = _noisy_problem(seed)
    perm = np.random.default_rng(seed + 1).permutation(len(dq))
    a = robust_jacobian(dq, ds, pointwise=pointwise)
    b = robust_jacobian(dq[perm], ds[perm], pointwise=pointwise)
    np.testing.assert_allclose(b.J, a.J, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(b.inliers, a.inliers[perm])
    np.testing.assert_allclose(b.weights, a.weights[perm], atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), c=st.floats(0.05, 20.0), sign=st.sampled_from([-1, 1]))
def test_scaling_ds_scales_the_jacobian(seed, c, sign):
    _, dq, ds = _noisy_problem(seed)
    a = robust_jacobian(dq, ds, pointwise=True)
    b = robust_jacobian(dq, sign * c * ds, pointwise=True)
    np.testing.assert_allclose(b.J, sign * c * a.J, rtol=1e-8, atol=1e-8 * c)
    np.testing.assert_array_equal(b.inliers, a.inliers)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_change_of_joint_coordinates(seed):
    """q' = A q, so dq' = dq A^T and ds = J dq = (J A^-1) dq': the fit must give J A^-1."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3))
    while np.linalg.cond(A) > 50:
        A = rng.normal(size=(3, 3))
    _, dq, ds = _noisy_problem(seed)
    a = robust_jacobian(dq, ds, pointwise=True)
    b = robust_jacobian(dq @ A.T, ds, pointwise=True)
    np.testing.assert_allclose(b.J, a.J @ np.linalg.inv(A), rtol=1e-6,
                               atol=1e-7 * np.abs(a.J).max())
    np.testing.assert_array_equal(b.inliers, a.inliers)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), n_out=st.integers(0, 12))
def test_fewer_outliers_than_the_breakdown_move_the_jacobian_little(seed, n_out):
    J, dq, ds = _noisy_problem(seed, K=40, outliers=0)
    clean = robust_jacobian(dq, ds, pointwise=True)
    rng = np.random.default_rng(seed + 2)
    bad = ds.copy()
    rows = rng.choice(40, n_out, replace=False)
    bad[rows] += rng.uniform(-500, 500, size=(n_out, 4)) + 80 * np.sign(rng.normal(size=4))
    fit = robust_jacobian(dq, bad, pointwise=True)
    assert jacobian_error(clean.J, fit.J) < 0.05 * np.linalg.norm(J)


# --- Broyden, orthogonal motions, error ------------------------------------------------------


def test_broyden_secant_condition_and_zero_step():
    rng = np.random.default_rng(12)
    J = rng.normal(size=(4, 3))
    dq, ds = rng.normal(size=3), rng.normal(size=4)
    J1 = broyden_update(J, dq, ds)
    np.testing.assert_allclose(J1 @ dq, ds, rtol=1e-12)
    np.testing.assert_allclose(J1 - J, np.outer(ds - J @ dq, dq) / (dq @ dq), rtol=1e-12)
    half = broyden_update(J, dq, ds, alpha=0.5)
    np.testing.assert_allclose(half, J + 0.5 * (J1 - J), rtol=1e-12)
    same = broyden_update(J, np.zeros(3), ds)
    np.testing.assert_array_equal(same, J)
    assert same is not J


def test_broyden_converges_on_a_linear_map():
    rng = np.random.default_rng(13)
    J_true = rng.normal(size=(8, 4)) * 500
    J = np.zeros((8, 4))
    errors = []
    for _ in range(200):
        dq = rng.normal(size=4) * 0.01
        J = broyden_update(J, dq, J_true @ dq)
        errors.append(jacobian_error(J_true, J))
    # Each update removes the error along dq: E <- E (I - dq dq^T / dq^T dq).
    assert errors[-1] < 1e-8 * np.linalg.norm(J_true)
    slack = 1e-10 * np.linalg.norm(J_true)  # rounding
    assert all(b <= a + slack for a, b in zip(errors, errors[1:], strict=False))


def test_orthogonal_motions_recover_a_linear_map_exactly():
    rng = np.random.default_rng(14)
    J = rng.normal(size=(8, 4)) * 300
    delta = np.array([0.01, -0.02, 0.005, 0.03])
    ds = (J * delta).T  # row j: J e_j delta_j
    np.testing.assert_allclose(orthogonal_jacobian(ds, delta), J, rtol=1e-12)
    np.testing.assert_allclose(orthogonal_jacobian(ds * 2, 0.02)[:, 0], J[:, 0] * delta[0] / 0.01)


def test_orthogonal_motions_on_the_arm_converge_to_the_closed_form():
    q = np.array([0.4, 1.2])
    J = arm_jacobian(q)
    for delta, tol in [(1e-2, 1e-2), (1e-4, 1e-4)]:
        ds = np.stack([arm_features(q + e)[0] - arm_features(q)[0] for e in np.eye(2) * delta])
        assert jacobian_error(J, orthogonal_jacobian(ds, delta)) / np.linalg.norm(J) < tol


def test_jacobian_error_is_the_frobenius_norm():
    assert jacobian_error(np.zeros((2, 2)), [[3.0, 0.0], [0.0, 4.0]]) == pytest.approx(5.0)
    assert np.isnan(jacobian_error(np.zeros((1, 1)), [[np.nan]]))


# --- bad input -------------------------------------------------------------------------------

GOOD_DQ = np.ones((10, 2)) * np.arange(10)[:, None] * [1, -1] + np.eye(10, 2)
GOOD_DS = np.zeros((10, 4))


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        (dict(dq=np.ones(10)), InputError, r"dq must have shape \(any, any\), got shape \(10,\)"),
        (dict(ds=np.zeros((9, 4))), InputError, r"ds must have shape \(10, any\), got"),
        (dict(dq=np.full((10, 2), np.nan)), InputError, "dq must not contain NaN"),
        (dict(ds=np.full((10, 4), np.inf)), InputError, "ds must be finite"),
        (dict(dq="abc"), InputTypeError, "dq must be an array of numbers"),
        (dict(estimator="tukey"), InputError, "estimator must be one of"),
        (dict(max_iter=0), InputError, "max_iter must be > 0"),
        (dict(max_iter=2.5), InputTypeError, "max_iter must be an int"),
        (dict(tol=-1.0), InputError, "tol must be >= 0"),
        (dict(sigma_update="median"), InputError, "sigma_update must be one of"),
        (dict(init="ransac"), InputError, "init must be one of"),
        (dict(refine="irls"), InputError, "refine must be one of"),
        (dict(ds=np.zeros((10, 3)), pointwise=True), InputError, "even number of columns"),
    ],
)
def test_bad_input_names_the_argument(kwargs, error, match):
    args = dict(dq=GOOD_DQ, ds=GOOD_DS) | kwargs
    with pytest.raises(error, match=match):
        robust_jacobian(**args)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: broyden_update(np.zeros((2, 2)), [1.0, 0, 0], [1.0, 0]), r"dq must have shape"),
        (lambda: broyden_update(np.zeros((2, 2)), [1.0, 0], [1.0]), r"ds must have shape \(2,\)"),
        (lambda: broyden_update(np.zeros((2, 2)), [1.0, 0], [1.0, 0], 1.5), "alpha must be in"),
        (lambda: broyden_update(np.zeros((2, 2)), [1.0, 0], [1.0, 0], 0.0), "alpha must be > 0"),
        (lambda: orthogonal_jacobian(np.zeros((2, 3)), [0.1, 0.0]), "delta must be non-zero"),
        (lambda: orthogonal_jacobian(np.zeros((2, 3)), [0.1, 0.1, 0.1]), "delta must be a"),
        (lambda: jacobian_error(np.zeros((2, 2)), np.zeros((2, 3))), r"J must have shape"),
    ],
)
def test_bad_input_of_the_other_estimators(call, match):
    with pytest.raises(InputError, match=match):
        call()


def test_inputs_are_not_modified():
    rng = np.random.default_rng(15)
    dq = rng.normal(size=(20, 2))
    ds = dq @ rng.normal(size=(4, 2)).T
    ds[3, 0:2] = np.nan
    dq0, ds0 = dq.copy(), ds.copy()
    for pointwise in (False, True):
        robust_jacobian(dq, ds, pointwise=pointwise)
    np.testing.assert_array_equal(dq, dq0)
    np.testing.assert_array_equal(ds, ds0)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_a_neighbourhood_that_never_moved_is_rank_deficient(name):
    ds = np.random.default_rng(16).normal(size=(30, 8))
    fit = robust_jacobian(np.zeros((30, 4)), ds, name)
    assert fit.status == "rank_deficient" and np.isnan(fit.J).all()


@pytest.mark.parametrize("pointwise", [False, True])
def test_no_neighbours_at_all(pointwise):
    fit = robust_jacobian(np.zeros((0, 3)), np.zeros((0, 4)), pointwise=pointwise)
    assert fit.status == "too_few_neighbours"
    assert fit.J.shape == (4, 3) and np.isnan(fit.J).all()
    assert fit.weights.shape == ((0, 2) if pointwise else (0,))


def test_l1_weights_stay_in_the_unit_interval_and_singular_cases_are_statuses():
    dq = np.array([[0.0, 0.0]] * 6 + [[1.0, 1.0]])  # rank 1, exactly fitting ds
    assert robust_jacobian(dq, np.zeros((7, 1)), "l1").status == "rank_deficient"
    one_row = [[0.0], [np.nan], [np.nan], [np.nan]]
    fit = robust_jacobian(np.random.default_rng(0).normal(size=(4, 3)), one_row, "l1")
    assert fit.status == "too_few_neighbours"
    rng = np.random.default_rng(17)
    dq = rng.normal(size=(30, 3))
    ds = dq @ rng.normal(size=(2, 3)).T + rng.normal(0, 1e-9, (30, 2))
    for refine in ("ls", "none"):
        w = robust_jacobian(dq, ds, "l1", refine=refine).weights
        assert (w >= 0).all() and (w <= 1).all()


def test_an_overflowing_jacobian_is_not_reported_ok():
    fit = robust_jacobian([[5.1e-308], [5.1e-308], [1.02e-307]], [[3542.0], [3542.0], [7084.0]])
    assert not fit.ok or np.isfinite(fit.J).all()


@pytest.mark.parametrize("pointwise", [False, True])
@pytest.mark.parametrize("exp", [-300, -200, -160, 160, 200, 300])
def test_joint_differences_of_any_magnitude_give_the_exact_map(exp, pointwise):
    # dq scaled by 10^exp, the same ds: J scales by 10^-exp. The squares of dq overflow or
    # underflow at these magnitudes; the column scale must not.
    rng = np.random.default_rng(18)
    J = rng.normal(size=(8, 4))
    dq = rng.normal(size=(30, 4))
    fit = robust_jacobian(dq * 10.0**exp, dq @ J.T, pointwise=pointwise)
    assert fit.status == "ok"
    np.testing.assert_allclose(fit.J * 10.0**exp, J, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("pointwise", [False, True])
def test_no_feature_columns_are_refused(pointwise):
    with pytest.raises(InputError, match="ds must have at least one feature column"):
        robust_jacobian(GOOD_DQ, np.zeros((10, 0)), pointwise=pointwise)


def test_complex_differences_are_refused():
    with pytest.raises(InputTypeError, match="dq must be real"):
        robust_jacobian(GOOD_DQ + 1j, GOOD_DS)
    with pytest.raises(InputTypeError, match="ds must be real"):
        robust_jacobian(GOOD_DQ, GOOD_DS.astype(complex))


@pytest.mark.parametrize("estimator", ROBUST)
@pytest.mark.parametrize(
    "case", ["clean", "lost_rows", "fixed_scale", "no_refine", "one_iteration", "no_offset"]
)
def test_one_problem_fits_as_in_a_batch(estimator, case):
    """One problem (the servo's query, fitted on its own path) gives the numbers of the same
    problem inside a batch: coefficients, weights, labels, scale, iterations and status."""
    from uvsopt.estimation.jacobian import fit_settings, group_features, irls_fit

    rng = np.random.default_rng(7)
    K, N, m = 60, 3, 3
    dq = rng.normal(scale=0.05, size=(K, N))
    J = rng.normal(scale=300.0, size=(2 * m, N))
    ds = dq @ J.T + 40.0 + rng.normal(scale=0.5, size=(K, 2 * m))
    pts = ds.reshape(K, m, 2)
    bad = rng.random((K, m)) < 0.25
    pts[bad] += rng.normal(scale=60.0, size=(int(bad.sum()), 2))
    if case == "lost_rows":
        pts[rng.random((K, m)) < 0.2] = np.nan
    X, offset = np.concatenate([dq, np.ones((K, 1))], axis=1), N
    if case == "no_offset":
        X, offset = dq, None
    Yt, valid = group_features(ds[None], True, "ds")
    est, kw = fit_settings(
        estimator,
        max_iter=2 if case == "one_iteration" else 20,
        sigma_update="fixed" if case == "fixed_scale" else "mad",
        refine="none" if case == "no_refine" else "ls",
    )
    one = irls_fit(X[None], Yt, valid, est, offset_col=offset, **kw)
    two = irls_fit(np.stack([X, X]), np.concatenate([Yt, Yt]), np.concatenate([valid, valid]),
                   est, offset_col=offset, **kw)
    assert np.isfinite(one.coef).all()
    np.testing.assert_allclose(one.coef[0], two.coef[0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(one.weights[0], two.weights[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(one.inliers[0], two.inliers[0])
    np.testing.assert_allclose(one.sigma[0], two.sigma[0], rtol=1e-9)
    assert one.n_iter[0] == two.n_iter[0] and one.status[0] == two.status[0]
    if case == "one_iteration":
        assert one.status[0] in ("max_iter", "ok") and one.n_iter[0] == 4
    if offset is not None and estimator != "l1":  # (the model fits: the outliers are found)
        assert not one.inliers[0][bad.T & valid[0]].any()
