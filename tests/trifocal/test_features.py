"""Tests of uvsopt.trifocal.features: fixed normalisation, sign by cheirality, masks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from uvsopt.errors import InputError, InputTypeError
from uvsopt.trifocal.features import (
    TensorNormalization,
    fixed_normalization,
    nonzero_mask,
    tensor_features,
)
from uvsopt.trifocal.tensor import six_point_tensors

K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
EYE = np.eye(3)


def rotation(axis_angle) -> np.ndarray:
    """The rotation matrix of a rotation vector (SciPy's, independent of the package)."""
    return Rotation.from_rotvec(np.asarray(axis_angle, float)).as_matrix()


def rz(phi: float) -> np.ndarray:
    return rotation([0.0, 0.0, phi])


def camera(R, t, intrinsics=K) -> np.ndarray:
    return intrinsics @ np.column_stack([R, t])


def scene(rng, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(1.5, 2.5, n), np.ones(n)])


def project(P, X) -> np.ndarray:
    y = X @ P.T
    return y[:, :2] / y[:, 2:]


def centre(P) -> np.ndarray:
    """Camera centre (C, 1)."""
    M, p4 = P[:, :3], P[:, 3]
    return np.append(-np.linalg.solve(M, p4), 1.0)


def tau_by_elements(P1, P2, P3) -> np.ndarray:
    """tau[9 i + 3 r + q] = a_i^q b_4^r - a_4^q b_i^r after P1 -> [I | 0], c_4 = 1."""
    M, p4 = P1[:, :3], P1[:, 3]
    H = np.zeros((4, 4))
    H[:3, :3] = np.linalg.inv(M)
    H[:3, 3] = -np.linalg.solve(M, p4)
    H[3, 3] = 1.0
    A, B = P2 @ H, P3 @ H
    tau = np.zeros(27)
    for i in range(3):
        for q in range(3):
            for r in range(3):
                tau[9 * i + 3 * r + q] = A[q, i] * B[r, 3] - A[q, 3] * B[r, i]
    return tau


def task(rng, n=9):
    start = camera(np.eye(3), np.zeros(3))
    goal = camera(rotation(rng.uniform(-0.3, 0.3, 3)), rng.uniform(-0.3, 0.3, 3))
    current = camera(rotation(rng.uniform(-0.3, 0.3, 3)), rng.uniform(-0.3, 0.3, 3))
    X = scene(rng, n)
    return (start, current, goal), X


def true_features(norm: TensorNormalization, cams) -> np.ndarray:
    tau = tau_by_elements(norm.T1 @ cams[0], norm.T2 @ cams[1], norm.T3 @ cams[2])
    return tau / np.linalg.norm(tau)


def with_true_epipole(norm: TensorNormalization, cams) -> TensorNormalization:
    """The normalisation with e3_ref the true (depth-signed) epipole b4 = P3 C1."""
    return dataclasses.replace(norm, e3_ref=norm.T3 @ cams[2] @ centre(cams[0]))


# --- the fixed normalisation ------------------------------------------------------------------


def test_fixed_normalization_is_hartley_per_image():
    rng = np.random.default_rng(0)
    cams, X = task(rng, 12)
    xs, xg = project(cams[0], X), project(cams[2], X)
    xs_nan = np.vstack([xs, [np.nan, 1.0]])
    xg_nan = np.vstack([xg, [3.0, 4.0]])
    norm = fixed_normalization(xs_nan, xg_nan)
    for T, pts in ((norm.T1, xs), (norm.T3, xg), (norm.T2, np.vstack([xs, xg]))):
        y = np.column_stack([pts, np.ones(len(pts))]) @ T.T
        np.testing.assert_allclose(y[:, :2].mean(axis=0), 0.0, atol=1e-12)
        assert np.linalg.norm(y[:, :2], axis=1).mean() == pytest.approx(np.sqrt(2.0))
        assert T[0, 1] == T[1, 0] == 0 and T[0, 0] == T[1, 1] and T[2].tolist() == [0, 0, 1]
    # With >= 8 points the reference epipole is the start camera's centre seen from the goal.
    e = norm.T3 @ cams[2] @ centre(cams[0])
    assert abs(norm.e3_ref @ e) / np.linalg.norm(e) == pytest.approx(1.0, abs=1e-8)


