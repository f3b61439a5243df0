"""The trifocal tensor of three views: from cameras, from point triplets, and point transfer.

Conventions (Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., ch. 15-16 and 20; "HZ"):
``T`` has shape (3, 3, 3); ``T[i]`` is the slice T_i, ``i`` indexing the first view, and
``T[i, q, r]`` is T_i^{qr}, ``q`` indexing the second view (rows of the slice) and ``r`` the
third (columns). For canonical cameras P1 = [I | 0], P2 = [A | a4], P3 = [B | b4] the slices are
T_i = a_i b4ᵀ − a4 b_iᵀ. The element numbering tau_1 .. tau_27 of docs/method.md §6 runs down the
columns of T_1, then of T_2 and T_3, so (0-based) ``tau[9 i + 3 r + q] == T[i, q, r]``.

In the servo the views are (start, current, goal) and the point triplets ``x1 ↔ x2 ↔ x3`` are
pixels, one (n, 2) array per view. A tensor is defined up to a non-zero scale; estimates are
returned with unit Frobenius norm.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, as_rng, check_positive
from uvsopt.errors import InputError

__all__ = [
    "MIN_TRIPLETS",
    "CameraPair",
    "Epipoles",
    "TensorFit",
    "canonical_transform",
    "canonicalize",
    "cameras_from_tensor",
    "epipoles",
    "estimate_tensor",
    "estimate_tensor_full",
    "six_point_tensors",
    "tensor_from_cameras",
    "tensor_to_vector",
    "transfer_point",
    "vector_to_tensor",
]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: Fewest triplets the linear algorithm accepts (4 equations each, 26 unknown ratios).
MIN_TRIPLETS = 7
#: Triplets in a minimal sample (Hartley-Dano / Quan six-point solver).
SAMPLE_SIZE = 6

# A singular value this far (relative) below the largest counts as zero: exact degeneracies
# (collinear points, coplanar scene, coincident camera centres) land at ~1e-16, while the
# second-smallest singular value of generic noise-free designs in normalised coordinates is
# typically 1e-4 to 1e-2 of the largest (1e-6 at worst over 2,000 random configurations).
_RANK_TOL = 1e-9


class CameraPair(NamedTuple):
    """The second and third cameras (3, 4) in the frame where the first is [I | 0]."""

    P2: Array
    P3: Array


class Epipoles(NamedTuple):
    """Epipoles of the first camera's centre: ``e2`` in view 2, ``e3`` in view 3 (unit, (3,))."""

    e2: Array
    e3: Array


@dataclass(frozen=True)
class TensorFit:
    """The result of :func:`estimate_tensor_full`.

    Attributes
    ----------
    T : ndarray, shape (3, 3, 3)
        The tensor in pixel coordinates, unit Frobenius norm; all NaN unless ``status == "ok"``.
    inliers : ndarray of bool, shape (n,)
        Triplets used for the final estimate (all usable triplets without RANSAC; triplets with
        NaN are never used).
    status : str
        ``"ok"``, ``"too_few_points"`` (fewer than 7 usable triplets), ``"degenerate"``
        (collinear points in a view, a coplanar scene, coincident camera centres) or
        ``"ransac_failed"`` (no sample reached 7 triplets within the threshold).
    residual : float
        Median over the inliers of the reprojection error in pixels (RMS over the three views
        after triangulating each triplet in the estimated geometry), NaN when the fit failed.
    n_trials : int
        RANSAC samples drawn (0 without RANSAC).
    solve_time : float
        Wall-clock seconds spent in the estimator.
    """

    T: Array
    inliers: NDArray[np.bool_]
    status: str
    residual: float
    n_trials: int
    solve_time: float

    @property
    def ok(self) -> bool:
        """Whether the estimate succeeded."""
        return self.status == "ok"

    @property
    def n_inliers(self) -> int:
        """Number of triplets used for the final estimate."""
        return int(self.inliers.sum())


# ---------------------------------------------------------------------------------------------
# Tensors from cameras


def canonical_transform(P1: Any) -> Array:
    """A projective change of 3D coordinates ``H`` (4, 4) with ``P1 @ H == [I | 0]``.

    ``H = [P1⁺ | c]`` with ``c`` the camera centre (the null vector of ``P1``), scaled so that
    ``c[3] == 1`` for a finite camera (unit norm, largest entry positive, for a camera at
    infinity). For ``P1 = [I | 0]`` this gives ``H = I``.

    Parameters
    ----------
    P1 : array_like, shape (3, 4)
        A camera matrix of rank 3.

    Returns
    -------
    H : ndarray, shape (4, 4)
    """
    P1 = as_array(P1, "P1", shape=(3, 4))
    U, s, Vt = np.linalg.svd(P1)
    if s[2] <= _RANK_TOL * s[0]:
        raise InputError(f"P1 must have rank 3 (a camera matrix), got singular values {s}")
    c = Vt[3]
    if abs(c[3]) > 1e-12:
        c = c / c[3]
    else:
        c = c * np.sign(c[np.argmax(np.abs(c))])
    pinv = Vt[:3].T @ (U.T / s[:, None])
    return np.column_stack([pinv, c])


def canonicalize(P1: Any, P2: Any, P3: Any) -> CameraPair:
    """Express three cameras in the projective frame where the first is [I | 0].

    Parameters
    ----------
    P1, P2, P3 : array_like, shape (3, 4)
        Camera matrices; ``P1`` must have rank 3.

    Returns
    -------
    CameraPair
        ``(P2 @ H, P3 @ H)`` with ``H = canonical_transform(P1)``.
    """
    H = canonical_transform(P1)
    P2 = as_array(P2, "P2", shape=(3, 4))
    P3 = as_array(P3, "P3", shape=(3, 4))
    return CameraPair(P2 @ H, P3 @ H)


def tensor_from_cameras(P1: Any, P2: Any, P3: Any) -> Array:
    """The trifocal tensor of three cameras, ``T[i] = a_i b4ᵀ − a4 b_iᵀ`` after canonicalising.

    Parameters
    ----------
    P1, P2, P3 : array_like, shape (3, 4)
        Camera matrices of the first (start), second (current) and third (goal) views.

    Returns
    -------
    T : ndarray, shape (3, 3, 3)
        Unscaled: exactly the formula for ``P1 = [I | 0]``; for another ``P1`` the scale follows
        :func:`canonical_transform`.
    """
    P2c, P3c = canonicalize(P1, P2, P3)
    return _tensor_canonical(P2c, P3c)


