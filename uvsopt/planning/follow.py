"""Planning plus control: plan in the visual-motor space, then follow the plan with the QP servo.

:func:`plan_and_servo` is the whole call of the method (docs/method.md, planning):

1. read the current joints from the arm; when the planner's check fails there (the start is
   predicted inside a margin), first recover it (:func:`uvsopt.planning.recovery.
   recover_start`: the QP restores the margins with the smallest motion), and end
   ``"unrecoverable_start"`` when it cannot;
2. plan with :func:`uvsopt.planning.plan` (goal joints estimated from the goal image unless
   given) on the target and obstacle memories;
3. follow the plan: the waypoints' predicted images, thinned so that no target point moves more
   than ``spacing_px`` between consecutive ones, are the intermediate goals of the constrained QP
   servo (:class:`uvsopt.control.qp.QPServo`), whose FOV, occlusion and joint margins are the
   planner's; an intermediate goal counts as passed when the RMS image error falls below
   ``pass_px`` (no settling: the servo moves straight on to the next one);
4. a final servo to the goal image itself, with the QP's constraints still on.

The servo never relies on the plan for safety: at every step the QP keeps the *measured*
margins (the obstacle's readings, with the obstacle memory's Jacobian), so the few pixels by
which the planner's predicted images differ from the real ones cannot take a point into the
obstacle. The plan is what takes the servo out of the local minimum where the direct servo
sticks (the obstacle between the start and the goal image).

Like the planner and the loop, nothing here sees a model: the arm and the camera are the two
protocols of :mod:`uvsopt.control.loop`, and the rest are memories and the goal image.
"""

from __future__ import annotations

import dataclasses
import logging
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive
from uvsopt.control.law import image_error_rms
from uvsopt.control.loop import (
    STATUSES,
    Arm,
    Camera,
    LoopResult,
    LoopSettings,
    MemorySource,
    qp_law,
    run_servo,
)
from uvsopt.control.qp import QPServo, QPSettings
from uvsopt.control.timing import LoopTiming
from uvsopt.control.watchdog import WatchdogSettings
from uvsopt.errors import InputError, InputTypeError
from uvsopt.memory import VisualMotorDatabase
from uvsopt.planning.goal_recovery import (
    GoalRecovery,
    GoalRecoverySettings,
    plan_with_goal_recovery,
)
from uvsopt.planning.recovery import (
    RecoverySettings,
    StartRecovery,
    recover_start,
    recovery_servo,
)
from uvsopt.planning.result import Plan
from uvsopt.planning.settings import UVSPlannerSettings
from uvsopt.planning.space import VisualMotorSpace
from uvsopt.planning.uvsbirrt import plan
from uvsopt.problem import VisualMotorProblem

__all__ = [
    "FOLLOW_STATUSES",
    "FollowSettings",
    "PlanAndServoResult",
    "follow_plan",
    "intermediate_goals",
    "plan_and_servo",
]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]

#: Every status a :class:`PlanAndServoResult` can end with: ``"no_plan"`` (the planner found no
#: path; the arm was not moved, unless to recover the start), ``"unrecoverable_start"`` (the
#: start was predicted inside a margin and the recovery could not make it safe) or the final
#: servo's loop status (:data:`uvsopt.control.loop.STATUSES`; ``"lost_features"`` also when
#: the target was lost while following).
FOLLOW_STATUSES: tuple[str, ...] = ("no_plan", "unrecoverable_start", *STATUSES)


