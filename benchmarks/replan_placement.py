"""Is the re-planning scenario's placed obstacle fair? A ground-truth path search per seed.

    python benchmarks/replan_placement.py SCENARIO [--seeds 20] [--first-seed 0]
        [--time-limit 10] [--out result.json]

Per seed, the world, memory and first plan are built as the re-planning runner builds them,
the new obstacle is placed as ``experiment.place_on_plan`` places it (clearances measured at
the start joints), and OMPL's RRTConnect with the simulator's validity checker (the oracle:
true features and margins; judging only) searches a path from the start to the goal joints
over the whole joint range, keeping ``zeta_vov`` (the method's margin) and, separately, the
judge's bound ``zeta_vov - 3 sigma`` (and, as a control, keeping ``zeta_vov`` without the
new obstacle); then the same two searches inside the joint ranges the memory covers (the
method plans nowhere else).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.runners import planning as planning_runner
from uvsopt.runners.replanning import (
    changing_world,
    experiment_settings,
    first_plan,
    place_on_plan,
    start_rotation,
)
from uvsopt.scenario import load_scenario
from uvsopt.sim.world import World


class BoxRobot:
    """The world's robot with its joint limits narrowed to a box (the memory's joint ranges):
    the oracle then searches only where the method can plan."""

    def __init__(self, robot: Any, lower: np.ndarray, upper: np.ndarray) -> None:
        self._robot = robot
        self.lower = np.maximum(robot.lower, lower)
        self.upper = np.minimum(robot.upper, upper)

    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> bool:
        return bool(self._robot.within_limits(q, margin) and np.all(q >= self.lower)
                    and np.all(q <= self.upper))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._robot, name)


def run_seed(scenario: str, seed: int, time_limit: float) -> dict[str, Any]:
    cfg = load_scenario(scenario)
    exp = experiment_settings(cfg)
    rng = np.random.default_rng(seed)
    full_world, q0, motions, world, dyn_idx = changing_world(cfg)
    dyn = full_world.scene.obstacles[dyn_idx[0]]
    fp = first_plan(cfg, exp, world, q0, seed, rng)
    q_goal, first, settings, target_db = fp.q_goal, fp.plan, fp.settings, fp.target_db
    out: dict[str, Any] = {"seed": seed, "first_plan": first.status}
    if not first.solved:
        return out
    table = cfg["obstacles"][dyn_idx[0]]
    depth = float(table["center"][2]) if table["frame"] == "start_camera" else 0.3
    placed, info = place_on_plan(world, dyn, depth, first.q, exp["place_on_plan"], q0, q_goal,
                                 start_rotation(cfg, world))
    out.update(info)
    w = world.with_obstacles((*world.scene.obstacles, placed))
    lo, hi = target_db.q.min(axis=0), target_db.q.max(axis=0)
    bound = settings.zeta_vov - 3.0 * float(cfg["tracker"]["noise_px"])
    r = planning_runner.oracle_rrtconnect(world, q0, q_goal, settings, time_limit, 0.01,
                                          seed=seed)
    out["oracle_without_new_obstacle"] = bool(r["solved"])
    for name, zeta in (("zeta", settings.zeta_vov), ("bound", bound)):
        s = dataclasses.replace(settings, zeta_vov=zeta)
        r = planning_runner.oracle_rrtconnect(w, q0, q_goal, s, time_limit, 0.01, seed=seed)
        out[f"oracle_{name}"] = bool(r["solved"])
        wb = World(BoxRobot(world.robot, lo, hi), world.camera, w.scene, mount=world.mount,
                   tracker=world.tracker)
        r = planning_runner.oracle_rrtconnect(wb, q0, q_goal, s, time_limit, 0.01, seed=seed)
        out[f"oracle_{name}_in_memory_box"] = bool(r["solved"])
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--time-limit", type=float, default=10.0)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    rows = []
    for s in range(args.first_seed, args.first_seed + args.seeds):
        r = run_seed(args.scenario, s, args.time_limit)
        rows.append(r)
        print(json.dumps(r), flush=True)
    keys = [k for k in rows[0] if k.startswith("oracle_")] if rows else []
    for k in keys:
        print(k, sum(bool(r.get(k)) for r in rows), "/", len(rows))
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
