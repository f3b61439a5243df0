"""The watchdog, one test per trigger: the arm is commanded zero within one step of the limit.

Each test drives a linear arm and camera (s = A q + b, stamped by a frame clock) into the fault
the trigger watches for, with a law that keeps commanding motion without a watchdog (shown by
the same run without one), and checks the commands the arm received.
"""

import time
from types import SimpleNamespace

import numpy as np
import pytest

from uvsopt.control.loop import STATUSES, BroydenSource, LoopSettings, pinv_law, run_servo
from uvsopt.control.sources import JacobianEstimate
from uvsopt.control.timing import LoopTiming
from uvsopt.control.watchdog import ENDING_TRIGGERS, TRIGGERS, Watchdog, WatchdogSettings
from uvsopt.errors import InputError

PERIOD = 0.1


class Rig:
    """A linear arm and camera on a frame clock; every command is recorded.

    ``lose_from``: from this frame on no target point is tracked (NaN). ``freeze_from``: from
    this frame on the camera delivers its last frame again (old stamp).
    """

    def __init__(self, lose_from=None, freeze_from=None, seed=3):
        rng = np.random.default_rng(seed)
        self.A = rng.normal(0, 300, (8, 4))
        self.b = rng.uniform(100, 500, 8)
        self.q = np.zeros(4)
        self.frame = 0
        self.lose_from, self.freeze_from = lose_from, freeze_from
        self.commands = []
        self._delivered = (self.A @ self.q + self.b, 0.0)

    def read_joints(self):
        return self.q.copy()

    def read_joints_stamped(self):
        return self.q.copy(), self.frame * PERIOD

    def command(self, dq):
        self.commands.append(np.array(dq, float))
        self.q = self.q + dq
        self.frame += 1
        if self.freeze_from is None or self.frame < self.freeze_from:
            self._delivered = (self.A @ self.q + self.b, self.frame * PERIOD)

    def read_features_stamped(self):
        s, stamp = self._delivered
        if self.lose_from is not None and self.frame >= self.lose_from:
            s = np.full_like(s, np.nan)
        return s.copy(), stamp

    def read_features(self):
        return self.read_features_stamped()[0]

    def goal(self):
        return self.A @ np.array([0.3, -0.2, 0.25, 0.2]) + self.b


class Predicting:
    """A source that fills lost points with the linear map's prediction (like a memory)."""

    def __init__(self, rig):
        self.rig = rig

    def estimate(self, q, s, s_obstacles=()):
        lost = ~np.isfinite(s)
        filled = np.where(lost, self.rig.A @ q + self.rig.b, s)
        return JacobianEstimate(J=self.rig.A.copy(), s=filled,
                                replaced=lost.reshape(-1, 2).any(axis=1))

    def observe(self, q, s):
        pass


def fixed(rig):
    return BroydenSource(rig.A, min_step=1e9)  # never updated: the true Jacobian


def servo(rig, source, watchdog=None, law=None, max_age_s=10.0):
    return run_servo(rig, rig, rig.goal(), source, law or pinv_law(0.1, 0.05),
                     LoopSettings(max_steps=60, tol_px=1e-3, lost_patience=1000, stall_steps=0),
                     timing=LoopTiming(frame_period_s=PERIOD, max_age_s=max_age_s),
                     watchdog=watchdog)


def moving(dq):
    return np.abs(dq).max() > 1e-9


def test_lost_target_commands_zero_within_one_step_of_the_limit():
    limit = 0.25  # 2.5 frames: the first frame past it is the 3rd without a measured point
    blind = Rig(lose_from=5)
    res = servo(blind, Predicting(blind))
    assert res.status == "max_steps" and moving(blind.commands[10])  # no watchdog: it moves on

    rig = Rig(lose_from=5)
    res = servo(rig, Predicting(rig), WatchdogSettings(lost_target_s=limit))
    assert res.status == "watchdog_lost_target"
    assert res.watchdog_trips == {"lost_target": 1}
    # Frames 5, 6, 7 have no measured point; last seen at frame 4 (0.4 s); 0.7 s - 0.4 s > 0.25 s
    # first at frame 7: the step after frame 7's reading is zero, and nothing moves after it.
    assert all(moving(c) for c in rig.commands[:7])
    assert len(rig.commands) == 8 and not moving(rig.commands[7])


