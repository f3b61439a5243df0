"""Recovering a start that is predicted unsafe: the QP restores the margins, then planning goes on.

The planner refuses a start state whose predicted features violate a constraint (a target point
within ``zeta_vov`` of an obstacle, within ``zeta_fov`` of the border, or a joint within the
joint margin of its limit): no tree can grow from it. Such a start is not the end of the task.
:func:`recover_start` servos from the readings, with the constrained QP step whose goal image
is the current one: its objective is the smallest image motion, its velocity dampers require
every margin below its safety distance to grow, so the step moves the arm out of the margins
and no further. It stops as soon as the planner's check of the reached state passes and the
measured margins are kept; a start that the steps cannot make safe within the budget (or
where the memory predicts nothing) is reported ``unrecoverable``.

While the planner's check fails, the step is taken on the planner's prediction at the reading
(what blocks planning); once the prediction is free but a measured margin is not, on the
measured features (outliers replaced by the memory).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive
from uvsopt.constraints import Violations, violations
from uvsopt.control.law import image_error_rms
from uvsopt.control.loop import LoopResult, StepRecord
from uvsopt.control.protocols import Arm, Camera, ObstacleCamera
from uvsopt.control.qp import QPServo, QPSettings
from uvsopt.control.qp_law import qp_law
from uvsopt.control.sources import JacobianEstimate, MemorySource
from uvsopt.errors import InputTypeError
from uvsopt.planning.space import VisualMotorSpace
from uvsopt.problem import VisualMotorProblem

__all__ = ["RECOVERY_STATUSES", "RecoverySettings", "StartRecovery", "recover_start",
           "recovery_servo"]

Array = NDArray[np.float64]

#: ``"not_needed"`` (the start was safe), ``"recovered"`` or ``"unrecoverable"``.
RECOVERY_STATUSES = ("not_needed", "recovered", "unrecoverable")


@dataclass(frozen=True)
class RecoverySettings:
    """How a start inside a margin is recovered.

    Attributes
    ----------
    max_steps : int
        Step budget; a start not made safe within it is unrecoverable.
    stall_steps : int
        Give up after this many consecutive steps of less than ``min_step`` (radians,
        infinity norm): the QP finds no motion that restores the margins.
    min_step : float
    extra_px : float
        The recovery's QP keeps the safety distances grown by this (pixels): its dampers
        drive a margin toward its safety distance and would reach it only in the limit. The
        recovery ends once the predicted margins are ``extra_px / 2`` beyond the safety
        distances (and the measured ones not below them).
    """

    max_steps: int = 60
    stall_steps: int = 8
    min_step: float = 1e-4
    extra_px: float = 3.0

    def __post_init__(self) -> None:
        check_positive(self.max_steps, "max_steps", integer=True)
        check_positive(self.stall_steps, "stall_steps", integer=True)
        check_positive(self.min_step, "min_step")
        check_positive(self.extra_px, "extra_px")


@dataclass(frozen=True)
class StartRecovery:
    """What the recovery did.

    Attributes
    ----------
    status : str
        One of :data:`RECOVERY_STATUSES`.
    reason : str
        In words; for an unrecoverable start, what still failed.
    steps : int
        Commanded steps.
    motion_rad : float
        Joint path length of the recovery (sum of the step norms, radians).
    start_reason, final_reason : str
        The planner's check (:meth:`VisualMotorSpace.check`) at the first and the last reading.
    start_margins, final_margins : dict
        Measured ``min_fov_margin_px``, ``min_occlusion_margin_px``, ``min_joint_margin_rad``
        and the predicted ``predicted_min_fov_margin_px``, ``predicted_min_occlusion_margin_px``
        at the first and the last reading.
    loop : LoopResult
        The readings and steps (``q`` (T, N), ``s`` (T, M), ...), as a servo run's.
    """

    status: str
    reason: str
    steps: int
    motion_rad: float
    start_reason: str
    final_reason: str
    start_margins: dict[str, float]
    final_margins: dict[str, float]
    loop: LoopResult

    @property
    def ok(self) -> bool:
        """Whether planning can go on (not needed, or recovered)."""
        return self.status != "unrecoverable"

    def metrics(self) -> dict[str, Any]:
        """The recovery as flat metrics (``recovery_*``)."""
        out: dict[str, Any] = {"recovery_status": self.status, "recovery_steps": self.steps,
                               "recovery_motion_rad": self.motion_rad,
                               "recovery_start_reason": self.start_reason,
                               "recovery_final_reason": self.final_reason}
        out.update({f"recovery_start_{k}": v for k, v in self.start_margins.items()})
        out.update({f"recovery_final_{k}": v for k, v in self.final_margins.items()})
        return out


def _margins(measured: Violations, predicted: Violations | None) -> dict[str, float]:
    out = {"min_fov_margin_px": measured.min_fov_margin,
           "min_occlusion_margin_px": measured.min_vov_margin,
           "min_joint_margin_rad": measured.min_joint_margin}
    if predicted is not None:
        out["predicted_min_fov_margin_px"] = predicted.min_fov_margin
        out["predicted_min_occlusion_margin_px"] = predicted.min_vov_margin
    return {k: float(v) for k, v in out.items()}


def recovery_servo(problem: VisualMotorProblem, qp: QPSettings | None = None,
                   settings: RecoverySettings | None = None) -> QPServo:
    """The recovery's QP: the problem's, with the safety distances grown by ``extra_px``."""
    settings = settings if settings is not None else RecoverySettings()
    qp = qp if qp is not None else QPSettings()
    zf, zv = problem.zeta_fov + settings.extra_px, problem.zeta_vov + settings.extra_px
    grown = dataclasses.replace(
        qp, zeta_fov=zf, zeta_vov=zv, joint_margin=problem.joint_margin,
        influence_fov=max(qp.influence_fov, zf + 1.0),
        influence_vov=max(qp.influence_vov, zv + 1.0))
    return QPServo(problem.n_joints, problem.n_features, problem.q_lower, problem.q_upper,
                   problem.image_size, obstacle_sizes=list(problem.obstacle_sizes),
                   settings=grown)


def recover_start(
    arm: Arm,
    camera: Camera,
    space: VisualMotorSpace,
    servo: QPServo,
    source: MemorySource,
    settings: RecoverySettings | None = None,
    *,
    q_limits: tuple[Any, Any] | None = None,
    callbacks: Sequence[Callable[[int, Array, Array], None]] = (),
) -> StartRecovery:
    """Servo out of the margins until the planner's check passes at the reading.

    Parameters
    ----------
    arm, camera : Arm, Camera
        The loop's protocols; a camera that also tracks the obstacles
        (``read_obstacle_features``) lets the measured occlusion margins be kept too.
    space : VisualMotorSpace
        The planner's space: its check decides when the start is safe, and its prediction
        is what the step restores while the check fails.
    servo : QPServo
        The constrained step, e.g. :func:`recovery_servo` (the space's margins, grown).
    source : MemorySource
        Jacobians and outlier replacement of the measured readings.
    settings : RecoverySettings, optional
    q_limits : (array (N,), array (N,)), optional
        The arm's joint limits; every command keeps ``q + dq`` inside them.
    callbacks : sequence of callables ``(t, q, s)``
        Called after every step.

    Returns
    -------
    StartRecovery
        ``"not_needed"`` with no step when the first reading is safe.
    """
    settings = settings if settings is not None else RecoverySettings()
    if not isinstance(settings, RecoverySettings):
        raise InputTypeError(
            f"settings must be a RecoverySettings, got {type(settings).__name__}")
    N, M = space.n_joints, space.predictor.n_features
    law = qp_law(servo)
    tracks_obstacles = isinstance(camera, ObstacleCamera) and bool(source.obstacle_dbs)
    lo, hi = (None, None) if q_limits is None else (
        as_array(q_limits[0], "q_limits[0]", shape=(N,)),
        as_array(q_limits[1], "q_limits[1]", shape=(N,)))
    qs: list[Array] = []
    ss: list[Array] = []
    used: list[Array] = []
    replaced: list[NDArray[np.bool_]] = []
    times: list[float] = []
    records: list[StepRecord] = []
    first: dict[str, float] = {}
    start_reason = ""
    motion, slow = 0.0, 0
    status, reason, final_reason, last = "unrecoverable", "", "", {}
    for t in range(settings.max_steps + 1):
        t0 = time.perf_counter()
        q = as_array(arm.read_joints(), "arm.read_joints()", shape=(N,))
        s = as_array(camera.read_features(), "camera.read_features()", shape=(M,),
                     allow_nan=True)
        s_obs = tuple(np.asarray(x, float) for x in camera.read_obstacle_features()) \
            if tracks_obstacles else ()
        est = source.estimate(q, s, s_obs)
        check = space.check(q)
        measured = violations(est.s, [o for o in est.s_obstacles if np.isfinite(o).all()],
                              space.image_size, space.zeta_fov, space.zeta_vov, q=q,
                              lower=space.q_lower, upper=space.q_upper,
                              joint_margin=space.joint_margin)
        last = _margins(measured, check.violations)
        final_reason = check.reason
        if t == 0:
            first, start_reason = last, check.reason
        qs.append(q)
        ss.append(s)
        used.append(est.s)
        replaced.append(np.asarray(est.replaced, bool))
        half = 0.5 * settings.extra_px
        safe = (check.valid and not measured.any and check.violations is not None
                and check.violations.min_fov_margin >= space.zeta_fov + half
                and check.violations.min_vov_margin >= space.zeta_vov + half)
        if safe:
            status = "not_needed" if t == 0 else "recovered"
            reason = ("the start is safe" if t == 0 else
                      f"the planner's check passes after {t} steps")
            records.append(StepRecord(est.status))
            times.append(time.perf_counter() - t0)
            break
        if check.violations is None:
            reason = f"the memory predicts nothing at the start ({check.reason})"
            records.append(StepRecord(est.status))
            times.append(time.perf_counter() - t0)
            break
        if t == settings.max_steps:
            reason = (f"still {check.reason!r} for the planner after {t} steps"
                      if not check.valid else f"measured margins still violated after {t} steps")
            records.append(StepRecord(est.status))
            times.append(time.perf_counter() - t0)
            break
        if not check.valid:
            p = check.prediction
            est_step = JacobianEstimate(J=p.J, s=p.s, replaced=np.zeros(M // 2, bool),
                                        s_obstacles=p.s_obstacles, J_obstacles=p.J_obstacles)
        else:
            est_step = est
        s_here = np.where(np.isfinite(est_step.s), est_step.s, est.s)
        dq, report = law(q, s_here, s_here, est_step)
        dq = np.asarray(dq, float)
        if lo is not None and hi is not None:
            dq = np.clip(q + dq, lo, hi) - q
        if not np.isfinite(dq).all():
            dq = np.zeros(N)
        records.append(StepRecord(est.status, report))
        times.append(time.perf_counter() - t0)
        step = float(np.max(np.abs(dq)))
        slow = slow + 1 if step < settings.min_step else 0
        if slow >= settings.stall_steps:
            reason = (f"no step restores the margins ({check.reason!r} for the planner after "
                      f"{t + 1} steps)")
            break
        arm.command(dq)
        motion += float(np.linalg.norm(dq))
        for cb in callbacks:
            cb(t + 1, q + dq, s)
    steps = len(qs) - 1
    S_used = np.array(used)
    goal = S_used[0]
    loop = LoopResult(
        status="converged" if status != "unrecoverable" else "blocked", steps=steps,
        q=np.array(qs), s=np.array(ss), s_used=S_used,
        error_px=np.array([image_error_rms(x, goal) for x in S_used]),
        replaced=np.array(replaced), step_time=np.array(times), records=records,
        reason=reason,
    )
    return StartRecovery(status=status, reason=reason, steps=steps, motion_rad=motion,
                         start_reason=start_reason, final_reason=final_reason,
                         start_margins=first, final_margins=last, loop=loop)
