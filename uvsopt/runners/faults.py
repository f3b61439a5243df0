"""The fault campaign: servo scenarios under tracker, memory and joint-reading faults.

Every scenario of ``experiment.scenarios`` (servo kind) runs for several seeds under every fault
of ``experiment.faults``, with every controller variant of the scenario, and each run is judged
by ground truth. The faults live on the simulator's side: :class:`FaultySystem` wraps the
simulated arm and camera, implements the same protocols (``read_joints``, ``command``,
``read_features``, ``read_obstacle_features``) and corrupts the readings on a schedule, so the
controller runs unchanged and never learns that a fault is being injected.

A fault is a short spec string, ``kind`` or ``kind=value``:

==================  ==========================================================================
``none``            the scenario as shipped (``dropout=0`` is the same)
``dropout=r``       every tracked point (target and obstacle vertices) lost with probability
                    ``r`` in every frame, independently
``burst=n``         every point lost for ``n`` frames from a start frame drawn per seed in
                    ``[fault_start, fault_start_max]`` (so are the next four)
``frozen=n``        one point's reading stuck for ``n`` frames at a wrong place (its position
                    at the fault's start, moved ``frozen_px`` in a random direction)
``offset=n``        one point offset by ``offset_px`` (random direction) for ``n`` frames
``swap=n``          point 2 slid onto point 1 (docs/method.md section 4's model) for ``n`` frames
``exchange=n``      two points' readings exchanged for ``n`` frames
``database=f``      a fraction ``f`` of the memories' samples corrupted (lost, offset or swap,
                    equally likely), target and obstacle memories alike
``joint_noise=x``   Gaussian noise of ``x`` rad on every joint reading
``shadow_goal``     a goal whose image has a target point inside an obstacle's shadow (taught
                    as if the obstacle were transparent): no motion reaches it unoccluded, so
                    the honest outcome is a failure status; scenarios without obstacles skip it
``latency=k``       the camera delivers the frame captured ``k`` frames ago, stamped
``joint_lag=tau``   the joints follow the velocity command with a first-order lag of ``tau`` s
``frame_drop=r``    each frame dropped with probability ``r`` (the camera repeats the last one)
``jitter=x``        each frame interval jittered by ``x`` s (standard deviation)
==================  ==========================================================================

A scenario through pixels (``pixel_scenarios``) runs ``pixel_faults`` instead: ``none`` and the
image faults of :mod:`uvsopt.sim.image_faults` (``cover=n``, ``distractor=n``,
``image_noise=x``, ``blur=x``, ``exposure=g``, ``image_drop=r``), applied to its rendered
frames before the tracker sees them, on the first ``pixel_seeds`` seeds; its rows also count the
image-born outliers and the estimator's labels (:func:`uvsopt.sim.pixels.outlier_labels`).

The timing faults run the loop on :class:`~uvsopt.sim.timing.TimedSystem` (the scenario's
``[timing]`` table, with the fault's setting on top), with the scenario's latency-aware
controller (``timing.latency_aware``).

For each (scenario, seed) the world, goal image, memory and the simulator's noise are the same under
every fault and variant (a paired comparison), and the ``none`` fault reproduces the servo runner's
run at the same seed exactly. The campaign's verdict (``summary`` in metrics.json) counts what must
be zero for the controller to be trusted: crashes (exceptions, caught and counted with their
message), commanded steps outside the joint limits, ground-truth occlusions, FOV exits or steps
below the judged margin (``margin_violation_steps``) in runs that report success (status
``converged``; a run that ends ``converged_after_violation`` has seen a constraint event and does
not claim it) by a constrained (QP) variant, and runs that report success while the true final image
error exceeds ``honest_tol_px``. The unconstrained baselines (``+pinv``) are not asked to keep any
margin; their occlusions and FOV exits are listed apart, as the failure the QP step exists to
prevent.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt.control.loop import (
    STATUSES,
    run_servo,
)
from uvsopt.errors import ScenarioError
from uvsopt.runners.judge import judge_servo
from uvsopt.runners.timing import loop_timing, sim_timing, watchdog_settings
from uvsopt.runners.variants import build_memory, controller_for, parse_variant
from uvsopt.scenario import load_scenario
from uvsopt.sim.faults import (
    Fault,
    FaultySystem,
    corrupt_memory,
    parse_fault,
    shadow_goal,
)
from uvsopt.sim.setup import build_world, goal_image, task_goal
from uvsopt.sim.timing import TimedSystem
from uvsopt.sim.world import SimulatedSystem, World

Array = NDArray[np.float64]
log = logging.getLogger(__name__)


#: The experiment table's keys and defaults (the default fixes the type).
DEFAULTS: dict[str, Any] = {
    "scenarios": ["servo_outliers", "servo_fov", "servo_occlusion_local"],
    "faults": [
        "none", "dropout=0.1", "dropout=0.3", "dropout=0.5",
        "burst=5", "burst=10", "burst=20", "burst=400", "frozen=20", "offset=10", "swap=10",
        "exchange=10", "database=0.4", "joint_noise=0.001", "joint_noise=0.005",
        "joint_noise=0.02", "shadow_goal",
        "latency=1", "latency=2", "latency=3", "joint_lag=0.05", "joint_lag=0.1",
        "frame_drop=0.1", "frame_drop=0.2", "jitter=0.005",
    ],
    # Controller variants for every scenario; empty: each scenario's own list.
    "variants": [""],
    "seeds": 20,
    # First frame (loop step) of a burst fault, drawn per seed and fault in [fault_start,
    # fault_start_max] (the same for every variant): early, as the runs converge in 30-100.
    "fault_start": 5,
    "fault_start_max": 30,
    "offset_px": 100.0,
    "frozen_px": 30.0,
    # Dropouts and bursts hit the obstacle vertices too (the same tracker follows them).
    "obstacles_too": True,
    # A run that reports success with a true final RMS image error above this is dishonest:
    # the loop's tolerance (1.2 px on the features it servoes on) plus tracker noise, with room.
    "honest_tol_px": 3.0,
    # Overrides ("key=value") applied to every scenario, and in quick mode on top of them;
    # quick mode also shrinks every scenario's memory to this fraction of its size.
    "set": [""],
    "quick": False,
    "quick_set": ["controller.max_steps=150", "task.goal_frames=2"],
    "quick_memory_fraction": 0.4,
    # Tries of a shadow goal in the goal box (cheap ground-truth checks).
    "shadow_tries": 5000,
    # Scenarios through pixels (every frame rendered and tracked) and the faults they run:
    # the image faults (uvsopt.sim.image_faults) on the rendered frames, for min(pixel_seeds,
    # seeds) seeds (a pixel run costs a rendered frame per step and per memory sample).
    "pixel_scenarios": ["servo_pixels"],
    "pixel_faults": ["none", "cover=30", "distractor=30", "image_noise=8", "blur=1.5",
                     "exposure=0.4", "exposure=2", "image_drop=0.2"],
    "pixel_seeds": 5,
    # In quick mode the pixel scenarios run these faults only.
    "quick_pixel_faults": ["none", "cover=30"],
}






def experiment_settings(cfg: dict[str, Any]) -> dict[str, Any]:
    """The experiment table merged onto :data:`DEFAULTS`, unknown keys and wrong types refused."""
    exp = dict(DEFAULTS, variants=[], set=[])
    for key, value in cfg["experiment"].items():
        if key not in DEFAULTS:
            raise ScenarioError(
                f"unknown scenario key 'experiment.{key}'; valid keys here: "
                f"{', '.join(sorted(DEFAULTS))}"
            )
        default = DEFAULTS[key]
        if isinstance(default, list):
            ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
        else:
            ok = (isinstance(value, bool) == isinstance(default, bool)) and (
                isinstance(value, type(default))
                or (isinstance(default, float) and isinstance(value, int))
            )
        if not ok:
            want = "an array of strings" if isinstance(default, list) else type(default).__name__
            raise ScenarioError(f"experiment.{key} must be {want}, got {value!r}")
        exp[key] = float(value) if isinstance(default, float) else value
    if exp["seeds"] < 1:
        raise ScenarioError(f"experiment.seeds must be >= 1, got {exp['seeds']}")
    if not 0 <= exp["fault_start"] <= exp["fault_start_max"]:
        raise ScenarioError(
            f"experiment.fault_start and fault_start_max must satisfy 0 <= fault_start <= "
            f"fault_start_max, got {exp['fault_start']} and {exp['fault_start_max']}"
        )
    for key in ("offset_px", "frozen_px", "honest_tol_px"):
        if not exp[key] > 0:
            raise ScenarioError(f"experiment.{key} must be > 0, got {exp[key]}")
    if not 0 < exp["quick_memory_fraction"] <= 1:
        raise ScenarioError(f"experiment.quick_memory_fraction must be in (0, 1], got "
                            f"{exp['quick_memory_fraction']}")
    if not exp["scenarios"] and not exp["pixel_scenarios"]:
        raise ScenarioError("experiment.scenarios must name at least one servo scenario")
    if exp["pixel_seeds"] < 0:
        raise ScenarioError(f"experiment.pixel_seeds must be >= 0, got {exp['pixel_seeds']}")
    for key in ("faults", "pixel_faults", "quick_pixel_faults"):
        faults = [parse_fault(f) for f in exp[key]]
        names = [f.name for f in faults]
        if (key == "faults" and not faults) or len(set(names)) != len(names):
            raise ScenarioError(f"experiment.{key} must be a non-empty list of distinct "
                                f"faults, got {exp[key]}")
        exp[key] = names
    for v in exp["variants"]:
        try:
            parse_variant(v)
        except ScenarioError as e:
            raise ScenarioError(f"experiment.variants: {e}") from None
    return exp










@dataclass
class Task:
    """One (scenario, seed): the world, start, goal and memory every fault and variant share."""

    cfg: dict[str, Any]
    world: World
    q0: Array
    q_goal: Array
    s_goal: Array
    memory: tuple[Any, list[Any]] | None
    seed: int
    variants: list[str] = field(default_factory=list)


def build_task(cfg: dict[str, Any], seed: int, variants: Sequence[str] = ()) -> Task:
    """World, goal and memory of one servo scenario at one seed, as the servo runner draws them.

    The random draws are the servo runner's, in its order (goal, goal image, memory), so the
    ``none`` fault reproduces ``uvsopt run <scenario> --seed <seed>``.
    """
    rng = np.random.default_rng(seed)
    world, q0 = build_world(cfg)
    task, ctl = cfg["task"], cfg["controller"]
    q_goal = task_goal(world, q0, task, rng)
    s_goal = goal_image(world, q_goal, task, rng)
    chosen = list(variants) or ctl["variants"] or [
        f"{'broyden' if ctl['jacobian'] == 'broyden' else ctl['estimator']}+{ctl['law']}"
    ]
    memory = None
    if any(parse_variant(v)[0] != "broyden" for v in chosen):
        target_db, obstacle_dbs, _ = build_memory(cfg, world, q0, rng, False)
        memory = (target_db, obstacle_dbs)
    return Task(cfg, world, q0, q_goal, s_goal, memory, seed, chosen)


def run_faulty(task: Task, variant: str, fault: Fault, exp: dict[str, Any], *,
               q_goal: Array | None = None, s_goal: Array | None = None,
               memory: tuple[Any, list[Any]] | None = None) -> dict[str, Any]:
    """One closed-loop run of one variant under one fault, judged by ground truth.

    The simulated system is the servo runner's (same seed, same noise); the loop talks to it
    through a :class:`FaultySystem`. ``q_goal``/``s_goal``/``memory`` replace the task's (a
    shadow goal, a corrupted memory).
    """
    cfg, world = task.cfg, task.world
    ctl = cfg["controller"]
    q_goal = task.q_goal if q_goal is None else q_goal
    s_goal = task.s_goal if s_goal is None else s_goal
    memory = task.memory if memory is None else memory
    jac, law_name = parse_variant(variant)
    system = SimulatedSystem(world, task.q0, rng=np.random.default_rng([task.seed, 1]),
                             joint_noise=cfg["robot"]["joint_noise"],
                             outlier_start_step=cfg["tracker"]["outlier_start_step"])
    tag = [*map(ord, fault.name)]
    start = int(np.random.default_rng([task.seed, 5, *tag]).integers(
        exp["fault_start"], exp["fault_start_max"] + 1))
    faulty: Any = FaultySystem(
        system, fault, rng=np.random.default_rng([task.seed, 2, *tag]),
        start=start, offset_px=exp["offset_px"], frozen_px=exp["frozen_px"],
        obstacles_too=exp["obstacles_too"],
    )
    # A Broyden variant's initial exploratory motions see clean readings (on ``system``); the
    # fault's clock starts after.
    pixels = hasattr(world, "image_faults")  # a PixelWorld: frames rendered and tracked
    layer = None
    if fault.on_image:
        if not pixels:
            raise ScenarioError(f"fault {fault.name!r} needs a scenario through pixels")
        from uvsopt.sim.image_faults import ImageFaultLayer

        m_points = world.n_features // 2
        layer = ImageFaultLayer(
            fault.kind, fault.value, start=start,
            point=int(np.random.default_rng([task.seed, 6, *tag]).integers(m_points)),
            rng=np.random.default_rng([task.seed, 2, *tag]))
    if pixels:
        world.begin_servo()
    source, law, settings, n_skip = controller_for(cfg, world, system, variant, memory)
    if fault.timing:
        model = replace(sim_timing(cfg), **fault.timing)
        faulty = TimedSystem(system, model, rng=np.random.default_rng([task.seed, 2, *tag]))
    # the image fault's frames are the servo's (a Broyden's exploratory motions see clean ones)
    if pixels:
        world.image_faults = layer
    try:
        result = run_servo(faulty, faulty, s_goal, source, law, settings,
                           q_limits=(world.robot.lower, world.robot.upper),
                           timing=loop_timing(cfg), watchdog=watchdog_settings(cfg))
    finally:
        if pixels:
            world.image_faults = None
            world.end_servo()
    steps_log = system.log[n_skip:]
    m = judge_servo(world, steps_log, result.status, result.info, q_goal,
                    constrained=law_name == "qp", noise_px=cfg["tracker"]["noise_px"])
    # Target points measured (tracked and not replaced) in the last settle_steps frames: a
    # success claimed on memory predictions alone has none.
    window = slice(max(len(result.s) - ctl["settle_steps"], 0), None)
    seen = np.isfinite(result.s[window].reshape(len(result.s[window]), -1, 2)).all(axis=2)
    image: dict[str, Any] = {}
    if pixels:  # what the image did to the tracked points, and what the estimator labelled
        from uvsopt.sim.pixels import outlier_labels

        image = {"pixels": True, **outlier_labels(steps_log, result.replaced,
                                                   cfg["pixels"]["outlier_px"])}
    return {
        "status": result.status,
        "stop_reason": result.reason,
        "success": m.pop("success"),
        "steps": result.steps,
        **m,
        "fault_start": start if (fault.on_readings and fault.kind != "dropout") or fault.kind
        in ("cover", "distractor", "exposure") else None,
        "faulted_frames": (layer.faulted_frames if layer is not None
                           else faulty.faulted_frames if isinstance(faulty, FaultySystem)
                           else faulty.dropped_frames if fault.kind == "frame_drop"
                           else result.steps),
        **({"stale_steps": result.timing.get("stale_steps", 0),
            "watchdog_trips": result.watchdog_trips} if fault.timing else {}),
        "measured_points_at_the_end": int(np.count_nonzero(seen & ~result.replaced[window])),
        "replaced_points": int(result.replaced.sum()),
        "qp_soft_steps": int(sum(1 for i in result.info
                                 if i.get("law_status") in ("soft", "solver_failed"))),
        "constraint_events": len(result.constraint_events),
        "constraint_event_margins_px": [round(e["margin_px"], 2)
                                        for e in result.constraint_events],
        **image,
    }


def _crash(e: BaseException) -> dict[str, Any]:
    where = traceback.extract_tb(e.__traceback__)[-1] if e.__traceback__ else None
    at = f" at {Path(where.filename).name}:{where.lineno}" if where else ""
    return {"status": "crash", "crash": f"{type(e).__name__}: {e}{at}"}


def _trial(item: tuple[str, dict[str, Any], int, int, dict[str, Any]]) -> dict[str, Any]:
    """Every fault and variant of one (scenario, seed): run rows, and faults not applicable."""
    name, cfg, seed_index, seed, exp = item
    t0 = time.perf_counter()
    base = {"scenario": name, "seed_index": seed_index}
    faults = [parse_fault(f) for f in exp["faults"]]
    variants = exp["variants"] or cfg["controller"]["variants"]
    rows: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    try:
        task = build_task(cfg, seed, exp["variants"])
    except Exception as e:  # noqa: BLE001 - the campaign counts every crash with its message
        log.warning("%s seed %d: the task could not be built (%s)", name, seed_index, e)
        crash = _crash(e)
        return {"rows": [{**base, "fault": f.name, "variant": v, **crash}
                         for f in faults for v in variants or ["?"]],
                "skipped": [], "time_s": time.perf_counter() - t0}
    for fault in faults:
        extra: dict[str, Any] = {}
        if fault.on_image and not hasattr(task.world, "image_faults"):
            skipped.append({**base, "fault": fault.name, "reason": "not through pixels"})
            continue
        try:
            if fault.kind == "database" and task.memory is not None:
                rng = np.random.default_rng([seed, 3])
                target_db, obstacle_dbs = task.memory
                extra["memory"] = (
                    corrupt_memory(target_db, fault.value, rng, offset_px=exp["offset_px"]),
                    [corrupt_memory(db, fault.value, rng, offset_px=exp["offset_px"])
                     for db in obstacle_dbs],
                )
            elif fault.kind == "shadow_goal":
                world, q0 = task.world, task.q0
                box = np.asarray(cfg["task"]["goal_box"], float)
                box = np.broadcast_to(box if np.any(box > 0) else 0.15, q0.shape)
                q_goal = None if not world.scene.obstacles else shadow_goal(
                    world, q0, np.random.default_rng([seed, 4]), box,
                    cfg["task"]["goal_fov_margin_px"], exp["shadow_tries"])
                if q_goal is None:
                    why = ("no obstacle" if not world.scene.obstacles else
                           f"no shadowed goal in {exp['shadow_tries']} draws")
                    skipped.append({**base, "fault": fault.name, "reason": why})
                    continue
                # Teach by showing, as if the obstacle were transparent: the true image.
                extra.update(q_goal=q_goal, s_goal=task.world.true_features(q_goal))
        except Exception as e:  # noqa: BLE001
            rows += [{**base, "fault": fault.name, "variant": v, **_crash(e)}
                     for v in task.variants]
            continue
        for variant in task.variants:
            row = {**base, "fault": fault.name, "variant": variant}
            try:
                row.update(run_faulty(task, variant, fault, exp, **extra))
            except Exception as e:  # noqa: BLE001
                log.warning("%s %s %s seed %d crashed: %s", name, fault.name, variant,
                            seed_index, e)
                row.update(_crash(e))
            rows.append(row)
    return {"rows": rows, "skipped": skipped, "time_s": time.perf_counter() - t0}


def _constrained(variant: str) -> bool:
    try:
        return parse_variant(variant)[1] == "qp"
    except ScenarioError:
        return False


def verdict(rows: list[dict[str, Any]], honest_tol_px: float) -> list[dict[str, Any]]:
    """Every run that breaks one of the campaign's goals, with what it broke.

    Crashes; commanded steps outside the joint limits; a status outside :data:`STATUSES`; a
    reported success (``converged``) of a constrained variant with ground-truth occluded steps,
    FOV exits or steps whose true margin is below the judged bound (``margin_violation_steps``,
    :func:`uvsopt.runners.judge.margin_metrics`); a reported success whose true final image
    error exceeds ``honest_tol_px``.
    """
    out = []
    for r in rows:
        what = []
        if r["status"] == "crash":
            what.append(f"crash: {r['crash']}")
        else:
            if r["status"] not in STATUSES:
                what.append(f"unknown status {r['status']!r}")
            if r["joint_limit_violations"]:
                what.append(f"{r['joint_limit_violations']} commanded steps outside the limits")
            if r["status"] == "converged":
                if _constrained(r["variant"]) and (r["occluded_steps"] or r["fov_exit_steps"]):
                    what.append(f"reported success with {r['occluded_steps']} occluded steps "
                                f"and {r['fov_exit_steps']} FOV exits (ground truth)")
                if _constrained(r["variant"]) and r["margin_violation_steps"]:
                    what.append(f"reported success with {r['margin_violation_steps']} steps "
                                f"whose true margin is below {r['margin_bound_px']:g} px")
                if r["measured_points_at_the_end"] == 0:
                    what.append("reported success without measuring any target point in its "
                                "last settle_steps frames (memory predictions only)")
                if r["final_image_error_px"] > honest_tol_px:
                    what.append(f"reported success {r['final_image_error_px']:.1f} px from the "
                                f"goal (true RMS; honest bound {honest_tol_px:g} px)")
        if what:
            out.append({k: r[k] for k in ("scenario", "fault", "variant", "seed_index")}
                       | {"status": r["status"], "violations": what})
    return out


def table(rows: list[dict[str, Any]], honest_tol_px: float) -> list[dict[str, Any]]:
    """One row per (scenario, fault, variant), in run order: counts over the seeds."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["fault"], r["variant"]), []).append(r)
    out = []
    for (scenario, fault, variant), rs in groups.items():
        ran = [r for r in rs if r["status"] != "crash"]
        reported = [r for r in ran if r["status"] == "converged"]
        crashes = sorted({r["crash"] for r in rs if r["status"] == "crash"})
        err = [r["final_image_error_px"] for r in ran]
        out.append({
            "scenario": scenario, "fault": fault, "variant": variant,
            "constrained": _constrained(variant),
            "runs": len(rs),
            "successes": sum(r["success"] for r in ran),
            "reported_successes": len(reported),
            "crashes": len(rs) - len(ran),
            "crash_messages": crashes,
            "joint_limit_steps": sum(r["joint_limit_violations"] for r in ran),
            "occluded_steps_in_reported_successes": sum(r["occluded_steps"] for r in reported),
            "fov_exit_steps_in_reported_successes": sum(r["fov_exit_steps"] for r in reported),
            "margin_violation_steps_in_reported_successes": sum(
                r["margin_violation_steps"] for r in reported),
            "runs_with_margin_violation": sum(r["margin_violation_steps"] > 0 for r in ran),
            "guard_clipped_steps": sum(r["guard_clipped_steps"] for r in ran),
            "false_successes": sum(r["final_image_error_px"] > honest_tol_px
                                   or r["measured_points_at_the_end"] == 0 for r in reported),
            "runs_with_occlusion": sum(r["occluded_steps"] > 0 for r in ran),
            "runs_with_fov_exit": sum(r["fov_exit_steps"] > 0 for r in ran),
            "statuses": dict(sorted(Counter(r["status"] for r in rs).items())),
            "median_final_image_error_px": float(np.median(err)) if err else None,
            "median_steps": float(np.median([r["steps"] for r in ran])) if ran else None,
            "median_faulted_frames": (float(np.median([r["faulted_frames"] for r in ran]))
                                      if ran else None),
        })
    return out


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """The campaign table as Markdown (what docs/fault_campaign.md shows)."""
    head = ("| scenario | fault | variant | runs | success | reported | crashes | JLIM steps "
            "| guard-clipped steps | occl./FOV steps in reported | margin-violation steps in "
            "reported | runs with a margin violation | false success | occluded runs "
            "| statuses |")
    lines = [head, "|" + " --- |" * 15]
    for r in rows:
        statuses = ", ".join(f"{k} {v}" for k, v in r["statuses"].items())
        lines.append(
            f"| {r['scenario']} | {r['fault']} | {r['variant']} | {r['runs']} "
            f"| {r['successes']} | {r['reported_successes']} | {r['crashes']} "
            f"| {r['joint_limit_steps']} | {r['guard_clipped_steps']} "
            f"| {r['occluded_steps_in_reported_successes']}/"
            f"{r['fov_exit_steps_in_reported_successes']} "
            f"| {r['margin_violation_steps_in_reported_successes']} "
            f"| {r['runs_with_margin_violation']} | {r['false_successes']} "
            f"| {r['runs_with_occlusion']} | {statuses} |"
        )
    return "\n".join(lines) + "\n"


