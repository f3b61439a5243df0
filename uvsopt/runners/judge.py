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
    """Write trajectory.npz: everything needed to re-judge a run without the package (its
    folder is made if missing)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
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


#: The source's safety distance zeta (px). Margins are judged against it whatever safety
#: distance a controller keeps itself (the shipped QP scenarios keep 14 px, docs/method.md).
ZETA_PX = 10.0

#: The controller statuses that claim the goal was reached cleanly (see
#: :data:`uvsopt.control.loop.STATUSES` and the trifocal servo's statuses).
CONVERGED = ("converged",)

#: Every status with which a method claims it did its job: a servo's ``converged``, an
#: estimator's ``ok`` (the three-view tensor fit).
CLAIMS = (*CONVERGED, "ok")


def margin_metrics(log: list[Any], noise_px: float, zeta_px: float = ZETA_PX) -> dict[str, Any]:
    """Steps whose true FOV or occlusion margin fell below ``zeta_px - 3 noise_px``.

    Parameters
    ----------
    log : list of StepRecord
        The simulated system's step log; row 0 is the start (no command yet) and is not
        counted.
    noise_px : float
        Standard deviation of the tracker noise: a margin within three of it of ``zeta_px`` is
        within what the controller could see.
    zeta_px : float
        The safety distance the margins are judged against.

    Returns
    -------
    dict
        ``margin_bound_px`` (the bound), ``fov_margin_violation_steps``,
        ``occlusion_margin_violation_steps`` and ``margin_violation_steps`` (steps with either).
    """
    bound = float(zeta_px - 3.0 * noise_px)
    steps = log[1:]
    fov = np.array([np.min(r.fov_margin_px) for r in steps], dtype=float)
    occ = np.array([r.occlusion_margin_px for r in steps], dtype=float)
    fov_bad = fov < bound
    occ_bad = occ < bound  # inf (no obstacle in front of the target) is never below
    return {
        "margin_bound_px": bound,
        "fov_margin_violation_steps": int(np.count_nonzero(fov_bad)),
        "occlusion_margin_violation_steps": int(np.count_nonzero(occ_bad)),
        "margin_violation_steps": int(np.count_nonzero(fov_bad | occ_bad)),
    }


def guard_clipped_steps(info: list[dict[str, Any]]) -> int:
    """Steps whose requested step the loop's guard had to clip to the joint limits."""
    return int(sum(bool(i.get("guard_clipped")) for i in info))


def judge_servo(world: Any, log: list[Any], status: str, info: list[dict[str, Any]],
                q_goal: np.ndarray, *, constrained: bool, noise_px: float,
                final_tol_px: float = 1.0) -> dict[str, Any]:
    """Ground-truth metrics of a closed-loop run and its ``success``.

    ``success`` needs the controller's own claim (its status is ``converged``) and the ground
    truth to agree: final true RMS image error below ``final_tol_px``, no occluded step, no
    point outside the image, no commanded step outside the joint limits, and for a
    ``constrained`` controller (one that promises margins: the QP step) no step with a true
    margin below :data:`ZETA_PX` less three tracker-noise deviations.

    Parameters
    ----------
    world : World
        The simulated world (ground truth).
    log : list of StepRecord
        The run's step log.
    status : str
        The controller's terminal status.
    info : list of dict
        The loop's per-step info (for the guard's clips).
    q_goal : array (N,)
        The true goal configuration.
    constrained : bool
        Whether the controller promised margins.
    noise_px : float
        Tracker noise (px, standard deviation).
    final_tol_px : float
        Bar on the final true RMS image error.
    """
    m = judge(world, log, world.true_features(q_goal), q_goal)
    m.update(margin_metrics(log, noise_px))
    m["guard_clipped_steps"] = guard_clipped_steps(info)
    contacts = m["occluded_steps"] == 0 and m["fov_exit_steps"] == 0 and (
        m["joint_limit_violations"] == 0)
    margins = m["margin_violation_steps"] == 0 or not constrained
    m["success"] = bool(status in CONVERGED and m["final_image_error_px"] < final_tol_px
                        and contacts and margins)
    return m


def claim_problems(metrics: Any, where: str = "metrics") -> list[str]:
    """Every place in a metrics tree where ``success`` is not an honest claim.

    A ``success`` must be a bool; where the same table has a ``status``, a true ``success``
    needs a status that claims it (:data:`CLAIMS`). Returns one message per problem (empty: none).
    """
    out: list[str] = []
    if isinstance(metrics, dict):
        if "success" in metrics:
            ok = metrics["success"]
            if not isinstance(ok, bool):
                out.append(f"{where}.success is {ok!r}, not a bool")
            elif ok and "status" in metrics and metrics["status"] not in CLAIMS:
                out.append(f"{where}.success is true with status {metrics['status']!r}")
        for k, v in metrics.items():
            out += claim_problems(v, f"{where}.{k}")
    elif isinstance(metrics, list):
        for i, v in enumerate(metrics):
            out += claim_problems(v, f"{where}[{i}]")
    return out
