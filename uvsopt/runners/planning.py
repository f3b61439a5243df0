"""The planning runner (``kind = "planning"``): E9, E10 and the flagship occlusion demo.

One run, on one world, start, goal image, memory and noise seed:

1. **Direct servo** (the baselines that do not plan): each of ``experiment.direct_variants``
   (default the QP servo ``gm+qp`` and the source's pseudo-inverse law ``gm+pinv``) servos
   straight to the goal image, judged by ground truth. Goals are drawn (``task`` table) so that
   the straight image path covers a target point.
2. **UVSBiRRT + QP** (the method): :func:`uvsopt.planning.follow.plan_and_servo` on copies of
   the memories (which grow during the run), judged by ground truth.
3. **Planner comparisons** on the same problem: the single-tree UVSRRT with the same UVS
   extension (on the same memories, a fresh planning space, so it pays for its own robust
   estimates), and OMPL's RRTConnect in joint space with a *model-based* validity checker --
   ground-truth FOV, occlusion and joint margins from the simulator, an oracle no uncalibrated
   method has -- planning to the true goal joints.

Every planned path (UVSBiRRT, UVSRRT, oracle) is also checked against the ground truth along
its joint waypoints (``path_true_*``): the planner guarantees its margins on *predicted*
features; this says how far the truth is from them.

Settings of the planner and the follower are in the ``[experiment]`` table (:data:`DEFAULTS`);
the servo's gains, margins and stopping rules are the ``[controller]`` table's, and the
planner's margins (``zeta_fov``, ``zeta_vov``, ``joint_margin``) and ``k``, ``estimator`` are
the controller's too, so planner and servo keep the same constraints.
"""

from __future__ import annotations

import gc
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.constraints import violations
from uvsopt.control.loop import LoopSettings
from uvsopt.errors import ScenarioError
from uvsopt.planning.follow import FollowSettings, PlanAndServoResult, plan_and_servo
from uvsopt.planning.goal import GoalSettings
from uvsopt.planning.uvsbirrt import Plan, UVSPlannerSettings, VisualMotorSpace, plan
from uvsopt.problem import VisualMotorProblem
from uvsopt.runners._settings import merge_experiment
from uvsopt.runners.judge import judge_servo, save_trajectory
from uvsopt.runners.timing import loop_timing, timed_system, timing_metrics, watchdog_settings
from uvsopt.runners.variants import build_memory, parse_variant, qp_settings, run_variant
from uvsopt.sim.setup import build_world, goal_image, perturbed_camera, task_goal
from uvsopt.sim.world import SimulatedSystem, World

log = logging.getLogger(__name__)

BASELINES = ("rrtconnect", "uvsrrt")
# Camera perturbations drawn for a seed before giving up on one that poses its task.
_PERTURB_DRAWS = 20
# Goals drawn before giving up on a solvable one.
_GOAL_ATTEMPTS = 50

DEFAULTS: dict[str, Any] = {
    # Direct (unplanned) servo variants run first, "<jacobian>+<law>" as in the servo runner.
    "direct_variants": ["gm+qp", "gm+pinv"],
    # Planner comparisons: "rrtconnect" (oracle validity checker), "uvsrrt" (single tree).
    "baselines": ["rrtconnect", "uvsrrt"],
    "algorithm": "uvsbirrt",
    # Recover a start predicted inside a margin before planning (false: the planner answers
    # invalid_start and the run ends no_plan).
    "recover_start": True,
    # When the goal estimate is predicted inside a margin, plan to the nearest state predicted
    # free round it and let the final QP servo close the rest (false: invalid_goal, no_plan).
    "recover_goal": False,
    "time_limit": 10.0,
    "oracle_time_limit": 10.0,
    # Joint-space resolution of the oracle's segment checks (rad).
    "oracle_resolution": 0.01,
    # Keep only drawn goals the oracle can reach inside the explored box, and (as in E9, where
    # the obstacle is tracked throughout) whose image shows every obstacle vertex (draw_goal).
    "solvable_goals": True,
    "goal_obstacle_in_view": True,
    "solvable_time_limit": 2.0,
    "max_iterations": 2000,
    "planner_gain": 0.5,
    "planner_max_step": 0.05,
    "max_image_step": 5.0,
    "epsilon": 2.0,
    "extend_steps": 40,
    "shortcut_attempts": 20,
    "goal_tol_px": 5.0,
    # When the goal estimate from the start does not converge, estimate again from this many
    # stored joint vectors whose readings are nearest the goal image (GoalSettings.restarts).
    "goal_restarts": 0,
    # Plan to the true goal joints instead of estimating them from the goal image.
    "known_goal": False,
    "spacing_px": 15.0,
    "pass_px": 4.0,
    "segment_steps": 40,
    # Joint axes of the tree figure (Fig. 7.17); empty: the two the plan moves most.
    "tree_axes": [0],
}


