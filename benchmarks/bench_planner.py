"""UVSBiRRT against OMPL's RRTConnect with a model-based oracle and the single-tree UVSRRT.

    python benchmarks/bench_planner.py [--quick] [--problems 20] [--scenario planning_wam4]
                                       [--baseline-tree DIR] [--out bench_planner.json]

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

``--baseline-tree DIR`` (a checkout of an earlier commit, e.g. ``git worktree add /tmp/old
<commit>``) also times that commit's UVSBiRRT on the same problems in the same run: a worker
process imports the package from DIR and plans each problem right after this process did, so
both see the same load; the rows ``uvsbirrt_planning_time_vs_baseline_tree`` and
``uvsbirrt_success_rate_vs_baseline_tree`` compare them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.planning.uvsbirrt import VisualMotorSpace, plan
from uvsopt.runners import planning as runner
from uvsopt.runners.variants import build_memory
from uvsopt.scenario import load_scenario
from uvsopt.sim.setup import build_world
from uvsopt.sweep import one_blas_thread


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
        c0 = time.process_time()
        p = plan(pb["target_db"], pb["obstacle_dbs"], pb["q0"], pb["s_goal"], world.robot.lower,
                 world.robot.upper, world.camera.image_size, settings, algorithm=algorithm,
                 time_limit=time_limit, rng=np.random.default_rng([seed, 2]))
        out[name] = {"solved": p.solved, "time": p.total_time, "status": p.status,
                     "cpu_time": time.process_time() - c0}
        if name == "UVSBiRRT":
            out[name]["q"] = np.asarray(p.q)
    oracle = runner.oracle_rrtconnect(world, pb["q0"], pb["q_goal"], settings, time_limit,
                                      exp["oracle_resolution"])
    # The search's CPU time, as its wall time: without the path simplification afterwards.
    out["oracle RRTConnect"] = {"solved": oracle["solved"], "time": oracle["planning_time_s"],
                                "status": oracle["status"],
                                "cpu_time": oracle["planning_cpu_time_s"]}
    return out


# The worker of --baseline-tree: reads seeds on stdin, plans each problem with the package it
# imported (the baseline tree's) and answers one JSON line per seed.
_WORKER = r"""
import json, sys, warnings
import numpy as np
warnings.simplefilter("ignore")
sys.path.insert(0, sys.argv[1] + "/benchmarks")
import bench_planner as bp
from uvsopt.planning.uvsbirrt import plan
from uvsopt.runners import planning as runner
from uvsopt.scenario import load_scenario
from uvsopt.sweep import one_blas_thread
import time
one_blas_thread().__enter__()
cfg = load_scenario(sys.argv[2])
exp = runner.experiment_settings(cfg)
settings = runner.planner_settings(cfg, exp)
print(json.dumps({"ready": True}), flush=True)
for line in sys.stdin:
    seed, time_limit, go = json.loads(line)
    if not go:
        pb = bp.problem(cfg, exp, seed)
        world = pb["world"]
        print(json.dumps({"built": seed}), flush=True)
        continue
    c0 = time.process_time()
    p = plan(pb["target_db"], pb["obstacle_dbs"], pb["q0"], pb["s_goal"], world.robot.lower,
             world.robot.upper, world.camera.image_size, settings, algorithm="uvsbirrt",
             time_limit=time_limit, rng=np.random.default_rng([seed, 2]))
    cpu = time.process_time() - c0
    print(json.dumps({"solved": bool(p.solved), "time": p.total_time, "status": p.status,
                      "cpu_time": cpu,
                      "q": np.asarray(p.q).tolist()}), flush=True)
