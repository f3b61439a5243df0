"""The two small protocols a robot driver implements: :class:`Arm` and :class:`Camera`.

A real robot driver implements them (read joints, command a joint step; read features); so does
the simulator. The decision side talks to the robot through nothing else.

A driver that knows when its readings were taken also implements :class:`TimedArm` and
:class:`TimedCamera` (a timestamp in seconds, one clock for both); the loop then handles stale
readings (:mod:`uvsopt.control.timing`). A driver without timestamps keeps working: the loop
stamps its readings by the frame count.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = ["Arm", "Camera", "ObstacleCamera", "TimedArm", "TimedCamera"]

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


@runtime_checkable
class TimedArm(Protocol):
    """An arm whose joint readings carry the time they were taken (s)."""

    def read_joints_stamped(self) -> tuple[Array, float]: ...


@runtime_checkable
class TimedCamera(Protocol):
    """A tracker whose readings carry the capture time of their frame (s).

    A late frame has an old stamp; a dropped frame repeats the last one, stamp and all. The
    obstacle features (:class:`ObstacleCamera`) belong to the same frame as the last reading.
    """

    def read_features_stamped(self) -> tuple[Array, float]: ...