def experiment_settings(cfg: dict[str, Any]) -> dict[str, Any]:
    """The experiment table merged onto :data:`DEFAULTS`, unknown keys and wrong types refused."""
    exp = merge_experiment(cfg["experiment"], DEFAULTS)
    if "tree_axes" not in cfg["experiment"]:
        exp["tree_axes"] = []  # the default's [0] only types the key: no tree figure
    for v in exp["direct_variants"]:
        parse_variant(v)
    for b in exp["baselines"]:
        if b not in BASELINES:
            raise ScenarioError(f"experiment.baselines entries must be in {list(BASELINES)}, "
                                f"got {b!r}")
    if exp["algorithm"] not in ("uvsbirrt", "uvsrrt"):
        raise ScenarioError(f"experiment.algorithm must be 'uvsbirrt' or 'uvsrrt', got "
                            f"{exp['algorithm']!r}")
    if exp["tree_axes"] and len(exp["tree_axes"]) != 2:
        raise ScenarioError(f"experiment.tree_axes must name two joints (or be empty), got "
                            f"{exp['tree_axes']}")
    if exp["goal_restarts"] < 0:
        raise ScenarioError(f"experiment.goal_restarts must be >= 0, got {exp['goal_restarts']!r}")
    for key in ("time_limit", "oracle_time_limit", "oracle_resolution", "solvable_time_limit",
                "planner_gain",
                "planner_max_step", "max_image_step", "epsilon", "goal_tol_px", "spacing_px",
                "pass_px"):
        if not exp[key] > 0:
            raise ScenarioError(f"experiment.{key} must be > 0, got {exp[key]!r}")
    return exp


def planner_settings(cfg: dict[str, Any], exp: dict[str, Any]) -> UVSPlannerSettings:
    """The planner's settings: search from the experiment table, margins from the controller."""
    ctl = cfg["controller"]
    return UVSPlannerSettings(
        max_iterations=exp["max_iterations"], gain=exp["planner_gain"],
        max_step=exp["planner_max_step"], max_image_step=exp["max_image_step"],
        extend_steps=exp["extend_steps"], epsilon=exp["epsilon"], zeta_fov=ctl["zeta_fov"],
        zeta_vov=ctl["zeta_vov"], joint_margin=ctl["joint_margin"], k=ctl["k"],
        estimator=ctl["estimator"], curvature=ctl["curvature"],
        shortcut=exp["shortcut_attempts"] > 0,
        shortcut_attempts=exp["shortcut_attempts"],
        goal=GoalSettings(k=ctl["k"], estimator=ctl["estimator"], tol=exp["goal_tol_px"],
                          restarts=exp["goal_restarts"], curvature=ctl["curvature"]),
    )


