"""uvsopt.planning: UVSBiRRT and goal-state estimation in the visual-motor space (method.md §5)."""

from uvsopt.planning.goal import GOAL_STATUSES, GoalEstimate, GoalSettings, estimate_goal_state
from uvsopt.planning.uvsbirrt import (
    PLAN_STATUSES,
    UVSRRT,
    FeaturePredictor,
    Plan,
    Prediction,
    StateCheck,
    UVSBiRRT,
    UVSPlannerSettings,
    VisualMotorSpace,
    plan,
)

__all__ = [
    "GOAL_STATUSES",
    "PLAN_STATUSES",
    "FeaturePredictor",
    "GoalEstimate",
    "GoalSettings",
    "Plan",
    "Prediction",
    "StateCheck",
    "UVSBiRRT",
    "UVSPlannerSettings",
    "UVSRRT",
    "VisualMotorSpace",
    "estimate_goal_state",
    "plan",
]
