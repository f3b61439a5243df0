"""The re-planning runner (``kind = "replanning"``): an obstacle appears or moves mid-run.

One run, on one world, start, goal image, memory and noise seed:

1. The scenario's obstacles with a schedule (``appear_step``, ``slide_from``, ``slide_steps``,
   ``velocity`` on ``[[obstacles]]``; :mod:`uvsopt.sim.dynamic`) are left out of the world the
   memory explores: the decision side has no memory of them.
2. UVSBiRRT plans from the start to the goal image on the memories (the obstacles with a
   memory only), as in the planning runner.
3. **The method**: :func:`uvsopt.planning.replan.follow_replanning` follows the plan while the
   new obstacle enters the view: its image motion estimated from readings, the QP's occlusion
   margin kept against it, the plan replaced when its rest is predicted unsafe.
4. **The baseline** on the same plan, memory copies and noise seed: the same follower with
   ``experiment.baseline_replan`` / ``baseline_velocity`` (default: the plan is kept and only
   the QP keeps the margins; for a moving obstacle the QP without its ``ds/dt``).

Both are judged by ground truth (:func:`uvsopt.runners.judge.judge_servo`); the margins after
the obstacle appeared are counted from one frame after it is fully in view (the decision side
cannot know it before): true occlusions, and steps whose true occlusion margin fell below
``zeta - 3 sigma`` (:func:`after_view_metrics`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.control.loop import LoopSettings
from uvsopt.errors import ScenarioError
from uvsopt.planning.follow import FollowSettings
from uvsopt.planning.obstacle_model import ObstacleModelSettings
from uvsopt.planning.replan import ReplanResult, ReplanSettings, follow_replanning
from uvsopt.planning.uvsbirrt import VisualMotorSpace, plan
from uvsopt.problem import VisualMotorProblem
from uvsopt.runners import planning as planning_runner
from uvsopt.runners._settings import merge_experiment
from uvsopt.runners.judge import judge_servo, save_trajectory
from uvsopt.runners.variants import build_memory, qp_settings
from uvsopt.sim.dynamic import ChangingSystem, ObstacleMotion, split_world
from uvsopt.sim.scene import Obstacle
from uvsopt.sim.setup import build_world, goal_image
from uvsopt.sim.world import World

log = logging.getLogger(__name__)

#: The planning runner's experiment keys (direct servo and planner comparisons are not run
#: here), plus the re-planning ones.
DEFAULTS: dict[str, Any] = {
    **{k: v for k, v in planning_runner.DEFAULTS.items()
       if k not in ("direct_variants", "baselines", "tree_axes")},
    "replan": True,
    "use_velocity": True,
    "estimate_velocity": True,
    "baseline": True,
    "baseline_replan": False,
    "baseline_velocity": True,
    "replan_time_limit": 4.0,
    # Seconds for the short detour search back to the current plan (then the whole way).
    "repair_time_limit": 0.4,
    # The repair's trees grow toward the memory's samples this near (rad) its joint segment
    # only (0: toward any sample).
    "repair_radius": 0.0,
    # A re-plan to the goal starts from the last one's goal tree (what is still valid).
    "reuse_goal_tree": False,
    "max_replans": 12,
    # Re-plans besides those, where a servo ends off the plan (a waypoint not reached, or the
    # final servo blocked) while a new obstacle is modelled (0: none).
    "stall_replans": 0,
    "retry_steps": 15,
    "trust_radius": 0.2,
    "horizon_steps": 30,
    "explore_delta": 0.01,
    "max_exploration_steps": 16,
    "model_k": 30,
    "check_resolution": 0.02,
    # The goal is declared blocked by a new obstacle only within this joint distance (rad),
    # where the obstacle's model has readings near enough to decide it.
    "blocked_radius": 0.1,
    # The monitor leaves states of the rest of the plan this near the joints to the QP (rad).
    "local_radius": 0.0,
    # How a new obstacle's image is predicted: "projective" (transfer through the camera the
    # memory implies, planning/projective_model.py), "camera_field" (the same, the camera
    # interpolated from the memory's samples' readings, planning/camera_field.py) or "linear"
    # (the local affine model).
    "obstacle_model": "linear",
    # Put the first new obstacle, at the step it appears, where the first plan will be (sim
    # side): on the line of sight of a target point at this fraction of the plan's joint path,
    # at its table's depth (its centre's z), choosing the point that leaves the current and
    # the goal images clearest; 0: where its table puts it.
    "place_on_plan": 0.0,
    # With place_on_plan: seconds of a ground-truth RRTConnect (sim side) inside the explored
    # box that a placement must pass, from the joints where it appears to the goal, keeping
    # every margin; 0: not tested (the obstacle may then leave no way to the goal at all).
    "placement_oracle_s": 0.0,
    # With placement_oracle_s: the test also ends after this many validity checks (0: on its
    # clock alone); a bound the machine's load cannot move, so the placement repeats.
    "placement_oracle_checks": 0,
    # The QP's pull toward the joints of the waypoint it servoes to (px^2/rad^2; 0: off).
    "joint_weight": 0.0,
    # Steps the arm may hold while a moving obstacle passes over the goal (0: never wait).
    "wait_steps": 0,
    # The QP keeps the joints inside the target memory's samples' joint range widened by this
    # (rad), where its estimates hold (ReplanSettings.memory_box); negative: the joint limits.
    "memory_box": -1.0,
}


def experiment_settings(cfg: dict[str, Any]) -> dict[str, Any]:
    """The experiment table merged onto :data:`DEFAULTS`, unknown keys and wrong types refused."""
    exp = merge_experiment(cfg["experiment"], DEFAULTS)
    planning_keys = {k: v for k, v in exp.items() if k in planning_runner.DEFAULTS}
    planning_runner.experiment_settings(
        {**cfg, "experiment": {**planning_keys, "direct_variants": [], "baselines": []}})
    if exp["placement_oracle_checks"] < 0:
        raise ScenarioError(f"experiment.placement_oracle_checks must be >= 0, got "
                            f"{exp['placement_oracle_checks']!r}")
    if exp["placement_oracle_s"] < 0:
        raise ScenarioError(f"experiment.placement_oracle_s must be >= 0, got "
                            f"{exp['placement_oracle_s']!r}")
    for key in ("replan_time_limit", "repair_time_limit", "trust_radius", "explore_delta",
                "check_resolution", "blocked_radius"):
        if not exp[key] > 0:
            raise ScenarioError(f"experiment.{key} must be > 0, got {exp[key]!r}")
    if exp["obstacle_model"] not in ("projective", "camera_field", "linear"):
        raise ScenarioError(f"experiment.obstacle_model must be 'projective', 'camera_field' or "
                            f"'linear', got {exp['obstacle_model']!r}")
    return exp


def obstacle_motions(cfg: dict[str, Any], world: Any) -> list[ObstacleMotion]:
    """The schedule of each ``[[obstacles]]`` table, in the world frame."""
    out = []
    for i, o in enumerate(cfg["obstacles"]):
        vecs = {}
        for key in ("slide_from", "velocity"):
            v = [float(x) for x in o[key]]
            if not any(v):
                vecs[key] = np.zeros(3)
                continue
            if len(v) != 3:
                raise ScenarioError(f"obstacles[{i}].{key} must have 3 numbers, got {v}")
            R = np.eye(3) if o["frame"] == "world" else start_rotation(cfg, world)
            vecs[key] = R @ np.asarray(v)
        if o["appear_step"] < 0 or o["slide_steps"] < 0:
            raise ScenarioError(f"obstacles[{i}].appear_step and slide_steps must be >= 0, got "
                                f"{o['appear_step']} and {o['slide_steps']}")
        if np.any(vecs["slide_from"]) and o["slide_steps"] == 0:
            raise ScenarioError(f"obstacles[{i}].slide_steps must be > 0 with slide_from")
        out.append(ObstacleMotion(o["appear_step"], vecs["slide_from"], o["slide_steps"],
                                  vecs["velocity"]))
    return out


def start_rotation(cfg: dict[str, Any], world: Any) -> np.ndarray:
    """The camera's rotation at the start joints (world frame): ``start_camera`` vectors."""
    q0 = np.asarray(cfg["robot"]["start"], float) if cfg["robot"]["start"] else (
        world.robot.neutral())
    return world.camera_pose(q0)[:3, :3]