def _tensor_canonical(P2: Array, P3: Array) -> Array:
    A, a4 = P2[..., :3], P2[..., 3]
    B, b4 = P3[..., :3], P3[..., 3]
    return np.einsum("...qi,...r->...iqr", A, b4) - np.einsum("...q,...ri->...iqr", a4, B)


def tensor_to_vector(T: Any) -> Array:
    """The 27 elements tau_1 .. tau_27 in the order of docs/method.md §6 (down each T_i's columns).

    Parameters
    ----------
    T : array_like, shape (3, 3, 3)

    Returns
    -------
    tau : ndarray, shape (27,)
        ``tau[9 i + 3 r + q] == T[i, q, r]``.
    """
    T = as_array(T, "T", shape=(3, 3, 3), allow_nan=True)
    return np.ascontiguousarray(T.transpose(0, 2, 1)).reshape(27)


def vector_to_tensor(tau: Any) -> Array:
    """The inverse of :func:`tensor_to_vector`.

    Parameters
    ----------
    tau : array_like, shape (27,)

    Returns
    -------
    T : ndarray, shape (3, 3, 3)
    """
    tau = as_array(tau, "tau", shape=(27,), allow_nan=True)
    return _as_tensor(tau)


def _as_tensor(t: Array) -> Array:
    return np.ascontiguousarray(t.reshape(3, 3, 3).transpose(0, 2, 1))


def _as_vector(T: Array) -> Array:
    return T.transpose(0, 2, 1).reshape(27)


# ---------------------------------------------------------------------------------------------
# Geometry read off a tensor (the private helpers broadcast over leading batch axes)


def epipoles(T: Any) -> Epipoles:
    """The epipoles ``e2`` (view 2) and ``e3`` (view 3) of the first camera's centre (HZ §15.1).

    ``e2`` is the common perpendicular of the left null vectors of the slices T_i, ``e3`` that
    of the right null vectors. Unit vectors with their largest-magnitude entry positive.

    Parameters
    ----------
    T : array_like, shape (3, 3, 3)

    Returns
    -------
    Epipoles
    """
    T = _check_tensor(T)
    e2, e3 = _epipoles(T)
    return Epipoles(_positive(e2), _positive(e3))


def _check_tensor(T: Any) -> Array:
    T = as_array(T, "T", shape=(3, 3, 3))
    if not np.any(T):
        raise InputError("T must not be all zeros")
    return T


def _epipoles(T: Array) -> tuple[Array, Array]:
    U, _, Vt = np.linalg.svd(T)
    left = U[..., :, 2]  # row i: u_i with u_iᵀ T_i = 0
    right = Vt[..., 2, :]  # row i: v_i with T_i v_i = 0
    null = np.linalg.svd(np.stack([left, right]))[2][..., 2, :]
    return null[0], null[1]


def _positive(v: Array) -> Array:
    return v * np.sign(v[np.argmax(np.abs(v))])


def _fundamental(T: Array, e2: Array, e3: Array) -> tuple[Array, Array]:
    # HZ (15.8): F21 = [e2]x [T1, T2, T3] e3 and F31 = [e3]x [T1ᵀ, T2ᵀ, T3ᵀ] e2.
    Te3 = (T @ e3[..., None, :, None])[..., 0]  # row i: T_i e3
    e2T = (e2[..., None, None, :] @ T)[..., 0, :]  # row i: T_iᵀ e2
    F21 = np.swapaxes(_cross(e2[..., None, :], Te3), -1, -2)
    F31 = np.swapaxes(_cross(e3[..., None, :], e2T), -1, -2)
    return F21, F31


def _cross(a: Array, b: Array) -> Array:
    # np.cross spends most of its time on axis bookkeeping for these 3-vectors.
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def cameras_from_tensor(T: Any) -> CameraPair:
    """Cameras P2, P3 (with P1 = [I | 0]) that reproduce ``T`` up to scale (HZ Alg. 15.1).

    ``P2 = [[T1, T2, T3] e3 | e2]`` and ``P3 = [(e3 e3ᵀ − I) [T1ᵀ, T2ᵀ, T3ᵀ] e2 | e3]``, one
    member of the projective family of reconstructions.

    Parameters
    ----------
    T : array_like, shape (3, 3, 3)
        A geometrically valid tensor (e.g. from :func:`estimate_tensor`).

    Returns
    -------
    CameraPair
    """
    T = _check_tensor(T)
    return CameraPair(*_cameras(T, *_epipoles(T)))


def transfer_point(T: Any, x1: Any, x2: Any) -> Array:
    """Transfer points from views 1 and 2 to view 3 (point-line-point, HZ §15.3).

    The pair ``x1 ↔ x2`` is first moved onto the epipolar geometry of the tensor (the
    first-order, Sampson, correction: nearly the optimal triangulation of HZ Alg. 12.1), then
    the line through the corrected ``x2`` perpendicular to the epipolar line of ``x1`` carries
    the transfer ``x3^r = x1^i l2_q T_i^{qr}``. To transfer into view 2 from views 1 and 3,
    pass ``T.transpose(0, 2, 1)`` and ``(x1, x3)``.

    Parameters
    ----------
    T : array_like, shape (3, 3, 3)
    x1, x2 : array_like, shape (n, 2)
        Pixels in views 1 and 2; NaN rows give NaN rows.

    Returns
    -------
    x3 : ndarray, shape (n, 2)
        Pixels in view 3; NaN where the transfer is undefined (a point at an epipole, or
        transferred to infinity).
    """
    T = _check_tensor(T)
    x1 = as_array(x1, "x1", shape=(None, 2), allow_nan=True)
    x2 = as_array(x2, "x2", shape=(len(x1), 2), allow_nan=True)
    e2, e3 = _epipoles(T)
    F21, _ = _fundamental(T, e2, e3)
    y = _transfer(T, F21, _homogeneous(x1), _homogeneous(x2))
    with np.errstate(divide="ignore", invalid="ignore"):
        x3 = y[:, :2] / y[:, 2:]
    x3[np.abs(y[:, 2]) <= 1e-12 * np.linalg.norm(y, axis=1)] = np.nan
    return x3


