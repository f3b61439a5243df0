"""Tests of uvsopt.trifocal.tensor against independent computations and textbook identities."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from uvsopt.errors import InputError, InputTypeError, UvsoptError
from uvsopt.trifocal.tensor import (
    cameras_from_tensor,
    canonical_transform,
    canonicalize,
    epipoles,
    estimate_tensor,
    estimate_tensor_full,
    six_point_tensors,
    tensor_from_cameras,
    tensor_to_vector,
    transfer_point,
    vector_to_tensor,
)

K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])


def rotation(axis_angle) -> np.ndarray:
    """The rotation matrix of a rotation vector (SciPy's, independent of the package)."""
    return Rotation.from_rotvec(np.asarray(axis_angle, float)).as_matrix()


def rz(phi: float) -> np.ndarray:
    return rotation([0.0, 0.0, phi])


def camera(R, t, intrinsics=K) -> np.ndarray:
    return intrinsics @ np.column_stack([R, t])


def scene(rng, n: int) -> np.ndarray:
    """n homogeneous points in a box 2-3 m in front of the world origin."""
    return np.column_stack([rng.uniform(-0.6, 0.6, (n, 2)), rng.uniform(2.0, 3.0, n), np.ones(n)])


def project(P, X) -> np.ndarray:
    y = X @ P.T
    return y[:, :2] / y[:, 2:]


def three_cameras(rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A non-canonical first camera and two others, all looking at the scene box."""
    P1, P2, P3 = (
        camera(rotation(rng.uniform(-0.15, 0.15, 3)), rng.uniform(-0.3, 0.3, 3))
        for _ in range(3)
    )
    return P1, P2, P3


def normalized(T) -> np.ndarray:
    """Unit Frobenius norm, largest-magnitude element positive: compares tensors up to scale."""
    T = np.asarray(T) / np.linalg.norm(T)
    return T * np.sign(T.flat[np.argmax(np.abs(T))])


def tensor_by_elements(P1, P2, P3) -> np.ndarray:
    """T_i^{qr} = a_i^q b_4^r - a_4^q b_i^r, element by element, after P1 -> [I | 0].

    Canonicalised with H = [[M^-1, -M^-1 p4], [0, 1]] for P1 = [M | p4] (not the pseudo-inverse
    the library uses).
    """
    M, p4 = P1[:, :3], P1[:, 3]
    Minv = np.linalg.inv(M)
    H = np.zeros((4, 4))
    H[:3, :3] = Minv
    H[:3, 3] = -Minv @ p4
    H[3, 3] = 1.0
    A, B = P2 @ H, P3 @ H
    T = np.zeros((3, 3, 3))
    for i in range(3):
        for q in range(3):
            for r in range(3):
                T[i, q, r] = A[q, i] * B[r, 3] - A[q, 3] * B[r, i]
    return T


def skew(v) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def triplets(rng, n, cams=None):
    cams = three_cameras(rng) if cams is None else cams
    X = scene(rng, n)
    return cams, [project(P, X) for P in cams]


# --- tensors from cameras ---------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_tensor_from_cameras_matches_element_by_element_formula(seed):
    rng = np.random.default_rng(seed)
    P1, P2, P3 = (rng.normal(size=(3, 4)) for _ in range(3))  # arbitrary, non-canonical
    expected = tensor_by_elements(P1, P2, P3)
    T = tensor_from_cameras(P1, P2, P3)
    # Same camera centre scaling (c[3] = 1), so even the scale agrees.
    np.testing.assert_allclose(T, expected, rtol=1e-8, atol=1e-10 * np.abs(expected).max())
    np.testing.assert_allclose(normalized(T), normalized(expected), atol=1e-9)


def test_tensor_from_cameras_is_the_formula_for_a_canonical_first_camera():
    rng = np.random.default_rng(0)
    P2, P3 = rng.normal(size=(3, 4)), rng.normal(size=(3, 4))
    T = tensor_from_cameras(np.column_stack([np.eye(3), np.zeros(3)]), P2, P3)
    for i in range(3):
        expected = np.outer(P2[:, i], P3[:, 3]) - np.outer(P2[:, 3], P3[:, i])
        np.testing.assert_allclose(T[i], expected, atol=1e-14)


def test_tensor_from_cameras_is_up_to_scale_in_each_camera():
    rng = np.random.default_rng(1)
    P1, P2, P3 = three_cameras(rng)
    T = tensor_from_cameras(P1, P2, P3)
    T_scaled = tensor_from_cameras(-2.0 * P1, 3.0 * P2, 0.5 * P3)
    np.testing.assert_allclose(normalized(T_scaled), normalized(T), atol=1e-10)


def test_tensor_is_invariant_to_a_change_of_world_frame():
    rng = np.random.default_rng(2)
    P1, P2, P3 = three_cameras(rng)
    G = rng.normal(size=(4, 4))  # any projective change of 3D coordinates
    T = tensor_from_cameras(P1, P2, P3)
    TG = tensor_from_cameras(P1 @ G, P2 @ G, P3 @ G)
    np.testing.assert_allclose(normalized(TG), normalized(T), atol=1e-9)


def test_canonical_transform_makes_the_first_camera_canonical():
    rng = np.random.default_rng(3)
    P1, P2, P3 = three_cameras(rng)
    H = canonical_transform(P1)
    np.testing.assert_allclose(P1 @ H, np.column_stack([np.eye(3), np.zeros(3)]), atol=1e-12)
    assert H[3, 3] == pytest.approx(1.0)  # the last column is the centre, scaled to c[3] = 1
    P2c, P3c = canonicalize(P1, P2, P3)
    np.testing.assert_allclose(P2c, P2 @ H)
    np.testing.assert_allclose(P3c, P3 @ H)
    np.testing.assert_allclose(canonical_transform(np.column_stack([np.eye(3), np.zeros(3)])),
                               np.eye(4), atol=1e-14)


def test_canonical_transform_rejects_a_rank_deficient_camera():
    P1 = np.zeros((3, 4))
    P1[0, 0] = P1[1, 1] = 1.0
    with pytest.raises(InputError, match="P1 must have rank 3"):
        canonical_transform(P1)


# --- the element numbering and the special case of docs/method.md §6 -------------------------


def test_vector_numbering_runs_down_the_columns_of_each_slice():
    T = vector_to_tensor(np.arange(1.0, 28.0))  # T holds tau's 1-based numbers
    np.testing.assert_array_equal(T[0], [[1, 4, 7], [2, 5, 8], [3, 6, 9]])
    np.testing.assert_array_equal(T[1][:, 0], [10, 11, 12])
    np.testing.assert_array_equal(T[2][:, 2], [25, 26, 27])
    np.testing.assert_array_equal(tensor_to_vector(T), np.arange(1.0, 28.0))


def special_case(phi, Z, phi_g, z_g) -> np.ndarray:
    start = np.column_stack([np.eye(3), np.zeros(3)])
    current = np.column_stack([rz(phi), [0.0, 0.0, Z]])
    goal = np.column_stack([rz(phi_g), [0.0, 0.0, z_g]])
    return tensor_to_vector(tensor_from_cameras(start, current, goal))


def special_case_by_hand(phi, Z, phi_g, z_g) -> dict[int, float]:
    """T_j = a_j b4ᵀ - a4 b_jᵀ with A = R_z(phi), a4 = (0, 0, Z), B = R_z(phi_g), b4 = (0, 0, z_g).

    a_j b4ᵀ fills column 3 of T_j with z_g a_j; a4 b_jᵀ fills row 3 with Z b_j. So
    T_1 = [[0, 0, z_g c], [0, 0, z_g s], [-Z c_g, -Z s_g, 0]],
    T_2 = [[0, 0, -z_g s], [0, 0, z_g c], [Z s_g, -Z c_g, 0]], T_3 = (z_g - Z) e3 e3ᵀ.
    Numbered down the columns (1-based):
    """
    c, s, cg, sg = np.cos(phi), np.sin(phi), np.cos(phi_g), np.sin(phi_g)
    return {
        3: -Z * cg, 6: -Z * sg, 7: z_g * c, 8: z_g * s,
        12: Z * sg, 15: -Z * cg, 16: -z_g * s, 17: z_g * c,
        27: z_g - Z,
    }


@settings(max_examples=30, deadline=None)
@given(
    phi=st.floats(0.05, 3.0),
    Z=st.floats(0.05, 0.6),
    phi_g=st.floats(0.05, 3.0),
    z_g=st.floats(0.05, 0.6),
)
def test_special_case_has_exactly_the_nine_elements_of_spec(phi, Z, phi_g, z_g):
    if abs(Z - z_g) < 1e-3:  # tau_27 = z_g - Z vanishes where the current depth is the goal's
        Z = z_g + 0.01
    tau = special_case(phi, Z, phi_g, z_g)
    expected = np.zeros(27)
    for k, value in special_case_by_hand(phi, Z, phi_g, z_g).items():
        expected[k - 1] = value
    np.testing.assert_allclose(tau, expected, atol=1e-14)
    # The source lists tau_3, 6, 7, 8, 12, 15, 16, 17, 27: with this numbering the list is right.
    assert sorted(np.flatnonzero(np.abs(tau) > 1e-12) + 1) == [3, 6, 7, 8, 12, 15, 16, 17, 27]


def test_special_case_loses_tau_6_and_tau_12_without_goal_rotation():
    tau = special_case(0.7, 0.2, 0.0, 0.4)
    assert sorted(np.flatnonzero(np.abs(tau) > 1e-12) + 1) == [3, 7, 8, 15, 16, 17, 27]


# --- textbook identities ---------------------------------------------------------------------


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_incidence_relation_holds_for_true_triplets(seed):
    rng = np.random.default_rng(seed)
    cams, xs = triplets(rng, 10)
    T = normalized(tensor_from_cameras(*cams))
    for a, b, c in zip(*xs, strict=True):
        y1, y2, y3 = (np.append(x, 1.0) / np.linalg.norm(np.append(x, 1.0)) for x in (a, b, c))
        M = skew(y2) @ np.einsum("i,iqr->qr", y1, T) @ skew(y3)
        assert np.abs(M).max() < 1e-10


def test_incidence_relation_fails_for_a_wrong_triplet():
    rng = np.random.default_rng(4)
    cams, (x1, x2, x3) = triplets(rng, 2)
    T = normalized(tensor_from_cameras(*cams))
    y1, y2, y3 = np.append(x1[0], 1), np.append(x2[0], 1), np.append(x3[1], 1)
    M = skew(y2 / np.linalg.norm(y2)) @ np.einsum("i,iqr->qr", y1 / np.linalg.norm(y1), T)
    assert np.abs(M @ skew(y3 / np.linalg.norm(y3))).max() > 1e-4


def test_epipoles_are_the_images_of_the_first_camera_centre():
    rng = np.random.default_rng(5)
    P1, P2, P3 = three_cameras(rng)
    C1 = np.linalg.svd(P1)[2][-1]
    e2, e3 = epipoles(tensor_from_cameras(P1, P2, P3))
    for e, P in ((e2, P2), (e3, P3)):
        expected = P @ C1
        expected = expected / np.linalg.norm(expected)
        assert abs(abs(e @ expected) - 1.0) < 1e-10
        assert np.linalg.norm(e) == pytest.approx(1.0)


def test_cameras_from_tensor_reproduce_the_tensor():
    rng = np.random.default_rng(6)
    T = tensor_from_cameras(*three_cameras(rng))
    P2, P3 = cameras_from_tensor(T)
    canonical = np.column_stack([np.eye(3), np.zeros(3)])
    np.testing.assert_allclose(
        normalized(tensor_from_cameras(canonical, P2, P3)), normalized(T), atol=1e-9
    )


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_transfer_of_true_points_is_exact(seed):
    rng = np.random.default_rng(seed)
    cams, (x1, x2, x3) = triplets(rng, 30)
    T = tensor_from_cameras(*cams)
    np.testing.assert_allclose(transfer_point(T, x1, x2), x3, atol=1e-6)
    np.testing.assert_allclose(transfer_point(T.transpose(0, 2, 1), x1, x3), x2, atol=1e-6)


def test_transfer_propagates_nan_and_checks_shapes():
    rng = np.random.default_rng(7)
    cams, (x1, x2, _) = triplets(rng, 5)
    x1[2] = np.nan
    out = transfer_point(tensor_from_cameras(*cams), x1, x2)
    assert np.isnan(out[2]).all() and np.isfinite(np.delete(out, 2, axis=0)).all()
    with pytest.raises(InputError, match=r"x2 must have shape \(5, 2\)"):
        transfer_point(tensor_from_cameras(*cams), x1, x2[:4])


# --- estimation -------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [7, 8, 20, 200])
def test_estimate_recovers_the_tensor_from_noise_free_triplets(n):
    rng = np.random.default_rng(n)
    cams, xs = triplets(rng, n)
    T = estimate_tensor(*xs)
    np.testing.assert_allclose(normalized(T), normalized(tensor_from_cameras(*cams)), atol=1e-8)
    fit = estimate_tensor_full(*xs)
    assert fit.status == "ok" and fit.ok and fit.n_trials == 0 and fit.inliers.all()
    assert fit.residual < 1e-6 and fit.solve_time > 0


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(7, 40))
def test_estimate_recovers_random_configurations(seed, n):
    rng = np.random.default_rng(seed)
    cams, xs = triplets(rng, n)
    T = estimate_tensor(*xs)
    np.testing.assert_allclose(normalized(T), normalized(tensor_from_cameras(*cams)), atol=1e-8)
    # The order of the triplets does not matter.
    perm = rng.permutation(n)
    T_perm = estimate_tensor(*(x[perm] for x in xs))
    np.testing.assert_allclose(normalized(T_perm), normalized(T), atol=1e-9)


def test_estimate_with_noise_is_close():
    rng = np.random.default_rng(8)
    cams, xs = triplets(rng, 100)
    noisy = [x + rng.normal(0, 0.5, x.shape) for x in xs]
    fit = estimate_tensor_full(*noisy)
    assert fit.ok
    err = np.linalg.norm(transfer_point(fit.T, *noisy[:2]) - xs[2], axis=1)
    assert np.median(err) < 1.0
    assert 0.3 < fit.residual < 2.0  # the residual is measured against the noisy points


def test_gold_standard_keeps_exact_data_exact():
    rng = np.random.default_rng(19)
    cams, xs = triplets(rng, 9)
    fit = estimate_tensor_full(*xs, refine=True)
    assert fit.ok and fit.residual < 1e-6
    np.testing.assert_allclose(normalized(fit.T), normalized(tensor_from_cameras(*cams)),
                               atol=1e-8)


def test_gold_standard_improves_estimates_from_few_noisy_triplets():
    algebraic, gold = [], []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        cams, xs = triplets(rng, 8)
        X_test = scene(rng, 50)
        test = [project(P, X_test) for P in cams]
        noisy = [x + rng.normal(0, 0.5, x.shape) for x in xs]
        for refine, errors in ((False, algebraic), (True, gold)):
            T = estimate_tensor(*noisy, refine=refine)
            errors.append(np.median(np.linalg.norm(transfer_point(T, *test[:2]) - test[2], axis=1)))
    assert np.median(gold) < 0.9 * np.median(algebraic)


def noisy_with_mismatches(seed: int, n: int = 200, noise: float = 0.5, outliers: float = 0.3):
    rng = np.random.default_rng(seed)
    cams, xs = triplets(rng, n)
    noisy = [x + rng.normal(0, noise, x.shape) for x in xs]
    bad = rng.permutation(n)[: int(outliers * n)]
    view = rng.integers(0, 3, len(bad))
    for k, j in zip(bad, view, strict=True):  # a mismatch: a wrong point in one of the views
        noisy[j][k] = rng.uniform([0, 0], [640, 480])
    good = np.ones(n, bool)
    good[bad] = False
    return cams, xs, noisy, good


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ransac_transfers_inliers_within_a_pixel(seed):
    cams, clean, noisy, good = noisy_with_mismatches(seed)
    fit = estimate_tensor_full(*noisy, ransac=True, rng=seed)
    assert fit.status == "ok" and fit.n_trials > 0
    transferred = transfer_point(fit.T, noisy[0][good], noisy[1][good])
    error = np.median(np.linalg.norm(transferred - clean[2][good], axis=1))
    assert error < 1.0
    # The transfer amplifies the noise of views 1 and 2 by a factor the geometry sets; the true
    # tensor on the same noisy points is the floor, and the estimate stays close to it.
    floor = transfer_point(tensor_from_cameras(*cams), noisy[0][good], noisy[1][good])
    assert error < np.median(np.linalg.norm(floor - clean[2][good], axis=1)) + 0.15
    assert fit.inliers[~good].mean() < 0.05  # mismatches rejected
    assert fit.inliers[good].mean() > 0.85  # most good triplets kept
    # Without RANSAC the mismatches ruin the estimate: the test above can fail.
    plain = estimate_tensor(*noisy)
    wrong = transfer_point(plain, noisy[0][good], noisy[1][good])
    assert np.median(np.linalg.norm(wrong - clean[2][good], axis=1)) > 5.0


@pytest.mark.parametrize("seed", [0, 1])
def test_ransac_copes_with_a_short_first_baseline(seed):
    # The current camera 2 cm from the start camera, as early in a servo: minimal samples are
    # then very noise-sensitive, and RANSAC must still find the whole consensus set.
    rng = np.random.default_rng(100 + seed)
    R = rotation([0.05, -0.1, 0.02])
    cams = (camera(R, [0.1, 0.2, -0.2]), camera(R, [0.115, 0.21, -0.2]),
            camera(rotation([-0.1, 0.1, 0.1]), [-0.2, 0.1, -0.25]))
    _, clean = triplets(rng, 200, cams)
    noisy = [x + rng.normal(0, 0.5, x.shape) for x in clean]
    bad = rng.permutation(200)[:60]
    for k in bad:
        noisy[rng.integers(3)][k] = rng.uniform([0, 0], [640, 480])
    good = np.ones(200, bool)
    good[bad] = False
    fit = estimate_tensor_full(*noisy, ransac=True, rng=seed)
    assert fit.ok and fit.n_trials < 300
    assert fit.inliers[good].mean() > 0.8 and not fit.inliers[~good].any()


def test_ransac_is_reproducible_with_a_seed():
    _, _, noisy, _ = noisy_with_mismatches(3)
    a = estimate_tensor_full(*noisy, ransac=True, rng=11)
    b = estimate_tensor_full(*noisy, ransac=True, rng=np.random.default_rng(11))
    np.testing.assert_array_equal(a.T, b.T)
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_ransac_on_noise_free_data_is_exact():
    rng = np.random.default_rng(9)
    cams, xs = triplets(rng, 50)
    fit = estimate_tensor_full(*xs, ransac=True, rng=0)
    assert fit.ok and fit.inliers.all()
    np.testing.assert_allclose(normalized(fit.T), normalized(tensor_from_cameras(*cams)),
                               atol=1e-8)


# --- the six-point solver ---------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_six_point_solutions_include_the_true_tensor(seed):
    rng = np.random.default_rng(seed)
    cams, xs = triplets(rng, 6)
    Ts = six_point_tensors(*xs)
    assert 1 <= len(Ts) <= 3
    truth = normalized(tensor_from_cameras(*cams))
    assert min(np.abs(normalized(T) - truth).max() for T in Ts) < 1e-7


def test_six_point_solutions_fit_noisy_triplets_exactly():
    rng = np.random.default_rng(10)
    _, xs = triplets(rng, 6)
    noisy = [x + rng.normal(0, 1.0, x.shape) for x in xs]
    Ts = six_point_tensors(*noisy)
    assert len(Ts) >= 1
    for T in Ts:
        np.testing.assert_allclose(transfer_point(T, *noisy[:2]), noisy[2], atol=1e-5)
        assert np.linalg.norm(T) == pytest.approx(1.0)


def test_six_point_needs_six_points_in_general_position():
    rng = np.random.default_rng(11)
    _, xs = triplets(rng, 6)
    with pytest.raises(InputError, match=r"shape \(6, 2\)"):
        six_point_tensors(*(x[:5] for x in xs))
    xs[1][:4] = np.column_stack([np.linspace(0, 300, 4), np.linspace(10, 100, 4)])  # collinear
    assert six_point_tensors(*xs).shape == (0, 3, 3, 3)


# --- degenerate input and errors -------------------------------------------------------------


def test_too_few_points():
    rng = np.random.default_rng(12)
    _, xs = triplets(rng, 6)
    fit = estimate_tensor_full(*xs)
    assert fit.status == "too_few_points" and np.isnan(fit.T).all() and np.isnan(fit.residual)
    with pytest.raises(InputError, match="too_few_points"):
        estimate_tensor(*xs)


def test_nan_triplets_are_left_out():
    rng = np.random.default_rng(13)
    cams, xs = triplets(rng, 9)
    xs[1][3] = np.nan
    xs[2][5, 0] = np.nan
    fit = estimate_tensor_full(*xs)
    assert fit.ok
    assert not fit.inliers[3] and not fit.inliers[5] and fit.inliers.sum() == 7
    np.testing.assert_allclose(normalized(fit.T), normalized(tensor_from_cameras(*cams)),
                               atol=1e-8)
    xs[0][0] = np.nan  # 6 usable triplets left
    assert estimate_tensor_full(*xs).status == "too_few_points"


def test_collinear_points_in_a_view_are_degenerate():
    rng = np.random.default_rng(14)
    _, xs = triplets(rng, 12)
    t = rng.uniform(0, 1, 12)
    xs[2] = np.column_stack([100 + 400 * t, 50 + 300 * t])
    fit = estimate_tensor_full(*xs)
    assert fit.status == "degenerate"
    assert estimate_tensor_full(*xs, ransac=True, rng=0).status == "degenerate"
    with pytest.raises(InputError, match="degenerate"):
        estimate_tensor(*xs)


def test_coplanar_scene_is_degenerate():
    rng = np.random.default_rng(15)
    cams = three_cameras(rng)
    X = np.column_stack([rng.uniform(-0.6, 0.6, (20, 2)), np.full(20, 2.5), np.ones(20)])
    xs = [project(P, X) for P in cams]
    assert estimate_tensor_full(*xs).status == "degenerate"


def test_no_baseline_between_the_first_two_views_is_degenerate():
    rng = np.random.default_rng(16)
    P1 = camera(np.eye(3), np.zeros(3))
    P2 = camera(rotation([0.05, -0.1, 0.2]), np.zeros(3))  # same centre: a pure rotation
    P3 = camera(rotation([0.1, 0.0, -0.1]), [0.2, 0.1, 0.1])
    _, xs = triplets(rng, 30, (P1, P2, P3))
    assert estimate_tensor_full(*xs).status == "degenerate"


def test_ransac_without_consensus_fails():
    rng = np.random.default_rng(17)
    xs = [rng.uniform([0, 0], [640, 480], (40, 2)) for _ in range(3)]
    fit = estimate_tensor_full(*xs, ransac=True, rng=0, max_trials=100)
    assert fit.status == "ransac_failed" and fit.n_trials == 100 and not fit.inliers.any()
    with pytest.raises(InputError, match="ransac_failed"):
        estimate_tensor(*xs, ransac=True, rng=0, max_trials=100)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"x1": np.zeros((8, 3))}, InputError, r"x1 must have shape \(any, 2\)"),
        ({"x2": np.zeros((7, 2))}, InputError, r"x2 must have shape \(8, 2\)"),
        ({"x3": np.full((8, 2), np.inf)}, InputError, "x3 must be finite"),
        ({"x1": "points"}, InputTypeError, "x1 must be an array of numbers"),
        ({"threshold": 0.0}, InputError, "threshold must be > 0"),
        ({"max_trials": 10.5}, InputTypeError, "max_trials must be an int"),
        ({"confidence": 1.0}, InputError, r"confidence must be in \(0, 1\)"),
        ({"rng": "seed", "ransac": True}, InputTypeError, "rng must be"),
    ],
)
def test_bad_input_names_the_argument(kwargs, error, match):
    rng = np.random.default_rng(18)
    _, (x1, x2, x3) = triplets(rng, 8)
    args = {"x1": x1, "x2": x2, "x3": x3} | kwargs
    with pytest.raises(error, match=match):
        estimate_tensor_full(**args)
    with pytest.raises(UvsoptError):
        estimate_tensor(**args)


@pytest.mark.parametrize("func", [epipoles, cameras_from_tensor])
def test_tensor_functions_check_their_tensor(func):
    with pytest.raises(InputError, match=r"T must have shape \(3, 3, 3\)"):
        func(np.zeros((3, 3)))
    with pytest.raises(InputError, match="all zeros"):
        func(np.zeros((3, 3, 3)))
