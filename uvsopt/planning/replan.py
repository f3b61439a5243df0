"""Following a plan in a scene that changes: an obstacle appears or moves, and the plan is redone.

:func:`follow_replanning` is :func:`~uvsopt.planning.follow.follow_plan` for a scene where
obstacles the memories do not hold may enter the view. The camera reports them as further
obstacle vertices (after those of the obstacles with a memory), NaN until they are tracked.
From readings alone:

1. **Estimate.** Each new obstacle's vertices along the executed motion feed an
   :class:`~uvsopt.planning.obstacle_model.ObstacleModel` (a local robust fit of its
   visual-motor Jacobian and, for a moving one, of its image velocity ``ds/dt``). Once all its
   vertices have been seen, where the readings do not span every joint direction, the follower
   makes the short exploratory motion (each joint ``+delta`` and back: ``2N`` steps, the stated
   budget ``settings.max_exploration_steps``).
2. **Keep the margin.** From then on the QP servo keeps the occlusion margin against it with
   its estimated Jacobian and, with ``use_velocity``, its ``ds/dt`` term
   (:meth:`uvsopt.control.qp.QPServo.step_unchecked`), whatever the plan says.
3. **Monitor.** At every reading the rest of the plan (the remaining waypoints, joint segments
   sampled every ``resolution`` rad, their predicted target images interpolated) is checked
   against the obstacle's predicted image within its trust radius: a state closer than
   ``zeta_vov`` to it makes the plan unsafe.
4. **Re-plan.** An unsafe plan is replaced by a UVSBiRRT plan from the current joints to the
   same goal, on the same memories with the new obstacles' checks
   (:meth:`~uvsopt.planning.space.VisualMotorSpace.with_checks`). A goal image predicted
   within ``zeta_vov`` of a new obstacle ends the run ``"blocked_by_new_obstacle"`` (the arm is
   not moved on); a failed re-plan keeps the current plan (the QP still keeps the margins) and
   is tried again after ``retry_steps``.

:data:`REPLAN_STATUSES` names what happened; :class:`ReplanEvent` records each re-plan (its
time, and the delay from the obstacle's detection to the new plan).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive
from uvsopt.constraints import signed_distance_unchecked
from uvsopt.control.law import image_error_rms
from uvsopt.control.loop import Arm, Camera, LoopResult, LoopSettings, qp_law, run_servo
from uvsopt.control.qp import QPServo, QPSettings
from uvsopt.control.sources import JacobianEstimate, MemorySource
from uvsopt.errors import InputError, InputTypeError
from uvsopt.planning.detour import DetourSettings, detour
from uvsopt.planning.follow import FollowSettings, PlanAndServoResult, intermediate_goals
from uvsopt.planning.obstacle_model import (
    ObstacleModel,
    ObstacleModelSettings,
    exploration_motions,
)
from uvsopt.planning.projective_model import (
    FieldObstacleModel,
    ProjectiveObstacleModel,
    memory_known_points,
)
from uvsopt.planning.result import Plan
from uvsopt.planning.settings import UVSPlannerSettings
from uvsopt.planning.space import VisualMotorSpace
from uvsopt.planning.uvsbirrt import plan
from uvsopt.problem import VisualMotorProblem

__all__ = [
    "REPLAN_STATUSES",
    "ReplanEvent",
    "ReplanResult",
    "ReplanSettings",
    "ReplanSource",
    "follow_replanning",
    "goal_clears_in",
]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: What happened to the plan: ``"not_needed"`` (no new obstacle came near it), ``"replanned"``
#: (it was replaced, at least once), ``"kept_plan"`` (re-planning off, or every re-plan failed:
#: the QP alone kept the margins), ``"blocked_by_new_obstacle"`` (the goal image is predicted
#: within the safety distance of a new obstacle: the run stops there).
REPLAN_STATUSES: tuple[str, ...] = ("not_needed", "replanned", "kept_plan",
                                    "blocked_by_new_obstacle")


@dataclass(frozen=True)
class ReplanSettings:
    """How a follower reacts to obstacles with no memory.

    Attributes
    ----------
    replan : bool
        Re-plan when the rest of the plan is predicted unsafe; False: keep the plan (the QP
        alone keeps the margins: the baseline).
    use_velocity : bool
        Give the QP each new obstacle's estimated ``ds/dt``; False: the QP treats it as still.
    model : ObstacleModelSettings
        The online estimate (its ``velocity`` says whether ``ds/dt`` is estimated at all).
    resolution : float
        Joint spacing (rad) of the states checked along the rest of the plan.
    time_limit : float
        Seconds a re-plan may search.
    max_replans : int
        Re-plans allowed in one run (those the monitor triggers).
    stall_replans : int
        Re-plans allowed, besides ``max_replans``, where the servo toward a waypoint ends
        without reaching it or the final servo ends ``"blocked"`` while a new obstacle is
        modelled (the arm held off the plan by the margins: the plan is re-made from there,
        with every reading since); 0: that servo's status stands (skipped waypoint, or the
        run's status).
    retry_steps : int
        Steps after a failed (or any) re-plan before the next is tried.
    max_exploration_steps : int
        Budget of exploratory steps (0: never explore; the model then waits for the readings
        along the executed motion to span the joints).
    hysteresis_px : float
        The rest of the plan is unsafe when a state is predicted closer than ``zeta_vov -
        hysteresis_px`` to a new obstacle ...
    plan_margin_px : float
        ... and a re-plan keeps ``zeta_vov + plan_margin_px`` from it: a new plan is not
        found unsafe again by the next reading's refit (about a pixel of change).
    repair_time_limit : float
        Seconds of the UVSBiRRT search for a detour to a safe waypoint of the current plan
        (tried when the local detour finds none).
    detour : DetourSettings or None
        The local detour tried first (its budget in state checks); None: not tried.
    relax_radius : float
        Joint distance (rad) from a start predicted inside the plan margin over which a
        re-plan's margin grows from the start's to the full one (see ``_Follower.checks``).
    local_radius : float
        States of the rest of the plan this near (rad) the current joints are left to the QP
        by the monitor (0: every state is checked).
    repair_radius : float
        The UVSBiRRT detour to a waypoint of the plan grows its trees toward the memory's
        samples within this (rad) of the straight joint segment to that waypoint only
        (:meth:`~uvsopt.planning.space.VisualMotorSpace.sampling_only`: a local search, which
        gives up at once when none of them is free); 0: toward any sample, as the full plan.
    reuse_goal_tree : bool
        A re-plan the whole way to the goal starts its goal tree from the last such plan's
        (the first plan's at first), the nodes still valid with the new obstacles' checks
        (:func:`uvsopt.planning.search.regrown`); False: from the goal alone.
    projective : bool
        Predict each new obstacle by projective transfer through the camera the memory
        implies (:class:`~uvsopt.planning.projective_model.ProjectiveObstacleModel`); False:
        the local linear model (:class:`~uvsopt.planning.obstacle_model.ObstacleModel`).
    camera_field : bool
        With ``projective``: the camera at any joints interpolated from cameras of the
        memory's samples' own readings
        (:class:`~uvsopt.planning.projective_model.FieldObstacleModel`).
    wait_steps : int
        When the goal is predicted blocked by a *moving* new obstacle that its estimated image
        velocity takes off the goal within this many steps (clear by ``zeta_vov +
        plan_margin_px`` then and ``horizon_steps`` later), the arm holds where it is (the QP
        keeps every margin, the obstacle's ``ds/dt`` included) for those steps, then re-plans,
        instead of ending ``"blocked_by_new_obstacle"``; the steps held over a run are at most
        this many. 0: never wait.
    joint_weight : float
        Weight (px^2/rad^2) of the QP's joint reference term
        (:meth:`~uvsopt.control.qp.QPServo.set_joint_reference`): the servo toward a
        waypoint's image is also pulled toward that waypoint's joints, so that the arm stays
        where the plan was checked against the new obstacle; 0: the image alone. In the
        final servo the pull is toward the goal's joints, fading out near the goal image
        (``final_fade_px``).
    final_fade_px : float
        In the final servo the joint reference's weight is full while the RMS image error is
        at least this, and falls to 0 at a quarter of it
        (:meth:`~uvsopt.control.qp.QPServo.set_joint_reference`'s ``fade_px``); 0: off in
        the final servo.
    structure_samples : int
        Memory samples near the joints whose images fix the known points' projective
        structure (the projective model).
    warm_samples : int
        When a new obstacle is first seen, the memory samples this near the current joints
        are estimated (once, outside any re-plan; its time is ``ReplanResult.warm_time``).
    blocked_radius : float
        The goal is declared blocked by a new obstacle only when the goal joints are within
        this (rad) of the current ones: farther, the local prediction cannot decide it (the
        re-plan fails instead, and is tried again as the arm comes nearer).
    memory_box : float or None
        The QP keeps the joints inside the box of the target memory's samples at the start
        (their readings' joint range), widened by this (rad) on each side and cut to the joint
        limits: beyond it the memory's estimates, and so every margin the QP keeps, are
        extrapolated. None: the joint limits alone.
    """

    replan: bool = True
    stall_replans: int = 0
    use_velocity: bool = True
    model: ObstacleModelSettings = field(default_factory=ObstacleModelSettings)
    resolution: float = 0.02
    time_limit: float = 1.0
    max_replans: int = 6
    retry_steps: int = 5
    max_exploration_steps: int = 16
    blocked_radius: float = 0.3
    hysteresis_px: float = 4.0
    plan_margin_px: float = 4.0
    repair_time_limit: float = 0.4
    detour: DetourSettings | None = field(default_factory=DetourSettings)
    warm_samples: int = 400
    relax_radius: float = 0.05
    local_radius: float = 0.0
    repair_radius: float = 0.0
    reuse_goal_tree: bool = False
    projective: bool = False
    camera_field: bool = False
    structure_samples: int = 40
    joint_weight: float = 0.0
    final_fade_px: float = 20.0
    wait_steps: int = 0
    memory_box: float | None = None

    def __post_init__(self) -> None:
        if self.memory_box is not None:
            check_positive(self.memory_box, "memory_box", allow_zero=True)
        check_positive(self.joint_weight, "joint_weight", allow_zero=True)
        check_positive(self.final_fade_px, "final_fade_px", allow_zero=True)
        check_positive(self.wait_steps, "wait_steps", integer=True, allow_zero=True)
        check_positive(self.structure_samples, "structure_samples", integer=True)
        if self.structure_samples < 3:
            raise InputError(f"structure_samples must be >= 3, got {self.structure_samples!r}")
        check_positive(self.resolution, "resolution")
        check_positive(self.blocked_radius, "blocked_radius")
        check_positive(self.relax_radius, "relax_radius")
        check_positive(self.local_radius, "local_radius", allow_zero=True)
        check_positive(self.repair_radius, "repair_radius", allow_zero=True)
        check_positive(self.hysteresis_px, "hysteresis_px", allow_zero=True)
        check_positive(self.plan_margin_px, "plan_margin_px", allow_zero=True)
        check_positive(self.repair_time_limit, "repair_time_limit")
        check_positive(self.time_limit, "time_limit")
        check_positive(self.max_replans, "max_replans", integer=True, allow_zero=True)
        check_positive(self.stall_replans, "stall_replans", integer=True, allow_zero=True)
        check_positive(self.retry_steps, "retry_steps", integer=True, allow_zero=True)
        check_positive(self.warm_samples, "warm_samples", integer=True, allow_zero=True)
        check_positive(self.max_exploration_steps, "max_exploration_steps", integer=True,
                       allow_zero=True)
        if not isinstance(self.reuse_goal_tree, bool):
            raise InputTypeError(f"reuse_goal_tree must be a bool, got "
                                 f"{type(self.reuse_goal_tree).__name__}")
        if self.detour is not None and not isinstance(self.detour, DetourSettings):
            raise InputTypeError(f"detour must be a DetourSettings or None, got "
                                 f"{type(self.detour).__name__}")
        if not isinstance(self.model, ObstacleModelSettings):
            raise InputTypeError(f"model must be an ObstacleModelSettings, got "
                                 f"{type(self.model).__name__}")


@dataclass(frozen=True)
class ReplanEvent:
    """One re-plan.

    Attributes
    ----------
    step : int
        Step (commands so far) at which the plan was found unsafe.
    detected_step : int
        Step at which the obstacle's vertices were first all tracked.
    status : str
        The planner's status (``"exact_solution"``: the new plan is followed).
    planning_time : float
        Seconds of the re-plan.
    delay_steps : int
        ``step - detected_step``: steps from detection to this re-plan.
    reason : str
        Why the plan was unsafe.
    cpu_time : float
        CPU seconds of the re-plan (this thread's: the wall clock counts the machine's load).
    method : str
        What found the plan (or tried last): ``"detour"`` (the local detour), ``"repair"``
        (a UVSBiRRT detour to a waypoint of the plan) or ``"full"`` (UVSBiRRT to the goal).
    trigger : str
        ``"monitor"`` (the rest of the plan predicted unsafe) or ``"stall"`` (a servo ended
        off the plan, :attr:`ReplanSettings.stall_replans`).
    """

    step: int
    detected_step: int
    status: str
    planning_time: float
    delay_steps: int
    reason: str
    cpu_time: float = 0.0
    method: str = "full"
    trigger: str = "monitor"


@dataclass(frozen=True)
class ReplanResult:
    """A followed plan with re-plans.

    Attributes
    ----------
    result : PlanAndServoResult
        The whole execution (``plan`` is the first plan; ``goals`` every intermediate goal
        followed, of every plan).
    replan_status : str
        One of :data:`REPLAN_STATUSES`.
    plans : list of Plan
        Every plan followed, the first one first.
    events : list of ReplanEvent
    exploration_steps : int
        Exploratory steps made.
    detected_steps : list of int or None
        Per new obstacle: the step at which all its vertices were first tracked.
    ready_steps : list of int or None
        Per new obstacle: the step of its first usable estimate.
    warm_time : float
        Seconds spent estimating the memory samples near the joints where a new obstacle was
        first seen (:attr:`ReplanSettings.warm_samples`; not in any re-plan's time).
    """

    result: PlanAndServoResult
    replan_status: str
    plans: list[Plan]
    events: list[ReplanEvent]
    exploration_steps: int
    detected_steps: list[int | None]
    ready_steps: list[int | None]
    warm_time: float = 0.0

    @property
    def status(self) -> str:
        """The run's status: the follower's, or ``"blocked_by_new_obstacle"``."""
        return self.result.status


def servo_box(problem: VisualMotorProblem, widen: float | None) -> tuple[Array, Array]:
    """The joint box the follower's QP keeps: the target memory's samples' joint range widened
    by ``widen`` (rad) and cut to the joint limits; ``None``: the joint limits.

    Where the box is narrower than ``2 * joint_margin`` on a joint (a memory that hardly moved
    it), that joint keeps its limits.

    >>> import numpy as np
    >>> from uvsopt.memory import VisualMotorDatabase
    >>> db = VisualMotorDatabase(2, 2)
    >>> _ = db.extend([[0.0, -0.5], [0.4, 0.5]], [[1.0, 2.0], [3.0, 4.0]])
    >>> problem = VisualMotorProblem(db, [], [-1.0, -1.0], [1.0, 0.6], (640, 480))
    >>> lo, hi = servo_box(problem, 0.2)
    >>> lo.tolist(), hi.tolist()
    ([-0.2, -0.7], [0.6000000000000001, 0.6])
    """
    lo, hi = problem.q_lower.copy(), problem.q_upper.copy()
    if widen is None or len(problem.target_db) == 0:
        return lo, hi
    q = problem.target_db.q
    box_lo = np.maximum(q.min(axis=0) - widen, lo)
    box_hi = np.minimum(q.max(axis=0) + widen, hi)
    wide = box_hi - box_lo > 2.0 * problem.joint_margin + 1e-9
    lo[wide], hi[wide] = box_lo[wide], box_hi[wide]
    return lo, hi


def goal_clears_in(models: Sequence[ObstacleModel], q_goal: Array, s_goal: Array,
                   zeta: float, zeta_clear: float, horizon: int, budget: int) -> int | None:
    """Steps after which every model predicting its obstacle within ``zeta`` of the goal image
    ``s_goal`` (M,) at ``q_goal`` now has moved off it by its estimated image velocity.

    The answer is the first ``k <= budget`` at which each such obstacle keeps ``zeta_clear``
    from the goal image, at ``k`` and still at ``k + horizon`` steps from its last fit.
    None: no model blocks the goal now, a blocking one is still (no velocity), or none clears
    within ``budget``.
    """
    pts = np.asarray(s_goal, float).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    q_goal = np.asarray(q_goal, float)

    def clear(m: ObstacleModel, dt: int, z: float) -> bool:
        poly = m.predict_at(q_goal, m.t_ref + dt)
        if not np.isfinite(poly).all() or not len(pts):
            return True
        return bool(np.all(signed_distance_unchecked(pts, poly.reshape(-1, 2)).d >= z))

    blocking = [m for m in models if m.ready and not clear(m, 0, zeta)]
    if budget <= 0 or not blocking or any(not np.any(m.velocity) for m in blocking):
        return None
    for k in range(1, int(budget) + 1):
        if all(clear(m, k, zeta_clear) and clear(m, k + horizon, zeta_clear)
               for m in blocking):
            return k
    return None


class Clock:
    """The arm, counting its commands: the decision side's step clock."""

    def __init__(self, arm: Arm) -> None:
        self.arm = arm
        self.steps = 0

    def read_joints(self) -> Array:
        return self.arm.read_joints()

    def command(self, dq: Array) -> None:
        self.arm.command(dq)
        self.steps += 1


class ReplanSource:
    """A memory source for the obstacles with a memory, plus the online models of the new ones.

    Parameters
    ----------
    inner : MemorySource
        The memories' source (target and the ``n_static`` obstacles with a memory).
    models : sequence of ObstacleModel
        One per new obstacle, in the order the camera reports them after the others.
    clock : Clock
        The step clock (each reading's step).
    use_velocity : bool
        Report each model's ``v`` as the obstacle's ``ds/dt`` (else zero).
    """

    def __init__(self, inner: MemorySource, models: Sequence[ObstacleModel], clock: Clock,
                 use_velocity: bool = True) -> None:
        self.inner = inner
        self.models = tuple(models)
        self.clock = clock
        self.use_velocity = bool(use_velocity)
        self.n_static = len(inner.obstacle_dbs)
        #: The target image (M,) of the last estimate (lost points replaced), None before one.
        self.last_s: Array | None = None

    def estimate(self, q: Array, s: Array, s_obstacles: tuple[Array, ...] = ()
                 ) -> JacobianEstimate:
        est = self.inner.estimate(q, s, tuple(s_obstacles[: self.n_static]))
        t = self.clock.steps
        so, Jo, ds = [], [], []
        for k, model in enumerate(self.models):
            j = self.n_static + k
            reading = (np.asarray(s_obstacles[j], float) if j < len(s_obstacles)
                       else np.full(2 * model.n_vertices, np.nan))
            if isinstance(model, ProjectiveObstacleModel):
                known = np.concatenate([np.asarray(s, float).ravel(), *(
                    np.asarray(x, float).ravel() for x in s_obstacles[: self.n_static])])
                model.observe(t, q, reading, known=known)
            else:
                model.observe(t, q, reading)
            if model.ready and model.J is not None:
                so.append(model.current(reading))
                Jo.append(model.J.copy())
                ds.append(model.velocity.copy() if self.use_velocity else np.zeros(len(reading)))
            else:
                so.append(np.full(len(reading), np.nan))
                Jo.append(np.zeros((len(reading), len(q))))
                ds.append(np.zeros(len(reading)))
        zeros = [np.zeros(len(x)) for x in est.s_obstacles]
        self.last_s = np.asarray(est.s, float).copy()
        return dataclasses.replace(
            est, s_obstacles=(*est.s_obstacles, *so), J_obstacles=(*est.J_obstacles, *Jo),
            ds_obstacles=(*zeros, *ds))

    def observe(self, q: Array, s: Array) -> None:
        self.inner.observe(q, s)


class _Monitor:
    """The loop's supervisor: interrupts when exploration is due or the plan became unsafe."""

    def __init__(self, follower: _Follower) -> None:
        self.f = follower

    def adjust(self, t: int, q: Array, dq: Array, summary: Any) -> Array:
        return dq

    def interrupt(self, t: int, q: Array, summary: Any) -> str | None:
        return self.f.check(q)


class _Follower:
    """State of one re-planning execution (see :func:`follow_replanning`)."""

    def __init__(self, problem: VisualMotorProblem, space: VisualMotorSpace,
                 planner: UVSPlannerSettings, settings: ReplanSettings, clock: Clock,
                 camera: Camera, models: Sequence[ObstacleModel], s_goal: Array,
                 q_goal: Array | None, rng: np.random.Generator | None) -> None:
        self.problem, self.space, self.planner = problem, space, planner
        self.settings, self.clock, self.camera = settings, clock, camera
        self.models, self.s_goal, self.q_goal, self.rng = list(models), s_goal, q_goal, rng
        self.rest_q: Array = np.empty((0, problem.n_joints))
        self.rest_s: Array = np.empty((0, problem.n_features))
        self.explored = 0
        self.last_replan = -10**9
        self.replans = 0
        self.pending: str | None = None
        self.repair_goal: Array | None = None
        #: Waypoints of the plan past its unsafe part that are free (the detour's rejoin
        #: candidates, nearest first).
        self.rejoin: list[int] = []
        self.rest_from = 0
        self.warmed = False
        self.warm_time = 0.0
        #: The goal tree of the last plan the whole way to the goal (``Plan.trees[1]``).
        self.goal_tree: tuple[Array, NDArray[np.intp]] | None = None
        #: The image the servo sees now (M,) or None (set by :func:`follow_replanning`).
        self.current_image: Callable[[], Array | None] | None = None

    def set_rest(self, the_plan: Plan, from_waypoint: int) -> None:
        """The part of the plan still to follow: waypoints from ``from_waypoint`` on."""
        self.rest_q = the_plan.q[from_waypoint:]
        self.rest_s = the_plan.s[from_waypoint:]
        self.rest_from = int(from_waypoint)

    def checks(self, q_start: Array, s_start: Array) -> list[Callable[[Array, Array], bool]]:
        """The planner's checks of the new obstacles: ``zeta_vov + plan_margin_px`` from each.
        Where the start is predicted nearer (the QP is holding the margin there), states
        within ``relax_radius`` of it need only what the start has, less 2 px, growing
        linearly to the full margin at that radius: a plan must leave the obstacle, not run
        along it."""
        z = self.problem.zeta_vov + self.settings.plan_margin_px
        r = self.settings.relax_radius
        q0 = np.asarray(q_start, float).copy()
        out = []
        for m in self.models:
            if not m.ready:
                continue
            m0 = min(z, m.margin(q_start, s_start) - 2.0)
            if m0 >= z:
                out.append(lambda q, s, m=m: m.free(q, s, z))
                continue

            def check(q: Array, s: Array, m: ObstacleModel = m, m0: float = m0) -> bool:
                u = min(float(np.linalg.norm(q - q0)) / r, 1.0)
                return m.free(q, s, m0 + u * (z - m0))

            out.append(check)
        return out

    def screen(self, q_start: Array, s_start: Array, *, exact: bool = False
               ) -> Callable[[Array, Array], Array]:
        """:meth:`checks` of many states at once, ``(q (B, N), s (B, M)) -> bool (B,)``.

        ``exact=False``: the detour's screen (a moving obstacle's swept image approximated,
        see :meth:`ObstacleModel.free_batch`). ``exact=True``: the verdicts of
        :meth:`checks`, batched (:meth:`ObstacleModel.free_states`; the planning space's
        batched form of the checks)."""
        z = self.problem.zeta_vov + self.settings.plan_margin_px
        r = self.settings.relax_radius
        q0 = np.asarray(q_start, float).copy()
        ready = [m for m in self.models if m.ready]
        m0s = [min(z, m.margin(q_start, s_start) - 2.0) for m in ready]

        def screen(q: Array, s: Array) -> Array:
            ok = np.ones(len(q), dtype=bool)
            if not len(q):
                return ok
            d = np.array([float(np.linalg.norm(x - q0)) for x in q])
            u = np.minimum(d / r, 1.0)
            for m, m0 in zip(ready, m0s, strict=True):
                zeta = m0 + u * (z - m0) if m0 < z else np.full(len(q), z)
                if exact:
                    rows = np.flatnonzero(ok)
                    ok[rows] = m.free_states(q[rows], s[rows], zeta[rows])
                else:
                    ok &= m.free_batch(q, s, zeta)
            return ok

        return screen

    def goal_blocked(self, q: Array) -> bool:
        """Whether the goal image is predicted within ``zeta_vov`` of a new obstacle, the goal
        being near enough (``blocked_radius``) for the prediction to decide it."""
        if self.q_goal is None or float(np.linalg.norm(self.q_goal - q)) > (
                self.settings.blocked_radius):
            return False
        # Where the obstacle is now, not swept: a moving one may yet leave the goal.
        return any(not m.free(self.q_goal, self.s_goal, self.problem.zeta_vov, swept=False)
                   for m in self.models if m.ready)

    def goal_clear_in(self, budget: int) -> int | None:
        """:func:`goal_clears_in` for this run's goal and new obstacles."""
        if self.q_goal is None:
            return None
        zeta = self.problem.zeta_vov
        return goal_clears_in(self.models, self.q_goal, self.s_goal, zeta,
                              zeta + self.settings.plan_margin_px,
                              self.settings.model.horizon_steps, budget)

    def unsafe(self, q: Array) -> str | None:
        """Why the rest of the plan from ``q`` is predicted unsafe (None: it is not)."""
        ready = [m for m in self.models if m.ready]
        if not ready:
            return None
        if self.goal_blocked(q):
            return "goal"
        pts_q = [np.asarray(q, float)]
        # The image now: the servo moves it toward the next waypoint's image, so the first
        # segment's states pair the joints between with images between (None: not checked).
        s_now = None if self.current_image is None else self.current_image()
        if s_now is not None and not np.isfinite(s_now).all():
            s_now = None
        pts_s = [None]
        for a, b, sa, sb in zip([q, *self.rest_q[:-1]], self.rest_q,
                                [s_now, *self.rest_s[:-1]], self.rest_s, strict=True):
            n = max(1, int(np.ceil(np.max(np.abs(b - a)) / self.settings.resolution)))
            for u in np.linspace(0.0, 1.0, n + 1)[1:]:
                pts_q.append(a + u * (b - a))
                pts_s.append(sb if sa is None else sa + u * (sb - sa))
        z = self.problem.zeta_vov - self.settings.hysteresis_px
        # Within ``local_radius`` of the joints the QP keeps the margin: the monitor looks at
        # the plan beyond.
        near = self.settings.local_radius
        rows = [k for k, (qq, ss) in enumerate(zip(pts_q, pts_s, strict=True))
                if ss is not None and float(np.linalg.norm(qq - q)) > near]
        if not rows:
            return None
        Q = np.array([pts_q[k] for k in rows])
        S = np.array([pts_s[k] for k in rows])
        ok = np.ones(len(rows), dtype=bool)
        for m in ready:   # every state in one batch (the verdicts of ``m.free``)
            ok &= m.free_states(Q, S, z)
        bad = [rows[i] for i in np.flatnonzero(~ok)]
        if not bad:
            return None
        # The repair's local goal: the first remaining waypoint past the last unsafe state
        # that is free with the planner's margin (none: the goal itself).
        self.repair_goal = None
        self.rejoin = []
        last = pts_q[bad[-1]]
        past = False
        zp = self.problem.zeta_vov + self.settings.plan_margin_px
        free_w = np.ones(max(len(self.rest_q) - 1, 0), dtype=bool)
        for m in ready:
            free_w &= m.free_states(self.rest_q[:-1], self.rest_s[:-1], zp)
        for i, wq in enumerate(self.rest_q[:-1]):
            past = past or bool(np.allclose(wq, last)) or (
                np.linalg.norm(wq - q) > np.linalg.norm(last - q) + self.settings.resolution)
            if past and free_w[i]:
                if self.repair_goal is None:
                    self.repair_goal = wq.copy()
                self.rejoin.append(self.rest_from + i)
        i = next(i for i, m in enumerate(ready) if not m.free(pts_q[bad[0]], pts_s[bad[0]], z))
        return (f"state {bad[0]} of the rest of the plan is predicted "
                f"{ready[i].margin(pts_q[bad[0]], pts_s[bad[0]]):.3g} px from new obstacle {i}")

    def warm(self, q: Array) -> None:
        """Estimate the memory samples nearest ``q`` (the region a detour searches) once, when
        a new obstacle is first seen: re-plans then find them estimated."""
        n = min(self.settings.warm_samples, self.space.predictor.n_samples)
        self.warmed = True
        if n <= 0:
            return
        t0 = time.perf_counter()
        self.space.predictor.sample_estimates(self.space.predictor.nearest_samples(q, n))
        self.warm_time += time.perf_counter() - t0

    def check(self, q: Array) -> str | None:
        """The monitor's test at a reading: exploration due, or a re-plan due."""
        st = self.settings
        if not self.warmed and any(m.seen for m in self.models):
            self.warm(q)
        if st.max_exploration_steps > self.explored and any(
                m.needs_exploration() for m in self.models):
            self.pending = "explore"
            return "a new obstacle is in view: exploratory motion"
        if not st.replan or self.replans >= st.max_replans:
            return None
        if self.clock.steps - self.last_replan < st.retry_steps:
            return None
        why = self.unsafe(q)
        if why is None:
            return None
        self.pending = "replan"
        return f"the plan is predicted unsafe: {why}"

    def explore(self, source: ReplanSource) -> int:
        """The exploratory motion (each joint +delta and back), within the budget."""
        N = self.problem.n_joints
        motions = exploration_motions(N, self.settings.model.delta)
        lo, hi = self.problem.limits
        done = 0
        for dq in motions:
            if self.explored + done >= self.settings.max_exploration_steps:
                break
            q = self.clock.read_joints()
            if np.any(q + dq < lo + self.problem.joint_margin) or np.any(
                    q + dq > hi - self.problem.joint_margin):
                continue
            self.clock.command(dq)
            done += 1
            q = self.clock.read_joints()
            s = np.asarray(self.camera.read_features(), float)
            so = tuple(getattr(self.camera, "read_obstacle_features", lambda: ())())
            source.estimate(q, s, so)  # the models learn; the memory grows
        # A motion that could not be made at all (every joint at its margin) spends the budget:
        # the model then waits for the readings along the executed motion.
        self.explored = self.explored + done if done else self.settings.max_exploration_steps
        return done


def follow_replanning(
    arm: Arm,
    camera: Camera,
    problem: VisualMotorProblem,
    the_plan: Plan,
    s_goal: Any,
    new_obstacle_sizes: Sequence[int],
    *,
    space: VisualMotorSpace,
    planner: UVSPlannerSettings | None = None,
    qp: QPSettings | None = None,
    follow: FollowSettings | None = None,
    settings: ReplanSettings | None = None,
    grow: bool = True,
    rng: np.random.Generator | int | None = None,
) -> ReplanResult:
    """Follow ``the_plan`` to ``s_goal`` (M,), re-planning around obstacles that appear.

    Parameters
    ----------
    arm, camera : Arm, Camera
        The camera reports the obstacles with a memory, then ``len(new_obstacle_sizes)`` more.
    problem : VisualMotorProblem
        The memories (they grow with ``grow``), limits, image and margins.
    the_plan : Plan
        A solved plan from the current joints.
    s_goal : array_like, shape (M,)
    new_obstacle_sizes : sequence of int
        Tracked vertices of each obstacle with no memory.
    space : VisualMotorSpace
        The planning space the plan was made in (re-plans reuse its cached estimates).
    planner, qp, follow, settings : optional
        The planner's, the QP's, the follower's and the re-planning settings.
    grow : bool
        Append the readings to the memories.
    rng : Generator, int or None
        The re-plans' random source.

    Returns
    -------
    ReplanResult
    """
    t0 = time.perf_counter()
    planner = planner if planner is not None else UVSPlannerSettings()
    qp = qp if qp is not None else QPSettings()
    follow = follow if follow is not None else FollowSettings()
    settings = settings if settings is not None else ReplanSettings()
    rng = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
    M, N = problem.n_features, problem.n_joints
    s_goal = as_array(s_goal, "s_goal", shape=(M,), allow_nan=True)
    clock = Clock(arm)
    if settings.projective:
        pred = space.predictor
        known_batch, views = memory_known_points(pred, settings.structure_samples)
        if settings.camera_field:
            readings = pred.readings.reshape(pred.n_samples, -1, 2)
            models: list[ObstacleModel] = [
                FieldObstacleModel(N, int(v), known_batch, views, pred.q, readings,
                                   settings.model)
                for v in new_obstacle_sizes]
        else:
            models = [ProjectiveObstacleModel(N, int(v), known_batch, views, settings.model)
                      for v in new_obstacle_sizes]
    else:
        models = [ObstacleModel(N, int(v), settings.model) for v in new_obstacle_sizes]
    inner = MemorySource(problem.target_db, problem.obstacle_dbs, k=planner.k,
                         estimator=planner.estimator, grow=grow)
    source = ReplanSource(inner, models, clock, use_velocity=settings.use_velocity)
    qp = dataclasses.replace(qp, zeta_fov=problem.zeta_fov, zeta_vov=problem.zeta_vov,
                             joint_margin=problem.joint_margin)
    q_lo, q_hi = servo_box(problem, settings.memory_box)
    servo = QPServo(N, M, q_lo, q_hi, problem.image_size,
                    obstacle_sizes=[*problem.obstacle_sizes, *new_obstacle_sizes], settings=qp)
    law = qp_law(servo)
    q_goal = None if the_plan.n_waypoints == 0 else the_plan.q[-1].copy()
    f = _Follower(problem, space, planner, settings, clock, camera, models, s_goal, q_goal, rng)
    f.current_image = lambda: source.last_s
    if settings.reuse_goal_tree and len(the_plan.trees) == 2:
        f.goal_tree = the_plan.trees[1]
    monitor = _Monitor(f)
    seg_settings = LoopSettings(
        max_steps=follow.segment_steps, tol_px=follow.pass_px, settle_steps=1,
        lost_patience=follow.final.lost_patience, stall_steps=0,
        infeasible_patience=follow.infeasible_patience)
    segments: list[LoopResult] = []
    goals: list[Array] = []
    plans = [the_plan]
    events: list[ReplanEvent] = []
    skipped = 0
    waited = 0
    stalls = 0
    status = reason = ""
    current = the_plan
    waypoints = _waypoints(current, follow.spacing_px)
    w_index = 0
    final_budget = follow.final.max_steps
    while True:
        final = w_index >= len(waypoints)
        target = s_goal if final else current.s[waypoints[w_index]]
        f.set_rest(current, int(waypoints[w_index]) if not final else current.n_waypoints - 1)
        if final:
            loop = dataclasses.replace(follow.final, max_steps=max(final_budget, 1))
        else:
            loop = seg_settings
        # The pull toward the waypoint's joints; in the final servo toward the goal's, fading
        # out near the goal image, where the image alone decides (the goal joints are an
        # estimate: a full pull toward them held the image error above the tolerance).
        if final:
            on = q_goal is not None and settings.final_fade_px > 0
            servo.set_joint_reference(q_goal if on else None, settings.joint_weight if on
                                      else 0.0, fade_px=settings.final_fade_px)
        else:
            servo.set_joint_reference(current.q[waypoints[w_index]], settings.joint_weight)
        res = run_servo(clock, camera, target, source, law, loop, q_limits=problem.limits,
                        supervisor=monitor)
        segments.append(res)
        if not final:
            goals.append(target)
        if final:
            final_budget -= res.steps
        stalled = (settings.replan and stalls < settings.stall_replans
                   and any(m.ready for m in models)
                   and ((final and res.status == "blocked")
                        or (not final and res.status == "max_steps")))
        if stalled:
            stalls += 1
            f.pending = "replan"
            # The whole way to the goal: the monitor's rejoin points belong to a state the
            # arm has left.
            f.repair_goal, f.rejoin = None, []
            res = dataclasses.replace(res, reason=f"stalled off the plan: {res.reason}")
        if res.status == "interrupted" or stalled:
            action, f.pending = f.pending, None
            if action == "explore":
                f.explore(source)
                continue
            q_now = clock.read_joints()
            f.last_replan = clock.steps
            if f.goal_blocked(q_now):
                k = f.goal_clear_in(settings.wait_steps - waited)
                if k is None:
                    status = "blocked_by_new_obstacle"
                    reason = "the goal image is predicted within zeta_vov of a new obstacle"
                    break
                # A moving obstacle passing over the goal: hold (the QP keeps the margins),
                # then re-plan at once.
                logger.info("step %d: the goal is blocked by a moving obstacle for about %d "
                            "steps: holding", clock.steps, k)
                here = source.last_s if source.last_s is not None else res.s_used[-1]
                servo.set_joint_reference(None, 0.0)
                held = run_servo(clock, camera, np.asarray(here, float), source, law,
                                 dataclasses.replace(seg_settings, max_steps=k, tol_px=1e-9,
                                                     settle_steps=k + 1), q_limits=problem.limits)
                segments.append(held)
                goals.append(np.asarray(here, float))
                waited += held.steps
                if held.status in ("lost_features", "infeasible"):
                    status, reason = held.status, f"while holding: {held.reason}"
                    break
                f.last_replan = -10**9
                continue
            t1, c1 = time.perf_counter(), time.thread_time()
            # The start's margin as the planner sees it: the memory's image at q_now.
            pred = space.predictor.predict(q_now)
            s_now = pred.s if pred.ok else res.s_used[-1]
            checked = space.with_checks(f.checks(q_now, s_now),
                                        f.screen(q_now, s_now, exact=True))
            new = _repair(problem, checked, planner, settings, current, q_now, s_goal, q_goal,
                          f.repair_goal, f.rejoin, rng, f.screen(q_now, s_now),
                          f.goal_tree if settings.reuse_goal_tree else None)
            dt, cpu = time.perf_counter() - t1, time.thread_time() - c1
            method = {"detour": "detour", "repair": "repair"}.get(new.planner, "full")
            if settings.reuse_goal_tree and method == "full" and len(new.trees) == 2:
                f.goal_tree = new.trees[1]
            if not stalled:   # the stall re-plans have their own budget
                f.replans += 1
            detected = min((m.seen_step for m in models if m.seen_step is not None),
                           default=clock.steps)
            events.append(ReplanEvent(clock.steps, detected, new.status, dt,
                                      clock.steps - detected, res.reason, cpu, method,
                                      "stall" if stalled else "monitor"))
            logger.info("re-plan at step %d: %s by %s (%.3f s, CPU %.3f s; search %.3f s, "
                        "shortcut %.3f s, %d iterations): %s", clock.steps, new.status, method,
                        dt, cpu, new.search_time, new.shortcut_time, new.iterations, res.reason)
            if new.solved:
                current = new
                plans.append(new)
                waypoints = _waypoints(current, follow.spacing_px)
                w_index = 0
            elif stalled and not final:
                skipped += 1
                w_index += 1
            continue
        if res.status in ("lost_features", "infeasible"):
            status, reason = res.status, f"while following: {res.reason}"
            break
        if final:
            if res.status == "max_steps" and final_budget > 0:
                continue
            status, reason = res.status, res.reason
            break
        if res.status != "converged":
            skipped += 1
        w_index += 1
    if status == "blocked_by_new_obstacle":
        replan_status = status
    elif any(e.status == "exact_solution" for e in events):
        replan_status = "replanned"
    elif events or (not settings.replan and any(m.seen for m in models)):
        replan_status = "kept_plan"
    else:
        replan_status = "not_needed"
    out = _assemble(status, reason, the_plan, s_goal, segments, goals, skipped, t0)
    return ReplanResult(out, replan_status, plans, events, f.explored,
                        [m.seen_step for m in models], [m.ready_step for m in models],
                        f.warm_time)


def _repair(problem: VisualMotorProblem, space: VisualMotorSpace, planner: UVSPlannerSettings,
            settings: ReplanSettings, current: Plan, q_now: Array, s_goal: Array,
            q_goal: Array | None, local_goal: Array | None, rejoin: Sequence[int],
            rng: np.random.Generator,
            screen: Callable[[Array, Array], Array] | None = None,
            goal_tree: tuple[Array, NDArray[np.intp]] | None = None) -> Plan:
    """A new plan from ``q_now``: first the local detour (:func:`~uvsopt.planning.detour.
    detour`, a bounded number of state checks) back onto a safe waypoint of the current plan
    past its unsafe part (``rejoin``); else a short UVSBiRRT search to ``local_goal`` joined to
    the rest of the current plan; else (or when it fails) a plan to the goal itself."""
    budget = settings.time_limit
    t0 = time.perf_counter()
    if settings.detour is not None:
        local = detour(space, current, q_now, rejoin, settings.detour, rng, screen)
        if local is not None:
            return dataclasses.replace(local, total_time=time.perf_counter() - t0)
    if local_goal is not None:
        k = int(np.argmin(np.linalg.norm(current.q - local_goal, axis=1)))
        rest_ok = bool(space.states_batch(np.asarray(current.q[k:], float))[2].all())
        if rest_ok:
            head = plan(problem, q_now, current.s[k], planner, q_goal=current.q[k],
                        time_limit=settings.repair_time_limit, rng=rng,
                        space=_near_segment(space, q_now, current.q[k],
                                            settings.repair_radius))
            if head.solved:
                joined = dataclasses.replace(
                    head, planner="repair", q=np.vstack([head.q, current.q[k + 1:]]),
                    s=np.vstack([head.s, current.s[k + 1:]]),
                    J=np.concatenate([head.J, current.J[k + 1:]]),
                    J_obstacles=tuple(np.concatenate([a, b[k + 1:]]) for a, b in zip(
                        head.J_obstacles, current.J_obstacles, strict=True)),
                    s_obstacles=tuple(np.vstack([a, b[k + 1:]]) for a, b in zip(
                        head.s_obstacles, current.s_obstacles, strict=True)),
                    total_time=time.perf_counter() - t0)
                return joined
        budget = max(budget - (time.perf_counter() - t0), 0.05)
    full = plan(problem, q_now, s_goal, planner, q_goal=q_goal, time_limit=budget, rng=rng,
                space=space, goal_tree=goal_tree)
    return dataclasses.replace(full, total_time=time.perf_counter() - t0)


def _near_segment(space: VisualMotorSpace, a: Array, b: Array, radius: float
                  ) -> VisualMotorSpace:
    """``space`` sampling only within ``radius`` (rad) of the joint segment ``a``-``b`` (the
    space itself for ``radius`` 0 or when no sample is that near)."""
    if radius <= 0:
        return space
    n = max(2, int(np.ceil(float(np.linalg.norm(b - a)) / (0.5 * radius))) + 1)
    points = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    pool = space.predictor.samples_near(points, radius)
    return space.sampling_only(pool) if pool.size else space


def _waypoints(the_plan: Plan, spacing_px: float) -> NDArray[np.intp]:
    w = intermediate_goals(the_plan.s, spacing_px)
    if w.size and w[-1] == the_plan.n_waypoints - 1:
        w = w[:-1]
    return w


def _assemble(status: str, reason: str, the_plan: Plan, s_goal: Array,
              segments: list[LoopResult], goals: list[Array], skipped: int,
              t0: float) -> PlanAndServoResult:
    """One result from the servo runs: each run's first row is the previous run's last
    (exploratory steps between runs are in the system's log, not here)."""
    q, s, used, seg = [], [], [], []
    for k, res in enumerate(segments):
        first = 0 if k == 0 else 1
        q.append(res.q[first:])
        s.append(res.s[first:])
        used.append(res.s_used[first:])
        seg.append(np.full(len(res.q) - first, k, dtype=np.intp))
    s_used = np.concatenate(used)
    M = len(s_goal)
    return PlanAndServoResult(
        status=status, reason=reason, plan=the_plan,
        goals=np.array(goals) if goals else np.empty((0, M)),
        goal_waypoints=np.arange(len(goals), dtype=np.intp), segments=segments,
        q=np.concatenate(q), s=np.concatenate(s), s_used=s_used,
        error_px=np.array([image_error_rms(x, s_goal) for x in s_used]),
        segment=np.concatenate(seg), skipped_goals=int(skipped),
        planning_time=the_plan.total_time,
        follow_time=float(sum(float(np.sum(r.step_time)) for r in segments)),
        total_time=time.perf_counter() - t0,
    )
