"""uvsopt.planning: UVSBiRRT and goal-state estimation in the visual-motor space.

Modules in the order data flows: ``predictor`` (features at any q from memory), ``goal``
(goal joints from a goal image), ``settings``, ``space`` (the constraint checks), ``search``
(the trees and walks), ``result`` (:class:`Plan`), ``planners`` (the OMPL planner classes),
``uvsbirrt`` (:func:`plan`, the one call) and ``follow`` (planning plus control).
"""

from uvsopt.planning.goal import GOAL_STATUSES, GoalEstimate, GoalSettings, estimate_goal_state
from uvsopt.planning.planners import UVSRRT, UVSBiRRT
from uvsopt.planning.predictor import FeaturePredictor, Prediction
from uvsopt.planning.result import Plan
from uvsopt.planning.settings import PLAN_STATUSES, UVSPlannerSettings
from uvsopt.planning.space import StateCheck, VisualMotorSpace
from uvsopt.planning.uvsbirrt import plan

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
