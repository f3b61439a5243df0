"""Curved neighbourhoods on a second, independently built world: clean efficiency, labels.

The world here is not the simulator's: a fixed camera (eye-to-hand) watches four points on the
tool of a 3-DOF elbow arm (yaw, shoulder, elbow), written from scratch for this test. Nothing
of the estimator was tuned on it.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from uvsopt.estimation import jacobian_error, local_estimate, robust_jacobian

_F, _C = 600.0, np.array([320.0, 240.0])
# Camera 1.6 m in front of the arm (world x), looking back along -x, 0.4 m up.
_CAM = np.array([1.6, 0.0, 0.4])
_R_CW = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])  # world -> camera
_TOOL = np.array([[0.05, 0.05, 0.0], [0.05, -0.05, 0.0], [0.05, -0.05, 0.08],
                  [0.05, 0.05, 0.08]])  # tool-frame points, metres


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def features(q: np.ndarray) -> np.ndarray:
    """Pixel coordinates (8,) of the four tool points at joints q (3,)."""
    R1 = _rz(q[0])
    R2 = R1 @ _ry(q[1])
    elbow = np.array([0.0, 0.0, 0.3]) + R2 @ np.array([0.45, 0.0, 0.0])
    R3 = R2 @ _ry(q[2])
    tip = elbow + R3 @ np.array([0.4, 0.0, 0.0])
    P = tip + _TOOL @ R3.T
    Pc = (P - _CAM) @ _R_CW.T
    return (_F * Pc[:, :2] / Pc[:, 2:3] + _C).ravel()


def true_jacobian(q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    return np.stack([(features(q + e) - features(q - e)) / (2 * h) for e in np.eye(3) * h],
                    axis=1)


Q0 = np.array([0.2, -0.3, 0.9])


def database(spread: float, n: int, rng: np.random.Generator):
    Q = Q0 + rng.uniform(-spread, spread, size=(n, 3))
    S = np.array([features(q) for q in Q]) + rng.normal(0.0, 0.5, size=(n, 8))
    return Q, S


@functools.lru_cache(maxsize=8)
def neighbourhoods(spread: float, queries: int = 25, K: int = 100, seed: int = 0):
    rng = np.random.default_rng(seed)
    Q, S = database(spread, 3000, rng)
    out = []
    for _ in range(queries):
        q = Q0 + rng.uniform(-0.8 * spread, 0.8 * spread, 3)
        s = features(q) + rng.normal(0.0, 0.5, 8)
        idx = np.argsort(np.linalg.norm(Q - q, axis=1))[:K]
        out.append((q, s, Q[idx], S[idx]))
    return out


def test_the_world_is_curved_at_the_wide_spread():
    """The test can fail: at the wide spread, the first-order fit's residuals are well above the
    0.5 px noise (otherwise this file would test nothing about curvature)."""
    q, _, q_nb, s_nb = neighbourhoods(0.3, queries=1)[0]
    X = np.hstack([q_nb - q, np.ones((len(q_nb), 1))])
    coef, *_ = np.linalg.lstsq(X, s_nb, rcond=None)
    assert np.sqrt(np.mean((s_nb - X @ coef) ** 2)) > 1.0  # twice the noise


@pytest.mark.parametrize("spread", [0.1, 0.3])
@pytest.mark.parametrize("model", ["linear", "auto"])
def test_local_estimate_within_5_percent_of_least_squares(spread, model):
    nbs = neighbourhoods(spread)
    nu, nu_ls = [], []
    for q, s, q_nb, s_nb in nbs:
        J = true_jacobian(q)
        nu.append(jacobian_error(J, local_estimate(q, s, q_nb, s_nb, model=model).J))
        nu_ls.append(jacobian_error(J, local_estimate(q, s, q_nb, s_nb, estimator="ls").J))
    assert np.median(nu) <= 1.05 * np.median(nu_ls)


@pytest.mark.parametrize("spread", [0.1, 0.3])
def test_robust_jacobian_default_within_5_percent_of_least_squares(spread):
    nu, nu_ls = [], []
    for q, s, q_nb, s_nb in neighbourhoods(spread):
        J = true_jacobian(q)
        nu.append(jacobian_error(J, robust_jacobian(q - q_nb, s - s_nb).J))
        nu_ls.append(jacobian_error(J, robust_jacobian(q - q_nb, s - s_nb, "ls").J))
    assert np.median(nu) <= 1.05 * np.median(nu_ls)


def test_curved_clean_neighbourhoods_have_few_false_outliers():
    """Clean curved neighbourhoods: the second-order model labels (almost) every row an
    inlier, where the first-order model labels the far, curved rows outliers."""
    fp, fp_linear = [], []
    for q, s, q_nb, s_nb in neighbourhoods(0.3):
        fp.append(np.mean(~local_estimate(q, s, q_nb, s_nb, model="auto").fit.inliers))
        fp_linear.append(np.mean(~local_estimate(q, s, q_nb, s_nb, model="linear").fit.inliers))
    assert np.mean(fp) <= 0.05
    assert np.mean(fp_linear) > 2 * np.mean(fp)


def test_curved_neighbourhood_with_offset_outliers_detected_and_replaced():
    rng = np.random.default_rng(3)
    det, err = [], []
    for q, s, q_nb, s_nb in neighbourhoods(0.3, queries=15, seed=1):
        bad = s_nb.copy()
        rows = rng.choice(len(bad), 30, replace=False)
        bad[rows, 0:2] += 100.0 * np.array([0.6, 0.8])
        s_bad = s.copy()
        s_bad[2:4] += 100.0
        est = local_estimate(q, s_bad, q_nb, bad, model="auto")
        det.append(np.mean(~est.fit.inliers[rows, 0]))
        assert est.outlier_points[1]
        err.append(np.linalg.norm(est.s[2:4] - features(q)[2:4]))
    assert np.mean(det) >= 0.98
    assert np.median(err) <= 1.0