def _transfer(T: Array, F21: Array, y1: Array, y2: Array) -> Array:
    """Homogeneous transfers into view 3, (..., n, 3), for points y1, y2 (n, 3) with w = 1."""
    Ft = np.swapaxes(F21, -1, -2)
    l2 = y1 @ Ft  # epipolar lines of y1 in view 2
    l1 = y2 @ F21  # epipolar lines of y2 in view 1
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.sum(y2 * l2, axis=-1) / (
            l2[..., 0] ** 2 + l2[..., 1] ** 2 + l1[..., 0] ** 2 + l1[..., 1] ** 2
        )
    z1 = y1 - k[..., None] * l1 * _XY
    z2 = y2 - k[..., None] * l2 * _XY
    le = z1 @ Ft
    # The line through z2 = (x, y, 1) perpendicular to le = (a, b, c): (b, -a, a y - b x).
    line = np.stack(
        [le[..., 1], -le[..., 0], le[..., 0] * z2[..., 1] - le[..., 1] * z2[..., 0]], axis=-1
    )
    outer = (z1[..., :, None] * line[..., None, :]).reshape(*line.shape[:-1], 9)
    return outer @ T.reshape(*T.shape[:-3], 9, 3)


_XY = np.array([1.0, 1.0, 0.0])


def _homogeneous(x: Array) -> Array:
    return np.column_stack([x, np.ones(len(x))])