def explored_box(cfg: dict[str, Any], world: World, q0: np.ndarray,
                 joint_margin: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The joint box the exploration of :func:`~uvsopt.runners.servo.build_memory` covers."""
    d = cfg["database"]
    center = np.asarray(d["center"], float) if d["center"] else q0
    radius = (np.asarray(d["joint_radius"], float) if any(r > 0 for r in d["joint_radius"])
              else np.full(q0.shape, d["radius"]))
    return (np.maximum(center - radius, world.robot.lower + joint_margin),
            np.minimum(center + radius, world.robot.upper - joint_margin))


def draw_goal(cfg: dict[str, Any], exp: dict[str, Any], world: World, q0: np.ndarray,
              rng: np.random.Generator) -> tuple[np.ndarray, dict[str, int]]:
    """The task's goal configuration, and how many drawn goals each filter refused.

    Given by ``task.goal``, or drawn by :func:`uvsopt.sim.setup.random_goal`. With
    ``experiment.goal_obstacle_in_view`` a drawn goal is kept only when every tracked obstacle
    vertex is in the image there (E9's setting: the obstacle is tracked throughout; where the
    memory saw a vertex leave the image, its position is extrapolated, tens of pixels off).
    With ``experiment.solvable_goals`` it is kept only when the oracle (RRTConnect on ground
    truth, sim side) finds a free path to it *inside the explored box*: the planner knows
    nothing beyond its memory (the source's stated limit), so a problem with no free path
    there says nothing about the planner. Both filters look at the simulator's ground truth,
    so their refusals are counted and reported (``refused_goals_obstacle_view``,
    ``refused_goals_oracle``; ``refused_goals`` is their sum): a sweep with the oracle filter
    off (``solvable_goals = false``) shows what the filter hides.
    """
    task = cfg["task"]
    refused = {"refused_goals": 0, "refused_goals_obstacle_view": 0, "refused_goals_oracle": 0}
    if task["goal"]:
        return task_goal(world, q0, task, rng), refused
    ctl = cfg["controller"]
    lo, hi = explored_box(cfg, world, q0)
    for attempt in range(_GOAL_ATTEMPTS):
        q_goal = task_goal(world, q0, task, rng)
        if exp["goal_obstacle_in_view"] and not _obstacles_in_view(world, q_goal):
            refused["refused_goals_obstacle_view"] += 1
            refused["refused_goals"] += 1
            continue
        if not exp["solvable_goals"]:
            return q_goal, refused
        check = rrtconnect_in_box(world, q0, q_goal, lo, hi, ctl["zeta_fov"], ctl["zeta_vov"],
                                  ctl["joint_margin"], exp["solvable_time_limit"],
                                  exp["oracle_resolution"], simplify=False,
                                  seed=1000 + attempt)
        if check["solved"]:
            return q_goal, refused
        refused["refused_goals_oracle"] += 1
        refused["refused_goals"] += 1
    raise ScenarioError(
        f"no goal of {_GOAL_ATTEMPTS} drawn has the obstacles in view and a free path inside "
        f"the explored box (experiment.goal_obstacle_in_view, solvable_goals); widen "
        f"database.radius or change the task table"
    )


def perturbed_task(cfg: dict[str, Any], exp: dict[str, Any], seed: int) -> tuple[
        np.random.Generator, World, np.ndarray, np.ndarray, dict[str, int], int]:
    """The world, start and goal of a seed, with the camera's perturbation when there is one.

    Returns ``(rng, world, q0, q_goal, refused, draw)``, ``rng`` the run's generator after the
    goal was drawn. A perturbation (``camera.perturb_*``, sim side) under which the task cannot
    be posed is drawn again, up to :data:`_PERTURB_DRAWS` times, and ``draw`` counts the draws
    refused: one where no goal can be drawn (:func:`draw_goal`), or where the task's fixed goal
    (``task.goal``) has its true image within the safety distances (``controller.zeta_fov``,
    ``zeta_vov``) of the border or of an obstacle -- a goal no constrained servo may reach.
    Without a perturbation this is :func:`build_world` then :func:`draw_goal`.
    """
    perturbed = any(float(cfg["camera"][k]) > 0 for k in (
        "perturb_focal", "perturb_center_px", "perturb_mount_rad"))
    ctl = cfg["controller"]
    for draw in range(_PERTURB_DRAWS if perturbed else 1):
        rng = np.random.default_rng(seed)
        world, q0 = build_world(cfg, seed, draw)
        if not perturbed:
            q_goal, refused = draw_goal(cfg, exp, world, q0, rng)
            return rng, world, q0, q_goal, refused, 0
        try:
            q_goal, refused = draw_goal(cfg, exp, world, q0, rng)
        except ScenarioError:
            continue
        if cfg["task"]["goal"]:
            v = violations(world.true_features(q_goal), world.true_obstacle_features(q_goal),
                           world.camera.image_size, ctl["zeta_fov"], ctl["zeta_vov"])
            if v.fov or v.vov or v.n_untracked:
                continue
        return rng, world, q0, q_goal, refused, draw
    raise ScenarioError(
        f"no camera perturbation of {_PERTURB_DRAWS} drawn for seed {seed} poses the task "
        "(camera.perturb_*): reduce them or change the task table")


def _obstacles_in_view(world: World, q: np.ndarray) -> bool:
    """Whether every tracked obstacle vertex projects inside the image at ``q`` (sim side)."""
    for so in world.true_obstacle_features(q):
        if not world.camera.in_image(so.reshape(-1, 2)).all():
            return False
    return True


# ---------------------------------------------------------------------------------- ground truth


def true_validity(world: World, zeta_fov: float, zeta_vov: float, joint_margin: float) -> Any:
    """The oracle's state check: ground-truth JLIM, FOV and occlusion margins (sim side)."""

    def valid(q: np.ndarray) -> bool:
        if not world.robot.within_limits(q, joint_margin):
            return False
        gt = world.ground_truth(q)
        if not gt.in_front.all() or gt.occluded.any():
            return False
        return bool(np.min(gt.fov_margin_px) >= zeta_fov
                    and gt.occlusion_margin_px >= zeta_vov)

    return valid


def true_path_margins(world: World, q: np.ndarray, resolution: float = 0.01) -> dict[str, Any]:
    """Ground-truth margins along joint waypoints (W, N), segments sampled every ``resolution``."""
    if len(q) == 0:
        return {"path_true_min_fov_margin_px": None, "path_true_min_occlusion_margin_px": None,
                "path_true_occluded_states": None}
    pts = [q[0]]
    for a, b in zip(q[:-1], q[1:], strict=True):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / resolution)))
        pts.extend(a + (b - a) * t for t in np.linspace(0.0, 1.0, n + 1)[1:])
    fov, occ, hidden = np.inf, np.inf, 0
    for x in pts:
        gt = world.ground_truth(x)
        fov = min(fov, float(np.min(gt.fov_margin_px)))
        occ = min(occ, float(gt.occlusion_margin_px))
        hidden += int(gt.occluded.any())
    return {"path_true_min_fov_margin_px": fov, "path_true_min_occlusion_margin_px": occ,
            "path_true_occluded_states": hidden}


