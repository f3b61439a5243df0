"""The simulated world against closed forms: J_u = L J (docs/method.md section 1)."""

import numpy as np
import pytest

from uvsopt.sim.camera import PinholeCamera
from uvsopt.sim.robot import Robot
from uvsopt.sim.scene import Obstacle, Scene, planar_points
from uvsopt.sim.tracker import Tracker, TrackerSettings
from uvsopt.sim.world import SimulatedSystem, World


def interaction_matrix(x, y, Z):
    return np.array([[-1 / Z, 0, x / Z, x * y, -(1 + x * x), y],
                     [0, -1 / Z, y / Z, 1 + y * y, -x * y, -x]])


@pytest.fixture(scope="module")
def world():
    robot = Robot.load("wam4")
    q0 = np.array([0.0, 0.6, 0.0, 1.9])
    T = robot.frame_pose(q0, "camera_link")
    center = T[:3, :3] @ np.array([0.02, -0.01, 0.5]) + T[:3, 3]
    target = planar_points("square", center, -T[:3, 2], 0.12)
    board = planar_points("triangle", T[:3, :3] @ np.array([0.1, 0.0, 0.25]) + T[:3, 3],
                          -T[:3, 2], 0.08)
    cam = PinholeCamera(fx=550.0, fy=610.0, cx=330.0, cy=235.0)
    w = World(robot, cam, Scene(target, (Obstacle(board),)),
              tracker=Tracker(TrackerSettings(noise_px=0.0)))
    return w, q0


def test_true_jacobian_equals_interaction_matrix_times_robot_jacobian(world):
    w, q0 = world
    for q in (q0, q0 + np.array([0.05, -0.03, 0.1, 0.02])):
        Tc = w.camera_pose(q)
        P = (w.scene.target - Tc[:3, 3]) @ Tc[:3, :3]
        Jc = w.robot.frame_jacobian(q, "camera_link")  # twist of the camera in its own frame
        F = np.diag([w.camera.fx, w.camera.fy])
        rows = [F @ interaction_matrix(X / Z, Y / Z, Z) @ Jc for X, Y, Z in P]
        np.testing.assert_allclose(w.true_jacobian(q), np.vstack(rows), rtol=1e-5, atol=1e-4)


def test_reading_without_noise_is_the_projection(world):
    w, q0 = world
    r = w.read(q0, 0)
    np.testing.assert_allclose(r.s, w.true_features(q0))
    np.testing.assert_allclose(r.s_true, r.s)
    assert len(r.s_obstacles) == 1 and r.s_obstacles[0].shape == (6,)


def test_occlusion_ground_truth_and_nan_reading(world):
    w, q0 = world
    # Slide the camera sideways (joint 1) until the triangle covers a target point.
    found = False
    for a in np.linspace(-0.4, 0.4, 161):
        q = q0 + np.array([a, 0.0, 0.0, 0.0])
        gt = w.ground_truth(q)
        if gt.occluded.any():
            found = True
            r = w.read(q, 0)
            hidden = np.repeat(gt.occluded, 2)
            assert np.isnan(r.s[hidden]).all()
            assert gt.occlusion_margin_px < 0
            break
    assert found, "the triangle never covered a target point along the sweep"
    assert w.ground_truth(q0).occlusion_margin_px > 0


def test_simulated_system_clips_and_counts_limit_violations(world):
    w, q0 = world
    sys = SimulatedSystem(w, q0, rng=0)
    sys.command(np.array([0.0, 0.0, 0.0, 5.0]))
    assert sys.q[3] == pytest.approx(w.robot.upper[3])
    assert sys.log[-1].commanded_outside_limits
    sys.command(np.zeros(4))
    assert not sys.log[-1].commanded_outside_limits
    assert len(sys.log) == 3


def test_with_obstacles_replaces_the_obstacles_only(world):
    world, q = world
    wall = Obstacle(np.array([[-1.0, -1.0, 0.3], [1.0, -1.0, 0.3], [1.0, 1.0, 0.3],
                              [-1.0, 1.0, 0.3]]), (0, 1, 2, 3))
    other = world.with_obstacles((wall,))
    assert other.scene.obstacles == (wall,)
    assert other.robot is world.robot and other.camera is world.camera
    assert other.mount is world.mount and other.tracker is world.tracker
    np.testing.assert_array_equal(other.true_features(q), world.true_features(q))
    bare = world.with_obstacles(())
    assert bare.scene.obstacles == () and bare.ground_truth(q).occlusion_margin_px == np.inf
