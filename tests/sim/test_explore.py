"""Exploration records what a robot would: the joints as read, the features as tracked."""

import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.sim.camera import PinholeCamera
from uvsopt.sim.explore import explore
from uvsopt.sim.robot import Robot
from uvsopt.sim.scene import Scene, planar_points
from uvsopt.sim.tracker import Tracker, TrackerSettings
from uvsopt.sim.world import World


@pytest.fixture(scope="module")
def world():
    robot = Robot.load("wam4")
    q0 = np.array([0.0, 0.6, 0.0, 1.9])
    T = robot.frame_pose(q0, "camera_link")
    target = planar_points("square", T[:3, :3] @ np.array([0.0, 0.0, 0.5]) + T[:3, 3],
                           -T[:3, 2], 0.12)
    w = World(robot, PinholeCamera(fx=600.0, fy=600.0, cx=320.0, cy=240.0), Scene(target),
              tracker=Tracker(TrackerSettings(noise_px=0.0)))
    return w, q0


def test_without_joint_noise_the_stored_joints_are_the_true_ones(world):
    w, q0 = world
    e = explore(w, q0, 0.1, 50, rng=0)
    np.testing.assert_array_equal(e.q, e.q_true)


def test_stored_joints_carry_the_joint_reading_noise(world):
    w, q0 = world
    sigma = 0.004
    e = explore(w, q0, 0.1, 400, joint_noise=sigma, rng=1)
    d = e.q - e.q_true
    assert not np.allclose(d, 0.0)
    # Each joint's reading error has the stated standard deviation (400 samples: within 15 %)
    # and no bias, and the features are those of the true joints, not of the reading.
    np.testing.assert_allclose(d.std(axis=0), sigma, rtol=0.15)
    assert np.all(np.abs(d.mean(axis=0)) < 4 * sigma / np.sqrt(len(d)))
    for k in (0, 199, 399):
        np.testing.assert_allclose(e.s_true[k], w.true_features(e.q_true[k]))


def test_negative_joint_noise_is_refused_by_name(world):
    w, q0 = world
    with pytest.raises(InputError, match="joint_noise"):
        explore(w, q0, 0.1, 10, joint_noise=-0.1, rng=0)
