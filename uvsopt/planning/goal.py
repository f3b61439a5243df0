"""Goal-state estimation by virtual servoing on the target database (docs/method.md §5, (5.5)).

Only the goal image ``s_goal`` is given (teach by showing); the goal joints are found by
servoing *virtually* from ``q_start``: the UVS law ``dq = -lambda J^+ (s - s_goal)`` with the
robust Jacobian, and the features at the next joints predicted from memory. VOV (and FOV) are
ignored here: this only answers "where are the joints when the camera sees s_goal".

"When the next state is not in D_T, snap to the nearest stored joint vector and take its
features" (the source) is read as: inside the explored region the features are predicted by
the planner's first-order transfer from the nearest samples (so the estimate is not limited to
the stored joint vectors, which is where the source's few-degree error comes from); a step
that leaves the region (farther than the exploration radius from every stored q) snaps to the
nearest stored joint vector and takes its robust features.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_choice, check_positive
from uvsopt.control.law import image_error_rms, uvs_step_unchecked
from uvsopt.errors import InputError, InputTypeError
from uvsopt.estimation.mestimators import ESTIMATORS
from uvsopt.estimation.refit import CURVATURE
from uvsopt.memory import VisualMotorDatabase
from uvsopt.planning.predictor import FeaturePredictor

__all__ = ["GOAL_STATUSES", "GoalEstimate", "GoalSettings", "estimate_goal_state"]

Array = NDArray[np.float64]

#: Every status a goal estimate can report.
GOAL_STATUSES = ("converged", "stalled", "max_iter", "no_estimate")

# Snapping looks this many nearest samples deep for one whose robust fit succeeded.
_SNAP_CANDIDATES = 32
# An iteration "improves" when the RMS image error falls by more than this (pixels).
_IMPROVEMENT_PX = 1e-6


@dataclass(frozen=True)
class GoalSettings:
    """Settings of the virtual visual servoing that estimates the goal joints.

    Attributes
    ----------
    gain : float
        lambda of the UVS law.
    max_step : float
        Largest joint change per iteration (radians, infinity norm).
    max_iter : int
        Iterations before giving up.
    tol : float
        RMS image error (pixels) under which the estimate counts as converged. The memory
        predicts features to a few pixels (median 1.5 px, 90 % under 5 px on the simulated WAM
        with 3,000 samples), so the servo's residual at the right joints is of that order; far
        above it the goal image is not reachable in the memory.
    patience : int
        The servo stops after this many iterations without improvement.
    restarts : int
        When the servo from ``q_start`` does not converge, servo again from this many stored
        joint vectors whose stored target readings are nearest the goal image (RMS over the
        goal's tracked points) and keep the best estimate of all. A goal near the edge of the
        explored region is where a servo from afar leaves the region, snaps to stored samples
        and stalls; one started among the samples that saw the goal image does not travel
        that far. Every restart runs (each costs at most ``max_iter`` predictions) and the
        smallest image error wins. 0: no restart.
    k, estimator, n_transfer, exploration_radius, curvature
        Of the :class:`~uvsopt.planning.FeaturePredictor` built when none is passed to
        :func:`estimate_goal_state` (:func:`~uvsopt.planning.plan` shares its own).
    """

    gain: float = 0.5
    max_step: float = 0.05
    max_iter: int = 300
    tol: float = 5.0
    patience: int = 20
    restarts: int = 0
    k: int = 100
    estimator: str = "gm"
    n_transfer: int = 4
    exploration_radius: float | None = None
    curvature: str = "none"

    def __post_init__(self) -> None:
        for name in ("gain", "max_step", "tol"):
            check_positive(getattr(self, name), name)
        for name in ("max_iter", "patience", "k", "n_transfer"):
            check_positive(getattr(self, name), name, integer=True)
        check_positive(self.restarts, "restarts", integer=True, allow_zero=True)
        check_choice(self.estimator, "estimator", sorted(ESTIMATORS))
        check_choice(self.curvature, "curvature", CURVATURE)
        if self.exploration_radius is not None:
            check_positive(self.exploration_radius, "exploration_radius")


@dataclass(frozen=True)
class GoalEstimate:
    """The estimated goal state.

    Attributes
    ----------
    q_goal : ndarray, shape (N,)
        Estimated goal joints (the best state visited).
    s : ndarray, shape (M,)
        Target features predicted at ``q_goal``.
    J : ndarray, shape (M, N)
        Target Jacobian at ``q_goal``.
    image_error : float
        RMS distance (pixels) between ``s`` and ``s_goal`` over the tracked points.
    iterations : int
        Iterations of every servo run (the first and the restarts).
    n_snaps : int
        Steps that left the explored region and snapped to a stored joint vector.
    restarts : int
        Servo runs started from stored joint vectors after the first did not converge.
    status : str
        ``"converged"`` (``image_error <= tol``), else ``"stalled"`` (no improvement for
        ``patience`` iterations), ``"max_iter"``, or ``"no_estimate"`` (the memory could not
        predict anything near ``q_start``).
    solve_time : float
        Seconds.
    """

    q_goal: Array
    s: Array
    J: Array
    image_error: float
    iterations: int
    n_snaps: int
    status: str
    solve_time: float
    restarts: int = 0

    @property
    def ok(self) -> bool:
        """Whether the estimate converged."""
        return self.status == "converged"


def estimate_goal_state(
    target_db: VisualMotorDatabase,
    q_start: Any,
    s_goal: Any,
    *,
    q_lower: Any = None,
    q_upper: Any = None,
    settings: GoalSettings | None = None,
    predictor: FeaturePredictor | None = None,
) -> GoalEstimate:
    """Estimate the joints at which the camera sees ``s_goal``, from the target database only.

    Parameters
    ----------
    target_db : VisualMotorDatabase
        D_T: joint readings (P, N) and target features (P, M).
    q_start : array_like, shape (N,)
        Where the virtual servo starts (the current joints).
    s_goal : array_like, shape (M,)
        Goal image in pixels; NaN marks an untracked point (left out of the law).
    q_lower, q_upper : array_like, shape (N,), optional
        Joint limits the virtual servo stays within (given together).
    settings : GoalSettings, optional
    predictor : FeaturePredictor, optional
        Reuse a predictor built on ``target_db`` (its cached estimates make this faster).

    Returns
    -------
    GoalEstimate

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> Q = rng.uniform(-1, 1, (500, 2))
    >>> A = np.array([[120.0, 10.0], [-20.0, 100.0]])
    >>> db = VisualMotorDatabase(2, 2)
    >>> db.extend(Q, 300 + Q @ A.T)
    500
    >>> est = estimate_goal_state(db, [0.0, 0.0], 300 + A @ [0.3, -0.4],
    ...                           settings=GoalSettings(k=20, tol=1e-3))
    >>> est.status, est.q_goal.round(4).tolist()
    ('converged', [0.3, -0.4])
    """
    settings = settings if settings is not None else GoalSettings()
    if not isinstance(settings, GoalSettings):
        raise InputTypeError(f"settings must be a GoalSettings, got {type(settings).__name__}")
    if not isinstance(target_db, VisualMotorDatabase):
        raise InputTypeError(
            f"target_db must be a VisualMotorDatabase, got {type(target_db).__name__}"
        )
    if predictor is None:
        predictor = FeaturePredictor(
            target_db, k=settings.k, estimator=settings.estimator,
            n_transfer=settings.n_transfer, exploration_radius=settings.exploration_radius,
            curvature=settings.curvature,
        )
    elif not isinstance(predictor, FeaturePredictor):
        raise InputTypeError(
            f"predictor must be a FeaturePredictor, got {type(predictor).__name__}"
        )
    elif (predictor.n_joints, predictor.n_features) != (target_db.n_joints, target_db.n_features):
        raise InputError(
            f"predictor must be built on target_db: it has {predictor.n_joints} joints and "
            f"{predictor.n_features} target features, target_db {target_db.n_joints} and "
            f"{target_db.n_features}"
        )
    N, M = predictor.n_joints, predictor.n_features
    q_start = as_array(q_start, "q_start", shape=(N,))
    s_goal = as_array(s_goal, "s_goal", shape=(M,), allow_nan=True)
    if np.isnan(s_goal).all():
        raise InputError("s_goal must have at least one tracked point, got all NaN")
    if (q_lower is None) != (q_upper is None):
        raise InputError("q_lower and q_upper must be given together")
    if q_lower is not None:
        q_lower = as_array(q_lower, "q_lower", shape=(N,))
        q_upper = as_array(q_upper, "q_upper", shape=(N,))
        if not (q_lower < q_upper).all():
            raise InputError(
                f"q_lower must be < q_upper for every joint, got {q_lower.tolist()} and "
                f"{q_upper.tolist()}"
            )
    return virtual_servo_goal(predictor, q_start, s_goal, q_lower, q_upper, settings)


def _state_at(
    predictor: FeaturePredictor, q: Array
) -> tuple[Array, Array, Array, bool] | None:
    """(q, s, J, snapped) at q: predicted inside the explored region, snapped outside."""
    M = predictor.n_features
    out, _, status = predictor.predict_unchecked(q)
    if out is not None:
        return q, out[0][:M], out[1][:M], False
    k = min(_SNAP_CANDIDATES, predictor.n_samples)
    idx = predictor.nearest_samples(q, k)
    s, J, ok = predictor.sample_estimates(idx)
    if not ok.any():
        return None
    j = int(np.argmax(ok))
    return predictor.q[idx[j]].copy(), s[j, :M], J[j, :M], True


def virtual_servo_goal(
    predictor: FeaturePredictor,
    q_start: Array,
    s_goal: Array,
    q_lower: Array | None,
    q_upper: Array | None,
    settings: GoalSettings,
) -> GoalEstimate:
    """Virtual visual servoing on checked inputs (shared with :func:`uvsopt.planning.plan`)."""
    t0 = time.perf_counter()
    N, M = predictor.n_joints, predictor.n_features
    run = _servo_from(predictor, q_start, s_goal, q_lower, q_upper, settings)
    if run is None:
        nan = np.full(M, np.nan)
        return GoalEstimate(q_start.copy(), nan, np.full((M, N), np.nan), float("nan"), 0, 0,
                            "no_estimate", time.perf_counter() - t0)
    best, best_err, iterations, n_snaps, status = run
    restarts = 0
    if not best_err <= settings.tol and settings.restarts:
        for q0 in _nearest_in_image(predictor, s_goal, settings.restarts):
            again = _servo_from(predictor, q0, s_goal, q_lower, q_upper, settings)
            restarts += 1
            if again is None:
                continue
            iterations += again[2]
            n_snaps += again[3]
            if again[1] < best_err:
                best, best_err, status = again[0], again[1], again[4]
    if best_err <= settings.tol:
        status = "converged"
    return GoalEstimate(
        q_goal=np.array(best[0], dtype=np.float64),
        s=np.array(best[1], dtype=np.float64),
        J=np.array(best[2], dtype=np.float64),
        image_error=float(best_err),
        iterations=iterations,
        n_snaps=n_snaps,
        status=status,
        solve_time=time.perf_counter() - t0,
        restarts=restarts,
    )


def _nearest_in_image(predictor: FeaturePredictor, s_goal: Array, n: int) -> list[Array]:
    """Up to ``n`` stored joint vectors (N,) whose target readings are nearest ``s_goal``.

    RMS over the goal's tracked points; a stored reading that misses one of them is left out.
    """
    M = predictor.n_features
    tracked = np.isfinite(s_goal)
    R = predictor.readings[:, :M][:, tracked]
    known = np.isfinite(R).all(axis=1)
    if not known.any():
        return []
    d = ((R[known] - s_goal[tracked]) ** 2).sum(axis=1)
    rows = np.flatnonzero(known)[np.argsort(d, kind="stable")[:n]]
    return [predictor.q[i].copy() for i in rows]


def _servo_from(
    predictor: FeaturePredictor,
    q_start: Array,
    s_goal: Array,
    q_lower: Array | None,
    q_upper: Array | None,
    settings: GoalSettings,
) -> tuple[tuple[Array, Array, Array, bool], float, int, int, str] | None:
    """One virtual servo run from ``q_start``: ``(best state, its error, iterations, snaps,
    status)``, None when nothing is predicted at ``q_start``."""
    cur = _state_at(predictor, q_start)
    if cur is None:
        return None
    n_snaps = int(cur[3])
    best, best_err = cur, image_error_rms(cur[1], s_goal)
    # uvs_step leaves out coordinates whose error is NaN but refuses a NaN goal: mark the
    # untracked goal coordinates on the current features instead.
    lost = np.isnan(s_goal)
    goal_law = np.where(lost, 0.0, s_goal)
    # Servo on while the error falls, also below tol: the extra iterations are cheap and every
    # pixel the estimate gains is one the final servo need not close.
    status, since, it = "max_iter", 0, 0
    while it < settings.max_iter:
        it += 1
        q, s, J, _ = cur
        s_law = np.where(lost, np.nan, s)
        q_next = q + uvs_step_unchecked(J, s_law, goal_law, settings.gain, settings.max_step)
        if q_lower is not None:
            q_next = np.clip(q_next, q_lower, q_upper)
        nxt = _state_at(predictor, q_next)
        if nxt is None:
            status = "stalled"
            break
        n_snaps += int(nxt[3])
        cur = nxt
        err = image_error_rms(cur[1], s_goal)
        if err < best_err - _IMPROVEMENT_PX:
            best, best_err, since = cur, err, 0
        else:
            since += 1
            if since >= settings.patience:
                status = "stalled"
                break
    return best, best_err, it, n_snaps, status
