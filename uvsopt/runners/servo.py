"""The servo runner: closed-loop runs from a start to a goal image, judged by ground truth.

A scenario may list controller ``variants`` ("gm+qp", "ls+qp", "gm+pinv", "broyden+pinv"): each
runs on the same world, start, goal image, initial memory and noise seed; the first is the
reported method (top-level metrics), the others are baselines under ``baselines.<variant>``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.errors import ScenarioError
from uvsopt.runners.judge import save_trajectory
from uvsopt.runners.variants import build_memory, parse_variant, run_variant
from uvsopt.sim.setup import build_world, goal_image, task_goal
from uvsopt.viz import plots


def run(cfg: dict[str, Any], *, seed: int, out_dir: Path, view: bool = False,
        progress: bool = False, figures: bool = True) -> dict[str, Any]:
    """Run one servo scenario (every variant); write trajectory.npz and, with ``figures``,
    servo.png and scene.html (sweeps turn them off)."""
    if cfg["experiment"]:
        # The servo kind has no experiment settings: a key there would be ignored.
        raise ScenarioError(
            f"scenario kind 'servo' takes no experiment keys, got "
            f"{sorted('experiment.' + k for k in cfg['experiment'])}"
        )
    rng = np.random.default_rng(seed)
    world, q0 = build_world(cfg, seed)
    task, ctl = cfg["task"], cfg["controller"]
    q_goal = task_goal(world, q0, task, rng)
    s_goal = goal_image(world, q_goal, task, rng)
    variants = ctl["variants"] or [
        f"{'broyden' if ctl['jacobian'] == 'broyden' else ctl['estimator']}+{ctl['law']}"
    ]
    for v in variants:
        parse_variant(v)
    memory, mem_info = None, {}
    if any(parse_variant(v)[0] != "broyden" for v in variants):
        target_db, obstacle_dbs, mem_info = build_memory(cfg, world, q0, rng, progress)
        memory = (target_db, obstacle_dbs)
    pixels = hasattr(world, "report")  # a PixelWorld: frames rendered and tracked
    if pixels:  # loaded only for the scenarios that see pixels (OpenCV, the renderer)
        from uvsopt.sim.pixels import outlier_labels, pixel_errors
    runs = []
    for v in variants:
        if pixels:
            world.begin_servo()  # the clutter of pixels.clutter_from_step appears in this run
        runs.append(run_variant(cfg, world, q0, q_goal, s_goal, v, memory, seed))
        if pixels:
            world.end_servo()
            # the estimator's outlier labels (replaced points) against the image-born truth
            runs[-1].metrics.update(outlier_labels(runs[-1].log, runs[-1].result.replaced,
                                                   cfg["pixels"]["outlier_px"]))
    main = runs[0]
    metrics: dict[str, Any] = {"variant": main.name, **main.metrics, **mem_info}
    if len(runs) > 1:
        metrics["baselines"] = {r.name: r.metrics for r in runs[1:]}
    if pixels:  # errors of the tracked points, the contact sheet
        metrics.update(world.report(main.log, out_dir if figures else None, s_goal=s_goal))
    # The controller's own per-step log (what it saw and decided) beside the ground truth.
    loop_log = {f"loop_{k}": v for k, v in main.result.log_arrays().items()}
    if pixels:  # per step and point: the image-born truth beside loop_replaced (the labels)
        err, _ = pixel_errors(main.log, world.camera)
        with np.errstate(invalid="ignore"):
            loop_log["image_outlier"] = err > cfg["pixels"]["outlier_px"]
    save_trajectory(out_dir / "trajectory.npz", world, main.log, s_goal=s_goal, q_goal=q_goal,
                    error_px=main.result.error_px, **loop_log)
    if not figures:
        return metrics
    s_goal_true = world.true_features(q_goal)
    plots.servo_figure(
        out_dir / "servo", np.array([r.s_true for r in main.log]), s_goal_true,
        {r.name: r.result.error_px for r in runs}, world.camera.image_size,
        title=f"{cfg['name']}: {main.name}, seed {seed}",
        obstacles=list(world.true_obstacle_features(q0)), tol_px=ctl["tol_px"],
        extra_trajectories={r.name: np.array([x.s_true for x in r.log]) for r in runs[1:]},
        position_error_m={
            r.name: np.array([np.linalg.norm(x.camera_pose[:3, 3]
                                             - world.camera_pose(q_goal)[:3, 3]) for x in r.log])
            for r in runs
        },
        zeta_fov=ctl["zeta_fov"],
        obstacle_trajectories=[
            np.array([obs[k] for obs in (world.true_obstacle_features(r.q) for r in main.log)])
            for k in range(len(world.scene.obstacles))
        ],
    )
    try:
        from uvsopt.viz.replay import record_scene
    except ImportError:  # the viewer module is optional at this point of the build
        record_scene = None
    if record_scene is not None:
        res = main.result
        replaced = np.where(np.repeat(res.replaced, 2, axis=1), res.s_used, np.nan)
        rows = len(main.log)
        if len(replaced) < rows:  # one row per logged step
            replaced = np.vstack([replaced, np.full((rows - len(replaced), replaced.shape[1]),
                                                    np.nan)])
        record_scene(out_dir / "scene.html", world, main.log, s_goal=s_goal, q_goal=q_goal,
                     replaced=replaced[:rows])
    return metrics
