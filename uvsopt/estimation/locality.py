"""Adaptive locality of the first-order K+1 fit: how many of the nearest inlier rows to fit.

A first-order (affine) fit over K neighbours is accurate where the visual-motor map is nearly
linear across the neighbourhood. Where a sparse memory makes the K nearest samples span a
curved part of the map, the slope of the fit is biased by the curvature (the far rows pull
it), and the one-step prediction ``J dq`` that a constrained servo relies on misses by
pixels. Fewer rows cut that bias but raise the noise; which wins depends on the
neighbourhood, so it is decided per query and per point from the rows themselves:

1. The robust fit over all K + 1 rows labels the inliers (outlier rows never enter below).
2. Candidate localities: the ``n_0 = n`` inlier rows (the robust fit's own least squares),
   the ``n / 2`` and the ``n / 4`` nearest (never fewer than :data:`ROWS_PER_UNKNOWN` rows per
   unknown), each fitted by least squares.
3. Each candidate is scored by cross-validation on the rows nearest the query (the smallest
   candidate's rows, which every candidate contains): the leave-one-out residuals
   ``r_k / (1 - h_kk)`` with their mean per coordinate taken out, summed squares. Taking the
   mean out leaves what a wrong *slope* does (residuals that grow along ``dq``), which is
   what a one-step prediction from a measured reading suffers; a shared offset error does not
   move the prediction of a step. A candidate wins only when its score is below
   :data:`MIN_GAIN` times the larger locality's (a smaller neighbourhood is noisier, and a
   noise-level difference of the scores is not evidence of curvature).
4. Where a smaller locality wins, the point's Jacobian is that fit's, and the query's own
   point is labelled again from its residual under that fit, studentized with the fit's
   inlier scale (``sqrt(1 - h)`` in the fit, ``sqrt(1 + h)`` out of it): on a curved
   neighbourhood the query, at the centre, sits where an affine fit over the whole
   neighbourhood is farthest off, and the robust fit may call a clean reading an outlier.
   Elsewhere every number is the robust fit's own.

Readings only: joint differences, features and the robust fit's labels.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

#: Fewest rows of a candidate locality per unknown of the point's fit (six, as for the rows a
#: sparsely seen point needs in :func:`uvsopt.estimation.outliers.local_estimate_per_point`).
ROWS_PER_UNKNOWN = 6

#: A smaller locality replaces a larger one only when its cross-validated score is below this
#: fraction of the larger one's.
MIN_GAIN = 0.8

LOCALITIES = ("fixed", "adaptive")

#: Quantile of ``sigma * chi_d`` inside which the query's point is an inlier (the robust
#: fit's own cut, docs/estimation_choices.md).
INLIER_QUANTILE = 0.9999

_RIDGE = 1e-12


@functools.lru_cache(maxsize=8)
def _cut(d: int) -> float:
    return float(np.sqrt(chi2.ppf(INLIER_QUANTILE, d)))


@dataclass(frozen=True)
class Locality:
    """The fit chosen per point of B queries (m points, R rows, P unknowns, d coordinates).

    Attributes
    ----------
    coef : ndarray, shape (B, m, P, d)
        Coefficients (the robust fit's where ``chosen == 0``).
    rows : ndarray of bool, shape (B, m, R)
        The rows of the chosen fit (the robust fit's inliers where ``chosen == 0``).
    chosen : ndarray of int, shape (B, m)
        0 for all inlier rows, 1 for half, 2 for a quarter of them.
    query_outlier : ndarray of bool, shape (B, m)
        The query row's label under the chosen fit (meaningful with a query row).
    """

    coef: NDArray[np.float64]
    rows: NDArray[np.bool_]
    chosen: NDArray[np.intp]
    query_outlier: NDArray[np.bool_]


def adapt_locality(
    X: NDArray[np.float64],
    Yt: NDArray[np.float64],
    inliers: NDArray[np.bool_],
    coef: NDArray[np.float64],
    query_row: int | None,
) -> Locality:
    """Choose per point how many of the nearest inlier rows the first-order fit uses.

    Parameters
    ----------
    X : ndarray, shape (B, R, P)
        Regressors of the K+1 fit: ``q_k - q`` in the first P - 1 columns, the offset column
        of ones last; the query's row (``dq = 0``) included.
    Yt : ndarray, shape (B, m, d, R)
        Responses per point (any per-point shift), 0 on rows that are not inliers.
    inliers : ndarray of bool, shape (B, m, R)
        The robust fit's inlier labels.
    coef : ndarray, shape (B, m, P, d)
        The robust fit's coefficients (NaN where it failed: left alone).
    query_row : int or None
        Index of the query's row, None without one.

    Returns
    -------
    Locality
    """
    B, R, P = X.shape
    m, d = Yt.shape[1], Yt.shape[2]
    dist = np.sqrt(np.einsum("brp,brp->br", X[..., :-1], X[..., :-1]))  # (B, R)
    n_in = inliers.sum(axis=-1)  # (B, m)
    n_min = ROWS_PER_UNKNOWN * P
    sizes = np.stack([n_in, np.maximum(n_in // 2, n_min), np.maximum(n_in // 4, n_min)],
                     axis=-1)
    sizes = np.minimum(sizes, n_in[..., None])  # (B, m, C)
    C = sizes.shape[-1]
    # The distance of each candidate's farthest row: its size-th nearest inlier.
    srt = np.sort(np.where(inliers, dist[:, None, :], np.inf), axis=-1)  # (B, m, R)
    thr = np.take_along_axis(srt, np.maximum(sizes - 1, 0), axis=-1)  # (B, m, C)
    rows = inliers[:, :, None, :] & (dist[:, None, None, :] <= thr[..., None])  # (B, m, C, R)
    w = rows.astype(np.float64)
    XX = (X[:, :, :, None] * X[:, :, None, :]).reshape(B, R, P * P)
    A = (w.reshape(B, m * C, R) @ XX).reshape(B, m, C, P, P)
    A += _RIDGE * np.trace(A, axis1=-2, axis2=-1)[..., None, None] * np.eye(P)
    Yw = Yt[:, :, None] * w[:, :, :, None, :]  # (B, m, C, d, R)
    rhs = (Yw.reshape(B, m * C * d, R) @ X).reshape(B, m, C, d, P)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        A_inv = np.linalg.inv(A)
        c = A_inv @ rhs.transpose(0, 1, 2, 4, 3)  # (B, m, C, P, d)
        Xb = X[:, None, None]  # (B, 1, 1, R, P)
        r = Yt[:, :, None] - (c.transpose(0, 1, 2, 4, 3) @ Xb.transpose(0, 1, 2, 4, 3))
        h = ((Xb @ A_inv) * Xb).sum(axis=-1)  # (B, m, C, R)
        # Leave-one-out residuals on the evaluation rows (the smallest candidate's, in every
        # candidate's fit), their mean per coordinate taken out.
        ev = rows[:, :, C - 1]  # (B, m, R)
        loo = r / (1.0 - h)[..., None, :]
        evf = ev[:, :, None, None, :].astype(np.float64)
        n_ev = np.maximum(ev.sum(axis=-1), 1)[:, :, None, None]  # (B, m, 1, 1)
        mean = (loo * evf).sum(axis=-1) / n_ev
        dev = (loo - mean[..., None]) * evf
        score = np.einsum("bjcdr,bjcdr->bjc", dev, dev)  # (B, m, C)
    ok = np.isfinite(score) & np.isfinite(c).all(axis=(-2, -1)) & (sizes > P + 1)
    ok &= np.isfinite(coef).all(axis=(-2, -1))[..., None]
    chosen = np.zeros((B, m), dtype=np.intp)
    best = score[..., 0]
    for k in range(1, C):
        # Nested candidates: each must beat the one currently chosen by the margin.
        better = ok[..., k] & (sizes[..., k] < sizes[..., 0]) & (score[..., k] < MIN_GAIN * best)
        chosen = np.where(better, k, chosen)
        best = np.where(better, score[..., k], best)
    if not chosen.any():
        return Locality(coef, inliers, chosen, np.zeros((B, m), dtype=bool))
    pick = chosen[..., None]
    c_sel = np.take_along_axis(c, pick[..., None, None], axis=2)[:, :, 0]
    rows_sel = np.take_along_axis(rows, pick[..., None], axis=2)[:, :, 0]
    adapted = chosen > 0
    coef_out = np.where(adapted[..., None, None], c_sel, coef)
    rows_out = np.where(adapted[..., None], rows_sel, inliers)
    query_out = np.zeros((B, m), dtype=bool)
    if query_row is not None:
        r_sel = np.take_along_axis(r, pick[..., None, None], axis=2)[:, :, 0]  # (B, m, d, R)
        h_sel = np.take_along_axis(h, pick[..., None], axis=2)[:, :, 0]  # (B, m, R)
        n_sel = rows_sel.sum(axis=-1)
        ss = np.einsum("bjdr,bjdr->bj", r_sel * rows_sel[:, :, None], r_sel)
        sig = np.sqrt(ss / (d * np.maximum(n_sel - P, 1)))
        rq = np.sqrt((r_sel[..., query_row] ** 2).sum(axis=-1))
        hq = h_sel[..., query_row]
        in_fit = rows_sel[..., query_row]
        with np.errstate(invalid="ignore"):
            stud = rq / (sig * np.sqrt(np.where(in_fit, 1.0 - hq, 1.0 + hq)))
        query_out = adapted & ~(stud <= _cut(d))
    return Locality(coef_out, rows_out, chosen, query_out)
