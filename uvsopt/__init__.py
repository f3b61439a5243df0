"""uvsopt: uncalibrated visual servoing and planning for robot arms.

The public API. The controller and the planner see joint readings ``q`` and image features
``s`` only; the simulator under :mod:`uvsopt.sim` generates readings and judges results.

Every name but the exceptions and ``__version__`` loads on first use (numpy and SciPy for the
estimators, CasADi for the QP servo, OMPL for the planner), so ``import uvsopt`` and the
``uvsopt`` command start quickly.
"""

from __future__ import annotations

import importlib
from typing import Any

from uvsopt.errors import (
    DatabaseFileError,
    InputError,
    InputTypeError,
    ScenarioError,
    SolverError,
    UvsoptError,
)

__version__ = "0.2.0"

#: name -> module, imported on first access (so that ``import uvsopt`` and the command line
#: pay for numpy, SciPy, CasADi or OMPL only when a name that needs them is used)
_LAZY = {
    "ESTIMATORS": "uvsopt.estimation",
    "BatchEstimate": "uvsopt.estimation",
    "JacobianFit": "uvsopt.estimation",
    "LocalEstimate": "uvsopt.estimation",
    "broyden_update": "uvsopt.estimation",
    "jacobian_error": "uvsopt.estimation",
    "local_estimate": "uvsopt.estimation",
    "local_estimate_batch": "uvsopt.estimation",
    "local_estimate_per_point": "uvsopt.estimation",
    "point_neighbourhoods": "uvsopt.estimation",
    "PointNeighbourhoodEstimate": "uvsopt.estimation",
    "mad_scale": "uvsopt.estimation",
    "orthogonal_jacobian": "uvsopt.estimation",
    "robust_jacobian": "uvsopt.estimation",
    "VisualMotorDatabase": "uvsopt.memory",
    "plan_and_servo": "uvsopt.planning.follow",
    "follow_plan": "uvsopt.planning.follow",
    "FollowSettings": "uvsopt.planning.follow",
    "PlanAndServoResult": "uvsopt.planning.follow",
    "FOLLOW_STATUSES": "uvsopt.planning.follow",
    "follow_replanning": "uvsopt.planning.replan",
    "ReplanSettings": "uvsopt.planning.replan",
    "ReplanResult": "uvsopt.planning.replan",
    "REPLAN_STATUSES": "uvsopt.planning.replan",
    "ObstacleModel": "uvsopt.planning.obstacle_model",
    "ObstacleModelSettings": "uvsopt.planning.obstacle_model",
    "tensor_from_cameras": "uvsopt.trifocal.tensor",
    "estimate_tensor": "uvsopt.trifocal.tensor",
    "estimate_tensor_full": "uvsopt.trifocal.tensor",
    "transfer_point": "uvsopt.trifocal.tensor",
    "TensorFit": "uvsopt.trifocal.tensor",
    "Margins": "uvsopt.constraints",
    "Violations": "uvsopt.constraints",
    "fov_margins": "uvsopt.constraints",
    "occlusion_margins": "uvsopt.constraints",
    "polygon_signed_distance": "uvsopt.constraints",
    "joint_margins": "uvsopt.constraints",
    "violations": "uvsopt.constraints",
    "QPServo": "uvsopt.control.qp",
    "QPSettings": "uvsopt.control.qp",
    "QPStepResult": "uvsopt.control.qp",
    "uvs_step": "uvsopt.control.law",
    "run_servo": "uvsopt.control.loop",
    "LOOP_STATUSES": "uvsopt.control.loop",
    "LoopSettings": "uvsopt.control.loop",
    "LoopResult": "uvsopt.control.loop",
    "BroydenSource": "uvsopt.control.loop",
    "MemorySource": "uvsopt.control.loop",
    "pinv_law": "uvsopt.control.loop",
    "qp_law": "uvsopt.control.loop",
    "orthogonal_motions": "uvsopt.control.loop",
    "LoopTiming": "uvsopt.control.timing",
    "predict_forward": "uvsopt.control.timing",
    "Watchdog": "uvsopt.control.watchdog",
    "WatchdogSettings": "uvsopt.control.watchdog",
    "UVSBiRRT": "uvsopt.planning.planners",
    "UVSRRT": "uvsopt.planning.planners",
    "UVSPlannerSettings": "uvsopt.planning.settings",
    "Plan": "uvsopt.planning.result",
    "plan": "uvsopt.planning.uvsbirrt",
    "estimate_goal_state": "uvsopt.planning.goal",
    "GoalEstimate": "uvsopt.planning.goal",
    "GoalSettings": "uvsopt.planning.goal",
    "FeaturePredictor": "uvsopt.planning.predictor",
    "VisualMotorProblem": "uvsopt.problem",
    "VisualMotorSpace": "uvsopt.planning.space",
    "map_trials": "uvsopt.sweep",
    "seeded_items": "uvsopt.sweep",
    "load_scenario": "uvsopt.scenario",
    "run_scenario": "uvsopt.run",
    "list_scenarios": "uvsopt.scenario",
}

__all__ = [
    "DatabaseFileError",
    "InputError",
    "InputTypeError",
    "ScenarioError",
    "SolverError",
    "UvsoptError",
    "__version__",
    *sorted(_LAZY),
]


#: public name -> name in its module, where the two differ
_RENAMED = {"LOOP_STATUSES": "STATUSES"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), _RENAMED.get(name, name))
        globals()[name] = value
        return value
    raise AttributeError(f"module 'uvsopt' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
