"""Trace one re-planning run against the simulator's truth: where it went and why it stopped.

    python benchmarks/replan_trace.py SCENARIO SEED [--set key=value ...] [--rows 25] [--log]
        [--profile 30]

Runs the method only (``experiment.baseline=false``) and prints, at about ``--rows`` steps:
each obstacle's true occlusion margin (px; the obstacles with a memory first, then the new
one), the smallest true FOV margin, the image error to the goal (px RMS), the joint distance
to the goal joints, and how far the joints are from the plan being followed (the nearest
planned joints, and the joints of the planned image nearest the image seen). Then every
re-plan (step, status, method, seconds, why) and the steps with a true margin below the
judge's bound. ``--log`` also prints the follower's log of each re-plan (its search time and
UVSBiRRT iterations); ``--profile N`` runs it under cProfile and prints the N entries with the
most cumulative time. A diagnostic (sim side), not a result.
"""

from __future__ import annotations

import argparse
import bisect
import cProfile
import logging
import pstats
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

import uvsopt.runners.replanning as runner
from uvsopt.constraints import polygon_signed_distance
from uvsopt.scenario import load_scenario


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario")
    p.add_argument("seed", type=int)
    p.add_argument("--set", action="append", default=[], dest="overrides")
    p.add_argument("--rows", type=int, default=25)
    p.add_argument("--log", action="store_true")
    p.add_argument("--profile", type=int, default=0)
    args = p.parse_args()
    if args.log:
        logging.basicConfig(level=logging.WARNING, format="%(message)s")
        logging.getLogger("uvsopt.planning.replan").setLevel(logging.INFO)
    if args.rows < 1:
        raise SystemExit(f"--rows must be >= 1, got {args.rows}")
    cfg = load_scenario(args.scenario, ["experiment.baseline=false", *args.overrides])
    kept: dict[str, Any] = {}
    judge = runner.outcome_metrics

    def keep(world: Any, cfg: Any, res: Any, system: Any, q_goal: Any) -> dict[str, Any]:
        kept.update(world=world, res=res, system=system, q_goal=q_goal)
        return judge(world, cfg, res, system, q_goal)

    runner.outcome_metrics = keep  # type: ignore[assignment]
    profile = cProfile.Profile() if args.profile > 0 else None
    with tempfile.TemporaryDirectory() as tmp:
        if profile is not None:
            profile.enable()
        m = runner.run(cfg, seed=args.seed, out_dir=Path(tmp), figures=False)
        if profile is not None:
            profile.disable()
            pstats.Stats(profile).sort_stats("cumulative").print_stats(args.profile)
    print({k: m.get(k) for k in ("success", "status", "stop_reason", "placed_clearance_px",
                                 "replans", "steps")})
    system, world, res, q_goal = kept["system"], kept["world"], kept["res"], kept["q_goal"]
    s_goal_true = world.true_features(q_goal)

    def margins(q: np.ndarray, step: int) -> tuple[list[float], float]:
        scene, _ = system.scene_at(step)
        T = world.camera_pose(q)
        px = world.camera.project((scene.target - T[:3, 3]) @ T[:3, :3])
        occ = [float(np.min(polygon_signed_distance(
            px, world.camera.project((o.polygon - T[:3, 3]) @ T[:3, :3]))[0]))
            for o in scene.obstacles]
        return occ, float(world.camera.fov_margin(px).min())

    log = system.log
    n = len(log)
    solved = [e.step for e in res.events if e.status == "exact_solution"]
    for t in sorted({*range(0, n, max(1, n // args.rows)), n - 1}):
        q = log[t].q
        occ, fov = margins(q, t)
        err = float(np.sqrt(np.mean((log[t].s_true - s_goal_true) ** 2)))
        plan = res.plans[min(bisect.bisect_right(solved, t), len(res.plans) - 1)]
        dq = np.linalg.norm(plan.q - q, axis=1)
        ds = np.sqrt(np.mean((plan.s - log[t].s_true) ** 2, axis=1))
        j = int(np.argmin(ds))
        print(f"step {t}: margins {[round(x, 1) for x in occ]} px, fov {fov:.1f} px, "
              f"error {err:.1f} px, |q - q_goal| {np.linalg.norm(q - q_goal):.3f} rad; "
              f"plan: nearest joints {dq.min():.3f} rad, at the nearest image ({ds[j]:.1f} "
              f"px) {dq[j]:.3f} rad")
    print("goal margins", margins(q_goal, n - 1))
    for e in res.events:
        print(f"re-plan at step {e.step}: {e.status} by {e.method} ({e.planning_time:.3f} s):"
              f" {e.reason}")
    bound = m.get("margin_bound_px", 8.5)
    print("steps with a true margin below", bound, "px:",
          [t for t in range(n) if log[t].occlusion_margin_px < bound][:40])


if __name__ == "__main__":
    main()
