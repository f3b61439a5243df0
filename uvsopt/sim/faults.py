"""Faults injected into a simulated run: on the readings, the memory, the joints or the goal.

The simulator side of the fault campaign (:mod:`uvsopt.runners.faults` runs it): a
:class:`Fault` names what goes wrong, :class:`FaultySystem` wraps the simulated arm and camera
and corrupts their readings frame by frame, :func:`corrupt_memory` corrupts a fraction of a
memory's samples, :func:`shadow_goal` draws a goal with a target point hidden by an obstacle.
Timing faults (:data:`TIMING_FAULTS`: camera latency, joint lag, dropped frames, jitter) are
run through :class:`uvsopt.sim.timing.TimedSystem` instead, and image faults
(:data:`uvsopt.sim.image_faults.IMAGE_FAULTS`) on the rendered frames of a world through pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_rng
from uvsopt.errors import InputError, ScenarioError
from uvsopt.memory import VisualMotorDatabase
from uvsopt.sim.image_faults import IMAGE_FAULTS
from uvsopt.sim.tracker import OUTLIER_TYPES, corrupt_point
from uvsopt.sim.world import SimulatedSystem, World

__all__ = ["FAULT_KINDS", "TIMING_FAULTS", "Fault", "FaultySystem", "corrupt_memory",
           "parse_fault", "shadow_goal"]

Array = NDArray[np.float64]

#: Fault kinds, and whether each takes a value (and which: a rate, frames, a fraction, rad).
FAULT_KINDS: dict[str, str] = {
    "none": "",
    "dropout": "rate",
    "burst": "frames",
    "frozen": "frames",
    "offset": "frames",
    "swap": "frames",
    "exchange": "frames",
    "database": "fraction",
    "joint_noise": "rad",
    "shadow_goal": "",
    "latency": "frames",
    "joint_lag": "s",
    "frame_drop": "rate",
    "jitter": "s",
    # On the rendered frames of a scenario through pixels (uvsopt.sim.image_faults).
    **IMAGE_FAULTS,
}

#: Timing faults: kind -> the :class:`~uvsopt.sim.timing.TimingModel` field its value sets.
TIMING_FAULTS: dict[str, str] = {
    "latency": "latency_frames",
    "joint_lag": "joint_lag_s",
    "frame_drop": "drop_rate",
    "jitter": "jitter_s",
}


@dataclass(frozen=True)
class Fault:
    """One fault of the campaign: a kind of :data:`FAULT_KINDS` and its value."""

    kind: str
    value: float = 0.0

    @property
    def name(self) -> str:
        return self.kind if not FAULT_KINDS[self.kind] else f"{self.kind}={self.value:g}"

    @property
    def on_readings(self) -> bool:
        """Whether the fault corrupts the tracker's readings (else: memory, joints or goal)."""
        return self.kind in ("dropout", "burst", "frozen", "offset", "swap", "exchange")

    @property
    def on_image(self) -> bool:
        """Whether the fault changes the rendered frames (a scenario through pixels only)."""
        return self.kind in IMAGE_FAULTS

    @property
    def timing(self) -> dict[str, float | int]:
        """The timing the fault sets (:class:`~uvsopt.sim.timing.TimingModel` fields), or {}."""
        if self.kind not in TIMING_FAULTS:
            return {}
        field = TIMING_FAULTS[self.kind]
        return {field: int(self.value) if self.kind == "latency" else float(self.value)}


def parse_fault(text: str) -> Fault:
    """``"dropout=0.3"`` -> ``Fault("dropout", 0.3)``; ``"none"``, ``"shadow_goal"`` bare."""
    if not isinstance(text, str):
        raise ScenarioError(f"experiment.faults entries must be strings, got {text!r}")
    kind, _, raw = text.partition("=")
    kind = kind.strip()
    if kind not in FAULT_KINDS:
        raise ScenarioError(
            f"experiment.faults entry {text!r}: kind must be one of {list(FAULT_KINDS)}"
        )
    what = FAULT_KINDS[kind]
    if not what:
        if raw:
            raise ScenarioError(f"experiment.faults entry {text!r}: {kind!r} takes no value")
        return Fault(kind)
    try:
        value = float(raw)
    except ValueError:
        raise ScenarioError(
            f"experiment.faults entry {text!r}: {kind!r} needs a number ({what}), as "
            f"'{kind}=<{what}>'"
        ) from None
    bounds = {"rate": (0.0, 1.0), "fraction": (0.0, 1.0)}.get(what, (0.0, np.inf))
    if kind in ("frame_drop", "image_drop"):
        bounds = (0.0, 0.99)
    if not (bounds[0] <= value <= bounds[1]) or (what == "frames" and value != int(value)):
        raise ScenarioError(
            f"experiment.faults entry {text!r}: the {what} must be "
            + ("a whole number >= 0" if what == "frames" else f"in [{bounds[0]:g}, {bounds[1]:g}]")
            + f", got {raw!r}"
        )
    if kind == "dropout" and value == 0:
        return Fault("none")
    return Fault(kind, value)


