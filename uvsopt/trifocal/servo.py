"""Three-view uncalibrated visual servoing: the beta-weighted tensor-feature law (6.45)-(6.46).

The features come from the trifocal tensor of (start image, current image, goal image), with
the start and goal images fixed for the task (:mod:`uvsopt.trifocal.features`). The controller
sees joint readings and pixels only: the features are computed from pixels, and their
Jacobian ``J_tau(q) = d tau / d q`` is estimated by the robust estimator of docs/method.md section 3
from a tensor-joint memory of ``(q, tau)`` samples, filled by small motions around the start
(:func:`explore_start`) and grown by every executed step. One step (6.45)-(6.46)::

    J_beta = beta J_d + (1 - beta) J_tau(q)
    dq     = -lambda pinv(W J_beta) W (tau - tau_d)

The choices below were made by experiment on the PUMA 560 scenarios of docs/method.md section 7
(``uvsopt.runners.trifocal``; numbers in docs/results.md):

- **Structure, not per-frame estimation.** With 8 or more points the start-goal projective
  structure is fixed once and each frame only resects the current camera
  (:func:`~uvsopt.trifocal.features.tensor_features`); re-estimating the whole tensor per
  frame is undefined at the start view itself. With 6 or 7 points two views fix no structure,
  so :func:`tensor_task` fixes it from three: the six-point solver on (start, an explored
  view, goal), the up to three solutions told apart by how well each explains further
  explored views.
- **Scale.** The unit-norm tensor of a 170-degree rotation (T5) is nearly minus the start's,
  the sign and the sphere then dominate the error. The tensor is linear in the current camera
  P2, which is recovered exactly; scaling P2 so that the structure's points have, on average,
  the depths they have in the goal camera gives features linear in the depth-normalised
  camera, equal to the goal's at the goal, with no sign to choose. Such features can also be
  made smaller by moving away from the target (a camera-retreat mode for rotations beyond
  about 90 degrees), so one feature more, the logarithm of the tensor's norm, holds that
  scale at the goal's (with 0.5 px noise, in the experiment that chose it, T5 reached the goal
  in 6 of 12 seeds with it and in 1 of 12 without).
- **Metric W.** Far from the goal the law uses the features' own Euclidean metric: the camera
  moves as in position-based servoing and does not retreat. Near the goal it uses the goal
  image's metric (``TensorTask.metric``: the first-order image motion of the structure's
  points), in which the noise of the per-frame resection -- five of a projective camera's
  eleven parameters are intrinsics that a few points barely fix -- weighs as little as the
  tracker noise itself; with the Euclidean metric the final joint jitter is several times
  that of point features. The metric blends between ``2 switch_px`` and ``switch_px`` of
  error, the larger of the image-metric error and half the features' own error in the same
  pixel scale: the image metric is first order, and T4 (0.5 px noise, 1 seed in 20) drifted
  for 500 steps at about 10 px of it with the features far from the goal. The image metric
  everywhere (or the features whitened by their noise covariance) makes the camera retreat
  as image-based servoing does.
- **J_d, and how much it counts.** Nothing has been recorded at the goal, so J_d is the
  memory's estimate at its stored sample nearest tau_d in the goal image's metric, chosen again
  at every step as the memory grows. While that sample is far from the goal J_d is an
  extrapolation, and worse than J_tau(q): early on it is the estimate at the edge of the
  explored box (one-sided neighbourhood, about 30 % error against the true Jacobian there,
  against 6 % at the start), later a lagging estimate along the path. Its weight in (6.45) is
  therefore ``beta`` only once that sample is within ``switch_px / 2`` of the goal image, zero
  beyond ``switch_px``, linear between (:attr:`TrifocalStep.beta`). Measured over seeds 0-9
  (0.5 px noise / noise-free), T3 with beta = 0.9 reached the bars in 3/10 and 7/10 with J_d
  at full weight throughout, 10/10 and 10/10 with the weight; with the simulator's true
  Jacobian at the goal as J_d (a diagnostic, not a method) beta = 0.9 gave 10/10 on T3 but
  4/10 and 6/10 on T5, where the goal's Jacobian points the 170-degree roll the wrong way from
  the start. The price: beta changes the path only near the goal, so the source's "larger
  beta, longer path" is not reproduced. A J_d from small motions recorded at the goal while
  teaching it would need the goal's joint angles, which teach-by-showing does not give.
- **Joint limits.** Given the arm's limits (``q_limits``), a joint at a limit that the law
  pushes further is clamped and the step solved again for the others: with noise, T5 lost
  its features in 4 of seeds 10-19 after the wrist's joint 5 saturated while the law kept
  solving for a motion the arm could not make.
- **Probes.** Where the memory's Jacobian is wrong enough that the law's steps shrink while
  the error stays (a false equilibrium: readings then fall within ``repeat_tol`` of stored
  ones, the memory stops growing and the estimate never improves), the servo makes a probe:
  a short random walk in a small joint box around itself, recorded like the exploration
  around the start, then back (``stall_steps``, ``probe_samples``, ``probe_radius``). T4
  without noise stalled so, at 85 px, in seeds 4 and 6 of 0-9 before. A servo that still
  moves (T5's search for the direction of the roll, below) is not probed.
- **T5's start.** At the start the 170-degree roll is nearly invisible to first order: 99 %
  of the feature error is orthogonal to the range of the Jacobian there (the roll's effect
  on the features is ``cos(phi) - 1``, second order at phi = 0), so the law's direction is
  set by a small projection that Jacobian errors of a few per cent swamp. The servo wanders
  near the start until the dither and the growing memory break the symmetry (40-330 steps
  over seeds 0-9 without noise), then converges in about 200 steps; the T5 scenario's step
  budget is 900 for that (with 600, seed 1 of 0-9 ran out at 105 px with 0.5 px noise). It
  may turn either way: -190 degrees is the same camera pose.
- **Stopping.** Besides ``tol_px`` on every reading of ``settle_steps`` in a row (met only
  without noise), the servo stops converged when the mean features of ``average_steps``
  readings are within ``average_tol_px`` of the goal: with 0.5 px tracker noise single
  readings stay about 0.5 px off it.
- **Neighbourhoods and excitation.** A memory grown along the servo path is a curve in joint
  space, whose neighbourhoods are rank-deficient: each step adds a small random motion (a
  dither proportional to the step, ``settings.dither``). Neighbours are those within
  ``settings.radius`` of the query (up to ``k_max``), at least ``k``: near the start many
  samples average the noise out of the weak columns (rotation about the optical axis moves
  the features least), along the path a few keep the fit local.
- **No outlier replacement of the query.** The memory's outlier labelling flags nearly every
  reading once the robot leaves the explored region (the query lies outside its trailing
  neighbourhood), and servoing on the predictions stops short of the goal; readings are used
  as measured.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, as_rng, check_choice, check_positive
from uvsopt.control.law import uvs_step
from uvsopt.control.loop import Arm, Camera
from uvsopt.errors import InputError
from uvsopt.estimation.mestimators import ESTIMATORS
from uvsopt.estimation.outliers import local_estimate
from uvsopt.memory import VisualMotorDatabase
from uvsopt.trifocal.features import (
    TensorNormalization,
    fixed_normalization,
    tensor_features,
)
from uvsopt.trifocal.tensor import (
    SAMPLE_SIZE,
    cameras_from_tensor,
    six_point_tensors,
    tensor_from_cameras,
    tensor_to_vector,
)

__all__ = [
    "ExplorationReadings",
    "TensorTask",
    "TrifocalResult",
    "TrifocalServo",
    "TrifocalSettings",
    "TrifocalStep",
    "explore_start",
    "tensor_task",
]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: Fewest points seen in both images for which two views fix the start-goal structure.
STRUCTURE_POINTS = 8

_CANONICAL = np.column_stack([np.eye(3), np.zeros(3)])


# --------------------------------------------------------------------------- the task


@dataclass(frozen=True)
class TensorTask:
    """The fixed part of a three-view servo task: start and goal images and the feature map.

    Build it with :func:`tensor_task`. The features of a current image (:meth:`features`) are
    the kept elements of :meth:`tensor`, then the scale feature (the module docstring says
    why each step):

    - :meth:`tensor`: the tensor of (start, current, goal) from
      :func:`~uvsopt.trifocal.features.tensor_features` (fixed normalisation and structure,
      current camera resected), divided by the depth ratio ``w = mean_k (P2 X_k)_3 /
      (P3 X_k)_3`` of the structure's points X_k in the current and goal cameras (P2 is
      recovered exactly from the tensor, which is linear in it): a fixed linear function of
      the depth-normalised current camera, the tensor of (I, P3, P3) at the goal;
    - the scale feature ``scale_weight * log(||tensor||)``.

    Attributes
    ----------
    x_start, x_goal : ndarray, shape (n, 2)
        Pixels of the n points in the start and goal images (NaN rows: left out).
    norm : TensorNormalization
        Image normalisations and the start-goal structure, fixed for the task.
    mask : ndarray of bool, shape (27,)
        Tensor elements kept.
    metric : ndarray, shape (2 m, n_features)
        The goal image's metric: ``metric @ (tau - tau_goal)`` is, to first order, the image
        motion in pixels of the m structure points between the goal camera and the camera
        that tau encodes (the scale feature's column is zero).
    tau_goal : ndarray, shape (n_features,)
        tau_d, the features of the goal image.
    scale_weight : float
        Weight of the scale feature (the norm of the goal's kept tensor elements).
    structure : str
        ``"two_view"`` (8 or more points) or ``"six_point"`` (fixed with an explored view).
    """

    x_start: Array
    x_goal: Array
    norm: TensorNormalization
    mask: NDArray[np.bool_]
    metric: Array
    tau_goal: Array
    scale_weight: float
    structure: str
    _camera_from_tensor: Array = field(repr=False)

    @property
    def n_features(self) -> int:
        """Number of features: the kept tensor elements and the scale feature."""
        return int(self.mask.sum()) + 1

    def tensor(self, s: Any) -> Array:
        """The depth-normalised tensor (27,) of a current image ``s`` (2n,); NaN if none."""
        x = as_array(s, "s", shape=(2 * len(self.x_start),), allow_nan=True).reshape(-1, 2)
        tau = tensor_features(self.x_start, x, self.x_goal, self.norm, method="resection")
        if not np.isfinite(tau).all():
            return tau
        return tau / _depth_ratio(self._camera_from_tensor @ tau, self.norm)

    def features(self, s: Any) -> Array:
        """The features (n_features,) of a current image ``s`` (2n,) in pixels; NaN if none."""
        T = self.tensor(s)
        if not np.isfinite(T).all():
            return np.full(self.n_features, np.nan)
        return np.append(T[self.mask], self.scale_weight * np.log(np.linalg.norm(T)))

    def features_batch(self, S: Any) -> Array:
        """The features (P, n_features) of P images ``S`` (P, 2n)."""
        S = as_array(S, "S", shape=(None, 2 * len(self.x_start)), allow_nan=True)
        return np.array([self.features(s) for s in S]).reshape(len(S), self.n_features)

    def pixel_error(self, tau: Any) -> Array:
        """``metric @ (tau - tau_goal)`` (2 m,): the first-order image error in pixels."""
        return self.metric @ (as_array(tau, "tau", shape=(self.n_features,)) - self.tau_goal)

    def with_mask(self, mask: Any) -> TensorTask:
        """The same task keeping only the tensor elements in ``mask`` (bool (27,)).

        The kept elements must determine the current camera (the kept rows of the linear map
        camera -> tensor must have rank 12), e.g. ``nonzero_mask`` of the memory's tensors.
        """
        keep = np.asarray(mask)
        if keep.dtype != bool or keep.shape != (27,):
            raise InputError(
                f"mask must be a bool array of shape (27,), got dtype {keep.dtype}, "
                f"shape {keep.shape}"
            )
        return _build(self.x_start, self.x_goal, self.norm, keep.copy(), self.structure)


def _tensor_map(P3: Array) -> Array:
    """The (27, 12) matrix of the linear map P2 -> tau of ([I | 0], P2, P3)."""
    L = np.empty((27, 12))
    for j in range(12):
        E = np.zeros(12)
        E[j] = 1.0
        L[:, j] = tensor_to_vector(tensor_from_cameras(_CANONICAL, E.reshape(3, 4), P3))
    return L


def _depth_ratio(p2: Array, norm: TensorNormalization) -> float:
    """mean_k (P2 X_k)_3 / (P3 X_k)_3 over the structure's points (P2 from its 12 entries)."""
    assert norm.X is not None and norm.P3 is not None
    X = norm.X[np.isfinite(norm.X).all(axis=1)]
    return float(np.mean((X @ p2[8:12]) / (X @ norm.P3[2])))


def _reprojection_map(P: Array, norm: TensorNormalization) -> Array:
    """(2 m, 12): d(pixels of the m structure points in the current view) / d(camera), at P.

    ``P`` (3, 4) is a current camera in the current view's normalised coordinates (those of
    ``norm.T2``), whose similarity is undone so that the rows are pixels.
    """
    assert norm.X is not None
    X = norm.X[np.isfinite(norm.X).all(axis=1)]
    z = X @ P.T
    u, v = z[:, 0] / z[:, 2], z[:, 1] / z[:, 2]
    A = np.zeros((len(X), 2, 12))
    A[:, 0, 0:4] = X / z[:, 2:]
    A[:, 0, 8:12] = -u[:, None] * X / z[:, 2:]
    A[:, 1, 4:8] = X / z[:, 2:]
    A[:, 1, 8:12] = -v[:, None] * X / z[:, 2:]
    return A.reshape(-1, 12) / norm.T2[0, 0]


def _build(
    x1: Array, x3: Array, norm: TensorNormalization, mask: NDArray[np.bool_], structure: str
) -> TensorTask:
    assert norm.P3 is not None
    L = _tensor_map(norm.P3)
    Lk = L[mask]
    sv = np.linalg.svd(Lk, compute_uv=False)
    if len(sv) < 12 or not sv[-1] > 1e-9 * sv[0]:
        rank = int(np.sum(sv > 1e-9 * sv[0])) if len(sv) else 0
        raise InputError(
            f"mask must keep tensor elements that determine the current camera; the "
            f"{int(mask.sum())} kept ones do not (rank {rank} < 12)"
        )
    pinv_L = np.asarray(np.linalg.pinv(L), float)
    task = TensorTask(x1, x3, norm, mask, np.zeros((0, int(mask.sum()) + 1)),
                      np.zeros(int(mask.sum()) + 1), 1.0, structure, pinv_L)
    T_goal = task.tensor(x3.ravel())
    if not np.isfinite(T_goal).all():
        raise InputError("the goal image determines no tensor (degenerate point configuration)")
    # The goal camera in the current view's coordinates, depth-normalised like every frame's.
    P_goal = (pinv_L @ T_goal).reshape(3, 4)
    metric = _reprojection_map(P_goal, norm) @ np.linalg.pinv(Lk)
    object.__setattr__(task, "metric", np.column_stack([metric, np.zeros(len(metric))]))
    object.__setattr__(task, "scale_weight", float(np.linalg.norm(T_goal[mask])))
    object.__setattr__(task, "tau_goal", task.features(x3.ravel()))
    return task


def tensor_task(s_start: Any, s_goal: Any, *, explored: Any = None) -> TensorTask:
    """The three-view task of a start image and a goal image (pixels only).

    Parameters
    ----------
    s_start, s_goal : array_like, shape (2n,)
        Start and goal images ``[u1, v1, u2, v2, ...]`` of the same n points (NaN: not seen;
        such points are left out of the task).
    explored : array_like, shape (P, 2n), optional
        Images of explored views near the start. Needed when fewer than 8 points are seen in
        both images: the six-point structure is fixed from them (see the module docstring).

    Returns
    -------
    TensorTask
        All 27 elements kept; restrict them with :meth:`TensorTask.with_mask`.

    Raises
    ------
    InputError
        Fewer than 6 points seen in both images, fewer than 8 and no usable explored views,
        or a configuration that determines no tensor.

    Examples
    --------
    See ``tests/trifocal/test_servo.py``: a task from projected points, whose features at the
    goal image are ``task.tau_goal``.
    """
    s_start = as_array(s_start, "s_start", shape=(None,), allow_nan=True)
    if len(s_start) % 2:
        raise InputError(f"s_start must have an even length (u, v pairs), got {len(s_start)}")
    s_goal = as_array(s_goal, "s_goal", shape=(len(s_start),), allow_nan=True)
    x1, x3 = s_start.reshape(-1, 2), s_goal.reshape(-1, 2)
    seen = np.isfinite(x1).all(axis=1) & np.isfinite(x3).all(axis=1)
    if seen.sum() < SAMPLE_SIZE:
        raise InputError(
            f"s_start and s_goal must share at least {SAMPLE_SIZE} points, got {int(seen.sum())}"
        )
    x1 = np.where(seen[:, None], x1, np.nan)
    x3 = np.where(seen[:, None], x3, np.nan)
    norm = fixed_normalization(x1, x3)
    structure = "two_view"
    if norm.P3 is None:
        if explored is None:
            raise InputError(
                f"with {int(seen.sum())} points seen in both images (fewer than "
                f"{STRUCTURE_POINTS}) tensor_task needs explored views to fix the structure"
            )
        S = as_array(explored, "explored", shape=(None, len(s_start)), allow_nan=True)
        norm = _six_point_structure(x1, x3, S.reshape(len(S), len(x1), 2), norm)
        structure = "six_point"
    return _build(x1, x3, norm, np.ones(27, bool), structure)


def _normalised(x: Array, T: Array) -> Array:
    y = np.column_stack([x, np.ones(len(x))]) @ T.T
    return y[:, :2] / y[:, 2:]


def _triangulate(Ps: list[Array], ys: list[Array]) -> Array:
    """Linear triangulation (n, 4) of n points seen by every camera (3, 4) at ys (n, 2) each."""
    n = len(ys[0])
    X = np.empty((n, 4))
    for i in range(n):
        rows = []
        for P, y in zip(Ps, ys, strict=True):
            rows.append(y[i, 0] * P[2] - P[0])
            rows.append(y[i, 1] * P[2] - P[1])
        A = np.array(rows)
        A /= np.linalg.norm(A, axis=1, keepdims=True)
        X[i] = np.linalg.svd(A)[2][-1]
    return X


def _resect(X: Array, y: Array) -> Array | None:
    """DLT camera (3, 4), unit norm, from points X (m, 4) and their images y (m, 2)."""
    m = len(X)
    A = np.zeros((2 * m, 12))
    A[0::2, 0:4] = X
    A[0::2, 8:12] = -y[:, :1] * X
    A[1::2, 4:8] = X
    A[1::2, 8:12] = -y[:, 1:2] * X
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    if len(sv) < 12 or sv[-2] <= 1e-9 * sv[0]:
        return None
    return Vt[-1].reshape(3, 4)


def _resection_residual(X: Array, y: Array) -> float:
    """RMS reprojection error (normalised units) of the DLT camera resected from X <-> y."""
    P = _resect(X, y)
    if P is None:
        return np.inf
    z = X @ P.T
    with np.errstate(divide="ignore", invalid="ignore"):
        r = z[:, :2] / z[:, 2:] - y
    return float(np.sqrt(np.mean(r**2))) if np.isfinite(r).all() else np.inf


def _six_point_structure(
    x1: Array, x3: Array, views: Array, norm: TensorNormalization
) -> TensorNormalization:
    """Start-goal structure (P3, X) of 6 or 7 points from the six-point solver on a third view.

    The third view is the explored view farthest (in the image) from the start, the baseline
    that conditions the solver best; the solutions are ranked by the resection residual of
    the other explored views (a wrong structure explains them worse).
    """
    seen = np.isfinite(x1).all(axis=1)
    full = np.all(np.isfinite(views), axis=(1, 2))
    usable = views[full]
    if len(usable) < 2:
        raise InputError(
            "explored must hold at least 2 views seeing every point of the task, got "
            f"{len(usable)}"
        )
    idx = np.flatnonzero(seen)[:SAMPLE_SIZE]
    y1 = _normalised(x1[idx], norm.T1)
    y3 = _normalised(x3[idx], norm.T3)
    ys2 = [_normalised(v[idx], norm.T2) for v in usable]
    order = np.argsort([-np.linalg.norm(y - y1) for y in ys2])
    third, checks = order[0], order[1 : 1 + 20]
    candidates = six_point_tensors(y1, ys2[third], y3)
    best: tuple[float, Array, Array] | None = None
    for T in candidates:
        P2, P3 = cameras_from_tensor(T)
        Ps = [_CANONICAL, P2, P3]
        X6 = _triangulate(Ps, [y1, ys2[third], y3])
        score = float(np.median([_resection_residual(X6, ys2[c]) for c in checks]))
        if best is None or score < best[0]:
            best = (score, P3, X6)
    if best is None:
        raise InputError("the six-point solver found no structure for the start, explored "
                         "and goal views (degenerate configuration)")
    X = np.full((len(x1), 4), np.nan)
    X[idx] = best[2]
    e3 = best[1][:, 3] / np.linalg.norm(best[1][:, 3])
    logger.debug("six-point structure: %d solutions, best resection residual %.3g",
                 len(candidates), best[0])
    return TensorNormalization(norm.T1, norm.T2, norm.T3, e3, best[1], X)


# --------------------------------------------------------------------------- exploration


@dataclass(frozen=True)
class ExplorationReadings:
    """Readings of small motions around the start: joints (P, N) and images (P, M)."""

    q: Array
    s: Array


def explore_start(
    arm: Arm,
    camera: Camera,
    n_samples: int,
    radius: float,
    *,
    max_step: float = 0.02,
    rng: Any = None,
) -> ExplorationReadings:
    """Record ``n_samples`` readings of a random walk in ``q0 +- radius``, then return to q0.

    Controller side: the arm and the camera are driven through their protocols only.

    Parameters
    ----------
    arm, camera : Arm, Camera
    n_samples : int
        Readings to record (the start reading is the first).
    radius : float
        Half-width (rad) of the joint box around the start that the walk stays in.
    max_step : float
        Largest joint change per move (rad).
    rng : numpy.random.Generator, int or None

    Returns
    -------
    ExplorationReadings
    """
    check_positive(n_samples, "n_samples", integer=True)
    check_positive(radius, "radius")
    check_positive(max_step, "max_step")
    gen = as_rng(rng)
    q0 = np.asarray(arm.read_joints(), float)
    Q, S = [q0.copy()], [np.asarray(camera.read_features(), float)]
    target = q0 + gen.uniform(-radius, radius, q0.shape)
    while len(Q) < n_samples:
        q = Q[-1]
        d = target - q
        peak = float(np.max(np.abs(d)))
        if peak <= max_step:
            step = d
            target = q0 + gen.uniform(-radius, radius, q0.shape)
        else:
            step = d * (max_step / peak)
        arm.command(step)
        Q.append(np.asarray(arm.read_joints(), float))
        S.append(np.asarray(camera.read_features(), float))
    back = q0 - np.asarray(arm.read_joints(), float)
    while np.max(np.abs(back)) > 1e-12:
        peak = float(np.max(np.abs(back)))
        arm.command(back * min(1.0, max_step / peak))
        back = q0 - np.asarray(arm.read_joints(), float)
        if peak <= max_step:
            break
    return ExplorationReadings(np.array(Q), np.array(S))


# --------------------------------------------------------------------------- the servo


def _rms_px(e_px: Array) -> Array:
    """RMS image-metric error per point (pixels) of stacked errors (2 m,) or (2 m, P)."""
    return np.sqrt(2.0 * np.mean(e_px**2, axis=0))


def _fine_weight(rms_px: float, switch_px: float) -> float:
    """1 at and below ``switch_px`` of image-metric error, 0 from twice it up, linear between."""
    return float(np.clip(2.0 - rms_px / switch_px, 0.0, 1.0))


@dataclass(frozen=True)
class TrifocalSettings:
    """Settings of the tensor-feature servo (the module docstring says how they were chosen).

    Attributes
    ----------
    beta : float
        Weight of J_d in (6.45), in [0, 1]; the source: 0.5.
    gain : float
        lambda of (6.46), in (0, 1], while the features' own metric rules (far from the goal).
    fine_gain : float
        lambda once the goal image's metric rules, in (0, 1]: a smaller gain averages the
        tracker's noise over more frames in the final positioning.
    max_step : float
        Largest joint change per step (rad, infinity norm); a larger step is scaled down.
    k : int
        Fewest neighbours per robust estimate.
    k_max : int
        Most neighbours per robust estimate.
    radius : float
        Neighbours within this joint-space distance (rad) of the query are used, between
        ``k`` and ``k_max`` of them.
    estimator : str
        M-estimator of the robust fit ("gm": Geman-McClure).
    dither : float
        Random motion added to each step, as a fraction of the step's length (0: none).
    switch_px : float
        The law uses the goal image's metric alone below this RMS image-metric error
        (pixels), the features' own metric alone above twice it, a blend between.
    tol_px : float
        Converged when the RMS image-metric error stays below this (pixels) for
        ``settle_steps`` steps.
    settle_steps, max_steps : int
    lost_patience : int
        Give up after this many consecutive frames without a tensor (too few points).
    average_steps : int
        Also converged when the mean features of this many consecutive readings are within
        ``average_tol_px`` of the goal (0: only the per-reading rule).
    average_tol_px : float
        RMS image-metric error (pixels) of that mean.
    stall_steps : int
        A probe starts when the image-metric error, above ``2 switch_px``, has not fallen
        below 0.95 of its best for this many steps (0: never probe).
    probe_samples : int
        Readings of one probe: a random walk in ``q +- probe_radius`` around the stalled
        reading, each step at most ``max_step``, then back (the memory learns the Jacobian
        where its estimate failed).
    probe_radius : float
        Half-width (rad) of the probe's joint box.
    joint_margin : float
        Distance (rad) from a joint limit at which the joint counts as at it (with
        ``q_limits`` given to the servo).
    """

    beta: float = 0.5
    gain: float = 0.3
    fine_gain: float = 0.1
    max_step: float = 0.02
    k: int = 45
    k_max: int = 200
    radius: float = 0.06
    estimator: str = "gm"
    dither: float = 0.3
    switch_px: float = 10.0
    tol_px: float = 1e-3
    settle_steps: int = 3
    max_steps: int = 600
    lost_patience: int = 10
    average_steps: int = 30
    average_tol_px: float = 0.1
    stall_steps: int = 40
    probe_samples: int = 30
    probe_radius: float = 0.03
    joint_margin: float = 0.05

    def __post_init__(self) -> None:
        if isinstance(self.beta, bool) or not 0.0 <= float(self.beta) <= 1.0:
            raise InputError(f"beta must be in [0, 1], got {self.beta!r}")
        for name in ("gain", "fine_gain"):
            value = check_positive(getattr(self, name), name)
            if value > 1:
                raise InputError(f"{name} must be in (0, 1], got {value!r}")
        for name in ("max_step", "radius", "switch_px", "tol_px", "probe_radius",
                     "average_tol_px", "joint_margin"):
            check_positive(getattr(self, name), name)
        for name in ("k", "k_max", "settle_steps", "max_steps", "lost_patience",
                     "probe_samples"):
            check_positive(getattr(self, name), name, integer=True)
        for name in ("stall_steps", "average_steps"):
            check_positive(getattr(self, name), name, integer=True, allow_zero=True)
        if self.k_max < self.k:
            raise InputError(f"k_max must be >= k ({self.k}), got {self.k_max}")
        check_choice(self.estimator, "estimator", tuple(ESTIMATORS))
        check_positive(self.dither, "dither", allow_zero=True)


@dataclass(frozen=True)
class TrifocalStep:
    """One step of the law: the command and what it was computed from.

    Attributes
    ----------
    dq : ndarray, shape (N,)
        The command, dither included.
    tau : ndarray, shape (F,)
        The features of the reading.
    error : float
        ``||tau - tau_d||``.
    error_px : float
        RMS image-metric error, pixels.
    J : ndarray, shape (F, N)
        J_beta.
    beta : float
        The weight of J_d in J_beta: ``settings.beta`` times the weight of the memory's
        J_d (0 while no stored sample is near the goal; see the module docstring).
    jacobian_status : str
        ``"ok"``, ``"no_tensor"``, or the estimator's status and what was done about it.
    """

    dq: Array
    tau: Array
    error: float
    error_px: float
    J: Array
    beta: float
    jacobian_status: str


@dataclass
class TrifocalResult:
    """Outcome and per-step log of a tensor-feature servo run (T = steps + 1 readings).

    Attributes
    ----------
    status : str
        ``"converged"``, ``"max_steps"`` or ``"lost_features"`` (no tensor for
        ``lost_patience`` frames).
    steps : int
        Steps commanded.
    q : ndarray, shape (T, N)
        Joint readings.
    s : ndarray, shape (T, M)
        Image readings (pixels).
    tau : ndarray, shape (T, F)
        Features servoed on.
    error : ndarray, shape (T,)
        ``||tau - tau_d||``.
    error_px : ndarray, shape (T,)
        RMS image-metric error (pixels; see :attr:`TensorTask.metric`).
    beta : ndarray, shape (T,)
        The weight of J_d per step (:attr:`TrifocalStep.beta`).
    jacobian_status : list of str
        Per step, see :class:`TrifocalStep`.
    step_time : ndarray, shape (T,)
        Seconds of computation per step.
    memory_size : int
        Samples in the tensor-joint memory at the end.
    probes : int
        Probes made (see :attr:`TrifocalSettings.stall_steps`); their readings are steps too.
    """

    status: str
    steps: int
    q: Array
    s: Array
    tau: Array
    error: Array
    error_px: Array
    beta: Array
    jacobian_status: list[str]
    step_time: Array
    memory_size: int
    probes: int = 0

    @property
    def converged(self) -> bool:
        """Whether the run ended converged."""
        return self.status == "converged"

    @property
    def normalized_error(self) -> Array:
        """``error / error[0]``: the source's normalised tensor-feature error."""
        e0 = float(self.error[0]) if len(self.error) and self.error[0] > 0 else 1.0
        return self.error / e0


class _Probe:
    """A random walk in a joint box around ``centre``, ``samples`` moves, then back to it."""

    def __init__(self, centre: Array, samples: int) -> None:
        self.centre = centre.copy()
        self.left = samples
        self.target: Array | None = None
        self.done = False

    def move(self, q: Array, radius: float, max_step: float, rng: np.random.Generator) -> Array:
        """The next joint move (N,) from the reading ``q``."""
        if self.left <= 0:
            self.target = self.centre
        elif self.target is None:
            self.target = self.centre + rng.uniform(-radius, radius, q.shape)
        d = self.target - q
        peak = float(np.max(np.abs(d)))
        if peak <= max_step:
            if self.left <= 0:
                self.done = True
            self.target = None
            self.left -= 1
            return d
        self.left -= 1
        return d * (max_step / peak)


class TrifocalServo:
    """The beta-weighted tensor-feature servo (6.45)-(6.46) on a tensor-joint memory.

    Parameters
    ----------
    task : TensorTask
        Start and goal images and the feature map (:func:`tensor_task`).
    memory : VisualMotorDatabase
        Tensor-joint memory (N joints, ``task.n_features`` features), e.g. from
        :meth:`memory_from_readings`; every step is appended to it.
    settings : TrifocalSettings, optional
    q_limits : (array_like, array_like), optional
        The arm's joint limits (lower (N,), upper (N,), rad): a joint within
        ``settings.joint_margin`` of a limit that the law pushes further is clamped, and the
        step solved again without it (a command into the limit is not executed, so the
        other joints would be solved for a motion that does not happen). None: no limits.
    rng : numpy.random.Generator, int or None
        Randomness of the dither.

    Examples
    --------
    ``tests/trifocal/test_servo.py`` servos a simulated arm with it; in short::

        task = tensor_task(s_start, s_goal)
        memory = TrifocalServo.memory_from_readings(task, explored.q, explored.s)
        result = TrifocalServo(task, memory, rng=0).run(arm, camera)
    """

    def __init__(
        self,
        task: TensorTask,
        memory: VisualMotorDatabase,
        settings: TrifocalSettings | None = None,
        *,
        q_limits: tuple[Any, Any] | None = None,
        rng: Any = None,
    ) -> None:
        if not isinstance(task, TensorTask):
            raise InputError(f"task must be a TensorTask (from tensor_task), got "
                             f"{type(task).__name__}")
        if memory.n_features != task.n_features:
            raise InputError(
                f"memory must store {task.n_features} features like the task, got "
                f"{memory.n_features}"
            )
        self.task = task
        self.memory = memory
        self.settings = settings or TrifocalSettings()
        self._rng = as_rng(rng)
        self._last_J: Array | None = None
        # Scales the features' metric to pixels, so that the two metrics blend comparably.
        sv = np.linalg.svd(task.metric, compute_uv=False)
        self._feature_weight = float(np.median(sv[sv > 1e-12 * sv[0]]))
        self._J_d: Array | None = None
        self._J_d_index = -1
        self._limits: tuple[Array, Array] | None = None
        if q_limits is not None:
            N = memory.n_joints
            lo = as_array(q_limits[0], "q_limits[0]", shape=(N,), copy=True)
            hi = as_array(q_limits[1], "q_limits[1]", shape=(N,), copy=True)
            if not np.all(hi - lo > 2 * self.settings.joint_margin):
                j = int(np.argmin(hi - lo))
                raise InputError(
                    f"q_limits must leave more than 2 joint_margin "
                    f"({2 * self.settings.joint_margin:g}) between lower and upper, got "
                    f"{lo[j]!r} and {hi[j]!r} for joint {j}"
                )
            self._limits = (lo + self.settings.joint_margin, hi - self.settings.joint_margin)

    @staticmethod
    def memory_from_readings(
        task: TensorTask, q: Any, s: Any, *, repeat_tol: float = 5e-3
    ) -> VisualMotorDatabase:
        """A tensor-joint memory of joint readings (P, N) and images (P, M).

        Frames without a tensor are left out; a sample within ``repeat_tol`` (rad, infinity
        norm) of a stored one is a repeat (near the goal, where steps shrink below the noise,
        such samples would only feed noise into the fits).
        """
        Q = as_array(q, "q", shape=(None, None))
        taus = task.features_batch(s)
        if len(taus) != len(Q):
            raise InputError(f"s must have one image per joint reading ({len(Q)}), got "
                             f"{len(taus)}")
        db = VisualMotorDatabase(Q.shape[1], task.n_features, repeat_tol=repeat_tol)
        ok = np.isfinite(taus).all(axis=1)
        db.extend(Q[ok], taus[ok])
        return db

    # ------------------------------------------------------------------ Jacobians

    def _fit(self, q: Array, tau: Array | None) -> Any:
        st = self.settings
        idx, dist = self.memory.neighbours(q, st.k_max)
        idx = idx[: max(st.k, int(np.sum(dist <= st.radius)))]
        return local_estimate(q, tau, self.memory.q[idx], self.memory.s[idx],
                              estimator=st.estimator, pointwise=False)

    def _jacobian_current(self, q: Array, tau: Array) -> tuple[Array, str]:
        est = self._fit(q, tau)
        if est.ok and np.isfinite(est.J).all():
            self._last_J = est.J
            return est.J, "ok"
        if self._last_J is None:
            return np.zeros((len(tau), len(q))), est.status
        return self._last_J, f"{est.status}; last good Jacobian kept"

    def _jacobian_desired(self, J_current: Array) -> tuple[Array, float]:
        """J_d and its weight c in [0, 1]: ``beta c`` is the weight of J_d in (6.45)."""
        db = self.memory
        rms = _rms_px(self.task.metric @ (db.s - self.task.tau_goal).T)
        p = int(np.argmin(rms))
        if p != self._J_d_index:
            est = self._fit(db.q[p], db.s[p])
            if est.ok and np.isfinite(est.J).all():
                self._J_d, self._J_d_index = est.J, p
        if self._J_d is None:
            return J_current, 0.0
        # J_d stands for the Jacobian at the goal only once a stored sample is near it, well
        # inside the goal image's metric regime: full weight from switch_px / 2 down, none
        # from switch_px up (with switch_px .. 2 switch_px, T3 with beta 0.9 failed 1 in 10).
        return self._J_d, _fine_weight(float(rms[self._J_d_index]), 0.5 * self.settings.switch_px)

    # ------------------------------------------------------------------ the law

    def step(self, q: Any, s: Any) -> TrifocalStep:
        """The command at a reading: joints ``q`` (N,), image ``s`` (M,) in pixels.

        The reading is appended to the memory.
        """
        q = as_array(q, "q", shape=(self.memory.n_joints,))
        tau = self.task.features(s)
        N, F = len(q), self.task.n_features
        if not np.isfinite(tau).all():
            return TrifocalStep(np.zeros(N), tau, np.nan, np.nan, np.full((F, N), np.nan),
                                0.0, "no_tensor")
        st = self.settings
        J, status = self._jacobian_current(q, tau)
        J_beta, beta = J, 0.0
        if st.beta > 0 and len(self.memory):
            J_d, c = self._jacobian_desired(J)
            beta = st.beta * c
            J_beta = beta * J_d + (1 - beta) * J
        self.memory.add(q, tau)
        e = tau - self.task.tau_goal
        rms_px = float(_rms_px(self.task.metric @ e))
        n_points = len(self.task.metric) // 2  # image points of the metric
        # The goal image's metric is first order: away from the goal it can miss a large
        # feature error (T4 drifted for hundreds of steps at ~10 px of it with the features
        # far off), so it rules only once the features' own error, in the same pixel scale,
        # is within twice the switch too.
        feature_px = 0.5 * self._feature_weight * float(np.linalg.norm(e)) / np.sqrt(n_points)
        gamma = _fine_weight(max(rms_px, feature_px), st.switch_px)
        W = np.vstack([(1.0 - gamma) * self._feature_weight * np.eye(F),
                       gamma * self.task.metric])
        gain = (1.0 - gamma) * st.gain + gamma * st.fine_gain
        WJ, We = W @ J_beta, W @ e
        free = np.ones(N, bool)
        for _ in range(N):
            dq = uvs_step(WJ * free, We, np.zeros(len(W)), gain, max_step=st.max_step)
            blocked = free & self._pushed_out(q, dq)
            if not blocked.any():
                break
            free &= ~blocked
        if st.dither > 0:
            u = self._rng.normal(size=N)
            dq = dq + st.dither * float(np.linalg.norm(dq)) * u / np.linalg.norm(u)
        return TrifocalStep(self.clip(q, dq), tau, float(np.linalg.norm(e)), rms_px, J_beta,
                            beta, status)

    def _pushed_out(self, q: Array, dq: Array) -> NDArray[np.bool_]:
        """Joints at (within the margin of) a limit that ``dq`` moves further out."""
        if self._limits is None:
            return np.zeros(len(q), bool)
        lo, hi = self._limits
        return ((q >= hi) & (dq > 0)) | ((q <= lo) & (dq < 0))

    def clip(self, q: Any, dq: Any) -> Array:
        """``dq`` (N,) limited so that ``q + dq`` stays inside the margin-shrunk limits (a
        joint already outside them may only move back); unchanged without limits."""
        q, dq = np.asarray(q, float), np.asarray(dq, float)
        if self._limits is None:
            return dq
        lo, hi = self._limits
        return np.clip(q + dq, np.minimum(lo, q), np.maximum(hi, q)) - q

    def _settled_on_average(self, log: list[tuple[Array, Array, TrifocalStep, float]]) -> bool:
        """Whether the mean features of the last ``average_steps`` readings are within
        ``average_tol_px`` of the goal (image metric): tracker noise keeps every single
        reading off the goal by about its own level, their mean does not."""
        n = self.settings.average_steps
        if n == 0 or len(log) < n:
            return False
        taus = np.array([x[2].tau for x in log[-n:]])
        if not np.isfinite(taus).all():
            return False
        return bool(_rms_px(self.task.pixel_error(taus.mean(axis=0)))
                    < self.settings.average_tol_px)

    def run(self, arm: Arm, camera: Camera) -> TrifocalResult:
        """Servo from the current reading until the features reach tau_d or the budget ends.

        Parameters
        ----------
        arm, camera : Arm, Camera
            The protocols of :mod:`uvsopt.control.loop`.

        Returns
        -------
        TrifocalResult
        """
        st = self.settings
        log: list[tuple[Array, Array, TrifocalStep, float]] = []
        status, settled, lost = "max_steps", 0, 0
        best, progress_t = np.inf, 0
        moved: list[float] = []
        probe: _Probe | None = None
        n_probes = 0
        for t in range(st.max_steps + 1):
            q = np.asarray(arm.read_joints(), float)
            s = np.asarray(camera.read_features(), float)
            t0 = time.perf_counter()
            stp = self.step(q, s)
            log.append((q, s, stp, time.perf_counter() - t0))
            lost = lost + 1 if stp.jacobian_status == "no_tensor" else 0
            settled = settled + 1 if stp.error_px < st.tol_px else 0
            if settled >= st.settle_steps or self._settled_on_average(log):
                status = "converged"
                break
            if lost >= st.lost_patience:
                status = "lost_features"
                break
            if t == st.max_steps:
                break
            if probe is None and stp.error_px < 0.95 * best:
                best, progress_t = stp.error_px, t
            moved.append(float(np.max(np.abs(stp.dq))))
            # Stuck, not searching: the law's steps have shrunk while the error stays, so the
            # memory stops growing (repeats) and its Jacobian can no longer improve.
            stalled = (st.stall_steps > 0 and t - progress_t >= st.stall_steps
                       and stp.error_px > st.switch_px
                       and float(np.mean(moved[-st.stall_steps:])) < 0.25 * st.max_step)
            if probe is None and stalled:
                probe = _Probe(q, st.probe_samples)
                n_probes += 1
                logger.debug("trifocal servo: no progress for %d steps at %.3g px; probing",
                             st.stall_steps, stp.error_px)
            if probe is not None:
                dq = self.clip(q, probe.move(q, st.probe_radius, st.max_step, self._rng))
                if probe.done:
                    probe, best, progress_t = None, stp.error_px, t
                arm.command(dq)
            else:
                arm.command(stp.dq)
        logger.info("trifocal servo: %s after %d steps, image-metric error %.3g px", status,
                    len(log) - 1, log[-1][2].error_px)
        return TrifocalResult(
            status=status,
            steps=len(log) - 1,
            q=np.array([x[0] for x in log]),
            s=np.array([x[1] for x in log]),
            tau=np.array([x[2].tau for x in log]),
            error=np.array([x[2].error for x in log]),
            error_px=np.array([x[2].error_px for x in log]),
            beta=np.array([x[2].beta for x in log]),
            jacobian_status=[x[2].jacobian_status for x in log],
            step_time=np.array([x[3] for x in log]),
            memory_size=len(self.memory),
            probes=n_probes,
        )
