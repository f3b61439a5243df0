"""Obstacles that appear and move: their schedule, and the readings and ground truth with them."""

import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.sim.dynamic import ChangingSystem, ObstacleMotion, obstacle_at, split_world
from uvsopt.sim.robot import Robot
from uvsopt.sim.scene import Obstacle, Scene, planar_points
from uvsopt.sim.tracker import Tracker, TrackerSettings
from uvsopt.sim.world import World


def test_schedule_absent_then_sliding_then_moving():
    m = ObstacleMotion(appear_step=3, slide_from=[0.4, 0.0, 0.0], slide_steps=4,
                       velocity=[0.0, 0.01, 0.0])
    assert m.dynamic and m.in_place_step == 7
    assert m.offset(0) is None and m.offset(2) is None
    np.testing.assert_allclose(m.offset(3), [0.4, 0.0, 0.0])
    np.testing.assert_allclose(m.offset(5), [0.2, 0.0, 0.0])  # half way
    np.testing.assert_allclose(m.offset(7), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(m.offset(10), [0.0, 0.03, 0.0])
    assert not ObstacleMotion().dynamic


def test_schedule_refuses_bad_values():
    with pytest.raises(InputError, match="appear_step"):
        ObstacleMotion(appear_step=-1)
    with pytest.raises(InputError, match="slide_from"):
        ObstacleMotion(slide_from=[1.0, 2.0])


@pytest.fixture(scope="module")
def scene():
    robot = Robot.load("wam4")
    q0 = np.array([0.0, 0.6, 0.0, 1.9])
    T = robot.frame_pose(q0, "camera_link")
    n = -T[:3, 2]
    target = planar_points("square", T[:3, :3] @ np.array([0.0, 0.0, 0.5]) + T[:3, 3], n, 0.12)
    # A board 0.3 m in front of the camera, covering the whole target once it is there.
    board = planar_points("square", T[:3, :3] @ np.array([0.0, 0.0, 0.3]) + T[:3, 3], n, 0.2)
    world = World(robot, __import__("uvsopt.sim.camera", fromlist=["PinholeCamera"])
                  .PinholeCamera(600.0, 600.0, 320.0, 240.0),
                  Scene(target, (Obstacle(board),)),
                  tracker=Tracker(TrackerSettings(noise_px=0.0)))
    return world, q0


def test_split_world_keeps_only_static_obstacles(scene):
    world, _ = scene
    static, dyn = split_world(world, [ObstacleMotion(appear_step=2)])
    assert dyn == [0] and static.scene.obstacles == ()
    static, dyn = split_world(world, [ObstacleMotion()])
    assert dyn == [] and len(static.scene.obstacles) == 1


def test_changing_system_reads_nan_and_hides_nothing_before_the_obstacle_appears(scene):
    world, q0 = scene
    board = world.scene.obstacles[0]
    static, _ = split_world(world, [ObstacleMotion(appear_step=2)])
    system = ChangingSystem(static, q0, [board], [ObstacleMotion(appear_step=2)], rng=0)
    for _ in range(3):
        system.command(np.zeros(4))
    # Reading 0 and 1: absent; 2 and 3: in place, covering the target.
    assert [bool(r.present[0]) for r in system.obstacle_log] == [False, False, True, True]
    assert not system.log[1].occluded.any() and system.log[2].occluded.all()
    assert np.isnan(system.obstacle_log[1].s_true[0]).all()
    # The reading: the dynamic obstacle's vertices after the static ones (none here).
    so = system.read_obstacle_features()
    assert len(so) == 1 and np.isfinite(so[0]).all()
    assert system.fully_in_view_step(0) == 2
    # obstacle_at gives the same polygon the system put in the scene.
    placed = obstacle_at(board, ObstacleMotion(appear_step=2), 3)
    assert placed is not None
    np.testing.assert_allclose(system.world.scene.obstacles[-1].polygon, placed.polygon)