@dataclass(frozen=True)
class FollowSettings:
    """How the servo follows a plan.

    Attributes
    ----------
    spacing_px : float
        Intermediate goals are the plan's waypoint images thinned so that between two
        consecutive goals no target point moves more than this (pixels). The servo moves about
        straight between them in the image, so this bounds how far it can cut a corner of the
        planned path.
    pass_px : float
        An intermediate goal is passed when the RMS image error to it falls below this (px).
    segment_steps : int
        Step budget per intermediate goal. A goal not passed within it is left behind (the
        next one is usually reachable from where the servo is); the count is reported.
    final : LoopSettings
        Stopping rules of the final servo to the goal image.
    infeasible_patience : int
        Following stops (status ``"infeasible"``) after this many consecutive steps whose QP
        could not meet its constraints; 0: never.
    timing : LoopTiming, optional
        The servo's clock and handling of stale readings (see :func:`run_servo`).
    watchdog : WatchdogSettings, optional
        The servo's watchdog (see :func:`run_servo`); default none.
    """

    spacing_px: float = 15.0
    pass_px: float = 4.0
    segment_steps: int = 40
    final: LoopSettings = field(default_factory=lambda: LoopSettings(
        max_steps=200, tol_px=1.0, settle_steps=5))
    infeasible_patience: int = 20
    timing: LoopTiming | None = None
    watchdog: WatchdogSettings | None = None

    def __post_init__(self) -> None:
        check_positive(self.spacing_px, "spacing_px")
        check_positive(self.pass_px, "pass_px")
        check_positive(self.segment_steps, "segment_steps", integer=True)
        check_positive(self.infeasible_patience, "infeasible_patience", integer=True,
                       allow_zero=True)
        if not isinstance(self.final, LoopSettings):
            raise InputTypeError(
                f"final must be a uvsopt.LoopSettings, got {type(self.final).__name__}"
            )


@dataclass(frozen=True)
class PlanAndServoResult:
    """The plan, its execution and the final servo, as the controller saw them.

    Attributes
    ----------
    status : str
        One of :data:`FOLLOW_STATUSES`; ``"converged"`` means the final servo reached the goal
        image (to ``final.tol_px`` RMS, measured).
    reason : str
        Why it stopped, in words.
    plan : Plan
        The planner's result (waypoints, trees, timings, goal estimate).
    goals : ndarray, shape (G, M)
        The intermediate goal images followed (empty without a plan).
    goal_waypoints : ndarray of int, shape (G,)
        The waypoint index of each intermediate goal.
    segments : list of LoopResult
        One servo run per intermediate goal, then the final one (last).
    q : ndarray, shape (T, N)
        Joint readings of the whole execution, one per step (the start first).
    s : ndarray, shape (T, M)
        Measured target features.
    s_used : ndarray, shape (T, M)
        Features servoed on (outlier points replaced).
    error_px : ndarray, shape (T,)
        RMS image error of ``s_used`` to the goal image.
    segment : ndarray of int, shape (T,)
        Index in ``segments`` of the servo run each step belongs to (``len(goals)`` for the
        final servo).
    skipped_goals : int
        Intermediate goals not passed within ``segment_steps``.
    planning_time : float
        Seconds of :func:`~uvsopt.planning.plan` (goal estimation, setup, search, shortcuts).
    follow_time : float
        Seconds of computation of the servo steps (following and final).
    total_time : float
        Wall seconds of the whole call.
    recovery : StartRecovery or None
        The recovery of a start predicted inside a margin (its steps come before ``q``, which
        starts where it ended), or None when the start was checked safe or not checked.
    goal_recovery : GoalRecovery or None
        What became of a goal estimate predicted inside a margin (planned to the nearest state
        predicted free instead), or None when the goal was not estimated with recovery.
    """

    status: str
    reason: str
    plan: Plan
    goals: Array
    goal_waypoints: IntArray
    segments: list[LoopResult]
    q: Array
    s: Array
    s_used: Array
    error_px: Array
    segment: IntArray
    skipped_goals: int
    planning_time: float
    follow_time: float
    total_time: float
    recovery: StartRecovery | None = None
    goal_recovery: GoalRecovery | None = None

    @property
    def converged(self) -> bool:
        """Whether the goal image was reached."""
        return self.status == "converged"

    @property
    def steps(self) -> int:
        """Commanded steps of the whole execution."""
        return int(self.q.shape[0]) - 1

    @property
    def step_time(self) -> Array:
        """Seconds of computation of every servo step (following and final), in order."""
        if not self.segments:
            return np.zeros(0)
        return np.concatenate([seg.step_time for seg in self.segments])

    @property
    def step_cpu_time(self) -> Array:
        """The same steps in the loop thread's CPU seconds (:attr:`LoopResult.step_cpu_time`)."""
        if not self.segments:
            return np.zeros(0)
        return np.concatenate([seg.step_cpu_time for seg in self.segments])

    @property
    def info(self) -> list[dict[str, Any]]:
        """The per-step info of every servo run, concatenated (one entry per row of ``q``)."""
        out: list[dict[str, Any]] = []
        for k, seg in enumerate(self.segments):
            out.extend(seg.info if k == 0 else seg.info[1:])
        return out