def replan_settings(exp: dict[str, Any], *, replan: bool, velocity: bool) -> ReplanSettings:
    """The follower's settings from the experiment table."""
    model = ObstacleModelSettings(
        k=exp["model_k"], delta=exp["explore_delta"], velocity=exp["estimate_velocity"],
        trust_radius=exp["trust_radius"], horizon_steps=exp["horizon_steps"])
    return ReplanSettings(
        replan=replan, use_velocity=velocity, model=model, resolution=exp["check_resolution"],
        time_limit=exp["replan_time_limit"], repair_time_limit=exp["repair_time_limit"],
        max_replans=exp["max_replans"], stall_replans=int(exp["stall_replans"]),
        local_radius=exp["local_radius"],
        repair_radius=exp["repair_radius"], reuse_goal_tree=exp["reuse_goal_tree"],
        blocked_radius=exp["blocked_radius"],
        projective=exp["obstacle_model"] in ("projective", "camera_field"),
        camera_field=exp["obstacle_model"] == "camera_field",
        retry_steps=exp["retry_steps"], max_exploration_steps=exp["max_exploration_steps"],
        joint_weight=float(exp["joint_weight"]), wait_steps=int(exp["wait_steps"]),
        memory_box=None if exp["memory_box"] < 0 else float(exp["memory_box"]))


