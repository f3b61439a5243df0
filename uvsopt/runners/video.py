"""The ``video`` kind: a run through pixels written to video files, replayed and tracked again.

The servo of the scenario's ``[controller]`` runs on a :class:`~uvsopt.sim.pixels.PixelWorld`
while every rendered frame goes to one video file per codec (``experiment.codecs``, the first
must be lossless). Each file is then read back through :class:`uvsopt.vision.VideoCamera` --
the camera a robot with a webcam uses -- and tracked by a fresh tracker of the same settings;
the replayed features are compared with the live ones.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.errors import ScenarioError
from uvsopt.runners._settings import merge_experiment
from uvsopt.runners.variants import run_variant
from uvsopt.sim.setup import build_world, goal_image, task_goal
from uvsopt.vision import AprilTagTracker, VideoCamera

DEFAULTS: dict[str, Any] = {
    # fourcc codes; each gets its own .avi file. FFV1 is lossless in opencv-python-headless.
    "codecs": ["FFV1", "MJPG"],
    # The replay of the first codec must match the live features within this (px).
    "replay_tol_px": 0.01,
}


def replay(path: Path, tracker: AprilTagTracker, n_frames: int) -> np.ndarray:
    """Features (n_frames, M) tracked from a video file through VideoCamera."""
    with VideoCamera(path, tracker) as camera:
        return np.array([camera.read_features() for _ in range(n_frames)])


def compare(live: np.ndarray, replayed: np.ndarray) -> dict[str, Any]:
    """Largest difference (px) where both tracked a point, and points tracked by one only."""
    both = np.isfinite(live) & np.isfinite(replayed)
    return {
        "max_diff_px": float(np.abs(live - replayed)[both].max()) if both.any() else None,
        "median_diff_px": float(np.median(np.abs(live - replayed)[both])) if both.any()
        else None,
        "tracked_by_one_only": int((np.isfinite(live) != np.isfinite(replayed)).sum()),
    }


def run(cfg: dict[str, Any], *, seed: int, out_dir: Path, view: bool = False,
        progress: bool = False, figures: bool = True) -> dict[str, Any]:
    """Run the servo through pixels while recording, then replay each video and compare."""
    exp = merge_experiment(cfg["experiment"], DEFAULTS)
    if not cfg["pixels"]["enabled"]:
        raise ScenarioError("a video scenario needs pixels.enabled = true (frames to record)")
    if not exp["codecs"]:
        raise ScenarioError("experiment.codecs must name at least one fourcc, e.g. ['FFV1']")
    rng = np.random.default_rng(seed)
    world, q0 = build_world(cfg)
    q_goal = task_goal(world, q0, cfg["task"], rng)
    s_goal = goal_image(world, q_goal, cfg["task"], rng)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    videos = {out_dir / f"camera_{c.strip().lower()}.avi": c for c in exp["codecs"]}
    world.start_recording(videos)
    variant = (cfg["controller"]["variants"] or ["broyden+pinv"])[0]
    live_run = run_variant(cfg, world, q0, q_goal, s_goal, variant, None, seed)
    live = world.stop_recording()
    replays: dict[str, Any] = {}
    for path, codec in videos.items():
        fresh = AprilTagTracker(world.vision.tag_ids, world.vision.settings)
        replays[codec] = {"file": path.name, "bytes": path.stat().st_size,
                          **compare(live, replay(path, fresh, len(live)))}
    first = replays[exp["codecs"][0]]
    exact = (first["max_diff_px"] is not None and first["max_diff_px"] <= exp["replay_tol_px"]
             and first["tracked_by_one_only"] == 0)
    metrics: dict[str, Any] = {
        "success": bool(live_run.metrics["success"] and exact),
        "replay_matches_live": bool(exact),
        "video_frames": int(len(live)),
        "replays": replays,
        "live": live_run.metrics,
    }
    metrics.update(world.report(live_run.log, out_dir if figures else None, s_goal=s_goal))
    return metrics