def intermediate_goals(s: Any, spacing_px: float) -> IntArray:
    """Indices of the waypoint images kept as intermediate goals, the last one always included.

    Greedy: from the last kept waypoint, keep the farthest next waypoint such that no target
    point of any waypoint between them has moved more than ``spacing_px`` from where it was at
    the last kept one. The start (index 0) is where the servo already is and is not kept.

    Parameters
    ----------
    s : array_like, shape (W, M)
        Target features of the waypoints (pixels).
    spacing_px : float

    Returns
    -------
    ndarray of int, shape (G,)
        Increasing indices in ``[1, W - 1]``; empty when ``W < 2``.

    Examples
    --------
    >>> s = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0], [31.0, 0.0]])
    >>> intermediate_goals(s, 15.0).tolist()
    [1, 2, 4]
    >>> intermediate_goals(s, 25.0).tolist()
    [2, 4]
    """
    s = as_array(s, "s", shape=(None, None), allow_nan=True)
    check_positive(spacing_px, "spacing_px")
    W = s.shape[0]
    if W < 2:
        return np.empty(0, dtype=np.intp)
    pts = s.reshape(W, -1, 2)
    keep: list[int] = []
    i = 0
    while i < W - 1:
        moved = np.sqrt(np.nansum((pts[i + 1 :] - pts[i]) ** 2, axis=2)).max(axis=1)
        within = np.maximum.accumulate(moved) <= spacing_px
        # At least one step forward, even when a single waypoint moves farther than spacing_px.
        j = i + 1 + (int(np.flatnonzero(within)[-1]) if within.any() else 0)
        keep.append(j)
        i = j
    return np.asarray(keep, dtype=np.intp)


