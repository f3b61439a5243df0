"""Stale readings in the loop: known answers on a linear map with a late camera."""

from collections import deque

import numpy as np
import pytest

from uvsopt.control.loop import BroydenSource, LoopSettings, pinv_law, run_servo
from uvsopt.control.protocols import TimedArm, TimedCamera
from uvsopt.control.sources import JacobianEstimate
from uvsopt.control.timing import LoopTiming, ReadingClock, predict_forward
from uvsopt.errors import InputError

PERIOD = 0.05


class LateRig:
    """s = A q + b; the camera delivers the frame captured ``latency`` frames ago."""

    def __init__(self, latency, seed=3):
        rng = np.random.default_rng(seed)
        self.A = rng.normal(0, 300, (8, 4))
        self.b = rng.uniform(100, 500, 8)
        self.q = np.zeros(4)
        self.frame = 0
        self.frames = deque([(self.A @ self.q + self.b, 0.0)], maxlen=latency + 1)

    def read_joints(self):
        return self.q.copy()

    def read_joints_stamped(self):
        return self.q.copy(), self.frame * PERIOD

    def command(self, dq):
        self.q = self.q + dq
        self.frame += 1
        self.frames.append((self.A @ self.q + self.b, self.frame * PERIOD))

    def read_features_stamped(self):
        s, stamp = self.frames[0]
        return s.copy(), stamp

    def read_features(self):
        return self.read_features_stamped()[0]


def run(rig, aware, gain, max_steps=150):
    q_goal = np.array([0.1, -0.1, 0.08, 0.05])
    return run_servo(rig, rig, rig.A @ q_goal + rig.b, BroydenSource(rig.A, min_step=1e9),
                     pinv_law(gain, None),
                     LoopSettings(max_steps=max_steps, tol_px=0.01, settle_steps=3,
                                  stall_steps=0),
                     timing=LoopTiming(frame_period_s=PERIOD, latency_aware=aware))


def test_the_rigs_satisfy_the_timed_protocols():
    rig = LateRig(2)
    assert isinstance(rig, TimedArm) and isinstance(rig, TimedCamera)


def test_latency_aware_prediction_makes_the_late_loop_the_prompt_one():
    # On a linear map the forward prediction s + A (q_now - q_then) is the image now: the late
    # loop's errors are those of a loop without latency, e_{t+1} = (1 - gain) e_t; only the
    # confirmation of convergence, on measured points, comes 3 frames later.
    gain = 0.8
    prompt, late = run(LateRig(0), True, gain), run(LateRig(3), True, gain)
    assert prompt.status == late.status == "converged"
    assert late.steps == prompt.steps + 3
    np.testing.assert_allclose(late.error_px[:prompt.steps], prompt.error_px[:prompt.steps],
                               rtol=1e-6)
    assert late.timing["stale_steps"] >= late.steps


def test_latency_blind_loop_with_a_high_gain_oscillates():
    # e_{t+1} = e_t - gain e_{t-3} is unstable for gain > 2 sin(pi / 14) = 0.445.
    blind = run(LateRig(3), False, 0.8)
    assert blind.status != "converged"
    assert blind.error_px[-1] > blind.error_px[0]
    # ...and a gain inside the bound converges even blind.
    assert run(LateRig(3), False, 0.2, max_steps=400).status == "converged"


def test_a_reading_older_than_max_age_holds_the_step():
    rig = LateRig(3)
    res = run_servo(rig, rig, rig.A @ np.full(4, 0.1) + rig.b, BroydenSource(rig.A, min_step=1e9),
                    pinv_law(0.3, None), LoopSettings(max_steps=10, stall_steps=0),
                    timing=LoopTiming(frame_period_s=PERIOD, max_age_s=0.1))
    # The reading is 3 frames (0.15 s) old from step 3 on: steps 3.. are held.
    statuses = [r.report.law_status for r in res.records if r.report is not None]
    assert statuses[:3] == ["ok"] * 3 and set(statuses[3:]) == {"hold_stale"}
    assert res.timing["held_steps"] == len(res.records) - 3  # every reading from the 4th


