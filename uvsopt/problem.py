"""The visual-motor problem: what planning and constrained control are both about.

One object for the group that the planner, its space, the QP servo and planning plus control
all need: the target's memory, one memory per obstacle (aligned on q with the target's), the
arm's joint limits, the image size and the safety margins. It holds readings and what the arm
publishes, never a model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive
from uvsopt.errors import InputError, InputTypeError
from uvsopt.memory import VisualMotorDatabase

__all__ = ["VisualMotorProblem"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class VisualMotorProblem:
    """Memories, limits, image and margins of one planning-and-control task.

    Parameters
    ----------
    target_db : VisualMotorDatabase
        D_T: joint readings (P, N) and target features (P, M = 2m).
    obstacle_dbs : sequence of VisualMotorDatabase
        One per obstacle, (P, N) -> (P, 2 V_k), aligned on q with ``target_db``.
    q_lower, q_upper : array_like, shape (N,)
        The arm's joint limits (radians).
    image_size : array_like, shape (2,)
        ``(width, height)`` in pixels.
    zeta_fov, zeta_vov : float
        FOV and occlusion safety distances (pixels).
    joint_margin : float
        Joint limits are shrunk by this (radians).

    Examples
    --------
    >>> db = VisualMotorDatabase(2, 2)
    >>> db.extend([[0.0, 0.0], [0.1, 0.0]], [[300.0, 200.0], [310.0, 200.0]])
    2
    >>> problem = VisualMotorProblem(db, [], [-1, -1], [1, 1], (640, 480))
    >>> problem.n_joints, problem.n_features, problem.obstacle_sizes
    (2, 2, ())
    """

    target_db: VisualMotorDatabase
    obstacle_dbs: tuple[VisualMotorDatabase, ...]
    q_lower: Array
    q_upper: Array
    image_size: tuple[float, float]
    zeta_fov: float = 10.0
    zeta_vov: float = 10.0
    joint_margin: float = 0.05

    def __post_init__(self) -> None:
        if not isinstance(self.target_db, VisualMotorDatabase):
            raise InputTypeError(f"target_db must be a VisualMotorDatabase, got "
                                 f"{type(self.target_db).__name__}")
        if isinstance(self.obstacle_dbs, VisualMotorDatabase) or not isinstance(
                self.obstacle_dbs, Sequence):
            raise InputTypeError("obstacle_dbs must be a sequence of databases (wrap one in a "
                                 f"list), got {type(self.obstacle_dbs).__name__}")
        for i, db in enumerate(self.obstacle_dbs):
            if not isinstance(db, VisualMotorDatabase):
                raise InputTypeError(f"obstacle_dbs[{i}] must be a VisualMotorDatabase, got "
                                     f"{type(db).__name__}")
        N = self.target_db.n_joints
        lower = as_array(self.q_lower, "q_lower", shape=(N,), copy=True)
        upper = as_array(self.q_upper, "q_upper", shape=(N,), copy=True)
        if not (lower < upper).all():
            raise InputError(f"q_lower must be < q_upper for every joint, got {lower.tolist()} "
                             f"and {upper.tolist()}")
        size = as_array(self.image_size, "image_size", shape=(2,))
        if (size <= 0).any():
            raise InputError(f"image_size must be (width, height) > 0 pixels, got "
                             f"{size.tolist()}")
        for name in ("zeta_fov", "zeta_vov", "joint_margin"):
            check_positive(getattr(self, name), name, allow_zero=True)
        object.__setattr__(self, "obstacle_dbs", tuple(self.obstacle_dbs))
        object.__setattr__(self, "q_lower", lower)
        object.__setattr__(self, "q_upper", upper)
        object.__setattr__(self, "image_size", (float(size[0]), float(size[1])))
        for name in ("zeta_fov", "zeta_vov", "joint_margin"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def n_joints(self) -> int:
        """N."""
        return self.target_db.n_joints

    @property
    def n_features(self) -> int:
        """M, the target's features."""
        return self.target_db.n_features

    @property
    def obstacle_sizes(self) -> tuple[int, ...]:
        """Vertices of each obstacle's image polygon."""
        return tuple(db.n_features // 2 for db in self.obstacle_dbs)

    @property
    def limits(self) -> tuple[Array, Array]:
        """``(q_lower, q_upper)``."""
        return self.q_lower, self.q_upper
