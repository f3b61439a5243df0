"""The linear trifocal estimate from point triplets: normalisation, the linear algorithm and
the algebraic minimisation that enforces the tensor's internal constraints (HZ Alg. 16.1-16.2)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from uvsopt.trifocal.geometry import (
    RANK_TOL,
    as_tensor,
    cross3,
    epipoles_unchecked,
)

__all__ = [
    "CandidateFit",
    "algebraic_fit",
    "denormalize",
    "normalize_triplets",
]

Array = NDArray[np.float64]



def normalize_triplets(xs: list[Array]) -> tuple[Array, Array, Array] | None:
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



def denormalize(T_hat: Array, Ns: Array) -> Array:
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



class CandidateFit(NamedTuple):
    T: Array  # (3, 3, 3), normalised frame
    e2: Array  # (3,) unit
    e3: Array



def algebraic_fit(ys: Array) -> CandidateFit | None:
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
    if s[-2] <= RANK_TOL * s[0]:
        return None
    return _enforce_constraints(as_tensor(Vt[-1]), s[:, None] * Vt)



_BLOCK_ROWS = 192



def _enforce_constraints(T_lin: Array, SV: Array) -> CandidateFit | None:
    e2, e3 = epipoles_unchecked(T_lin)
    # T_i = a_i e3ᵀ - e2 b_iᵀ is unchanged by (a_i, b_i) -> (a_i + w_i e2, b_i + w_i e3); taking
    # b_i orthogonal to e3 removes that freedom, so E (27 x 15) has full rank and a QR suffices.
    axis = np.zeros(3)
    axis[np.argmin(np.abs(e3))] = 1.0
    n1 = cross3(e3, axis)
    n1 /= np.linalg.norm(n1)
    n3 = np.stack([n1, cross3(e3, n1)], axis=1)  # (3, 2) orthonormal basis of e3's complement
    E = np.zeros((27, 15))
    E[_E_ROWS_A, _E_COLS_A] = e3[_E_R_A]
    block = -(n3[:, None, :] * e2[None, :, None]).reshape(9, 2)  # -kron(n3, e2): vec(e2 b_iᵀ)
    for i in range(3):
        E[9 * i : 9 * i + 9, 9 + 2 * i : 11 + 2 * i] = block
    Q, Rq = np.linalg.qr(E)
    if np.abs(np.diag(Rq)).min() <= 1e-10 * np.abs(np.diag(Rq)).max():
        return None
    y = np.linalg.svd(SV @ Q)[2][-1]
    return CandidateFit(as_tensor(Q @ y), e2, e3)



def _a_part() -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """Where e3 goes in E: E[9 i + 3 r + q, 3 i + q] = e3[r], the a_i e3ᵀ part in tau order."""
    i, r, q = (g.ravel() for g in np.meshgrid(*(np.arange(3),) * 3, indexing="ij"))
    return 9 * i + 3 * r + q, 3 * i + q, r



_E_ROWS_A, _E_COLS_A, _E_R_A = _a_part()
