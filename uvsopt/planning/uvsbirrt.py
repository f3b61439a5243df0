"""UVSBiRRT: sampling-based planning in the visual-motor space (docs/method.md section 5).

The planner knows no model. It sees the target database ``D_T`` and one database per obstacle
``D_O`` (aligned on q), the joint limits, the image size and the goal image, and predicts the
features at any joint vector from the stored samples alone:

1. **Per-sample robust estimates.** At a stored sample ``p`` the robust local fit of its K
   nearest neighbours (Chapter 4; point-wise, with outlier replacement) gives a Jacobian
   ``J_p`` and robust features ``s~_p`` (the reading with its outlier or lost points replaced).
   Target and obstacle features share q, so one point-wise fit serves them all. Estimates are
   computed the first time a sample is needed and cached.
2. **Prediction at any q** (:class:`FeaturePredictor`): a first-order transfer from the
   ``n_transfer`` nearest samples, ``s_p + J_p (q - q_p)``, blended with modified-Shepard
   weights ``((R - d_p) / (R d_p))^2`` (R = distance to the next-nearest sample). The blend is
   continuous in q and exact at the samples, so a UVS walk toward a sample's image converges
   onto it and the constraint checks see no jumps. Prediction farther than the exploration
   radius from every stored q is refused: the memory knows nothing there.
3. **Constraints** (:class:`VisualMotorSpace`): JLIM, FOV and VOV of the predicted features
   through :func:`uvsopt.constraints.violations` (one implementation for planner and QP).
4. **Search** (:class:`UVSBiRRT`, Algorithms 4 and 5; :class:`UVSRRT`, single tree): trees of
   states ``(q, s, J, obstacle features)`` grown by UVS-law walks ``dq = -lambda J^+ (s -
   s_rand)`` toward robustified free samples of ``D_T``; every step is checked.

Nearest node. The source measures nearness in the visual-motor space. We do too, with both
parts in pixels: ``d^2 = ||s - s'||^2 + (c ||q - q'||)^2``, ``c = ||J||_F / sqrt(N)`` at the start
(the image motion per radian). The image part counts what the UVS walk must cover (its steps
are bounded in pixels and it stops within epsilon in the image); the joint part keeps apart
states whose images look alike but whose joints do not, where the walk's linearisation would
not hold. ``metric="joint"`` or ``"image"`` give the two parts alone.

Step density. Every walk step moves each predicted target point at most ``max_image_step``
pixels, and relative to each obstacle vertex at most ``2 max_image_step``, and each joint at
most ``max_step`` radians; both ends of a step are checked. A point's distance to a polygon
changes by at most the largest vertex motion relative to it, so between consecutive waypoints
an occlusion margin dips at most ``max_image_step`` below the checked ends; the FOV margins
are linear in the features and, to first order, do not dip at all.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import ompl.base as ob
import ompl.geometric as og
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from uvsopt._validation import as_array, as_rng, check_choice, check_positive
from uvsopt.constraints import Violations, violations
from uvsopt.control.law import uvs_step
from uvsopt.errors import InputError, InputTypeError, SolverError
from uvsopt.estimation.mestimators import ESTIMATORS
from uvsopt.estimation.outliers import local_estimate_batch
from uvsopt.memory import VisualMotorDatabase
from uvsopt.planning import ompl_adapter as oa

if TYPE_CHECKING:  # goal.py builds on this module
    from uvsopt.planning.goal import GoalEstimate, GoalSettings

__all__ = [
    "FeaturePredictor",
    "Plan",
    "PLAN_STATUSES",
    "Prediction",
    "StateCheck",
    "UVSBiRRT",
    "UVSPlannerSettings",
    "UVSRRT",
    "VisualMotorSpace",
    "plan",
]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]

#: Every status a plan can report.
PLAN_STATUSES = ("exact_solution", "timeout", "failure", "invalid_start", "invalid_goal")
METRICS = ("visual_motor", "joint", "image")
ALGORITHMS = ("uvsbirrt", "uvsrrt")

# Walk outcomes (Algorithm 4).
TRAPPED, ADVANCED, REACHED = "trapped", "advanced", "reached"

# Fraction of the K-neighbourhood radius beyond which prediction counts as extrapolation. The
# local fits are made over that radius; it is also 1.6-1.9 times the largest hole among
# uniform samples ((K / log P)^(1/N) for K = 20-100, P = 600-3000, N = 2-4), where half of it
# refused predictions inside holes of the explored region.
_RADIUS_FRACTION = 1.0
# Samples used to measure the K-neighbourhood radius (evenly spaced, so no randomness).
_RADIUS_PROBES = 256
# Nearest samples fitted together when a prediction needs a sample not yet fitted.
_PREFETCH = 16
# Samples drawn (and estimated in one batch) per refill of the random-state queue.
_DRAW_BATCH = 32
# A walk whose image error has not fallen by this many pixels in _STALL_STEPS steps is stuck.
_STALL_PX = 1e-3
_STALL_STEPS = 5


# ---------------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class UVSPlannerSettings:
    """Settings of the visual-motor planners (UVSBiRRT and the single-tree UVSRRT).

    Attributes
    ----------
    max_iterations : int
        K, the iterations of Algorithm 5 before giving up (status ``"failure"``).
    gain : float
        lambda of the UVS law ``dq = -lambda J^+ (s - s_rand)`` used by every walk step.
    max_step : float
        Largest joint change of one step (radians, infinity norm): the law's Delta t.
    max_image_step : float
        Largest predicted motion of a target point in one step (pixels), and half the largest
        motion relative to an obstacle vertex: an occlusion margin dips at most this much
        between two checked steps.
    extend_steps : int
        Steps of one extension before it returns ADVANCED (the horizon of Algorithm 4).
    epsilon : float
        REACHED tolerance: every feature point within this many pixels of the target image
        (and every joint within ``max_step``).
    zeta_fov, zeta_vov : float
        FOV and occlusion safety distances in pixels (the source's 10 px).
    joint_margin : float
        Joint limits are shrunk by this many radians for the JLIM check.
    k : int
        Neighbours of each per-sample robust estimate.
    estimator : str
        M-estimator of the robust fits (``"gm"``, ``"bw"``, ``"huber"``, ``"cauchy"``, ``"l1"``,
        ``"ls"``).
    n_transfer : int
        Nearest samples blended by the first-order transfer that predicts features.
    exploration_radius : float or None
        Prediction farther than this (radians, Euclidean) from every stored q is refused and
        the state counts as occupied. None: the median radius of the K-neighbourhoods (the
        scale of the local fits).
    metric : str
        Nearest-node metric: ``"visual_motor"`` (default), ``"joint"`` or ``"image"``.
    shortcut : bool
        Shorten the path after it is found; every shortcut is a checked UVS walk.
    shortcut_attempts : int
        Random shortcuts tried.
    goal_bias : float
        Single-tree UVSRRT only: probability of walking toward the goal instead of a sample.
    goal : GoalSettings
        Settings of the goal-state estimation used by :func:`plan` when no ``q_goal`` is given.
    """

    max_iterations: int = 2000
    gain: float = 0.5
    max_step: float = 0.05
    max_image_step: float = 5.0
    extend_steps: int = 40
    epsilon: float = 2.0
    zeta_fov: float = 10.0
    zeta_vov: float = 10.0
    joint_margin: float = 0.05
    k: int = 100
    estimator: str = "gm"
    n_transfer: int = 4
    exploration_radius: float | None = None
    metric: str = "visual_motor"
    shortcut: bool = True
    shortcut_attempts: int = 20
    goal_bias: float = 0.1
    goal: GoalSettings = field(default=None)  # type: ignore[assignment]  # set below

    def __post_init__(self) -> None:
        from uvsopt.planning.goal import GoalSettings

        for name in ("max_iterations", "extend_steps", "k", "n_transfer"):
            check_positive(getattr(self, name), name, integer=True)
        check_positive(self.shortcut_attempts, "shortcut_attempts", integer=True, allow_zero=True)
        for name in ("gain", "max_step", "max_image_step", "epsilon"):
            check_positive(getattr(self, name), name)
        for name in ("zeta_fov", "zeta_vov", "joint_margin"):
            check_positive(getattr(self, name), name, allow_zero=True)
        if self.exploration_radius is not None:
            check_positive(self.exploration_radius, "exploration_radius")
        check_choice(self.estimator, "estimator", sorted(ESTIMATORS))
        check_choice(self.metric, "metric", METRICS)
        if not isinstance(self.shortcut, bool):
            raise InputTypeError(f"shortcut must be a bool, got {type(self.shortcut).__name__}")
        check_positive(self.goal_bias, "goal_bias", allow_zero=True)
        if self.goal_bias > 1:
            raise InputError(f"goal_bias must be in [0, 1], got {self.goal_bias!r}")
        if self.goal is None:
            object.__setattr__(self, "goal", GoalSettings())
        elif not isinstance(self.goal, GoalSettings):
            raise InputTypeError(
                f"goal must be a uvsopt.planning.GoalSettings, got {type(self.goal).__name__}"
            )


# ---------------------------------------------------------------------------------- prediction


@dataclass(frozen=True)
class Prediction:
    """Features predicted at one joint vector from the databases.

    Attributes
    ----------
    q : ndarray, shape (N,)
    s : ndarray, shape (M,)
        Target features (pixels).
    J : ndarray, shape (M, N)
        Target Jacobian.
    s_obstacles : tuple of ndarray, each shape (M_k,)
        Each obstacle's features; NaN for a point the memory never tracked near q (out of
        view).
    J_obstacles : tuple of ndarray, each shape (M_k, N)
    nearest_distance : float
        Distance (radians) from q to the nearest stored joint vector.
    status : str
        ``"ok"``, ``"outside"`` (beyond the exploration radius: nothing is predicted) or
        ``"no_estimate"`` (the robust fits of the nearest samples failed).
    """

    q: Array
    s: Array
    J: Array
    s_obstacles: tuple[Array, ...]
    J_obstacles: tuple[Array, ...]
    nearest_distance: float
    status: str

    @property
    def ok(self) -> bool:
        """Whether the prediction is usable."""
        return self.status == "ok"


def _check_databases(
    target_db: Any, obstacle_dbs: Sequence[Any]
) -> tuple[VisualMotorDatabase, list[VisualMotorDatabase]]:
    if not isinstance(target_db, VisualMotorDatabase):
        raise InputTypeError(
            f"target_db must be a VisualMotorDatabase, got {type(target_db).__name__}"
        )
    if isinstance(obstacle_dbs, VisualMotorDatabase):
        raise InputTypeError("obstacle_dbs must be a sequence of databases; wrap one in a list")
    obstacles = list(obstacle_dbs)
    for i, db in enumerate(obstacles):
        if not isinstance(db, VisualMotorDatabase):
            raise InputTypeError(
                f"obstacle_dbs[{i}] must be a VisualMotorDatabase, got {type(db).__name__}"
            )
        if db.n_joints != target_db.n_joints or len(db) != len(target_db) or not np.array_equal(
            db.q, target_db.q
        ):
            raise InputError(
                f"obstacle_dbs[{i}] must be aligned on q with target_db (the same joint "
                f"readings in the same order, docs/method.md section 2), got {len(db)} samples of "
                f"{db.n_joints} joints against {len(target_db)} of {target_db.n_joints}; build "
                "both from the same readings"
            )
        if db.n_features < 4:
            raise InputError(
                f"obstacle_dbs[{i}] must hold at least 2 image points (a line), got "
                f"{db.n_features} features"
            )
    if target_db.n_features % 2:
        raise InputError(
            f"target_db must hold [u1, v1, u2, v2, ...] (an even number of features), got "
            f"{target_db.n_features}"
        )
    if len(target_db) < 2:
        raise InputError(f"target_db must hold at least 2 samples, got {len(target_db)}")
    return target_db, obstacles


class FeaturePredictor:
    """Target and obstacle features at any joint vector, predicted from the databases alone.

    A snapshot of the databases when it is built: samples added later are not seen (build a
    new predictor after the memory grew).

    The batched robust fit's last bits depend on which samples share a batch, so a predictor
    whose cache was filled by other queries first predicts the same to rounding (about 1e-12
    px), not to the bit; a fresh predictor given the same queries repeats them exactly.

    Parameters
    ----------
    target_db : VisualMotorDatabase
        D_T: joint readings (P, N) and target features (P, M).
    obstacle_dbs : sequence of VisualMotorDatabase
        One per obstacle, aligned on q with ``target_db`` (same readings, same order).
    k : int
        Neighbours of each per-sample robust estimate.
    estimator : str
        M-estimator of the robust fits.
    n_transfer : int
        Nearest samples blended by the first-order transfer.
    exploration_radius : float or None
        Refusal distance (radians); None: the median K-neighbourhood radius.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> Q = rng.uniform(-1, 1, (400, 2))
    >>> A = np.array([[100.0, 20.0], [-30.0, 90.0]])
    >>> db = VisualMotorDatabase(2, 2)
    >>> db.extend(Q, 300 + Q @ A.T)
    400
    >>> pred = FeaturePredictor(db, k=20).predict([0.1, -0.2])
    >>> pred.s.round(6).tolist(), pred.J.round(6).tolist()
    ([306.0, 279.0], [[100.0, 20.0], [-30.0, 90.0]])
    """

    def __init__(
        self,
        target_db: VisualMotorDatabase,
        obstacle_dbs: Sequence[VisualMotorDatabase] = (),
        *,
        k: int = 100,
        estimator: str = "gm",
        n_transfer: int = 4,
        exploration_radius: float | None = None,
    ) -> None:
        target_db, obstacles = _check_databases(target_db, obstacle_dbs)
        check_positive(k, "k", integer=True)
        check_choice(estimator, "estimator", sorted(ESTIMATORS))
        check_positive(n_transfer, "n_transfer", integer=True)
        if exploration_radius is not None:
            check_positive(exploration_radius, "exploration_radius")
        self._q = np.array(target_db.q, dtype=np.float64)
        self._raw = np.hstack([target_db.s] + [db.s for db in obstacles]).astype(np.float64)
        self._m = target_db.n_features
        widths = [db.n_features for db in obstacles]
        self._bounds = np.cumsum([self._m, *widths])
        self._P, self._N = self._q.shape
        self._k = int(min(k, self._P - 1))
        self._estimator = estimator
        self._n_query = int(min(n_transfer + 1, self._P))
        self._n_use = int(min(n_transfer, self._P))
        self._kdtree = cKDTree(self._q)
        M_all = self._raw.shape[1]
        self._done = np.zeros(self._P, dtype=bool)
        self._ok = np.zeros(self._P, dtype=bool)
        self._s = np.full((self._P, M_all), np.nan)
        self._J = np.full((self._P, M_all, self._N), np.nan)
        self._radius = (
            float(exploration_radius)
            if exploration_radius is not None
            else self._default_radius()
        )

    def _default_radius(self) -> float:
        probes = np.unique(np.linspace(0, self._P - 1, min(self._P, _RADIUS_PROBES)).astype(int))
        kq = min(self._k + 1, self._P)
        d, _ = self._kdtree.query(self._q[probes], k=kq)
        d = np.asarray(d).reshape(probes.size, -1)
        return float(_RADIUS_FRACTION * np.median(d[:, -1]))

    # -------------------------------------------------------------- properties

    @property
    def n_joints(self) -> int:
        """N."""
        return self._N

    @property
    def n_features(self) -> int:
        """M, the target's features."""
        return self._m

    @property
    def obstacle_widths(self) -> tuple[int, ...]:
        """Features of each obstacle."""
        return tuple(int(w) for w in np.diff(self._bounds))

    @property
    def n_samples(self) -> int:
        """P, the stored samples."""
        return self._P

    @property
    def exploration_radius(self) -> float:
        """Refusal distance in radians."""
        return self._radius

    @property
    def q(self) -> Array:
        """The stored joint vectors, (P, N), read-only."""
        view = self._q.view()
        view.flags.writeable = False
        return view

    @property
    def readings(self) -> Array:
        """The stored features, target then obstacles, (P, M + sum M_k), read-only."""
        view = self._raw.view()
        view.flags.writeable = False
        return view

    def split(self, f: Array) -> tuple[Array, tuple[Array, ...]]:
        """Split features (..., M + sum M_k) into the target's and each obstacle's."""
        parts = np.split(f, self._bounds[:-1], axis=-1)
        return parts[0], tuple(parts[1:])

    # -------------------------------------------------------------- per-sample estimates

    def precompute(self, batch: int = 512) -> None:
        """Estimate every sample now (otherwise each is estimated the first time it is needed)."""
        check_positive(batch, "batch", integer=True)
        todo = np.flatnonzero(~self._done)
        for start in range(0, todo.size, batch):
            self._compute(todo[start : start + batch])

    def sample_estimates(self, idx: Any) -> tuple[Array, Array, NDArray[np.bool_]]:
        """Robust features and Jacobians of stored samples.

        Parameters
        ----------
        idx : array_like of int, shape (B,)
            Sample indices.

        Returns
        -------
        s : ndarray, shape (B, M + sum M_k)
            Readings with outlier and lost points replaced.
        J : ndarray, shape (B, M + sum M_k, N)
        ok : ndarray of bool, shape (B,)
            Whether the fit succeeded (else ``s`` and ``J`` are not to be used).
        """
        idx = np.asarray(idx)
        if idx.ndim != 1 or not (idx.size == 0 or np.issubdtype(idx.dtype, np.integer)):
            raise InputTypeError(f"idx must be a 1-D array of sample indices, got {idx.dtype}")
        if idx.size and (idx.min() < 0 or idx.max() >= self._P):
            raise InputError(f"idx must lie in [0, {self._P}), got [{idx.min()}, {idx.max()}]")
        self._ensure(idx)
        return self._s[idx].copy(), self._J[idx].copy(), self._ok[idx].copy()

    def _ensure(self, idx: IntArray) -> None:
        if not self._done[idx].all():
            self._compute(np.unique(idx[~self._done[idx]]))

    def _compute(self, idx: IntArray) -> None:
        """The robust K+1 fit at each sample of ``idx`` from its K nearest *other* samples."""
        B, k = idx.size, self._k
        _, nb = self._kdtree.query(self._q[idx], k=k + 1)
        nb = np.asarray(nb).reshape(B, k + 1)
        # Drop the sample itself (or, for an exact duplicate ranked first, the farthest).
        keep = nb != idx[:, None]
        keep[~(~keep).any(axis=1), -1] = False
        nb = nb[keep].reshape(B, k)
        est = local_estimate_batch(
            self._q[idx], self._raw[idx], self._q[nb], self._raw[nb],
            estimator=self._estimator, pointwise=True,
        )
        # The fit's status is its worst point's, and a failed point's rows are NaN. A sample is
        # usable when every *target* point was fitted; an obstacle point that (almost) no
        # neighbour tracked -- out of view -- stays NaN and counts as untracked.
        m = self._m
        ok = np.isfinite(est.s[:, :m]).all(axis=1) & np.isfinite(est.J[:, :m]).all(axis=(1, 2))
        self._s[idx] = est.s
        self._J[idx] = est.J
        self._ok[idx] = ok
        self._done[idx] = True
        logger.debug("estimated %d samples (%d failed)", B, int((~self._ok[idx]).sum()))

    # -------------------------------------------------------------- prediction

    def predict(self, q: Any) -> Prediction:
        """Features and Jacobians at ``q`` (N,) by first-order transfer from the nearest samples."""
        q = as_array(q, "q", shape=(self._N,))
        out, d1, status = self._predict(q)
        M_all = self._raw.shape[1]
        f, J = out if out is not None else (np.full(M_all, np.nan), np.full((M_all, self._N),
                                                                              np.nan))
        s, s_obs = self.split(f)
        Js, J_obs = self.split(J.T)
        return Prediction(
            q=q.copy(), s=s, J=Js.T.copy(), s_obstacles=s_obs,
            J_obstacles=tuple(Jo.T.copy() for Jo in J_obs), nearest_distance=d1, status=status,
        )

    def _predict(self, q: Array) -> tuple[tuple[Array, Array] | None, float, str]:
        d, idx = self._kdtree.query(q, k=self._n_query)
        d, idx = np.atleast_1d(d), np.atleast_1d(idx)
        d1 = float(d[0])
        if d1 > self._radius:
            return None, d1, "outside"
        if not self._done[idx].all():
            # Walks move on to the neighbouring samples: fitting them in the same batch costs
            # about half as much per sample as fitting them one at a time.
            _, wide = self._kdtree.query(q, k=min(_PREFETCH, self._P))
            self._ensure(np.concatenate([idx, np.atleast_1d(wide)]))
        ok = self._ok[idx]
        if d1 == 0.0 and ok[0]:
            return (self._s[idx[0]].copy(), self._J[idx[0]].copy()), d1, "ok"
        n = self._n_use
        use, du, oku = idx[:n], d[:n], ok[:n]
        if not oku.any():
            return None, d1, "no_estimate"
        R = float(d[-1]) if d.size > n else float(d[-1]) * (1.0 + 1e-9) + 1e-300
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(oku, ((R - du) / (R * du)) ** 2, 0.0)
        w = np.where(np.isfinite(w), w, 0.0)
        if not w.sum() > 0.0:
            # Every usable sample ties at R: no distance information, equal weights.
            w = oku.astype(np.float64)
        # Only weighted samples take part: a failed sample's NaNs survive a zero weight.
        keep = w > 0
        use, w = use[keep], w[keep]
        Ju = self._J[use]
        Fu = self._s[use] + np.einsum("jmn,jn->jm", Ju, q - self._q[use])  # (n, M_all)
        if np.isfinite(Fu).all():
            w /= w.sum()
            return (w @ Fu, np.einsum("j,jmn->mn", w, Ju)), d1, "ok"
        # Some obstacle point is untracked at some of the samples: blend each feature over the
        # samples that know it, NaN where none does (the target's are known at every ok sample).
        Wf = np.where(np.isfinite(Fu), w[:, None], 0.0)
        tot = Wf.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            f = np.where(tot > 0, (Wf * np.nan_to_num(Fu)).sum(axis=0) / tot, np.nan)
            J = np.einsum("jm,jmn->mn", Wf, np.nan_to_num(Ju)) / tot[:, None]
        J[~(tot > 0)] = np.nan
        return (f, J), d1, "ok"


