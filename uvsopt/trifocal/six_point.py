"""The six-point minimal trifocal solver (Hartley-Dano / Quan): up to three tensors through six
triplets, batched over samples for RANSAC."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from uvsopt.errors import InputError
from uvsopt.trifocal.geometry import (
    RANK_TOL,
    SAMPLE_SIZE,
    check_triplets,
    skew,
    tensor_canonical,
    unit_norm,
)
from uvsopt.trifocal.linear_fit import denormalize, normalize_triplets

__all__ = [
    "six_point_batch",
    "six_point_tensors",
]

Array = NDArray[np.float64]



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
    xs = check_triplets(x1, x2, x3, allow_nan=False)
    if len(xs[0]) != SAMPLE_SIZE:
        raise InputError(f"x1, x2, x3 must have shape (6, 2), got {xs[0].shape}")
    norm = normalize_triplets(xs)
    if norm is None:
        return np.empty((0, 3, 3, 3))
    ys, Ns, _ = norm
    sol = six_point_batch(ys[:, None])
    return np.array([unit_norm(T) for T in denormalize(sol.T, Ns)]).reshape(-1, 3, 3, 3)



class _Solutions(NamedTuple):
    T: Array  # (K, 3, 3, 3)
    e2: Array  # (K, 3) unit
    e3: Array  # (K, 3) unit
    sample: NDArray[np.intp]  # (K,) which sample each solution came from



_OFF_ROWS = np.array([0, 0, 1, 1, 2, 2])


_OFF_ROWS = np.array([0, 0, 1, 1, 2, 2])
_OFF_COLS = np.array([1, 2, 0, 2, 0, 1])


_OFF_COLS = np.array([1, 2, 0, 2, 0, 1])
_ALPHAS = np.array([0.0, 1.0, -1.0, 2.0])



def six_point_batch(Y: Array) -> _Solutions:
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
    ok = sC[:, 3] > RANK_TOL * sC[:, 0]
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
    rows = np.concatenate([skew(z4[:, owner]) @ D4, skew(z5[:, owner]) @ D5], axis=-2)
    abcd = np.linalg.svd(rows)[2][..., 3, :]  # (3, K, 4)
    P_hat = np.zeros((3, K, 3, 4))
    P_hat[..., [0, 1, 2], [0, 1, 2]] = abcd[..., :3]
    P_hat[..., 3] = abcd[..., 3:]
    cams = G_inv[:, owner] @ P_hat
    H, ok = _canonical_batch(cams[0])
    P2, P3 = cams[1][ok] @ H[ok], cams[2][ok] @ H[ok]
    T = tensor_canonical(P2, P3)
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
    ok = s[:, 2] > RANK_TOL * s[:, 0]
    c = Vt[:, 3]
    finite = np.abs(c[:, 3]) > 1e-12
    c[finite] /= c[finite, 3:]
    with np.errstate(divide="ignore", invalid="ignore"):
        pinv = np.swapaxes(Vt[:, :3], -1, -2) @ (np.swapaxes(U, -1, -2) / s[:, :, None])
    return np.concatenate([pinv, c[:, :, None]], axis=-1), ok
