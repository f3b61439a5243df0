"""The trifocal runner (``kind = "trifocal"``): three-view uncalibrated servoing, T1-T5.

Sim side. A 6-DOF PUMA 560 with the camera at the end effector looks at a target of points
in general position (3-D, with depth relief). The goal is a displacement of the camera from
its start pose (docs/method.md section 7); its joint configuration is found here by inverse
kinematics, its image recorded (teach by showing), and only that image and the start image
are given to the controller. Three controllers run from the same start, goal image and
exploration:

- ``trifocal``: :class:`uvsopt.trifocal.servo.TrifocalServo` (pixels and joints only);
- ``baselines.ibvs``: classical image-based servoing with the analytic interaction matrix of
  docs/method.md section 1, the true depths, the intrinsics and the robot's kinematic Jacobian in
  the camera frame (the calibrated best case);
- ``baselines.uvs_points``: uncalibrated servoing on the point features (robust memory
  Jacobian, :class:`uvsopt.control.loop.MemorySource`, pseudo-inverse law) from the same
  exploration.

Scenario keys (besides robot, camera, target, tracker): ``database.samples`` / ``radius`` /
``repeat_tol`` (the exploration around the start and the memories' repeat tolerance);
``controller.gain`` / ``max_step`` / ``max_steps`` / ``k`` / ``estimator`` / ``tol_px`` /
``settle_steps``; ``task.goal_frames`` (readings averaged into the start and goal images); and
the runner's own ``[experiment]`` table:

- ``goal_rotation_zyx_deg`` = [z, y, x]: the goal camera's rotation relative to the start
  camera as intrinsic Z-Y-X Euler angles, i.e. ``R = Rz(z) Ry(y) Rx(x)`` in the start camera's
  axes (z the optical axis). The source lists T3's rotation as [-35.2, -14.5, -12.8] without an
  order; read as x-y-z, 35 degrees about an image axis would take the target out of view, so
  the first angle is taken about the optical axis;
- ``goal_translation_cm`` = [x, y, z]: the goal camera centre in the start camera's axes;
- ``beta``, ``fine_gain``, ``dither``, ``switch_px``, ``k_max``, ``neighbour_radius``,
  ``tol_px``, ``average_steps`` / ``average_tol_px`` (the averaged stopping rule),
  ``stall_steps`` (0: no probes), ``probe_samples``, ``probe_radius``: the trifocal
  servo's settings (:class:`~uvsopt.trifocal.servo.TrifocalSettings`);
- ``ibvs_gain``: the IBVS gain (default ``controller.gain``);
- ``noise_free``: also run the trifocal servo with noise-free tracking (``noise_free.*``);
- ``six_point``: also run the trifocal servo on the first six points only
  (``baselines.trifocal_six_point``);
- ``success_position_mm``, ``success_rotation_deg``: the bars of ``success`` (default: 5 mm and
  0.5 degrees with tracker noise, 1 mm and 0.1 degrees without).

Metrics per controller: ``success`` (the controller's status ``converged``, the final camera
pose within the bars and no target point out of the image on the way; see :func:`judge_run`),
``status``, ``within_bars``, ``within_bars_at_budget`` (step budget spent, pose within the
bars: not a success), ``fov_exit_steps``, ``margin_violation_steps``,
``steps``, ``final_position_error_m``, ``final_rotation_error_deg``, ``final_image_error_px``,
``min_camera_target_distance_m``, ``max_camera_target_distance_m``, ``retreat_m`` (how far the
camera got beyond the farther of its start and goal distances to the target's centroid),
``camera_path_length_m``, ``min_fov_margin_px``.
"""

from __future__ import annotations