def changing_world(cfg: dict[str, Any]) -> tuple[World, np.ndarray, list[ObstacleMotion], World,
                                                 list[int]]:
    """The scenario's full world, its start joints, every obstacle's motion, the world without
    the obstacles that appear or move, and those obstacles' indices in the full world."""
    full_world, q0 = build_world(cfg)
    motions = obstacle_motions(cfg, full_world)
    world, dyn_idx = split_world(full_world, motions)
    return full_world, q0, motions, world, dyn_idx


def planning_problem(cfg: dict[str, Any], exp: dict[str, Any], world: Any, target_db: Any,
                     obstacle_dbs: list[Any]) -> tuple[Any, VisualMotorProblem, VisualMotorSpace]:
    """The planner's settings, the problem on the memories (with the planner's margins) and its
    planning space, as a re-planning run builds them before its first plan."""
    settings = planning_runner.planner_settings(cfg, exp)
    problem = VisualMotorProblem(target_db, obstacle_dbs, world.robot.lower, world.robot.upper,
                                 world.camera.image_size, zeta_fov=settings.zeta_fov,
                                 zeta_vov=settings.zeta_vov, joint_margin=settings.joint_margin)
    return settings, problem, VisualMotorSpace.from_problem(problem, settings)


@dataclass(frozen=True)
class FirstPlan:
    """What a re-planning run builds before the obstacle changes: the goal, the memories, the
    planner's settings, problem and space, and the first plan."""

    q_goal: np.ndarray
    refused: dict[str, int]
    s_goal: np.ndarray
    target_db: Any
    obstacle_dbs: list[Any]
    memory_info: dict[str, Any]
    settings: Any
    problem: VisualMotorProblem
    space: VisualMotorSpace
    plan: Any


def first_plan(cfg: dict[str, Any], exp: dict[str, Any], world: Any, q0: np.ndarray,
               seed: int, rng: np.random.Generator, progress: bool = False) -> FirstPlan:
    """The goal drawn, its image read, the memories built (all from ``rng``, in that order)
    and the first plan made on the still world, as :func:`run` makes them."""
    q_goal, refused = planning_runner.draw_goal(cfg, exp, world, q0, rng)
    s_goal = goal_image(world, q_goal, cfg["task"], rng)
    target_db, obstacle_dbs, mem_info = build_memory(cfg, world, q0, rng, progress)
    settings, problem, space = planning_problem(cfg, exp, world, target_db, obstacle_dbs)
    first = plan(problem, q0, s_goal, settings, q_goal=q_goal if exp["known_goal"] else None,
                 algorithm=exp["algorithm"], time_limit=exp["time_limit"],
                 rng=np.random.default_rng([seed, 2]), space=space)
    return FirstPlan(q_goal, refused, s_goal, target_db, obstacle_dbs, mem_info, settings,
                     problem, space, first)


