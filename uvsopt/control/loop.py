"""The closed servo loop, talking to the arm and the camera through two small protocols.

A real robot driver implements :class:`~uvsopt.control.protocols.Arm` (read joints, command a
joint step) and :class:`~uvsopt.control.protocols.Camera` (read features); so does the
simulator. This module never imports it.

Each step: read (q, s); get a Jacobian (and, with memory, outlier-replaced features) from a
:class:`~uvsopt.control.sources.JacobianSource`; compute a step with a step law
(:mod:`uvsopt.control.step`, :mod:`uvsopt.control.qp_law`); command it; let the source learn
from the new reading. :class:`~uvsopt.control.stopping.StopRules` says when to stop.

Time (:mod:`uvsopt.control.timing`): one step per camera frame. Readings are stamped; a stale
reading is predicted forward to now with the current Jacobian estimate, or the step held, and
the source learns from each new frame paired with the joints at its capture time. A
:class:`~uvsopt.control.watchdog.Watchdog` may command zero velocity and end the run.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array
from uvsopt.control.features import FeatureModel, ImagePoints
from uvsopt.control.protocols import Arm, Camera, ObstacleCamera
from uvsopt.control.qp_law import QPLaw, qp_law
from uvsopt.control.sources import (
    BroydenSource,
    JacobianEstimate,
    JacobianSource,
    MemorySource,
    orthogonal_motions,
)
from uvsopt.control.step import ConstraintEvent, StepLaw, StepReport, pinv_law
from uvsopt.control.stopping import STATUSES, LoopSettings, ReadingSummary, StopRules
from uvsopt.control.timing import LoopTiming, ReadingClock
from uvsopt.control.watchdog import ENDING_TRIGGERS, TRIGGERS, Watchdog, WatchdogSettings
from uvsopt.errors import InputError

# The loop's building blocks live in their own modules; these names stay importable from here.
__all__ = [
    "STATUSES",
    "Arm",
    "BroydenSource",
    "Camera",
    "ConstraintEvent",
    "FeatureModel",
    "ImagePoints",
    "JacobianEstimate",
    "JacobianSource",
    "LoopResult",
    "LoopSettings",
    "MemorySource",
    "ObstacleCamera",
    "QPLaw",
    "StepLaw",
    "StepRecord",
    "StepReport",
    "Supervisor",
    "orthogonal_motions",
    "pinv_law",
    "qp_law",
    "run_servo",
]

Array = NDArray[np.float64]
log = logging.getLogger(__name__)


@runtime_checkable
class Supervisor(Protocol):
    """Watches a run and may replace the law's step (after the stopping rules passed)."""

    def adjust(self, t: int, q: Array, dq: Array, summary: ReadingSummary) -> Array:
        """The step (N,) to command at reading ``t`` instead of the law's ``dq``."""
        ...

    # A supervisor may also define ``interrupt(t, q, summary) -> str | None``: a reason ends the
    # run at reading ``t`` with status ``"interrupted"`` (the caller acts, then servos on).


@dataclass(frozen=True)
class StepRecord:
    """What the loop records of one reading and the step taken from it.

    Attributes
    ----------
    estimate_status : str
        The Jacobian source's status at the reading.
    report : StepReport or None
        The law's report; None at the reading that ended the run (no step was taken).
    clipped : bool
        The loop's guard changed the law's step (joint limits, or a non-finite step).
    guard : str
        What the guard did.
    guard_clipped : bool
        The law asked for a step out of the joint limits, which the guard clipped (a law's
        failure the guard hides, so the judge counts it).
    """

    estimate_status: str
    report: StepReport | None = None
    clipped: bool = False
    guard: str = ""
    guard_clipped: bool = False

    def as_info(self) -> dict[str, Any]:
        """The record as one plain mapping: ``status``, the report's fields, the guard's."""
        out: dict[str, Any] = {"status": self.estimate_status}
        if self.report is not None:
            out.update(self.report.as_info())
        if self.clipped:
            out["clipped"] = True
            out["guard"] = self.guard
            out["guard_clipped"] = self.guard_clipped
        return out


