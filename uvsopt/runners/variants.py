"""Controller variants of a scenario: the memory, the Jacobian source and the law of each, and
one run of it on the simulated system, as every closed-loop runner builds them.

A variant is ``"<estimator>+<law>"`` ("gm+qp", "ls+qp", "gm+pinv", "broyden+pinv"): each runs
on the same world, start, goal image, initial memory and noise seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from uvsopt.control.loop import (
    BroydenSource,
    LoopResult,
    LoopSettings,
    MemorySource,
    orthogonal_motions,
    pinv_law,
    qp_law,
    run_servo,
)
from uvsopt.control.qp import QPServo, QPSettings
from uvsopt.errors import ScenarioError
from uvsopt.estimation.jacobian import MODELS
from uvsopt.estimation.mestimators import ESTIMATORS
from uvsopt.estimation.refit import CURVATURE
from uvsopt.runners.judge import judge_servo
from uvsopt.runners.timing import loop_timing, timed_system, timing_metrics, watchdog_settings
from uvsopt.sim.explore import explore
from uvsopt.sim.tracker import inject_outliers
from uvsopt.sim.world import SimulatedSystem, World

LAWS = ("pinv", "qp")


@dataclass
class VariantRun:
    name: str
    result: LoopResult
    log: list[Any]
    metrics: dict[str, Any]


def parse_variant(text: str) -> tuple[str, str]:
    """'gm+qp' -> ('gm', 'qp'); the Jacobian part is an estimator name or 'broyden'."""
    parts = text.split("+")
    if len(parts) != 2 or parts[1] not in LAWS or (
        parts[0] != "broyden" and parts[0] not in ESTIMATORS
    ):
        raise ScenarioError(
            f"controller.variants entries must be '<jacobian>+<law>' with jacobian in "
            f"{['broyden', *sorted(ESTIMATORS)]} and law in {list(LAWS)}, got {text!r}"
        )
    return parts[0], parts[1]


def build_memory(cfg: dict[str, Any], world: World, q0: np.ndarray,
                 rng: np.random.Generator, progress: bool) -> tuple[Any, list[Any], dict]:
    """Explore and fill the target and obstacle memories (with the scenario's outliers)."""
    d = cfg["database"]
    if d["samples"] <= 0:
        raise ScenarioError("database.samples must be > 0 for a memory-based controller")
    center = np.asarray(d["center"], float) if d["center"] else q0
    if center.shape != q0.shape:
        raise ScenarioError(f"database.center must have {len(q0)} values, got {len(center)}")
    radius: Any = d["radius"]
    if any(r > 0 for r in d["joint_radius"]):
        if len(d["joint_radius"]) != len(q0):
            raise ScenarioError(f"database.joint_radius must have {len(q0)} values, got "
                                f"{len(d['joint_radius'])}")
        radius = np.asarray(d["joint_radius"], float)
    exp = explore(world, center, radius, d["samples"], rate_hz=d["rate_hz"],
                  speed=d["speed"], joint_noise=cfg["robot"]["joint_noise"], rng=rng,
                  progress=progress)
    info = {"database_samples": len(exp.q)}
    S = exp.s
    if d["outlier_fraction"] > 0:
        per_type = d["outlier_fraction"] / len(d["outlier_types"])
        for kind in d["outlier_types"]:
            S, _ = inject_outliers(S, kind, per_type, rng)
        info["database_outlier_fraction"] = d["outlier_fraction"]
    from uvsopt.memory import VisualMotorDatabase

    target = VisualMotorDatabase(world.n_joints, world.n_features, repeat_tol=d["repeat_tol"])
    target.extend(exp.q, S)
    obstacles = []
    for so in exp.s_obstacles:
        db = VisualMotorDatabase(world.n_joints, so.shape[1], repeat_tol=d["repeat_tol"])
        db.extend(exp.q, so)
        obstacles.append(db)
    return target, obstacles, info


def qp_settings(ctl: dict[str, Any]) -> QPSettings:
    """The QP step's settings from a scenario's ``[controller]`` table."""
    return QPSettings(
        lam=ctl["gain"], mu=ctl["mu"], dq_max=ctl["max_step"], joint_margin=ctl["joint_margin"],
        zeta_fov=ctl["zeta_fov"], zeta_vov=ctl["zeta_vov"], influence_fov=ctl["influence_fov"],
        influence_vov=ctl["influence_vov"], xi=ctl["xi"], slack_weight=ctl["slack_weight"],
        prediction_tol_px=ctl["prediction_tol_px"],
        solver=ctl["solver"],
    )


def controller_for(
    cfg: dict[str, Any], world: World, system: Any, variant: str,
    memory: tuple[Any, list[Any]] | None,
) -> tuple[Any, Any, LoopSettings, int]:
    """The Jacobian source, step law and loop settings of one variant, and the log rows to skip.

    A Broyden variant first makes its orthogonal exploratory motions on ``system`` (clean
    readings); those ``1 + 2N`` logged steps are not part of the servo run.
    """
    ctl = cfg["controller"]
    jac, law_name = parse_variant(variant)
    settings = LoopSettings(max_steps=ctl["max_steps"], tol_px=ctl["tol_px"],
                            settle_steps=ctl["settle_steps"])
    n_skip = 0
    if jac == "broyden":
        J0 = orthogonal_motions(system, system, ctl["delta"])
        n_skip = 1 + 2 * world.n_joints
        source: Any = BroydenSource(J0, ctl["alpha"], ctl["min_step"])
    else:
        if memory is None:
            raise ScenarioError("a memory-based variant needs database.samples > 0")
        target_db, obstacle_dbs = memory
        if ctl["model"] not in MODELS:
            raise ScenarioError(f"controller.model must be one of {list(MODELS)}, got "
                                f"{ctl['model']!r}")
        if ctl["curvature"] not in CURVATURE:
            raise ScenarioError(f"controller.curvature must be one of {list(CURVATURE)}, got "
                                f"{ctl['curvature']!r}")
        source = MemorySource(target_db.copy(), [db.copy() for db in obstacle_dbs], k=ctl["k"],
                              estimator=jac, grow=ctl["grow"], model=ctl["model"],
                              curvature=ctl["curvature"],
                              continuity_px=ctl["continuity_px"] or None,
                              extrapolation_sd=ctl["extrapolation_sd"] or None)
    if law_name == "qp":
        servo = QPServo(world.n_joints, world.n_features, world.robot.lower, world.robot.upper,
                        world.camera.image_size, obstacle_sizes=world.obstacle_sizes,
                        settings=qp_settings(ctl))
        law = qp_law(servo)
    else:
        law = pinv_law(ctl["gain"], ctl["max_step"])
    return source, law, settings, n_skip


def run_variant(
    cfg: dict[str, Any], world: World, q0: np.ndarray, q_goal: np.ndarray, s_goal: np.ndarray,
    variant: str, memory: tuple[Any, list[Any]] | None, seed: int,
) -> VariantRun:
    """One closed-loop run of one controller variant, judged by ground truth."""
    system = SimulatedSystem(world, q0, rng=np.random.default_rng([seed, 1]),
                             joint_noise=cfg["robot"]["joint_noise"],
                             outlier_start_step=cfg["tracker"]["outlier_start_step"])
    source, law, settings, n_skip = controller_for(cfg, world, system, variant, memory)
    # In time (the [timing] table): after the Broyden's exploratory motions, made at rest.
    arm = timed_system(cfg, system, seed)
    result = run_servo(arm, arm, s_goal, source, law, settings,
                       q_limits=(world.robot.lower, world.robot.upper),
                       timing=loop_timing(cfg), watchdog=watchdog_settings(cfg))
    log = system.log[n_skip:] if n_skip else system.log
    m = judge_servo(world, log, result.status, result.info, q_goal,
                    constrained=parse_variant(variant)[1] == "qp",
                    noise_px=cfg["tracker"]["noise_px"])
    infeasible = sum(1 for i in result.info if i.get("law_status") in ("soft", "solver_failed"))
    qp_times = [i["qp_solve_time"] for i in result.info if "qp_solve_time" in i]
    metrics = {
        "success": m.pop("success"),
        "status": result.status,
        "stop_reason": result.reason,
        "steps": result.steps,
        **m,
        "initial_image_error_px": float(result.error_px[0]),
        "replaced_points": int(result.replaced.sum()),
        "qp_infeasible_steps": int(infeasible),
        "median_step_time_ms": float(np.median(result.step_time) * 1e3),
        "median_step_cpu_time_ms": float(np.median(result.step_cpu_time) * 1e3),
        "median_qp_solve_time_ms": float(np.median(qp_times) * 1e3) if qp_times else None,
        "constraint_events": len(result.constraint_events),
        **timing_metrics(cfg, arm, [result]),
    }
    return VariantRun(variant, result, log, metrics)