class FaultySystem:
    """The simulated arm and camera with faults on their readings (the loop's protocols).

    Frames are counted by commands: frame 0 is the reading before the first command, frame t
    the reading after the t-th. Each frame's corrupted readings are drawn once, so the target
    and obstacle readings of one frame share one dropout draw, and reading twice gives the same.

    Parameters
    ----------
    system : SimulatedSystem
        The simulated arm and camera; it keeps recording the ground truth for the judge.
    fault : Fault
        What to corrupt. Memory and goal faults leave the readings alone.
    rng : Generator, int seed or None
        The fault's own random numbers (the simulator's noise does not change with the fault).
    start : int
        First frame of a burst fault.
    offset_px, frozen_px : float
        Size of an offset, and how far from its true place a frozen point is stuck (px).
    obstacles_too : bool
        Whether dropouts and bursts hit the obstacle vertices as well.
    """

    def __init__(self, system: SimulatedSystem, fault: Fault, *,
                 rng: np.random.Generator | int | None = None, start: int = 5,
                 offset_px: float = 100.0, frozen_px: float = 30.0,
                 obstacles_too: bool = True) -> None:
        self.system = system
        self.fault = fault
        self.rng = as_rng(rng)
        self.start = int(start)
        self.offset_px = float(offset_px)
        self.frozen_px = float(frozen_px)
        self.obstacles_too = bool(obstacles_too)
        self.t = 0
        self.faulted_frames = 0
        m = system.world.n_features // 2
        self._point = int(self.rng.integers(m))
        self._other = int((self._point + 1 + self.rng.integers(max(m - 1, 1))) % m)
        angle = self.rng.uniform(0.0, 2.0 * np.pi)
        self._direction = np.array([np.cos(angle), np.sin(angle)])
        self._stuck: Array | None = None
        self._frame: tuple[int, Array, tuple[Array, ...]] | None = None

    # --- arm protocol -------------------------------------------------------------------
    def read_joints(self) -> Array:
        q = self.system.read_joints()
        if self.fault.kind == "joint_noise" and self.fault.value > 0:
            q = q + self.rng.normal(0.0, self.fault.value, q.shape)
        return q

    def command(self, dq: Array) -> None:
        self.system.command(dq)
        self.t += 1

    # --- camera protocol ----------------------------------------------------------------
    def read_features(self) -> Array:
        return self._readings()[0].copy()

    def read_obstacle_features(self) -> tuple[Array, ...]:
        return tuple(so.copy() for so in self._readings()[1])

    def _in_burst(self) -> bool:
        return self.start <= self.t < self.start + int(self.fault.value)

    def _readings(self) -> tuple[Array, tuple[Array, ...]]:
        if self._frame is not None and self._frame[0] == self.t:
            return self._frame[1], self._frame[2]
        s = self.system.read_features()
        so = self.system.read_obstacle_features()
        kind, changed = self.fault.kind, False
        if kind == "dropout" or (kind == "burst" and self._in_burst()):
            rate = self.fault.value if kind == "dropout" else 1.0
            s, lost = _drop(s, rate, self.rng)
            changed = lost
            if self.obstacles_too:
                dropped = [_drop(x, rate, self.rng) for x in so]
                so = tuple(x for x, _ in dropped)
                changed = changed or any(c for _, c in dropped)
        elif kind in ("frozen", "offset", "swap", "exchange") and self._in_burst():
            s = s.copy()
            i, j = 2 * self._point, 2 * self._other
            if kind == "frozen":
                if self._stuck is None:
                    true = self.system.last_reading.s_true[i:i + 2]
                    self._stuck = true + self.frozen_px * self._direction
                s[i:i + 2] = self._stuck
            elif kind == "offset":
                s[i:i + 2] += self.offset_px * self._direction
            elif kind == "swap":
                corrupt_point(s, 1, "swap", self.rng, other=0)
            else:
                s[[i, i + 1, j, j + 1]] = s[[j, j + 1, i, i + 1]]
            changed = True
        self.faulted_frames += int(changed)
        self._frame = (self.t, s, so)
        return s, so


def _drop(s: Array, rate: float, rng: np.random.Generator) -> tuple[Array, bool]:
    """Each point of ``s`` (2 m,) lost (NaN) with probability ``rate``; whether any was."""
    lost = rng.random(len(s) // 2) < rate
    if not lost.any():
        return s, False
    return np.where(np.repeat(lost, 2), np.nan, s), bool(np.isfinite(s[np.repeat(lost, 2)]).any())


def corrupt_memory(db: Any, fraction: float, rng: np.random.Generator, *,
                   offset_px: float = 100.0) -> Any:
    """A copy of a memory with ``fraction`` of its samples corrupted (docs/method.md section 4).

    Exactly ``round(fraction * P)`` samples are chosen; each gets one outlier point of a type
    drawn uniformly from lost (NaN), offset (``offset_px``) and swap (point 2 onto point 1; a
    one-point memory gets an offset instead). The joint vectors are kept, so memories aligned
    on q stay aligned.
    """
    if not 0.0 <= fraction <= 1.0:
        raise InputError(f"fraction must be in [0, 1], got {fraction!r}")
    S = np.array(db.s, dtype=float)
    P, m = S.shape[0], S.shape[1] // 2
    for r in rng.choice(P, size=int(round(fraction * P)), replace=False):
        kind = str(rng.choice(OUTLIER_TYPES))
        if kind == "swap" and m < 2:
            kind = "offset"
        point = 1 if kind == "swap" else int(rng.integers(m))
        corrupt_point(S[r], point, kind, rng, offset_px=offset_px, other=0)
    out = VisualMotorDatabase(db.n_joints, db.n_features, repeat_tol=db.repeat_tol)
    out.extend(db.q, S)
    return out


def shadow_goal(world: World, q0: Array, rng: np.random.Generator, box: Array,
                fov_margin_px: float, tries: int) -> Array | None:
    """A goal configuration with a target point hidden by an obstacle (sim side), or None.

    Drawn uniformly in ``q0 +- box``; kept when at least one target point is occluded, every
    point is in front of the camera and ``fov_margin_px`` inside the image, and the joints are
    0.05 rad inside their limits.
    """
    for _ in range(tries):
        q = q0 + rng.uniform(-box, box)
        if not world.robot.within_limits(q, 0.05):
            continue
        gt = world.ground_truth(q)
        if gt.occluded.any() and gt.in_front.all() and gt.fov_margin_px.min() >= fov_margin_px:
            return q
    return None