@dataclass
class LoopResult:
    """The closed loop's outcome and per-step log.

    ``status`` is one of :data:`STATUSES`; ``reason`` says in words why the loop stopped.
    ``records[t]`` is what step t's estimate and law reported (for the QP law: status, solve
    time, slack, binding constraints and measured margins) and whether the loop's joint-limit
    guard changed the step (``guard_clipped`` when the law asked for a step out of the joint
    limits); :attr:`info` gives the same as plain mappings.
    ``constraint_events`` lists every probable margin violation the law reported
    (``{"step", "constraint", "margin_px", "estimated_margin_px"}``, see
    :class:`~uvsopt.control.qp_law.QPLaw`); with any, a converged run ends
    ``"converged_after_violation"``.
    """

    status: str
    steps: int
    q: Array                      # (T, N) joint readings per step
    s: Array                      # (T, M) measured features
    s_used: Array                 # (T, M) features servoed on (outliers replaced)
    error_px: Array               # (T,) RMS image error of s_used
    replaced: NDArray[np.bool_]   # (T, m)
    step_time: Array              # (T,) seconds of computation per step (wall clock)
    records: list[StepRecord] = field(default_factory=list)
    reason: str = ""
    constraint_events: list[dict[str, Any]] = field(default_factory=list)
    #: (T,) the same steps in the loop thread's CPU seconds: what the step costs, not inflated
    #: by other processes sharing the cores (empty for a result built without it)
    step_cpu_time: Array = field(default_factory=lambda: np.zeros(0))
    watchdog_trips: dict[str, int] = field(default_factory=dict)
    timing: dict[str, Any] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        """Reached the goal with no constraint event on the way (status ``"converged"``)."""
        return self.status == "converged"

    @cached_property
    def info(self) -> list[dict[str, Any]]:
        """Each step's record as a plain mapping (:meth:`StepRecord.as_info`)."""
        return [r.as_info() for r in self.records]

    def log_arrays(self) -> dict[str, NDArray[Any]]:
        """The per-step log as arrays (for ``np.savez``): NaN / "" where a step has no value."""
        reports = [r.report for r in self.records]

        def column(key: str) -> Array:
            return np.array([np.nan if r is None or getattr(r, key) is None
                             else float(getattr(r, key)) for r in reports])

        return {
            "q": self.q, "s": self.s, "s_used": self.s_used, "error_px": self.error_px,
            "replaced": self.replaced, "step_time": self.step_time,
            "step_cpu_time": self.step_cpu_time,
            "law_status": np.array(["" if r is None else r.law_status for r in reports]),
            "estimate_status": np.array([r.estimate_status for r in self.records]),
            "active": np.array([",".join(r.active or ()) if r is not None else ""
                                for r in reports]),
            "n_active": column("n_active"), "max_slack": column("max_slack"),
            "qp_solve_time": column("qp_solve_time"),
            "min_fov_margin_px": column("min_fov_margin_px"),
            "min_occlusion_margin_px": column("min_occlusion_margin_px"),
            "clipped": np.array([r.clipped for r in self.records]),
            "guard_clipped": np.array([r.guard_clipped for r in self.records]),
            "constraint_events": np.array([0 if r is None else len(r.constraint_events)
                                           for r in reports]),
        }


_LIMIT_CLIP = "step clipped to the joint limits"


def _guard(dq: Array, q: Array, limits: tuple[Array, Array] | None) -> tuple[Array, list[str]]:
    """The command actually sent: finite, and with q + dq inside the joint limits."""
    notes = []
    if dq.shape != q.shape or not np.isfinite(dq).all():
        notes.append("non-finite or mis-shaped step replaced by zero")
        dq = np.zeros_like(q)
    if limits is not None:
        lo, hi = limits
        # (np.clip and np.array_equal cost several times their arithmetic on (N,) arrays)
        clipped = np.minimum(np.maximum(dq, np.minimum(lo - q, 0.0)), np.maximum(hi - q, 0.0))
        if not (clipped == dq).all():
            notes.append(_LIMIT_CLIP)
            dq = clipped
    return dq, notes