def oracle_rrtconnect(world: World, q_start: np.ndarray, q_goal: np.ndarray,
                      settings: UVSPlannerSettings, time_limit: float,
                      resolution: float, seed: int = 0) -> dict[str, Any]:
    """OMPL's RRTConnect in joint space with the model-based (ground-truth) validity checker.

    The oracle plans over the whole joint range, to the true goal joints, and its path is
    simplified afterwards (``simplify_time_s``, not part of ``planning_time_s``).
    """
    return rrtconnect_in_box(world, q_start, q_goal, world.robot.lower, world.robot.upper,
                             settings.zeta_fov, settings.zeta_vov, settings.joint_margin,
                             time_limit, resolution, simplify=True, seed=seed)


def rrtconnect_in_box(world: World, q_start: np.ndarray, q_goal: np.ndarray,
                      lower: np.ndarray, upper: np.ndarray, zeta_fov: float, zeta_vov: float,
                      joint_margin: float, time_limit: float, resolution: float, *,
                      simplify: bool, seed: int, max_checks: int = 0) -> dict[str, Any]:
    """OMPL's RRTConnect on ground truth (``true_validity``) inside the joint box
    ``lower``-``upper``, for ``time_limit`` s or, with ``max_checks > 0``, until it has made
    that many validity checks if sooner (a bound the machine's load cannot move: with the
    seed, the answer repeats); the path simplified with ``simplify``."""
    import ompl.base as ob
    import ompl.geometric as og
    import ompl.util as ou

    from uvsopt.planning import ompl_adapter as oa

    # OMPL seeds each planner's sampler from one process-wide generator. Reseeding it makes the
    # oracle repeat itself; OMPL logs an error when sampling has started before, yet reseeds.
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(int(seed))
    oa.quiet()
    N = world.n_joints
    valid = true_validity(world, zeta_fov, zeta_vov, joint_margin)
    calls = [0]

    def check(q: np.ndarray) -> bool:
        calls[0] += 1
        return valid(q)

    ss = og.SimpleSetup(oa.joint_state_space(lower, upper))
    ss.setStateValidityChecker(oa.validity_checker(check, N))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(resolution / float(np.linalg.norm(upper - lower)))
    ss.setPlanner(og.RRTConnect(si))
    ss.setStartAndGoalStates(oa.new_state(si, q_start), oa.new_state(si, q_goal))
    t0, c0 = time.perf_counter(), time.process_time()
    ptc = ob.timedPlannerTerminationCondition(float(time_limit))
    if max_checks > 0:
        counted = ob.PlannerTerminationCondition(lambda: calls[0] >= max_checks)
        ptc = ob.plannerOrTerminationCondition(ptc, counted)
    status = ss.solve(ptc)
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    # Dropped here: a condition that wraps a Python callable otherwise outlives the
    # interpreter's bindings, and nanobind reports it as leaked at exit.
    del ptc
    if max_checks > 0:
        del counted
        gc.collect()
    solved = bool(ss.haveExactSolutionPath())
    path = np.empty((0, N))
    simplify_time = 0.0
    if solved:
        if simplify:
            t1 = time.perf_counter()
            ss.simplifySolution(1.0)
            simplify_time = time.perf_counter() - t1
        p = ss.getSolutionPath()
        path = np.array([oa.state_values(p.getState(i), N) for i in range(p.getStateCount())])
    ss.clear()
    return {"solved": solved, "status": str(status), "planning_time_s": elapsed,
            "planning_cpu_time_s": cpu,
            "simplify_time_s": simplify_time, "validity_checks": calls[0],
            "waypoints": int(len(path)), "path_length_rad": _length(path), "q": path}