def after_view_metrics(system: ChangingSystem, bound_px: float) -> dict[str, Any]:
    """Ground truth after the new obstacles are fully in view (from one frame after)."""
    views = [system.fully_in_view_step(k) for k in range(len(system.dynamic_obstacles))]
    appear = [m.appear_step for m in system.motions]
    start = None if any(v is None for v in views) else max(int(v) for v in views) + 1
    out: dict[str, Any] = {"obstacle_appear_step": min(appear) if appear else None,
                           "obstacle_in_view_step": None if start is None else start - 1}
    if start is None or start >= len(system.log):
        out.update({"occluded_steps_after_view": 0, "min_occlusion_margin_after_view_px": None,
                    "occlusion_violation_steps_after_view": 0})
        return out
    rows = system.log[start:]
    occ = np.array([r.occlusion_margin_px for r in rows], float)
    out.update({
        "occluded_steps_after_view": int(sum(bool(r.occluded.any()) for r in rows)),
        "min_occlusion_margin_after_view_px": float(np.min(occ)) if np.isfinite(occ).any()
        else None,
        "occlusion_violation_steps_after_view": int(np.count_nonzero(occ < bound_px)),
    })
    return out


def place_on_plan(world: Any, obstacle: Obstacle, depth: float, plan_q: np.ndarray,
                  fraction: float, q_start: np.ndarray, q_goal: np.ndarray,
                  start_rotation: np.ndarray, clearance_px: float = 30.0,
                  feasible: Callable[[Obstacle], bool] | None = None,
                  max_checks: int = 8, min_clearance_px: float = 0.0
                  ) -> tuple[Obstacle, dict[str, Any]]:
    """The obstacle moved onto the plan's line of sight (sim side; see ``place_on_plan``).

    Its polygon keeps its shape and its orientation relative to the camera; it is centred
    ``depth`` m along the ray through one target point's image at the plan's joint waypoint at
    ``fraction`` of its path length. Of the target points, the one whose placement keeps the
    largest true occlusion margin at the start and at the goal is taken; when that is below
    ``clearance_px``, fractions 0.1, 0.2 and 0.3 either side are tried too, in that order, then
    0.05, 0.15, 0.25, 0.35 and 0.4 either side, until one reaches it (the best is kept, and its
    clearance reported: below ``zeta_vov`` the goal is truly blocked). The square is on the
    plan's way at any of these fractions; a goal within a few pixels of the safety distance is
    one no servo can reach keeping it.

    With ``feasible`` (a ground-truth test of the placed obstacle: is there a safe way from
    ``q_start`` to ``q_goal``?), a placement is taken only when it also passes that test: the
    candidates that leave ``clearance_px`` are tried in the same order (at each fraction the
    clearest first); when none passes, the others that leave ``min_clearance_px`` (the safety
    distance: below it the goal itself is blocked), clearest first; at most ``max_checks`` in
    all. When none passes, the placement chosen as without the test is kept (and tested, when
    no candidate was). ``info`` says whether the kept one passed (``placed_feasible``: None
    without a test) and how many were tested (``placement_checks``).
    """
    seg = np.linalg.norm(np.diff(plan_q, axis=0), axis=1)
    arc = np.r_[0.0, np.cumsum(seg)]
    best: tuple[float, Obstacle, int, float] | None = None
    plain: tuple[float, Obstacle, int, float] | None = None
    checks = 0
    nearer: list[tuple[float, Obstacle, int, float]] = []   # below clearance_px
    # The fraction given, and nearby ones when no point leaves the start and goal clear.
    for f in (fraction, *(fraction + s * d for d in (0.1, 0.2, 0.3, 0.05, 0.15, 0.25, 0.35, 0.4)
                          for s in (-1.0, 1.0))):
        i = int(np.searchsorted(arc, min(max(f, 0.05), 0.95) * arc[-1]))
        T = world.camera_pose(plan_q[min(i, len(plan_q) - 1)])
        R_rel = T[:3, :3] @ start_rotation.T
        local = (obstacle.polygon - obstacle.polygon.mean(axis=0)) @ R_rel.T
        here: list[tuple[float, Obstacle, int, float]] = []
        for p, X in enumerate(world.scene.target):
            ray = (X - T[:3, 3]) / np.linalg.norm(X - T[:3, 3])
            centre = T[:3, 3] + ray * depth / float(ray @ T[:3, 2])
            placed = Obstacle(centre + local, obstacle.tracked, name=obstacle.name)
            w = world.with_obstacles((placed,))
            clear = min(w.ground_truth(q_start).occlusion_margin_px,
                        w.ground_truth(q_goal).occlusion_margin_px)
            here.append((clear, placed, p, f))
            if best is None or clear > best[0]:
                best = (clear, placed, p, f)
        if plain is None and best is not None and best[0] >= clearance_px:
            plain = best   # the choice without the test
        if feasible is None:
            if plain is not None:
                break
            continue
        for c in sorted(here, key=lambda c: -c[0]):
            if c[0] < clearance_px:
                nearer.append(c)
                continue
            if checks >= max_checks:
                continue
            checks += 1
            if feasible(c[1]):
                return c[1], _placement_info(c, True, checks)
    if feasible is not None:
        # Nearer the start or the goal image, yet outside the safety distance there.
        for c in sorted(nearer, key=lambda c: -c[0]):
            if c[0] < min_clearance_px or checks >= max_checks:
                break
            checks += 1
            if feasible(c[1]):
                return c[1], _placement_info(c, True, checks)
    best = plain if plain is not None else best
    assert best is not None
    verdict = None
    if feasible is not None and checks == 0:
        # No candidate left the clearance: the one kept is tested, so that its verdict is known.
        checks, verdict = 1, bool(feasible(best[1]))
    elif feasible is not None:
        verdict = False
    return best[1], _placement_info(best, verdict, checks)


