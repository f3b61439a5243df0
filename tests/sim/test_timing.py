"""The simulated camera and joints in time, against closed forms."""

import math

import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.sim.camera import PinholeCamera
from uvsopt.sim.robot import Robot
from uvsopt.sim.scene import Scene, planar_points
from uvsopt.sim.timing import TimedSystem, TimingModel
from uvsopt.sim.tracker import Tracker, TrackerSettings
from uvsopt.sim.world import SimulatedSystem, World

Q0 = np.array([0.0, 0.6, 0.0, 1.9])


@pytest.fixture(scope="module")
def world():
    robot = Robot.load("wam4")
    T = robot.frame_pose(Q0, "camera_link")
    target = planar_points("square", T[:3, :3] @ np.array([0.0, 0.0, 0.5]) + T[:3, 3],
                           -T[:3, 2], 0.12)
    return World(robot, PinholeCamera(600.0, 600.0, 320.0, 240.0), Scene(target, ()),
                 tracker=Tracker(TrackerSettings(noise_px=0.5)))


def system(world, seed=5):
    return SimulatedSystem(world, Q0, rng=np.random.default_rng(seed))


def steps(n, seed=0):
    return np.random.default_rng(seed).uniform(-0.01, 0.01, (n, 4))


def test_default_timing_changes_nothing(world):
    plain, inner = system(world), system(world)
    timed = TimedSystem(inner, TimingModel(), rng=1)
    assert TimingModel().exact
    for dq in steps(8):
        plain.command(dq)
        timed.command(dq)
        np.testing.assert_array_equal(timed.read_features(), plain.read_features())
        np.testing.assert_array_equal(timed.read_joints(), plain.read_joints())
    assert [r.q.tolist() for r in inner.log] == [r.q.tolist() for r in plain.log]


def test_latency_delivers_the_frame_of_k_frames_ago_with_its_stamp(world):
    k, T = 2, 0.04
    inner = system(world)
    timed = TimedSystem(inner, TimingModel(frame_period_s=T, latency_frames=k))
    for t, dq in enumerate(steps(6), start=1):
        timed.command(dq)
        s, stamp = timed.read_features_stamped()
        want = max(t - k, 0)
        np.testing.assert_array_equal(s, inner.log[want].s)
        assert stamp == pytest.approx(want * T)
        assert timed.read_joints_stamped()[1] == pytest.approx(t * T)
        np.testing.assert_array_equal(timed.read_joints(), inner.q)  # joints are fresh


def test_a_dropped_frame_repeats_the_last_one(world):
    timed = TimedSystem(system(world), TimingModel(drop_rate=0.5), rng=2)
    stamps = []
    for dq in steps(60):
        timed.command(dq)
        stamps.append(timed.read_features_stamped()[1])
    repeats = sum(a == b for a, b in zip(stamps, stamps[1:], strict=False))
    assert 0 < timed.dropped_frames < 60
    # A stamp repeats exactly when its frame was dropped (the first frame's drop repeats 0).
    assert repeats + (stamps[0] == 0.0) == timed.dropped_frames
    assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))


def test_first_order_lag_matches_the_closed_form(world):
    T, tau = 1 / 30, 0.05
    timed = TimedSystem(system(world), TimingModel(frame_period_s=T, joint_lag_s=tau,
                                                   substeps=200))
    dq = np.array([0.01, 0.0, -0.005, 0.0])
    v = dq / T
    q_before = timed.read_joints()
    timed.command(dq)
    # From rest: x(t) = v (t - tau (1 - exp(-t / tau))).
    want = v * (T - tau * (1 - math.exp(-T / tau)))
    np.testing.assert_allclose(timed.system.q - q_before, want, rtol=1e-4, atol=1e-12)
    np.testing.assert_allclose(timed.qd, v * (1 - math.exp(-T / tau)), rtol=1e-9)
    for _ in range(20):
        timed.command(dq)
    np.testing.assert_allclose(timed.qd, v, rtol=1e-6)  # the velocity settles on the command


def test_acceleration_limit_bounds_the_velocity_change(world):
    T, a = 0.1, 0.5
    timed = TimedSystem(system(world), TimingModel(frame_period_s=T, accel_limit=a))
    q_before = timed.system.q.copy()
    timed.command(np.array([0.1, 0.0, 0.0, 0.0]))  # asks 1 rad/s at once
    assert timed.qd[0] == pytest.approx(a * T)
    assert timed.system.q[0] - q_before[0] == pytest.approx(0.5 * a * T * T)


def test_jitter_varies_the_frame_intervals(world):
    T = 1 / 30
    timed = TimedSystem(system(world), TimingModel(frame_period_s=T, jitter_s=0.003), rng=4)
    times = [0.0]
    for dq in steps(200):
        timed.command(dq)
        times.append(timed.time)
    dt = np.diff(times)
    assert dt.std() == pytest.approx(0.003, rel=0.25)
    assert dt.mean() == pytest.approx(T, abs=0.001)
    assert dt.min() >= T - 3 * 0.003 - 1e-12


def test_bad_timing_is_refused():
    with pytest.raises(InputError, match="drop_rate"):
        TimingModel(drop_rate=1.0)
    with pytest.raises(InputError, match="latency_frames"):
        TimingModel(latency_frames=-1)
