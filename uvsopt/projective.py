"""Projective geometry of points seen by uncalibrated cameras: resection, triangulation, structure.

Everything here is up to a projective transformation: a camera ``P`` (3, 4) and points ``X``
(n, 4) homogeneous, images ``y`` (n, 2) in whatever (fixed) coordinates the caller uses
(normalised ones condition the linear algebra best). No intrinsics are involved.

- :func:`resect`: the DLT camera of points and their images (at least 6 points);
- :func:`triangulate`: the linear triangulation of points seen by known cameras;
- :func:`project`: a camera's images of points;
- :func:`projective_structure`: points and cameras from many views of the same points (an
  affine factorisation, then alternating resection and triangulation).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uvsopt.errors import InputError

__all__ = ["project", "projective_structure", "resect", "resect_batch", "resection_residual",
           "triangulate"]

Array = NDArray[np.float64]


def triangulate(Ps: list[Array], ys: list[Array]) -> Array:
    """Linear triangulation (n, 4) of n points seen by every camera (3, 4) at ys (n, 2) each.

    Each point is the unit right singular vector of its stacked equations ``y_u P_3 - P_1``,
    ``y_v P_3 - P_2`` (rows normalised).
    """
    n = len(ys[0])
    X = np.empty((n, 4))
    for i in range(n):
        rows = []
        for P, y in zip(Ps, ys, strict=True):
            rows.append(y[i, 0] * P[2] - P[0])
            rows.append(y[i, 1] * P[2] - P[1])
        A = np.array(rows)
        A /= np.linalg.norm(A, axis=1, keepdims=True)
        X[i] = np.linalg.svd(A)[2][-1]
    return X


def resect(X: Array, y: Array) -> Array | None:
    """DLT camera (3, 4), unit norm, from points X (m, 4) and their images y (m, 2).

    None when the equations do not fix a camera (fewer than 6 points, or a degenerate set).
    """
    m = len(X)
    A = np.zeros((2 * m, 12))
    A[0::2, 0:4] = X
    A[0::2, 8:12] = -y[:, :1] * X
    A[1::2, 4:8] = X
    A[1::2, 8:12] = -y[:, 1:2] * X
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    if len(sv) < 12 or sv[-2] <= 1e-9 * sv[0]:
        return None
    return Vt[-1].reshape(3, 4)


def resect_batch(X: Array, y: Array) -> Array:
    """:func:`resect` of B image sets of the same points: X (m, 4), y (B, m, 2) -> (B, 3, 4).

    A degenerate set gives a NaN camera.
    """
    B, m = y.shape[0], len(X)
    A = np.zeros((B, 2 * m, 12))
    A[:, 0::2, 0:4] = X
    A[:, 0::2, 8:12] = -y[:, :, :1] * X
    A[:, 1::2, 4:8] = X
    A[:, 1::2, 8:12] = -y[:, :, 1:2] * X
    bad = ~np.isfinite(A).all(axis=(1, 2))
    A[bad] = 0.0
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    P = Vt[:, -1].reshape(B, 3, 4)
    bad |= (sv.shape[1] < 12) | ~(sv[:, -2] > 1e-9 * sv[:, 0])
    P[bad] = np.nan
    return P


def project(P: Array, X: Array) -> Array:
    """Images (n, 2) of points X (n, 4) by the camera P (3, 4), or (B, n, 2) by cameras
    (B, 3, 4)."""
    z = np.einsum("...ij,nj->...ni", P, X)
    with np.errstate(divide="ignore", invalid="ignore"):
        return z[..., :2] / z[..., 2:]


def resection_residual(X: Array, y: Array) -> float:
    """RMS reprojection error (in y's units) of the DLT camera resected from X <-> y."""
    P = resect(X, y)
    if P is None:
        return np.inf
    r = project(P, X) - y
    return float(np.sqrt(np.mean(r**2))) if np.isfinite(r).all() else np.inf


def projective_structure(views: Array, iterations: int = 30) -> tuple[Array, Array, float]:
    """Points and cameras, up to a projective transformation, from K views of n points.

    An affine factorisation of the stacked images (rank 3 plus the centroid) starts
    alternating DLT resection of every view and linear triangulation of every point.

    Parameters
    ----------
    views : ndarray, shape (K, n, 2)
        Images of the same n points (n >= 6, not coplanar) in K >= 3 views, in normalised
        coordinates (about unit spread); no NaN.
    iterations : int
        Resection-triangulation rounds.

    Returns
    -------
    X : ndarray, shape (n, 4)
        The points (unit rows).
    P : ndarray, shape (K, 3, 4)
        The cameras.
    rms : float
        RMS reprojection error of the views (views' units).

    Raises
    ------
    InputError
        Fewer than 3 views or 6 points, NaN, or views that fix no structure.
    """
    V = np.asarray(views, float)
    if V.ndim != 3 or V.shape[2] != 2 or V.shape[0] < 3 or V.shape[1] < 6:
        raise InputError(f"views must have shape (K >= 3, n >= 6, 2), got {V.shape}")
    if not np.isfinite(V).all():
        raise InputError("views must be finite")
    K, n, _ = V.shape
    # Affine factorisation: W (2K, n) centred, rank 3.
    c = V.mean(axis=1, keepdims=True)
    W = (V - c).transpose(0, 2, 1).reshape(2 * K, n)
    U, S, Vt = np.linalg.svd(W, full_matrices=False)
    X = np.column_stack([Vt[:3].T, np.ones(n)])
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    P = np.empty((K, 3, 4))
    for _ in range(max(1, int(iterations))):
        for k in range(K):
            Pk = resect(X, V[k])
            if Pk is None:
                raise InputError("views fix no structure (a degenerate view)")
            P[k] = Pk
        X = triangulate(list(P), list(V))
    r = project(P, X) - V
    rms = float(np.sqrt(np.mean(r**2))) if np.isfinite(r).all() else np.inf
    return X, P, rms