import copy
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.control.law import image_error_rms
from uvsopt.control.loop import LoopSettings, MemorySource, pinv_law, run_servo
from uvsopt.errors import ScenarioError
from uvsopt.memory import VisualMotorDatabase
from uvsopt.runners.judge import CONVERGED, margin_metrics, save_trajectory
from uvsopt.sim.ibvs import interaction_matrix, normalised_points
from uvsopt.sim.poses import (
    camera_jacobian,
    goal_pose,
    inverse_kinematics,
    log_rotation,
)
from uvsopt.sim.setup import build_world
from uvsopt.sim.textured_views import front_hits, render_view, scene_quads, visible_point
from uvsopt.sim.world import SimulatedSystem, World
from uvsopt.trifocal.features import nonzero_mask
from uvsopt.trifocal.servo import (
    TensorTask,
    TrifocalResult,
    TrifocalServo,
    TrifocalSettings,
    explore_start,
    tensor_task,
)
from uvsopt.vision.orb import orb_triplets

log = logging.getLogger(__name__)

Array = np.ndarray

#: The runner's own keys of the [experiment] table, with their defaults (None: see docstring).
EXPERIMENT_KEYS: dict[str, Any] = {
    "goal_rotation_zyx_deg": [0.0, 0.0, 0.0],
    "goal_translation_cm": [0.0, 0.0, 0.0],
    "beta": 0.5,
    "fine_gain": 0.1,
    "dither": 0.3,
    "switch_px": 10.0,
    "k_max": 200,
    "neighbour_radius": 0.06,
    "tol_px": 1e-3,
    "average_steps": 30,
    "average_tol_px": 0.1,
    "stall_steps": 40,
    "probe_samples": 30,
    "probe_radius": 0.03,
    "ibvs_gain": None,
    "noise_free": False,
    "six_point": False,
    "success_position_mm": None,
    "success_rotation_deg": None,
    "mask_tol": 1e-6,
    "min_fov_margin_px": 10.0,
    "orb": False,
    "orb_features": 3000,
    "orb_ratio": 0.8,
    "ransac_threshold_px": 1.5,
    "texture_px": 512,
    "orb_servo": False,
    "orb_max_points": 80,
    "orb_border_px": 0.0,
    "orb_inlier_px": 2.0,
    "orb_fundamental_px": 1.0,
    "orb_min_inliers": 10,
    "orb_renderer": "auto",
    "orb_sheet_frames": 4,
}


# --------------------------------------------------------------------------- settings