# ---------------------------------------------------------------------------------- the space


class _State(NamedTuple):
    """A visual-motor state: joints (N,), all features (M + sum M_k,), all Jacobians."""

    q: Array
    f: Array
    J: Array


@dataclass(frozen=True)
class StateCheck:
    """Whether a joint vector is a valid (free) planning state, and why not.

    Attributes
    ----------
    valid : bool
    reason : str
        ``"free"``, ``"outside"`` (beyond the exploration radius), ``"no_estimate"``,
        ``"untracked"`` (a predicted target feature is undefined), ``"jlim"``, ``"fov"``,
        ``"vov"`` (the first violated, in this order). An obstacle with an undefined predicted
        vertex (out of view wherever the memory looked) is not checked, as in
        :func:`uvsopt.constraints.violations`, when its known vertices all lie outside the
        image (grown by ``zeta_vov``); otherwise the state is ``"untracked"``.
    prediction : Prediction
    violations : Violations or None
        None when nothing could be predicted.
    """

    valid: bool
    reason: str
    prediction: Prediction
    violations: Violations | None


class VisualMotorSpace:
    """The planning space: predicted features at any q and the JLIM / FOV / VOV checks.

    Parameters
    ----------
    predictor : FeaturePredictor
    q_lower, q_upper : array_like, shape (N,)
        Joint limits (radians).
    image_size : array_like, shape (2,)
        ``(width, height)`` in pixels.
    zeta_fov, zeta_vov : float
        Safety distances (pixels).
    joint_margin : float
        Joint limits shrunk by this for JLIM (radians).
    """

    def __init__(
        self,
        predictor: FeaturePredictor,
        q_lower: Any,
        q_upper: Any,
        image_size: Any,
        *,
        zeta_fov: float = 10.0,
        zeta_vov: float = 10.0,
        joint_margin: float = 0.05,
    ) -> None:
        if not isinstance(predictor, FeaturePredictor):
            raise InputTypeError(
                f"predictor must be a FeaturePredictor, got {type(predictor).__name__}"
            )
        N = predictor.n_joints
        self.predictor = predictor
        self.q_lower = as_array(q_lower, "q_lower", shape=(N,), copy=True)
        self.q_upper = as_array(q_upper, "q_upper", shape=(N,), copy=True)
        if not (self.q_lower < self.q_upper).all():
            raise InputError(
                f"q_lower must be < q_upper for every joint, got {self.q_lower.tolist()} and "
                f"{self.q_upper.tolist()}"
            )
        size = as_array(image_size, "image_size", shape=(2,))
        if (size <= 0).any():
            raise InputError(f"image_size must be (width, height) > 0 pixels, got {size.tolist()}")
        self.image_size = (float(size[0]), float(size[1]))
        self.zeta_fov = float(check_positive(zeta_fov, "zeta_fov", allow_zero=True))
        self.zeta_vov = float(check_positive(zeta_vov, "zeta_vov", allow_zero=True))
        self.joint_margin = float(check_positive(joint_margin, "joint_margin", allow_zero=True))
        if not (2 * self.joint_margin < self.q_upper - self.q_lower).all():
            raise InputError(
                f"joint_margin must be less than half of every joint's range, got "
                f"{self.joint_margin!r}"
            )
        # Free/occupied label of every stored sample: -1 unknown, 0 free, 1 occupied.
        self._label = np.full(predictor.n_samples, -1, dtype=np.int8)

    @classmethod
    def from_databases(
        cls,
        target_db: VisualMotorDatabase,
        obstacle_dbs: Sequence[VisualMotorDatabase],
        q_lower: Any,
        q_upper: Any,
        image_size: Any,
        settings: UVSPlannerSettings | None = None,
    ) -> VisualMotorSpace:
        """Build the predictor and the space with the settings' k, estimator, radius and margins."""
        settings = _check_settings(settings)
        predictor = FeaturePredictor(
            target_db, obstacle_dbs, k=settings.k, estimator=settings.estimator,
            n_transfer=settings.n_transfer, exploration_radius=settings.exploration_radius,
        )
        return cls(
            predictor, q_lower, q_upper, image_size, zeta_fov=settings.zeta_fov,
            zeta_vov=settings.zeta_vov, joint_margin=settings.joint_margin,
        )

    @property
    def n_joints(self) -> int:
        """N."""
        return self.predictor.n_joints

    # -------------------------------------------------------------- checks

    def _violations(self, q: Array, f: Array) -> Violations:
        s, obstacles = self.predictor.split(f)
        return violations(
            s, obstacles, self.image_size, self.zeta_fov, self.zeta_vov,
            q=q, lower=self.q_lower, upper=self.q_upper, joint_margin=self.joint_margin,
        )

    def _partly_seen(self, obstacles: Sequence[Array]) -> bool:
        """Whether an obstacle has an unknown vertex while a known one is near the image.

        An obstacle the memory cannot fully predict at q was out of view around q in the
        readings; violations() leaves it unchecked. That is safe only when what is known of it
        lies outside the image (grown by zeta_vov): otherwise part of it may be in view and
        its occlusion cannot be checked.
        """
        w, h, z = self.image_size[0], self.image_size[1], self.zeta_vov
        for s_o in obstacles:
            uv = s_o.reshape(-1, 2)
            known = np.isfinite(uv).all(axis=1)
            if known.all():
                continue
            u, v = uv[known, 0], uv[known, 1]
            if ((u > -z) & (u < w + z) & (v > -z) & (v < h + z)).any():
                return True
        return False

    def _reason(self, v: Violations, obstacles: Sequence[Array],
                untracked_ok: bool = False) -> str:
        if v.n_untracked and not untracked_ok:
            return "untracked"
        if v.n_untracked_obstacles and self._partly_seen(obstacles):
            return "untracked"
        if v.jlim:
            return "jlim"
        if v.fov:
            return "fov"
        if v.vov:
            return "vov"
        return "free"

    def _state(self, q: Array) -> _State | None:
        """The valid state at q, or None (hot path of the planner: no input checks)."""
        out, _, _ = self.predictor._predict(q)
        if out is None:
            return None
        f, J = out
        if self._reason(self._violations(q, f), self.predictor.split(f)[1]) != "free":
            return None
        return _State(q, f, J)

    def check(self, q: Any) -> StateCheck:
        """Whether ``q`` (N,) is a free state, with the prediction and the violations."""
        pred = self.predictor.predict(q)
        if not pred.ok:
            return StateCheck(False, pred.status, pred, None)
        f = np.concatenate([pred.s, *pred.s_obstacles])
        v = self._violations(pred.q, f)
        reason = self._reason(v, pred.s_obstacles)
        return StateCheck(reason == "free", reason, pred, v)

    def is_valid(self, q: Any) -> bool:
        """Whether ``q`` (N,) is a free state (the OMPL state validity check)."""
        q = as_array(q, "q", shape=(self.n_joints,))
        return self._state(q) is not None

    def check_image(self, s: Any, q: Any) -> StateCheck:
        """Check a target image ``s`` (M,) (e.g. the goal image) with the obstacles predicted at q.

        Untracked (NaN) points of ``s`` are not checked (a goal image may miss a point).
        """
        pred = self.predictor.predict(q)
        if not pred.ok:
            return StateCheck(False, pred.status, pred, None)
        s = as_array(s, "s", shape=(self.predictor.n_features,), allow_nan=True)
        v = violations(
            s, pred.s_obstacles, self.image_size, self.zeta_fov, self.zeta_vov,
            q=pred.q, lower=self.q_lower, upper=self.q_upper, joint_margin=self.joint_margin,
        )
        reason = self._reason(v, pred.s_obstacles, untracked_ok=True)
        return StateCheck(reason == "free", reason, pred, v)

    # -------------------------------------------------------------- free / occupied samples

    def _label_samples(self, idx: IntArray) -> None:
        """Label samples occupied when their reading lost a target point, their reading or its
        robust version violates a constraint, or the robust fit of their target failed."""
        todo = idx[self._label[idx] < 0]
        if todo.size == 0:
            return
        todo = np.unique(todo)
        pred = self.predictor
        m = pred.n_features
        s_rob, _, ok = pred.sample_estimates(todo)
        raw = pred.readings[todo]
        q = pred.q[todo]
        for j, p in enumerate(todo):
            occupied = (
                not ok[j]
                or bool(np.isnan(raw[j, :m]).any())
                or self._violations(q[j], raw[j]).any
                or self._reason(self._violations(q[j], s_rob[j]), pred.split(s_rob[j])[1])
                != "free"
            )
            self._label[p] = 1 if occupied else 0

    def occupied(self, idx: Any = None) -> NDArray[np.bool_]:
        """Occupied labels of stored samples (all when ``idx`` is None), labelling as needed.

        Returns
        -------
        ndarray of bool, shape (P,) or (len(idx),)
        """
        P = self.predictor.n_samples
        rows = np.arange(P) if idx is None else np.asarray(idx, dtype=np.intp).reshape(-1)
        if rows.size and (rows.min() < 0 or rows.max() >= P):
            raise InputError(f"idx must lie in [0, {P}), got [{rows.min()}, {rows.max()}]")
        for start in range(0, rows.size, 512):
            self._label_samples(rows[start : start + 512])
        return self._label[rows] == 1

    def _free_sampler(self, rng: np.random.Generator) -> Callable[[], int | None]:
        """RANDOMSTATE: a function that draws a free sample's index (None when none is left)."""
        P = self.predictor.n_samples
        queue: list[int] = []

        def draw() -> int | None:
            while not queue:
                if (self._label >= 0).all() and not (self._label == 0).any():
                    return None
                cand = rng.integers(P, size=_DRAW_BATCH)
                self._label_samples(cand)
                queue.extend(int(p) for p in cand[self._label[cand] == 0][::-1])
            return queue.pop()

        return draw


