"""UVSBiRRT against OMPL's RRTConnect with a model-based oracle and the single-tree UVSRRT.

    python benchmarks/bench_planner.py [--quick] [--problems 20] [--scenario planning_wam4]
                                       [--out bench_planner.json]

The problems are the scenario's (default ``planning_wam4``, E9 on the 4-DOF WAM with a
3,000-sample memory): seeded start/goal pairs whose straight image path covers a target point
and for which a free path exists in the explored region. On each, one after the other in this
process:

- ``UVSBiRRT``: :func:`uvsopt.plan` on a fresh planning space (so it pays for the robust
  estimates of every sample it touches), goal joints estimated from the goal image: the time
  is the whole call (goal estimation, setup, search, shortcuts);
- ``UVSRRT``: the same with the single-tree planner;
- ``oracle RRTConnect``: OMPL's RRTConnect over the joint limits with a validity checker that
  asks the simulator (ground-truth FOV, occlusion and joint margins, the same safety distances),
  planning to the true goal joints -- what a planner that knew the model could do.

Results (``{"results": [{"name", "value", "unit", "baseline", "baseline_value", "ratio"}]}``):
the median planning time of each planner against UVSBiRRT's (and UVSBiRRT's against the
oracle's), the success rates the same way, and the cost of one validity check (the planner's
prediction from memory against the oracle's ground truth).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from typing import Any

import numpy as np

from uvsopt.planning.uvsbirrt import VisualMotorSpace, plan
from uvsopt.runners import planning as runner
from uvsopt.runners.variants import build_memory
from uvsopt.scenario import load_scenario
from uvsopt.sim.setup import build_world


def problem(cfg: dict[str, Any], exp: dict[str, Any], seed: int) -> dict[str, Any]:
    """One planning problem as the runner builds it (same seed, same world, goal and memory)."""
    rng = np.random.default_rng(seed)
    world, q0 = build_world(cfg)
    q_goal, _ = runner.draw_goal(cfg, exp, world, q0, rng)
    s_goal = np.nanmean(
        [world.read(q_goal, rng, outliers=False).s for _ in range(cfg["task"]["goal_frames"])],
        axis=0,
    )
    target_db, obstacle_dbs, _ = build_memory(cfg, world, q0, rng, False)
    return {"world": world, "q0": q0, "q_goal": q_goal, "s_goal": s_goal,
            "target_db": target_db, "obstacle_dbs": obstacle_dbs}


def run_planners(cfg: dict[str, Any], exp: dict[str, Any], pb: dict[str, Any], seed: int,
                 time_limit: float) -> dict[str, Any]:
    world = pb["world"]
    settings = runner.planner_settings(cfg, exp)
    out: dict[str, Any] = {}
    for name, algorithm in (("UVSBiRRT", "uvsbirrt"), ("UVSRRT", "uvsrrt")):
        p = plan(pb["target_db"], pb["obstacle_dbs"], pb["q0"], pb["s_goal"], world.robot.lower,
                 world.robot.upper, world.camera.image_size, settings, algorithm=algorithm,
                 time_limit=time_limit, rng=np.random.default_rng([seed, 2]))
        out[name] = {"solved": p.solved, "time": p.total_time, "status": p.status}
    oracle = runner.oracle_rrtconnect(world, pb["q0"], pb["q_goal"], settings, time_limit,
                                      exp["oracle_resolution"])
    out["oracle RRTConnect"] = {"solved": oracle["solved"], "time": oracle["planning_time_s"],
                                "status": oracle["status"]}
    return out


def check_costs(cfg: dict[str, Any], exp: dict[str, Any], pb: dict[str, Any],
                n: int = 300) -> tuple[float, float]:
    """Median seconds of one validity check: the planner's (predicted) and the oracle's."""
    world = pb["world"]
    settings = runner.planner_settings(cfg, exp)
    space = VisualMotorSpace.from_databases(pb["target_db"], pb["obstacle_dbs"],
                                            world.robot.lower, world.robot.upper,
                                            world.camera.image_size, settings)
    space.predictor.precompute()  # time the check, not the first-touch robust estimates
    lo, hi = runner.explored_box(cfg, world, pb["q0"])
    qs = np.random.default_rng(0).uniform(lo, hi, (n, world.n_joints))
    oracle = runner.true_validity(world, settings.zeta_fov, settings.zeta_vov,
                                  settings.joint_margin)
    t_pred, t_true = [], []
    for q in qs:
        t0 = time.perf_counter()
        space.is_valid(q)
        t_pred.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        oracle(q)
        t_true.append(time.perf_counter() - t0)
    return float(np.median(t_pred)), float(np.median(t_true))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="4 problems, 5 s limits")
    parser.add_argument("--problems", type=int, default=None)
    parser.add_argument("--scenario", default="planning_wam4")
    parser.add_argument("--out", help="write the results as JSON to this file")
    args = parser.parse_args(argv)
    n = args.problems or (4 if args.quick else 20)
    time_limit = 5.0 if args.quick else 10.0
    cfg = load_scenario(args.scenario)
    exp = runner.experiment_settings(cfg)
    per: dict[str, list[dict[str, Any]]] = {}
    t0 = time.perf_counter()
    pb = None
    for seed in range(n):
        pb = problem(cfg, exp, seed)
        for name, r in run_planners(cfg, exp, pb, seed, time_limit).items():
            per.setdefault(name, []).append(r)
    assert pb is not None
    t_pred, t_true = check_costs(cfg, exp, pb, 100 if args.quick else 300)

    def median_time(name: str) -> float:
        return float(np.median([r["time"] for r in per[name]]))

    def rate(name: str) -> float:
        return float(np.mean([r["solved"] for r in per[name]]))

    def row(name: str, value: float, unit: str, baseline: str, baseline_value: float) -> dict:
        return {"name": name, "value": value, "unit": unit, "baseline": baseline,
                "baseline_value": baseline_value,
                "ratio": value / baseline_value if baseline_value else None}

    results = [
        row("uvsbirrt_planning_time", median_time("UVSBiRRT"), "s",
            "oracle_rrtconnect_planning_time", median_time("oracle RRTConnect")),
        row("uvsrrt_planning_time", median_time("UVSRRT"), "s", "uvsbirrt_planning_time",
            median_time("UVSBiRRT")),
        row("uvsbirrt_success_rate", rate("UVSBiRRT"), "fraction",
            "oracle_rrtconnect_success_rate", rate("oracle RRTConnect")),
        row("uvsrrt_success_rate", rate("UVSRRT"), "fraction", "uvsbirrt_success_rate",
            rate("UVSBiRRT")),
        row("predicted_validity_check", t_pred, "s", "oracle_validity_check", t_true),
    ]
    wall = time.perf_counter() - t0
    print(f"{args.scenario}: {n} problems, time limit {time_limit:g} s, {wall:.0f} s")
    for name, rs in per.items():
        print(f"  {name:<18} solved {sum(r['solved'] for r in rs)}/{n}, median "
              f"{median_time(name):.3f} s, statuses "
              f"{sorted({r['status'] for r in rs})}")
    print(f"{'measurement':<26} {'value':>10} {'baseline':>34} {'ratio':>7}")
    for r in results:
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.2f}"
        print(f"{r['name']:<26} {r['value']:>10.4g} {r['baseline']:>26} "
              f"{r['baseline_value']:>7.4g} {ratio:>7}")
    if args.out:
        meta = {"scenario": args.scenario, "problems": n, "time_limit_s": time_limit,
                "python": platform.python_version(), "machine": platform.machine(),
                "per_problem": per, "wall_time_s": wall}
        with open(args.out, "w") as fh:
            json.dump({"results": results, "meta": meta}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