def experiment_settings(cfg: dict[str, Any]) -> dict[str, Any]:
    """The [experiment] table checked against :data:`EXPERIMENT_KEYS`."""
    given = dict(cfg.get("experiment") or {})
    unknown = sorted(set(given) - set(EXPERIMENT_KEYS))
    if unknown:
        raise ScenarioError(
            f"unknown experiment key(s) {unknown} for kind 'trifocal'; valid: "
            f"{', '.join(sorted(EXPERIMENT_KEYS))}"
        )
    out = dict(EXPERIMENT_KEYS)
    for key, value in given.items():
        default = EXPERIMENT_KEYS[key]
        name = f"experiment.{key}"
        if isinstance(default, list):
            if not (isinstance(value, list) and len(value) == 3 and all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
                raise ScenarioError(f"{name} must be an array of 3 numbers, got {value!r}")
            value = [float(v) for v in value]
        elif isinstance(default, str):
            if value not in ("auto", "mujoco", "opencv"):
                raise ScenarioError(f"{name} must be 'auto', 'mujoco' or 'opencv', got {value!r}")
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ScenarioError(f"{name} must be a boolean, got {value!r}")
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ScenarioError(f"{name} must be a non-negative integer, got {value!r}")
        elif isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
            raise ScenarioError(f"{name} must be a non-negative number, got {value!r}")
        else:
            value = float(value)
        out[key] = value
    return out


def _servo_settings(cfg: dict[str, Any], exp: dict[str, Any]) -> TrifocalSettings:
    ctl = cfg["controller"]
    try:
        return TrifocalSettings(
            beta=exp["beta"], gain=ctl["gain"], fine_gain=exp["fine_gain"],
            max_step=ctl["max_step"], k=ctl["k"], k_max=exp["k_max"],
            radius=exp["neighbour_radius"], estimator=ctl["estimator"], dither=exp["dither"],
            switch_px=exp["switch_px"], tol_px=exp["tol_px"],
            settle_steps=ctl["settle_steps"], max_steps=ctl["max_steps"],
            average_steps=exp["average_steps"], average_tol_px=exp["average_tol_px"],
            stall_steps=exp["stall_steps"], probe_samples=exp["probe_samples"],
            probe_radius=exp["probe_radius"],
        )
    except ValueError as e:  # the settings' own checks, reported as a scenario error
        raise ScenarioError(f"trifocal settings: {e}") from e


def success_bars(cfg: dict[str, Any], exp: dict[str, Any]) -> tuple[float, float]:
    noisy = cfg["tracker"]["noise_px"] > 0
    pos = exp["success_position_mm"] if exp["success_position_mm"] is not None else (
        5.0 if noisy else 1.0)
    rot = exp["success_rotation_deg"] if exp["success_rotation_deg"] is not None else (
        0.5 if noisy else 0.1)
    return 1e-3 * float(pos), float(rot)


# --------------------------------------------------------------------------- the goal (sim side)












# --------------------------------------------------------------------------- judging


def _distance_to_target(world: World, poses: Array) -> Array:
    c = world.scene.target.mean(axis=0)
    return np.linalg.norm(poses[:, :3, 3] - c, axis=1)


def judge_run(
    world: World, records: list[Any], q_goal: Array, s_goal_true: Array,
    bars: tuple[float, float], status: str, noise_px: float,
) -> dict[str, Any]:
    """Ground-truth metrics of a run from the simulated system's step log.

    ``success`` needs the controller's own claim (status ``converged``), the final pose within
    ``bars`` (position m, rotation degrees) and every target point inside the image at every
    step (none lost on the way). A run that used up its step budget with the pose within the
    bars is counted apart (``within_bars_at_budget``), never as a success. The controllers
    here keep no image margin, so ``margin_violation_steps`` is reported, not required.
    """
    poses = np.array([r.camera_pose for r in records])
    T_goal = world.camera_pose(q_goal)
    last = poses[-1]
    pos = float(np.linalg.norm(last[:3, 3] - T_goal[:3, 3]))
    rot = float(np.degrees(np.linalg.norm(log_rotation(last[:3, :3].T @ T_goal[:3, :3]))))
    d = _distance_to_target(world, poses)
    d_goal = float(_distance_to_target(world, T_goal[None])[0])
    fov = np.array([np.min(r.fov_margin_px) for r in records])
    finite = np.isfinite(fov)
    within = bool(pos <= bars[0] and rot <= bars[1])
    fov_exits = int(np.count_nonzero(fov[1:] < 0))
    return {
        "success": bool(status in CONVERGED and within and fov_exits == 0),
        "status": status,
        "within_bars": within,
        "within_bars_at_budget": bool(status == "max_steps" and within),
        "steps": len(records) - 1,
        "final_position_error_m": pos,
        "final_rotation_error_deg": rot,
        "final_image_error_px": image_error_rms(records[-1].s_true, s_goal_true),
        "min_camera_target_distance_m": float(np.min(d)),
        "max_camera_target_distance_m": float(np.max(d)),
        "retreat_m": float(max(0.0, np.max(d) - max(d[0], d_goal))),
        "camera_path_length_m": float(np.sum(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0),
                                                            axis=1))),
        "min_fov_margin_px": float(np.min(fov[finite])) if finite.any() else None,
        "fov_exit_steps": fov_exits,
        **margin_metrics(records, noise_px),
    }


# --------------------------------------------------------------------------- the controllers


class _Subset:
    """A camera that reports only some image points (the six-point variant)."""

    def __init__(self, camera: Any, points: int) -> None:
        self.camera = camera
        self.n = 2 * points

    def read_features(self) -> Array:
        return np.asarray(self.camera.read_features())[: self.n]


@dataclass
class TrifocalSetup:
    """What every controller of one run shares: world, start, goal and exploration."""

    world: World
    q0: Array
    q_goal: Array
    s_start: Array
    s_goal: Array
    explored_q: Array
    explored_s: Array