def _placement_info(c: tuple[float, Obstacle, int, float], verdict: bool | None,
                    checks: int) -> dict[str, Any]:
    """The metrics of a placement ``(clearance, obstacle, point, fraction)``."""
    return {"placed_on_point": c[2], "placed_clearance_px": float(c[0]),
            "placed_at_fraction": float(c[3]), "placed_feasible": verdict,
            "placement_checks": checks}


def _follow(cfg: dict[str, Any], exp: dict[str, Any], world: Any, q0: np.ndarray,
            dyn: list[Any], motions: list[ObstacleMotion], problem: VisualMotorProblem,
            space: VisualMotorSpace, the_plan: Any, s_goal: np.ndarray, settings: ReplanSettings,
            seed: int, placers: list[Any]) -> tuple[ReplanResult, ChangingSystem]:
    ctl = cfg["controller"]
    system = ChangingSystem(world, q0, dyn, motions, rng=np.random.default_rng([seed, 1]),
                            joint_noise=cfg["robot"]["joint_noise"],
                            outlier_start_step=cfg["tracker"]["outlier_start_step"],
                            placers=placers)
    follow = FollowSettings(
        spacing_px=exp["spacing_px"], pass_px=exp["pass_px"], segment_steps=exp["segment_steps"],
        final=LoopSettings(max_steps=ctl["max_steps"], tol_px=ctl["tol_px"],
                           settle_steps=ctl["settle_steps"]))
    executed = VisualMotorProblem(
        problem.target_db.copy(), [db.copy() for db in problem.obstacle_dbs], problem.q_lower,
        problem.q_upper, problem.image_size, zeta_fov=problem.zeta_fov,
        zeta_vov=problem.zeta_vov, joint_margin=problem.joint_margin)
    res = follow_replanning(
        system, system, executed, the_plan, s_goal, [len(o.tracked) for o in dyn], space=space,
        planner=planning_runner.planner_settings(cfg, exp), qp=qp_settings(ctl), follow=follow,
        settings=settings, grow=ctl["grow"], rng=np.random.default_rng([seed, 4]))
    return res, system