def _sq_errors(T: Array, e2: Array, e3: Array, ys: Array, scales: Array) -> Array:
    """Squared reprojection error of each triplet, pixels² (mean over the three views).

    Each triplet is triangulated in the cameras that ``T`` defines (HZ Alg. 15.1, first camera
    [I | 0]; linear least squares, then one Gauss-Newton step on the reprojection error) and
    reprojected. Unlike a transfer error this does not
    grow with the geometry's amplification of noise in the source views, so one threshold
    suits any configuration: for Gaussian noise sigma per coordinate, 3 err² / sigma² is about
    chi² with 3 degrees of freedom. ``T`` (..., 3, 3, 3) and unit epipoles ``e2``, ``e3``
    (..., 3) are in the normalised frame of ``ys`` (3, n, 3); ``scales`` (3,) are the
    normalisations' pixel-to-normalised factors. inf where undefined.
    """
    P2, P3 = _cameras(T, e2, e3)
    P = np.stack([np.broadcast_to(_CANONICAL, P2.shape), P2, P3], axis=-3)  # (..., 3, 3, 4)
    P = P / np.linalg.norm(P, axis=(-2, -1), keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        X = _gauss_newton_step(P, _triangulate(P, ys), ys, scales)
        err = np.mean(_reprojection_sq(P, X, ys, scales), axis=-2)
    return np.where(np.isfinite(err), err, np.inf)


def _gauss_newton_step(P: Array, X: Array, ys: Array, scales: Array) -> Array:
    """One Gauss-Newton step on each point's reprojection error in pixels, X (..., n, 4).

    Cameras P (..., V, 3, 4) with P1 = [I | 0] (up to scale) first, points ys (V, n, 3).

    Linear triangulation minimises an algebraic error that depends on the projective frame
    of the cameras; from there one step reaches the (frame-independent) optimum to well
    under a hundredth of a pixel in practice.
    """
    z = X[..., None, :, :] @ np.swapaxes(P, -1, -2)  # (..., 3, n, 3)
    w = (1.0 / scales)[:, None]
    pi = z[..., :2] / z[..., 2:]
    r = (pi - ys[..., :2]) * w[..., None]
    D = np.zeros((*z.shape[:-1], 2, 3))
    D[..., 0, 0] = D[..., 1, 1] = w / z[..., 2]
    D[..., :, 2] = -pi * (w / z[..., 2])[..., None]
    J = D @ P[..., :, None, :, :][..., [0, 1, 3]]  # (..., 3, n, 2, 3)
    views, n = J.shape[-4], J.shape[-3]
    J = np.moveaxis(J, -4, -3).reshape(*J.shape[:-4], n, 2 * views, 3)  # views and rows
    r = np.moveaxis(r, -3, -2).reshape(*r.shape[:-3], n, 2 * views, 1)
    Jt = np.swapaxes(J, -1, -2)
    d = _solve3(Jt @ J, -(Jt @ r)[..., 0])
    return X + np.stack([d[..., 0], d[..., 1], np.zeros(d.shape[:-1]), d[..., 2]], axis=-1)


def _triangulate(P: Array, ys: Array) -> Array:
    """Linear triangulation X = (a, b, 1, rho), (..., n, 4), in cameras P (..., V, 3, 4).

    X_3 = 1 is safe: P1 = [I | 0] and each point's image in view 1 is finite.
    """
    x, y = ys[..., 0].T, ys[..., 1].T  # (n, 3)
    # DLT rows x p3 - p1 and y p3 - p2 of every view, (..., n, 6, 4).
    rows = np.concatenate(
        [
            x[..., None] * P[..., None, :, 2, :] - P[..., None, :, 0, :],
            y[..., None] * P[..., None, :, 2, :] - P[..., None, :, 1, :],
        ],
        axis=-2,
    )
    Ac = rows[..., [0, 1, 3]]
    G = np.swapaxes(Ac, -1, -2) @ Ac
    h = -(np.swapaxes(Ac, -1, -2) @ rows[..., 2:3])[..., 0]
    abr = _solve3(G, h)
    return np.stack([abr[..., 0], abr[..., 1], np.ones(abr.shape[:-1]), abr[..., 2]], axis=-1)


def _solve3(G: Array, h: Array) -> Array:
    """Solve stacks of 3 x 3 systems G x = h by the adjugate.

    A singular system gives NaN or inf instead of an exception: np.linalg.solve fails the
    whole stack for one bad point.
    """
    c0, c1, c2 = G[..., :, 0], G[..., :, 1], G[..., :, 2]
    adj = np.stack([_cross(c1, c2), _cross(c2, c0), _cross(c0, c1)], axis=-2)
    det = np.sum(c0 * adj[..., 0, :], axis=-1)
    return (adj @ h[..., None])[..., 0] / det[..., None]


def _reprojection_sq(P: Array, X: Array, ys: Array, scales: Array) -> Array:
    """Squared image distances in pixels², (..., 3, n): view by view, point by point."""
    proj = X[..., None, :, :] @ np.swapaxes(P, -1, -2)  # (..., 3, n, 3)
    d2 = np.sum((proj[..., :2] / proj[..., 2:] - ys[..., :2]) ** 2, axis=-1)
    return d2 / scales[:, None] ** 2


_CANONICAL = np.column_stack([np.eye(3), np.zeros(3)])


def _cameras(T: Array, e2: Array, e3: Array) -> tuple[Array, Array]:
    """P2 = [[T_i e3] | e2], P3 = [(e3 e3ᵀ - I) [T_iᵀ e2] | e3] for unit epipoles (HZ 15.1)."""
    A = np.swapaxes((T @ e3[..., None, :, None])[..., 0], -1, -2)
    Bt = np.swapaxes((e2[..., None, None, :] @ T)[..., 0, :], -1, -2)
    B = (e3[..., :, None] * e3[..., None, :] - np.eye(3)) @ Bt
    return np.concatenate([A, e2[..., None]], axis=-1), np.concatenate([B, e3[..., None]], -1)


# ---------------------------------------------------------------------------------------------
# Estimation from triplets: normalisation, linear algorithm, algebraic minimisation


def _normalize(xs: list[Array]) -> tuple[Array, Array, Array] | None:
    """Hartley's isotropic normalisation of each view: centroid to 0, mean distance sqrt(2).

    Returns the normalised homogeneous points ``ys`` (3, n, 3), the similarities ``Ns``
    (3, 3, 3) with ``y = N x`` and their scales (3,); None when a view's points all coincide
    or are collinear.
    """
    X = np.stack(xs)
    c = X.mean(axis=1)
    D = X - c[:, None, :]
    d = np.sqrt(np.sum(D**2, axis=-1)).mean(axis=-1)
    if not np.all(d > 0):
        return None
    s = np.sqrt(2.0) / d
    D = D * s[:, None, None]
    sxx, syy = np.sum(D[..., 0] ** 2, -1), np.sum(D[..., 1] ** 2, -1)
    sxy = np.sum(D[..., 0] * D[..., 1], -1)
    # The scatter matrix is singular exactly when a view's points are collinear; det / trace²
    # below 1e-12 means a spread across the line under 1e-6 of the spread along it.
    if np.any(sxx * syy - sxy**2 <= 1e-12 * (sxx + syy) ** 2):
        return None
    ys = np.concatenate([D, np.ones((*D.shape[:2], 1))], axis=-1)
    Ns = np.zeros((3, 3, 3))
    Ns[:, 0, 0] = Ns[:, 1, 1] = s
    Ns[:, :2, 2] = -s[:, None] * c
    Ns[:, 2, 2] = 1.0
    return ys, Ns, s


def _denormalize(T_hat: Array, Ns: Array) -> Array:
    """The tensor in pixels from one in normalised coordinates (HZ Alg. 16.1 (iii)).

    T_i = N2⁻¹ (sum_r N1[r, i] T̂_r) N3⁻ᵀ, for T̂ (..., 3, 3, 3).
    """
    N1, N2, N3 = Ns
    mixed = np.einsum("ri,...rqs->...iqs", N1, T_hat)
    return _inverse_similarity(N2) @ mixed @ _inverse_similarity(N3).T


def _inverse_similarity(N: Array) -> Array:
    s = N[0, 0]
    return np.array([[1.0 / s, 0.0, -N[0, 2] / s], [0.0, 1.0 / s, -N[1, 2] / s], [0.0, 0.0, 1.0]])


def _design(ys: Array) -> Array:
    """Four independent point-point-point equations per triplet, (4 n, 27) in tau order.

    Rows 1-2 of [y2]x and columns 1-2 of [y3]x (HZ (16.2): s, t = 1, 2), valid for points
    with a non-zero third coordinate.
    """
    y1, y2, y3 = ys
    n = len(y1)
    R = np.zeros((n, 2, 3))
    R[:, 0, 1], R[:, 0, 2] = -y2[:, 2], y2[:, 1]
    R[:, 1, 0], R[:, 1, 2] = y2[:, 2], -y2[:, 0]
    C = np.zeros((n, 2, 3))
    C[:, 0, 1], C[:, 0, 2] = y3[:, 2], -y3[:, 1]
    C[:, 1, 0], C[:, 1, 2] = -y3[:, 2], y3[:, 0]
    RC = (C[:, None, :, :, None] * R[:, :, None, None, :]).reshape(n, 4, 9)  # (n, s t, r q)
    return (y1[:, None, :, None] * RC[:, :, None, :]).reshape(4 * n, 27)


class _Fit(NamedTuple):
    T: Array  # (3, 3, 3), normalised frame
    e2: Array  # (3,) unit
    e3: Array


def _algebraic_fit(ys: Array) -> _Fit | None:
    """Normalised linear estimate, then the 8 internal constraints by algebraic minimisation.

    HZ Alg. 16.2: the linear tensor gives the epipoles e2, e3; with them fixed the tensor is
    linear in the remaining camera entries, t = E a, and ``min ||A t||`` over ``||t|| = 1``
    with t in the range of E is a small SVD problem. ``ys`` (3, n, 3) must already be well
    conditioned. None for a degenerate configuration.
    """
    A = _design(ys)
    if len(A) < 27:
        return None
    # ||A t|| = ||R t|| for R (27 x 27) with Rᵀ R = Aᵀ A: a stand-in for A whatever the number
    # of triplets. Tall matrices are reduced in blocks: LAPACK multithreads a single tall QR or
    # SVD, and on a busy machine that costs far more than it saves.
    R = A
    while len(R) > _BLOCK_ROWS:
        R = np.vstack([np.linalg.qr(R[:_BLOCK_ROWS], mode="r"), R[_BLOCK_ROWS:]])
    _, s, Vt = np.linalg.svd(R, full_matrices=False)
    if s[-2] <= _RANK_TOL * s[0]:
        return None
    return _enforce_constraints(_as_tensor(Vt[-1]), s[:, None] * Vt)


_BLOCK_ROWS = 192


def _enforce_constraints(T_lin: Array, SV: Array) -> _Fit | None:
    e2, e3 = _epipoles(T_lin)
    # T_i = a_i e3ᵀ - e2 b_iᵀ is unchanged by (a_i, b_i) -> (a_i + w_i e2, b_i + w_i e3); taking
    # b_i orthogonal to e3 removes that freedom, so E (27 x 15) has full rank and a QR suffices.
    axis = np.zeros(3)
    axis[np.argmin(np.abs(e3))] = 1.0
    n1 = _cross(e3, axis)
    n1 /= np.linalg.norm(n1)
    n3 = np.stack([n1, _cross(e3, n1)], axis=1)  # (3, 2) orthonormal basis of e3's complement
    E = np.zeros((27, 15))
    E[_E_ROWS_A, _E_COLS_A] = e3[_E_R_A]
    block = -(n3[:, None, :] * e2[None, :, None]).reshape(9, 2)  # -kron(n3, e2): vec(e2 b_iᵀ)
    for i in range(3):
        E[9 * i : 9 * i + 9, 9 + 2 * i : 11 + 2 * i] = block
    Q, Rq = np.linalg.qr(E)
    if np.abs(np.diag(Rq)).min() <= 1e-10 * np.abs(np.diag(Rq)).max():
        return None
    y = np.linalg.svd(SV @ Q)[2][-1]
    return _Fit(_as_tensor(Q @ y), e2, e3)


def _a_part() -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """Where e3 goes in E: E[9 i + 3 r + q, 3 i + q] = e3[r], the a_i e3ᵀ part in tau order."""
    i, r, q = (g.ravel() for g in np.meshgrid(*(np.arange(3),) * 3, indexing="ij"))
    return 9 * i + 3 * r + q, 3 * i + q, r


_E_ROWS_A, _E_COLS_A, _E_R_A = _a_part()


# ---------------------------------------------------------------------------------------------
# The Gold Standard: maximum-likelihood refinement (HZ Alg. 16.3)


def _gold_standard(fit: _Fit, ys: Array, scales: Array) -> _Fit:
    """Minimise the reprojection error in pixels over P2, P3 and the points, P1 = [I | 0].

    Levenberg-Marquardt on the sparse problem: each point X = (a, b, 1, rho) has 3 unknowns
    and touches the 24 camera entries only, so the normal equations are reduced to the
    cameras by the Schur complement (HZ A6.3). The cameras are over-parametrised (scale and the
    4-dof projective freedom that keeps P1 fixed); the damping takes care of that gauge.
    """
    P2, P3 = _cameras(fit.T, fit.e2, fit.e3)
    P2, P3 = P2 / np.linalg.norm(P2), P3 / np.linalg.norm(P3)
    P = np.stack([_CANONICAL / np.sqrt(3.0), P2, P3])
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        X = _triangulate(P, ys)
    pts = X[:, [0, 1, 3]]
    w = 1.0 / scales
    y1, y2, y3 = ys
    n = len(pts)

    def residuals(P2: Array, P3: Array, pts: Array) -> tuple[Array, list[Array], Array]:
        X = np.column_stack([pts[:, 0], pts[:, 1], np.ones(n), pts[:, 2]])
        r = [(pts[:, :2] - y1[:, :2]) * w[0]]
        zs = []
        for Pj, yj, wj in ((P2, y2, w[1]), (P3, y3, w[2])):
            z = X @ Pj.T
            zs.append(z)
            r.append((z[:, :2] / z[:, 2:] - yj[:, :2]) * wj)
        return np.stack(r, axis=1), zs, X

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        r, zs, X = residuals(P2, P3, pts)
        cost = float(np.sum(r**2))
    if not np.isfinite(cost):
        return fit
    J1 = np.zeros((n, 2, 3))
    J1[:, 0, 0] = J1[:, 1, 1] = w[0]
    mu = None
    for _ in range(_LM_ITERATIONS):
        Jc, Jp = [], [J1]
        for Pj, z, wj in ((P2, zs[0], w[1]), (P3, zs[1], w[2])):
            D = np.zeros((n, 2, 3))
            D[:, 0, 0] = D[:, 1, 1] = wj / z[:, 2]
            D[:, :, 2] = -wj * z[:, :2] / z[:, 2:] ** 2
            Jc.append((D[:, :, :, None] * X[:, None, None, :]).reshape(n, 2, 12))
            Jp.append(D @ Pj[:, [0, 1, 3]])
        U = np.zeros((24, 24))
        U[:12, :12] = np.einsum("nki,nkj->ij", Jc[0], Jc[0])
        U[12:, 12:] = np.einsum("nki,nkj->ij", Jc[1], Jc[1])
        V = sum(np.swapaxes(J, -1, -2) @ J for J in Jp)
        W = np.concatenate([np.swapaxes(Jc[k], -1, -2) @ Jp[k + 1] for k in range(2)], axis=1)
        g_c = np.concatenate([np.einsum("nki,nk->i", Jc[k], r[:, k + 1]) for k in range(2)])
        g_p = sum(np.einsum("nka,nk->na", Jp[k], r[:, k]) for k in range(3))
        if mu is None:
            mu = 1e-3 * max(np.diag(U).max(), np.einsum("nii->", V) / (3 * n))
        accepted = False
        for _ in range(10):
            try:
                Vi = np.linalg.inv(V + mu * np.eye(3))
                Y = W @ Vi
                S = U + mu * np.eye(24) - np.einsum("nia,nja->ij", Y, W)
                dc = np.linalg.solve(S, -g_c + np.einsum("nia,na->i", Y, g_p))
            except np.linalg.LinAlgError:
                mu *= 4.0
                continue
            dp = np.einsum("nab,nb->na", Vi, -g_p - np.einsum("nia,i->na", W, dc))
            P2n, P3n = P2 + dc[:12].reshape(3, 4), P3 + dc[12:].reshape(3, 4)
            P2n, P3n = P2n / np.linalg.norm(P2n), P3n / np.linalg.norm(P3n)
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                rn, zsn, Xn = residuals(P2n, P3n, pts + dp)
                new_cost = float(np.sum(rn**2))
            if np.isfinite(new_cost) and new_cost < cost:
                accepted = True
                break
            mu *= 4.0
        if not accepted:
            break
        converged = cost - new_cost <= 1e-10 * cost
        P2, P3, pts, r, zs, X, cost = P2n, P3n, pts + dp, rn, zsn, Xn, new_cost
        mu /= 3.0
        if converged:
            break
    e2, e3 = P2[:, 3], P3[:, 3]
    return _Fit(_tensor_canonical(P2, P3), e2 / np.linalg.norm(e2), e3 / np.linalg.norm(e3))


_LM_ITERATIONS = 50


# ---------------------------------------------------------------------------------------------
# The six-point minimal solver


def six_point_tensors(x1: Any, x2: Any, x3: Any) -> Array:
    """All tensors consistent with exactly six triplets (Quan; Hartley & Dano; HZ §20.2.4).

    Six points in three views determine the projective reconstruction up to one or three
    solutions. Every solution fits the six triplets exactly, so choosing one needs outside
    information (more triplets, or continuity with an earlier tensor).

    Parameters
    ----------
    x1, x2, x3 : array_like, shape (6, 2)
        Pixels in the three views; no three of the first four points collinear in any view.

    Returns
    -------
    Ts : ndarray, shape (k, 3, 3, 3)
        k in {0, 1, 2, 3} tensors in pixel coordinates, unit Frobenius norm; k = 0 for a
        degenerate configuration.
    """
    xs = _check_triplets(x1, x2, x3, allow_nan=False)
    if len(xs[0]) != SAMPLE_SIZE:
        raise InputError(f"x1, x2, x3 must have shape (6, 2), got {xs[0].shape}")
    norm = _normalize(xs)
    if norm is None:
        return np.empty((0, 3, 3, 3))
    ys, Ns, _ = norm
    sol = _six_point(ys[:, None])
    return np.array([_unit(T) for T in _denormalize(sol.T, Ns)]).reshape(-1, 3, 3, 3)


class _Solutions(NamedTuple):
    T: Array  # (K, 3, 3, 3)
    e2: Array  # (K, 3) unit
    e3: Array  # (K, 3) unit
    sample: NDArray[np.intp]  # (K,) which sample each solution came from


_OFF_ROWS = np.array([0, 0, 1, 1, 2, 2])
_OFF_COLS = np.array([1, 2, 0, 2, 0, 1])
_ALPHAS = np.array([0.0, 1.0, -1.0, 2.0])


def _six_point(Y: Array) -> _Solutions:
    """Tensors through six homogeneous triplets, for a batch of samples ``Y`` (3, B, 6, 3).

    Points 0-3 become the projective basis E1..E4 of space and, by a homography per view, the
    image basis e1, e2, e3, (1, 1, 1); point 4 becomes (1, 1, 1, 1). Each camera is then
    P = [[a, 0, 0, d], [0, b, 0, d], [0, 0, c, d]], and by Carlsson-Weinshall duality the
    images of points 4 and 5 in the three views are three correspondences of a "fundamental
    matrix" F with zero diagonal and zero entry sum (the four basis points): a 2-D pencil, and
    det F = 0 is a cubic. F = [p - w 1]x diag(p) then gives point 5 = (p, w).
    """
    sample = np.arange(Y.shape[1])
    M = np.swapaxes(Y[:, :, :3, :], -1, -2)  # (3, B, 3, 3): columns are points 0, 1, 2
    size = np.prod(np.linalg.norm(M, axis=-2), axis=-1)
    ok = np.all(np.abs(np.linalg.det(M)) > 1e-9 * size, axis=0)
    M, Y, sample = M[:, ok], Y[:, ok], sample[ok]
    lam = np.linalg.solve(M, Y[:, :, 3, :, None])[..., 0]
    ok = np.all(np.abs(lam).min(-1) > 1e-9 * np.abs(lam).max(-1), axis=0)
    M, Y, lam, sample = M[:, ok], Y[:, ok], lam[:, ok], sample[ok]
    G_inv = M * lam[:, :, None, :]  # basis image -> view: e1..e3, (1,1,1) -> points 0..3
    Z = np.linalg.solve(G_inv, np.swapaxes(Y[:, :, 4:6, :], -1, -2))
    z4, z5 = Z[..., 0], Z[..., 1]  # (3, B, 3)
    C = np.ones((len(sample), 4, 6))
    C[:, :3] = np.swapaxes(z5[:, :, _OFF_ROWS] * z4[:, :, _OFF_COLS], 0, 1)
    _, sC, Vt = np.linalg.svd(C)
    ok = sC[:, 3] > _RANK_TOL * sC[:, 0]
    F1, F2 = np.zeros((2, int(ok.sum()), 3, 3))
    F1[:, _OFF_ROWS, _OFF_COLS] = Vt[ok, 4]
    F2[:, _OFF_ROWS, _OFF_COLS] = Vt[ok, 5]
    z4, z5, G_inv, sample = z4[:, ok], z5[:, ok], G_inv[:, ok], sample[ok]
    alpha, owner = _cubic_roots(np.linalg.det(_ALPHAS[:, None, None, None] * F1 + F2))
    F = alpha[:, None, None] * F1[owner] + F2[owner]
    U, _, VtF = np.linalg.svd(F)
    u, v = U[:, :, 2], VtF[:, 2, :]
    ok = np.abs(v).min(-1) > 1e-12
    u, v, owner = u[ok], v[ok], owner[ok]
    p = u / v
    # u = l (p - w 1): least squares for (l, l w) from the 2 x 2 normal equations.
    pp, sp, su, pu = np.sum(p * p, -1), p.sum(-1), u.sum(-1), np.sum(p * u, -1)
    det = 3.0 * pp - sp**2
    with np.errstate(divide="ignore", invalid="ignore"):
        lw = (pp * (-su) + sp * pu) / det
        l = (3.0 * pu - sp * su) / det
        w = lw / l
    ok = np.isfinite(w) & (np.abs(det) > 1e-12)
    p, w, owner = p[ok], w[ok], owner[ok]
    K = len(owner)
    D4 = np.array([[1.0, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1]])
    D5 = np.zeros((K, 3, 4))
    D5[:, [0, 1, 2], [0, 1, 2]] = p
    D5[:, :, 3] = w[:, None]
    # Each view's camera (a, b, c, d) is the null vector of [z4]x D4 and [z5]x D5 stacked.
    rows = np.concatenate([_skew(z4[:, owner]) @ D4, _skew(z5[:, owner]) @ D5], axis=-2)
    abcd = np.linalg.svd(rows)[2][..., 3, :]  # (3, K, 4)
    P_hat = np.zeros((3, K, 3, 4))
    P_hat[..., [0, 1, 2], [0, 1, 2]] = abcd[..., :3]
    P_hat[..., 3] = abcd[..., 3:]
    cams = G_inv[:, owner] @ P_hat
    H, ok = _canonical_batch(cams[0])
    P2, P3 = cams[1][ok] @ H[ok], cams[2][ok] @ H[ok]
    T = _tensor_canonical(P2, P3)
    e2 = P2[:, :, 3] / np.linalg.norm(P2[:, :, 3], axis=-1, keepdims=True)
    e3 = P3[:, :, 3] / np.linalg.norm(P3[:, :, 3], axis=-1, keepdims=True)
    return _Solutions(T, e2, e3, sample[owner[ok]])


def _cubic_roots(dets: Array) -> tuple[Array, NDArray[np.intp]]:
    """Real roots of det(alpha F1 + F2), given its values at alpha = 0, 1, -1, 2 (4, B)."""
    c0 = dets[0]
    c2 = 0.5 * (dets[1] + dets[2]) - c0
    odd = 0.5 * (dets[1] - dets[2])
    c3 = (dets[3] - 4.0 * c2 - c0 - 2.0 * odd) / 6.0
    c1 = odd - c3
    coef = np.stack([c3, c2, c1, c0], axis=-1)
    big = np.abs(c3) > 1e-10 * np.abs(coef).max(-1)
    roots = np.full((len(c0), 3), np.nan, dtype=complex)
    if big.any():
        comp = np.zeros((int(big.sum()), 3, 3))
        comp[:, 0] = -coef[big, 1:] / c3[big, None]
        comp[:, 1, 0] = comp[:, 2, 1] = 1.0
        roots[big] = np.linalg.eigvals(comp)
    for b in np.flatnonzero(~big):  # a root near infinity: rare, so one at a time
        r = np.roots(coef[b])
        roots[b, : len(r)] = r
    real = np.isfinite(roots) & (np.abs(roots.imag) <= 1e-8 * (1.0 + np.abs(roots.real)))
    owner, which = np.nonzero(real)
    return roots.real[owner, which], owner


def _canonical_batch(P1: Array) -> tuple[Array, NDArray[np.bool_]]:
    """:func:`canonical_transform` for a batch (K, 3, 4), with a mask of rank-3 cameras."""
    U, s, Vt = np.linalg.svd(P1)
    ok = s[:, 2] > _RANK_TOL * s[:, 0]
    c = Vt[:, 3]
    finite = np.abs(c[:, 3]) > 1e-12
    c[finite] /= c[finite, 3:]
    with np.errstate(divide="ignore", invalid="ignore"):
        pinv = np.swapaxes(Vt[:, :3], -1, -2) @ (np.swapaxes(U, -1, -2) / s[:, :, None])
    return np.concatenate([pinv, c[:, :, None]], axis=-1), ok


def _skew(v: NDArray[Any]) -> Array:
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


# ---------------------------------------------------------------------------------------------
# RANSAC and the public estimators


def _ransac(
    ys: Array,
    scales: Array,
    threshold: float,
    max_trials: int,
    confidence: float,
    rng: np.random.Generator,
) -> tuple[_Fit | None, NDArray[np.bool_], int]:
    m = ys.shape[1]
    thr2 = threshold**2
    best = None
    best_cost, best_inl = np.inf, np.zeros(m, bool)
    # Local optimisation runs on every sample model that beats the best *sample* model so far
    # (LO-RANSAC): a raw sample model rarely beats a polished one even when its polished
    # version would, and comparing the two can stall the search on a half-right model.
    best_sample_cost = np.inf
    needed, trials = max_trials, 0
    while trials < min(needed, max_trials):
        batch = min(_BATCH, min(needed, max_trials) - trials)
        trials += batch
        idx = np.argpartition(rng.random((batch, m)), SAMPLE_SIZE, axis=1)[:, :SAMPLE_SIZE]
        sol = _six_point(ys[:, idx])
        if len(sol.sample) == 0:
            continue
        if m > 2 * _PRESCORE:
            # Rank the batch's solutions on a few triplets and score only the leaders fully.
            sub = rng.choice(m, _PRESCORE, replace=False)
            pre = _sq_errors(sol.T, sol.e2, sol.e3, ys[:, sub], scales)
            lead = np.argsort(np.minimum(pre, thr2).sum(axis=-1))[:_LEADERS]
        else:
            lead = np.arange(len(sol.sample))
        err = _sq_errors(sol.T[lead], sol.e2[lead], sol.e3[lead], ys, scales)
        costs = np.minimum(err, thr2).sum(axis=-1)
        k = int(np.argmin(costs))
        if costs[k] >= best_sample_cost:
            continue
        best_sample_cost = float(costs[k])
        j = lead[k]
        fit, cost, inl = _polish(_Fit(sol.T[j], sol.e2[j], sol.e3[j]), err[k], ys, scales, thr2)
        if cost < best_cost:
            best, best_cost, best_inl = fit, cost, inl
            needed = _trials_needed(best_inl.mean(), confidence, max_trials)
    if best is None or best_inl.sum() < MIN_TRIPLETS:
        return None, np.zeros(m, bool), trials
    return best, best_inl, trials


def _polish(
    fit: _Fit, err: Array, ys: Array, scales: Array, thr2: float
) -> tuple[_Fit, float, NDArray[np.bool_]]:
    """Refit on the consensus set and re-classify; return the lowest MSAC cost met.

    Each pass refits on the triplets within 3 times the threshold and narrows that down to 1
    (as in LO+-RANSAC): a model from a noisy minimal sample is off by more than the noise,
    most of all when two views are close together, and the wider sets pull it back. Passes
    repeat from the best model while they improve it.
    """
    best = (fit, float(np.minimum(err, thr2).sum()), err < thr2)
    for _ in range(_POLISH_PASSES):
        improved = False
        for factor in _POLISH_FACTORS:
            members = err < factor**2 * thr2
            if members.sum() < MIN_TRIPLETS:
                break
            refit = _algebraic_fit(ys[:, members])
            if refit is None:
                break
            err = _sq_errors(refit.T, refit.e2, refit.e3, ys, scales)
            cost = float(np.minimum(err, thr2).sum())
            if cost < best[1]:
                best, improved = (refit, cost, err < thr2), True
        if not improved:
            break
        err = _sq_errors(best[0].T, best[0].e2, best[0].e3, ys, scales)
    return best


_PRESCORE = 20
_LEADERS = 4
_POLISH_FACTORS = (3.0, 2.0, 1.5, 1.0)
_POLISH_PASSES = 2
# Samples solved together: numpy's batched small-matrix routines amortise the Python overhead.
_BATCH = 16


def _trials_needed(inlier_ratio: float, confidence: float, max_trials: int) -> int:
    good = inlier_ratio**SAMPLE_SIZE
    if good >= 1.0:
        return 1
    if good <= 0.0:
        return max_trials
    return int(np.ceil(np.log1p(-confidence) / np.log1p(-good)))


def _check_triplets(x1: Any, x2: Any, x3: Any, *, allow_nan: bool) -> list[Array]:
    a = as_array(x1, "x1", shape=(None, 2), allow_nan=allow_nan)
    n = len(a)
    b = as_array(x2, "x2", shape=(n, 2), allow_nan=allow_nan)
    c = as_array(x3, "x3", shape=(n, 2), allow_nan=allow_nan)
    return [a, b, c]


def _unit(T: Array) -> Array:
    T = T / np.linalg.norm(T)
    return T * np.sign(T.flat[np.argmax(np.abs(T))])


def estimate_tensor_full(
    x1: Any,
    x2: Any,
    x3: Any,
    ransac: bool = False,
    *,
    threshold: float = 1.0,
    rng: Any = None,
    max_trials: int = 1000,
    confidence: float = 0.99,
    refine: bool = False,
) -> TensorFit:
    """Estimate the trifocal tensor from pixel triplets, reporting failures as a status.

    Without RANSAC: Hartley's isotropic normalisation per view, the linear algorithm (4
    equations per triplet, at least 7 triplets), the 8 internal constraints enforced by
    algebraic minimisation (HZ Alg. 16.2), denormalisation. With RANSAC: six-point minimal
    samples (:func:`six_point_tensors`) scored by MSAC on the reprojection error, refits of the
    first kind on each new best consensus set until it stops improving (local optimisation).
    Optionally (``refine``) the Gold Standard estimate follows.

    Parameters
    ----------
    x1, x2, x3 : array_like, shape (n, 2)
        Pixels of the same n scene points in views 1 (start), 2 (current), 3 (goal). A triplet
        with NaN in any view (a point not tracked) is left out.
    ransac : bool
        Whether mismatched triplets are expected.
    threshold : float
        RANSAC inlier threshold in pixels on the reprojection error (RMS over the three views
        of the distance between a point and the image of the triplet's triangulation). An
        inlier's error is about the tracking noise sigma per coordinate (1.6 sigma at the 95th
        percentile, 2 sigma at the 99th), so 2 sigma is a good threshold.
    rng : numpy.random.Generator, int or None
        Randomness of the RANSAC samples.
    max_trials : int
        Most RANSAC samples drawn.
    confidence : float
        Probability, in (0, 1), of drawing at least one outlier-free sample; stops RANSAC early.
    refine : bool
        Finish with the Gold Standard (maximum-likelihood) estimate, HZ Alg. 16.3: the
        reprojection error minimised over the cameras and the points by Levenberg-Marquardt,
        a few milliseconds. Measured with 0.5 px noise it lowers the transfer error of new
        points by about a third for 7 triplets and a tenth for 12, and by nothing that
        matters with a hundred inliers.

    Returns
    -------
    TensorFit
    """
    return _estimate(
        x1, x2, x3, ransac, threshold, rng, max_trials, confidence, refine, residual=True
    )


def _estimate(
    x1: Any,
    x2: Any,
    x3: Any,
    ransac: bool,
    threshold: float,
    rng: Any,
    max_trials: int,
    confidence: float,
    refine: bool,
    *,
    residual: bool,
) -> TensorFit:
    t0 = time.perf_counter()
    xs = _check_triplets(x1, x2, x3, allow_nan=True)
    check_positive(threshold, "threshold")
    check_positive(max_trials, "max_trials", integer=True)
    check_positive(confidence, "confidence")
    if not confidence < 1:
        raise InputError(f"confidence must be in (0, 1), got {confidence!r}")
    gen = as_rng(rng) if ransac else None
    n = len(xs[0])
    usable = np.isfinite(xs[0]).all(1) & np.isfinite(xs[1]).all(1) & np.isfinite(xs[2]).all(1)
    inliers = np.zeros(n, bool)

    def result(
        status: str, T: Array | None = None, err: float = np.nan, trials: int = 0
    ) -> TensorFit:
        if T is None:
            T = np.full((3, 3, 3), np.nan)
        logger.debug("estimate_tensor: %s (%d triplets, %d trials)", status, n, trials)
        return TensorFit(T, inliers, status, err, trials, time.perf_counter() - t0)

    if usable.sum() < MIN_TRIPLETS:
        return result("too_few_points")
    norm = _normalize([x[usable] for x in xs])
    if norm is None:
        return result("degenerate")
    ys, Ns, scales = norm
    if gen is not None:  # RANSAC
        fit, used, trials = _ransac(ys, scales, threshold, max_trials, confidence, gen)
        if fit is None:
            return result("ransac_failed", trials=trials)
    else:
        fit, used, trials = _algebraic_fit(ys), np.ones(ys.shape[1], bool), 0
        if fit is None:
            return result("degenerate")
    if refine:
        for _ in range(2 if ransac else 1):
            fit = _gold_standard(fit, ys[:, used], scales)
            if not ransac:
                break
            now = _sq_errors(fit.T, fit.e2, fit.e3, ys, scales) < threshold**2
            if np.array_equal(now, used) or now.sum() < MIN_TRIPLETS:
                break
            used = now
    inliers[usable] = used
    err = np.nan
    if residual:
        err = float(np.median(np.sqrt(_sq_errors(fit.T, fit.e2, fit.e3, ys[:, used], scales))))
    return result("ok", _unit(_denormalize(fit.T, Ns)), err, trials)


def estimate_tensor(
    x1: Any,
    x2: Any,
    x3: Any,
    ransac: bool = False,
    *,
    threshold: float = 1.0,
    rng: Any = None,
    max_trials: int = 1000,
    confidence: float = 0.99,
    refine: bool = False,
) -> Array:
    """Estimate the trifocal tensor from pixel triplets (see :func:`estimate_tensor_full`).

    Parameters
    ----------
    x1, x2, x3 : array_like, shape (n, 2)
        Pixels in views 1, 2, 3; triplets with NaN are left out.
    ransac, threshold, rng, max_trials, confidence, refine
        As in :func:`estimate_tensor_full`.

    Returns
    -------
    T : ndarray, shape (3, 3, 3)
        Unit Frobenius norm.

    Raises
    ------
    InputError
        For malformed arrays, and when the triplets cannot determine a tensor (fewer than 7
        usable, a degenerate configuration, or RANSAC found no consensus); the message names
        the status. Use :func:`estimate_tensor_full` to get the status instead.
    """
    # The residual (a transfer of every triplet) is left out: this function returns T only.
    fit = _estimate(
        x1, x2, x3, ransac, threshold, rng, max_trials, confidence, refine, residual=False
    )
    if not fit.ok:
        hint = {
            "too_few_points": f"need at least {MIN_TRIPLETS} triplets without NaN",
            "degenerate": "points collinear in a view, a coplanar scene, or no baseline",
            "ransac_failed": f"no {MIN_TRIPLETS} triplets agree within threshold={threshold} px",
        }[fit.status]
        raise InputError(
            f"estimate_tensor failed with status {fit.status!r} ({hint}); "
            "estimate_tensor_full returns the status without raising"
        )
    return fit.T