def _prepare(cfg: dict[str, Any], world: World, q0: Array, q_goal: Array,
             seed: int) -> TrifocalSetup:
    rng = np.random.default_rng([seed, 7])
    frames = cfg["task"]["goal_frames"]
    # The robot rests at the start and was shown the goal for a few frames each; the
    # controller gets the mean images.
    s_goal = np.nanmean([world.read(q_goal, rng, outliers=False).s for _ in range(frames)], 0)
    s_start = np.nanmean([world.read(q0, rng, outliers=False).s for _ in range(frames)], 0)
    d = cfg["database"]
    if d["samples"] < 2:
        raise ScenarioError("database.samples must be >= 2 (the exploration around the start)")
    explorer = SimulatedSystem(world, q0, rng=np.random.default_rng([seed, 2]),
                               joint_noise=cfg["robot"]["joint_noise"])
    exp = explore_start(explorer, explorer, d["samples"], d["radius"],
                        max_step=cfg["controller"]["max_step"],
                        rng=np.random.default_rng([seed, 3]))
    return TrifocalSetup(world, q0, q_goal, s_start, s_goal, exp.q, exp.s)


def _task(setup: TrifocalSetup, exp: dict[str, Any], points: int | None) -> tuple[TensorTask, int]:
    n = 2 * points if points else len(setup.s_start)
    task = tensor_task(setup.s_start[:n], setup.s_goal[:n], explored=setup.explored_s[:, :n])
    tensors = np.array([task.tensor(s) for s in setup.explored_s[:, :n]])
    tensors = tensors[np.isfinite(tensors).all(axis=1)]
    mask = nonzero_mask(tensors, exp["mask_tol"]) if len(tensors) else np.ones(27, bool)
    if not mask.all():
        try:
            task = task.with_mask(mask)
        except ValueError:
            log.info("nonzero_mask kept %d elements, too few for the camera; all kept",
                     int(mask.sum()))
    return task, int(task.mask.sum())


def run_trifocal(
    cfg: dict[str, Any], setup: TrifocalSetup, exp: dict[str, Any], seed: int,
    points: int | None = None,
) -> tuple[TrifocalResult, list[Any], TensorTask]:
    """The trifocal servo from the shared setup; returns its result, step log and task."""
    task, _ = _task(setup, exp, points)
    n = 2 * points if points else len(setup.s_start)
    memory = TrifocalServo.memory_from_readings(
        task, setup.explored_q, setup.explored_s[:, :n], repeat_tol=cfg["database"]["repeat_tol"]
    )
    system = SimulatedSystem(setup.world, setup.q0, rng=np.random.default_rng([seed, 1]),
                             joint_noise=cfg["robot"]["joint_noise"])
    camera: Any = _Subset(system, points) if points else system
    servo = TrifocalServo(task, memory, _servo_settings(cfg, exp),
                          q_limits=(setup.world.robot.lower, setup.world.robot.upper),
                          rng=np.random.default_rng([seed, 4]))
    result = servo.run(system, camera)
    return result, system.log, task


def run_ibvs(cfg: dict[str, Any], setup: TrifocalSetup, exp: dict[str, Any],
             seed: int) -> tuple[str, list[Any]]:
    """Classical IBVS (docs/method.md section 1) with true depths, intrinsics and kinematics."""
    world, ctl = setup.world, cfg["controller"]
    gain = exp["ibvs_gain"] if exp["ibvs_gain"] is not None else ctl["gain"]
    cam = world.camera
    system = SimulatedSystem(world, setup.q0, rng=np.random.default_rng([seed, 1]),
                             joint_noise=cfg["robot"]["joint_noise"])
    x_goal = normalised_points(setup.s_goal, cam)
    status, settled = "max_steps", 0
    for _ in range(ctl["max_steps"]):
        s = system.read_features()
        if not np.isfinite(s).all():
            status = "lost_features"
            break
        if image_error_rms(s, setup.s_goal) < ctl["tol_px"]:
            settled += 1
            if settled >= ctl["settle_steps"]:
                status = "converged"
                break
        else:
            settled = 0
        T = world.camera_pose(system.q)
        Z = ((world.scene.target - T[:3, 3]) @ T[:3, :3])[:, 2]
        x = normalised_points(s, cam)
        L = interaction_matrix(x, Z)
        v = -gain * np.linalg.lstsq(L, (x - x_goal).ravel(), rcond=None)[0]
        Jc = camera_jacobian(world, system.q)
        dq = Jc.T @ np.linalg.solve(Jc @ Jc.T + 1e-6 * np.eye(6), v)
        peak = float(np.max(np.abs(dq)))
        if peak > ctl["max_step"]:
            dq *= ctl["max_step"] / peak
        system.command(dq)
    return status, system.log