"""


class BaselineTree:
    """A worker process planning with the package of another checkout (``--baseline-tree``)."""

    def __init__(self, tree: str, scenario: str) -> None:
        env = {**os.environ, "PYTHONPATH": str(Path(tree).resolve())}
        self.proc = subprocess.Popen([sys.executable, "-c", _WORKER, str(Path(tree).resolve()),
                                      scenario], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, env=env, cwd=str(Path(tree).resolve()))
        self._ask(None)

    def _ask(self, msg: Any) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        if msg is not None:
            self.proc.stdin.write(json.dumps(msg) + "\n")
            self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError("the --baseline-tree worker died")
        return json.loads(line)

    def build(self, seed: int) -> None:
        self._ask([seed, 0.0, False])

    def run(self, seed: int, time_limit: float) -> dict[str, Any]:
        return self._ask([seed, time_limit, True])

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait(timeout=60)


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
    with one_blas_thread():
        return _main(argv)


def _main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 problems, 5 s limits")
    parser.add_argument("--problems", type=int, default=None)
    parser.add_argument("--scenario", default="planning_wam4")
    parser.add_argument("--out", help="write the results as JSON to this file")
    parser.add_argument("--baseline-tree", help="also time the UVSBiRRT of this checkout "
                        "(an earlier commit) on the same problems")
    args = parser.parse_args(argv)
    n = args.problems or (2 if args.quick else 20)
    time_limit = 5.0 if args.quick else 10.0
    cfg = load_scenario(args.scenario)
    exp = runner.experiment_settings(cfg)
    per: dict[str, list[dict[str, Any]]] = {}
    t0 = time.perf_counter()
    pb = None
    old = BaselineTree(args.baseline_tree, args.scenario) if args.baseline_tree else None
    same_paths = 0
    for seed in range(n):
        pb = problem(cfg, exp, seed)
        if old is not None:
            old.build(seed)
        runs = run_planners(cfg, exp, pb, seed, time_limit)
        if old is not None:
            # Right after this process's UVSBiRRT, on the same problem.
            r_old = old.run(seed, time_limit)
            same_paths += int(np.array_equal(np.asarray(r_old.pop("q")),
                                             runs["UVSBiRRT"].pop("q")))
            runs["baseline tree UVSBiRRT"] = r_old
        else:
            runs["UVSBiRRT"].pop("q")
        for name, r in runs.items():
            per.setdefault(name, []).append(r)
    if old is not None:
        old.close()
    assert pb is not None
    t_pred, t_true = check_costs(cfg, exp, pb, 100 if args.quick else 300)

    def median_time(name: str) -> float:
        return float(np.median([r["time"] for r in per[name]]))

    def median_cpu(name: str) -> float:
        return float(np.median([r["cpu_time"] for r in per[name]]))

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
        # CPU seconds of the same calls (this process's, all threads; BLAS on one thread):
        # wall time on a loaded machine counts the other jobs' time slices too.
        row("uvsbirrt_planning_cpu_time", median_cpu("UVSBiRRT"), "s",
            "oracle_rrtconnect_planning_cpu_time", median_cpu("oracle RRTConnect")),
    ]
    if old is not None:
        results += [
            row("uvsbirrt_planning_time_vs_baseline_tree", median_time("UVSBiRRT"), "s",
                "baseline_tree_uvsbirrt_planning_time", median_time("baseline tree UVSBiRRT")),
            row("uvsbirrt_success_rate_vs_baseline_tree", rate("UVSBiRRT"), "fraction",
                "baseline_tree_uvsbirrt_success_rate", rate("baseline tree UVSBiRRT")),
            row("uvsbirrt_planning_cpu_time_vs_baseline_tree", median_cpu("UVSBiRRT"), "s",
                "baseline_tree_uvsbirrt_planning_cpu_time",
                median_cpu("baseline tree UVSBiRRT")),
        ]
    wall = time.perf_counter() - t0
    print(f"{args.scenario}: {n} problems, time limit {time_limit:g} s, {wall:.0f} s")
    if old is not None:
        print(f"  the baseline tree's UVSBiRRT planned the same path on {same_paths}/{n}")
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
                "baseline_tree": args.baseline_tree,
                "baseline_tree_identical_paths": same_paths if old is not None else None,
                "python": platform.python_version(), "machine": platform.machine(),
                "per_problem": per, "wall_time_s": wall}
        with open(args.out, "w") as fh:
            json.dump({"results": results, "meta": meta}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