def follow_plan(
    arm: Arm,
    camera: Camera,
    the_plan: Plan,
    s_goal: Any,
    source: Any,
    servo: QPServo,
    settings: FollowSettings | None = None,
    *,
    q_limits: tuple[Any, Any] | None = None,
    callbacks: Sequence[Callable[[int, Array, Array], None]] = (),
) -> PlanAndServoResult:
    """Servo through a plan's waypoint images, then onto ``s_goal`` (M,).

    The second half of :func:`plan_and_servo`, for a caller who planned already.

    Parameters
    ----------
    arm, camera : Arm, Camera
        The loop's protocols (the camera may also track the obstacles).
    the_plan : Plan
        A solved plan (``the_plan.solved``).
    s_goal : array_like, shape (M,)
        The goal image.
    source : JacobianSource
        Where the Jacobians come from, e.g. :class:`~uvsopt.control.loop.MemorySource` on the
        planner's memories.
    servo : QPServo
        The constrained step.
    settings : FollowSettings, optional
    q_limits : (array (N,), array (N,)), optional
        The arm's joint limits, enforced on every command (see :func:`run_servo`).
    callbacks : sequence of callables ``(t, q, s)``
        Called after every step; ``t`` counts the steps of the whole execution.

    Returns
    -------
    PlanAndServoResult
        ``planning_time`` is the plan's; ``total_time`` the wall time of this call.
    """
    t0 = time.perf_counter()
    settings = settings if settings is not None else FollowSettings()
    if not isinstance(settings, FollowSettings):
        raise InputTypeError(
            f"settings must be a FollowSettings, got {type(settings).__name__}"
        )
    if not isinstance(the_plan, Plan):
        raise InputTypeError(f"the_plan must be a uvsopt.Plan, got {type(the_plan).__name__}")
    if not the_plan.solved:
        raise InputError(
            f"the_plan must be solved (status 'exact_solution'), got {the_plan.status!r}"
        )
    M = the_plan.s.shape[1]
    s_goal = as_array(s_goal, "s_goal", shape=(M,), allow_nan=True)
    law = qp_law(servo)
    waypoints = intermediate_goals(the_plan.s, settings.spacing_px)
    # The last waypoint is the planner's goal state, whose image is the memory's prediction at
    # the estimated goal joints: the final servo goes to s_goal itself instead.
    if waypoints.size and waypoints[-1] == the_plan.n_waypoints - 1:
        waypoints = waypoints[:-1]
    segment_settings = LoopSettings(
        max_steps=settings.segment_steps, tol_px=settings.pass_px, settle_steps=1,
        lost_patience=settings.final.lost_patience, stall_steps=0,
        infeasible_patience=settings.infeasible_patience,
    )
    steps = 0

    def counted() -> list[Callable[[int, Array, Array], None]]:
        offset = steps
        return [lambda t, q, s, cb=cb: cb(offset + t, q, s) for cb in callbacks]

    segments: list[LoopResult] = []
    skipped = 0
    status = reason = ""
    for k, w in enumerate(waypoints):
        res = run_servo(arm, camera, the_plan.s[w], source, law, segment_settings,
                        q_limits=q_limits, callbacks=counted(), timing=settings.timing,
                        watchdog=settings.watchdog)
        segments.append(res)
        steps += res.steps
        if res.status in ("lost_features", "infeasible") or res.status.startswith("watchdog_"):
            logger.info("following stopped at waypoint %d: %s", w, res.reason)
            status, reason = res.status, f"while following waypoint {w}: {res.reason}"
            waypoints = waypoints[: k + 1]
            break
        if res.status != "converged":
            skipped += 1
    else:
        final = run_servo(arm, camera, s_goal, source, law, settings.final, q_limits=q_limits,
                          callbacks=counted(), timing=settings.timing,
                          watchdog=settings.watchdog)
        segments.append(final)
        status, reason = final.status, final.reason
    return _assemble(status, reason, the_plan, s_goal, segments, waypoints, skipped,
                     the_plan.total_time, t0)