def run_uvs_points(cfg: dict[str, Any], setup: TrifocalSetup, seed: int,
                   dither: float = 0.0) -> tuple[str, list[Any], int]:
    """Uncalibrated point-feature servoing on a robust memory of the same exploration, with
    the same dither as the trifocal servo; returns the status, the step log and the number of
    steps in which the memory replaced a point it labelled an outlier."""
    world, ctl = setup.world, cfg["controller"]
    db = VisualMotorDatabase(world.n_joints, world.n_features,
                             repeat_tol=cfg["database"]["repeat_tol"])
    ok = np.isfinite(setup.explored_s).all(axis=1)
    db.extend(setup.explored_q[ok], setup.explored_s[ok])
    system = SimulatedSystem(world, setup.q0, rng=np.random.default_rng([seed, 1]),
                             joint_noise=cfg["robot"]["joint_noise"])
    source = MemorySource(db, k=ctl["k"], estimator=ctl["estimator"], grow=True)
    # No stall rule: every controller runs the same step budget.
    settings = LoopSettings(max_steps=ctl["max_steps"], tol_px=ctl["tol_px"],
                            settle_steps=ctl["settle_steps"], stall_steps=0)
    law = pinv_law(ctl["gain"], ctl["max_step"])
    rng = np.random.default_rng([seed, 4])

    def dithered(q: Array, s: Array, s_goal: Array, est: Any) -> tuple[Array, dict]:
        # The trifocal servo's excitation, so that both memories grow alike along the path.
        dq, info = law(q, s, s_goal, est)
        u = rng.normal(size=len(dq))
        return dq + dither * float(np.linalg.norm(dq)) * u / np.linalg.norm(u), info

    result = run_servo(system, system, setup.s_goal, source, dithered if dither else law,
                       settings)
    return result.status, system.log, int(result.replaced.any(axis=1).sum())


# --------------------------------------------------------------------------- the run


def _world_and_goal(cfg: dict[str, Any], exp: dict[str, Any]) -> tuple[World, Array, Array]:
    world, q0 = build_world(cfg)
    if world.n_joints != 6:
        log.info("trifocal runner on a %d-joint arm (the source used the 6-DOF PUMA 560)",
                 world.n_joints)
    T_goal = goal_pose(world.camera_pose(q0), exp["goal_rotation_zyx_deg"],
                       exp["goal_translation_cm"])
    q_goal, err = inverse_kinematics(world, T_goal, q0)
    if err > 1e-8 or not world.robot.within_limits(q_goal):
        raise ScenarioError(
            f"the goal camera pose (experiment.goal_rotation_zyx_deg "
            f"{exp['goal_rotation_zyx_deg']}, goal_translation_cm {exp['goal_translation_cm']}) "
            f"is not reachable from robot.start within the joint limits (pose error {err:.2g})"
        )
    margin = exp["min_fov_margin_px"]
    for name, q in (("start", q0), ("goal", q_goal)):
        gt = world.ground_truth(q)
        if not (gt.in_front.all() and np.min(gt.fov_margin_px) >= margin):
            raise ScenarioError(
                f"the {name} image must show every target point {margin:g} px inside the "
                f"image; the closest is at {float(np.min(gt.fov_margin_px)):.1f} px (move the "
                f"target or change the goal)"
            )
    return world, q0, q_goal