def _length(q: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum()) if len(q) > 1 else 0.0


# ---------------------------------------------------------------------------------- one run


def plan_metrics(p: Plan, q_goal_true: np.ndarray) -> dict[str, Any]:
    """What a plan reports: status, time, tree size, waypoints, goal-estimate error."""
    out: dict[str, Any] = {
        "planning_status": p.status,
        "planning_solved": p.solved,
        "planning_time_s": p.total_time,
        "search_time_s": p.search_time,
        "shortcut_time_s": p.shortcut_time,
        "iterations": p.iterations,
        "tree_nodes": int(sum(p.tree_sizes)),
        "waypoints": p.n_waypoints,
        "raw_waypoints": p.raw_waypoints,
        "path_length_rad": _length(p.q),
        "goal_side": p.goal_side is not None,
        "goal_side_distance_rad": p.goal_side.distance if p.goal_side is not None else 0.0,
    }
    if p.goal is not None:
        err = np.degrees(np.abs(p.goal.q_goal - q_goal_true))
        out.update({
            "goal_estimate_status": p.goal.status,
            "goal_estimate_error_deg": float(err.max()),
            "goal_estimate_error_per_joint_deg": err.tolist(),
            "goal_estimate_image_error_px": p.goal.image_error,
        })
    return out


def run(cfg: dict[str, Any], *, seed: int, out_dir: Path, view: bool = False,
        progress: bool = False, figures: bool = True) -> dict[str, Any]:
    """Run one planning scenario; write trajectory.npz and, with ``figures``, the planning
    figures and scene.html (sweeps turn them off)."""
    exp = experiment_settings(cfg)
    ctl = cfg["controller"]
    rng, world, q0, q_goal, refused, draw = perturbed_task(cfg, exp, seed)
    s_goal = goal_image(world, q_goal, cfg["task"], rng)
    target_db, obstacle_dbs, mem_info = build_memory(cfg, world, q0, rng, progress)
    s_goal_true = world.true_features(q_goal)

    # 1. The direct servo baselines.
    direct = [run_variant(cfg, world, q0, q_goal, s_goal, v, (target_db, obstacle_dbs), seed)
              for v in exp["direct_variants"]]

    # 2. The method: plan, then follow with the QP servo (on copies: the memories grow).
    settings = planner_settings(cfg, exp)
    system = SimulatedSystem(world, q0, rng=np.random.default_rng([seed, 1]),
                             joint_noise=cfg["robot"]["joint_noise"],
                             outlier_start_step=cfg["tracker"]["outlier_start_step"])
    follow = FollowSettings(
        spacing_px=exp["spacing_px"], pass_px=exp["pass_px"], segment_steps=exp["segment_steps"],
        final=LoopSettings(max_steps=ctl["max_steps"], tol_px=ctl["tol_px"],
                           settle_steps=ctl["settle_steps"]),
        timing=loop_timing(cfg), watchdog=watchdog_settings(cfg),
    )
    arm = timed_system(cfg, system, seed)
    space = VisualMotorSpace.from_problem(_problem(target_db, obstacle_dbs, world, settings),
                                          settings)
    executed = _problem(target_db.copy(), [db.copy() for db in obstacle_dbs], world, settings)
    result = plan_and_servo(
        arm, arm, executed, s_goal, planner=settings, qp=qp_settings(ctl), follow=follow,
        q_goal=q_goal if exp["known_goal"] else None,
        algorithm=exp["algorithm"], time_limit=exp["time_limit"], grow=ctl["grow"],
        space=space, rng=np.random.default_rng([seed, 2]), recover=exp["recover_start"],
        recover_goal=exp["recover_goal"], curvature=ctl["curvature"],
        continuity_px=ctl["continuity_px"] or None,
    )
    p = result.plan
    m = judge_servo(world, system.log, result.status, result.info, q_goal, constrained=True,
                    noise_px=cfg["tracker"]["noise_px"])
    servo_success = m.pop("success")
    metrics: dict[str, Any] = {
        "success": bool(p.solved and servo_success),
        "status": result.status,
        "stop_reason": result.reason,
        **plan_metrics(p, q_goal),
        "direct_servo_occluded": bool(direct[0].metrics["occluded_steps"] > 0) if direct
        else None,
        "direct_servo_success": bool(direct[0].metrics["success"]) if direct else None,
        "direct_servo_status": direct[0].metrics["status"] if direct else None,
        "steps": result.steps,
        "intermediate_goals": int(len(result.goals)),
        "skipped_goals": result.skipped_goals,
        **m,
        "initial_image_error_px": float(result.error_px[0]),
        "follow_time_s": result.follow_time,
        "median_step_time_ms": float(np.median(result.step_time) * 1e3)
        if result.step_time.size else None,
        "median_step_cpu_time_ms": float(np.median(result.step_cpu_time) * 1e3)
        if result.step_cpu_time.size else None,
        "qp_infeasible_steps": int(sum(1 for i in result.info
                                       if i.get("law_status") in ("soft", "solver_failed"))),
        **true_path_margins(world, p.q),
        **timing_metrics(cfg, arm, result.segments),
        **mem_info,
        **refused,
    }
    metrics.update(result.recovery.metrics() if result.recovery is not None
                   else {"recovery_status": "not_needed", "recovery_steps": 0,
                         "recovery_motion_rad": 0.0})
    metrics.update(result.goal_recovery.metrics() if result.goal_recovery is not None
                   else {"goal_recovery_status": "not_run"})
    perturbation = perturbed_camera(cfg["camera"], seed, draw)[2]
    if perturbation:
        metrics["camera_perturbation"] = perturbation
        metrics["camera_perturbation_redraws"] = draw

    # 3. The planner comparisons on the same problem.
    baselines: dict[str, Any] = {f"direct {r.name}": r.metrics for r in direct}
    oracle = None
    if "rrtconnect" in exp["baselines"]:
        oracle = oracle_rrtconnect(world, q0, q_goal, settings, exp["oracle_time_limit"],
                                   exp["oracle_resolution"], seed=seed + 1)
        baselines["oracle rrtconnect"] = {
            **{k: v for k, v in oracle.items() if k != "q"},
            **true_path_margins(world, oracle["q"]),
        }
    if "uvsrrt" in exp["baselines"]:
        single = plan(_problem(target_db, obstacle_dbs, world, settings), q0, s_goal, settings,
                      q_goal=q_goal if exp["known_goal"] else None, algorithm="uvsrrt",
                      time_limit=exp["time_limit"], rng=np.random.default_rng([seed, 3]))
        baselines["uvsrrt"] = {**plan_metrics(single, q_goal), **true_path_margins(world,
                                                                                   single.q)}
    metrics["baselines"] = baselines
    if hasattr(world, "report"):  # a PixelWorld: errors of the tracked points, contact sheet
        metrics.update(world.report(system.log, out_dir if figures else None, s_goal=s_goal,
                                    predict=lambda q: space.predictor.predict(q).s))

    save_trajectory(
        out_dir / "trajectory.npz", world, system.log, s_goal=s_goal, q_goal=q_goal,
        error_px=result.error_px, segment=result.segment, plan_q=p.q, plan_s=p.s,
        **{f"plan_s_obstacle{k}": so for k, so in enumerate(p.s_obstacles)},
        intermediate_goals=result.goals,
        **{f"direct{k}_q": np.array([x.q for x in r.log]) for k, r in enumerate(direct)},
    )
    if figures:
        _figures(cfg, exp, world, q0, q_goal, s_goal, s_goal_true, system, result, direct, space,
                 oracle, out_dir, seed)
    return metrics


