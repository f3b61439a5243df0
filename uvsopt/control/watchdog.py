"""The servo loop's watchdog: zero velocity when the target is lost, a step overruns its budget,
a reading goes stale, or a command would exceed the joint velocity or acceleration limits.

The loop asks the watchdog twice per step: :meth:`Watchdog.check_reading` before the law runs
(target lost for longer than :attr:`WatchdogSettings.lost_target_s`, reading older than
:attr:`WatchdogSettings.stale_s`) and :meth:`Watchdog.check_command` before it commands the
step (computation longer than :attr:`WatchdogSettings.budget_s`; the step's velocity
``dq / frame_period`` beyond :attr:`WatchdogSettings.max_joint_speed`, or its change from the
last commanded velocity beyond :attr:`WatchdogSettings.max_joint_accel`). A trip commands zero
velocity on that step. The trips that end the run (:data:`ENDING_TRIGGERS`: the target lost,
a stale reading, a limit exceeded -- a protective stop) end it with the status
``watchdog_<trigger>``; an overrun only drops that step's late command (zero), and the next
frame is served. Every trip is counted by trigger (:attr:`Watchdog.trips`).

Every limit is off at 0 (the default): a loop without a watchdog is today's loop.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import check_positive

__all__ = ["ENDING_TRIGGERS", "TRIGGERS", "Watchdog", "WatchdogSettings"]

Array = NDArray[np.float64]

#: Every trigger, and what it means.
TRIGGERS: dict[str, str] = {
    "lost_target": "no target point measured for longer than lost_target_s",
    "stale_reading": "the camera's reading older than stale_s",
    "overrun": "the step's computation took longer than budget_s: its command is dropped",
    "velocity_limit": "the step's joint velocity would exceed max_joint_speed",
    "acceleration_limit": "the step's change of joint velocity would exceed max_joint_accel",
}

#: The triggers whose trip ends the run (status ``watchdog_<trigger>``).
ENDING_TRIGGERS = ("lost_target", "stale_reading", "velocity_limit", "acceleration_limit")


@dataclass(frozen=True)
class WatchdogSettings:
    """The watchdog's limits; each is off at 0.

    Attributes
    ----------
    lost_target_s : float
        Longest time (s) with no target point measured (tracked and not replaced).
    stale_s : float
        Oldest reading (s) the loop may act on.
    budget_s : float
        Longest computation of a step (s), reading to command.
    max_joint_speed : float
        Largest commanded joint speed (rad/s, any joint).
    max_joint_accel : float
        Largest change of the commanded joint velocity per second (rad/s^2, any joint).
    """

    lost_target_s: float = 0.0
    stale_s: float = 0.0
    budget_s: float = 0.0
    max_joint_speed: float = 0.0
    max_joint_accel: float = 0.0

    def __post_init__(self) -> None:
        for name in ("lost_target_s", "stale_s", "budget_s", "max_joint_speed",
                     "max_joint_accel"):
            check_positive(getattr(self, name), name, allow_zero=True)

    @property
    def enabled(self) -> bool:
        """Some limit is set."""
        return any((self.lost_target_s, self.stale_s, self.budget_s, self.max_joint_speed,
                    self.max_joint_accel))


class Watchdog:
    """The watchdog of one run (see the module docstring).

    Parameters
    ----------
    settings : WatchdogSettings
    frame_period_s : float
        The loop's step period: a joint step ``dq`` is the velocity ``dq / frame_period_s``.

    Examples
    --------
    >>> import numpy as np
    >>> dog = Watchdog(WatchdogSettings(max_joint_speed=1.0), frame_period_s=0.1)
    >>> dog.check_command(np.array([0.05, 0.0]), compute_s=0.001)  # 0.5 rad/s
    >>> dog.check_command(np.array([0.2, 0.0]), compute_s=0.001)   # 2 rad/s
    'velocity_limit'
    >>> dict(dog.trips)
    {'velocity_limit': 1}
    """

    def __init__(self, settings: WatchdogSettings, frame_period_s: float) -> None:
        self.settings = settings
        self.period = float(check_positive(frame_period_s, "frame_period_s"))
        self.trips: Counter[str] = Counter()
        self._last_seen: float | None = None
        self._last_velocity: Array | None = None

    def check_reading(self, now: float, stamp: float, n_measured: int) -> str | None:
        """The trigger tripped by the reading (taken at ``stamp``, acted on at ``now``), or None.

        ``n_measured`` is the number of target points measured in it.
        """
        st = self.settings
        if n_measured or self._last_seen is None:
            self._last_seen = now
        if st.lost_target_s and not n_measured and now - self._last_seen > st.lost_target_s:
            return self._trip("lost_target")
        if st.stale_s and now - stamp > st.stale_s:
            return self._trip("stale_reading")
        return None

    def check_command(self, dq: Array, compute_s: float) -> str | None:
        """The trigger tripped by commanding the step ``dq`` (N,) after ``compute_s`` s."""
        st = self.settings
        v = np.asarray(dq, dtype=float) / self.period
        last = self._last_velocity if self._last_velocity is not None else np.zeros_like(v)
        trip = None
        if st.budget_s and compute_s > st.budget_s:
            trip = "overrun"
        elif st.max_joint_speed and np.max(np.abs(v), initial=0.0) > st.max_joint_speed:
            trip = "velocity_limit"
        elif st.max_joint_accel and (np.max(np.abs(v - last), initial=0.0) / self.period
                                     > st.max_joint_accel):
            trip = "acceleration_limit"
        return self._trip(trip) if trip else None

    def commanded(self, dq: Array) -> None:
        """Record the step actually commanded (the base of the next acceleration check)."""
        self._last_velocity = np.asarray(dq, dtype=float) / self.period

    def _trip(self, trigger: str) -> str:
        self.trips[trigger] += 1
        return trigger