def _noise_free(cfg: dict[str, Any]) -> dict[str, Any]:
    quiet = copy.deepcopy(cfg)
    quiet["tracker"]["noise_px"] = 0.0
    return quiet


def run(cfg: dict[str, Any], *, seed: int, out_dir: Path, view: bool = False,
        progress: bool = False, figures: bool = True,
        baselines: bool = True) -> dict[str, Any]:
    """Run one trifocal scenario: the trifocal servo, its baselines, figures and files.

    Parameters
    ----------
    cfg : dict
        A validated scenario (``uvsopt.scenario.load_scenario``).
    seed : int
        Seeds the images, the exploration, the tracker and the dither.
    out_dir : Path
        Where ``trajectory.npz``, ``trifocal.png``/``.svg``, ``retreat.png``/``.svg`` and
        ``scene.html`` go (figures and scene only with ``figures``).
    view, progress : bool
        Unused (no live viewer; the runs are short).
    figures : bool
        Write the figures and the recorded scene.
    baselines : bool
        Run IBVS and point-feature UVS too.

    Returns
    -------
    dict
        The metrics (see the module docstring).
    """
    t0 = time.perf_counter()
    exp = experiment_settings(cfg)
    if exp["orb_servo"]:
        raise ScenarioError(
            "experiment.orb_servo runs through uvsopt.runners.trifocal_kind.run (what `uvsopt "
            "run` calls for kind 'trifocal'), not uvsopt.runners.trifocal.run"
        )
    if exp["orb"]:
        return run_orb(cfg, exp, seed=seed, out_dir=out_dir, figures=figures)
    bars = success_bars(cfg, exp)
    world, q0, q_goal = _world_and_goal(cfg, exp)
    setup = _prepare(cfg, world, q0, q_goal, seed)
    s_goal_true = world.true_features(q_goal)
    noise = float(cfg["tracker"]["noise_px"])
    result, records, task = run_trifocal(cfg, setup, exp, seed)
    metrics: dict[str, Any] = {
        "controller": "trifocal",
        **judge_run(world, records, q_goal, s_goal_true, bars, result.status, noise),
        "beta": exp["beta"],
        "n_points": world.scene.n_points,
        "n_tensor_features": int(task.mask.sum()),
        "n_features": task.n_features,
        "structure": task.structure,
        "memory_samples_start": len(setup.explored_q),
        "memory_samples_end": result.memory_size,
        "probes": result.probes,
        "final_image_metric_error_px": float(result.error_px[-1]),
        "median_step_time_ms": float(np.median(result.step_time) * 1e3),
        "median_step_cpu_time_ms": float(np.median(result.step_cpu_time) * 1e3),
        "bars": {"position_m": bars[0], "rotation_deg": bars[1]},
    }
    if exp["noise_free"] and cfg["tracker"]["noise_px"] > 0:
        quiet = _noise_free(cfg)
        world_q, _, _ = _world_and_goal(quiet, exp)
        setup_q = _prepare(quiet, world_q, q0, q_goal, seed)
        res_q, rec_q, _ = run_trifocal(quiet, setup_q, exp, seed)
        metrics["noise_free"] = judge_run(world_q, rec_q, q_goal, s_goal_true,
                                          success_bars(quiet, exp), res_q.status, 0.0)
    runs: dict[str, list[Any]] = {"trifocal": records}
    if baselines:
        base: dict[str, Any] = {}
        status, rec = run_ibvs(cfg, setup, exp, seed)
        base["ibvs"] = judge_run(world, rec, q_goal, s_goal_true, bars, status, noise)
        runs["IBVS (true depth)"] = rec
        status, rec, replaced = run_uvs_points(cfg, setup, seed, exp["dither"])
        base["uvs_points"] = {**judge_run(world, rec, q_goal, s_goal_true, bars, status, noise),
                              "replaced_steps": replaced}
        runs["UVS points"] = rec
        if exp["six_point"]:
            if world.scene.n_points < 6:
                raise ScenarioError("experiment.six_point needs a target of at least 6 points")
            res6, rec6, task6 = run_trifocal(cfg, setup, exp, seed, points=6)
            base["trifocal_six_point"] = {
                **judge_run(world, rec6, q_goal, s_goal_true, bars, res6.status, noise),
                "structure": task6.structure,
            }
            runs["trifocal, 6 points"] = rec6
        metrics["baselines"] = base
    save_trajectory(out_dir / "trajectory.npz", world, records, s_goal=setup.s_goal,
                    q_goal=q_goal, tau=result.tau, tensor_error=result.error,
                    image_metric_error_px=result.error_px)
    if figures:
        _figures(cfg, out_dir, world, setup, result, runs, seed)
    metrics["runner_time_s"] = time.perf_counter() - t0
    return metrics