def test_fixed_normalization_leaves_the_epipole_out_below_eight_points():
    rng = np.random.default_rng(1)
    cams, X = task(rng, 7)
    assert fixed_normalization(project(cams[0], X), project(cams[2], X)).e3_ref is None


# --- known answers ----------------------------------------------------------------------------


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(7, 20))
def test_features_are_the_normalised_tensor_of_the_positive_cameras(seed, n):
    rng = np.random.default_rng(seed)
    cams, X = task(rng, n)
    x = [project(P, X) for P in cams]
    norm = with_true_epipole(fixed_normalization(x[0], x[2]), cams)
    truth = true_features(norm, cams)
    methods = ["estimate"] + (["resection"] if n >= 8 else [])
    for method in methods:
        tau = tensor_features(x[0], x[1], x[2], norm, method=method)
        np.testing.assert_allclose(tau, truth, atol=1e-8)
        # Permuting the points (and the normalisation's structure with them) changes nothing.
        perm = rng.permutation(n)
        xp = [xi[perm] for xi in x]
        norm_p = with_true_epipole(fixed_normalization(xp[0], xp[2]), cams)
        np.testing.assert_allclose(tensor_features(*xp, norm_p, method=method), tau, atol=1e-9)


def test_orienting_the_epipole_the_other_way_flips_every_frame():
    rng = np.random.default_rng(2)
    cams, X = task(rng, 10)
    x = [project(P, X) for P in cams]
    norm = with_true_epipole(fixed_normalization(x[0], x[2]), cams)
    flipped = dataclasses.replace(norm, e3_ref=-norm.e3_ref)
    np.testing.assert_allclose(
        tensor_features(*x, flipped), -tensor_features(*x, norm), atol=1e-12
    )


@pytest.mark.parametrize("method", ["estimate", "resection"])
def test_sign_stays_fixed_through_a_half_turn_about_the_optical_axis(method):
    rng = np.random.default_rng(3)
    X = scene(rng, 10)
    start, goal = camera(np.eye(3), np.zeros(3)), camera(rz(np.deg2rad(170)), [0, 0, 0.5])
    norm = fixed_normalization(project(start, X), project(goal, X))
    signs, taus = [], []
    for t in np.linspace(0.05, 1.0, 40):
        current = camera(rz(t * np.deg2rad(170)), [0, 0, 0.5 * t])
        x1, x2, x3 = (project(P, X) for P in (start, current, goal))
        tau = tensor_features(x1, x2, x3, norm, method=method)
        truth = true_features(norm, (start, current, goal))
        signs.append(np.sign(tau @ truth))
        np.testing.assert_allclose(np.abs(tau @ truth), 1.0, atol=1e-9)
        taus.append(tau)
    assert len(set(signs)) == 1  # one sign for the whole path
    assert max(np.linalg.norm(np.diff(taus, axis=0), axis=1)) < 0.15  # no jumps
    # A fixed reference vector could not do this: the path ends nearly opposite its start.
    assert taus[0] @ taus[-1] < -0.3


def test_estimated_features_are_undefined_at_the_start_view_resected_ones_are_not():
    rng = np.random.default_rng(4)
    cams, X = task(rng, 10)
    x = [project(P, X) for P in cams]
    norm = fixed_normalization(x[0], x[2])
    assert np.isnan(tensor_features(x[0], x[0], x[2], norm, method="estimate")).all()
    at_start = tensor_features(x[0], x[0], x[2], norm, method="resection")
    truth = true_features(norm, (cams[0], cams[0], cams[2]))
    np.testing.assert_allclose(np.abs(at_start @ truth), 1.0, atol=1e-9)
    # Both are defined at the goal, where tau is the servo's target.
    for method in ("estimate", "resection"):
        tau_goal = tensor_features(x[0], x[2], x[2], norm, method=method)
        truth = true_features(norm, (cams[0], cams[2], cams[2]))
        np.testing.assert_allclose(np.abs(tau_goal @ truth), 1.0, atol=1e-8)


