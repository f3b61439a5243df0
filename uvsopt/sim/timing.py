"""Time in the simulator: a frame clock, camera latency, jitter, dropped frames and lagging joints.

:class:`TimedSystem` wraps a :class:`~uvsopt.sim.world.SimulatedSystem` the way
:class:`~uvsopt.sim.faults.FaultySystem` does and implements the same protocols, plus the
stamped ones of :mod:`uvsopt.control.protocols` (``read_joints_stamped``,
``read_features_stamped``):

- the camera captures a frame at every command (the frame clock, period ``frame_period_s``,
  each interval jittered by ``jitter_s``); it delivers the frame captured ``latency_frames``
  frames ago, stamped with its capture time; a dropped frame (probability ``drop_rate``)
  delivers nothing new: the camera returns its last frame with its old stamp;
- a command ``dq`` is a velocity ``dq / frame_period_s`` held over the frame; the joints follow
  it as a first-order lag with time constant ``joint_lag_s`` and, optionally, an acceleration
  limit; the joint readings are fresh (stamped now).

With every setting at its default (:attr:`TimingModel.exact`) the wrapper passes commands and
readings through unchanged and draws no random number: the run is today's, bit for bit.
The wrapped system keeps recording the ground truth of every frame for the judge.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, as_rng, check_positive
from uvsopt.errors import InputError
from uvsopt.sim.world import Reading, SimulatedSystem

__all__ = ["TimedSystem", "TimingModel"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TimingModel:
    """How the simulated camera and joints behave in time.

    Attributes
    ----------
    frame_period_s : float
        Nominal frame period (s); one loop step per frame.
    latency_frames : int
        The camera delivers the frame captured this many frames ago.
    joint_lag_s : float
        Time constant tau (s) of the joints' first-order response to a velocity command
        (0: the velocity is reached at once).
    accel_limit : float
        Largest joint acceleration (rad/s^2; 0: none).
    drop_rate : float
        Probability that a frame is dropped (the camera repeats its last frame), in [0, 1).
    jitter_s : float
        Standard deviation of each frame interval (s), clipped to +-3 sigma and to at least a
        quarter of the period.
    substeps : int
        Integration steps of the joint dynamics per frame.
    """

    frame_period_s: float = 1.0 / 30.0
    latency_frames: int = 0
    joint_lag_s: float = 0.0
    accel_limit: float = 0.0
    drop_rate: float = 0.0
    jitter_s: float = 0.0
    substeps: int = 10

    def __post_init__(self) -> None:
        check_positive(self.frame_period_s, "frame_period_s")
        check_positive(self.latency_frames, "latency_frames", integer=True, allow_zero=True)
        check_positive(self.joint_lag_s, "joint_lag_s", allow_zero=True)
        check_positive(self.accel_limit, "accel_limit", allow_zero=True)
        check_positive(self.drop_rate, "drop_rate", allow_zero=True)
        if self.drop_rate >= 1:
            raise InputError(f"drop_rate must be in [0, 1), got {self.drop_rate!r}")
        check_positive(self.jitter_s, "jitter_s", allow_zero=True)
        check_positive(self.substeps, "substeps", integer=True)

    @property
    def exact_joints(self) -> bool:
        """Commands are executed exactly as today (no lag, no acceleration limit, no jitter)."""
        return self.joint_lag_s == 0 and self.accel_limit == 0 and self.jitter_s == 0

    @property
    def exact(self) -> bool:
        """Every setting at its default: the wrapper changes nothing."""
        return self.exact_joints and self.latency_frames == 0 and self.drop_rate == 0


@dataclass(frozen=True)
class _Frame:
    stamp: float
    reading: Reading


class TimedSystem:
    """The simulated arm and camera in time (the loop's protocols, stamped).

    Parameters
    ----------
    system : SimulatedSystem
        The simulated arm and camera; it records the ground truth of every frame.
    model : TimingModel, optional
    rng : Generator, int seed or None
        The timing's own random numbers (jitter, drops): the simulator's noise does not change.

    Attributes
    ----------
    time : float
        Simulated time of the newest frame (s); frame 0, before the first command, is at 0.
    qd : array (N,)
        The joints' velocity (rad/s).
    dropped_frames : int
        Frames the camera dropped.
    """

    def __init__(self, system: SimulatedSystem, model: TimingModel | None = None, *,
                 rng: np.random.Generator | int | None = None) -> None:
        self.system = system
        self.model = model if model is not None else TimingModel()
        self.rng = as_rng(rng)
        self.time = 0.0
        self.qd = np.zeros(system.world.n_joints)
        self.dropped_frames = 0
        self.frames: deque[_Frame] = deque(maxlen=self.model.latency_frames + 1)
        self.frames.append(_Frame(0.0, system.last_reading))
        self._delivered = self.frames[0]

    # --- what the fault injector and the runners read through the wrapper ---------------
    @property
    def world(self) -> Any:
        return self.system.world

    @property
    def log(self) -> list[Any]:
        return self.system.log

    @property
    def last_reading(self) -> Reading:
        """The reading the camera delivers now (possibly an old frame)."""
        return self._delivered.reading

    # --- arm protocol -------------------------------------------------------------------
    def read_joints(self) -> Array:
        return self.system.read_joints()

    def read_joints_stamped(self) -> tuple[Array, float]:
        """The joints now, stamped with the time of the newest frame."""
        return self.system.read_joints(), self.time

    def command(self, dq: Array) -> None:
        """Hold the velocity ``dq / frame_period_s`` over one frame, then capture a frame."""
        m = self.model
        dq = as_array(dq, "dq", (self.system.world.n_joints,))
        if m.exact_joints:
            self.system.command(dq)
            interval = m.frame_period_s
        else:
            interval = self._interval()
            move = self._integrate(dq / m.frame_period_s, interval)
            robot = self.system.world.robot
            q = self.system.q
            # The arm's own controller stops a joint at its limit (the lag is no command of the
            # controller's: the loop's guard already kept the command inside).
            move = np.clip(q + move, robot.lower, robot.upper) - q
            at_limit = ((q + move <= robot.lower) & (self.qd < 0)) | (
                (q + move >= robot.upper) & (self.qd > 0))
            self.qd[at_limit] = 0.0
            self.system.command(move)
        self.time += interval
        self.frames.append(_Frame(self.time, self.system.last_reading))
        if m.drop_rate > 0 and self.rng.random() < m.drop_rate:
            self.dropped_frames += 1
        else:
            # The oldest kept frame is the one captured latency_frames frames ago (or frame 0
            # while fewer have been captured).
            self._delivered = self.frames[0]

    def _interval(self) -> float:
        m = self.model
        if m.jitter_s == 0:
            return m.frame_period_s
        dt = float(np.clip(self.rng.normal(0.0, m.jitter_s), -3 * m.jitter_s, 3 * m.jitter_s))
        return max(m.frame_period_s + dt, 0.25 * m.frame_period_s)

    def _integrate(self, v: Array, interval: float) -> Array:
        """Joint displacement over ``interval`` s under the velocity command ``v`` (N,)."""
        m = self.model
        h = interval / m.substeps
        decay = math.exp(-h / m.joint_lag_s) if m.joint_lag_s > 0 else 0.0
        move = np.zeros_like(v)
        qd = self.qd
        for _ in range(m.substeps):
            nxt = v + (qd - v) * decay
            if m.accel_limit > 0:
                nxt = qd + np.clip(nxt - qd, -m.accel_limit * h, m.accel_limit * h)
            move += 0.5 * (qd + nxt) * h
            qd = nxt
        self.qd = qd
        return move

    # --- camera protocol ----------------------------------------------------------------
    def read_features(self) -> Array:
        return self._delivered.reading.s.copy()

    def read_features_stamped(self) -> tuple[Array, float]:
        """The delivered frame's target features and its capture time (s)."""
        return self._delivered.reading.s.copy(), self._delivered.stamp

    def read_obstacle_features(self) -> tuple[Array, ...]:
        return tuple(s.copy() for s in self._delivered.reading.s_obstacles)
