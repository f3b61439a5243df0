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
import time
import warnings
from typing import Any

import numpy as np
import ompl.base as ob
import ompl.geometric as og
from numpy.typing import NDArray

from uvsopt._validation import as_array, as_rng, check_choice, check_positive
from uvsopt.errors import InputError, InputTypeError, SolverError
from uvsopt.memory import VisualMotorDatabase
from uvsopt.planning import ompl_adapter as oa
from uvsopt.planning.goal import virtual_servo_goal
from uvsopt.planning.goal_side import goal_side_state
from uvsopt.planning.planners import UVSRRT, UVSBiRRT
from uvsopt.planning.predictor import FeaturePredictor, Prediction
from uvsopt.planning.result import Plan, make_plan
from uvsopt.planning.search import SearchOutcome
from uvsopt.planning.settings import ALGORITHMS, PLAN_STATUSES, UVSPlannerSettings, check_settings
from uvsopt.planning.space import StateCheck, VisualMotorSpace
from uvsopt.problem import VisualMotorProblem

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

Array = NDArray[np.float64]


def plan(
    problem: VisualMotorProblem,
    q_start: Any,
    s_goal: Any,
    settings: UVSPlannerSettings | None = None,
    *legacy: Any,
    q_goal: Any = None,
    algorithm: str = "uvsbirrt",
    time_limit: float = 10.0,
    rng: np.random.Generator | int | None = None,
    space: VisualMotorSpace | None = None,
    goal_tree: tuple[Any, Any] | None = None,
) -> Plan:
    """Plan an occlusion-, FOV- and joint-limit-free path to a goal image from memory alone.

    Estimates the goal joints by virtual visual servoing (unless ``q_goal`` is given), sets up
    ``og.SimpleSetup`` with the planner, solves within ``time_limit`` and releases the OMPL
    objects.

    Parameters
    ----------
    problem : VisualMotorProblem
        The memories, joint limits, image size and margins.
    q_start : array_like, shape (N,)
        Current joints.
    s_goal : array_like, shape (M,)
        Goal image of the target (pixels; NaN for an untracked point).
    settings : UVSPlannerSettings, optional
        The search's settings (the margins checked are the problem's).
    q_goal : array_like, shape (N,), optional
        Goal joints, when known; otherwise estimated from ``s_goal``.
    algorithm : {"uvsbirrt", "uvsrrt"}
        Bidirectional (Algorithm 5) or single-tree planner.
    time_limit : float
        Seconds the planner may search.
    rng : Generator, int or None
    space : VisualMotorSpace, optional
        A space built before (it caches the per-sample estimates, so repeated plans on the
        same databases are faster); built from the problem and settings otherwise.
    goal_tree : (ndarray (n, N), ndarray (n,)), optional
        The goal tree of an earlier plan to the same goal joints (``Plan.trees[1]``, e.g. of
        the last re-plan): UVSBiRRT starts from its nodes still valid in ``space``
        (:func:`uvsopt.planning.search.regrown`); ignored unless its root is the goal planned
        to.

    Returns
    -------
    Plan
        ``plan.goal`` holds the goal estimate when ``q_goal`` was not given. A goal predicted
        just inside a FOV or occlusion margin (at most
        :data:`~uvsopt.planning.goal_side.GOAL_TOLERANCE_PX`) is planned to through the
        nearest goal-side state predicted free (``plan.goal_side``; the path ends there and
        the servo makes the final approach); deeper inside, the plan is ``"invalid_goal"``.

    Notes
    -----
    The earlier form ``plan(target_db, obstacle_dbs, q_start, s_goal, q_lower, q_upper,
    image_size, settings=None, q_goal=None, ...)``, with the margins taken from
    ``settings``, still works and warns that it is deprecated.
    """
    if isinstance(problem, VisualMotorDatabase):
        problem, q_start, s_goal, settings, legacy_goal = _legacy_plan_arguments(
            problem, q_start, s_goal, settings, legacy)
        q_goal = legacy_goal if legacy_goal is not None else q_goal
    elif legacy:
        raise InputTypeError(f"plan takes 4 positional arguments with a VisualMotorProblem "
                             f"(q_goal is a keyword), got {4 + len(legacy)}")
    elif not isinstance(problem, VisualMotorProblem):
        raise InputTypeError(f"problem must be a VisualMotorProblem, got "
                             f"{type(problem).__name__}")
    t0 = time.perf_counter()
    settings = check_settings(settings)
    check_choice(algorithm, "algorithm", ALGORITHMS)
    check_positive(time_limit, "time_limit")
    if space is None:
        space = VisualMotorSpace.from_problem(problem, settings)
    N, M = space.n_joints, space.predictor.n_features
    q_start = as_array(q_start, "q_start", shape=(N,))
    s_goal = as_array(s_goal, "s_goal", shape=(M,), allow_nan=True)
    if np.isnan(s_goal).all():
        raise InputError("s_goal must have at least one tracked point, got all NaN")
    rng = as_rng(rng)
    cls = UVSBiRRT if algorithm == "uvsbirrt" else UVSRRT

    goal = None
    if q_goal is None:
        goal = virtual_servo_goal(space.predictor, q_start, s_goal, space.q_lower, space.q_upper,
                              settings.goal)
        q_goal_arr = goal.q_goal
    else:
        q_goal_arr = as_array(q_goal, "q_goal", shape=(N,))
    goal_ok = goal is None or goal.status == "converged"
    side = None
    if goal_ok and not (space.check_image(s_goal, q_goal_arr).valid
                        and space.state(q_goal_arr) is not None):
        # Predicted just inside a margin: plan to the nearest goal-side state predicted free.
        side = goal_side_state(space, q_goal_arr, s_goal)
        goal_ok = side is not None
    if not goal_ok:
        out = SearchOutcome("invalid_goal", [], [], 0, 0, 0.0, 0.0)
        result = make_plan(space, out, q_goal_arr, cls._default_name)
        return dataclasses.replace(result, goal=goal, total_time=time.perf_counter() - t0)

    q_planned = q_goal_arr if side is None else side.q
    result = _solve_in_simple_setup(space, cls, settings, q_start, q_planned, time_limit, rng,
                                    goal_tree)
    return dataclasses.replace(result, goal=goal, total_time=time.perf_counter() - t0,
                               goal_side=side)