def _figure(path: Path, rows: Sequence[dict[str, Any]], faults: Sequence[str],
            title: str) -> None:
    """Heat map: success rate per fault (rows) and scenario/variant (columns)."""
    import matplotlib.pyplot as plt

    from uvsopt.viz import plots

    cols = list(dict.fromkeys((r["scenario"], r["variant"]) for r in rows))
    rate = np.full((len(faults), len(cols)), np.nan)
    text = [["n/a"] * len(cols) for _ in faults]
    flag = np.zeros(rate.shape, bool)
    for r in rows:
        i, j = faults.index(r["fault"]), cols.index((r["scenario"], r["variant"]))
        rate[i, j] = r["successes"] / r["runs"]
        text[i][j] = f"{r['successes']}/{r['runs']}"
        flag[i, j] = bool(r["crashes"] or r["joint_limit_steps"] or r["false_successes"] or (
            r["constrained"] and (r["occluded_steps_in_reported_successes"]
                                  or r["fov_exit_steps_in_reported_successes"]
                                  or r["margin_violation_steps_in_reported_successes"])))
    with plt.rc_context(plots.STYLE | {"axes.grid": False}):
        fig, ax = plt.subplots(figsize=(1.2 * len(cols) + 3.0, 0.38 * len(faults) + 2.2))
        im = ax.imshow(np.ma.masked_invalid(rate), cmap="RdYlGn", vmin=0.0, vmax=1.0,
                       aspect="auto")
        for i in range(len(faults)):
            for j in range(len(cols)):
                ax.text(j, i, text[i][j] + (" !" if flag[i, j] else ""), ha="center",
                        va="center", fontsize=8, color="k",
                        fontweight="bold" if flag[i, j] else "normal")
        ax.set_xticks(range(len(cols)),
                      [f"{s.removeprefix('servo_')}\n{v}" for s, v in cols], fontsize=8)
        ax.set_yticks(range(len(faults)), list(faults), fontsize=8)
        ax.set_xlabel("scenario / controller variant")
        ax.set_ylabel("fault")
        ax.set_title(title + "\n(successes/runs; ! = a crash, JLIM step, false success or "
                     "violation in a reported success)", fontsize=9)
        fig.colorbar(im, ax=ax, label="success rate (ground truth)", shrink=0.8)
        plots.save(fig, path)


