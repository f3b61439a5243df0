"""Trifocal geometry: tensors from cameras, and what a tensor says about its cameras.

Conventions (Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., ch. 15-16 and 20; "HZ"):
``T`` has shape (3, 3, 3); ``T[i]`` is the slice T_i, ``i`` indexing the first view, and
``T[i, q, r]`` is T_i^{qr}, ``q`` indexing the second view (rows of the slice) and ``r`` the
third (columns). For canonical cameras P1 = [I | 0], P2 = [A | a4], P3 = [B | b4] the slices are
T_i = a_i b4ᵀ − a4 b_iᵀ. The element numbering tau_1 .. tau_27 (docs/method.md) runs down the
columns of T_1, then of T_2 and T_3, so (0-based) ``tau[9 i + 3 r + q] == T[i, q, r]``.

The unchecked helpers (``*_unchecked``, :func:`triangulate`, :func:`gauss_newton_step`, ...)
broadcast over leading batch axes and are shared by the estimators of this package.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array
from uvsopt.errors import InputError

__all__ = [
    "CANONICAL_CAMERA",
    "CameraPair",
    "Epipoles",
    "RANK_TOL",
    "as_tensor",
    "as_vector",
    "cameras_from_tensor",
    "cameras_unchecked",
    "canonical_transform",
    "canonicalize",
    "check_triplets",
    "cross3",
    "epipoles",
    "epipoles_unchecked",
    "gauss_newton_step",
    "homogeneous",
    "positive_sign",
    "skew",
    "tensor_canonical",
    "tensor_from_cameras",
    "tensor_to_vector",
    "transfer_point",
    "transfer_sq_errors",
    "triangulate",
    "unit_norm",
    "vector_to_tensor",
]

Array = NDArray[np.float64]

#: Fewest triplets the linear algorithm accepts (4 equations each, 26 unknown ratios).
MIN_TRIPLETS = 7
#: Triplets in a minimal sample (Hartley-Dano / Quan six-point solver).
SAMPLE_SIZE = 6


# A singular value this far (relative) below the largest counts as zero: exact degeneracies
# (collinear points, coplanar scene, coincident camera centres) land at ~1e-16, while the
# second-smallest singular value of generic noise-free designs in normalised coordinates is
# typically 1e-4 to 1e-2 of the largest (1e-6 at worst over 2,000 random configurations).
RANK_TOL = 1e-9



class CameraPair(NamedTuple):
    """The second and third cameras (3, 4) in the frame where the first is [I | 0]."""

    P2: Array
    P3: Array



class Epipoles(NamedTuple):
    """Epipoles of the first camera's centre: ``e2`` in view 2, ``e3`` in view 3 (unit, (3,))."""

    e2: Array
    e3: Array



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
    if s[2] <= RANK_TOL * s[0]:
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
    return tensor_canonical(P2c, P3c)



def tensor_canonical(P2: Array, P3: Array) -> Array:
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
    return as_tensor(tau)



def as_tensor(t: Array) -> Array:
    return np.ascontiguousarray(t.reshape(3, 3, 3).transpose(0, 2, 1))



def as_vector(T: Array) -> Array:
    return T.transpose(0, 2, 1).reshape(27)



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
    e2, e3 = epipoles_unchecked(T)
    return Epipoles(positive_sign(e2), positive_sign(e3))



def _check_tensor(T: Any) -> Array:
    T = as_array(T, "T", shape=(3, 3, 3))
    if not np.any(T):
        raise InputError("T must not be all zeros")
    return T



def epipoles_unchecked(T: Array) -> tuple[Array, Array]:
    U, _, Vt = np.linalg.svd(T)
    left = U[..., :, 2]  # row i: u_i with u_iᵀ T_i = 0
    right = Vt[..., 2, :]  # row i: v_i with T_i v_i = 0
    null = np.linalg.svd(np.stack([left, right]))[2][..., 2, :]
    return null[0], null[1]



def positive_sign(v: Array) -> Array:
    return v * np.sign(v[np.argmax(np.abs(v))])



