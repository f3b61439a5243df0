"""Local robust estimate at a query: Jacobian, outlier labels of the query, and replacement (4.5).

The K+1 fit
-----------
The query ``(q, s)`` and its K neighbours ``(q_k, s_k)`` are fitted together by the *affine*
model ``s_k ~ b + J (q_k - q)`` (robust, point-wise by default). This is the difference
formulation of docs/method.md section 3 with the reference taken at the (weighted) centroid of the
K+1 samples, re-centred by every weighted solve, so the query is one row like any other:

- with the query itself as reference (``ds_k = s - s_k``) the query's row is ``0 = J 0`` and
  a corrupted query would bias every row instead of being labelled;
- with the nearest neighbour as reference, a corrupted nearest neighbour would do the same.

The offset ``b`` is the fit's prediction at ``q``; the query's residual ``s - b`` and its final
weight say whether each of its points is an inlier. An outlier (or NaN) point of the query is
replaced by a robust location of the inlier neighbours: ``"transfer"`` (default, more accurate;
docs/estimation_choices.md) ``median_k (s_k + J (q - q_k))`` (with the second-order terms too
under ``model="auto"``), or ``"median"``, the source's coordinate-wise median of their
features (4.21).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uvsopt._validation import as_array, check_choice, check_positive
from uvsopt.errors import InputError
from uvsopt.estimation.jacobian import (
    CHUNK,
    MODELS,
    FitSolution,
    JacobianFit,
    coef_to_jacobian,
    curvature_columns,
    curvature_rows_ok,
    fit_settings,
    group_features,
    irls_fit,
    masked_median,
    resolve_model,
)
from uvsopt.estimation.refit import CURVATURE, curvature_refit

__all__ = ["LocalEstimate", "BatchEstimate", "PointNeighbourhoodEstimate", "local_estimate",
           "local_estimate_batch", "point_neighbourhoods", "local_estimate_per_point"]

REPLACEMENTS = ("transfer", "median")

#: A point tracked in fewer of the K nearest samples than this gets its own neighbourhood in
#: :func:`local_estimate_per_point`: six rows per unknown of a first-order point fit (N = 4).
MIN_SEEN = 30


@dataclass(frozen=True)
class LocalEstimate:
    """Robust local estimate at one query.

    Attributes
    ----------
    J : ndarray, shape (M, N)
        Jacobian at ``q``.
    s : ndarray, shape (M,)
        The query's features with its outlier points replaced (all predicted when no ``s`` was
        given).
    outlier_points : ndarray of bool, shape (m,)
        Points of the query labelled outliers; a NaN point counts as one.
    fit : JacobianFit
        The K+1 fit; its weights have the neighbours' rows in the given order, then the query's
        row last (K rows only when no ``s`` was given).
    status : str
        The fit's status (see :class:`JacobianFit`).
    """

    J: NDArray[np.float64]
    s: NDArray[np.float64]
    outlier_points: NDArray[np.bool_]
    fit: JacobianFit
    status: str

    @property
    def ok(self) -> bool:
        """Whether ``J`` and ``s`` are usable (``status`` is ``"ok"`` or ``"max_iter"``)."""
        return self.status in ("ok", "max_iter")


@dataclass(frozen=True)
class BatchEstimate:
    """Robust local estimates at B queries (see :class:`LocalEstimate`).

    Attributes
    ----------
    J : ndarray, shape (B, M, N)
    s : ndarray, shape (B, M)
    outlier_points : ndarray of bool, shape (B, m)
    status : ndarray of str, shape (B,)
    solve_time : float
        Wall-clock seconds for the whole batch.
    """

    J: NDArray[np.float64]
    s: NDArray[np.float64]
    outlier_points: NDArray[np.bool_]
    status: NDArray[np.str_]
    solve_time: float

    @property
    def ok(self) -> NDArray[np.bool_]:
        """Per query, whether its estimate is usable."""
        return np.isin(self.status, ("ok", "max_iter"))


@dataclass(frozen=True)
class _Local:
    J: NDArray[np.float64]  # (B, M, N)
    s: NDArray[np.float64]  # (B, M)
    outlier_points: NDArray[np.bool_]  # (B, m)
    weights: NDArray[np.float64]  # (B, m, R)
    inliers: NDArray[np.bool_]  # (B, m, R)
    sigma: NDArray[np.float64]  # (B, m)
    n_iter: NDArray[np.int64]
    status: NDArray[np.str_]


def _affine_problem(
    Q: NDArray[np.float64],
    S: NDArray[np.float64] | None,
    Q_nb: NDArray[np.float64],
    S_nb: NDArray[np.float64],
    pointwise: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """The K+1 regression of :func:`_local`: ``dq`` (B, K, N), the regressors ``X``
    (B, R, N + 1) with the offset column last, the centred responses ``Yt`` (B, m, d, R) and
    their valid rows (B, m, R); R = K + 1 with a query reading (its row last), K without."""
    B, K, N = Q_nb.shape
    # Differences or features beyond the float range overflow to inf: those rows are left out
    # below, so the overflow is expected and not worth a warning.
    with np.errstate(over="ignore"):
        dq = Q_nb - Q[:, None, :]  # (B, K, N): q_k - q
        # A neighbour whose difference is beyond the float range carries no usable
        # information: it is left out like a row with no features. (A reduction over the short
        # last axis is slow in numpy: only when needed.)
        all_finite = bool(np.isfinite(dq).all())
        if not all_finite:
            dq_finite = np.asarray(np.isfinite(dq).all(axis=-1))  # (B, K)
            dq = np.where(dq_finite[..., None], dq, 0.0)
        R = K if S is None else K + 1
        X = np.empty((B, R, N + 1))
        X[:, :K, :N] = dq
        X[:, :, N] = 1.0
        if S is None:
            rows = S_nb
        else:
            X[:, K, :N] = 0.0
            rows = np.concatenate([S_nb, S[:, None, :]], axis=1)
        Yt, valid = group_features(rows, pointwise, "s_nb")  # (B, m, d, R)
        m, d = Yt.shape[1], Yt.shape[2]
        # Centre on the coordinate-wise median: it only shifts the offset, but keeps the
        # numbers small and gives the scalars of the initial weights (4.20).
        if R == 0:
            centre = np.zeros((B, m, d))
        elif valid.all():
            srt = np.sort(Yt, axis=-1)
            centre = 0.5 * (srt[..., (R - 1) // 2] + srt[..., R // 2])
        else:
            centre = masked_median(Yt, np.broadcast_to(valid[:, :, None, :], Yt.shape))
            centre[np.isnan(centre)] = 0.0
        Yt -= centre[..., None]
    if not (all_finite and np.isfinite(Yt).all()):  # |s| near 1e308, or a q_k - q overflow
        valid = valid & np.isfinite(Yt).all(axis=-2)
        if not all_finite:
            valid[:, :, :K] &= dq_finite[:, None, :]
        np.copyto(Yt, 0.0, where=~valid[:, :, None, :])
    return dq, X, Yt, valid


def _fit_model(
    X: NDArray[np.float64], Yt: NDArray[np.float64], valid: NDArray[np.bool_], est: Any,
    settings: dict[str, Any], model: str, N: int,
) -> tuple[FitSolution, NDArray[np.float64]]:
    """The robust fit of the K+1 problems (X (B, R, N + 1), offset column N) with the model
    asked for; the solution and the regressors used, (B, R, P) with P = N + 1 + N (N + 1) / 2
    when any group carries the second-order terms (the groups with too few rows for them get
    zero second-order coefficients)."""
    if model == "linear":
        return irls_fit(X, Yt, valid, est, offset_col=N, **settings), X
    with np.errstate(over="ignore", invalid="ignore"):
        Xc = np.concatenate([X, curvature_columns(X[..., :N])], axis=-1)
    P, P0 = Xc.shape[-1], N + 1
    finite = np.isfinite(Xc).all(axis=(1, 2))  # (B,): |dq| beyond 1e154 overflows
    curved = (np.ones(valid.shape[:2], dtype=bool) if model == "quadratic"
              else curvature_rows_ok(valid, P))
    curved &= finite[:, None]
    if not curved.any():
        return irls_fit(X, Yt, valid, est, offset_col=N, whiten=True, relabel=True,
                        **settings), X
    if not finite.all():
        Xc[~finite, :, P0:] = 1.0  # masked columns: any finite value
    return irls_fit(Xc, Yt, valid, est, offset_col=N, first_order=P0,
                    choose_order=model == "auto", whiten=True, relabel=True, curved=curved,
                    **settings), Xc


def _local(
    Q: NDArray[np.float64],
    S: NDArray[np.float64] | None,
    Q_nb: NDArray[np.float64],
    S_nb: NDArray[np.float64],
    *,
    estimator: Any,
    replacement: str,
    pointwise: bool,
    fit_kwargs: dict[str, Any],
    curvature: str = "none",
) -> _Local:
    """The batched K+1 fit and replacement; shapes as in :func:`local_estimate_batch`."""
    check_choice(replacement, "replacement", REPLACEMENTS)
    check_choice(curvature, "curvature", CURVATURE)
    unknown = set(fit_kwargs) - {"max_iter", "tol", "sigma_update", "init", "refine", "model"}
    if unknown:
        raise InputError(
            f"unknown keyword argument(s) {sorted(unknown)}; the fit takes max_iter, tol, "
            "sigma_update, init, refine and model"
        )
    fit_kwargs = dict(fit_kwargs)
    model = fit_kwargs.pop("model", "linear")
    check_choice(model, "model", MODELS)
    est, settings = fit_settings(estimator, **fit_kwargs)
    model = resolve_model(model, est)
    if curvature == "refit" and model != "linear":
        raise InputError(
            f"curvature='refit' refits a first-order fit; model must be 'linear', got "
            f"{model!r}"
        )
    B, K, N = Q_nb.shape
    M = S_nb.shape[-1]
    dq, X, Yt, valid = _affine_problem(Q, S, Q_nb, S_nb, pointwise)
    m, d = Yt.shape[1], Yt.shape[2]
    sol, X = _fit_model(X, Yt, valid, est, settings, model, N)
    coef, inliers, adapted, ref = sol.coef, sol.inliers, None, None
    if curvature == "refit" and est.robust:
        ref = curvature_refit(X, Yt, sol.inliers, sol.coef, None if S is None else K)
        if ref.second.any():
            coef, adapted = ref.coef, ref.second
            if S is not None:
                q_in = np.where(adapted, ~ref.query_outlier & valid[:, :, K],
                                sol.inliers[:, :, K])
                if not np.array_equal(q_in, sol.inliers[:, :, K]):
                    inliers = sol.inliers.copy()
                    inliers[:, :, K] = q_in
    J = coef_to_jacobian(coef, N)  # (B, M, N)
    failed = np.isnan(coef[:, :, 0, 0])  # (B, m)

    if S is None:
        need = ~failed
        query_out = np.zeros((B, m), dtype=bool)
        s_out = np.full((B, M), np.nan)
    else:
        query_nan = ~valid[:, :, K]
        # A failed fit labels nothing: its point keeps its reading (NaN if it had none).
        query_out = np.where(failed, query_nan, ~inliers[:, :, K])
        need = query_out & ~failed
        s_out = S.copy()
    redo = np.flatnonzero(need.any(axis=1))  # only the queries with something to replace
    if redo.size:
        if replacement == "transfer":
            # s_k moved to q along the fitted model: s_k + J (q - q_k) (first order), minus
            # the second-order terms too where the model carries them.
            if adapted is None or ref is None or not adapted[redo].all():
                c_r = coef[redo]  # (b, m, P, d), a copy: its offset row is left out
                c_r[:, :, N, :] = 0.0
                P = c_r.shape[2]
                moved = X[redo, :K] @ c_r.transpose(0, 2, 1, 3).reshape(redo.size, P, M)
            if adapted is not None and ref is not None:
                # where the second-order refit was kept: its own prediction of the rows
                am = ref.moved(redo, K).transpose(0, 3, 1, 2).reshape(redo.size, K, M)
                moved = am if adapted[redo].all() else np.where(
                    np.repeat(adapted[redo], d, axis=1)[:, None, :], am, moved)
            cand = S_nb[redo] - moved
        else:
            cand = S_nb[redo]
        cand = cand.reshape(redo.size, K, m, d).transpose(0, 2, 3, 1)  # (b, m, d, K)
        rows = np.broadcast_to(sol.inliers[redo, :, None, :K], cand.shape)
        repl = masked_median(cand, rows).reshape(redo.size, M)  # NaN: no inlier neighbour
        coords = np.repeat(need[redo], d, axis=1)
        s_sub = s_out[redo]
        s_sub[coords] = repl[coords]
        s_out[redo] = s_sub
    if pointwise or M % 2:
        outlier_points = query_out
    else:
        outlier_points = np.repeat(query_out, M // 2, axis=1)
    weights = sol.weights
    if inliers is not sol.inliers and adapted is not None:  # the query's label changed
        weights = weights.copy()
        weights[:, :, K] = np.where(adapted, inliers[:, :, K], weights[:, :, K])
    return _Local(J, s_out, outlier_points, weights, inliers, sol.sigma, sol.n_iter,
                  sol.status)


def local_estimate(
    q: ArrayLike,
    s: ArrayLike | None,
    q_nb: ArrayLike,
    s_nb: ArrayLike,
    *,
    estimator: Any = "gm",
    replacement: str = "transfer",
    pointwise: bool = True,
    curvature: str = "none",
    **fit_kwargs: Any,
) -> LocalEstimate:
    """Robust Jacobian at ``q``, outlier labels of the query's points, and their replacement.

    Parameters
    ----------
    q : array_like, shape (N,)
        Query joints, radians.
    s : array_like, shape (M,), or None
        Query features, pixels (NaN = not tracked). ``None``: only the Jacobian from the
        neighbours, and ``s`` returned as the prediction at ``q``.
    q_nb : array_like, shape (K, N)
        The K nearest stored joint vectors.
    s_nb : array_like, shape (K, M)
        Their features (NaN allowed).
    estimator : str or MEstimator
        See :func:`~uvsopt.estimation.jacobian.robust_jacobian`.
    replacement : {"transfer", "median"}
        Robust location that replaces an outlier point of the query.
    pointwise : bool
        Point-wise fit (labels each point; M must be even). Otherwise one label per sample.
    curvature : {"none", "refit"}
        ``"refit"`` (first-order model, robust estimators): after the robust fit, its inlier
        rows are refitted by second-order least squares, kept per point where its
        leave-one-out error is smaller; there the query's point is labelled and replaced from
        that fit (:mod:`uvsopt.estimation.refit`). On nearly linear neighbourhoods the result
        is the first-order one; on curved ones most of the accuracy of ``model="auto"`` at
        a fraction of its extra cost.
    **fit_kwargs
        ``max_iter``, ``tol``, ``sigma_update``, ``init``, ``refine`` and ``model`` of the fit
        (see :func:`~uvsopt.estimation.jacobian.robust_jacobian`). Here ``model`` defaults to
        ``"linear"`` (the first-order K+1 fit); ``model="auto"`` adds the second-order terms
        where every point has enough rows, chooses the order per point by leave-one-out error
        and replaces by second-order transfer: on curved (±0.3 rad) neighbourhoods a third of
        the false outliers and replacement errors of 0.3-0.7 px instead of 1.5-2 px, at about
        2 x the time of a query (docs/estimation_choices.md).

    Returns
    -------
    LocalEstimate

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> J = rng.normal(size=(4, 2)) * 100
    >>> q_nb = rng.normal(size=(30, 2)) * 0.05
    >>> s_nb = 300 + q_nb @ J.T
    >>> est = local_estimate(np.zeros(2), np.array([300.0, 300, 400, 300]), q_nb, s_nb)
    >>> est.outlier_points.tolist(), est.s.round(6).tolist()
    ([False, True], [300.0, 300.0, 300.0, 300.0])
    """
    t0 = time.perf_counter()
    q = as_array(q, "q", shape=(None,))
    N = q.shape[0]
    q_nb = as_array(q_nb, "q_nb", shape=(None, N))
    s_nb = as_array(s_nb, "s_nb", shape=(q_nb.shape[0], None), allow_nan=True)
    S = None if s is None else as_array(s, "s", shape=(s_nb.shape[1],), allow_nan=True)[None]
    loc = _local(q[None], S, q_nb[None], s_nb[None], estimator=estimator,
                 replacement=replacement, pointwise=pointwise, fit_kwargs=fit_kwargs,
                 curvature=curvature)
    weights, inliers = loc.weights[0].T, loc.inliers[0].T
    sigma: float | NDArray[np.float64] = loc.sigma[0]
    if not pointwise:
        weights, inliers, sigma = weights[:, 0], inliers[:, 0], float(loc.sigma[0, 0])
    status = str(loc.status[0])
    fit = JacobianFit(J=loc.J[0], weights=weights, inliers=inliers, sigma=sigma,
                      n_iter=int(loc.n_iter[0]), status=status,
                      solve_time=time.perf_counter() - t0)
    return LocalEstimate(J=loc.J[0], s=loc.s[0], outlier_points=loc.outlier_points[0], fit=fit,
                         status=status)


@dataclass(frozen=True)
class PointNeighbourhoodEstimate:
    """Robust local estimate at one query with a neighbourhood per point.

    Attributes
    ----------
    J : ndarray, shape (M, N)
        Jacobian at ``q``; a widened point's two rows from its own neighbourhood.
    s : ndarray, shape (M,)
        The query's features with its outlier points replaced.
    outlier_points : ndarray of bool, shape (m,)
        Points of the query labelled outliers.
    inliers : ndarray of bool, shape (m, K + 1)
        Each point's labels over its own rows (``rows``), the query last (K columns without a
        query reading).
    rows : ndarray of int, shape (m, K)
        Each point's neighbourhood as indices into the pool, nearest first.
    widened : ndarray of bool, shape (m,)
        Points that got their own neighbourhood (the others use the K nearest samples).
    shared : LocalEstimate
        The fit on the K nearest samples, every point.
    status : str
        ``"ok"`` or ``"max_iter"`` when every point was fitted (the shared fit's failure on a
        widened point is mended); otherwise the failure of a widened point's fit, or else the
        shared fit's.
    """

    J: NDArray[np.float64]
    s: NDArray[np.float64]
    outlier_points: NDArray[np.bool_]
    inliers: NDArray[np.bool_]
    rows: NDArray[np.intp]
    widened: NDArray[np.bool_]
    shared: LocalEstimate
    status: str

    @property
    def ok(self) -> bool:
        """Whether ``J`` and ``s`` are usable (``status`` is ``"ok"`` or ``"max_iter"``)."""
        return self.status in ("ok", "max_iter")


def point_neighbourhoods(
    s_pool: ArrayLike, k: int, min_seen: int = MIN_SEEN
) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """Each point's K rows of a pool of samples: the K nearest, or those that track it.

    A point tracked (finite) in at least ``min_seen`` of the first ``k`` pool rows keeps them;
    another gets the ``k`` nearest pool rows that track it (then the nearest that do not, if
    the pool has fewer: those rows are left out of its fit as NaN).

    Parameters
    ----------
    s_pool : array_like, shape (P, M)
        Features of the pool, nearest to the query first (NaN = not tracked), M even.
    k : int
        Rows per neighbourhood, at most P.
    min_seen : int
        Tracked rows among the first ``k`` below which a point is widened.

    Returns
    -------
    rows : ndarray of int, shape (m, k)
        Indices into the pool, nearest first among the tracked rows.
    widened : ndarray of bool, shape (m,)
        Points whose rows are not the first ``k``.

    Examples
    --------
    >>> S = np.array([[1.0, 1, np.nan, np.nan], [2, 2, 2, 2], [3, 3, np.nan, np.nan],
    ...               [4, 4, 4, 4]])
    >>> rows, widened = point_neighbourhoods(S, 2, min_seen=2)
    >>> rows.tolist(), widened.tolist()
    ([[0, 1], [1, 3]], [False, True])
    """
    s_pool = as_array(s_pool, "s_pool", shape=(None, None), allow_nan=True)
    P, M = s_pool.shape
    if M % 2:
        raise InputError(f"s_pool must have an even number of columns (points), got {M}")
    check_positive(k, "k", integer=True)
    check_positive(min_seen, "min_seen", integer=True)
    if k > P:
        raise InputError(f"k must be at most the pool's {P} rows, got {k}")
    return _point_rows(s_pool, int(k), int(min_seen))


def _point_rows(
    s_pool: NDArray[np.float64], k: int, min_seen: int
) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """:func:`point_neighbourhoods` on checked input."""
    P, M = s_pool.shape
    m = M // 2
    near = np.isfinite(s_pool[:k].reshape(k, m, 2)).all(axis=-1)  # (k, m)
    widened = near.sum(axis=0) < min_seen
    rows = np.broadcast_to(np.arange(k), (m, k)).copy()
    if widened.any() and P > k:  # the rest of the pool only when a point needs it
        w = np.flatnonzero(widened)
        pts = s_pool[:, 2 * w[:, None] + np.arange(2)]  # (P, b, 2)
        tracked = np.isfinite(pts).all(axis=-1)  # (P, b)
        rows[w] = np.argsort(~tracked.T, axis=1, kind="stable")[:, :k]
    widened &= (rows != np.arange(k)).any(axis=1)
    return rows, widened


def local_estimate_per_point(
    q: ArrayLike,
    s: ArrayLike | None,
    q_pool: ArrayLike,
    s_pool: ArrayLike,
    k: int,
    *,
    min_seen: int = MIN_SEEN,
    estimator: Any = "gm",
    replacement: str = "transfer",
    **fit_kwargs: Any,
) -> PointNeighbourhoodEstimate:
    """:func:`local_estimate` (point-wise) with a neighbourhood per sparsely seen point.

    The K+1 fit on the ``k`` nearest pool rows gives every point tracked in at least
    ``min_seen`` of them its Jacobian rows, label and replacement, unchanged. A point seen in
    fewer (out of view in most of the nearest samples) is fitted on the ``k`` nearest pool rows
    that track it (:func:`point_neighbourhoods`), so its robust fit has as many rows as the
    others'; the widened points are fitted together as one batch of single-point problems.

    Parameters
    ----------
    q : array_like, shape (N,)
        Query joints.
    s : array_like, shape (M,), or None
        Query features (NaN = not tracked).
    q_pool : array_like, shape (P, N)
        Stored joint vectors nearest to ``q``, nearest first (P >= k; a few times k so that a
        sparsely seen point finds k rows that track it).
    s_pool : array_like, shape (P, M)
        Their features.
    k : int
        Rows per neighbourhood.
    min_seen : int
        See :func:`point_neighbourhoods`.
    estimator, replacement, **fit_kwargs
        As in :func:`local_estimate`.

    Returns
    -------
    PointNeighbourhoodEstimate

    Examples
    --------
    >>> rng = np.random.default_rng(2)
    >>> J = rng.normal(size=(4, 2)) * 100
    >>> q_pool = rng.normal(size=(120, 2)) * 0.05
    >>> q_pool = q_pool[np.argsort(np.linalg.norm(q_pool, axis=1))]
    >>> s_pool = 300 + q_pool @ J.T
    >>> s_pool[:30, 2:] = np.nan  # point 1 out of view in the 30 nearest samples
    >>> est = local_estimate_per_point(np.zeros(2), np.array([300.0, 300, 400, 300]), q_pool,
    ...                                s_pool, 40, min_seen=20)
    >>> est.widened.tolist(), est.outlier_points.tolist(), int(est.rows[1, 0])
    ([False, True], [False, True], 30)
    """
    q = as_array(q, "q", shape=(None,))
    N = q.shape[0]
    q_pool = as_array(q_pool, "q_pool", shape=(None, N))
    s_pool = as_array(s_pool, "s_pool", shape=(q_pool.shape[0], None), allow_nan=True)
    s_arr = None if s is None else as_array(s, "s", shape=(s_pool.shape[1],), allow_nan=True)
    P, M = s_pool.shape
    if M % 2:
        raise InputError(f"s_pool must have an even number of columns (points), got {M}")
    check_positive(k, "k", integer=True)
    check_positive(min_seen, "min_seen", integer=True)
    if k > P:
        raise InputError(f"k must be at most the pool's {P} rows, got {k}")
    k = int(k)
    rows, widened = _point_rows(s_pool, k, int(min_seen))
    shared = local_estimate(q, s_arr, q_pool[:k], s_pool[:k], estimator=estimator,
                            replacement=replacement, pointwise=True, **fit_kwargs)
    J, s_out = shared.J.copy(), shared.s.copy()
    outlier_points = shared.outlier_points.copy()
    inliers = shared.fit.inliers.T.copy()  # (m, R)
    status = shared.status
    w = np.flatnonzero(widened)
    if w.size:
        cols = np.stack([2 * w, 2 * w + 1], axis=1)  # (b, 2)
        Q = np.broadcast_to(q, (w.size, N))
        S = None if s_arr is None else s_arr[cols]
        Q_nb = q_pool[rows[w]]  # (b, k, N)
        S_nb = s_pool[rows[w][:, :, None], cols[:, None, :]]  # (b, k, 2)
        loc = _local(Q, S, Q_nb, S_nb, estimator=estimator, replacement=replacement,
                     pointwise=True, fit_kwargs=fit_kwargs)
        J[cols.ravel()] = loc.J.reshape(-1, N)
        s_out[cols.ravel()] = loc.s.ravel()
        outlier_points[w] = loc.outlier_points[:, 0]
        inliers[w] = loc.inliers[:, 0]
        statuses = [str(x) for x in loc.status]
        bad = [x for x in statuses if x not in ("ok", "max_iter")]
        if np.isfinite(J).all():  # the shared fit may have failed on a widened point only
            status = "max_iter" if "max_iter" in [*statuses, status] else "ok"
        elif bad:
            status = bad[0]
    return PointNeighbourhoodEstimate(J=J, s=s_out, outlier_points=outlier_points,
                                      inliers=inliers, rows=rows, widened=widened,
                                      shared=shared, status=status)


def local_estimate_batch(
    Q: ArrayLike,
    S: ArrayLike | None,
    Q_nb: ArrayLike,
    S_nb: ArrayLike,
    *,
    estimator: Any = "gm",
    replacement: str = "transfer",
    pointwise: bool = True,
    curvature: str = "none",
    **fit_kwargs: Any,
) -> BatchEstimate:
    """:func:`local_estimate` at B queries at once, vectorised; the same numbers as a loop.

    Parameters
    ----------
    Q : array_like, shape (B, N)
        Query joints.
    S : array_like, shape (B, M), or None
        Query features (NaN allowed), or None for predictions only.
    Q_nb : array_like, shape (B, K, N)
        Each query's K neighbours' joints.
    S_nb : array_like, shape (B, K, M)
        Their features.
    estimator, replacement, pointwise, curvature, **fit_kwargs
        As in :func:`local_estimate`.

    Returns
    -------
    BatchEstimate
    """
    t0 = time.perf_counter()
    Q = as_array(Q, "Q", shape=(None, None))
    B, N = Q.shape
    Q_nb = as_array(Q_nb, "Q_nb", shape=(B, None, N))
    S_nb = as_array(S_nb, "S_nb", shape=(B, Q_nb.shape[1], None), allow_nan=True)
    S_arr = None if S is None else as_array(S, "S", shape=(B, S_nb.shape[2]), allow_nan=True)
    return estimate_in_chunks(
        Q, S_arr, lambda i, j: (Q_nb[i:j], S_nb[i:j]), t0=t0, estimator=estimator,
        replacement=replacement, pointwise=pointwise, curvature=curvature, **fit_kwargs,
    )


def estimate_in_chunks(
    Q: NDArray[np.float64],
    S: NDArray[np.float64] | None,
    neighbours: Callable[[int, int], tuple[NDArray[np.float64], NDArray[np.float64]]],
    *,
    t0: float,
    estimator: Any = "gm",
    replacement: str = "transfer",
    pointwise: bool = True,
    curvature: str = "none",
    **fit_kwargs: Any,
) -> BatchEstimate:
    """:func:`local_estimate_batch` on checked arrays, fetching the neighbours chunk by chunk.

    ``neighbours(i, j)`` returns ``Q_nb`` (j - i, K, N) and ``S_nb`` (j - i, K, M) of the
    queries ``i:j``; chunks small enough that the working arrays stay in cache. ``t0`` is the
    ``time.perf_counter()`` of the call, for ``solve_time``; the other arguments are those of
    :func:`local_estimate_batch`.
    """
    parts = []
    for i in range(0, max(Q.shape[0], 1), CHUNK):
        j = min(i + CHUNK, Q.shape[0])
        Q_nb, S_nb = neighbours(i, j)
        loc = _local(Q[i:j], None if S is None else S[i:j], Q_nb, S_nb, estimator=estimator,
                     replacement=replacement, pointwise=pointwise, fit_kwargs=fit_kwargs,
                     curvature=curvature)
        parts.append((loc.J, loc.s, loc.outlier_points, loc.status))
    J, s, outlier_points, status = (
        parts[0] if len(parts) == 1 else [np.concatenate(a) for a in zip(*parts, strict=True)]
    )
    return BatchEstimate(J=J, s=s, outlier_points=outlier_points, status=status,
                         solve_time=time.perf_counter() - t0)
