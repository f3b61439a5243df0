"""Second-order least-squares refit of a first-order robust fit's inliers, where it predicts better.

A first-order (affine) fit over the K nearest samples is accurate where the visual-motor map
is nearly linear across them. Where a sparse memory makes the K nearest span a curved part of
the map, the slope is biased by the curvature, most where the neighbourhood is one-sided: a
point near the image border is tracked only in the neighbours on one side of the query (the
others see it out of view), so its rows lie on one side and the secant slope of the curved
map is what the affine fit returns. The one-step prediction ``J dq`` that a constrained servo
relies on then misses by pixels.

The second-order model ``s_k ~ b + J dq_k + sum_{i<=j} h_ij dq_ki dq_kj`` carries that
curvature; its full robust fit (``model="auto"``) costs about twice a first-order one. Here
the robust weights stay those of the first-order fit (its labels), and only a final least-
squares step is added, on the same inlier rows, at both orders at once (the first-order normal
matrix is the leading block of the second-order one):

1. Per point, the second-order fit is a candidate where its rows number at least
   :data:`ROWS_PER_UNKNOWN` per unknown.
2. Per point, the order with the smaller leave-one-out error over its inlier rows is kept, in
   its generalised form ``rss / (n - P)^2`` (PRESS with the mean leverage ``P / n`` for each
   row's, which needs no per-row leverages): on nearly linear neighbourhoods the first-order
   fit (its Jacobian has less variance), where curvature shows, the second-order one. Where
   the first order is kept, every number is the robust fit's own.
3. Where the second order is kept, the point's Jacobian is its first-order coefficients (the
   curvature terms have zero slope at the query), the query's own point is labelled again
   from its residual under that fit, studentized by the fit's inlier scale (``sqrt(1 - h)`` in
   the fit, ``sqrt(1 + h)`` out of it; on a curved neighbourhood the query sits where an
   affine fit is farthest off, and the first-order labels call clean readings outliers), and
   an outlier point is replaced by second-order transfer.

Readings only: joint differences, features and the robust fit's labels.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

#: Fewest inlier rows per unknown of the second-order fit of a point (P = N + 1 + N (N + 1) / 2
#: unknowns per coordinate: 30 rows for N = 3, 45 for N = 4). Least squares on rows the robust
#: fit has labelled needs fewer than the robust fit itself; leave-one-out error decides.
ROWS_PER_UNKNOWN = 3

#: Quantile of ``sigma * chi_d`` inside which the query's point is an inlier (the robust
#: fit's own cut, docs/estimation_choices.md).
INLIER_QUANTILE = 0.9999

# The robust fit's scale floor, relative to the largest response: below it residuals are
# rounding, whose ratios mean nothing.
_SCALE_FLOOR = 1e-9

#: ``"none"``: the first-order robust fit alone; ``"refit"``: with the second-order refit.
CURVATURE = ("none", "refit")

try:  # numpy's solve gufunc without the wrapper's checks (its overhead is most of the cost)
    from numpy.linalg import _umath_linalg

    def _lin_solve(A: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        """Batched ``solve(A, b)`` for float64 stacks; a singular matrix gives NaN."""
        with np.errstate(invalid="ignore"):
            return _umath_linalg.solve(A, b, signature="dd->d")  # type: ignore[no-any-return]

except ImportError:  # pragma: no cover - a numpy without the private module

    def _lin_solve(A: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        """Batched ``solve(A, b)``."""
        return np.asarray(np.linalg.solve(A, b), dtype=np.float64)


@functools.lru_cache(maxsize=8)
def _upper(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Row and column indices of the upper triangle (i <= j) of an n x n matrix."""
    return np.triu_indices(n)  # type: ignore[return-value]


@functools.lru_cache(maxsize=8)
def _cut2(d: int) -> float:
    """The squared inlier cut of a residual norm, in units of the per-coordinate variance."""
    return float(chi2.ppf(INLIER_QUANTILE, d))


@dataclass(frozen=True)
class Refit:
    """The refit of B queries (m points, R rows, P first-order unknowns, d coordinates).

    Attributes
    ----------
    coef : ndarray, shape (B, m, P, d)
        First-order coefficients: the refit's where ``second``, the robust fit's elsewhere.
    second : ndarray of bool, shape (B, m)
        Points whose second-order refit was kept.
    query_outlier : ndarray of bool, shape (B, m)
        The query row's label under the second-order refit (where ``second``, with a query
        row; False elsewhere).
    coef2 : ndarray, shape (B, m, Pq, d)
        The second-order refit's coefficients, on the rows of ``X2t``.
    X2t : ndarray, shape (B, Pq, R)
        Its regressors, transposed: the first-order ones, then ``dq_i dq_j`` (i <= j).
    """

    coef: NDArray[np.float64]
    second: NDArray[np.bool_]
    query_outlier: NDArray[np.bool_]
    coef2: NDArray[np.float64]
    X2t: NDArray[np.float64]

    def moved(self, idx: NDArray[np.intp], rows: int) -> NDArray[np.float64]:
        """What the second-order refit predicts the first ``rows`` rows of the queries ``idx``
        to differ from their query by (the offset left out), (b, m, d, rows): ``s_k - moved_k``
        is row k transferred to the query."""
        c = self.coef2[idx]  # a copy
        N = self.coef.shape[2] - 1
        c[:, :, N] = 0.0
        b, m, Pq, d = c.shape
        return (np.swapaxes(c, -1, -2).reshape(b, m * d, Pq) @ self.X2t[idx, :, :rows]).reshape(
            b, m, d, rows)