def outcome_metrics(world: Any, cfg: dict[str, Any], res: ReplanResult, system: ChangingSystem,
                    q_goal: np.ndarray) -> dict[str, Any]:
    """Judge one follower run, and say what its re-plans did."""
    noise = cfg["tracker"]["noise_px"]
    info = res.result.info
    m = judge_servo(world, system.log, res.status, info, q_goal, constrained=True,
                    noise_px=noise)
    times = [e.planning_time for e in res.events]
    cpu = [e.cpu_time for e in res.events]
    solved = [e for e in res.events if e.status == "exact_solution"]
    view = after_view_metrics(system, m["margin_bound_px"])
    first_new = solved[0].step if solved else None
    # Is a "blocked_by_new_obstacle" true? The goal's true occlusion margin to the new
    # obstacles where they are at the last step, against the safety distance.
    scene, _ = system.scene_at(system.step)
    new = scene.obstacles[len(system.base_world.scene.obstacles):]
    goal_margin = (float(system.base_world.with_obstacles(new).ground_truth(q_goal)
                         .occlusion_margin_px) if new else float("inf"))
    blocked = res.status == "blocked_by_new_obstacle"
    return {
        "success": m.pop("success"),
        "status": res.status,
        "stop_reason": res.result.reason,
        "replan_status": res.replan_status,
        "replans": len(res.events),
        "replans_solved": len(solved),
        "replan_statuses": [e.status for e in res.events],
        "replan_time_s": times,
        "replan_time_median_s": float(np.median(times)) if times else None,
        "replan_time_max_s": float(np.max(times)) if times else None,
        "replan_cpu_time_s": cpu,
        "replan_cpu_time_median_s": float(np.median(cpu)) if cpu else None,
        "replan_methods": [e.method for e in res.events],
        "replan_triggers": [e.trigger for e in res.events],
        "detected_step": res.detected_steps[0] if res.detected_steps else None,
        "model_ready_step": res.ready_steps[0] if res.ready_steps else None,
        "detection_to_new_plan_steps": (solved[0].delay_steps if solved else None),
        "view_to_new_plan_steps": (None if first_new is None or view["obstacle_in_view_step"]
                                   is None else first_new - view["obstacle_in_view_step"]),
        "exploration_steps": res.exploration_steps,
        "warm_time_s": res.warm_time,
        "steps": len(system.log) - 1,
        "skipped_goals": res.result.skipped_goals,
        "goal_true_margin_at_end_px": goal_margin if np.isfinite(goal_margin) else None,
        "blocked_claim_true": (goal_margin < cfg["controller"]["zeta_vov"]) if blocked
        else None,
        **m,
        **view,
        "follow_time_s": res.result.follow_time,
    }


