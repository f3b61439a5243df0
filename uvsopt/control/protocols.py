"""The two small protocols a robot driver implements: :class:`Arm` and :class:`Camera`.

A real robot driver implements them (read joints, command a joint step; read features); so does
the simulator. The decision side talks to the robot through nothing else.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = ["Arm", "Camera", "ObstacleCamera"]

Array = NDArray[np.float64]



@runtime_checkable
class Arm(Protocol):
    """A joint-space arm: read the joint vector, command a joint increment."""

    def read_joints(self) -> Array: ...

    def command(self, dq: Array) -> None: ...


@runtime_checkable
class Camera(Protocol):
    """A feature tracker: the current target features (M,), NaN where not tracked."""

    def read_features(self) -> Array: ...


@runtime_checkable
class ObstacleCamera(Protocol):
    """A tracker that also follows obstacles: each obstacle's tracked vertices (2 V_k,)."""

    def read_obstacle_features(self) -> tuple[Array, ...]: ...
