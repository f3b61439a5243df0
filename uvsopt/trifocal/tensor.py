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
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_rng, check_positive
from uvsopt.errors import InputError
from uvsopt.trifocal.geometry import (
    MIN_TRIPLETS,
    SAMPLE_SIZE,
    CameraPair,
    Epipoles,
    cameras_from_tensor,
    canonical_transform,
    canonicalize,
    check_triplets,
    epipoles,
    tensor_from_cameras,
    tensor_to_vector,
    transfer_point,
    transfer_sq_errors,
    unit_norm,
    vector_to_tensor,
)
from uvsopt.trifocal.gold_standard import gold_standard
from uvsopt.trifocal.linear_fit import CandidateFit, algebraic_fit, denormalize, normalize_triplets
from uvsopt.trifocal.six_point import six_point_batch, six_point_tensors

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



def _ransac(
    ys: Array,
    scales: Array,
    threshold: float,
    max_trials: int,
    confidence: float,
    rng: np.random.Generator,
) -> tuple[CandidateFit | None, NDArray[np.bool_], int]:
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
        sol = six_point_batch(ys[:, idx])
        if len(sol.sample) == 0:
            continue
        if m > 2 * _PRESCORE:
            # Rank the batch's solutions on a few triplets and score only the leaders fully.
            sub = rng.choice(m, _PRESCORE, replace=False)
            pre = transfer_sq_errors(sol.T, sol.e2, sol.e3, ys[:, sub], scales)
            lead = np.argsort(np.minimum(pre, thr2).sum(axis=-1))[:_LEADERS]
        else:
            lead = np.arange(len(sol.sample))
        err = transfer_sq_errors(sol.T[lead], sol.e2[lead], sol.e3[lead], ys, scales)
        costs = np.minimum(err, thr2).sum(axis=-1)
        k = int(np.argmin(costs))
        if costs[k] >= best_sample_cost:
            continue
        best_sample_cost = float(costs[k])
        j = lead[k]
        fit, cost, inl = _polish(CandidateFit(sol.T[j], sol.e2[j], sol.e3[j]), err[k], ys, scales,
                                 thr2)
        if cost < best_cost:
            best, best_cost, best_inl = fit, cost, inl
            needed = _trials_needed(best_inl.mean(), confidence, max_trials)
    if best is None or best_inl.sum() < MIN_TRIPLETS:
        return None, np.zeros(m, bool), trials
    return best, best_inl, trials



def _polish(
    fit: CandidateFit, err: Array, ys: Array, scales: Array, thr2: float
) -> tuple[CandidateFit, float, NDArray[np.bool_]]:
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
            refit = algebraic_fit(ys[:, members])
            if refit is None:
                break
            err = transfer_sq_errors(refit.T, refit.e2, refit.e3, ys, scales)
            cost = float(np.minimum(err, thr2).sum())
            if cost < best[1]:
                best, improved = (refit, cost, err < thr2), True
        if not improved:
            break
        err = transfer_sq_errors(best[0].T, best[0].e2, best[0].e3, ys, scales)
    return best



_PRESCORE = 20


_PRESCORE = 20
_LEADERS = 4


_LEADERS = 4
_POLISH_FACTORS = (3.0, 2.0, 1.5, 1.0)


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
    xs = check_triplets(x1, x2, x3, allow_nan=True)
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
    norm = normalize_triplets([x[usable] for x in xs])
    if norm is None:
        return result("degenerate")
    ys, Ns, scales = norm
    if gen is not None:  # RANSAC
        fit, used, trials = _ransac(ys, scales, threshold, max_trials, confidence, gen)
        if fit is None:
            return result("ransac_failed", trials=trials)
    else:
        fit, used, trials = algebraic_fit(ys), np.ones(ys.shape[1], bool), 0
        if fit is None:
            return result("degenerate")
    if refine:
        for _ in range(2 if ransac else 1):
            fit = gold_standard(fit, ys[:, used], scales)
            if not ransac:
                break
            now = transfer_sq_errors(fit.T, fit.e2, fit.e3, ys, scales) < threshold**2
            if np.array_equal(now, used) or now.sum() < MIN_TRIPLETS:
                break
            used = now
    inliers[usable] = used
    err = np.nan
    if residual:
        sq = transfer_sq_errors(fit.T, fit.e2, fit.e3, ys[:, used], scales)
        err = float(np.median(np.sqrt(sq)))
    return result("ok", unit_norm(denormalize(fit.T, Ns)), err, trials)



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