def curvature_refit(
    X: NDArray[np.float64],
    Yt: NDArray[np.float64],
    inliers: NDArray[np.bool_],
    coef: NDArray[np.float64],
    query_row: int | None,
) -> Refit:
    """Second-order least squares on a first-order robust fit's inliers, kept per point where
    its leave-one-out error is smaller.

    Parameters
    ----------
    X : ndarray, shape (B, R, P)
        Regressors of the first-order K+1 fit: ``q_k - q`` in the first P - 1 columns, the
        offset column of ones last (the query's row, ``dq = 0``, included).
    Yt : ndarray, shape (B, m, d, R)
        Responses per point (any per-point shift), 0 on rows that are not inliers.
    inliers : ndarray of bool, shape (B, m, R)
        The robust fit's inlier labels.
    coef : ndarray, shape (B, m, P, d)
        The robust fit's coefficients, the least squares of its inliers (NaN where it
        failed: left alone).
    query_row : int or None
        Index of the query's row (``dq = 0``), None without one.

    Returns
    -------
    Refit
    """
    B, R, P = X.shape
    N = P - 1
    m, d = Yt.shape[1], Yt.shape[2]
    iu = _upper(N)
    Pq = P + len(iu[0])
    # The regressors transposed, (B, Pq, R): the first-order ones, then dq_i dq_j (i <= j).
    XqT = np.empty((B, Pq, R))
    XqT[:, :P] = np.swapaxes(X, -1, -2)
    np.multiply(XqT[:, iu[0]], XqT[:, iu[1]], out=XqT[:, P:])
    w = inliers.astype(np.float64)  # (B, m, R)
    Xw = XqT[:, None] * w[:, :, None, :]  # (B, m, Pq, R)
    # Normal equations with the query's unit offset vector as one more right-hand side: its
    # solution's offset entry is the query row's leverage (its regressors are that vector).
    # (One product over the stacked points: a 4-d broadcast product is several times slower.)
    A = (Xw.reshape(B, m * Pq, R) @ np.swapaxes(XqT, -1, -2)).reshape(B, m, Pq, Pq)
    rhs = np.zeros((B, m, Pq, d + 1))
    np.matmul(Xw, np.swapaxes(Yt, -1, -2), out=rhs[..., :d])
    rhs[..., N, d] = 1.0
    n_in = inliers.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        sol = _lin_solve(A, rhs)  # NaN where A is singular
        # Both orders' residuals in one product: the refit's coefficients beside the robust
        # fit's (zero on the second-order columns).
        both = np.zeros((B, m, Pq, 2 * d))
        both[..., :d] = sol[..., :d]
        both[..., :P, d:] = coef
        r = np.repeat(Yt, 2, axis=-2) if d == 1 else np.concatenate([Yt, Yt], axis=-2)
        r -= (np.swapaxes(both, -1, -2).reshape(B, m * 2 * d, Pq) @ XqT).reshape(
            B, m, 2 * d, R)
        r *= r
        rss = (r @ w[..., None])[..., 0]  # (B, m, 2 d)
        rss2, rss1 = rss[..., :d].sum(axis=-1), rss[..., d:].sum(axis=-1)
        # Leave-one-out error in its generalised (trace) form, rss / (n - P)^2 (the mean
        # leverage P / n in place of each row's): the second order where it is smaller.
        f2, f1 = np.maximum(n_in - Pq, 1), np.maximum(n_in - P, 1)
        second = (rss2 * (f1 * f1) < rss1 * (f2 * f2)) & (n_in >= ROWS_PER_UNKNOWN * Pq)
    c2, hq = sol[..., :d], sol[..., N, d]  # (B, m, Pq, d), (B, m)
    if not second.any():  # (a NaN fit of either order compares False)
        return Refit(coef, second, second, c2, XqT)
    coef_out = np.where(second[..., None, None], c2[:, :, :P], coef)
    query_out = second
    if query_row is not None:
        # The query's residual, studentized by the refit's inlier scale: its variance is
        # sigma^2 (1 - h) in the fit, sigma^2 (1 + h) out of it.
        with np.errstate(invalid="ignore", divide="ignore"):
            # (A scale floor as the robust fit's: an exact fit's residuals are rounding.)
            floor = _SCALE_FLOOR * np.fmax(np.abs(Yt).max(axis=(-2, -1)), 1.0)
            var = np.fmax(rss2 / (d * f2), floor * floor) * np.where(
                inliers[..., query_row], 1.0 - hq, 1.0 + hq)
            e_q = r[..., :d, query_row].sum(axis=-1)  # the query's squared residual norm
            query_out = second & ~(e_q <= _cut2(d) * var)
    else:
        query_out = np.zeros((B, m), dtype=bool)
    return Refit(coef_out, second, query_out, c2, XqT)