def _check_settings(settings: Any) -> UVSPlannerSettings:
    if settings is None:
        return UVSPlannerSettings()
    if not isinstance(settings, UVSPlannerSettings):
        raise InputTypeError(
            f"settings must be a UVSPlannerSettings, got {type(settings).__name__}"
        )
    return settings


# ---------------------------------------------------------------------------------- the search


class _Tree:
    """A search tree of visual-motor states in growable arrays."""

    def __init__(self, root: _State, key: Callable[[Array, Array], Array], m: int) -> None:
        cap = 256
        N, M_all = root.J.shape[1], root.f.shape[0]
        self._key, self._m = key, m
        self.q = np.empty((cap, N))
        self.f = np.empty((cap, M_all))
        self.J = np.empty((cap, M_all, N))
        self.parent = np.empty(cap, dtype=np.intp)
        self.keys = np.empty((cap, key(root.q, root.f[:m]).size))
        self.n = 0
        self.add(root, -1)

    def add(self, st: _State, parent: int) -> int:
        if self.n == self.q.shape[0]:
            for name in ("q", "f", "J", "parent", "keys"):
                old = getattr(self, name)
                new = np.empty((2 * old.shape[0],) + old.shape[1:], dtype=old.dtype)
                new[: self.n] = old[: self.n]
                setattr(self, name, new)
        i = self.n
        self.q[i], self.f[i], self.J[i], self.parent[i] = st.q, st.f, st.J, parent
        self.keys[i] = self._key(st.q, st.f[: self._m])
        self.n = i + 1
        return i

    def state(self, i: int) -> _State:
        return _State(self.q[i], self.f[i], self.J[i])

    def nearest(self, q: Array, s: Array) -> int:
        """The node nearest to the state (q, s) (s: target features) in the tree's metric."""
        diff = self.keys[: self.n] - self._key(q, s)
        return int(np.argmin(np.einsum("ij,ij->i", diff, diff)))

    def branch(self, i: int) -> list[int]:
        """Node indices from the root to node i."""
        out = []
        while i >= 0:
            out.append(i)
            i = int(self.parent[i])
        return out[::-1]


