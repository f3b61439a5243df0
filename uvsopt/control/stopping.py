"""When a servo loop stops: settled, lost, stalled or blocked, infeasible, or out of budget.

One :class:`StopRules` object per run holds the counters; the loop shows it each reading
(:meth:`StopRules.check`) and each step's report (:meth:`StopRules.stepped`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uvsopt._validation import check_positive
from uvsopt.control.step import StepReport
from uvsopt.errors import InputError

__all__ = ["STATUSES", "LoopSettings", "ReadingSummary", "StopRules"]


@dataclass(frozen=True)
class LoopSettings:
    """When the loop stops.

    Attributes
    ----------
    max_steps : int
        Step budget (status ``"max_steps"``).
    tol_px : float
        RMS image error (px) below which a step counts as settled.
    settle_steps : int
        Settled steps in a row for ``"converged"``: the error below ``tol_px``, on the features
        servoed on and on the measured (tracked, not replaced) points alone. A step with no
        measured point neither counts nor breaks the row.
    lost_patience : int
        Consecutive steps with no tracked (nor replaceable) target point for
        ``"lost_features"``; also when the error stalls after this many steps with no measured
        point (the loop servoing on memory predictions alone).
    stall_steps : int
        ``"stalled"`` (or ``"blocked"``) when the error has not fallen below
        ``(1 - stall_improvement)`` times its best value for this many steps; 0: never.
    stall_improvement : float
        Relative improvement that counts as progress.
    infeasible_patience : int
        Consecutive steps in which the law could not meet its constraints (QP status
        ``"soft"`` or ``"solver_failed"``) for ``"infeasible"``; 0: never.
    """

    max_steps: int = 300
    tol_px: float = 0.5
    settle_steps: int = 1
    lost_patience: int = 20
    stall_steps: int = 60
    stall_improvement: float = 0.02
    infeasible_patience: int = 20

    def __post_init__(self) -> None:
        check_positive(self.max_steps, "max_steps", integer=True)
        check_positive(self.tol_px, "tol_px")
        check_positive(self.settle_steps, "settle_steps", integer=True)
        check_positive(self.lost_patience, "lost_patience", integer=True)
        check_positive(self.stall_steps, "stall_steps", integer=True, allow_zero=True)
        check_positive(self.stall_improvement, "stall_improvement")
        if self.stall_improvement >= 1:
            raise InputError(
                f"stall_improvement must be in (0, 1), got {self.stall_improvement!r}"
            )
        check_positive(self.infeasible_patience, "infeasible_patience", integer=True,
                       allow_zero=True)


#: Every status a servo run can end with, and what it means.
STATUSES: dict[str, str] = {
    "converged": "the image error stayed below tol_px for settle_steps steps in which target "
                 "points were measured (steps on memory predictions alone do not count), and "
                 "no constraint event was seen on the way",
    "converged_after_violation": "as converged, but on the way the tracker lost a target point "
                                 "where the image motion puts it across (or within half the "
                                 "safety distance of) the image border or an obstacle: a "
                                 "constraint event, a margin was probably violated",
    "max_steps": "the step budget ran out while the error was still falling",
    "interrupted": "the loop's supervisor ended the run (e.g. a re-planning follower whose "
                   "plan became unsafe); its caller goes on",
    "lost_features": "no target point was tracked (nor replaceable) for lost_patience steps, "
                     "or the error stopped falling while no target point had been measured "
                     "for lost_patience steps (servoing on memory predictions alone)",
    "stalled": "the image error stopped falling (a local minimum, or a wrong Jacobian)",
    "blocked": "the image error stopped falling while safety constraints were binding: the "
               "goal cannot be reached without violating a margin (or not by a local path)",
    "infeasible": "the constraints could not be met (QP soft or failed) for "
                  "infeasible_patience steps: stopped",
    "watchdog_lost_target": "the watchdog stopped the arm (zero velocity): no target point was "
                            "measured for longer than its lost_target_s",
    "watchdog_stale_reading": "the watchdog stopped the arm (zero velocity): the camera's "
                              "reading was older than its stale_s",
    "watchdog_velocity_limit": "the watchdog stopped the arm (zero velocity): a step would have "
                               "exceeded its max_joint_speed",
    "watchdog_acceleration_limit": "the watchdog stopped the arm (zero velocity): a step would "
                                   "have changed the joint velocity faster than its "
                                   "max_joint_accel",
}


@dataclass(frozen=True)
class ReadingSummary:
    """What the stopping rules see of one reading.

    Attributes
    ----------
    error_px : float
        Image error of the features servoed on (px; NaN when none is known).
    tracked : bool
        Some feature servoed on is known (measured or replaced).
    n_measured, n_units : int
        Units (image points) measured (tracked, not replaced), and units in all.
    at_goal : bool
        The measured units alone are within the tolerance of the goal.
    settled_on_average : bool
        The mean of the last readings is within a tolerance of the goal (a feature model's
        rule for noisy features; see :class:`uvsopt.trifocal.servo.TensorFeatures`).
    """

    error_px: float
    tracked: bool
    n_measured: int
    n_units: int
    at_goal: bool
    settled_on_average: bool = False


@dataclass
class StopRules:
    """The stopping rules of one run (:class:`LoopSettings`), with their counters."""

    settings: LoopSettings
    settled: int = 0
    lost_for: int = 0
    blind_for: int = 0
    soft_for: int = 0
    best: float = np.inf
    best_t: int = 0
    active_steps: list[bool] = field(default_factory=list)
    last_law_status: str = ""

    def check(self, t: int, r: ReadingSummary) -> tuple[str, str] | None:
        """``(status, reason)`` if the run stops at reading ``t``, else None."""
        st = self.settings
        err = r.error_px
        self.lost_for = 0 if r.tracked else self.lost_for + 1
        self.blind_for = 0 if r.n_measured else self.blind_for + 1
        # Convergence needs evidence: the measured points themselves must be at the goal. With
        # at least half of the points measured, the memory's predictions of the others (off
        # by a few pixels under joint-reading noise) do not veto it either.
        if not r.tracked or (2 * r.n_measured < r.n_units and not err < st.tol_px):
            self.settled = 0
        elif r.n_measured:
            self.settled = self.settled + 1 if r.at_goal else 0
        # else: the memory's predictions alone neither confirm nor refute convergence.
        if r.tracked and err < self.best * (1.0 - st.stall_improvement):
            self.best, self.best_t, self.active_steps = err, t, []
        if self.settled >= st.settle_steps:
            return ("converged", f"error {err:.3g} px below {st.tol_px:g} px for "
                                 f"{st.settle_steps} steps")
        if r.settled_on_average:
            return ("converged", "the mean of the last readings is within tolerance of the goal")
        if self.lost_for >= st.lost_patience:
            return ("lost_features", f"no target point tracked for {self.lost_for} steps")
        if st.stall_steps and t - self.best_t >= st.stall_steps:
            binding = sum(self.active_steps) / max(len(self.active_steps), 1)
            kind = "blocked" if binding >= 0.5 else "stalled"
            why = (f"error {err:.3g} px has not fallen below {self.best:.3g} px by "
                   f"{st.stall_improvement:.0%} in {t - self.best_t} steps")
            if self.blind_for >= st.lost_patience:
                return ("lost_features", f"no target point measured for {self.blind_for} "
                                         f"steps (servoing on memory predictions alone), and "
                                         f"the {why}")
            return (kind, why + (f"; constraints binding in {binding:.0%} of them"
                                 if binding else ""))
        if st.infeasible_patience and self.soft_for >= st.infeasible_patience:
            return ("infeasible", f"constraints not met for {self.soft_for} steps in a row "
                                  f"(last: {self.last_law_status}); stopped")
        if t == st.max_steps:
            return ("max_steps", f"the budget of {st.max_steps} steps ran out")
        return None

    def stepped(self, report: StepReport) -> None:
        """Count the step the law took after a reading that did not stop the run."""
        self.soft_for = self.soft_for + 1 if report.soft else 0
        self.active_steps.append(bool(report.n_active or 0))
        self.last_law_status = report.law_status
