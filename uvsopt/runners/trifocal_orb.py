"""The trifocal servo driven by ORB matches across rendered views (``experiment.orb_servo``).

Sim side. The scene is the scenario's textured quads (``target`` points, four corners per
quad, as for ``trifocal_orb``); every camera reading is a rendered frame
(:class:`~uvsopt.sim.textured_views.TexturedQuadsRenderer`: MuJoCo offscreen, or OpenCV
homographies without GL). The controller is given two images, the start and the goal (teach by
showing), and chooses its points from them (:func:`uvsopt.vision.orb_tracker.orb_task_points`);
at every step, in the exploration around the start and in the servo, the frame is matched
against both (:class:`~uvsopt.vision.orb_tracker.OrbTrifocalTracker`: ratio test, cross-check,
RANSAC on the trifocal transfer). No projected point reaches the decision side; the servo is the
same :class:`~uvsopt.trifocal.servo.TrifocalServo` as T1-T5, judged by the same
:func:`~uvsopt.runners.trifocal.judge_run` (final pose against the goal, the bars, the servo's
own ``converged``).

Ground truth, for judging only: each task point's surface point is where its start pixel's
ray first meets a quad; its true projection at every step is ``s_true``. A task point is
*genuine* when that surface point projects within 3 px of its goal pixel (a start-goal
mismatch that survived the fundamental-matrix RANSAC is not); the FOV judge counts genuine
points only. Per step the runner records the tracker's matches and inliers, the distance of
each reported point to its true projection (an image-born outlier beyond 3 px), and the
*transfer error*: the distance between each genuine point's trifocal transfer (the fitted
current camera applied to the start-goal structure) and its true projection.

Extra ``[experiment]`` keys: ``orb_servo`` (this runner), ``orb_features``, ``orb_ratio``,
``orb_max_points``, ``orb_border_px``, ``orb_fundamental_px``, ``orb_inlier_px``,
``orb_min_inliers``
(:class:`~uvsopt.vision.orb_tracker.OrbTrackerSettings`), ``texture_px`` (texture side of
each quad), ``orb_renderer`` ("auto", "mujoco", "opencv"), ``orb_sheet_frames`` (rows of the
contact sheet).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from uvsopt.errors import InputError, ScenarioError
from uvsopt.runners.judge import save_trajectory
from uvsopt.runners.trifocal import (
    TrifocalSetup,
    judge_run,
    run_trifocal,
    success_bars,
)
from uvsopt.sim.poses import goal_pose, inverse_kinematics
from uvsopt.sim.render import make_texture
from uvsopt.sim.scene import Scene
from uvsopt.sim.setup import build_world
from uvsopt.sim.textured_views import (
    TexturedQuadsRenderer,
    TrackedViewsWorld,
    front_hits,
    scene_quads,
)
from uvsopt.sim.world import SimulatedSystem
from uvsopt.trifocal.servo import explore_start
from uvsopt.vision.orb_tracker import (
    OrbTaskPoints,
    OrbTrackerSettings,
    OrbTrifocalTracker,
    orb_task_points,
)

__all__ = ["run_orb_servo"]

Array = np.ndarray

#: A task point is genuine, and a reported point no outlier, within this many pixels.
TRUE_PX = 3.0


def _tracker_settings(exp: dict[str, Any]) -> OrbTrackerSettings:
    try:
        return OrbTrackerSettings(
            n_features=int(exp["orb_features"]), ratio=float(exp["orb_ratio"]),
            max_points=int(exp["orb_max_points"]), border_px=float(exp["orb_border_px"]),
            fundamental_px=float(exp["orb_fundamental_px"]),
            inlier_px=float(exp["orb_inlier_px"]), min_inliers=int(exp["orb_min_inliers"]),
        )
    except ValueError as e:
        raise ScenarioError(f"ORB tracker settings: {e}") from e


def _step_stats(world: TrackedViewsWorld, records: list[Any], stats: list[Any],
                genuine: Array) -> dict[str, Array]:
    """Per step: matches, inliers, outliers among the reported points, transfer errors."""
    n = len(records)
    out = {k: np.full(n, np.nan) for k in (
        "matches", "agreeing", "inliers", "outliers", "outliers_genuine", "transfer_median_px",
        "transfer_max_px", "tracked_median_px")}
    for i, (r, st) in enumerate(zip(records, stats, strict=True)):
        st_true = r.s_true.reshape(-1, 2)
        err = np.linalg.norm(r.s.reshape(-1, 2) - st_true, axis=1)
        seen = np.isfinite(err)
        out["inliers"][i] = seen.sum()
        out["outliers"][i] = (err[seen] > TRUE_PX).sum()
        out["outliers_genuine"][i] = (err[seen & genuine] > TRUE_PX).sum()
        if seen.any():
            out["tracked_median_px"][i] = np.median(err[seen])
        if st is None:
            continue
        out["matches"][i] = st.matches
        out["agreeing"][i] = st.agreeing
        te = np.linalg.norm(st.transfer - st_true, axis=1)[genuine]
        inside = world.camera.in_image(st_true[genuine])
        te = te[inside & np.isfinite(te)]
        if len(te):
            out["transfer_median_px"][i] = np.median(te)
            out["transfer_max_px"][i] = np.max(te)
    return out


def _summary(x: Array) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if len(x) else None


def contact_sheet(images: list[Array], points: OrbTaskPoints, tracks: list[tuple[Array, Array]],
                  s_true: list[Array], genuine: Array, labels: list[str]) -> Array:
    """Rows of (start | current | goal) at half size with each reported point's match drawn.

    Circles mark each reported task point's pixel in the start image, its tracked pixel in the
    current image and its pixel in the goal image, lines join them (for a third of the points,
    and every wrong one): green when the tracked pixel is within 3 px of the truth and the
    task point is genuine, red otherwise; grey crosses: task points not reported.
    """
    start, goal = images[0], images[-1]
    h, w = start.shape[:2]
    rows = []
    for (s, _), truth, label, current in zip(tracks, s_true, labels, images[1:-1], strict=True):
        row = np.hstack([start, current, goal]).copy()
        x = s.reshape(-1, 2)
        err = np.linalg.norm(x - truth.reshape(-1, 2), axis=1)
        for i in range(points.n_points):
            a = points.x_start[i]
            c = points.x_goal[i] + (2 * w, 0)
            if not np.isfinite(x[i]).all():
                cv2.drawMarker(row, tuple(int(v) for v in np.round(a)), (150, 150, 150),
                               cv2.MARKER_CROSS, 8, 1)
                continue
            b = x[i] + (w, 0)
            colour = (0, 200, 0) if err[i] <= TRUE_PX and genuine[i] else (0, 0, 255)
            pts = [tuple(int(v) for v in np.round(p)) for p in (a, b, c)]
            if i % 3 == 0 or colour[2]:  # a third of the matches' lines, every wrong one
                cv2.line(row, pts[0], pts[1], colour, 2, cv2.LINE_AA)
                cv2.line(row, pts[1], pts[2], colour, 2, cv2.LINE_AA)
            for p in pts:
                cv2.circle(row, p, 3, colour, 1, cv2.LINE_AA)
        cv2.putText(row, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
        rows.append(cv2.resize(row, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
    return np.vstack(rows)


def run_orb_servo(cfg: dict[str, Any], exp: dict[str, Any], *, seed: int, out_dir: Path,
                  figures: bool = True, baselines: bool = True) -> dict[str, Any]:
    """One run of the ORB-driven trifocal servo; returns its metrics (see the module docstring).

    ``baselines`` is unused (no baseline runs on the images).
    """
    t0 = time.perf_counter()
    base, q0 = build_world(cfg)
    quads = scene_quads(base)
    T0 = base.camera_pose(q0)
    T_goal = goal_pose(T0, exp["goal_rotation_zyx_deg"], exp["goal_translation_cm"])
    q_goal, err = inverse_kinematics(base, T_goal, q0)
    if err > 1e-8 or not base.robot.within_limits(q_goal):
        raise ScenarioError(f"the goal camera pose is not reachable from robot.start within "
                            f"the joint limits (pose error {err:.2g})")
    size = int(exp["texture_px"])
    textures = [make_texture((size, size), rng=np.random.default_rng([seed, 20 + i]))
                for i in range(len(quads))]
    renderer = TexturedQuadsRenderer(base.camera, quads, textures, backend=exp["orb_renderer"])
    try:
        return _run(cfg, exp, seed, out_dir, figures, base, q0, q_goal, quads, renderer, t0)
    finally:
        renderer.close()


def _run(cfg: dict[str, Any], exp: dict[str, Any], seed: int, out_dir: Path, figures: bool,
         base: Any, q0: Array, q_goal: Array, quads: list[Array],
         renderer: TexturedQuadsRenderer, t0: float) -> dict[str, Any]:
    T0, T_goal = base.camera_pose(q0), base.camera_pose(q_goal)
    start_image, goal_image = renderer.render(T0), renderer.render(T_goal)
    settings = _tracker_settings(exp)
    # Decision side: the task's points from the two taught images alone.
    try:
        points = orb_task_points(start_image, goal_image, settings, seed=seed)
    except InputError as e:
        raise ScenarioError(f"the start and goal views give no ORB task: {e}") from e
    # Judge side: the true surface point of each task point, and whether it is genuine.
    K = base.camera.K
    rays = np.column_stack([points.x_start, np.ones(points.n_points)]) @ np.linalg.inv(K).T
    X = front_hits(T0[:3, 3], rays @ T0[:3, :3].T, quads)
    if not np.isfinite(X).all():
        raise ScenarioError("a task point's start ray meets no textured quad; make the "
                            "quads fill the start view")
    goal_true = base.camera.project_world(X, T_goal)
    genuine = np.linalg.norm(goal_true - points.x_goal, axis=1) <= TRUE_PX
    tracker = OrbTrifocalTracker(points, settings, rng=np.random.default_rng([seed, 8]))
    world = TrackedViewsWorld(base.robot, base.camera, Scene(X), renderer=renderer,
                              tracker_front_end=tracker, mount=base.mount, outlier_px=TRUE_PX)
    d = cfg["database"]
    explorer = SimulatedSystem(world, q0, rng=np.random.default_rng([seed, 2]),
                               joint_noise=cfg["robot"]["joint_noise"])
    explored = explore_start(explorer, explorer, d["samples"], d["radius"],
                             max_step=cfg["controller"]["max_step"],
                             rng=np.random.default_rng([seed, 3]))
    n_explore_reads = world.n_reads
    setup = TrifocalSetup(world, q0, q_goal, points.s_start, points.s_goal, explored.q,
                          explored.s)
    first = len(world.track_log)
    result, records, task = run_trifocal(cfg, setup, exp, seed)
    # the servo system's first reading is its construction's; the log holds every read since
    stats = world.track_log[first:]
    stats = stats[len(stats) - len(records):]
    bars = success_bars(cfg, exp)
    judged = [dataclasses.replace(r, fov_margin_px=r.fov_margin_px[genuine]) for r in records]
    s_goal_true = base.camera.project_world(X, T_goal).ravel()
    metrics: dict[str, Any] = {
        "controller": "trifocal_orb",
        **judge_run(world, judged, q_goal, s_goal_true, bars, result.status, 0.0),
        "renderer": renderer.backend,
        "task_points": points.n_points,
        "task_points_genuine": int(genuine.sum()),
        "start_goal_keypoints": list(points.keypoints),
        "start_goal_matches": points.matches,
        "start_goal_fundamental_inliers": points.fundamental_inliers,
        "n_tensor_features": int(task.mask.sum()),
        "memory_samples_start": len(setup.explored_q),
        "memory_samples_end": result.memory_size,
        "probes": result.probes,
        "frames_rendered": world.n_reads,
        "frames_exploration": n_explore_reads,
        "final_image_metric_error_px": float(result.error_px[-1]),
        "median_step_time_ms": float(np.median(result.step_time) * 1e3),
        "bars": {"position_m": bars[0], "rotation_deg": bars[1]},
    }
    per_step = _step_stats(world, records, stats, genuine)
    outliers = per_step["outliers"]
    metrics.update({
        "matches_median": _summary(per_step["matches"]),
        "inliers_median": _summary(per_step["inliers"]),
        "inliers_min": float(np.nanmin(per_step["inliers"])),
        "image_outliers": int(np.nansum(outliers)),
        "image_outlier_steps": int(np.nansum(outliers > 0)),
        "image_outliers_genuine": int(np.nansum(per_step["outliers_genuine"])),
        "tracked_error_median_px": _summary(per_step["tracked_median_px"]),
        "transfer_error_median_px": _summary(per_step["transfer_median_px"]),
        "transfer_error_max_px": float(np.nanmax(per_step["transfer_max_px"]))
        if np.isfinite(per_step["transfer_max_px"]).any() else None,
    })
    save_trajectory(out_dir / "trajectory.npz", world, records, s_goal=setup.s_goal,
                    q_goal=q_goal, tau=result.tau, tensor_error=result.error,
                    image_metric_error_px=result.error_px,
                    **{f"orb_{k}": v for k, v in per_step.items()})
    if figures:
        n_rows = max(1, int(exp["orb_sheet_frames"]))
        picks = np.unique(np.linspace(0, len(records) - 1, n_rows).round().astype(int))
        frames, tracks, truths, labels = [start_image], [], [], []
        for i in picks:
            frames.append(renderer.render(records[i].camera_pose))
            tracks.append((records[i].s, np.zeros(0)))
            truths.append(records[i].s_true)
            labels.append(f"step {i}: {int(per_step['inliers'][i])} inliers of "
                          f"{points.n_points}, {int(per_step['outliers'][i])} > 3 px")
        frames.append(goal_image)
        sheet = contact_sheet(frames, points, tracks, truths, genuine, labels)
        out_dir.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(out_dir / "orb_frames.png"), sheet)
        metrics["contact_sheet"] = "orb_frames.png"
    metrics["runner_time_s"] = time.perf_counter() - t0
    return metrics