def plan_and_servo(
    arm: Arm,
    camera: Camera,
    problem: VisualMotorProblem,
    s_goal: Any,
    *legacy: Any,
    planner: UVSPlannerSettings | None = None,
    qp: QPSettings | None = None,
    follow: FollowSettings | None = None,
    q_goal: Any = None,
    algorithm: str = "uvsbirrt",
    time_limit: float = 10.0,
    grow: bool = True,
    space: VisualMotorSpace | None = None,
    rng: np.random.Generator | int | None = None,
    callbacks: Sequence[Callable[[int, Array, Array], None]] = (),
    recovery: RecoverySettings | None = None,
    recover: bool = True,
    goal_recovery: GoalRecoverySettings | None = None,
    recover_goal: bool = False,
    curvature: str = "none",
    continuity_px: float | None = None,
) -> PlanAndServoResult:
    """Plan an occlusion-, FOV- and joint-limit-free path to a goal image and servo along it.

    Parameters
    ----------
    arm : Arm
        Reads joints (N,) and takes joint steps.
    camera : Camera
        Reads the target features (M,); when it also implements ``read_obstacle_features``
        the QP keeps the measured occlusion margins.
    problem : VisualMotorProblem
        The memories (the target's and one per obstacle), the arm's joint limits, the image
        size and the margins that both the planner and the servo keep.
    s_goal : array_like, shape (M,)
        The goal image (pixels; NaN for an untracked point).
    planner : UVSPlannerSettings, optional
        The planner's settings (the margins are the problem's).
    qp : QPSettings, optional
        The servo step's settings (the margins are the problem's).
    follow : FollowSettings, optional
    q_goal : array_like, shape (N,), optional
        Goal joints when known; otherwise estimated from ``s_goal`` by virtual servoing.
    algorithm : {"uvsbirrt", "uvsrrt"}
    time_limit : float
        Seconds the planner may search.
    grow : bool
        Append every reading of the execution to the memories (the problem's databases are
        changed in place), as the source's memory grows in operation.
    space : VisualMotorSpace, optional
        A planning space built before on the same memories (its cached estimates are reused).
    rng : Generator, int or None
        The planner's random source.
    callbacks : sequence of callables ``(t, q, s)``
        Called after every executed step (the recovery's steps count from 1, then the
        following's from 1 again).
    recovery : RecoverySettings, optional
        How a start predicted inside a margin is recovered.
    recover : bool
        Recover such a start (False: the planner answers ``"invalid_start"``, ``"no_plan"``).
    goal_recovery : GoalRecoverySettings, optional
        How a goal estimate predicted inside a margin is replaced by a safe state.
    recover_goal : bool
        When the goal joints are estimated (``q_goal`` None), plan to the nearest state
        predicted free when the estimate is predicted inside a margin
        (:func:`uvsopt.planning.goal_recovery.plan_with_goal_recovery`); the final servo still
        goes to ``s_goal``. False: the planner answers ``"invalid_goal"``.
    curvature : {"none", "refit"}
        The servo's memory fit (see :class:`uvsopt.control.sources.MemorySource`).
    continuity_px : float, optional
        Keep readings that continue a trusted reading against the fit's outlier label
        (see :class:`uvsopt.control.sources.MemorySource`); None: the labels alone.

    Returns
    -------
    PlanAndServoResult
        Never raises for a failure of the method: no plan (the arm is not moved), a lost
        target, a blocked or infeasible servo end with their status.

    Notes
    -----
    The earlier form ``plan_and_servo(arm, camera, target_db, obstacle_dbs, s_goal, q_lower,
    q_upper, image_size, ...)``, with the margins taken from ``planner``, still works and
    warns that it is deprecated.

    Examples
    --------
    See docs/api.md ("Planning plus control").
    """
    t0 = time.perf_counter()
    planner = planner if planner is not None else UVSPlannerSettings()
    qp = qp if qp is not None else QPSettings()
    follow = follow if follow is not None else FollowSettings()
    for value, name, cls in ((planner, "planner", UVSPlannerSettings), (qp, "qp", QPSettings),
                             (follow, "follow", FollowSettings)):
        if not isinstance(value, cls):
            raise InputTypeError(f"{name} must be a {cls.__name__}, got {type(value).__name__}")
    if isinstance(problem, VisualMotorDatabase):
        if len(legacy) != 4:
            raise InputTypeError(
                "plan_and_servo(arm, camera, target_db, obstacle_dbs, s_goal, q_lower, q_upper, "
                f"image_size, ...) takes 8 positional arguments, got {4 + len(legacy)}; or "
                "pass a VisualMotorProblem"
            )
        warnings.warn("plan_and_servo(arm, camera, target_db, obstacle_dbs, ...) is "
                      "deprecated: pass a uvsopt.VisualMotorProblem", DeprecationWarning,
                      stacklevel=2)
        problem = VisualMotorProblem(problem, list(s_goal), *legacy[1:],
                                     zeta_fov=planner.zeta_fov, zeta_vov=planner.zeta_vov,
                                     joint_margin=planner.joint_margin)
        s_goal = legacy[0]
    elif legacy:
        raise InputTypeError(f"plan_and_servo takes 4 positional arguments with a "
                             f"VisualMotorProblem, got {4 + len(legacy)}")
    elif not isinstance(problem, VisualMotorProblem):
        raise InputTypeError(f"problem must be a VisualMotorProblem, got "
                             f"{type(problem).__name__}")
    N, M = problem.n_joints, problem.n_features
    q_start = as_array(arm.read_joints(), "arm.read_joints()", shape=(N,))
    recovered: StartRecovery | None = None
    if recover:
        if space is None:
            space = VisualMotorSpace.from_problem(problem, planner)
        if not space.check(q_start).valid:
            source = MemorySource(problem.target_db, problem.obstacle_dbs, k=planner.k,
                                  estimator=planner.estimator, grow=False)
            recovered = recover_start(arm, camera, space, recovery_servo(problem, qp, recovery),
                                      source, recovery,
                                      q_limits=problem.limits, callbacks=callbacks)
            logger.info("start predicted unsafe: %s (%s)", recovered.status, recovered.reason)
            q_start = as_array(arm.read_joints(), "arm.read_joints()", shape=(N,))
    goal_rec: GoalRecovery | None = None
    if recover_goal and q_goal is None:
        the_plan, goal_rec = plan_with_goal_recovery(
            problem, q_start, s_goal, planner, recovery=goal_recovery, algorithm=algorithm,
            time_limit=time_limit, rng=rng, space=space)
    else:
        the_plan = plan(problem, q_start, s_goal, planner, q_goal=q_goal, algorithm=algorithm,
                        time_limit=time_limit, rng=rng, space=space)
    planning_time = the_plan.total_time
    s_goal = as_array(s_goal, "s_goal", shape=(M,), allow_nan=True)
    if not the_plan.solved:
        s0 = as_array(camera.read_features(), "camera.read_features()", shape=(M,),
                      allow_nan=True)
        unrecoverable = recovered is not None and not recovered.ok
        return PlanAndServoResult(
            status="unrecoverable_start" if unrecoverable else "no_plan",
            reason=(f"the start is predicted inside a margin and could not be recovered: "
                    f"{recovered.reason}" if unrecoverable and recovered is not None
                    else f"the planner returned {the_plan.status!r}"), plan=the_plan,
            goals=np.empty((0, M)), goal_waypoints=np.empty(0, dtype=np.intp), segments=[],
            q=q_start[None].copy(), s=s0[None].copy(), s_used=s0[None].copy(),
            error_px=np.array([image_error_rms(s0, s_goal)]),
            segment=np.zeros(1, dtype=np.intp), skipped_goals=0,
            planning_time=planning_time, follow_time=0.0,
            total_time=time.perf_counter() - t0, recovery=recovered, goal_recovery=goal_rec,
        )
    servo = QPServo.from_problem(problem, qp)
    source = MemorySource(problem.target_db, problem.obstacle_dbs, k=planner.k,
                          estimator=planner.estimator, grow=grow, curvature=curvature,
                          continuity_px=continuity_px)
    result = follow_plan(arm, camera, the_plan, s_goal, source, servo, follow,
                         q_limits=problem.limits, callbacks=callbacks)
    return dataclasses.replace(result, total_time=time.perf_counter() - t0, recovery=recovered,
                               goal_recovery=goal_rec)


def _assemble(
    status: str,
    reason: str,
    the_plan: Plan,
    s_goal: Array,
    segments: list[LoopResult],
    waypoints: IntArray,
    skipped: int,
    planning_time: float,
    t0: float,
) -> PlanAndServoResult:
    """One result from the servo runs: each run's first row is the previous run's last."""
    q, s, used, seg, times = [], [], [], [], []
    for k, res in enumerate(segments):
        first = 0 if k == 0 else 1
        q.append(res.q[first:])
        s.append(res.s[first:])
        used.append(res.s_used[first:])
        seg.append(np.full(len(res.q) - first, k, dtype=np.intp))
        times.append(res.step_time)
    s_used = np.concatenate(used)
    return PlanAndServoResult(
        status=status, reason=reason, plan=the_plan, goals=the_plan.s[waypoints],
        goal_waypoints=waypoints, segments=segments, q=np.concatenate(q), s=np.concatenate(s),
        s_used=s_used, error_px=np.array([image_error_rms(x, s_goal) for x in s_used]),
        segment=np.concatenate(seg), skipped_goals=int(skipped), planning_time=planning_time,
        follow_time=float(sum(float(np.sum(t)) for t in times)),
        total_time=time.perf_counter() - t0,
    )