def _legacy_plan_arguments(
    target_db: VisualMotorDatabase, obstacle_dbs: Any, q_start: Any, s_goal: Any,
    legacy: tuple[Any, ...],
) -> tuple[VisualMotorProblem, Any, Any, UVSPlannerSettings, Any]:
    """The problem and arguments of the earlier ``plan`` signature (margins from settings)."""
    if not 3 <= len(legacy) <= 5:
        raise InputTypeError(
            "plan(target_db, obstacle_dbs, q_start, s_goal, q_lower, q_upper, image_size, "
            f"settings=None, q_goal=None) takes 7 to 9 positional arguments, got "
            f"{4 + len(legacy)}; or pass a VisualMotorProblem"
        )
    warnings.warn("plan(target_db, obstacle_dbs, ...) is deprecated: pass a "
                  "uvsopt.VisualMotorProblem", DeprecationWarning, stacklevel=3)
    q_lower, q_upper, image_size, *rest = legacy
    settings = check_settings(rest[0] if rest else None)
    q_goal = rest[1] if len(rest) > 1 else None
    problem = VisualMotorProblem(target_db, list(obstacle_dbs), q_lower, q_upper, image_size,
                                 zeta_fov=settings.zeta_fov, zeta_vov=settings.zeta_vov,
                                 joint_margin=settings.joint_margin)
    return problem, q_start, s_goal, settings, q_goal


def _solve_in_simple_setup(
    space: VisualMotorSpace,
    cls: type[UVSBiRRT],
    settings: UVSPlannerSettings,
    q_start: Array,
    q_goal: Array,
    time_limit: float,
    rng: np.random.Generator,
    goal_tree: tuple[Any, Any] | None = None,
) -> Plan:
    """Run the planner under ``og.SimpleSetup``; every OMPL object dies with this frame."""
    oa.quiet()
    N = space.n_joints
    ss = og.SimpleSetup(oa.joint_state_space(space.q_lower, space.q_upper))
    try:
        ss.setStateValidityChecker(oa.validity_checker(space.is_valid, N))
        si = ss.getSpaceInformation()
        planner = cls(si, space, settings, rng=rng)
        planner.goal_tree = goal_tree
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