def test_pairing_uses_the_joints_at_the_capture_time():
    rig = LateRig(2)
    clock = ReadingClock(rig, rig, LoopTiming(frame_period_s=PERIOD))
    for dq in (np.full(4, 0.1), np.full(4, 0.2), np.full(4, 0.3)):
        clock.read_joints()
        rig.command(dq)
        clock.stepped(dq)
    q = clock.read_joints()  # 0.6 at frame 3
    reading = clock.read_features()  # captured at frame 1: q = 0.1
    q_then, learn = clock.pairing(q, reading)
    np.testing.assert_allclose(q_then, 0.1)
    assert learn
    np.testing.assert_allclose(clock.joints_at(1.5 * PERIOD), 0.2)  # halfway 0.1 -> 0.3
    # The same frame again (dropped): not learnt twice.
    assert not clock.pairing(q, clock.read_features())[1]
    blind = ReadingClock(rig, rig, LoopTiming(frame_period_s=PERIOD, latency_aware=False))
    blind.read_joints()
    assert blind.pairing(q, blind.read_features())[0] is q


def test_predict_forward_moves_obstacles_too():
    est = JacobianEstimate(J=np.eye(2), s=np.array([1.0, np.nan]), replaced=np.zeros(1, bool),
                           s_obstacles=(np.array([5.0, 6.0]),),
                           J_obstacles=(np.array([[1.0, 2.0], [0.0, 1.0]]),))
    out = predict_forward(est, np.array([1.0, 1.0]))
    np.testing.assert_array_equal(out.s, [2.0, np.nan])
    np.testing.assert_array_equal(out.s_obstacles[0], [8.0, 7.0])
    np.testing.assert_array_equal(est.s, [1.0, np.nan])  # the input is not changed


def test_a_driver_without_timestamps_is_never_stale():
    class Plain:
        def __init__(self):
            self.q = np.zeros(2)

        def read_joints(self):
            return self.q.copy()

        def command(self, dq):
            self.q = self.q + dq

        def read_features(self):
            return 100.0 * self.q + 50.0

    p = Plain()
    res = run_servo(p, p, np.array([60.0, 40.0]), BroydenSource(100 * np.eye(2)),
                    pinv_law(0.5, None), LoopSettings(max_steps=50, tol_px=0.01))
    assert res.status == "converged" and res.timing["stale_steps"] == 0


def test_timing_settings_are_checked():
    with pytest.raises(InputError, match="frame_period_s"):
        LoopTiming(frame_period_s=0.0)
    with pytest.raises(InputError, match="max_age_s"):
        LoopTiming(max_age_s=-1.0)


def test_the_actuation_lag_model_predicts_the_motion_still_to_come():
    tau = 0.1
    rig = LateRig(0)
    clock = ReadingClock(rig, rig, LoopTiming(frame_period_s=PERIOD, actuation_lag_s=tau))
    assert clock.pending_motion() is None
    dq = np.array([0.01, 0.0, -0.02, 0.0])
    clock.read_joints()
    clock.stepped(dq)
    # From rest, one frame of the velocity v = dq / T: qd = v (1 - exp(-T / tau)).
    qd = dq / PERIOD * (1 - np.exp(-PERIOD / tau))
    np.testing.assert_allclose(clock.pending_motion(), qd * tau)
    q = clock.read_joints()
    reading = clock.read_features()  # fresh: only the pending motion moves the prediction
    est = JacobianEstimate(J=rig.A, s=reading.reading, replaced=np.zeros(4, bool))
    out, held = clock.forward(est, q, reading, q)
    np.testing.assert_allclose(out.s, reading.reading + rig.A @ (qd * tau))
    assert not held
