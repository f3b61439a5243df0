"""Visual-motor Jacobian estimators: robust IRLS (Algorithm 3), LLS, Broyden, orthogonal motions.

The robust estimator solves (4.7), ``J = argmin_J sum_k rho(||ds_k - J dq_k|| / sigma)``, by
iteratively reweighted least squares (IRLS), whole-vector or point-wise (4.22)-(4.23). The
choices docs/method.md §3 leaves open were settled by experiment (docs/estimation_choices.md):

1. a high-breakdown start, ``init="lts"``: least squares, then one least-trimmed-squares
   concentration step on the half of the rows with the smallest residuals. Both readings of the
   initial binary weights (4.20) break down at 45 % outliers and stay available as
   ``init="raw"`` (``x_k <= 2.5 sigma_MAD``, the better one) and ``init="median"``;
2. IRLS with the scale re-estimated from the residuals every iteration (``sigma_update="mad"``;
   ``"fixed"`` keeps the start's scale as the source does);
3. an efficient final step, ``refine="ls"``: least squares over the neighbours whose residual
   norm lies inside the 0.9999 quantile of ``sigma * chi_d``, which brings the accuracy on clean
   data back to within a few per cent of LLS.

Scale convention: the residual of a point (or of the whole feature vector) has ``d``
coordinates (``d = 2`` point-wise, ``d = M`` otherwise); ``sigma`` is the robust scale *per
coordinate*, ``median_k e_k / sqrt(chi2_d.median)`` for the residual norms ``e_k`` (the MAD
about zero for ``d = 1``), and the M-estimators see ``u_k = e_k / sigma``.

Every routine works on a batch of problems at once; the one-problem functions are batches of
one, so looping and batching give the same numbers. One problem at first order from the LTS start
(the servo's query) is fitted by :func:`_fit_single`, the same computation without the batch
axis in fewer numpy calls, whose overhead is most of the cost of a problem this small (a test
holds it to the batched fit).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from uvsopt._validation import as_array, check_choice, check_positive
from uvsopt.errors import InputError
from uvsopt.estimation.mestimators import (
    MAD_CONSISTENCY,
    GemanMcClure,
    MEstimator,
    get_estimator,
)

__all__ = [
    "JacobianFit",
    "robust_jacobian",
    "broyden_update",
    "orthogonal_jacobian",
    "jacobian_error",
    "STATUSES",
]

#: Every status a fit can report, best first.
STATUSES = ("ok", "max_iter", "too_few_neighbours", "rank_deficient")

SIGMA_UPDATES = ("mad", "fixed")
INITS = ("lts", "median", "raw")
REFINES = ("ls", "none")
#: Neighbourhood models: ``"auto"`` (second-order robust fit, then per group the order with the
#: smaller leave-one-out error), ``"linear"`` (first order only, the source's model),
#: ``"quadratic"`` (second order always).
MODELS = ("auto", "linear", "quadratic")
# The second-order model is fitted only where every group that can be fitted at all has this
# many usable rows per unknown (with fewer, 20-25 % of scattered outliers among 40 rows can
# already pull a 9-unknown fit); otherwise the first-order model.
_ROWS_PER_UNKNOWN = 5

# Initial binary weights (4.20): inside 2.5 sigma.
_INIT_CUTOFF = 2.5
# Concentration steps of the least-trimmed-squares start.
_C_STEPS = 1
# Relative floor of the scale, so an exact fit gives weights near 1, not noise.
_SCALE_FLOOR = 1e-9
# Efficient final step: a neighbour is an inlier when its residual norm is inside this quantile
# of sigma * chi_d, the inlier residual distribution.
_INLIER_QUANTILE = 0.9999
# IRLS also stops once an iteration moves every group's coefficients by less than this many of
# their standard errors (the step's Mahalanobis length in the metric sigma^2 (X^T W X)^-1). With
# the scale re-estimated every iteration, GM-IRLS creeps on at 0.2-0.4 standard errors per
# iteration for 10-20 iterations on curved neighbourhoods, reshuffling the labels of rows at the
# inlier boundary; measured (docs/estimation_choices.md) the error against the true Jacobian
# does not fall during that creep, and stopping here halves the iterations of a servo step.
_SE_TOL = 0.5
# A weighted, column-equilibrated normal matrix whose condition number (bounded by
# tr(A) tr(A^-1)) exceeds this is rank deficient: the Jacobian along its weakest direction would
# be noise.
_MAX_COND = 1e10
# Relative Tikhonov term that keeps the normal equations solvable when weights vanish; far
# below any statistical precision.
_RIDGE = 1e-12
#: Problems per chunk of a batch: the working arrays then stay in cache.
CHUNK = 128
_STATUS_ARRAY = np.asarray(STATUSES)


@dataclass(frozen=True)
class JacobianFit:
    """Result of a Jacobian fit.

    Attributes
    ----------
    J : ndarray, shape (M, N)
        The Jacobian estimate; NaN rows where the fit failed (see ``status``).
    weights : ndarray, shape (K,) or (K, m)
        Final weight of each neighbour (point-wise: of each point of each neighbour), in
        [0, 1]; 0 for rows left out (NaN features).
    inliers : ndarray of bool, same shape as ``weights``
        The labels of the efficient final step.
    sigma : float or ndarray, shape (m,)
        Robust scale per residual coordinate, in pixels (``(m,)`` point-wise).
    n_iter : int
        Weighted least-squares solves performed.
    status : str
        ``"ok"``; ``"max_iter"`` (not converged, ``J`` still usable); ``"too_few_neighbours"``
        (fewer usable rows than unknowns + 1); ``"rank_deficient"`` (weighted dQ badly
        conditioned). Point-wise, only the rows of the points that failed are NaN.
    solve_time : float
        Wall-clock seconds spent in the fit.
    """

    J: NDArray[np.float64]
    weights: NDArray[np.float64]
    inliers: NDArray[np.bool_]
    sigma: float | NDArray[np.float64]
    n_iter: int
    status: str
    solve_time: float

    @property
    def ok(self) -> bool:
        """Whether ``J`` is usable (``status`` is ``"ok"`` or ``"max_iter"``)."""
        return self.status in ("ok", "max_iter")


@dataclass(frozen=True)
class FitSolution:
    """Batched result of :func:`irls_fit` (B problems, m groups, R rows, P unknowns, d outputs)."""

    coef: NDArray[np.float64]  # (B, m, P, d); NaN for failed groups
    weights: NDArray[np.float64]  # (B, m, R)
    inliers: NDArray[np.bool_]  # (B, m, R)
    sigma: NDArray[np.float64]  # (B, m)
    n_iter: NDArray[np.int64]  # (B,)
    status: NDArray[np.str_]  # (B,)


@functools.lru_cache(maxsize=64)
def _chi_quantile(d: int, p: float) -> float:
    """Quantile ``p`` of the chi distribution with ``d`` degrees of freedom."""
    return float(np.sqrt(chi2.ppf(p, d)))


try:  # numpy's solve gufunc without the wrapper's checks (5 us a call: the IRLS makes ~12)
    from numpy.linalg import _umath_linalg

    def _lin_solve(A: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        """Batched ``solve(A, b)`` for float64 stacks; a singular matrix gives NaN."""
        with np.errstate(invalid="ignore"):
            return _umath_linalg.solve(A, b, signature="dd->d")

    def _lin_inv(A: NDArray[np.float64]) -> NDArray[np.float64]:
        """Batched ``inv(A)`` for float64 stacks; a singular matrix gives NaN."""
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return _umath_linalg.inv(A, signature="d->d")

    # The same without the error-state switch, for callers that set it once.
    _umath_solve = functools.partial(_umath_linalg.solve, signature="dd->d")
    _umath_inv = functools.partial(_umath_linalg.inv, signature="d->d")

except ImportError:  # pragma: no cover - a numpy without the private module

    def _lin_solve(A: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        """Batched ``solve(A, b)``."""
        return np.linalg.solve(A, b)

    def _lin_inv(A: NDArray[np.float64]) -> NDArray[np.float64]:
        """Batched ``inv(A)``."""
        return np.linalg.inv(A)

    _umath_solve, _umath_inv = np.linalg.solve, np.linalg.inv


def _trace(A: NDArray[np.float64]) -> NDArray[np.float64]:
    """Traces of a stack of square matrices (..., P, P)."""
    return np.einsum("...ii->...", A)


def masked_median(x: NDArray[np.float64], valid: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Median over the last axis of the entries where ``valid``; NaN where none is."""
    return _MaskedMedian(valid)(x)