def test_stale_reading_commands_zero_within_one_step_of_the_limit():
    blind = Rig(freeze_from=5)
    res = servo(blind, fixed(blind))  # predicted forward from the frozen frame: it moves on
    assert moving(blind.commands[12])

    rig = Rig(freeze_from=5)
    res = servo(rig, fixed(rig), WatchdogSettings(stale_s=0.25))
    assert res.status == "watchdog_stale_reading"
    # The last frame is frame 4 (0.4 s); at frame 7 (0.7 s) it is 0.3 s old > 0.25 s.
    assert all(moving(c) for c in rig.commands[:7])
    assert len(rig.commands) == 8 and not moving(rig.commands[7])


def test_overrun_drops_the_late_steps_command(monkeypatch):
    # The loop's clock is replaced by one the law advances: 30 ms at steps 5 and 6, 1 ms else
    # (deterministic, whatever the machine's load).
    import uvsopt.control.loop as loop_module

    now = [0.0]
    clock = {k: getattr(time, k) for k in dir(time) if not k.startswith("_")}
    monkeypatch.setattr(loop_module, "time",
                        SimpleNamespace(**{**clock, "perf_counter": lambda: now[0]}))
    base = pinv_law(0.1, 0.05)
    calls = []

    def slow(q, s, s_goal, est):
        now[0] += 0.03 if len(calls) in (5, 6) else 0.001
        calls.append(1)
        return base(q, s, s_goal, est)

    rig = Rig()
    res = servo(rig, fixed(rig), WatchdogSettings(budget_s=0.02), law=slow)
    assert res.watchdog_trips == {"overrun": 2}
    assert not moving(rig.commands[5]) and not moving(rig.commands[6])
    assert moving(rig.commands[4]) and moving(rig.commands[7])  # the run goes on
    assert "watchdog: overrun" in res.records[5].guard


def test_velocity_limit_commands_zero_instead_of_the_fast_step():
    base = pinv_law(0.1, 0.05)
    count = []

    def surge(q, s, s_goal, est):
        count.append(1)
        dq, rep = base(q, s, s_goal, est)
        return (dq * 10 if len(count) == 6 else dq), rep

    blind = Rig()
    servo(blind, fixed(blind), law=surge)
    assert np.abs(blind.commands[5]).max() / PERIOD > 1.0  # the surge reaches the arm

    rig, count[:] = Rig(), []
    res = servo(rig, fixed(rig), WatchdogSettings(max_joint_speed=1.0), law=surge)
    assert res.status == "watchdog_velocity_limit"
    assert all(np.abs(c).max() / PERIOD <= 1.0 for c in rig.commands)
    assert len(rig.commands) == 6 and not moving(rig.commands[5])


def test_acceleration_limit_commands_zero_instead_of_the_jump():
    count = []

    def jump(q, s, s_goal, est):
        count.append(1)
        return np.full(4, 0.001 if len(count) <= 5 else 0.04), {"law_status": "ok"}

    blind = Rig()
    servo(blind, fixed(blind), law=jump)
    assert np.abs(blind.commands[5] - blind.commands[4]).max() / PERIOD ** 2 > 2.0

    rig, count[:] = Rig(), []
    res = servo(rig, fixed(rig), WatchdogSettings(max_joint_accel=2.0), law=jump)
    # 0.01 rad/s -> 0.4 rad/s in 0.1 s: 3.9 rad/s^2 > 2.
    assert res.status == "watchdog_acceleration_limit"
    assert len(rig.commands) == 6 and not moving(rig.commands[5])
    assert all(moving(c) for c in rig.commands[:5])


def test_every_ending_trigger_has_a_loop_status():
    for trigger in ENDING_TRIGGERS:
        assert f"watchdog_{trigger}" in STATUSES and trigger in TRIGGERS


def test_no_limit_set_is_no_watchdog():
    assert not WatchdogSettings().enabled
    rig, other = Rig(lose_from=5), Rig(lose_from=5)
    a = servo(rig, Predicting(rig))
    b = servo(other, Predicting(other), WatchdogSettings())
    assert a.status == b.status and np.array_equal(np.array(rig.commands),
                                                   np.array(other.commands))


def test_settings_refuse_negative_limits():
    with pytest.raises(InputError, match="lost_target_s"):
        WatchdogSettings(lost_target_s=-1.0)
    with pytest.raises(InputError, match="frame_period_s"):
        Watchdog(WatchdogSettings(), frame_period_s=0.0)
