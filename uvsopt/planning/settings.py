"""Settings of the visual-motor planners and the statuses a plan reports."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from uvsopt._validation import check_choice, check_positive
from uvsopt.errors import InputError, InputTypeError
from uvsopt.estimation.mestimators import ESTIMATORS
from uvsopt.estimation.refit import CURVATURE
from uvsopt.planning.goal import GoalSettings

__all__ = ["ALGORITHMS", "METRICS", "PLAN_STATUSES", "UVSPlannerSettings", "check_settings"]

#: Every status a plan can report.
PLAN_STATUSES = ("exact_solution", "timeout", "failure", "invalid_start", "invalid_goal")
METRICS = ("visual_motor", "joint", "image")
ALGORITHMS = ("uvsbirrt", "uvsrrt")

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
    curvature : {"none", "refit"}
        The curvature refit of the predictor's per-sample fits (see
        :class:`~uvsopt.planning.FeaturePredictor`); ``"none"`` (default): first order.
    exploration_radius : float or None
        Prediction farther than this (radians, Euclidean) from every stored q is refused and
        the state counts as occupied. None: the median radius of the K-neighbourhoods (the
        scale of the local fits).
    metric : str
        Nearest-node metric: ``"visual_motor"`` (default), ``"joint"`` or ``"image"``.
    shortcut : bool
        Shorten the path after it is found; every shortcut is a checked straight joint-space
        segment between two waypoints, as dense as a walk's steps, kept when it is shorter.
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
    curvature: str = "none"
    exploration_radius: float | None = None
    metric: str = "visual_motor"
    shortcut: bool = True
    shortcut_attempts: int = 20
    goal_bias: float = 0.1
    goal: GoalSettings = field(default=None)  # type: ignore[assignment]  # set below

    def __post_init__(self) -> None:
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
        check_choice(self.curvature, "curvature", CURVATURE)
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


def check_settings(settings: Any) -> UVSPlannerSettings:
    """``settings``, or the defaults for None; a TypeError for anything else."""
    if settings is None:
        return UVSPlannerSettings()
    if not isinstance(settings, UVSPlannerSettings):
        raise InputTypeError(
            f"settings must be a UVSPlannerSettings, got {type(settings).__name__}"
        )
    return settings
