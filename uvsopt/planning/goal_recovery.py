"""Recovering a goal estimate that is predicted unsafe: plan to the nearest safe state instead.

The goal joints are estimated from the memory by virtual servoing (:mod:`uvsopt.planning.goal`).
The planner refuses that estimate when the memory predicts a constraint violated there (an
obstacle closer than ``zeta_vov`` to a point of the goal image, a point within ``zeta_fov`` of
the border): no goal tree can grow from it. Near the goal the first-order transfer from a
sparse memory can be biased by tens of pixels, so a goal whose image is safe (the goal image is
a reading: its own margins are measured) may be predicted inside a margin at its estimate.

:func:`recover_goal` then looks for the nearest state the memory predicts free: joint vectors
on spheres of growing radius round the estimate, the first sphere with a state whose predicted
margins clear the safety distances by ``extra_px`` giving the candidate with the smallest
predicted image error to the goal image. The plan goes there (its goal image is the one the
memory predicts at that state); the last stretch, to the goal image itself, is the constrained
QP servo's, on measured features, which keeps the margins wherever the memory was wrong.
:func:`plan_with_goal_recovery` is :func:`uvsopt.planning.plan` with that fallback.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive
from uvsopt.control.law import image_error_rms
from uvsopt.errors import InputError, InputTypeError
from uvsopt.planning.goal import GoalEstimate, virtual_servo_goal
from uvsopt.planning.result import Plan
from uvsopt.planning.space import VisualMotorSpace
from uvsopt.planning.uvsbirrt import UVSPlannerSettings, plan
from uvsopt.problem import VisualMotorProblem

__all__ = ["GOAL_RECOVERY_STATUSES", "GoalRecovery", "GoalRecoverySettings",
           "plan_with_goal_recovery", "recover_goal"]

Array = NDArray[np.float64]

#: ``"not_needed"`` (the estimate was safe, or there was no converged estimate to recover),
#: ``"recovered"`` or ``"unrecoverable"`` (no state predicted free within the largest radius).
GOAL_RECOVERY_STATUSES = ("not_needed", "recovered", "unrecoverable")


@dataclass(frozen=True)
class GoalRecoverySettings:
    """How a goal estimate predicted inside a margin is replaced by a safe one.

    Attributes
    ----------
    radii : tuple of float
        Radii (radians, Euclidean in joint space) of the spheres searched round the estimate,
        increasing; the first with a safe state wins.
    samples : int
        Joint vectors drawn on each sphere (uniform directions).
    extra_px : float
        A candidate's predicted FOV and occlusion margins must exceed ``zeta_fov`` and
        ``zeta_vov`` by this (pixels), so that it is not at the edge of the prediction's
        margin.
    """

    radii: tuple[float, ...] = (0.02, 0.04, 0.06, 0.09, 0.12, 0.16)
    samples: int = 96
    extra_px: float = 3.0

    def __post_init__(self) -> None:
        radii = tuple(float(r) for r in self.radii)
        if not radii:
            raise InputError("radii must name at least one radius, got ()")
        for r in radii:
            check_positive(r, "radii")
        if any(b <= a for a, b in zip(radii, radii[1:], strict=False)):
            raise InputError(f"radii must increase, got {list(radii)}")
        object.__setattr__(self, "radii", radii)
        check_positive(self.samples, "samples", integer=True)
        check_positive(self.extra_px, "extra_px", allow_zero=True)


@dataclass(frozen=True)
class GoalRecovery:
    """What the goal recovery did.

    Attributes
    ----------
    status : str
        One of :data:`GOAL_RECOVERY_STATUSES`.
    reason : str
        Why the estimate was refused (the planner's check's reason), or ``"free"``.
    q_estimate : ndarray, shape (N,)
        The goal estimate.
    q_goal : ndarray, shape (N,)
        The state planned to (the estimate, or the safe state found).
    distance_rad : float
        Joint distance from the estimate to ``q_goal``.
    predicted_error_px : float
        RMS image error between the memory's prediction at ``q_goal`` and the goal image.
    candidates : int
        Joint vectors checked.
    solve_time : float
        Seconds.
    """

    status: str
    reason: str
    q_estimate: Array
    q_goal: Array
    distance_rad: float
    predicted_error_px: float
    candidates: int
    solve_time: float

    @property
    def ok(self) -> bool:
        """Whether planning can go on to ``q_goal`` (not needed, or recovered)."""
        return self.status != "unrecoverable"

    def metrics(self) -> dict[str, Any]:
        """The recovery as flat metrics (``goal_recovery_*``)."""
        return {"goal_recovery_status": self.status, "goal_recovery_reason": self.reason,
                "goal_recovery_distance_rad": self.distance_rad,
                "goal_recovery_predicted_error_px": self.predicted_error_px,
                "goal_recovery_candidates": self.candidates}


def _clear(space: VisualMotorSpace, q: Array, extra_px: float) -> bool:
    """Whether the memory predicts q free with margins ``extra_px`` beyond the safety ones."""
    chk = space.check(q)
    if not chk.valid or chk.violations is None:
        return False
    v = chk.violations
    return (v.min_fov_margin >= space.zeta_fov + extra_px
            and v.min_vov_margin >= space.zeta_vov + extra_px)


def recover_goal(
    space: VisualMotorSpace,
    q_estimate: Any,
    s_goal: Any,
    settings: GoalRecoverySettings | None = None,
    *,
    rng: np.random.Generator | int | None = None,
) -> GoalRecovery:
    """The nearest state round ``q_estimate`` that the memory predicts free.

    Parameters
    ----------
    space : VisualMotorSpace
        The planning space (its predictor, margins and joint limits).
    q_estimate : array_like, shape (N,)
        The estimated goal joints.
    s_goal : array_like, shape (M,)
        The goal image (pixels; NaN for an untracked point): among the free states of the
        first sphere that has any, the one whose predicted image is closest to it is taken.
    settings : GoalRecoverySettings, optional
    rng : Generator, int or None
        Draws the directions.

    Returns
    -------
    GoalRecovery
        ``"not_needed"`` when the goal image and the estimate's predicted image pass the
        planner's check at the estimate (the plan goes to the estimate), ``"recovered"`` with
        the safe state, or ``"unrecoverable"`` (``q_goal`` is then the estimate).

    Examples
    --------
    See docs/api.md ("Planning plus control").
    """
    t0 = time.perf_counter()
    settings = settings if settings is not None else GoalRecoverySettings()
    if not isinstance(settings, GoalRecoverySettings):
        raise InputTypeError(f"settings must be a GoalRecoverySettings, got "
                             f"{type(settings).__name__}")
    if not isinstance(space, VisualMotorSpace):
        raise InputTypeError(f"space must be a VisualMotorSpace, got {type(space).__name__}")
    N, M = space.n_joints, space.predictor.n_features
    q_est = as_array(q_estimate, "q_estimate", shape=(N,))
    s_goal = as_array(s_goal, "s_goal", shape=(M,), allow_nan=True)
    rng = np.random.default_rng(rng)
    # The planner refuses a goal whose image fails the check with the obstacles predicted at
    # the estimate, and also a goal state whose own predicted features fail it (OMPL checks
    # the goal tree's root): both must pass.
    first = space.check_image(s_goal, q_est)
    if first.valid:
        first = space.check(q_est)

    def done(status: str, q: Array, candidates: int) -> GoalRecovery:
        pred = space.predictor.predict(q)
        err = image_error_rms(pred.s, s_goal) if pred.ok else float("nan")
        return GoalRecovery(status, first.reason, q_est.copy(), q.copy(),
                            float(np.linalg.norm(q - q_est)), float(err), candidates,
                            time.perf_counter() - t0)

    if first.valid:
        return done("not_needed", q_est, 1)
    lo = space.q_lower + space.joint_margin
    hi = space.q_upper - space.joint_margin
    checked = 1
    for r in settings.radii:
        u = rng.standard_normal((settings.samples, N))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        cands = np.clip(q_est + r * u, lo, hi)
        best, best_err = None, np.inf
        for q in cands:
            checked += 1
            if not _clear(space, q, settings.extra_px):
                continue
            err = image_error_rms(space.predictor.predict(q).s, s_goal)
            if err < best_err:
                best, best_err = q, err
        if best is not None:
            return done("recovered", best, checked)
    return done("unrecoverable", q_est, checked)


def plan_with_goal_recovery(
    problem: VisualMotorProblem,
    q_start: Any,
    s_goal: Any,
    settings: UVSPlannerSettings | None = None,
    *,
    recovery: GoalRecoverySettings | None = None,
    algorithm: str = "uvsbirrt",
    time_limit: float = 10.0,
    rng: np.random.Generator | int | None = None,
    space: VisualMotorSpace | None = None,
) -> tuple[Plan, GoalRecovery | None]:
    """:func:`uvsopt.planning.plan` to an estimated goal, recovering an estimate predicted unsafe.

    Parameters
    ----------
    problem, q_start, s_goal, settings, algorithm, time_limit, rng, space
        As for :func:`uvsopt.planning.plan` (the goal joints are always estimated).
    recovery : GoalRecoverySettings, optional

    Returns
    -------
    plan : Plan
        ``plan.goal`` is the goal estimate; ``plan.q_goal`` the state planned to. When the
        estimate was recovered, the plan's goal image is the one the memory predicts at that
        state (the follower's final servo goes to ``s_goal`` itself).
    recovery : GoalRecovery or None
        None when the estimate did not converge (the plan is then ``"invalid_goal"``, as
        :func:`uvsopt.planning.plan` answers).
    """
    if not isinstance(problem, VisualMotorProblem):
        raise InputTypeError(f"problem must be a VisualMotorProblem, got "
                             f"{type(problem).__name__}")
    t0 = time.perf_counter()
    settings = settings if settings is not None else UVSPlannerSettings()
    if not isinstance(settings, UVSPlannerSettings):
        raise InputTypeError(f"settings must be a UVSPlannerSettings, got "
                             f"{type(settings).__name__}")
    if space is None:
        space = VisualMotorSpace.from_problem(problem, settings)
    N, M = space.n_joints, space.predictor.n_features
    q_start = as_array(q_start, "q_start", shape=(N,))
    s_goal = as_array(s_goal, "s_goal", shape=(M,), allow_nan=True)
    rng = np.random.default_rng(rng)
    goal: GoalEstimate = virtual_servo_goal(space.predictor, q_start, s_goal, space.q_lower,
                                            space.q_upper, settings.goal)
    if not goal.ok:
        result = plan(problem, q_start, s_goal, settings, algorithm=algorithm,
                      time_limit=time_limit, rng=rng, space=space)
        return result, None
    rec = recover_goal(space, goal.q_goal, s_goal, recovery, rng=rng)
    s_plan = s_goal
    if rec.status == "recovered":
        s_plan = space.predictor.predict(rec.q_goal).s
    result = plan(problem, q_start, s_plan, settings, q_goal=rec.q_goal, algorithm=algorithm,
                  time_limit=time_limit, rng=rng, space=space)
    return dataclasses.replace(result, goal=goal, total_time=time.perf_counter() - t0), rec