def run_servo(
    arm: Arm,
    camera: Camera,
    s_goal: Array,
    source: JacobianSource,
    law: StepLaw | None = None,
    settings: LoopSettings | None = None,
    *,
    q_limits: tuple[Any, Any] | None = None,
    callbacks: Sequence[Callable[[int, Array, Array], None]] = (),
    features: FeatureModel | None = None,
    supervisor: Supervisor | None = None,
    timing: LoopTiming | None = None,
    watchdog: WatchdogSettings | None = None,
) -> LoopResult:
    """Servo from the current reading to the goal image ``s_goal`` (M,), readings only.

    Parameters
    ----------
    arm, camera : Arm, Camera
        The two protocols.
    s_goal : array (M,)
        The goal image (teach by showing), pixels.
    source : JacobianSource
        Broyden, or a visual-motor memory.
    law : StepLaw, optional
        ``law(q, s, s_goal, estimate) -> (dq, StepReport)``; default :func:`pinv_law`. A law
        that returns a plain mapping instead of a report is read with
        :meth:`StepReport.from_info`.
    settings : LoopSettings, optional
    q_limits : (array (N,), array (N,)), optional
        Joint limits of the arm (what its driver publishes, not a model). Every command is
        clipped so that the read q plus the step stays inside them, whatever the law asked; a
        joint already outside is only allowed to move back. Clipped steps are marked in the log.
    callbacks : sequence of callables ``(t, q, s)``
        Called after every step with the new reading.
    features : FeatureModel, optional
        What is servoed on: the camera's readings are mapped to features, and ``s_goal``,
        the source, the law and the stopping rules are in those features. Default:
        :class:`~uvsopt.control.features.ImagePoints` (the readings themselves).
    supervisor : Supervisor, optional
        May replace the law's step after the stopping rules passed (e.g. the trifocal servo's
        probing motions when it is stuck).
    timing : LoopTiming, optional
        The frame period and the handling of stale readings (default :class:`LoopTiming`:
        latency-aware). Readings of a driver without timestamps are never stale.
    watchdog : WatchdogSettings, optional
        The watchdog's limits (default: none). A trip commands zero; the trips of
        :data:`~uvsopt.control.watchdog.ENDING_TRIGGERS` end the run with the status
        ``watchdog_<trigger>``; every trip is counted in :attr:`LoopResult.watchdog_trips`.

    Returns
    -------
    LoopResult
        Never raises for a failure of the method: a lost target, a stalled or blocked servo and
        an infeasible constraint set end the loop with their status (see :data:`STATUSES`).
    """
    settings = settings or LoopSettings()
    law = law or pinv_law()
    s_goal = as_array(s_goal, "s_goal", (None,))
    limits = None
    if q_limits is not None:
        limits = (as_array(q_limits[0], "q_limits[0]", (None,)),
                  as_array(q_limits[1], "q_limits[1]", (None,)))
    qs, ss, used, errs, reps, times, cpu = [], [], [], [], [], [], []
    records: list[StepRecord] = []
    events: list[dict[str, Any]] = []
    rules = StopRules(settings)
    status, reason = "max_steps", f"the budget of {settings.max_steps} steps ran out"
    model = features if features is not None else ImagePoints()
    clock = ReadingClock(arm, camera, timing if timing is not None else LoopTiming())
    dog = (Watchdog(watchdog, clock.timing.frame_period_s)
           if watchdog is not None and watchdog.enabled else None)
    q = clock.read_joints()
    reading = clock.read_features()
    s = model.features(reading.reading)
    if s.shape != s_goal.shape:
        raise InputError(
            f"s_goal must have shape {s.shape} like the features, got {s_goal.shape}"
        )
    if limits is not None and not (limits[0].shape == limits[1].shape == q.shape):
        raise InputError(
            f"q_limits must be two arrays of shape {q.shape} like the joints, got "
            f"{limits[0].shape} and {limits[1].shape}"
        )
    q_then, learn = clock.pairing(q, reading)
    if learn:
        source.observe(q_then, s)
    read_obstacles = camera.read_obstacle_features if isinstance(camera, ObstacleCamera) else (
        lambda: ())
    so = read_obstacles()
    stop_arm = False
    for t in range(settings.max_steps + 1):
        t0, c0 = time.perf_counter(), time.thread_time()
        est = source.estimate(q_then, s, so)
        est, held = clock.forward(est, q, reading, q_then)
        summary = model.summarize(s, est, s_goal, settings.tol_px)
        err, tracked = summary.error_px, summary.tracked
        stop = rules.check(t, summary)
        if stop is None and dog is not None:
            trip = dog.check_reading(clock.now, reading.stamp, summary.n_measured)
            if trip is not None:
                stop, stop_arm = (f"watchdog_{trip}", f"watchdog: {TRIGGERS[trip]}"), True
        if stop is None and supervisor is not None and hasattr(supervisor, "interrupt"):
            why = supervisor.interrupt(t, q, summary)  # e.g. a re-planning follower's monitor
            stop = None if why is None else ("interrupted", why)
        qs.append(q)
        ss.append(s)
        used.append(est.s)
        errs.append(err)
        reps.append(est.replaced)
        if stop is not None:
            status, reason = stop
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            records.append(StepRecord(est.status))
            break
        if held:
            dq, report = np.zeros(len(q)), StepReport("hold_stale")
        elif tracked:
            dq, out = law(q, s, s_goal, est)
            report = StepReport.from_info(out)
        else:
            dq, report = np.zeros(len(q)), StepReport("hold")
        if supervisor is not None:
            dq = supervisor.adjust(t, q, np.asarray(dq, dtype=float), summary)
        dq, notes = _guard(np.asarray(dq, dtype=float), q, limits)
        trip = None if dog is None else dog.check_command(dq, time.perf_counter() - t0)
        if trip is not None:
            dq = np.zeros_like(dq)
            notes.append(f"watchdog: {trip}, zero commanded")
        events += [{"step": t, **ev.as_dict()} for ev in report.constraint_events]
        rules.stepped(report)
        times.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        records.append(StepRecord(est.status, report, bool(notes), "; ".join(notes),
                                  _LIMIT_CLIP in notes))
        if trip in ENDING_TRIGGERS:
            status, reason = f"watchdog_{trip}", f"watchdog: {TRIGGERS[trip]}"
            stop_arm = True
            break
        arm.command(dq)
        if dog is not None:
            dog.commanded(dq)
        clock.stepped(dq)
        q = clock.read_joints()
        reading = clock.read_features()
        s = model.features(reading.reading)
        so = read_obstacles()
        q_then, learn = clock.pairing(q, reading)
        if learn:
            source.observe(q_then, s)
        for cb in callbacks:
            cb(t, q, s)
    if stop_arm:
        # A protective stop: zero velocity commanded (the arm does not keep the last one).
        arm.command(np.zeros(len(q)))
    if status == "converged" and events:
        status = "converged_after_violation"
        reason += (f"; but {len(events)} constraint event(s) on the way (first: "
                   f"{events[0]['constraint']} lost at step {events[0]['step']}, "
                   f"{events[0]['margin_px']:.3g} px from its limit before)")
    log.info("servo ended: %s after %d steps (%s)", status, len(errs) - 1, reason)
    return LoopResult(
        status=status,
        steps=len(errs) - 1,
        q=np.array(qs),
        s=np.array(ss),
        s_used=np.array(used),
        error_px=np.array(errs),
        replaced=np.array(reps),
        step_time=np.array(times),
        step_cpu_time=np.array(cpu),
        records=records,
        reason=reason,
        constraint_events=events,
        watchdog_trips=dict(dog.trips) if dog is not None else {},
        timing=clock.summary(),
    )