def test_resection_jitters_less_than_re_estimation():
    rng = np.random.default_rng(11)
    cams, X = task(rng, 8)
    x = [project(P, X) for P in cams]
    # The start and goal images carry their (frozen) noise; the current one is re-drawn.
    x[0], x[2] = (xi + rng.normal(0, 0.5, xi.shape) for xi in (x[0], x[2]))
    norm = fixed_normalization(x[0], x[2])
    jitter = {}
    for method in ("estimate", "resection"):
        clean = tensor_features(*x, norm, method=method)
        noisy = [
            tensor_features(x[0], x[1] + rng.normal(0, 0.5, x[1].shape), x[2], norm,
                            method=method)
            for _ in range(40)
        ]
        jitter[method] = np.median(np.linalg.norm(np.array(noisy) - clean, axis=1))
    assert jitter["resection"] < 0.5 * jitter["estimate"]


def test_structure_needs_eight_points_and_matching_input():
    rng = np.random.default_rng(12)
    cams, X = task(rng, 9)
    x = [project(P, X) for P in cams]
    seven = fixed_normalization(x[0][:7], x[2][:7])
    assert seven.P3 is None and seven.X is None
    with pytest.raises(InputError, match="needs the start-goal structure"):
        tensor_features(*(xi[:7] for xi in x), seven, method="resection")
    norm = fixed_normalization(x[0], x[2])
    assert norm.P3.shape == (3, 4) and norm.X.shape == (9, 4)
    with pytest.raises(InputError, match="the 9 points of norm's structure, got 8"):
        tensor_features(*(xi[:8] for xi in x), norm)
    with pytest.raises(InputError, match="method must be one of"):
        tensor_features(*x, norm, method="dlt")
    with pytest.raises(InputError, match="P3 and X must be given together"):
        TensorNormalization(EYE, EYE, EYE, P3=np.zeros((3, 4)))


def test_mask_and_nan_points():
    rng = np.random.default_rng(5)
    cams, X = task(rng, 9)
    x = [project(P, X) for P in cams]
    norm = with_true_epipole(fixed_normalization(x[0], x[2]), cams)
    full = tensor_features(*x, norm)
    mask = np.zeros(27, bool)
    mask[[2, 5, 26]] = True
    np.testing.assert_array_equal(tensor_features(*x, norm, mask=mask), full[mask])
    x[1][4] = np.nan  # one point lost in the current view: 8 remain
    np.testing.assert_allclose(tensor_features(*x, norm), full, atol=1e-8)
    x[1][:3] = np.nan  # 5 remain
    assert tensor_features(*x, norm, mask=mask).shape == (3,)
    assert np.isnan(tensor_features(*x, norm, mask=mask)).all()


@pytest.mark.parametrize("method", ["estimate", "resection"])
def test_refine_keeps_exact_features_exact(method):
    rng = np.random.default_rng(6)
    cams, X = task(rng, 9)
    x = [project(P, X) for P in cams]
    norm = with_true_epipole(fixed_normalization(x[0], x[2]), cams)
    np.testing.assert_allclose(
        tensor_features(*x, norm, refine=True, method=method), true_features(norm, cams),
        atol=1e-8,
    )


@pytest.mark.parametrize("seed", range(6))
def test_six_points_pick_the_solution_nearest_the_reference(seed):
    rng = np.random.default_rng(seed)
    cams, X = task(rng, 6)
    x = [project(P, X) for P in cams]
    norm = dataclasses.replace(fixed_normalization(x[0], x[2]), e3_ref=None)
    norm = with_true_epipole(norm, cams)
    truth = true_features(norm, cams)
    near = truth + 1e-3 * rng.normal(size=27)
    np.testing.assert_allclose(tensor_features(*x, norm, reference=near), truth, atol=1e-7)
    if len(six_point_tensors(*x)) > 1:
        assert np.isnan(tensor_features(*x, norm)).all()
    else:
        np.testing.assert_allclose(tensor_features(*x, norm), truth, atol=1e-7)


# --- zero elements ----------------------------------------------------------------------------


