"""Diagnostic: is there a safe way to the goal once the new obstacle is placed? (sim side)

    python benchmarks/replan_feasibility.py SCENARIO [--seeds 20] [--first-seed 0]
        [--time 20] [--results sweep.json] [--out feasibility.json]

Each seed runs the scenario up to the step the simulator places the new obstacle on the first
plan's way (``experiment.place_on_plan``), then OMPL's RRTConnect searches ground truth
(``true_validity``: joint margin, FOV margin ``zeta_fov`` and every obstacle's occlusion margin
``zeta_vov``) inside the memory's explored box, from the joints at that step to the goal
joints, for ``--time`` seconds. A start already inside the occlusion margin is searched with
the margin it has (less 1 px) as well. What it tells: whether a run that did not reach the goal
had a way to it at all (not the method: the method sees readings only). ``--results`` adds the
method's outcome per seed from a ``sweep_replan.py`` output.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

import uvsopt.runners.planning as planning_runner
import uvsopt.runners.replanning as runner
from uvsopt.errors import ScenarioError
from uvsopt.run import jsonable
from uvsopt.scenario import load_scenario
from uvsopt.sim.world import World
from uvsopt.sweep import one_blas_thread


class _Placed(Exception):
    """Raised by the patched placement: the run stops there."""

    def __init__(self, world: World, q_now: np.ndarray, q_goal: np.ndarray,
                 info: dict[str, Any]) -> None:
        super().__init__("placed")
        self.world, self.q_now, self.q_goal, self.info = world, q_now, q_goal, info


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--time", type=float, default=20.0)
    p.add_argument("--results", type=Path, default=None)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    if args.time <= 0:
        raise SystemExit(f"--time must be > 0, got {args.time}")
    results = json.loads(args.results.read_text())["per_seed"] if args.results else {}
    original = runner.place_on_plan

    def place(world: Any, obstacle: Any, depth: float, plan_q: np.ndarray, fraction: float,
              q_start: np.ndarray, q_goal: np.ndarray, start_rotation: np.ndarray,
              **kwargs: Any) -> Any:
        # The scenario's own placement (its feasibility test, if it sets one, included).
        placed, info = original(world, obstacle, depth, plan_q, fraction, q_start, q_goal,
                                start_rotation, **kwargs)
        full = world.with_obstacles((*world.scene.obstacles, placed))
        raise _Placed(full, np.asarray(q_start, float).copy(), np.asarray(q_goal, float), info)

    runner.place_on_plan = place  # type: ignore[assignment]
    per_seed: dict[int, dict[str, Any]] = {}
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        cfg = load_scenario(args.scenario, ["experiment.baseline=false"])
        exp = runner.experiment_settings(cfg)
        if not exp["place_on_plan"] > 0:
            raise SystemExit(f"{args.scenario}: experiment.place_on_plan is 0 (nothing placed)")
        ctl = cfg["controller"]
        with tempfile.TemporaryDirectory() as tmp, one_blas_thread():
            try:
                runner.run(cfg, seed=seed, out_dir=Path(tmp), figures=False)
            except _Placed as placed:
                got = placed
            except ScenarioError as err:
                raise SystemExit(f"{args.scenario}: {err}") from None
            else:
                per_seed[seed] = {"placed": False}
                print(f"seed {seed}: no placement (no first plan?)", flush=True)
                continue
        world = got.world
        _, q0 = runner.changing_world(cfg)[:2]
        lo, hi = planning_runner.explored_box(cfg, world, q0)
        start = world.ground_truth(got.q_now)
        zeta = float(ctl["zeta_vov"])
        start_margin = float(start.occlusion_margin_px)
        row: dict[str, Any] = {"placed": True, **got.info, "start_margin_px": start_margin}
        for name, z in (("full", zeta), ("start_margin", min(zeta, start_margin - 1.0))):
            if name == "start_margin" and start_margin >= zeta:
                continue
            res = planning_runner.rrtconnect_in_box(
                world, got.q_now, got.q_goal, lo, hi, ctl["zeta_fov"], z, ctl["joint_margin"],
                args.time, 0.01, simplify=False, seed=seed)
            row[f"{name}_solved"] = res["solved"]
            row[f"{name}_time_s"] = res["planning_time_s"]
            row[f"{name}_zeta_px"] = z
        feasible = row.get("full_solved") or row.get("start_margin_solved", False)
        row["feasible"] = bool(feasible)
        method = results.get(str(seed))
        if method is not None:
            row["method_success"] = method["success"]
            row["method_status"] = method["status"]
        per_seed[seed] = row
        print(f"seed {seed}: feasible={row['feasible']} start margin {start_margin:.1f} px"
              + (f", method {row['method_status']} success={row['method_success']}"
                 if method is not None else ""), flush=True)
    rows = [r for r in per_seed.values() if r.get("placed")]
    summary = {"scenario": args.scenario, "time_s": args.time,
               "seeds": list(per_seed), "placed": len(rows),
               "feasible": sum(bool(r["feasible"]) for r in rows)}
    if results:
        summary["method_success"] = sum(bool(r.get("method_success")) for r in rows)
        summary["method_success_on_feasible"] = sum(
            bool(r.get("method_success")) for r in rows if r["feasible"])
    out = {**summary, "per_seed": per_seed}
    if args.out:
        args.out.write_text(json.dumps(jsonable(out), indent=1))
    print(json.dumps(jsonable(summary), indent=1))


if __name__ == "__main__":
    main()