def _figures(cfg: dict[str, Any], out_dir: Path, world: World, setup: TrifocalSetup,
             result: TrifocalResult, runs: dict[str, list[Any]], seed: int) -> None:
    from uvsopt.viz.trifocal_plots import retreat_figure, trifocal_figure

    records = runs["trifocal"]
    T_goal = world.camera_pose(setup.q_goal)
    trifocal_figure(
        out_dir / "trifocal",
        {name: np.array([r.camera_pose[:3, 3] for r in rec]) for name, rec in runs.items()},
        world.camera_pose(setup.q0), T_goal, world.scene.target,
        np.array([r.s_true for r in records]), world.true_features(setup.q_goal),
        world.camera.image_size, result.normalized_error, np.array([r.q for r in records]),
        title=(f"{cfg['name']}: trifocal servo (beta {experiment_settings(cfg)['beta']:g}), "
               f"seed {seed}"),
    )
    d = {name: _distance_to_target(world, np.array([r.camera_pose for r in rec]))
         for name, rec in runs.items()}
    retreat_figure(
        out_dir / "retreat", d,
        float(_distance_to_target(world, world.camera_pose(setup.q0)[None])[0]),
        float(_distance_to_target(world, T_goal[None])[0]),
        title=f"{cfg['name']}: camera distance to the target",
    )
    try:
        from uvsopt.viz.replay import record_scene
    except ImportError:  # the viewer is optional
        return
    record_scene(out_dir / "scene.html", world, records, s_goal=setup.s_goal,
                 q_goal=setup.q_goal)


# --------------------------------------------------------------------------- ORB (trifocal_orb)












