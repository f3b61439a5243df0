"""Planning plus control through the Python API: record a memory, plan round an obstacle in
the visual-motor space (UVSBiRRT), follow the plan with the QP servo.

The simulator stands in for the robot: ``world`` builds the readings and judges the result,
while :func:`uvsopt.plan_and_servo` sees only what a real arm and tracker would give it -- the
joint readings, the image features, the memories recorded before, the joint limits and the
image size. The world is the flagship's (``occlusion_demo``: a 4-DOF WAM, a rectangle target,
a tracked triangle hanging in front of it); the straight image path to the goal covers a
target point.

Usage: ``python docs/examples/plan_and_control.py [--quick]``
(``--quick`` records a smaller memory and plans for less time: the test suite's mode).
"""

from __future__ import annotations

import argparse

import numpy as np

import uvsopt
from uvsopt.scenario import load_scenario
from uvsopt.sim.explore import explore
from uvsopt.sim.setup import build_world
from uvsopt.sim.world import SimulatedSystem


def main() -> None:
    ap = argparse.ArgumentParser(description="plan, then servo along the plan")
    ap.add_argument("--quick", action="store_true", help="a smaller memory (the tests' mode)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)

    # World side: the simulated arm, camera, target and obstacle, and a goal pose.
    cfg = load_scenario("occlusion_demo")
    world, q0 = build_world(cfg)
    q_goal = np.array(cfg["task"]["goal"])

    # 1. Teach by showing: the goal image is all the controller is told of the goal.
    s_goal = np.nanmean([world.read(q_goal, rng, outliers=False).s for _ in range(5)], axis=0)

    # 2. Record the memory: random exploration around the start, every reading stored with its
    #    joints (one memory for the target, one per tracked obstacle, aligned on q).
    ex = explore(world, q0, 0.3, 1500 if args.quick else 3000, rng=1)
    target_db = uvsopt.VisualMotorDatabase(world.n_joints, ex.s.shape[1], repeat_tol=0.01)
    target_db.extend(ex.q, ex.s)
    obstacle_dbs = []
    for s_obstacle in ex.s_obstacles:
        db = uvsopt.VisualMotorDatabase(world.n_joints, s_obstacle.shape[1], repeat_tol=0.01)
        db.extend(ex.q, s_obstacle)
        obstacle_dbs.append(db)

    # 3. Plan and servo: readings in, joint steps out.
    arm = SimulatedSystem(world, q0, rng=np.random.default_rng(2))  # the Arm and Camera protocols
    result = uvsopt.plan_and_servo(
        arm, arm, target_db, obstacle_dbs, s_goal,
        world.robot.lower, world.robot.upper, world.camera.image_size,
        planner=uvsopt.UVSPlannerSettings(zeta_vov=14.0),
        time_limit=5.0 if args.quick else 10.0, rng=3,
    )
    print(f"plan: {result.plan.status}, {result.plan.n_waypoints} waypoints; "
          f"servo: {result.status} after {result.steps} steps, "
          f"final image error {result.error_px[-1]:.2f} px")

    # 4. Judge with the world's ground truth, as the scenario runners do.
    occluded = sum(bool(np.any(r.occluded)) for r in arm.log)
    final_px = float(np.abs(world.true_features(arm.q) - world.true_features(q_goal)).max())
    print(f"ground truth: {occluded} occluded steps, worst final point error {final_px:.2f} px")
    assert result.plan.solved and result.converged
    assert occluded == 0 and final_px < 2.0


if __name__ == "__main__":
    main()
