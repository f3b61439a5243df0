"""Judging an executed run from the simulator's ground truth, and saving it for re-judging."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.control.law import image_error_rms


def judge(world: Any, log: list[Any], s_goal: np.ndarray, q_goal: np.ndarray) -> dict[str, Any]:
    """Ground-truth metrics of an executed trajectory (the simulated system's step log)."""
    last = log[-1]
    goal_pose = world.camera_pose(q_goal)
    fov = np.array([np.min(r.fov_margin_px) for r in log])
    occ = np.array([r.occlusion_margin_px for r in log])
    return {
        "final_image_error_px": image_error_rms(last.s_true, s_goal),
        "final_position_error_m": float(
            np.linalg.norm(last.camera_pose[:3, 3] - goal_pose[:3, 3])
        ),
        "final_rotation_error_deg": float(
            np.degrees(
                np.arccos(
                    np.clip((np.trace(last.camera_pose[:3, :3].T @ goal_pose[:3, :3]) - 1) / 2,
                            -1, 1)
                )
            )
        ),
        "min_fov_margin_px": float(np.min(fov)),
        "min_occlusion_margin_px": float(np.min(occ)) if np.isfinite(occ).any() else None,
        "occluded_steps": int(sum(bool(r.occluded.any()) for r in log)),
        "fov_exit_steps": int(np.sum(fov < 0)),
        "joint_limit_violations": int(sum(r.commanded_outside_limits for r in log)),
    }


def save_trajectory(path: Path, world: Any, log: list[Any], **extra: np.ndarray) -> None:
    """Write trajectory.npz: everything needed to re-judge a run without the package."""
    obstacles = world.scene.obstacles
    n_v = max((len(o.polygon) for o in obstacles), default=0)
    obs = np.full((len(obstacles), n_v, 3), np.nan)
    for i, o in enumerate(obstacles):
        obs[i, : len(o.polygon)] = o.polygon
    np.savez_compressed(
        path,
        q=np.array([r.q for r in log]),
        s=np.array([r.s for r in log]),
        s_true=np.array([r.s_true for r in log]),
        camera_pose=np.array([r.camera_pose for r in log]),
        occluded=np.array([r.occluded for r in log]),
        K=world.camera.K,
        image_size=np.array(world.camera.image_size),
        target_points=world.scene.target,
        obstacle_points=obs,
        **extra,
    )
