"""uvsopt: uncalibrated visual servoing and planning for robot arms.

The public API. The controller and the planner see joint readings ``q`` and image features
``s`` only; the simulator under :mod:`uvsopt.sim` generates readings and judges results.
"""

from uvsopt.errors import (
    DatabaseFileError,
    InputError,
    InputTypeError,
    ScenarioError,
    SolverError,
    UvsoptError,
)

__version__ = "0.1.0"

__all__ = [
    "DatabaseFileError",
    "InputError",
    "InputTypeError",
    "ScenarioError",
    "SolverError",
    "UvsoptError",
    "__version__",
]