def optical_axis_memory(intrinsics, norm_from_images: bool, phi_g: float, rng):
    """Features over rotations about and translations along the optical axis."""
    X = scene(rng, 8)
    start = camera(np.eye(3), np.zeros(3), intrinsics)
    goal = camera(rz(phi_g), [0, 0, 0.4], intrinsics)
    x1, x3 = project(start, X), project(goal, X)
    norm = fixed_normalization(x1, x3) if norm_from_images else TensorNormalization(EYE, EYE, EYE)
    taus = []
    for _ in range(30):
        current = camera(rz(rng.uniform(0.1, 2.0)), [0, 0, rng.uniform(0.05, 0.3)], intrinsics)
        taus.append(tensor_features(x1, project(current, X), x3, norm))
    return np.array(taus)


def test_nonzero_mask_finds_the_nine_elements_of_the_special_case():
    rng = np.random.default_rng(7)
    taus = optical_axis_memory(EYE, False, 0.8, rng)
    assert list(np.flatnonzero(nonzero_mask(taus, 1e-8)) + 1) == [3, 6, 7, 8, 12, 15, 16, 17, 27]
    taus = optical_axis_memory(EYE, False, 0.0, rng)
    assert list(np.flatnonzero(nonzero_mask(taus, 1e-8)) + 1) == [3, 7, 8, 15, 16, 17, 27]


def test_pixel_normalisation_keeps_only_tau9_and_tau18_zero():
    # An affine change of image coordinates (last row 0, 0, 1) maps T_i[2, 2] of slices 1 and
    # 2 to multiples of themselves and mixes everything else.
    rng = np.random.default_rng(8)
    taus = optical_axis_memory(K, True, 0.8, rng)
    assert list(np.flatnonzero(~nonzero_mask(taus, 1e-8)) + 1) == [9, 18]


def test_nonzero_mask_uses_the_rms_and_skips_nan_rows():
    tau = np.zeros((4, 27))
    tau[:, 0] = [1e-3, -1e-3, 1e-3, -1e-3]
    tau[:, 1] = [0.0, 0.0, 0.0, 1e-2]  # RMS 5e-3
    partly_nan = np.zeros(27)
    partly_nan[[0, 2]] = [1.0, np.nan]  # skipped, else tau_1 would count as non-zero
    tau = np.vstack([tau, partly_nan, np.full(27, np.nan)])
    mask = nonzero_mask(tau, 2e-3)
    assert mask[1] and not mask[0] and mask.sum() == 1


# --- bad input --------------------------------------------------------------------------------


def test_bad_input_names_the_argument():
    rng = np.random.default_rng(9)
    cams, X = task(rng, 8)
    x = [project(P, X) for P in cams]
    norm = fixed_normalization(x[0], x[2])
    with pytest.raises(InputTypeError, match="norm must be a TensorNormalization"):
        tensor_features(*x, {"T1": EYE})
    with pytest.raises(InputTypeError, match="mask must be an array of bool"):
        tensor_features(*x, norm, mask=np.ones(27))
    with pytest.raises(InputError, match=r"mask must have shape \(27,\)"):
        tensor_features(*x, norm, mask=np.ones(26, bool))
    with pytest.raises(InputError, match="at least one element"):
        tensor_features(*x, norm, mask=np.zeros(27, bool))
    with pytest.raises(InputError, match=r"reference must have shape \(27,\)"):
        tensor_features(*x, norm, reference=np.zeros(23))
    with pytest.raises(InputError, match=r"x_current must have shape \(8, 2\)"):
        tensor_features(x[0], x[1][:7], x[2], norm)
    with pytest.raises(InputError, match="T2 must be invertible"):
        TensorNormalization(EYE, np.zeros((3, 3)), EYE)
    with pytest.raises(InputError, match="at least 6 points"):
        fixed_normalization(x[0][:5], x[2][:5])
    with pytest.raises(InputError, match="x_start must not be all the same point"):
        fixed_normalization(np.ones((8, 2)), x[2])
    with pytest.raises(InputError, match="tol must be > 0"):
        nonzero_mask(np.ones((3, 27)), 0.0)
    with pytest.raises(InputError, match="at least one row without NaN"):
        nonzero_mask(np.full((2, 27), np.nan))
