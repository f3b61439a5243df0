"""Time in the servo loop: stamped readings, and latency-aware handling of a stale reading.

The loop runs one step per camera frame (a real driver's read blocks until the next frame). A
reading of the camera may be late (its frame was captured some frames ago) or repeated (a
dropped frame); the joints are read fresh. :class:`ReadingClock` stamps every reading (through
:class:`~uvsopt.control.protocols.TimedArm` / :class:`~uvsopt.control.protocols.TimedCamera`,
or by the frame count for a driver without timestamps), keeps the joint readings of the last
frames, and -- latency-aware (:attr:`LoopTiming.latency_aware`, the default) --

- pairs each image reading with the joints *at its capture time* (interpolated in the joint
  history) for the Jacobian source to learn from, and does not feed it a repeated frame twice;
- predicts a stale reading forward to now: ``s + J (q_now - q(t_s))`` with the current
  Jacobian estimate (target and obstacle features alike), or holds the step (zero command)
  when the reading is older than :attr:`LoopTiming.max_age_s`.

Latency-blind (``latency_aware=False``) the loop uses each reading as if it were taken now, as
a loop without timing would.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import check_positive
from uvsopt.control.protocols import Arm, Camera, TimedArm, TimedCamera
from uvsopt.control.sources import JacobianEstimate

__all__ = ["LoopTiming", "ReadingClock", "predict_forward"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LoopTiming:
    """The loop's clock and its handling of stale readings.

    Attributes
    ----------
    frame_period_s : float
        The camera's frame period (s): the loop's step period, the unit that turns a joint
        step into a velocity, and the stamp increment of a driver without timestamps.
    latency_aware : bool
        Predict stale readings forward and pair readings with the joints at their capture time
        (True), or use every reading as if taken now (False: the latency-blind baseline).
    max_age_s : float
        A reading older than this (s) is not predicted: the step is held (zero command).
    stale_after_s : float
        A reading at least this old (s) counts as stale (is predicted forward); default half a
        frame period.
    history : int
        Joint readings kept to find the joints at a reading's capture time.
    actuation_lag_s : float
        The arm's velocity-response time constant tau (s), as its driver publishes it; > 0:
        the law acts on the image predicted where the joints will coast to, ``q + qd tau``,
        with the joint velocity ``qd`` of a first-order model of the commands sent; 0: off.
    """

    frame_period_s: float = 1.0 / 30.0
    latency_aware: bool = True
    max_age_s: float = 0.2
    stale_after_s: float | None = None
    history: int = 64
    actuation_lag_s: float = 0.0

    def __post_init__(self) -> None:
        check_positive(self.actuation_lag_s, "actuation_lag_s", allow_zero=True)
        check_positive(self.frame_period_s, "frame_period_s")
        check_positive(self.max_age_s, "max_age_s")
        if self.stale_after_s is not None:
            check_positive(self.stale_after_s, "stale_after_s")
        check_positive(self.history, "history", integer=True)

    @property
    def stale_s(self) -> float:
        """Age (s) from which a reading is stale."""
        return 0.5 * self.frame_period_s if self.stale_after_s is None else self.stale_after_s


def predict_forward(est: JacobianEstimate, dq: Array) -> JacobianEstimate:
    """The estimate with its features moved by the joint motion ``dq`` (N,) since the reading.

    ``s + J dq`` for the target features and each obstacle's, with the estimate's Jacobians
    (first order, the same prediction the step law makes of its own step). NaN features stay
    NaN.

    Examples
    --------
    >>> import numpy as np
    >>> from uvsopt.control.sources import JacobianEstimate
    >>> est = JacobianEstimate(J=np.array([[2.0, 0.0], [0.0, 1.0]]), s=np.array([10.0, 20.0]),
    ...                        replaced=np.zeros(1, bool))
    >>> predict_forward(est, np.array([0.5, -1.0])).s
    array([11., 19.])
    """
    s = est.s + est.J @ dq
    so = tuple(x + Jo @ dq for x, Jo in zip(est.s_obstacles, est.J_obstacles, strict=False))
    so = so + est.s_obstacles[len(so):]
    return replace(est, s=s, s_obstacles=so)


@dataclass(frozen=True)
class Stamped:
    """A camera reading with its capture time, and whether its frame is new."""

    reading: Array
    stamp: float
    new: bool


class ReadingClock:
    """Stamps the readings of one run and handles their age (see the module docstring).

    Parameters
    ----------
    arm, camera : Arm, Camera
        The loop's protocols; stamped when they implement the timed ones.
    timing : LoopTiming
    """

    def __init__(self, arm: Arm, camera: Camera, timing: LoopTiming) -> None:
        self.arm, self.camera, self.timing = arm, camera, timing
        self._timed_arm = isinstance(arm, TimedArm)
        self._timed_camera = isinstance(camera, TimedCamera)
        self.frames = 0
        self.now = 0.0
        self._joints: deque[tuple[float, Array]] = deque(maxlen=timing.history)
        self._last_stamp: float | None = None
        self.stale_steps = 0
        self.held_steps = 0
        self.ages: list[float] = []
        self._velocity: Array | None = None  # the first-order model's joint velocity

    def read_joints(self) -> Array:
        """The joints now (stamped by the arm, or by the frame count), kept in the history."""
        if self._timed_arm:
            q, now = self.arm.read_joints_stamped()  # type: ignore[attr-defined]
            q = np.asarray(q, dtype=float)
        else:
            q, now = self.arm.read_joints(), self.frames * self.timing.frame_period_s
        self.now = float(now)
        self._joints.append((self.now, q))
        return q

    def read_features(self) -> Stamped:
        """The camera's reading with its capture time (now for a camera without stamps)."""
        if self._timed_camera:
            s, stamp = self.camera.read_features_stamped()  # type: ignore[attr-defined]
        else:
            s, stamp = self.camera.read_features(), self.now
        stamp = float(stamp)
        new = self._last_stamp is None or stamp != self._last_stamp
        self._last_stamp = stamp
        self.ages.append(self.now - stamp)
        return Stamped(np.asarray(s, dtype=float), stamp, new)

    def stepped(self, dq: Array) -> None:
        """One frame has passed: the step ``dq`` (N,) was commanded."""
        self.frames += 1
        tau, T = self.timing.actuation_lag_s, self.timing.frame_period_s
        if tau > 0:
            v = np.asarray(dq, dtype=float) / T
            qd = self._velocity if self._velocity is not None else np.zeros_like(v)
            self._velocity = v + (qd - v) * np.exp(-T / tau)

    def pending_motion(self) -> Array | None:
        """The joint motion (N,) still to come from the commands sent (first-order model), or
        None without an actuation lag."""
        if self._velocity is None:
            return None
        return self._velocity * self.timing.actuation_lag_s

    def joints_at(self, t: float) -> Array:
        """The joints at time ``t``, interpolated linearly in the joint history (clamped)."""
        times = [x for x, _ in self._joints]
        qs = [q for _, q in self._joints]
        if t <= times[0]:
            return qs[0]
        for k in range(len(times) - 1, -1, -1):
            if times[k] <= t:
                if k == len(times) - 1 or times[k + 1] == times[k]:
                    return qs[k]
                a = (t - times[k]) / (times[k + 1] - times[k])
                return (1 - a) * qs[k] + a * qs[k + 1]
        return qs[0]  # pragma: no cover - the first branch returns

    def age(self, reading: Stamped) -> float:
        """How old the reading is now (s)."""
        return self.now - reading.stamp

    def pairing(self, q: Array, reading: Stamped) -> tuple[Array, bool]:
        """The joints to pair with ``reading`` for learning, and whether to learn from it.

        Latency-aware: the joints at its capture time, and only a new frame. Blind: ``q``.
        """
        if not self.timing.latency_aware:
            return q, True
        if self.age(reading) < self.timing.stale_s:
            return q, reading.new
        return self.joints_at(reading.stamp), reading.new

    def forward(self, est: JacobianEstimate, q: Array, reading: Stamped,
                q_then: Array) -> tuple[JacobianEstimate, bool]:
        """The estimate predicted to now, and whether the step must be held (too old).

        ``q_then`` is the configuration the estimate was made at (see :meth:`pairing`).
        """
        age = self.age(reading)
        shift = None
        if age >= self.timing.stale_s:
            self.stale_steps += 1
            if self.timing.latency_aware:
                if age > self.timing.max_age_s:
                    self.held_steps += 1
                    return est, True
                shift = q - q_then
        pending = self.pending_motion()
        if pending is not None:
            shift = pending if shift is None else shift + pending
        return (est if shift is None else predict_forward(est, shift)), False

    def summary(self) -> dict[str, Any]:
        """What the clock saw: stale and held steps, the median and largest reading age (s)."""
        ages = np.array(self.ages) if self.ages else np.zeros(1)
        return {
            "stale_steps": int(self.stale_steps),
            "held_steps": int(self.held_steps),
            "median_reading_age_s": float(np.median(ages)),
            "max_reading_age_s": float(np.max(ages)),
        }