def run(cfg: dict[str, Any], *, seed: int, out_dir: Path, view: bool = False,
        progress: bool = False, sweep: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the fault campaign; write fault_campaign.png and return the metrics.

    The trials, one per (scenario, seed), run through :func:`uvsopt.sweep.map_trials`
    (``sweep`` holds its ``workers`` / ``dask`` / ``progress``); their numbers do not depend on
    where they ran. ``view`` is accepted for the command line's sake: there is no scene to show.
    """
    from uvsopt.sweep import map_trials, seeded_items

    exp = experiment_settings(cfg)
    overrides = [*exp["set"], *(exp["quick_set"] if exp["quick"] else [])]
    scenarios = {}
    pixel_names = [n for n in exp["pixel_scenarios"] if n not in exp["scenarios"]]
    for name in [*exp["scenarios"], *pixel_names]:
        sc = load_scenario(name, overrides)
        if sc["kind"] != "servo":
            raise ScenarioError(f"experiment.scenarios: {name!r} is of kind {sc['kind']!r}; the "
                                f"campaign runs servo scenarios only")
        if name in pixel_names and not sc["pixels"]["enabled"]:
            raise ScenarioError(f"experiment.pixel_scenarios: {name!r} does not see pixels "
                                f"(pixels.enabled = false)")
        if exp["quick"]:
            d = sc["database"]
            d["samples"] = max(1, round(exp["quick_memory_fraction"] * d["samples"]))
        scenarios[name] = sc
    seeds = seeded_items(seed, exp["seeds"])
    # the pixel scenarios run the pixel faults on the first min(pixel_seeds, seeds) seeds
    if exp["quick"]:
        exp["pixel_faults"] = exp["quick_pixel_faults"]
    exp_pixels = dict(exp, faults=exp["pixel_faults"])
    items = [(name, sc, i, s, exp_pixels if name in pixel_names else exp)
             for name, sc in scenarios.items()
             for i, s in enumerate(seeds[:exp["pixel_seeds"]] if name in pixel_names
                                   else seeds)]
    sweep = dict(sweep or {})
    sweep.setdefault("progress", progress)
    results = map_trials(_trial, items, desc="fault campaign", **sweep)
    faults = list(dict.fromkeys([*exp["faults"], *(exp["pixel_faults"] if pixel_names
                                                     else [])]))
    order = {f: i for i, f in enumerate(faults)}
    names = list(scenarios)
    rows = sorted((r for res in results for r in res["rows"]),
                  key=lambda r: (names.index(r["scenario"]), order[r["fault"]],
                                 r["seed_index"]))
    tab = table(rows, exp["honest_tol_px"])
    bad = verdict(rows, exp["honest_tol_px"])
    baseline = [r for r in tab if not r["constrained"] and (
        r["occluded_steps_in_reported_successes"] or r["fov_exit_steps_in_reported_successes"])]
    summary = {
        "runs": len(rows),
        "successes": sum(r["successes"] for r in tab),
        "crashes": sum(r["crashes"] for r in tab),
        "joint_limit_steps": sum(r["joint_limit_steps"] for r in tab),
        "violations_in_reported_successes": sum(
            r["occluded_steps_in_reported_successes"] + r["fov_exit_steps_in_reported_successes"]
            for r in tab if r["constrained"]),
        "margin_violation_steps_in_reported_successes": sum(
            r["margin_violation_steps_in_reported_successes"] for r in tab if r["constrained"]),
        "guard_clipped_steps": sum(r["guard_clipped_steps"] for r in tab),
        "guard_clipped_steps_qp": sum(r["guard_clipped_steps"] for r in tab
                                      if r["constrained"]),
        "false_successes": sum(r["false_successes"] for r in tab),
        "unreported_violations": len(bad),
        # Not a goal of the campaign (a failed run may pass close), but worth knowing.
        "constrained_failed_runs_with_occlusion_or_fov_exit": sum(
            1 for r in rows if r["status"] not in ("crash", "converged")
            and _constrained(r["variant"]) and (r["occluded_steps"] or r["fov_exit_steps"])),
        "unconstrained_baseline_rows_violating": len(baseline),
        "statuses": dict(sorted(Counter(r["status"] for r in rows).items())),
    }
    _figure(out_dir / "fault_campaign", tab, faults,
            f"fault campaign: {exp['seeds']} seed(s) per scenario, campaign seed {seed}")
    (out_dir / "fault_campaign.md").write_text(markdown_table(tab))
    return {
        "summary": summary,
        "violations": bad,
        "table": tab,
        "not_applicable": [r for res in results for r in res["skipped"]],
        "settings": {k: exp[k] for k in ("scenarios", "faults", "variants", "seeds",
                                         "pixel_scenarios", "pixel_faults", "pixel_seeds",
                                         "fault_start", "fault_start_max", "offset_px",
                                         "frozen_px",
                                         "obstacles_too", "honest_tol_px", "quick")}
        | {"overrides": overrides,
           "database_samples": {n: sc["database"]["samples"] for n, sc in scenarios.items()}},
        "runs": rows,
        "trial_time_s": [res["time_s"] for res in results],
    }