def _fundamental(T: Array, e2: Array, e3: Array) -> tuple[Array, Array]:
    # HZ (15.8): F21 = [e2]x [T1, T2, T3] e3 and F31 = [e3]x [T1ᵀ, T2ᵀ, T3ᵀ] e2.
    Te3 = (T @ e3[..., None, :, None])[..., 0]  # row i: T_i e3
    e2T = (e2[..., None, None, :] @ T)[..., 0, :]  # row i: T_iᵀ e2
    F21 = np.swapaxes(cross3(e2[..., None, :], Te3), -1, -2)
    F31 = np.swapaxes(cross3(e3[..., None, :], e2T), -1, -2)
    return F21, F31



def cross3(a: Array, b: Array) -> Array:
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
    return CameraPair(*cameras_unchecked(T, *epipoles_unchecked(T)))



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
    e2, e3 = epipoles_unchecked(T)
    F21, _ = _fundamental(T, e2, e3)
    y = _transfer(T, F21, homogeneous(x1), homogeneous(x2))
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



def homogeneous(x: Array) -> Array:
    return np.column_stack([x, np.ones(len(x))])



def transfer_sq_errors(T: Array, e2: Array, e3: Array, ys: Array, scales: Array) -> Array:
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
    P2, P3 = cameras_unchecked(T, e2, e3)
    P = np.stack([np.broadcast_to(CANONICAL_CAMERA, P2.shape), P2, P3], axis=-3)  # (..., 3, 3, 4)
    P = P / np.linalg.norm(P, axis=(-2, -1), keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        X = gauss_newton_step(P, triangulate(P, ys), ys, scales)
        err = np.mean(_reprojection_sq(P, X, ys, scales), axis=-2)
    return np.where(np.isfinite(err), err, np.inf)



def gauss_newton_step(P: Array, X: Array, ys: Array, scales: Array) -> Array:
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



def triangulate(P: Array, ys: Array) -> Array:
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
    adj = np.stack([cross3(c1, c2), cross3(c2, c0), cross3(c0, c1)], axis=-2)
    det = np.sum(c0 * adj[..., 0, :], axis=-1)
    return (adj @ h[..., None])[..., 0] / det[..., None]



def _reprojection_sq(P: Array, X: Array, ys: Array, scales: Array) -> Array:
    """Squared image distances in pixels², (..., 3, n): view by view, point by point."""
    proj = X[..., None, :, :] @ np.swapaxes(P, -1, -2)  # (..., 3, n, 3)
    d2 = np.sum((proj[..., :2] / proj[..., 2:] - ys[..., :2]) ** 2, axis=-1)
    return d2 / scales[:, None] ** 2



CANONICAL_CAMERA = np.column_stack([np.eye(3), np.zeros(3)])



def cameras_unchecked(T: Array, e2: Array, e3: Array) -> tuple[Array, Array]:
    """P2 = [[T_i e3] | e2], P3 = [(e3 e3ᵀ - I) [T_iᵀ e2] | e3] for unit epipoles (HZ 15.1)."""
    A = np.swapaxes((T @ e3[..., None, :, None])[..., 0], -1, -2)
    Bt = np.swapaxes((e2[..., None, None, :] @ T)[..., 0, :], -1, -2)
    B = (e3[..., :, None] * e3[..., None, :] - np.eye(3)) @ Bt
    return np.concatenate([A, e2[..., None]], axis=-1), np.concatenate([B, e3[..., None]], -1)



def skew(v: NDArray[Any]) -> Array:
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S



def check_triplets(x1: Any, x2: Any, x3: Any, *, allow_nan: bool) -> list[Array]:
    a = as_array(x1, "x1", shape=(None, 2), allow_nan=allow_nan)
    n = len(a)
    b = as_array(x2, "x2", shape=(n, 2), allow_nan=allow_nan)
    c = as_array(x3, "x3", shape=(n, 2), allow_nan=allow_nan)
    return [a, b, c]



def unit_norm(T: Array) -> Array:
    T = T / np.linalg.norm(T)
    return T * np.sign(T.flat[np.argmax(np.abs(T))])