def run_orb(cfg: dict[str, Any], exp: dict[str, Any], *, seed: int, out_dir: Path,
            figures: bool = True) -> dict[str, Any]:
    """Static three-view estimation from ORB matches on rendered textured images.

    The start, an intermediate (halfway in joint space) and the goal camera see textured
    quads; ORB triplets chained through the intermediate view go to the RANSAC estimate
    (:func:`uvsopt.trifocal.estimate_tensor_full`). Judged by ground truth: which triplets
    are true correspondences, and how well the estimate transfers true correspondences of
    points on the quads (views 1, 2 -> 3), beside the plain (non-RANSAC) estimate.
    """
    from uvsopt.sim.render import make_texture
    from uvsopt.trifocal.tensor import estimate_tensor_full, tensor_from_cameras, transfer_point

    t0 = time.perf_counter()
    world, q0, q_goal = _world_and_goal(cfg, exp)
    quads = scene_quads(world)
    q_mid = 0.5 * (q0 + q_goal)
    poses = [world.camera_pose(q) for q in (q0, q_mid, q_goal)]
    size = int(exp["texture_px"])
    textures = [make_texture((size, size), rng=np.random.default_rng([seed, 20 + i]))
                for i in range(len(quads))]
    images = [render_view(world, T, quads, textures) for T in poses]
    trip = orb_triplets(images, int(exp["orb_features"]), float(exp["orb_ratio"]))
    x1, x2, x3 = trip["x1"], trip["x2"], trip["x3"]
    # Ground truth of each triplet: the start pixel's surface point seen in views 2 and 3.
    rays = np.column_stack([x1, np.ones(len(x1))]) @ np.linalg.inv(world.camera.K).T
    X = front_hits(poses[0][:3, 3], rays @ poses[0][:3, :3].T, quads)
    true2 = visible_point(world, poses[1], X, quads)
    true3 = visible_point(world, poses[2], X, quads)
    with np.errstate(invalid="ignore"):
        err = np.maximum(np.linalg.norm(true2 - x2, axis=1), np.linalg.norm(true3 - x3, axis=1))
    correct = np.nan_to_num(err, nan=np.inf) < 3.0
    fit = estimate_tensor_full(x1, x2, x3, ransac=True, threshold=exp["ransac_threshold_px"],
                               rng=np.random.default_rng([seed, 5]))
    plain = estimate_tensor_full(x1, x2, x3)
    # Ground-truth correspondences for judging the transfer: random points on the quads.
    rng = np.random.default_rng([seed, 6])
    samples = []
    for Q in quads:
        a, b = rng.uniform(0.05, 0.95, (2, 400))
        samples.append(Q[0] + np.outer(a, Q[1] - Q[0]) + np.outer(b, Q[3] - Q[0]))
    Y = np.vstack(samples)
    gt = [visible_point(world, T, Y, quads) for T in poses]
    both = np.isfinite(np.hstack(gt)).all(axis=1)
    gt = [g[both] for g in gt]
    K = world.camera.K
    cams = [K @ np.column_stack([T[:3, :3].T, -T[:3, :3].T @ T[:3, 3]]) for T in poses]

    def transfer_errors(T: Array) -> Array:
        if not np.isfinite(T).all():
            return np.full(len(gt[0]), np.nan)
        return np.linalg.norm(transfer_point(T, gt[0], gt[1]) - gt[2], axis=1)

    e_fit = transfer_errors(fit.T)
    e_plain = transfer_errors(plain.T)
    e_true = transfer_errors(tensor_from_cameras(*cams))
    inl = fit.inliers
    median = float(np.nanmedian(e_fit)) if np.isfinite(e_fit).any() else float("nan")
    metrics: dict[str, Any] = {
        "controller": "orb_static",
        "success": bool(fit.ok and median < 1.0),
        "status": fit.status,
        "keypoints": trip["keypoints"],
        "matches_12": trip["matches_12"],
        "matches_23": trip["matches_23"],
        "triplets": int(len(x1)),
        "true_triplet_fraction": float(correct.mean()) if len(x1) else None,
        "ransac_inliers": fit.n_inliers,
        "ransac_inlier_precision": float(correct[inl].mean()) if inl.any() else None,
        "ransac_inlier_recall": float(inl[correct].mean()) if correct.any() else None,
        "ransac_trials": fit.n_trials,
        "ransac_residual_px": fit.residual,
        "ransac_time_ms": 1e3 * fit.solve_time,
        "transfer_points": int(len(gt[0])),
        "transfer_error_median_px": median,
        "transfer_error_p95_px": float(np.nanpercentile(e_fit, 95)) if np.isfinite(
            e_fit).any() else None,
        "plain_status": plain.status,
        "plain_transfer_error_median_px": float(np.nanmedian(e_plain)) if np.isfinite(
            e_plain).any() else None,
        "true_tensor_transfer_error_median_px": float(np.nanmedian(e_true)),
    }
    np.savez_compressed(out_dir / "orb_triplets.npz", x1=x1, x2=x2, x3=x3, inliers=inl,
                        correct=correct, T=fit.T, T_plain=plain.T,
                        transfer_error=e_fit)
    if figures:
        from uvsopt.viz.trifocal_plots import orb_figure

        orb_figure(out_dir / "orb", images, (x1, x2, x3), inl, correct, e_fit, e_plain,
                   title=f"{cfg['name']}: ORB triplets and RANSAC trifocal tensor, seed {seed}")
    metrics["runner_time_s"] = time.perf_counter() - t0
    return metrics
