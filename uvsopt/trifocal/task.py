"""The fixed part of a three-view servo task: start and goal images and the tensor-feature map.

:func:`tensor_task` builds a :class:`TensorTask` from the start and goal images; its
:meth:`TensorTask.features` are what the trifocal servo (:mod:`uvsopt.trifocal.servo`, whose
module notes say why each choice) servoes on.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array
from uvsopt.errors import InputError
from uvsopt.projective import resection_residual, triangulate
from uvsopt.trifocal.features import (
    TensorNormalization,
    fixed_normalization,
    tensor_features,
)
from uvsopt.trifocal.geometry import CANONICAL_CAMERA
from uvsopt.trifocal.tensor import (
    SAMPLE_SIZE,
    cameras_from_tensor,
    six_point_tensors,
    tensor_from_cameras,
    tensor_to_vector,
)

__all__ = ["STRUCTURE_POINTS", "TensorTask", "tensor_task"]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: Fewest points seen in both images for which two views fix the start-goal structure.
STRUCTURE_POINTS = 8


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
        L[:, j] = tensor_to_vector(tensor_from_cameras(CANONICAL_CAMERA, E.reshape(3, 4), P3))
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
        Ps = [CANONICAL_CAMERA, P2, P3]
        X6 = triangulate(Ps, [y1, ys2[third], y3])
        score = float(np.median([resection_residual(X6, ys2[c]) for c in checks]))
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