def _figures(cfg: dict[str, Any], exp: dict[str, Any], world: World, q0: np.ndarray,
             q_goal: np.ndarray, s_goal: np.ndarray, s_goal_true: np.ndarray,
             system: SimulatedSystem, result: PlanAndServoResult, direct: list[Any],
             space: VisualMotorSpace, oracle: dict[str, Any] | None, out_dir: Path,
             seed: int) -> None:
    from uvsopt.viz import planning_plots

    ctl = cfg["controller"]
    p = result.plan
    title = f"{cfg['name']}: UVSBiRRT + QP, seed {seed}"
    executed = np.array([r.s_true for r in system.log])
    obstacles = [np.array(x) for x in zip(*(world.true_obstacle_features(r.q)
                                            for r in system.log), strict=True)]
    planning_plots.image_figure(
        out_dir / "planning_image", executed, s_goal_true, world.camera.image_size,
        obstacles=obstacles, plan_s=p.s, plan_obstacles=list(p.s_obstacles),
        goals=result.goals,
        direct={f"direct {r.name}": np.array([x.s_true for x in r.log]) for r in direct},
        zeta_fov=ctl["zeta_fov"], title=title,
    )
    occupied = space.occupied()
    planning_plots.tree_figure(
        out_dir / "planning_trees", p.trees, p.q, space.predictor.q, occupied,
        executed_q=np.array([r.q for r in system.log]), q_start=q0, q_goal=q_goal,
        q_goal_estimate=None if p.goal is None else p.goal.q_goal,
        direct_q={f"direct {r.name}": np.array([x.q for x in r.log]) for r in direct},
        oracle_q=None if oracle is None or not oracle["solved"] else oracle["q"],
        axes=tuple(exp["tree_axes"]) or None, title=title,
    )
    planning_plots.error_figure(
        out_dir / "planning_errors",
        {"UVSBiRRT + QP": _true_errors(system.log, s_goal_true),
         **{f"direct {r.name}": _true_errors(r.log, s_goal_true) for r in direct}},
        {"UVSBiRRT + QP": np.array([r.occlusion_margin_px for r in system.log]),
         **{f"direct {r.name}": np.array([x.occlusion_margin_px for x in r.log])
            for r in direct}},
        {"UVSBiRRT + QP": np.array([np.min(r.fov_margin_px) for r in system.log]),
         **{f"direct {r.name}": np.array([np.min(x.fov_margin_px) for x in r.log])
            for r in direct}},
        segment=result.segment, zeta_fov=ctl["zeta_fov"], zeta_vov=ctl["zeta_vov"],
        tol_px=ctl["tol_px"], title=title,
    )
    try:
        from uvsopt.viz.replay import record_scene
    except ImportError:  # the viewer is optional
        return

    def camera_path(q: np.ndarray) -> np.ndarray:
        return np.array([world.camera_pose(x)[:3, 3] for x in q])

    paths = {"planned path": camera_path(p.q)} if p.n_waypoints >= 2 else {}
    for r in direct:
        if len(r.log) >= 2:
            paths[f"direct {r.name}"] = camera_path(np.array([x.q for x in r.log]))
    trees = {}
    for name, (tq, parent) in zip(("start tree", "goal tree"), p.trees, strict=False):
        child = np.flatnonzero(parent >= 0)
        if child.size:
            pos = camera_path(tq)
            trees[name] = np.stack([pos[parent[child]], pos[child]], axis=1)
    record_scene(out_dir / "scene.html", world, system.log, s_goal=s_goal, q_goal=q_goal,
                 paths=paths, trees=trees)


def _true_errors(log_: list[Any], s_goal_true: np.ndarray) -> np.ndarray:
    from uvsopt.control.law import image_error_rms

    return np.array([image_error_rms(r.s_true, s_goal_true) for r in log_])


def _problem(target_db: Any, obstacle_dbs: list[Any], world: World,
             settings: UVSPlannerSettings) -> VisualMotorProblem:
    """The planning problem of the memories, the arm's limits, the image and the margins."""
    return VisualMotorProblem(target_db, obstacle_dbs, world.robot.lower, world.robot.upper,
                              world.camera.image_size, zeta_fov=settings.zeta_fov,
                              zeta_vov=settings.zeta_vov, joint_margin=settings.joint_margin)