class _MaskedMedian:
    """The median over the last axis of the entries where ``valid``, for a fixed mask.

    The ranks of the middle entries depend on the mask only: computed once, a median is then a
    sort and two flat gathers (the IRLS loop re-estimates its scale every iteration on the same
    rows, and numpy's fancy indexing with fresh index arrays was most of that cost).
    """

    def __init__(self, valid: NDArray[np.bool_]) -> None:
        self.valid = valid
        self.shape = valid.shape[:-1]
        R = valid.shape[-1]
        n = valid.sum(axis=-1).reshape(-1)  # (np.count_nonzero along an axis costs 2 x)
        n_min = int(n.min(initial=R))
        self.all = bool(R) and n_min == R
        base = np.arange(n.size) * R
        self.lo = base + np.maximum((n - 1) // 2, 0) if n_min == 0 else base + (n - 1) // 2
        self.hi = base + np.minimum(n // 2, max(R - 1, 0))
        self.empty = n == 0 if R and n_min == 0 else None
        self.R = R

    def __call__(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        R = self.R
        if R == 0:
            return np.full(self.shape, np.nan)
        if self.all:
            srt = np.sort(x, axis=-1)
            return 0.5 * (srt[..., (R - 1) // 2] + srt[..., R // 2])
        srt = np.where(self.valid, x, np.inf)
        srt.sort(axis=-1)
        flat = srt.reshape(-1)
        med = 0.5 * (flat[self.lo] + flat[self.hi])
        if self.empty is not None:
            med[self.empty] = np.nan
        return med.reshape(self.shape)


def _norms_over_d(r: NDArray[np.float64], overwrite: bool = False) -> NDArray[np.float64]:
    """Euclidean norms of residuals (..., d, R) over their d coordinates: (..., R).

    ``overwrite`` lets it square ``r`` in place. (np.hypot and einsum are several times slower.)
    """
    sq = np.multiply(r, r, out=r if overwrite else None)
    s = sq[..., 0, :] + sq[..., 1, :] if r.shape[-2] == 2 else sq.sum(axis=-2)
    return np.sqrt(s, out=s)


def _column_rms(X: NDArray[np.float64]) -> NDArray[np.float64]:
    """Root mean square of each column of X (B, R, P) over the rows: (B, P).

    Columns whose squares overflow (|dq| > 1e154) or underflow (|dq| < 1e-154) are computed
    again on values divided by their largest magnitude, so any finite column gets its true scale.
    """
    R = X.shape[1]
    with np.errstate(over="ignore", under="ignore"):
        rms = np.sqrt(np.einsum("brp,brp->bp", X, X) * (1.0 / max(R, 1)))
    if rms.size and 1e-150 < rms.min() and rms.max() < 1e150:  # the common case, two passes
        return rms
    redo = ~((rms > 1e-150) & (rms < 1e150))
    if redo.any():
        b, p = np.nonzero(redo)
        cols = X[b, :, p]  # (n, R)
        peak = np.abs(cols).max(axis=-1, initial=0.0)
        unit = np.where(np.isfinite(peak) & (peak > 0), peak, 1.0)
        scaled = cols / unit[:, None]
        with np.errstate(invalid="ignore"):
            rms[b, p] = np.where(
                np.isfinite(peak) & (peak > 0),
                unit * np.sqrt((scaled * scaled).sum(axis=-1) * (1.0 / max(R, 1))),
                peak,  # 0 for a motionless joint, inf (or NaN) for an overflowed difference
            )
    return rms


def _unit_max(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Weights divided by their maximum over the rows (the solution does not change; the ridge
    stays relative and the reported weights in [0, 1])."""
    wmax = w.max(axis=-1, keepdims=True)
    return w / np.where(wmax > 0, wmax, 1.0)


class _Work:
    """The arrays of the problems still iterating (a subset of the batch, by ``idx``)."""

    def __init__(self, **arrays: NDArray[Any]) -> None:
        self.__dict__.update(arrays)

    def keep(self, mask: NDArray[np.bool_]) -> None:
        for name, arr in self.__dict__.items():
            self.__dict__[name] = arr[mask]

    # Declared so that type checkers accept the dynamic attributes.
    def __getattr__(self, name: str) -> Any:  # only reached for a missing name
        raise AttributeError(name)

    def __setattr__(self, name: str, value: Any) -> None:
        self.__dict__[name] = value


def _fit_single(
    X: NDArray[np.float64], Yt: NDArray[np.float64], valid: NDArray[np.bool_],
    est: MEstimator, max_iter: int, tol: float, sigma_update: str, refine: str,
    offset_col: int | None,
) -> FitSolution | None:
    """:func:`irls_fit` of one problem (B = 1) at first order, robust, from the LTS start,
    without whitening or relabelling (the servo's query): the same computation on arrays
    without the batch axis, in fewer numpy calls (their overhead is most of the cost of a
    problem this small). None when the problem needs the general path: a motionless or
    non-finite column, or a group with too few usable rows.

    The residuals of invalid rows are +inf, so that they sort last for the medians and fail
    every inlier test without a mask.
    """
    _, R, P = X.shape
    m, d = Yt.shape[1], Yt.shape[2]
    v = valid[0]  # (m, R)
    n_valid = v.sum(axis=-1)  # (m,)
    n_min = int(n_valid.min()) if R else 0
    if n_min <= P or max_iter < 2:
        return None
    with np.errstate(over="ignore", under="ignore"):  # as _column_rms, its common case
        colscale = np.sqrt(np.einsum("brp,brp->bp", X, X) * (1.0 / R))[0]
    if not (1e-150 < colscale.min() and colscale.max() < 1e150):
        return None
    all_valid = n_min == R
    Y = Yt[0]  # (m, d, R)
    Ym = Y.reshape(m * d, R)
    Xs = X[0] / colscale  # (R, P)
    Xt = np.ascontiguousarray(Xs.T)  # (P, R)
    PP = P * P
    XXT = (Xs[:, :, None] * Xs[:, None, :]).reshape(R, PP)  # the rows' outer products
    ridge = _ridge(P, R)
    dof = 1.0 / _chi_quantile(d, 0.5)
    half_dof = 0.5 * dof  # exact: (a + b) * half_dof == 0.5 * (a + b) * dof
    cut = _chi_quantile(d, _INLIER_QUANTILE)
    floor = _SCALE_FLOOR * np.fmax(np.abs(Y).max(axis=(-2, -1)), 1.0)  # (m,)
    solve = _umath_solve
    k_med = ((R - 1) // 2, R // 2)
    if all_valid:
        inv = None
        Yr = Ym
    else:
        inv = ~v
        Yr = np.where(np.repeat(inv, d, axis=0), np.inf, Ym)  # responses, +inf if invalid
        # The flat positions of each group's middle entries once its invalid (inf) entries
        # are sorted last.
        base = np.arange(m) * R
        lo = base + (n_valid - 1) // 2
        hi = base + n_valid // 2

    def normal(w: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Weighted normal matrices (m, P, P) and right-hand sides (m, P, d) of w (m, R)."""
        A = (w @ XXT).reshape(m, P, P)
        A += ridge
        rhs = ((Y * w[:, None, :]).reshape(m * d, R) @ Xs).reshape(m, d, P)
        return A, rhs.transpose(0, 2, 1)

    def scale(x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The robust scale (m,): the median over the valid rows of x (m, R), corrected."""
        srt = np.sort(x, axis=-1)
        if inv is None:
            med = srt[:, k_med[0]] + srt[:, k_med[1]]
        else:
            flat = srt.reshape(-1)
            med = flat[lo] + flat[hi]
        med *= half_dof
        return np.fmax(med, floor, out=med)

    def residuals(coef: NDArray[np.float64]) -> NDArray[np.float64]:
        """Residuals (m d, R) of coefficients (m, P, d); +inf on invalid rows."""
        r = coef.transpose(0, 2, 1).reshape(m * d, P) @ Xt
        return np.subtract(Yr, r, out=r)

    def norms(r: NDArray[np.float64]) -> NDArray[np.float64]:
        """Norms (m, R) of residuals (m d, R), squaring them in place."""
        r *= r
        s = r[0::2] + r[1::2] if d == 2 else r.reshape(m, d, R).sum(axis=1)
        return np.sqrt(s, out=s)

    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        # --- start: least squares, then one concentration step (see irls_fit)
        if all_valid:
            A = Xt @ Xs
            A += ridge
            coef = solve(A, (Ym @ Xs).T).reshape(P, m, d).transpose(1, 0, 2)
        else:
            coef = solve(*normal(v.astype(np.float64)))
        r = residuals(coef)
        if offset_col is not None:
            srt = np.sort(r, axis=-1)
            if inv is None:
                loc = 0.5 * (srt[:, k_med[0]] + srt[:, k_med[1]])
            else:
                flat = srt.reshape(-1)
                base_d = np.arange(m * d) * R
                loc = 0.5 * (flat[base_d + np.repeat((n_valid - 1) // 2, d)]
                             + flat[base_d + np.repeat(n_valid // 2, d)])
            r -= loc[:, None]
        x = norms(r)
        h = np.minimum(np.maximum((n_valid + P + 1) // 2, P + 1), n_valid)
        for _ in range(_C_STEPS):
            if inv is None:
                k = int(h[0]) - 1
                trim = x <= np.partition(x, k, axis=-1)[:, k : k + 1]
            else:
                trim = x <= np.sort(x, axis=-1).reshape(-1)[base + h - 1][:, None]
            coef = solve(*normal(trim.astype(np.float64)))
            x = norms(residuals(coef))
        n_iter = 1 + _C_STEPS
        sig = scale(x)
        sigma_fixed = None if sigma_update == "mad" else sig
        labels = x <= cut * sig[:, None]
        converged = False

        # --- IRLS (see irls_fit); stops when the labels or the coefficients stop changing
        tol2 = tol * tol
        se_lim = _SE_TOL * _SE_TOL * d
        bounded = est.bounded
        weight = est.weight
        gm = type(est) is GemanMcClure and est.c == 1.0  # its weight inline, in place
        for it in range(max_iter - 1):
            if gm:
                w = x / (sig if sigma_fixed is None else sigma_fixed)[:, None]
                np.square(w, out=w)
                w += 1.0
                w *= w
                np.divide(1.0, w, out=w)
            else:
                w = weight(x / (sig if sigma_fixed is None else sigma_fixed)[:, None])
            if inv is not None:
                np.copyto(w, 0.0, where=inv)  # (whatever an estimator makes of inf)
            if not bounded:
                w = _unit_max(w)
            A, rhs = normal(w)
            new = solve(A, rhs)  # (m, P, d)
            x = norms(residuals(new))
            sig = scale(x)
            new_labels = x <= cut * sig[:, None]
            same = new_labels.tobytes() == labels.tobytes()  # (a fraction of == and all)
            if not same:
                # (the standard-error test first: it is the one that usually ends the loop)
                diff = new - coef
                se2 = (np.matmul(A, diff) * diff).sum(axis=(-2, -1))
                same = bool((se2 <= se_lim * (sig * sig)).all())
                if not same:
                    dflat = diff.reshape(-1)
                    nflat = new.reshape(-1)
                    same = bool(dflat @ dflat <= tol2 * (nflat @ nflat))
            coef, labels = new, new_labels
            if same or it == max_iter - 2:
                n_iter += it + 1
                converged = same
                break
        too_few = None
        if refine == "ls":
            enough = labels.sum(axis=-1) >= P + 1
            if enough.all():
                w, too_few = labels, ~enough  # (the rows of the final solve: its labels)
            else:
                w = np.where(enough[:, None], labels, w)
        else:
            w = _unit_max(w)

        # --- final solve by the inverse, which also bounds the condition number
        w = np.asarray(w, dtype=np.float64)
        A, rhs = normal(w)
        A_inv = _umath_inv(A)
        # (traces as sums of the diagonals: a fraction of einsum's cost)
        cond = A.reshape(m, PP)[:, :: P + 1].sum(axis=1)
        cond *= A_inv.reshape(m, PP)[:, :: P + 1].sum(axis=1)
        if refine == "ls":
            coef = A_inv @ rhs
            n_iter += 1
        bad_cond = ~(cond < _MAX_COND)
        if too_few is None:
            too_few = (w > 0).sum(axis=-1) <= P
        failed = bad_cond | too_few
        any_failed = bool(failed.any())
        if any_failed:
            coef[failed] = np.nan
        coef = coef / colscale[:, None]
        if not np.isfinite(coef).all():
            overflow = ~np.isfinite(coef).all(axis=(-2, -1)) & ~failed
            bad_cond |= overflow
            failed |= overflow
            coef[failed] = np.nan
            any_failed = bool(failed.any())
    if any_failed:
        code = int(np.where(too_few, 2, np.where(bad_cond, 3, 0)).max())
        code = max(code, int(not converged))
    else:
        code = int(not converged)
    return FitSolution(coef[None], w[None], labels[None], sig[None],
                       np.array([n_iter], dtype=np.int64), _STATUS_ARRAY[[code]])


def irls_fit(
    X: NDArray[np.float64],
    Yt: NDArray[np.float64],
    valid: NDArray[np.bool_],
    est: MEstimator,
    *,
    max_iter: int,
    tol: float,
    sigma_update: str,
    init: str,
    refine: str,
    offset_col: int | None = None,
    first_order: int | None = None,
    choose_order: bool = True,
    whiten: bool = False,
    relabel: bool = False,
    curved: NDArray[np.bool_] | None = None,
) -> FitSolution:
    """Robust weighted least squares ``Yt[b, j].T ~ X[b] @ coef[b, j]`` for a batch of problems.

    Parameters
    ----------
    X : ndarray, shape (B, R, P)
        Regressors (``dq`` rows, with a column of ones at ``offset_col`` for an offset).
    Yt : ndarray, shape (B, m, d, R), C-contiguous
        Responses grouped by point, the rows innermost (weighting and reducing them then runs
        over contiguous memory); entries of invalid rows must be 0 (they get weight 0).
    valid : ndarray of bool, shape (B, m, R)
        Rows usable for each group.
    offset_col : int or None
        Column of ``X`` that is the constant 1 (the affine model), if any.
    first_order : int or None
        With curvature columns: the columns ``0:first_order`` are the first-order model and
        the rest its second-order terms. The robust weights are computed on the residuals of
        the whole (second-order) model, with the scale corrected for its degrees of freedom;
        the final least-squares step then keeps, per group, the order with the smaller
        leave-one-out (PRESS) error over the labelled inliers (:func:`_press`).
    choose_order : bool
        With ``first_order``: make that choice (otherwise keep the second-order fit).
    whiten : bool
        Measure residuals in the metric of their own covariance (Mahalanobis norms), estimated
        per group from the start's trimmed residuals (:func:`_whitener`): the responses are
        transformed by ``W`` with ``det W = 1`` before the IRLS and the coefficients back after
        it (least squares is equivariant under it, only the norms change). Model error and
        noise are often far from isotropic in the image (1.2 px along one axis, 0.6 px across
        on the ±0.3 rad neighbourhoods), and a Euclidean norm then puts clean rows beyond the
        chi_d inlier cut. Point-wise groups only (d = 2): a d x d covariance of a whole feature
        vector from half the rows is too noisy a metric (it labelled clean rows outliers).
    relabel : bool
        With ``refine="ls"``: label the rows again from the residuals of the final
        least-squares fit, at the scale of its inliers.
    curved : ndarray of bool, shape (B, m), or None
        With ``first_order``: the groups that carry the second-order terms (None: all); the
        others are fitted at first order (their second-order coefficients are 0).
    """
    B, R, P = X.shape
    m, d = Yt.shape[1], Yt.shape[2]
    if R == 0:  # no neighbours at all
        return FitSolution(np.full((B, m, P, d), np.nan), np.zeros((B, m, 0)),
                         np.zeros((B, m, 0), dtype=bool), np.full((B, m), np.nan),
                         np.zeros(B, dtype=np.int64), np.full(B, "too_few_neighbours"))
    if B == 1 and first_order is None and est.robust and init == "lts" and not whiten \
            and not relabel:
        one = _fit_single(X, Yt, valid, est, max_iter, tol, sigma_update, refine, offset_col)
        if one is not None:
            return one
    n_valid = valid.sum(axis=-1)  # (B, m)
    all_valid = bool(n_valid.min(initial=R) == R)
    vmask = None if all_valid else valid
    fvalid = valid.astype(np.float64)
    robust = est.robust

    plan: list[Any] = [None, None]  # the last mask and its median plan

    def median(x: NDArray, v: NDArray | None) -> NDArray[np.float64]:
        """Median over the last axis; ``v`` the valid mask (None: all valid)."""
        if v is None:
            srt = np.sort(x, axis=-1)
            n = x.shape[-1]
            if n % 2:
                return srt[..., n // 2]
            return 0.5 * (srt[..., n // 2 - 1] + srt[..., n // 2])
        if plan[0] is not v:  # the mask changes only when finished problems are dropped
            plan[:] = [v, _MaskedMedian(v)]
        return plan[1](x)

    # Equilibrated columns: the condition test then measures geometry, not units.
    colscale = _column_rms(X)
    # A joint that never moved (a zero column) leaves its Jacobian column undetermined, and so
    # does a difference beyond the float range (q_k - q overflowed).
    if colscale.size and 0 < colscale.min() and colscale.max() < np.inf:
        motionless = np.zeros(B, dtype=bool)
    else:
        usable = (colscale > 0) & np.isfinite(colscale)
        motionless = np.asarray(~usable.all(axis=-1))  # (B,)
        colscale = np.where(usable, colscale, 1.0)
        X = np.where(np.isfinite(X), X, 0.0)
    Xs = X / colscale[:, None, :]
    # Products of the column pairs (B, T, R), so that a weighted normal matrix is one matmul
    # per problem: for a large batch the upper triangles of the rank-one matrices x_r x_r^T,
    # T = P (P + 1) / 2, spread to P x P by ``full``; for a few problems (a single query) all
    # P^2 entries, which costs fewer numpy calls.
    Xt = np.ascontiguousarray(Xs.transpose(0, 2, 1))  # (B, P, R)
    full: NDArray[np.intp] | None = None
    if B < 8:
        XX = (Xt[:, :, None, :] * Xt[:, None, :, :]).reshape(B, P * P, R)
    else:
        iu, full = _triangle(P)
        XX = np.empty((B, len(iu[0]), R))
        for t, (i, j) in enumerate(zip(*iu, strict=True)):
            np.multiply(Xt[:, i], Xt[:, j], out=XX[:, t])
    ridge = _ridge(P, R)
    chi_med = _chi_quantile(d, 0.5)
    cut = _chi_quantile(d, _INLIER_QUANTILE)
    # Scale floor: an exact fit has residuals at rounding level, whose ratios mean nothing.
    floor = _SCALE_FLOOR * np.fmax(np.abs(Yt).max(axis=(-2, -1), initial=0.0), 1.0)  # (B, m)

    # Groups fitted at first order although X has second-order columns: their normal
    # equations get the identity on those columns and a zero right-hand side.
    cmask: NDArray[np.bool_] | None = None
    P_eff: Any = P
    if first_order is not None and curved is not None and not np.all(curved):
        cmask = np.ones((B, m, P), dtype=bool)
        cmask[..., first_order:] = np.asarray(curved, dtype=bool)[..., None]
        P_eff = np.where(curved, P, first_order)  # (B, m)
    eye_P = _eye(P)

    def mask_normal(A: NDArray, rhs: NDArray, cm: NDArray | None) -> tuple[NDArray, NDArray]:
        """A (..., P, P), rhs (..., P, d) with the masked columns taken out."""
        if cm is None:
            return A, rhs
        return (np.where(cm[..., :, None] & cm[..., None, :], A, eye_P),
                np.where(cm[..., None], rhs, 0.0))

    def normal(w: NDArray, XX: NDArray, Xt: NDArray, Yt: NDArray,
               cm: NDArray | None = None) -> tuple[NDArray, NDArray]:
        """Weighted normal matrices (b, g, P, P) and right-hand sides (b, g, P, d) of the
        groups' weights w (b, g, R) (g = m, or 2 m with both starts stacked)."""
        b, g = w.shape[:2]
        A = np.matmul(w, XX.transpose(0, 2, 1))
        A = (A if full is None else A[..., full]).reshape(w.shape[:-1] + (P, P))
        A += ridge
        rhs = ((Yt * w[:, :, None, :]).reshape(b, g * d, R) @ Xt.transpose(0, 2, 1))
        rhs = rhs.reshape(b, g, d, P)
        return mask_normal(A, rhs.transpose(0, 1, 3, 2), cm)

    def solve(w: NDArray, XX: NDArray, Xt: NDArray, Yt: NDArray,
              cm: NDArray | None = None) -> NDArray[np.float64]:
        return _lin_solve(*normal(w, XX, Xt, Yt, cm))

    def residuals(coef: NDArray, Xt: NDArray, Yt: NDArray) -> NDArray[np.float64]:
        """Residuals (b, g, d, R) of coefficients (b, g, P, d)."""
        b, g = coef.shape[:2]
        r = (coef.transpose(0, 1, 3, 2).reshape(b, g * d, P) @ Xt).reshape(b, g, d, R)
        return np.subtract(Yt, r, out=r)

    def norms(coef: NDArray, Xt: NDArray, Yt: NDArray) -> NDArray[np.float64]:
        """Residual norms (b, m, R); in place, no big temporaries (each new array of this size
        costs page faults)."""
        return _norms_over_d(residuals(coef, Xt, Yt), overwrite=True)

    if first_order is None:
        dof = 1.0 / chi_med
    else:
        # Residuals of a fit with P unknowns on n rows are smaller than the errors by about
        # sqrt((n - P) / n): with the second-order terms (P = 15 for N = 4) that is 8 % at
        # K = 100, enough to label the far, curved rows of a clean neighbourhood outliers.
        dof = np.sqrt(n_valid / np.maximum(n_valid - P_eff, 1)) / chi_med  # (B, m)

    def scale(e: NDArray, v: NDArray | None, floor: NDArray, f: Any = dof) -> NDArray[np.float64]:
        return np.fmax(median(e, v) * f, floor)  # fmax: NaN (no rows) -> floor

    n_iter = np.zeros(B, dtype=np.int64)
    converged = np.ones(B, dtype=bool)
    w: NDArray[Any] = fvalid
    W_inv = None
    if robust:
        # --- start
        if init == "lts":
            # Least trimmed squares: LLS, then a concentration step, the least-squares fit of
            # the h smallest residuals (h just over half the rows). Random outliers are
            # uncorrelated with dq, so the LLS slope is a fair first guess; with an offset
            # column its residuals are first centred by their median (50 % breakdown).
            # Half the rows plus the first-order unknowns: the curvature terms do not lower
            # the breakdown point of the start.
            P0 = P if first_order is None else first_order
            two = P0 < P
            shared = all_valid and cmask is None
            if shared:
                # Every group has the same least-squares matrix: one factorization for all
                # the groups' right-hand sides.
                A = Xt @ Xs
                A += ridge
                rhs = (Yt.reshape(B, m * d, R) @ Xs).transpose(0, 2, 1)  # (B, P, m d)
                coef = _lin_solve(A, rhs).reshape(B, P, m, d).transpose(0, 2, 1, 3)
            else:
                if all_valid:
                    A = Xt @ Xs
                    A += ridge
                    rhs = (Yt.reshape(B, m * d, R) @ Xs).reshape(B, m, d, P)
                    rhs = rhs.transpose(0, 1, 3, 2)
                    A = np.broadcast_to(A[:, None], (B, m, P, P))
                    A, rhs = mask_normal(A, rhs, cmask)
                else:
                    A, rhs = normal(fvalid, XX, Xt, Yt, cmask)
                coef = _lin_solve(A, rhs)
            h = np.minimum(np.maximum((n_valid + P0 + 1) // 2, P + 1), n_valid)
            if two:
                # A second start from the first-order least-squares fit: the second-order
                # terms dq_i^2 have a non-zero mean, so with 40-50 % outliers that share an
                # offset the second-order LLS bends towards them, while the first-order
                # slope is still a fair guess. Each start gets its concentration step; per
                # group the one with the smaller trimmed sum of squares (the LTS objective).
                # The two starts are stacked as 2 m groups on the same rows.
                c0 = np.zeros_like(coef)
                if shared:
                    c0[..., :P0, :] = _lin_solve(np.ascontiguousarray(A[:, :P0, :P0]),
                                                 rhs[:, :P0]).reshape(
                        B, P0, m, d).transpose(0, 2, 1, 3)
                else:
                    c0[..., :P0, :] = _lin_solve(np.ascontiguousarray(A[..., :P0, :P0]),
                                                 rhs[..., :P0, :])
                coef = np.concatenate([coef, c0], axis=1)
                Y2 = np.concatenate([Yt, Yt], axis=1)
                v2 = np.concatenate([valid, valid], axis=1)
                h2 = np.concatenate([h, h], axis=1)
                cm2 = None if cmask is None else np.concatenate([cmask, cmask], axis=1)
            else:
                Y2, v2, h2, cm2 = Yt, valid, h, cmask
            r = residuals(coef, Xt, Y2)
            if offset_col is not None:
                if all_valid:
                    loc = median(r, None)
                else:
                    loc = masked_median(r, np.broadcast_to(v2[:, :, None, :], r.shape))
                r -= loc[..., None]
            x = _norms_over_d(r, overwrite=True)
            for _ in range(_C_STEPS):
                if all_valid:
                    k = int(h.flat[0]) - 1
                    trim = x <= np.partition(x, k, axis=-1)[..., k : k + 1]
                else:
                    srt = np.sort(np.where(v2, x, np.inf), axis=-1)
                    kth = np.take_along_axis(srt, np.maximum(h2 - 1, 0)[..., None], axis=-1)
                    trim = v2 & (x <= kth)
                coef = solve(trim.astype(np.float64), XX, Xt, Y2, cm2)
                r = residuals(coef, Xt, Y2)
                x = _norms_over_d(r)
            if two:
                # The LTS objective: the sum of the h smallest squared residual norms.
                if all_valid:
                    k = int(h.flat[0]) - 1
                    part = np.partition(x, k, axis=-1)[..., : k + 1]
                    obj = np.einsum("bjr,bjr->bj", part, part)
                else:
                    srt = np.sort(np.where(v2, x, np.inf), axis=-1)
                    ranks = np.arange(R) < h2[..., None]
                    obj = np.where(ranks, np.where(np.isfinite(srt), srt, 0.0) ** 2,
                                   0.0).sum(-1)
                first = obj[:, m:] < obj[:, :m]  # (B, m): the first-order start is better
                coef = np.where(first[..., None, None], coef[:, m:], coef[:, :m])
                x = np.where(first[..., None], x[:, m:], x[:, :m])
                r = np.where(first[..., None, None], r[:, m:], r[:, :m])
                n_iter += 1
            n_iter += 1 + _C_STEPS
            sig = scale(x, vmask, floor)
            sigma_fixed = sig
        else:
            # Initial binary weights (4.20), in the reading asked for, on x0 (||ds_k||).
            x0 = _norms_over_d(Yt)
            med = median(x0, vmask)
            dev = np.abs(x0 - med[..., None])
            sigma_fixed = np.maximum(MAD_CONSISTENCY * np.fmax(median(dev, vmask), 0.0), floor)
            w0 = (dev if init == "median" else x0) <= _INIT_CUTOFF * sigma_fixed[..., None]
            w0 &= valid
            # A start that keeps too few rows is no start: fall back to every usable row.
            w0 = np.where((w0.sum(axis=-1) < P + 1)[..., None], valid, w0)
            coef = solve(w0.astype(np.float64), XX, Xt, Yt)
            n_iter += 1
            x = norms(coef, Xt, Yt)
            sig = scale(x, vmask, floor)
        if whiten and d == 2:
            if init != "lts":
                r = residuals(coef, Xt, Yt)
            W, W_inv = _whitener(r, x, valid, h if init == "lts" else None, all_valid)
            Yt = np.ascontiguousarray(np.matmul(W, Yt))
            coef = np.matmul(coef, W.transpose(0, 1, 3, 2))  # coef W^T
            # The residuals of the transformed problem are W r.
            x = _norms_over_d(np.matmul(W, r), overwrite=True)
            sig = scale(x, vmask, floor)
            if init != "lts":
                sigma_fixed = sig
        else:
            W_inv = None
        labels = x <= cut * sig[..., None]
        if not all_valid:
            labels &= valid
        converged[:] = False

        # --- IRLS; a problem stops when its inlier labels or its coefficients stop changing
        update = sigma_update == "mad"
        tol2 = tol * tol
        se_lim = _SE_TOL * _SE_TOL * d  # summed over the d response coordinates
        if B == 1:
            # One problem (the common single query): no bookkeeping of finished problems, and
            # the batch axis dropped (numpy's per-call overhead is most of the cost here).
            XXT1 = np.ascontiguousarray(XX[0].T)  # (R, P * P) or (R, T)
            Xs1, Xt1, Yt1 = Xt[0].T, Xt[0], Yt[0]  # (R, P), (P, R), (m, d, R)
            Ym = Yt1.reshape(m * d, R)
            valid1 = None if all_valid else valid[0]
            fvalid1 = fvalid[0]
            sw1 = None if update else sigma_fixed[0]
            x1, sig1, labels1, coef1 = x[0], sig[0], labels[0], coef[0]
            for it in range(max_iter - 1):
                w1 = est.weight(x1 / (sig1 if sw1 is None else sw1)[:, None])
                if valid1 is not None:
                    w1 *= fvalid1
                if not est.bounded:
                    w1 = _unit_max(w1)
                A1 = (w1 @ XXT1)
                A1 = (A1 if full is None else A1[:, full]).reshape(m, P, P)
                A1 += ridge
                rhs1 = ((Yt1 * w1[:, None, :]).reshape(m * d, R) @ Xs1).reshape(m, d, P)
                rhs1 = rhs1.transpose(0, 2, 1)
                if cmask is not None:
                    A1, rhs1 = mask_normal(A1, rhs1, cmask[0])
                new1 = _lin_solve(A1, rhs1)  # (m, P, d)
                r1 = new1.transpose(0, 2, 1).reshape(m * d, P) @ Xt1
                np.subtract(Ym, r1, out=r1)
                x1 = _norms_over_d(r1.reshape(m, d, R), overwrite=True)
                sig1 = scale(x1[None], vmask, floor)[0]  # the start's median plan, reused
                new_labels = x1 <= cut * sig1[:, None]
                if valid1 is not None:
                    new_labels &= valid1
                w = w1
                same = bool((new_labels == labels1).all())
                if not same:
                    diff = new1 - coef1
                    flat = new1.ravel()
                    same = bool(diff.ravel() @ diff.ravel() <= tol2 * (flat @ flat))
                    if not same:
                        se2 = (np.matmul(A1, diff) * diff).sum(axis=(-2, -1))
                        same = bool((se2 <= se_lim * (sig1 * sig1)).all())
                coef1, labels1 = new1, new_labels
                if same or it == max_iter - 2:
                    n_iter += it + 1
                    converged[0] = same
                    break
            coef, labels, sig = coef1[None], labels1[None], sig1[None]
            if w is not fvalid:
                w = w[None]
            inliers, sigma = labels, sig
        else:
            out = _Work(coef=coef.copy(), w=np.array(fvalid), labels=labels.copy(),
                        sig=sig.copy())
            # Every array here is compacted whenever problems finish: only what is read.
            work = _Work(idx=np.arange(B), Xt=Xt, XX=XX, Yt=Yt, coef=coef, e=x, sig=sig,
                         floor=floor, labels=labels,
                         dof=np.broadcast_to(np.asarray(dof, float), (B, m)),
                         cm=np.zeros((B, 0), bool) if cmask is None else cmask)
            if not update:
                work.sigma_fixed = sigma_fixed
            if not all_valid:
                work.fvalid, work.valid = fvalid, valid
            for it in range(max_iter - 1):
                sw = work.sig if update else work.sigma_fixed
                w_a = est.weight(work.e / sw[..., None])
                if not all_valid:
                    w_a *= work.fvalid
                if not est.bounded:
                    w_a = _unit_max(w_a)
                A_w, rhs_w = normal(w_a, work.XX, work.Xt, work.Yt,
                                    None if cmask is None else work.cm)
                new = _lin_solve(A_w, rhs_w)
                e = norms(new, work.Xt, work.Yt)
                sig = scale(e, None if all_valid else work.valid, work.floor, work.dof)
                labels = e <= cut * sig[..., None]
                if not all_valid:
                    labels &= work.valid
                diff = new - work.coef
                step = np.einsum("bjpd,bjpd->b", diff, diff)
                size = np.einsum("bjpd,bjpd->b", new, new)
                se2 = (np.matmul(A_w, diff) * diff).sum(axis=(-2, -1))
                done = ((step <= tol2 * size) | (labels == work.labels).all(axis=(1, 2))
                        | (se2 <= se_lim * (sig * sig)).all(axis=1))
                work.coef, work.e, work.sig, work.labels = new, e, sig, labels
                last = it == max_iter - 2
                if last or done.any():
                    fin = np.ones_like(done) if last else done
                    idx = work.idx[fin]
                    out.coef[idx], out.w[idx] = new[fin], w_a[fin]
                    out.labels[idx], out.sig[idx] = labels[fin], sig[fin]
                    n_iter[idx] += it + 1
                    converged[work.idx[done]] = True
                    if last or done.all():
                        break
                    work.keep(~done)
            coef, w, inliers, sigma = out.coef, out.w, out.labels, out.sig
        if refine == "ls":
            enough = inliers.sum(axis=-1) >= P + 1
            w = inliers if enough.all() else np.where(enough[..., None], inliers, w)
        else:
            w = _unit_max(w)
    else:
        inliers = valid

    # --- final solve (LLS, or the efficient step: least squares over the labelled inliers),
    # by the inverse, which also bounds the condition number: cond <= tr(A) tr(A^-1) <= P^2 cond
    w = np.asarray(w, dtype=np.float64)
    A, rhs = normal(w, XX, Xt, Yt, cmask)
    final = not robust or refine == "ls"
    A_inv = _lin_inv(A)
    with np.errstate(invalid="ignore", over="ignore"):
        cond = _trace(A) * _trace(A_inv)
    if final:
        coef = A_inv @ rhs
        r2 = None
        if first_order is not None and choose_order:
            coef, cond, r2 = _choose_order(A, A_inv, rhs, coef, cond, Xt, Yt, w, first_order,
                                           None if cmask is None else cmask[..., -1])
        if robust and relabel:
            # The labels from the residuals of this final fit, with the scale of its inliers:
            # the IRLS estimate they came from is less efficient than this one, and on curved
            # neighbourhoods its residuals put clean far rows beyond the cut.
            if r2 is None or not np.isfinite(coef).all():
                e = norms(np.nan_to_num(coef), Xt, Yt)
                r2 = e * e
            # (otherwise r2 holds the chosen fit's squared residual norms, from its PRESS)
            # The scale of the final fit: its residual variance over the inliers, per
            # coordinate, with the degrees of freedom of the fit taken out.
            n_in = inliers.sum(axis=-1)
            ss = (r2 * inliers).sum(axis=-1)
            with np.errstate(invalid="ignore", divide="ignore"):
                sig_in = np.fmax(np.sqrt(ss / (d * np.maximum(n_in - P_eff, 1))), floor)
            lim = cut * sig_in
            new = r2 <= (lim * lim)[..., None]
            if not all_valid:
                new &= valid
            keep = new.sum(axis=-1) >= P + 1
            if keep.all():
                inliers, sigma, w = new, sig_in, new.astype(np.float64)
            else:
                inliers = np.where(keep[..., None], new, inliers)
                sigma = np.where(keep, sig_in, sigma)
                w = np.where(keep[..., None], new, w > 0).astype(np.float64)
    n_iter += final
    if not robust:
        sigma = scale(norms(coef, Xt, Yt), vmask, floor)

    # --- status per group, then the worst group per problem
    bad_cond = ~(cond < _MAX_COND) | motionless[:, None]
    too_few = (n_valid <= P_eff) | ((w > 0).sum(axis=-1) <= P_eff)
    failed = bad_cond | too_few
    if failed.any():
        coef[failed] = np.nan
    if W_inv is not None:
        coef = np.matmul(coef, W_inv.transpose(0, 1, 3, 2))  # coef' W^-T
    with np.errstate(over="ignore"):
        coef = coef / colscale[:, None, :, None]
    # A Jacobian beyond the float range (dq near the smallest normal numbers) is undetermined,
    # and so is one that the arithmetic left non-finite: never report garbage as "ok".
    overflow = (
        np.zeros_like(failed)
        if np.isfinite(coef).all()
        else ~np.isfinite(coef).all(axis=(-2, -1)) & ~failed
    )
    if overflow.any():
        bad_cond |= overflow
        failed |= overflow
        coef[failed] = np.nan
    if failed.any():
        code = np.where(too_few, 2, np.where(bad_cond, 3, 0))
        code = np.maximum(code, (~converged)[:, None]).max(axis=1, initial=0)
    else:
        code = (~converged).astype(np.intp)
    return FitSolution(coef, w, inliers, sigma, n_iter, _STATUS_ARRAY[code])


def _whitener(
    r: NDArray[np.float64], x: NDArray[np.float64], valid: NDArray[np.bool_],
    h: NDArray[np.int64] | None, all_valid: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per group, a whitening transform ``W`` (B, m, d, d) with ``det W = 1`` of residuals
    r (B, m, d, R) and its inverse, from the covariance of the rows with the ``h`` smallest
    norms ``x`` (B, m, R) (half the valid rows when ``h`` is None); the shape of the residual
    cloud only, not its size. Ill-determined covariances (fewer rows than ``3 d``, singular)
    get the identity. ``all_valid``: every row of every group is valid (a partition then
    finds the h-th norm)."""
    B, m, d, R = r.shape
    if h is None:
        h = np.maximum(valid.sum(axis=-1) // 2, 1)
    if all_valid and R and h.size and (h == h.flat[0]).all():
        k = max(int(h.flat[0]) - 1, 0)
        use = (x <= np.partition(x, k, axis=-1)[..., k : k + 1]).astype(np.float64)
    else:
        xv = np.where(valid, x, np.inf)
        kth = np.take_along_axis(np.sort(xv, axis=-1), np.maximum(h - 1, 0)[..., None],
                                 axis=-1)
        use = (valid & (xv <= kth)).astype(np.float64)  # (B, m, R)
    n = use.sum(axis=-1)
    rw = r * use[:, :, None, :]
    C = np.matmul(rw, r.transpose(0, 1, 3, 2))  # n times the covariance: its shape is the same
    tr = _trace(C) * (1.0 / d)
    C += (1e-6 * tr)[..., None, None] * _eye(d)
    good = (n >= 3 * d) & np.isfinite(C).all(axis=(-2, -1)) & (tr > 0)
    if not good.all():
        C = np.where(good[..., None, None], C, _eye(d))
    if d == 2:
        # Closed form: C' = C / sqrt(det C) has determinant 1, its square root S is
        # (C' + I) / sqrt(tr C' + 2), and S^-1 is the adjugate of S, (tr S) I - S (det S = 1).
        det = C[..., 0, 0] * C[..., 1, 1] - C[..., 0, 1] * C[..., 1, 0]
        C /= np.sqrt(np.maximum(det, 1e-300))[..., None, None]
        k = 1.0 / np.sqrt(_trace(C) + 2.0)
        C += _eye(2)
        C *= k[..., None, None]
        W_inv = C
        W = _trace(W_inv)[..., None, None] * _eye(2) - W_inv
        return W, W_inv
    vals, vecs = np.linalg.eigh(C)
    vals = np.maximum(vals, 1e-300)
    g = np.exp(np.log(vals).mean(axis=-1))  # det C ^ (1/d)
    s = np.sqrt(vals / g[..., None])  # (B, m, d), product 1
    W = np.einsum("bjei,bji,bjfi->bjef", vecs, 1.0 / s, vecs)
    W_inv = np.einsum("bjei,bji,bjfi->bjef", vecs, s, vecs)
    return W, W_inv


def _press(
    A_inv: NDArray[np.float64], coef: NDArray[np.float64], Xt: NDArray[np.float64],
    Yt: NDArray[np.float64], w: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Leave-one-out squared prediction error (PRESS) of a weighted least-squares fit, per
    group: ``sum_r w_r ||res_r||^2 / (1 - h_r)^2`` with the leverages ``h_r = w_r x_r^T A^-1
    x_r``; shapes as in :func:`irls_fit` (A_inv (B, m, P, P), coef (B, m, P, d), Xt (B, P, R)).
    Also the squared residual norms ``||res_r||^2`` (B, m, R).
    """
    B, m, P, d = coef.shape
    R = Xt.shape[-1]
    res = (coef.transpose(0, 1, 3, 2).reshape(B, m * d, P) @ Xt).reshape(B, m, d, R)
    np.subtract(Yt, res, out=res)
    res *= res
    r2 = res[..., 0, :] + res[..., 1, :] if d == 2 else res.sum(axis=-2)
    h = np.einsum("bjpr,bpr->bjr", np.matmul(A_inv, Xt[:, None]), Xt)
    h *= w
    one = np.maximum(1.0 - h, 1e-3)
    one *= one
    return np.einsum("bjr,bjr->bj", w, r2 / one), r2


def _choose_order(
    A: NDArray[np.float64], A_inv: NDArray[np.float64], rhs: NDArray[np.float64],
    coef: NDArray[np.float64], cond: NDArray[np.float64], Xt: NDArray[np.float64],
    Yt: NDArray[np.float64], w: NDArray[np.float64], p0: int,
    curved: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per group, the first-order fit (columns ``0:p0``) or the second-order one, whichever
    has the smaller leave-one-out error; the coefficients (B, m, P, d), zero curvature terms for
    a first-order choice, the condition bound of the chosen normal matrix and the chosen fit's
    squared residual norms (B, m, R)."""
    A0 = np.ascontiguousarray(A[..., :p0, :p0])
    A0_inv = _lin_inv(A0)
    coef0 = A0_inv @ rhs[..., :p0, :]
    Xt0 = Xt[:, :p0]
    with np.errstate(invalid="ignore", over="ignore"):
        cond0 = _trace(A0) * _trace(A0_inv)
        press0, r2_0 = _press(A0_inv, coef0, Xt0, Yt, w)
        press1, r2_1 = _press(A_inv, coef, Xt, Yt, w)
        first = press0 <= press1
    # A second-order fit that is rank deficient (few rows, degenerate spread) is no choice.
    if not ((cond < _MAX_COND).all() and np.isfinite(coef).all()):
        first |= ~(cond < _MAX_COND) | ~np.isfinite(coef).all(axis=(-2, -1))
    if curved is not None:
        first |= ~curved
    out = np.where(first[..., None, None], 0.0, coef)
    out[..., :p0, :] = np.where(first[..., None, None], coef0, coef[..., :p0, :])
    return out, np.where(first, cond0, cond), np.where(first[..., None], r2_0, r2_1)


@functools.lru_cache(maxsize=64)
def _triangle(P: int) -> tuple[tuple[NDArray[np.intp], NDArray[np.intp]], NDArray[np.intp]]:
    """Upper-triangle indices of a P x P matrix, and for each of its P * P entries the position
    of its value among them."""
    iu = np.triu_indices(P)
    pos = np.empty((P, P), dtype=np.intp)
    pos[iu] = pos[iu[::-1]] = np.arange(len(iu[0]))
    for a in (*iu, pos):
        a.flags.writeable = False
    return iu, pos.ravel()


@functools.lru_cache(maxsize=64)
def _eye(P: int) -> NDArray[np.float64]:
    eye = np.eye(P)
    eye.flags.writeable = False
    return eye


@functools.lru_cache(maxsize=64)
def _ridge(P: int, R: int) -> NDArray[np.float64]:
    eye = _RIDGE * max(R, 1) * np.eye(P)
    eye.flags.writeable = False
    return eye


def fit_settings(
    estimator: str | MEstimator,
    max_iter: int = 20,
    tol: float = 1e-6,
    sigma_update: str = "mad",
    init: str = "lts",
    refine: str = "ls",
) -> tuple[MEstimator, dict[str, Any]]:
    """Check the fit settings; the estimator and the keyword arguments of :func:`irls_fit`."""
    est = get_estimator(estimator)
    try:  # the same few settings on every query: checked once
        return est, dict(_checked_settings(max_iter, tol, sigma_update, init, refine))
    except TypeError:  # an unhashable setting (or a wrong type, raised again below)
        return est, _check_settings(max_iter, tol, sigma_update, init, refine)


def _check_settings(
    max_iter: int, tol: float, sigma_update: str, init: str, refine: str
) -> dict[str, Any]:
    check_positive(max_iter, "max_iter", integer=True)
    check_positive(tol, "tol", allow_zero=True)
    check_choice(sigma_update, "sigma_update", SIGMA_UPDATES)
    check_choice(init, "init", INITS)
    check_choice(refine, "refine", REFINES)
    return dict(
        max_iter=int(max_iter), tol=float(tol), sigma_update=sigma_update, init=init,
        refine=refine,
    )


_checked_settings = functools.lru_cache(maxsize=256, typed=True)(_check_settings)


def resolve_model(model: str, est: MEstimator) -> str:
    """The model actually fitted: ``"auto"`` is first order for least squares (LLS, the
    baseline, is the local *linear* fit by definition)."""
    check_choice(model, "model", MODELS)
    if model == "auto" and not est.robust:
        return "linear"
    return model


def curvature_columns(dq: NDArray[np.float64]) -> NDArray[np.float64]:
    """The second-order regressors ``dq_i dq_j`` (i <= j) of joint differences (..., R, N):
    (..., R, N (N + 1) / 2)."""
    iu = _triangle(dq.shape[-1])[0]
    return dq[..., iu[0]] * dq[..., iu[1]]


def curvature_rows_ok(valid: NDArray[np.bool_], p_full: int) -> NDArray[np.bool_]:
    """Per group (valid (B, m, R)), whether the second-order model has enough rows: at least
    ``_ROWS_PER_UNKNOWN * p_full`` usable ones. (B, m)."""
    return np.asarray(valid.sum(axis=-1) >= _ROWS_PER_UNKNOWN * p_full)


def group_features(
    Y: NDArray[np.float64], pointwise: bool, name: str
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Split features (..., R, M) into groups (..., m, d, R), rows innermost (a new C-contiguous
    array), and their valid-row mask (..., m, R).

    Point-wise, a group is one image point (d = 2); otherwise the whole vector (m = 1, d = M),
    and a row with any NaN is left out. Invalid entries are set to 0 (their weight is 0).
    """
    M = Y.shape[-1]
    if M == 0:
        raise InputError(
            f"{name} must have at least one feature column (M >= 1), got 0 columns: a Jacobian "
            "with no rows has nothing to estimate"
        )
    if pointwise:
        if M % 2:
            raise InputError(
                f"{name} must have an even number of columns (u, v per point) when "
                f"pointwise=True, got {M}"
            )
        G = Y.reshape(Y.shape[:-1] + (M // 2, 2))
    else:
        G = Y[..., None, :]
    n = G.ndim
    Gt = np.ascontiguousarray(G.transpose(*range(n - 3), n - 2, n - 1, n - 3))  # (..., m, d, R)
    if np.may_share_memory(Gt, Y):
        Gt = Gt.copy()  # never a view of the input
    nan = np.isnan(Gt)
    if not nan.any():
        return Gt, np.ones(Gt.shape[:-2] + Gt.shape[-1:], dtype=bool)
    # (an or of the two coordinates costs a fraction of a reduction over them)
    lost = nan[..., 0, :] | nan[..., 1, :] if pointwise else nan.any(axis=-2)
    np.copyto(Gt, 0.0, where=lost[..., None, :])
    valid: NDArray[np.bool_] = ~lost
    return Gt, valid


def robust_jacobian(
    dq: ArrayLike,
    ds: ArrayLike,
    estimator: str | MEstimator = "gm",
    pointwise: bool = False,
    max_iter: int = 20,
    tol: float = 1e-6,
    *,
    sigma_update: str = "mad",
    init: str = "lts",
    refine: str = "ls",
    model: str = "auto",
) -> JacobianFit:
    """Robust visual-motor Jacobian from neighbour differences (Algorithm 3, JACOBIANESTIRLS).

    Parameters
    ----------
    dq : array_like, shape (K, N)
        Joint differences ``q_c - q_k`` of the K neighbours, radians.
    ds : array_like, shape (K, M)
        Feature differences ``s_c - s_k``, pixels; NaN marks an untracked point (left out of
        that point's fit point-wise, the whole row otherwise).
    estimator : str or MEstimator
        ``"gm"`` (default), ``"bw"``, ``"huber"``, ``"cauchy"``, ``"l1"``, or ``"ls"`` for the
        local least-squares (LLS) baseline.
    pointwise : bool
        Fit a 2 x N Jacobian per image point (4.22)-(4.23), labelling each point separately.
    max_iter : int
        Maximum weighted least-squares solves from the start on (the start's own solve, then
        the IRLS iterations), as the source counts them.
    tol : float
        IRLS stops when the inlier labels stop changing, when
        ``||C_t - C_{t-1}||_F <= tol ||C_t||_F`` for the coefficients ``C`` (``J`` on
        equilibrated columns), or when the last step moved every point's coefficients by less
        than half their standard error; ``status`` is ``"max_iter"`` if none happened.
    sigma_update : {"mad", "fixed"}
        Re-estimate the scale from the residuals every iteration (default), or keep the scale
        of the start (for ``init="raw"``/``"median"``, the MAD of ``||ds_k||``: the source).
    init : {"lts", "raw", "median"}
        The start. ``"lts"`` (default): least squares, then one least-trimmed-squares step on
        the half of the rows with the smallest residuals (high breakdown). ``"raw"`` /
        ``"median"``: the initial binary weights (4.20), ``x_k <= 2.5 sigma_MAD`` or
        ``|x_k - median x| <= 2.5 sigma_MAD``, with ``x_k = ||ds_k||``.
    refine : {"ls", "none"}
        Finish with least squares over the labelled inliers (default, efficient), or return
        the IRLS estimate.
    model : {"auto", "linear", "quadratic"}
        The neighbourhood model. ``"auto"`` (default): ``ds_k ~ J dq_k`` plus the
        second-order terms ``dq_i dq_j``, so that the robust weights are computed on
        residuals that carry the curvature of the map (far neighbours of a curved
        neighbourhood are not outliers); the final least-squares step keeps, per group, the
        first- or second-order fit with the smaller leave-one-out error. Used where every
        group has at least 5 rows per unknown, else the first-order model; least squares
        (``estimator="ls"``) is always first order (LLS). ``"linear"``: the source's
        first-order model. ``"quadratic"``: second order always.

    Returns
    -------
    JacobianFit
        ``J`` (M, N), the weights and inlier labels, the scale, the status and the time.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> J = rng.normal(size=(8, 4)); dq = rng.normal(size=(50, 4))
    >>> fit = robust_jacobian(dq, dq @ J.T)
    >>> fit.status, bool(np.allclose(fit.J, J))
    ('ok', True)
    """
    t0 = time.perf_counter()
    dq = as_array(dq, "dq", shape=(None, None))
    ds = as_array(ds, "ds", shape=(dq.shape[0], None), allow_nan=True)
    est, settings = fit_settings(estimator, max_iter, tol, sigma_update, init, refine)
    model = resolve_model(model, est)
    K, N = dq.shape
    Yt, valid = group_features(ds[None], pointwise, "ds")
    X = dq[None]
    extra: dict[str, Any] = {"whiten": model != "linear"}
    if model != "linear":
        with np.errstate(over="ignore", invalid="ignore"):
            Xc = np.concatenate([dq, curvature_columns(dq)], axis=-1)[None]
        curved = (np.ones(valid.shape[:2], dtype=bool) if model == "quadratic"
                  else curvature_rows_ok(valid, Xc.shape[-1]))
        if np.isfinite(Xc).all() and curved.any():
            X = Xc
            extra.update(first_order=N, choose_order=model == "auto", curved=curved)
    sol = irls_fit(X, Yt, valid, est, **settings, **extra)
    J = coef_to_jacobian(sol.coef, N)[0]
    weights, inliers = sol.weights[0].T, sol.inliers[0].T
    sigma: float | NDArray[np.float64] = sol.sigma[0]
    if not pointwise:
        weights, inliers, sigma = weights[:, 0], inliers[:, 0], float(sol.sigma[0, 0])
    return JacobianFit(
        J=J, weights=weights, inliers=inliers, sigma=sigma, n_iter=int(sol.n_iter[0]),
        status=str(sol.status[0]), solve_time=time.perf_counter() - t0,
    )


def coef_to_jacobian(coef: NDArray[np.float64], n_joints: int) -> NDArray[np.float64]:
    """Stack per-group coefficients (B, m, P, d) into Jacobians (B, m * d, n_joints)."""
    B, m, _, d = coef.shape
    return np.ascontiguousarray(
        coef[:, :, :n_joints, :].transpose(0, 1, 3, 2).reshape(B, m * d, n_joints)
    )


def broyden_update(
    J: ArrayLike, dq: ArrayLike, ds: ArrayLike, alpha: float = 1.0
) -> NDArray[np.float64]:
    """Broyden's rank-one secant update (2.17), ``J + alpha (ds - J dq) dq^T / (dq^T dq)``.

    Parameters
    ----------
    J : array_like, shape (M, N)
        Current estimate.
    dq : array_like, shape (N,)
        Joint change of the last step, radians.
    ds : array_like, shape (M,)
        Feature change observed over that step, pixels.
    alpha : float
        Step, ``0 < alpha <= 1``.

    Returns
    -------
    ndarray, shape (M, N)
        The updated estimate; ``J`` unchanged (a copy) when ``dq`` is zero.

    Examples
    --------
    >>> broyden_update(np.zeros((2, 2)), [1.0, 0.0], [3.0, 4.0])
    array([[3., 0.],
           [4., 0.]])
    """
    J = as_array(J, "J", shape=(None, None), copy=True)
    M, N = J.shape
    dq = as_array(dq, "dq", shape=(N,))
    ds = as_array(ds, "ds", shape=(M,))
    check_positive(alpha, "alpha")
    if alpha > 1:
        raise InputError(f"alpha must be in (0, 1], got {alpha!r}")
    nn = float(dq @ dq)
    if nn == 0.0:
        return J
    return J + alpha * np.outer(ds - J @ dq, dq) / nn


def orthogonal_jacobian(ds: ArrayLike, delta: float | ArrayLike) -> NDArray[np.float64]:
    """Reference Jacobian from one exploratory motion per joint (2.14)-(2.15).

    Parameters
    ----------
    ds : array_like, shape (N, M)
        Row ``j``: the feature change, pixels, for a motion of joint ``j`` alone by ``delta[j]``.
    delta : float or array_like, shape (N,)
        The motions, radians, non-zero.

    Returns
    -------
    ndarray, shape (M, N)
        ``J_R = [ds^(1) / delta_1, ..., ds^(N) / delta_N]``.

    Examples
    --------
    >>> orthogonal_jacobian([[1.0, 2.0], [3.0, 4.0]], 0.5)
    array([[2., 6.],
           [4., 8.]])
    """
    ds = as_array(ds, "ds", shape=(None, None), allow_nan=True)
    N = ds.shape[0]
    delta = as_array(delta, "delta")
    if delta.ndim == 0:
        delta = np.full(N, float(delta))
    if delta.shape != (N,):
        raise InputError(f"delta must be a scalar or have shape ({N},), got shape {delta.shape}")
    if np.any(delta == 0):
        raise InputError(f"delta must be non-zero for every joint, got {delta.tolist()}")
    return np.ascontiguousarray((ds / delta[:, None]).T)


def jacobian_error(J_ref: ArrayLike, J: ArrayLike) -> float:
    """Jacobian error (2.16), ``nu = ||J_ref - J||_F``.

    Parameters
    ----------
    J_ref : array_like, shape (M, N)
        Reference (orthogonal motions, or the simulator's true Jacobian).
    J : array_like, shape (M, N)
        Estimate; NaN entries give NaN.

    Examples
    --------
    >>> jacobian_error(np.eye(2), np.zeros((2, 2)))
    1.4142135623730951
    """
    J_ref = as_array(J_ref, "J_ref", shape=(None, None), allow_nan=True)
    J = as_array(J, "J", shape=J_ref.shape, allow_nan=True)
    return float(np.sqrt(np.sum((J_ref - J) ** 2)))
