"""The [timing] table of a scenario: the servo runner in time, its metrics, and its checks."""

from __future__ import annotations

import pytest

from uvsopt.errors import InputError
from uvsopt.runners.servo import run
from uvsopt.runners.timing import sim_timing, timing_enabled, watchdog_settings
from uvsopt.scenario import load_scenario

QUICK = {"database.samples": 1500, "controller.max_steps": 150,
         "controller.variants": ["gm+qp"], "task.goal_frames": 2}


def run_quick(tmp_path, **timing):
    cfg = load_scenario("servo_occlusion_local", {**QUICK, **timing})
    return run(cfg, seed=1, out_dir=tmp_path, figures=False)


def test_default_timing_adds_nothing(tmp_path):
    cfg = load_scenario("servo_occlusion_local", QUICK)
    assert not timing_enabled(cfg) and watchdog_settings(cfg) is None
    m = run(cfg, seed=1, out_dir=tmp_path, figures=False)
    assert "timing" not in m and "watchdog_trips" not in m


def test_a_late_camera_and_lagging_joints_are_handled_and_reported(tmp_path):
    m = run_quick(tmp_path, **{"timing.latency_frames": 2, "timing.joint_lag_s": 0.05,
                               "timing.drop_rate": 0.1})
    assert m["success"], m["stop_reason"]
    t = m["timing"]
    assert t["latency_aware"] and t["stale_steps"] >= m["steps"]
    assert t["max_reading_age_s"] >= 2 / 30 - 1e-9 and t["dropped_frames"] > 0
    assert m["watchdog_trips"] == dict.fromkeys(
        ("lost_target", "stale_reading", "overrun", "velocity_limit", "acceleration_limit"), 0)


def test_the_watchdog_stops_a_run_whose_camera_is_too_late(tmp_path):
    # Three frames late (0.1 s) against a 0.05 s stale limit: stopped at the first late frame.
    m = run_quick(tmp_path, **{"timing.latency_frames": 3, "timing.watchdog_stale_s": 0.05})
    assert m["status"] == "watchdog_stale_reading" and not m["success"]
    assert m["watchdog_trips"]["stale_reading"] == 1 and m["steps"] <= 2


@pytest.mark.parametrize(("key", "value", "match"), [
    ("timing.drop_rate", 1.0, "drop_rate"),
    ("timing.latency_frames", -1, "latency_frames"),
    ("timing.frame_period_s", 0.0, "frame_period_s"),
    ("timing.watchdog_lost_s", -0.1, "watchdog_lost_s"),
    ("timing.max_age_s", 0.0, "max_age_s"),
])
def test_bad_timing_keys_are_refused_by_name(key, value, match):
    cfg = load_scenario("servo_occlusion_local", {key: value})
    with pytest.raises(InputError, match=match):
        sim_timing(cfg)


def test_a_target_lost_for_good_is_stopped_by_the_watchdog_within_a_step_of_its_limit():
    from uvsopt.runners.faults import build_task, experiment_settings, run_faulty
    from uvsopt.sim.faults import parse_fault

    cfg = load_scenario("servo_occlusion_local", {**QUICK, "timing.watchdog_lost_s": 0.2})
    task = build_task(cfg, 2)
    row = run_faulty(task, "gm+qp", parse_fault("burst=400"), experiment_settings(
        {"experiment": {}}))
    # Lost from frame `start` on (the memory replaces every point, so the loop would servo on
    # its predictions); 0.2 s is 6 frames: the 7th lost reading trips, its step is zero.
    assert row["status"] == "watchdog_lost_target"
    assert row["steps"] == row["fault_start"] + 6