def _walk(
    space: VisualMotorSpace,
    start: _State,
    s_target: Array,
    q_target: Array,
    settings: UVSPlannerSettings,
    max_steps: int,
) -> tuple[str, list[_State]]:
    """EXTENDUVSRRT's inner loop: UVS steps from ``start`` toward the image ``s_target``.

    Returns the outcome and the valid states reached (not including ``start``): REACHED when
    within epsilon of ``s_target`` (and ``max_step`` of ``q_target``), TRAPPED when the next
    step violated a constraint, ADVANCED when the horizon ended or the walk stalled.
    """
    M = space.predictor.n_features
    eps, joint_tol = settings.epsilon, settings.max_step
    states: list[_State] = []
    st = start
    best, since = np.inf, 0
    for _ in range(max_steps + 1):
        s, J = st.f[:M], st.J[:M]
        e = (s - s_target).reshape(-1, 2)
        err = float(np.sqrt(np.einsum("ij,ij->i", e, e)).max())
        if err <= eps and float(np.max(np.abs(st.q - q_target))) <= joint_tol:
            return REACHED, states
        if len(states) == max_steps:
            break
        if err < best - _STALL_PX:
            best, since = err, 0
        else:
            since += 1
            if since >= _STALL_STEPS:
                break
        dq = uvs_step(J, s, s_target, settings.gain, max_step=settings.max_step)
        dq *= _image_step_scale(st.J @ dq, M, settings.max_image_step)
        if not np.abs(dq).max() > 1e-12:
            break
        nxt = space._state(st.q + dq)
        if nxt is None:
            return TRAPPED, states
        states.append(nxt)
        st = nxt
    return ADVANCED, states


