"""The servo runner: one closed-loop run from a start to a goal image, judged by ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.control.loop import BroydenSource, LoopSettings, orthogonal_motions, pinv_law, run_servo
from uvsopt.errors import ScenarioError
from uvsopt.runners.judge import judge, save_trajectory
from uvsopt.scenario import build_world, random_goal
from uvsopt.sim.world import SimulatedSystem
from uvsopt.viz import plots


def run(cfg: dict[str, Any], *, seed: int, out_dir: Path, view: bool = False,
        progress: bool = False) -> dict[str, Any]:
    """Run one servo scenario; write figures and trajectory.npz; return metrics."""
    rng = np.random.default_rng(seed)
    world, q0 = build_world(cfg)
    task, ctl = cfg["task"], cfg["controller"]
    if task["goal"]:
        q_goal = np.asarray(task["goal"], float)
        if q_goal.shape != q0.shape:
            raise ScenarioError(f"task.goal must have {len(q0)} values, got {len(q_goal)}")
    else:
        q_goal = random_goal(world, q0, rng, task["goal_px"], task["goal_fov_margin_px"])
    # Teach by showing: the goal image is the mean of a few tracker readings at the goal
    # configuration, which the controller is never told.
    s_goal = np.mean([world.read(q_goal, rng).s for _ in range(task["goal_frames"])], axis=0)
    s_goal_true = world.true_features(q_goal)
    system = SimulatedSystem(world, q0, rng=rng, joint_noise=cfg["robot"]["joint_noise"])
    settings = LoopSettings(max_steps=ctl["max_steps"], tol_px=ctl["tol_px"],
                            settle_steps=ctl["settle_steps"])
    if ctl["jacobian"] != "broyden":
        raise ScenarioError(f"controller.jacobian must be 'broyden', got {ctl['jacobian']!r}")
    if ctl["law"] != "pinv":
        raise ScenarioError(f"controller.law must be 'pinv', got {ctl['law']!r}")
    n_init = len(system.log)
    J0 = orthogonal_motions(system, system, ctl["delta"])
    source = BroydenSource(J0, ctl["alpha"], ctl["min_step"])
    result = run_servo(system, system, s_goal, source, pinv_law(ctl["gain"], ctl["max_step"]),
                       settings)
    servo_log = system.log[n_init + 2 * world.n_joints:]
    metrics = judge(world, servo_log, s_goal_true, q_goal)
    metrics = {
        "success": bool(result.converged and metrics["final_image_error_px"] < 1.0),
        "status": result.status,
        "steps": result.steps,
        **metrics,
        "initial_image_error_px": float(result.error_px[0]),
        "median_step_time_ms": float(np.median(result.step_time) * 1e3),
        "jacobian_error_rel": float(
            np.linalg.norm(source.J - world.true_jacobian(system.q))
            / np.linalg.norm(world.true_jacobian(system.q))
        ),
    }
    save_trajectory(out_dir / "trajectory.npz", world, servo_log, s_goal=s_goal,
                    q_goal=q_goal, error_px=result.error_px)
    true_traj = np.array([r.s_true for r in servo_log])
    plots.servo_figure(
        out_dir / "servo", true_traj, s_goal_true,
        {"measured (servoed on)": result.error_px},
        world.camera.image_size,
        title=f"{cfg['name']}: {ctl['jacobian']} UVS, seed {seed}",
        obstacles=[o for o in world.true_obstacle_features(q0)],
        tol_px=ctl["tol_px"],
    )
    return metrics
