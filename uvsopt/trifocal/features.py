"""Trifocal tensor features for servoing: the tensor of (start, current, goal) as a vector.

The start and goal images are fixed, so the features are a function of the current view
only, provided every frame is treated alike:

- the image points are normalised by similarities fixed once from the start and goal images
  (:func:`fixed_normalization`), not re-fitted per frame, so tau varies smoothly;
- the scale is fixed by unit Frobenius norm;
- the sign is fixed by cheirality, not by a reference element. Write the estimate as
  T = lambda T_true, with T_true the tensor of the cameras scaled to give the points positive
  depths w1, w2, w3, and let e3 = s b4 / |b4| be the unit epipole of the start camera in the
  goal view (b4 the true one, s = ±1 its orientation). For true triplets

      g = sum_k x2_kᵀ (sum_i x1_k^i T_i) [x3_k]x² e3
        = -lambda s sum_k (w2_k / w1_k) |x2_k|² |x3_k × b4|² / |b4|,

  a sum of terms of one sign. The epipole depends on the start and goal views only, so
  orienting it the same way in every frame (along ``e3_ref``) and making g negative fixes the
  sign of lambda consistently, with every triplet pulling the same way. Any fixed element or
  fixed reference vector, in contrast, crosses zero on long motions (170° about the optical
  axis, T5, turns the tensor to nearly minus its start value);
- with 8 or more points the start-goal projective structure is fixed too, and each frame only
  resects the current camera (see :func:`tensor_features`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_choice, check_positive
from uvsopt.errors import InputError, InputTypeError
from uvsopt.projective import resect
from uvsopt.trifocal.geometry import (
    CANONICAL_CAMERA,
    MIN_TRIPLETS,
    SAMPLE_SIZE,
    as_vector,
    gauss_newton_step,
    homogeneous,
    positive_sign,
    skew,
    tensor_canonical,
    triangulate,
)
from uvsopt.trifocal.gold_standard import gold_standard
from uvsopt.trifocal.linear_fit import CandidateFit, algebraic_fit
from uvsopt.trifocal.six_point import six_point_batch

__all__ = ["TensorNormalization", "fixed_normalization", "nonzero_mask", "tensor_features"]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TensorNormalization:
    """Image normalisations fixed for a whole servo task (see :func:`fixed_normalization`).

    Attributes
    ----------
    T1, T2, T3 : ndarray, shape (3, 3)
        Similarities applied to homogeneous pixels of the start, current and goal views.
    e3_ref : ndarray, shape (3,), or None
        A fixed direction near the epipole of the start camera in the (normalised) goal view;
        each frame's epipole is oriented to point along it before the sign of the features is
        fixed. None: each frame orients its epipole by its largest-magnitude entry, which is
        just as consistent unless two entries of the epipole have nearly equal magnitude.
    P3 : ndarray, shape (3, 4), or None
        The start-goal projective structure, part 1: the goal camera in normalised
        coordinates, in the frame where the start camera is [I | 0].
    X : ndarray, shape (n, 4), or None
        Part 2: the n points in that frame (NaN rows for points missing from either image).
        With the structure, each frame needs only its current camera, resected from the
        current points (see :func:`tensor_features`).
    """

    T1: Array
    T2: Array
    T3: Array
    e3_ref: Array | None = None
    P3: Array | None = None
    X: Array | None = None

    def __post_init__(self) -> None:
        for name in ("T1", "T2", "T3"):
            T = as_array(getattr(self, name), name, shape=(3, 3), copy=True)
            if abs(np.linalg.det(T)) <= 1e-12 * np.linalg.norm(T) ** 3:
                raise InputError(f"{name} must be invertible, got {T.tolist()}")
            object.__setattr__(self, name, T)
        if self.e3_ref is not None:
            e = as_array(self.e3_ref, "e3_ref", shape=(3,), copy=True)
            if not np.linalg.norm(e) > 0:
                raise InputError("e3_ref must be a non-zero 3-vector or None")
            object.__setattr__(self, "e3_ref", e / np.linalg.norm(e))
        if (self.P3 is None) != (self.X is None):
            raise InputError("P3 and X must be given together (the structure) or both be None")
        if self.P3 is not None:
            object.__setattr__(self, "P3", as_array(self.P3, "P3", shape=(3, 4), copy=True))
            X = as_array(self.X, "X", shape=(None, 4), allow_nan=True, copy=True)
            object.__setattr__(self, "X", X)


def fixed_normalization(x_start: Any, x_goal: Any) -> TensorNormalization:
    """The normalisation for a servo task, from its start and goal images.

    Hartley's isotropic similarity (centroid to the origin, mean distance sqrt(2)) of the start
    points for view 1, of the goal points for view 3, and of both together for the current
    view, which travels from the one to the other. With 8 or more points seen in both images
    the start-goal fundamental matrix (normalised 8-point algorithm) gives the epipole
    ``e3_ref`` and the projective structure (``P3``, ``X``: P3 = [[e3]x F | e3], the points
    triangulated and polished by Gauss-Newton); otherwise these are None. Noise in the start
    and goal images is thereby frozen into the structure, the same in every frame.

    Parameters
    ----------
    x_start, x_goal : array_like, shape (n, 2)
        Pixels of the same n points in the start and goal images; NaN rows are ignored.

    Returns
    -------
    TensorNormalization
    """
    xs = as_array(x_start, "x_start", shape=(None, 2), allow_nan=True)
    xg = as_array(x_goal, "x_goal", shape=(len(xs), 2), allow_nan=True)
    both = np.isfinite(xs).all(axis=1) & np.isfinite(xg).all(axis=1)
    if both.sum() < SAMPLE_SIZE:
        raise InputError(
            f"x_start and x_goal must share at least {SAMPLE_SIZE} points without NaN, "
            f"got {int(both.sum())}"
        )
    n = len(xs)
    xs, xg = xs[both], xg[both]
    T1 = _isotropic(xs, "x_start")
    T3 = _isotropic(xg, "x_goal")
    T2 = _isotropic(np.vstack([xs, xg]), "x_start and x_goal")
    if len(xs) < 8:
        return TensorNormalization(T1, T2, T3)
    y1, y3 = homogeneous(xs) @ T1.T, homogeneous(xg) @ T3.T
    F = _fundamental_8point(y1, y3)
    if F is None:
        return TensorNormalization(T1, T2, T3)
    U, _, _ = np.linalg.svd(F)
    e3 = positive_sign(U[:, 2])
    P3 = np.column_stack([skew(e3) @ F, e3])
    P = np.stack([CANONICAL_CAMERA, P3 / np.linalg.norm(P3)])
    ys = np.stack([y1, y3])
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        X_both = triangulate(P, ys)
        for _ in range(2):
            X_both = gauss_newton_step(P, X_both, ys, np.ones(2))
    X = np.full((n, 4), np.nan)
    X[both] = X_both
    return TensorNormalization(T1, T2, T3, e3, P3, X)


def _isotropic(x: Array, name: str) -> Array:
    c = x.mean(axis=0)
    d = np.linalg.norm(x - c, axis=1).mean()
    if not d > 0:
        raise InputError(f"{name} must not be all the same point, got {x[0].tolist()}")
    s = np.sqrt(2.0) / d
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def _fundamental_8point(y1: Array, y3: Array) -> Array | None:
    """F with y3ᵀ F y1 = 0 (normalised 8-point algorithm, rank 2 enforced); None if not unique."""
    A = (y3[:, :, None] * y1[:, None, :]).reshape(len(y1), 9)
    _, s, Vt = np.linalg.svd(A)
    if s[7] <= 1e-9 * s[0]:  # a null space of more than one dimension: a coplanar scene
        return None
    U, sF, VtF = np.linalg.svd(Vt[-1].reshape(3, 3))
    return (U[:, :2] * sF[:2]) @ VtF[:2]


def tensor_features(
    x_start: Any,
    x_current: Any,
    x_goal: Any,
    norm: TensorNormalization,
    *,
    mask: Any = None,
    reference: Any = None,
    refine: bool = False,
    method: str = "auto",
) -> Array:
    """The tensor features tau of one frame: unit norm, sign by cheirality, then ``mask``.

    tau is the tensor of (start, current, goal) for the points normalised by ``norm``, in
    that normalised frame, in the order tau_1..tau_27 of docs/method.md §6. Two ways to get it:

    - ``"resection"`` (needs the structure ``norm.P3, norm.X``, i.e. 8 or more points): the
      start and goal views are fixed, so is their projective reconstruction; each frame
      resects only the current camera P2 from the current points (linear, 6 or more points)
      and forms T from ([I | 0], P2, P3). Defined at the start view too, and with 0.5 px noise
      on 8 points about five times less jitter than re-estimating the whole tensor.
    - ``"estimate"``: the whole tensor from the frame's triplets (normalised linear algorithm
      with the constraints enforced, 7 or more points; the six-point solver for exactly 6).
      Undefined where the current camera is at the start camera's centre (the triplets then
      leave a 3-dimensional family of tensors) and ill-conditioned near it.

    ``"auto"`` resects when ``norm`` has the structure. On exact data both give the same tau.

    Parameters
    ----------
    x_start, x_current, x_goal : array_like, shape (n, 2)
        Pixels of the same n points in the three views. A point with NaN in any view (not
        tracked) is left out.
    norm : TensorNormalization
        From :func:`fixed_normalization`, the same for every frame of a task.
    mask : array_like of bool, shape (27,), optional
        Elements to keep (see :func:`nonzero_mask`).
    reference : array_like, shape (n_features,), optional
        Features of a nearby frame (e.g. the previous one). Six points can admit three
        tensors (``"estimate"``); the one closest to ``reference`` is returned.
    refine : bool
        Minimise the reprojection error: of the current camera (``"resection"``, cheap), or
        the Gold Standard estimate of the whole tensor (``"estimate"`` with 7 or more points,
        see :func:`uvsopt.trifocal.estimate_tensor_full`; a few milliseconds).
    method : {"auto", "resection", "estimate"}

    Returns
    -------
    tau : ndarray, shape (n_features,)
        ``n_features = mask.sum()`` or 27. All NaN when the frame determines no tensor: too
        few usable points (6), a degenerate configuration, or several six-point solutions and
        no ``reference``.
    """
    if not isinstance(norm, TensorNormalization):
        raise InputTypeError(
            f"norm must be a TensorNormalization (from fixed_normalization), "
            f"got {type(norm).__name__}"
        )
    x1 = as_array(x_start, "x_start", shape=(None, 2), allow_nan=True)
    n = len(x1)
    x2 = as_array(x_current, "x_current", shape=(n, 2), allow_nan=True)
    x3 = as_array(x_goal, "x_goal", shape=(n, 2), allow_nan=True)
    keep = _check_mask(mask)
    n_features = int(keep.sum())
    if reference is not None:
        reference = as_array(reference, "reference", shape=(n_features,))
    check_choice(method, "method", ("auto", "resection", "estimate"))
    P3, X = norm.P3, norm.X
    if method == "resection" and (P3 is None or X is None):
        raise InputError(
            "method='resection' needs the start-goal structure in norm (fixed_normalization "
            "builds it from 8 or more points seen in both images)"
        )
    if method == "estimate":
        P3 = X = None
    if X is not None and len(X) != n:
        raise InputError(f"x_start must have the {len(X)} points of norm's structure, got {n}")
    usable = np.isfinite(x1).all(1) & np.isfinite(x2).all(1) & np.isfinite(x3).all(1)
    if X is not None:
        usable &= np.isfinite(X).all(axis=1)
    ys = np.stack(
        [
            homogeneous(x[usable]) @ T.T
            for x, T in ((x1, norm.T1), (x2, norm.T2), (x3, norm.T3))
        ]
    )
    if P3 is not None and X is not None:
        fit = _resected(P3, X[usable], ys[1], refine)
        fits = [] if fit is None else [fit]
    else:
        fits = _candidates(ys)
        if refine and ys.shape[1] >= MIN_TRIPLETS and fits:
            similarities = (norm.T1, norm.T2, norm.T3)
            scales = np.sqrt(np.abs([np.linalg.det(T[:2, :2]) for T in similarities]))
            fits = [gold_standard(fits[0], ys, scales)]
    taus = [_oriented(fit, ys, norm.e3_ref)[keep] for fit in fits]
    if not taus:
        logger.debug("tensor_features: no tensor from %d usable points", int(usable.sum()))
        return np.full(n_features, np.nan)
    if len(taus) == 1:
        return taus[0]
    if reference is None:
        logger.debug("tensor_features: %d six-point solutions and no reference", len(taus))
        return np.full(n_features, np.nan)
    return min(taus, key=lambda tau: float(np.sum((tau - reference) ** 2)))


def _resected(P3: Array, X: Array, y2: Array, refine: bool) -> CandidateFit | None:
    """The tensor of ([I | 0], P2, P3) with P2 resected from X ↔ y2 (DLT, 6 or more points)."""
    if len(X) < SAMPLE_SIZE:
        return None
    # Columns of X scaled to unit RMS: the projective frame can leave rho far from 1.
    scale = np.sqrt(np.mean(X**2, axis=0))
    P2 = resect(X / scale, y2)
    if P2 is None:
        return None
    P2 = P2 / scale
    if refine:
        P2 = _refine_camera(P2, X, y2)
    e2, e3 = P2[:, 3], P3[:, 3]
    return CandidateFit(tensor_canonical(P2, P3), e2 / np.linalg.norm(e2), e3 / np.linalg.norm(e3))


def _refine_camera(P: Array, X: Array, y: Array, iterations: int = 5) -> Array:
    """Gauss-Newton (lightly damped) on the reprojection error of X in camera P."""
    P = P / np.linalg.norm(P)
    for _ in range(iterations):
        z = X @ P.T
        pi = z[:, :2] / z[:, 2:]
        r = (pi - y[:, :2]).ravel()
        D = np.zeros((len(X), 2, 3))
        D[:, 0, 0] = D[:, 1, 1] = 1.0 / z[:, 2]
        D[:, :, 2] = -pi / z[:, 2:]
        J = (D[:, :, :, None] * X[:, None, None, :]).reshape(-1, 12)
        G = J.T @ J
        step = np.linalg.solve(G + 1e-9 * np.trace(G) * np.eye(12), -J.T @ r)
        P = P + step.reshape(3, 4)
        P = P / np.linalg.norm(P)
    return P


def _check_mask(mask: Any) -> NDArray[np.bool_]:
    if mask is None:
        return np.ones(27, bool)
    arr = np.asarray(mask)
    if arr.dtype != bool:
        raise InputTypeError(f"mask must be an array of bool, got dtype {arr.dtype}")
    if arr.shape != (27,):
        raise InputError(f"mask must have shape (27,), got shape {arr.shape}")
    if not arr.any():
        raise InputError("mask must keep at least one element, got all False")
    return arr


def _candidates(ys: Array) -> list[CandidateFit]:
    m = ys.shape[1]
    if m >= MIN_TRIPLETS:
        fit = algebraic_fit(ys)
        return [] if fit is None else [fit]
    if m == SAMPLE_SIZE:
        sol = six_point_batch(ys[:, None])
        return [CandidateFit(T, e2, e3) for T, e2, e3 in zip(sol.T, sol.e2, sol.e3, strict=True)]
    return []


def _oriented(fit: CandidateFit, ys: Array, e3_ref: Array | None) -> Array:
    """tau with unit norm and the sign that makes the cheirality sum g negative."""
    e3 = positive_sign(fit.e3) if e3_ref is None else fit.e3 * np.sign(fit.e3 @ e3_ref)
    y1, y2, y3 = ys
    M = (y1 @ fit.T.reshape(3, 9)).reshape(-1, 3, 3)  # sum_i x1^i T_i per triplet
    v = y3 * (y3 @ e3)[:, None] - np.sum(y3 * y3, axis=1)[:, None] * e3  # [x3]x² e3
    g = float(np.einsum("nq,nqr,nr->", y2, M, v))
    tau = as_vector(fit.T) / np.linalg.norm(fit.T)
    return -tau if g > 0 else tau


def nonzero_mask(tau_samples: Any, tol: float = 1e-6) -> NDArray[np.bool_]:
    """Elements of tau that are not identically zero over a memory of frames.

    An element is kept when its root-mean-square over the samples exceeds ``tol``. With noisy
    tracking the identically-zero elements show the noise level, so set ``tol`` a few times
    above it (the features have unit norm).

    Parameters
    ----------
    tau_samples : array_like, shape (P, 27)
        Unmasked features of P frames (e.g. the tensor-joint memory); rows with NaN are ignored.
    tol : float
        Threshold on the root-mean-square of each element.

    Returns
    -------
    mask : ndarray of bool, shape (27,)
    """
    tau = as_array(tau_samples, "tau_samples", shape=(None, 27), allow_nan=True)
    check_positive(tol, "tol")
    tau = tau[np.isfinite(tau).all(axis=1)]
    if len(tau) == 0:
        raise InputError("tau_samples must have at least one row without NaN, got none")
    return np.sqrt(np.mean(tau**2, axis=0)) > tol
