"""A scenario's ``[timing]`` table: the simulator's timing, the loop's clock and its watchdog.

Every closed-loop runner builds them here: :func:`sim_timing` (the simulated camera and joints
in time, :class:`~uvsopt.sim.timing.TimingModel`), :func:`loop_timing` (the controller's
:class:`~uvsopt.control.timing.LoopTiming`), :func:`watchdog_settings` and
:func:`timed_system`, which wraps a simulated system when the table asks for time. With the
table at its defaults nothing is wrapped and no metric is added: runs are as before.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from uvsopt._validation import check_positive
from uvsopt.control.loop import LoopResult
from uvsopt.control.timing import LoopTiming
from uvsopt.control.watchdog import TRIGGERS, WatchdogSettings
from uvsopt.errors import ScenarioError
from uvsopt.sim.timing import TimedSystem, TimingModel

__all__ = ["loop_timing", "sim_timing", "timed_system", "timing_enabled", "timing_metrics",
           "watchdog_settings"]

_NON_NEGATIVE = ("frame_period_s", "joint_lag_s", "lag_model_s", "accel_limit", "drop_rate",
                 "jitter_s", "max_age_s", "watchdog_lost_s", "watchdog_stale_s",
                 "watchdog_budget_s", "watchdog_max_speed", "watchdog_max_accel")


def _table(cfg: Mapping[str, Any]) -> Mapping[str, Any]:
    tm = cfg["timing"]
    for key in _NON_NEGATIVE:
        check_positive(tm[key], f"timing.{key}", allow_zero=key != "frame_period_s")
    check_positive(tm["latency_frames"], "timing.latency_frames", integer=True, allow_zero=True)
    if tm["max_age_s"] == 0:
        raise ScenarioError("timing.max_age_s must be > 0, got 0.0")
    if tm["drop_rate"] >= 1:
        raise ScenarioError(f"timing.drop_rate must be in [0, 1), got {tm['drop_rate']!r}")
    return tm


def sim_timing(cfg: Mapping[str, Any]) -> TimingModel:
    """The simulated camera's and joints' timing of a scenario."""
    tm = _table(cfg)
    return TimingModel(frame_period_s=tm["frame_period_s"], latency_frames=tm["latency_frames"],
                       joint_lag_s=tm["joint_lag_s"], accel_limit=tm["accel_limit"],
                       drop_rate=tm["drop_rate"], jitter_s=tm["jitter_s"])


def loop_timing(cfg: Mapping[str, Any]) -> LoopTiming:
    """The controller's clock of a scenario."""
    tm = _table(cfg)
    return LoopTiming(frame_period_s=tm["frame_period_s"], latency_aware=tm["latency_aware"],
                      max_age_s=tm["max_age_s"], actuation_lag_s=tm["lag_model_s"])


def watchdog_settings(cfg: Mapping[str, Any]) -> WatchdogSettings | None:
    """The watchdog of a scenario, or None when every limit is off."""
    tm = _table(cfg)
    st = WatchdogSettings(lost_target_s=tm["watchdog_lost_s"], stale_s=tm["watchdog_stale_s"],
                          budget_s=tm["watchdog_budget_s"],
                          max_joint_speed=tm["watchdog_max_speed"],
                          max_joint_accel=tm["watchdog_max_accel"])
    return st if st.enabled else None


def timing_enabled(cfg: Mapping[str, Any]) -> bool:
    """The scenario asks for time: a timing effect in the simulator, or a watchdog."""
    return not sim_timing(cfg).exact or watchdog_settings(cfg) is not None


def timed_system(cfg: Mapping[str, Any], system: Any, seed: int) -> Any:
    """``system`` in time (a :class:`TimedSystem`, own random numbers from ``seed``), or
    ``system`` itself when :func:`timing_enabled` is false."""
    if not timing_enabled(cfg):
        return system
    return TimedSystem(system, sim_timing(cfg), rng=np.random.default_rng([seed, 7]))


def timing_metrics(cfg: Mapping[str, Any], system: Any,
                   results: list[LoopResult]) -> dict[str, Any]:
    """The timing metrics of a run made of loop ``results`` on ``system`` ({} without timing).

    ``timing``: stale and held steps, reading ages (s), dropped frames, steps whose computation
    overran the frame period; ``watchdog_trips``: trips by trigger (every trigger listed).
    """
    if not timing_enabled(cfg):
        return {}
    period = cfg["timing"]["frame_period_s"]
    ages = [r.timing for r in results if r.timing]
    trips = dict.fromkeys(TRIGGERS, 0)
    for r in results:
        for k, n in r.watchdog_trips.items():
            trips[k] += n
    step_times = np.concatenate([r.step_time for r in results]) if results else np.zeros(0)
    return {
        "timing": {
            "stale_steps": int(sum(a["stale_steps"] for a in ages)),
            "held_steps": int(sum(a["held_steps"] for a in ages)),
            "max_reading_age_s": float(max((a["max_reading_age_s"] for a in ages),
                                           default=0.0)),
            "dropped_frames": int(getattr(system, "dropped_frames", 0)),
            "overrun_steps": int(np.sum(step_times > period)),
            "latency_aware": bool(cfg["timing"]["latency_aware"]),
        },
        "watchdog_trips": trips,
    }