def run(cfg: dict[str, Any], *, seed: int, out_dir: Path, view: bool = False,
        progress: bool = False, figures: bool = True) -> dict[str, Any]:
    """Run one re-planning scenario; write trajectory.npz and, with ``figures``, the figure."""
    exp = experiment_settings(cfg)
    ctl = cfg["controller"]
    if cfg["pixels"]["enabled"]:
        raise ScenarioError("kind 'replanning' runs on the geometric world (pixels.enabled = "
                            "false)")
    rng = np.random.default_rng(seed)
    full_world, q0, motions, world, dyn_idx = changing_world(cfg)
    if not dyn_idx:
        raise ScenarioError("kind 'replanning' needs an obstacle with appear_step, slide_from "
                            "or velocity")
    dyn = [full_world.scene.obstacles[i] for i in dyn_idx]
    dyn_motions = [motions[i] for i in dyn_idx]
    fp = first_plan(cfg, exp, world, q0, seed, rng, progress)
    q_goal, s_goal, first = fp.q_goal, fp.s_goal, fp.plan
    problem, space = fp.problem, fp.space
    metrics: dict[str, Any] = {
        **planning_runner.plan_metrics(first, q_goal), **fp.memory_info, **fp.refused}
    if not first.solved:
        # No plan, no run: the method's own status decides (as the planning runner's does).
        metrics.update({"success": bool(first.solved), "status": "no_plan",
                        "stop_reason": f"the planner returned {first.status!r}"})
        return metrics
    placers: list[Any] = []
    if exp["place_on_plan"] > 0:
        table = cfg["obstacles"][dyn_idx[0]]
        depth = float(table["center"][2]) if table["frame"] == "start_camera" else 0.3
        original, rot = dyn[0], start_rotation(cfg, world)

        lo, hi = planning_runner.explored_box(cfg, world, q0)
        cache: dict[bytes, tuple[Obstacle, dict[str, Any]]] = {}

        def placer(q_now: np.ndarray) -> Obstacle:
            key = np.asarray(q_now, float).tobytes()
            if key not in cache:
                feasible: Callable[[Obstacle], bool] | None = None
                if exp["placement_oracle_s"] > 0:
                    def way_to_goal(o: Obstacle, q_now: np.ndarray = q_now) -> bool:
                        w = world.with_obstacles((*world.scene.obstacles, o))
                        return bool(planning_runner.rrtconnect_in_box(
                            w, q_now, q_goal, lo, hi, ctl["zeta_fov"], ctl["zeta_vov"],
                            ctl["joint_margin"], exp["placement_oracle_s"], 0.01,
                            simplify=False, seed=seed,
                            max_checks=int(exp["placement_oracle_checks"]))["solved"])

                    feasible = way_to_goal
                cache[key] = place_on_plan(world, original, depth, first.q,
                                           exp["place_on_plan"], q_now, q_goal, rot,
                                           feasible=feasible,
                                           min_clearance_px=ctl["zeta_vov"])
            placed, info = cache[key]
            metrics.update(info)
            return placed

        placers = [placer]
    method, system = _follow(cfg, exp, world, q0, dyn, dyn_motions, problem, space, first,
                             s_goal, replan_settings(exp, replan=exp["replan"],
                                                     velocity=exp["use_velocity"]), seed,
                             placers)
    metrics.update(outcome_metrics(world, cfg, method, system, q_goal))
    baseline = base_system = None
    if exp["baseline"]:
        baseline, base_system = _follow(
            cfg, exp, world, q0, dyn, dyn_motions, problem, space, first, s_goal,
            replan_settings(exp, replan=exp["baseline_replan"],
                            velocity=exp["baseline_velocity"]), seed, placers)
        metrics["baselines"] = {"baseline": outcome_metrics(world, cfg, baseline, base_system,
                                                            q_goal)}
    extra: dict[str, np.ndarray] = {
        f"dynamic_obstacle{k}": np.array([r.s_true[k] for r in system.obstacle_log])
        for k in range(len(dyn))}
    for k, p in enumerate(method.plans):
        extra[f"plan{k}_s"] = p.s
        extra[f"plan{k}_q"] = p.q
    if base_system is not None:
        extra["baseline_q"] = np.array([r.q for r in base_system.log])
        extra["baseline_s_true"] = np.array([r.s_true for r in base_system.log])
    save_trajectory(out_dir / "trajectory.npz", world, system.log, s_goal=s_goal, q_goal=q_goal,
                    **extra)
    if figures:
        from uvsopt.viz.replan_plots import replan_figure

        replan_figure(
            out_dir / "replan_image", np.array([r.s_true for r in system.log]),
            world.true_features(q_goal), world.camera.image_size,
            dynamic=[np.array([r.s_true[k] for r in system.obstacle_log])
                     for k in range(len(dyn))],
            static=[np.array(x) for x in zip(*(world.true_obstacle_features(r.q)
                                               for r in system.log), strict=True)],
            plans=[p.s for p in method.plans],
            replan_steps=[e.step for e in method.events if e.status == "exact_solution"],
            baseline=None if base_system is None else np.array(
                [r.s_true for r in base_system.log]),
            baseline_dynamic=None if base_system is None else [
                np.array([r.s_true[k] for r in base_system.obstacle_log])
                for k in range(len(dyn))],
            zeta_vov=ctl["zeta_vov"],
            title=f"{cfg['name']}: seed {seed}",
        )
    return metrics