def _image_step_scale(motion: Array, m: int, max_image_step: float) -> float:
    """Scale (<= 1) of a step whose predicted feature motion is ``motion`` (M + sum M_k,).

    Target points move at most ``max_image_step`` and relative to every obstacle vertex at
    most ``2 max_image_step``: an occlusion margin depends on the relative motion only, and
    bounding that instead of the obstacle's own motion keeps steps long when the obstacle's
    image moves with the target's.
    """
    pts = motion.reshape(-1, 2)
    target = pts[: m // 2]
    peak = float(np.sqrt(np.einsum("ij,ij->i", target, target)).max())
    scale = max_image_step / peak if peak > max_image_step else 1.0
    obstacle = pts[m // 2 :]
    obstacle = obstacle[np.isfinite(obstacle).all(axis=1)]
    if obstacle.shape[0]:
        rel = (target[:, None, :] - obstacle[None, :, :]).reshape(-1, 2)
        peak_rel = float(np.sqrt(np.einsum("ij,ij->i", rel, rel)).max())
        if peak_rel * scale > 2.0 * max_image_step:
            scale = 2.0 * max_image_step / peak_rel
    return scale


def _length(space: VisualMotorSpace, states: Sequence[_State], key_scale: float) -> float:
    """Visual-motor length of a chain of states (pixels), the shortcut's objective."""
    M = space.predictor.n_features
    if len(states) < 2:
        return 0.0
    s = np.array([st.f[:M] for st in states])
    q = np.array([st.q for st in states])
    ds = np.diff(s, axis=0)
    dq = np.diff(q, axis=0) * key_scale
    return float(np.sqrt(np.einsum("ij,ij->i", ds, ds) + np.einsum("ij,ij->i", dq, dq)).sum())


@dataclass
class _Outcome:
    status: str
    path: list[_State]
    trees: list[tuple[_Tree, str]]
    iterations: int
    raw_waypoints: int
    search_time: float
    shortcut_time: float


def _search(
    space: VisualMotorSpace,
    q_start: Array,
    q_goal: Array,
    settings: UVSPlannerSettings,
    rng: np.random.Generator,
    should_stop: Callable[[], bool],
    bidirectional: bool,
) -> _Outcome:
    """Algorithm 5 (bidirectional, with swap) or a goal-biased single-tree RRT, then shortcuts."""
    t0 = time.perf_counter()

    def done(status: str, trees: list[tuple[_Tree, str]], it: int,
             path: list[_State] | None = None) -> _Outcome:
        return _Outcome(status, path or [], trees, it, len(path or []),
                        time.perf_counter() - t0, 0.0)

    start = space._state(q_start)
    if start is None:
        return done("invalid_start", [], 0)
    goal = space._state(q_goal)
    if goal is None:
        return done("invalid_goal", [], 0)

    M, N = space.predictor.n_features, space.n_joints
    c = float(np.linalg.norm(start.J[:M]) / np.sqrt(N))
    if settings.metric == "visual_motor":
        def key(q: Array, s: Array) -> Array:
            return np.concatenate([s, c * q])
    elif settings.metric == "joint":
        def key(q: Array, s: Array) -> Array:
            return q
    else:
        def key(q: Array, s: Array) -> Array:
            return s

    t_start = _Tree(start, key, M)
    trees: list[tuple[_Tree, str]] = [(t_start, "start")]
    if bidirectional:
        trees.append((_Tree(goal, key, M), "goal"))
    draw = space._free_sampler(rng)

    def extend(tree: _Tree, s_target: Array, q_target: Array) -> tuple[str, int]:
        near = tree.nearest(q_target, s_target)
        outcome, states = _walk(space, tree.state(near), s_target, q_target, settings,
                                settings.extend_steps)
        last = near
        for st in states:
            last = tree.add(st, last)
        return outcome, last if states or outcome == REACHED else -1

    ta, tb = trees[0][0], trees[-1][0]
    for it in range(1, settings.max_iterations + 1):
        if should_stop():
            return done("timeout", trees, it - 1)
        if not bidirectional and rng.random() < settings.goal_bias:
            p = None
        else:
            p = draw()
            if p is None:
                logger.info("every stored sample is occupied: nothing to plan through")
                return done("failure", trees, it)
        if bidirectional:
            _, new_a = extend(ta, space.predictor._s[p, :M], space.predictor._q[p])
            if new_a >= 0:
                outcome, new_b = extend(tb, ta.f[new_a, :M], ta.q[new_a])
                if outcome == REACHED:
                    a_nodes, b_nodes = ta.branch(new_a), tb.branch(new_b)
                    if ta is t_start:
                        path = [ta.state(i) for i in a_nodes] + [
                            tb.state(i) for i in reversed(b_nodes)
                        ]
                    else:
                        path = [tb.state(i) for i in b_nodes] + [
                            ta.state(i) for i in reversed(a_nodes)
                        ]
                    return _finish(space, path, trees, it, settings, rng, should_stop, t0, c)
            ta, tb = tb, ta
        else:
            if p is None:
                s_t, q_t = goal.f[:M], goal.q
            else:
                s_t, q_t = space.predictor._s[p, :M], space.predictor._q[p]
            outcome, new = extend(t_start, s_t, q_t)
            if new >= 0:
                e = (t_start.f[new, :M] - goal.f[:M]).reshape(-1, 2)
                close = float(np.sqrt(np.einsum("ij,ij->i", e, e)).max()) <= settings.epsilon
                if close and float(np.max(np.abs(t_start.q[new] - goal.q))) <= settings.max_step:
                    path = [t_start.state(i) for i in t_start.branch(new)] + [goal]
                    return _finish(space, path, trees, it, settings, rng, should_stop, t0, c)
    return done("failure", trees, settings.max_iterations)


def _finish(
    space: VisualMotorSpace,
    path: list[_State],
    trees: list[tuple[_Tree, str]],
    iterations: int,
    settings: UVSPlannerSettings,
    rng: np.random.Generator,
    should_stop: Callable[[], bool],
    t0: float,
    key_scale: float,
) -> _Outcome:
    t_search = time.perf_counter() - t0
    raw = len(path)
    if settings.shortcut and settings.shortcut_attempts:
        path = _shortcut(space, path, settings, rng, should_stop, key_scale)
    return _Outcome("exact_solution", path, trees, iterations, raw, t_search,
                    time.perf_counter() - t0 - t_search)


def _shortcut(
    space: VisualMotorSpace,
    path: list[_State],
    settings: UVSPlannerSettings,
    rng: np.random.Generator,
    should_stop: Callable[[], bool],
    key_scale: float,
) -> list[_State]:
    """Random shortcuts, each a checked UVS walk from waypoint i to waypoint j's image."""
    M = space.predictor.n_features
    for _ in range(settings.shortcut_attempts):
        if len(path) < 3 or should_stop():
            break
        i, j = sorted(int(x) for x in rng.choice(len(path), size=2, replace=False))
        if j - i < 2:
            continue
        outcome, states = _walk(space, path[i], path[j].f[:M], path[j].q, settings, j - i - 1)
        if outcome != REACHED:
            continue
        new = [path[i], *states, path[j]]
        if _length(space, new, key_scale) < _length(space, path[i : j + 1], key_scale):
            path = path[: i + 1] + states + path[j:]
    return path


# ---------------------------------------------------------------------------------- results


@dataclass(frozen=True)
class Plan:
    """A visual-motor plan: waypoints the servo can follow without new estimation.

    Attributes
    ----------
    status : str
        One of ``PLAN_STATUSES``: ``"exact_solution"``, ``"timeout"``, ``"failure"``,
        ``"invalid_start"``, ``"invalid_goal"``.
    q : ndarray, shape (W, N)
        Joint waypoints from start to goal (empty without a solution).
    s : ndarray, shape (W, M)
        Predicted target features at each waypoint.
    J : ndarray, shape (W, M, N)
        Target Jacobian at each waypoint.
    s_obstacles : tuple of ndarray, each shape (W, M_k)
        Predicted features of each obstacle (NaN where out of view, see :class:`Prediction`).
    J_obstacles : tuple of ndarray, each shape (W, M_k, N)
    q_goal : ndarray, shape (N,), or None
        The goal joint vector planned to (estimated or given).
    planning_time : float
        Seconds of search and shortcutting.
    search_time, shortcut_time : float
        The two parts of ``planning_time``.
    iterations : int
        Iterations of the search loop.
    tree_sizes : tuple of int
        Nodes of the start tree and of the goal tree (0 for the single-tree planner).
    raw_waypoints : int
        Waypoints before shortcutting.
    trees : tuple of (ndarray (n, N), ndarray (n,) of int)
        Each tree's node joint vectors and parent indices (-1 for the root), start tree first.
    planner : str
        ``"UVSBiRRT"`` or ``"UVSRRT"``.
    goal : GoalEstimate or None
        The goal-state estimate when :func:`plan` estimated ``q_goal``.
    total_time : float
        Seconds of the whole call (goal estimation, setup and planning) for :func:`plan`;
        ``planning_time`` for a bare planner run.
    """

    status: str
    q: Array
    s: Array
    J: Array
    s_obstacles: tuple[Array, ...]
    J_obstacles: tuple[Array, ...]
    q_goal: Array | None
    planning_time: float
    search_time: float
    shortcut_time: float
    iterations: int
    tree_sizes: tuple[int, int]
    raw_waypoints: int
    trees: tuple[tuple[Array, IntArray], ...]
    planner: str
    goal: GoalEstimate | None = None
    total_time: float = 0.0

    @property
    def solved(self) -> bool:
        """Whether a path was found."""
        return self.status == "exact_solution"

    @property
    def n_waypoints(self) -> int:
        """W."""
        return int(self.q.shape[0])


def _make_plan(
    space: VisualMotorSpace, out: _Outcome, q_goal: Array | None, planner: str
) -> Plan:
    pred = space.predictor
    N = pred.n_joints
    M_all = pred.n_features + sum(pred.obstacle_widths)
    if out.path:
        q = np.array([st.q for st in out.path])
        f = np.array([st.f for st in out.path])
        J = np.array([st.J for st in out.path])
    else:
        q, f, J = np.empty((0, N)), np.empty((0, M_all)), np.empty((0, M_all, N))
    s, s_obs = pred.split(f)
    Jt = np.swapaxes(J, 1, 2)
    Js, J_obs = pred.split(Jt)
    sizes = [t.n for t, _ in out.trees] + [0, 0]
    return Plan(
        status=out.status,
        q=q,
        s=s,
        J=np.swapaxes(Js, 1, 2).copy(),
        s_obstacles=s_obs,
        J_obstacles=tuple(np.swapaxes(x, 1, 2).copy() for x in J_obs),
        q_goal=None if q_goal is None else np.array(q_goal, dtype=np.float64),
        planning_time=out.search_time + out.shortcut_time,
        search_time=out.search_time,
        shortcut_time=out.shortcut_time,
        iterations=out.iterations,
        tree_sizes=(int(sizes[0]), int(sizes[1])),
        raw_waypoints=out.raw_waypoints,
        trees=tuple((t.q[: t.n].copy(), t.parent[: t.n].copy()) for t, _ in out.trees),
        planner=planner,
        total_time=out.search_time + out.shortcut_time,
    )


# ---------------------------------------------------------------------------------- OMPL planners


class UVSBiRRT(ob.Planner):
    """UVSBiRRT (Algorithm 5) as an OMPL planner over a joint-space ``RealVectorStateSpace``.

    Runs under ``og.SimpleSetup`` with a standard problem definition (one start state, a
    ``GoalState``), honours the ``PlannerTerminationCondition``, adds the path to the problem
    definition and reports both trees through :meth:`getPlannerData`. The full result, with the
    features and Jacobians of every waypoint, is :attr:`result` after :meth:`solve`.

    Parameters
    ----------
    si : ompl.base.SpaceInformation
        Of a ``RealVectorStateSpace`` with one dimension per joint.
    space : VisualMotorSpace
        Predictions and constraint checks (the databases, limits and image size).
    settings : UVSPlannerSettings, optional
        Search settings (the constraint margins of ``space`` are the ones checked).
    rng : Generator, int or None
        An int seed makes every :meth:`solve` repeat the same search.
    name : str, optional
        The OMPL planner name.

    Notes
    -----
    Call ``planner.getPlannerData(data)`` on the planner itself: ``SimpleSetup.getPlannerData``
    crashes with Python planners in OMPL 2.0.1 (see :mod:`uvsopt.planning.ompl_adapter`).
    """

    _bidirectional = True
    _default_name = "UVSBiRRT"

    def __init__(
        self,
        si: ob.SpaceInformation,
        space: VisualMotorSpace,
        settings: UVSPlannerSettings | None = None,
        *,
        rng: np.random.Generator | int | None = None,
        name: str | None = None,
    ) -> None:
        super().__init__(si, name or self._default_name)
        if not isinstance(space, VisualMotorSpace):
            raise InputTypeError(f"space must be a VisualMotorSpace, got {type(space).__name__}")
        if si.getStateDimension() != space.n_joints:
            raise InputError(
                f"si must have one dimension per joint ({space.n_joints}), got "
                f"{si.getStateDimension()}"
            )
        self.space = space
        self.settings = _check_settings(settings)
        as_rng(rng)  # fail early on a bad rng
        self._rng = rng
        self.result: Plan | None = None
        self._trees: list[tuple[Array, IntArray, int, str]] = []

    def _generator(self) -> np.random.Generator:
        if isinstance(self._rng, np.random.Generator):
            return self._rng
        return np.random.default_rng(self._rng)

    def solve(self, ptc: ob.PlannerTerminationCondition) -> ob.PlannerStatus:
        """Plan from the problem's start state to its goal state (called by SimpleSetup)."""
        self.result, self._trees = None, []
        N = self.space.n_joints
        pdef = self.getProblemDefinition()
        goal = pdef.getGoal()
        if not isinstance(goal, ob.GoalState):
            logger.error("%s needs a GoalState goal, got %s", self.getName(),
                         type(goal).__name__)
            return ob.PlannerStatus(ob.PlannerStatus.UNRECOGNIZED_GOAL_TYPE)
        q_goal = oa.state_values(goal.getState(), N)
        # nextStart() skips start states that fail the validity checker.
        st = self.getPlannerInputStates().nextStart()
        if st is None:
            out = _Outcome("invalid_start", [], [], 0, 0, 0.0, 0.0)
        else:
            out = _search(self.space, oa.state_values(st, N), q_goal, self.settings,
                          self._generator(), ptc.eval, self._bidirectional)
        self.result = _make_plan(self.space, out, q_goal, self.getName())
        self._trees = [
            (t.q[: t.n].copy(), t.parent[: t.n].copy(), k + 1, role)
            for k, (t, role) in enumerate(out.trees)
        ]
        if out.status == "exact_solution":
            si = self.getSpaceInformation()
            try:
                pdef.addSolutionPath(oa.path_from_waypoints(si, self.result.q))
            except (RuntimeError, ValueError, TypeError) as e:
                raise SolverError(f"OMPL refused the solution path: {e}") from e
        logger.info("%s: %s after %d iterations, %.3f s, trees %s", self.getName(), out.status,
                    out.iterations, self.result.planning_time, self.result.tree_sizes)
        return ob.PlannerStatus(oa.OMPL_STATUS[out.status])

    def getPlannerData(self, data: ob.PlannerData) -> None:  # noqa: N802 (OMPL's name)
        """Add the trees of the last solve: vertices tagged 1 (start tree) and 2 (goal tree)."""
        oa.fill_planner_data(data, self.getSpaceInformation(), self._trees)

    def clear(self) -> None:
        """Forget the last search (trees and result)."""
        super().clear()
        self.result = None
        self._trees = []


class UVSRRT(UVSBiRRT):
    """Single-tree RRT with the same UVS extension and a goal bias (the comparison baseline).

    Same parameters as :class:`UVSBiRRT`; ``settings.goal_bias`` is the probability of walking
    toward the goal's image instead of a random free sample.
    """

    _bidirectional = False
    _default_name = "UVSRRT"


# ---------------------------------------------------------------------------------- one call


def plan(
    target_db: VisualMotorDatabase,
    obstacle_dbs: Sequence[VisualMotorDatabase],
    q_start: Any,
    s_goal: Any,
    q_lower: Any,
    q_upper: Any,
    image_size: Any,
    settings: UVSPlannerSettings | None = None,
    q_goal: Any = None,
    *,
    algorithm: str = "uvsbirrt",
    time_limit: float = 10.0,
    rng: np.random.Generator | int | None = None,
    space: VisualMotorSpace | None = None,
) -> Plan:
    """Plan an occlusion-, FOV- and joint-limit-free path to a goal image from memory alone.

    Estimates the goal joints by virtual visual servoing (unless ``q_goal`` is given), sets up
    ``og.SimpleSetup`` with the planner, solves within ``time_limit`` and releases the OMPL
    objects.

    Parameters
    ----------
    target_db : VisualMotorDatabase
        D_T.
    obstacle_dbs : sequence of VisualMotorDatabase
        One per obstacle, aligned on q with ``target_db``.
    q_start : array_like, shape (N,)
        Current joints.
    s_goal : array_like, shape (M,)
        Goal image of the target (pixels; NaN for an untracked point).
    q_lower, q_upper : array_like, shape (N,)
        Joint limits.
    image_size : array_like, shape (2,)
        ``(width, height)`` in pixels.
    settings : UVSPlannerSettings, optional
    q_goal : array_like, shape (N,), optional
        Goal joints, when known; otherwise estimated from ``s_goal``.
    algorithm : {"uvsbirrt", "uvsrrt"}
        Bidirectional (Algorithm 5) or single-tree planner.
    time_limit : float
        Seconds the planner may search.
    rng : Generator, int or None
    space : VisualMotorSpace, optional
        A space built before (it caches the per-sample estimates, so repeated plans on the
        same databases are faster); built from the databases and settings otherwise.

    Returns
    -------
    Plan
        ``plan.goal`` holds the goal estimate when ``q_goal`` was not given.
    """
    from uvsopt.planning.goal import _estimate_goal

    t0 = time.perf_counter()
    settings = _check_settings(settings)
    check_choice(algorithm, "algorithm", ALGORITHMS)
    check_positive(time_limit, "time_limit")
    if space is None:
        space = VisualMotorSpace.from_databases(target_db, obstacle_dbs, q_lower, q_upper,
                                                image_size, settings)
    N, M = space.n_joints, space.predictor.n_features
    q_start = as_array(q_start, "q_start", shape=(N,))
    s_goal = as_array(s_goal, "s_goal", shape=(M,), allow_nan=True)
    if np.isnan(s_goal).all():
        raise InputError("s_goal must have at least one tracked point, got all NaN")
    rng = as_rng(rng)
    cls = UVSBiRRT if algorithm == "uvsbirrt" else UVSRRT

    goal = None
    if q_goal is None:
        goal = _estimate_goal(space.predictor, q_start, s_goal, space.q_lower, space.q_upper,
                              settings.goal)
        q_goal_arr = goal.q_goal
    else:
        q_goal_arr = as_array(q_goal, "q_goal", shape=(N,))
    goal_ok = goal is None or goal.status == "converged"
    if not goal_ok or not space.check_image(s_goal, q_goal_arr).valid:
        out = _Outcome("invalid_goal", [], [], 0, 0, 0.0, 0.0)
        result = _make_plan(space, out, q_goal_arr, cls._default_name)
        return dataclasses.replace(result, goal=goal, total_time=time.perf_counter() - t0)

    result = _solve_in_simple_setup(space, cls, settings, q_start, q_goal_arr, time_limit, rng)
    return dataclasses.replace(result, goal=goal, total_time=time.perf_counter() - t0)


def _solve_in_simple_setup(
    space: VisualMotorSpace,
    cls: type[UVSBiRRT],
    settings: UVSPlannerSettings,
    q_start: Array,
    q_goal: Array,
    time_limit: float,
    rng: np.random.Generator,
) -> Plan:
    """Run the planner under ``og.SimpleSetup``; every OMPL object dies with this frame."""
    oa.quiet()
    N = space.n_joints
    ss = og.SimpleSetup(oa.joint_state_space(space.q_lower, space.q_upper))
    try:
        ss.setStateValidityChecker(oa.validity_checker(space.is_valid, N))
        si = ss.getSpaceInformation()
        planner = cls(si, space, settings, rng=rng)
        ss.setPlanner(planner)
        ss.setStartAndGoalStates(oa.new_state(si, q_start), oa.new_state(si, q_goal))
        ss.solve(ob.timedPlannerTerminationCondition(float(time_limit)))
        result = planner.result
        ss.clear()
    except SolverError:
        raise
    except RuntimeError as e:
        raise SolverError(f"OMPL failed while planning: {e}") from e
    if result is None:
        raise SolverError("OMPL returned without running the planner")
    return result
