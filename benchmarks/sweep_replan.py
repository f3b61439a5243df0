"""Acceptance sweep of a re-planning scenario over N seeds: the method beside its baseline.

    python benchmarks/sweep_replan.py SCENARIO [--seeds 20] [--first-seed 1000] [--jobs 1]
        [--set key=value ...] [--out sweep.json]

Each seed runs the re-planning runner once without figures (:mod:`uvsopt.runners.replanning`):
UVSBiRRT plans on the memories, then the follower executes the plan while an obstacle with no
memory appears (or moves), once with re-planning (the method) and once as the scenario's
baseline (the plan kept with the QP only; for ``moving_obstacle`` the QP without ``ds/dt``),
both judged by ground truth. The summary, per follower:

- ``success``: the servo's own status ``converged`` and the truth agreeing (goal image < 1 px
  RMS, no occluded step, no step with a true margin below 10 - 3 sigma px);
- ``occluded_after_view``: seeds with a true occlusion from one frame after the obstacle was
  fully in view; ``violation_after_view``: seeds with a true occlusion margin below
  10 - 3 sigma px then; ``min_margin_after_view_px``: the smallest such margin over seeds;
- ``replanned`` / ``blocked``: seeds whose status says so; ``replans``: re-plans in all;
- ``median_replan_time_s``: median over every re-plan of every seed (its time limit counts for
  a re-plan that timed out), wall clock, and ``median_replan_cpu_s`` the same in CPU seconds
  of the follower's thread (on shared cores the wall clock counts the other processes);
  ``replans_by_method``: re-plans by what found the plan (or tried last: ``detour``, the
  local detour; ``repair``, a UVSBiRRT detour; ``full``, UVSBiRRT to the goal);
  ``median_delay_steps``: median steps from the detection of the
  obstacle (all vertices tracked) to the first new plan;
- ``placed_infeasible``: seeds whose placed obstacle passed no ground-truth test of a safe way
  to the goal (``experiment.placement_oracle_s``; such a run has no way to reach the goal);
- ``blocked_by_new_obstacle``: seeds that ended so, and ``blocked_claims_true`` those of them
  where the goal truly was within ``zeta_vov`` of a new obstacle at the last step (its true
  occlusion margin there, ``goal_true_margin_at_end_px`` per seed).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.run import jsonable
from uvsopt.scenario import load_scenario
from uvsopt.sweep import one_blas_thread


def run_seed(scenario: str, overrides: Sequence[str], seed: int) -> dict[str, Any]:
    """The metrics of one seed (baseline included)."""
    from uvsopt.runners.replanning import run

    cfg = load_scenario(scenario, list(overrides))
    with tempfile.TemporaryDirectory() as tmp, one_blas_thread():
        return run(cfg, seed=seed, out_dir=Path(tmp), figures=False)


def _median(xs: Sequence[Any]) -> float | None:
    xs = [float(x) for x in xs if x is not None]
    return float(np.median(xs)) if xs else None


def summary(ms: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Counts and medians over seeds of one follower (see the module docstring)."""
    times = [t for m in ms for t in (m.get("replan_time_s") or [])]
    cpu = [t for m in ms for t in (m.get("replan_cpu_time_s") or [])]
    methods = [x for m in ms for x in (m.get("replan_methods") or [])]
    margins = [m.get("min_occlusion_margin_after_view_px") for m in ms]
    margins = [x for x in margins if x is not None]
    return {
        "seeds": len(ms),
        "success": sum(bool(m.get("success")) for m in ms),
        "occluded_after_view": sum((m.get("occluded_steps_after_view") or 0) > 0 for m in ms),
        "violation_after_view": sum((m.get("occlusion_violation_steps_after_view") or 0) > 0
                                    for m in ms),
        "margin_violation": sum((m.get("margin_violation_steps") or 0) > 0 for m in ms),
        "min_margin_after_view_px": float(min(margins)) if margins else None,
        "replanned": sum(m.get("replan_status") == "replanned" for m in ms),
        "blocked": sum(m.get("status") in ("blocked", "blocked_by_new_obstacle") for m in ms),
        "replans": int(sum(m.get("replans") or 0 for m in ms)),
        "median_replan_time_s": _median(times),
        "max_replan_time_s": float(max(times)) if times else None,
        "median_replan_cpu_s": _median(cpu),
        "max_replan_cpu_s": float(max(cpu)) if cpu else None,
        "replans_by_method": {k: methods.count(k) for k in sorted(set(methods))},
        "median_delay_steps": _median([m.get("detection_to_new_plan_steps") for m in ms]),
        "median_exploration_steps": _median([m.get("exploration_steps") for m in ms]),
        "placed_infeasible": sum(m.get("placed_feasible") is False
                                 and (m.get("placement_checks") or 0) > 0 for m in ms),
        "blocked_by_new_obstacle": sum(m.get("status") == "blocked_by_new_obstacle"
                                       for m in ms),
        "blocked_claims_true": sum(m.get("blocked_claim_true") is True for m in ms),
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=1000)
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--set", action="append", default=[], dest="overrides")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    t0 = time.perf_counter()
    per_seed: dict[int, dict[str, Any]] = {}
    with concurrent.futures.ProcessPoolExecutor(max_workers=args.jobs) as ex:
        futures = {ex.submit(run_seed, args.scenario, args.overrides, s): s for s in seeds}
        for fut in concurrent.futures.as_completed(futures):
            s = futures[fut]
            per_seed[s] = fut.result()
            print(f"seed {s}: {per_seed[s].get('status')} success={per_seed[s].get('success')}",
                  flush=True)
    ms = [per_seed[s] for s in seeds]
    base = [m["baselines"]["baseline"] for m in ms if "baselines" in m]
    out = {
        "scenario": args.scenario, "seeds": seeds, "overrides": args.overrides,
        "method": summary(ms), "baseline": summary(base) if base else None,
        "wall_time_s": time.perf_counter() - t0,
        "per_seed": {str(s): per_seed[s] for s in seeds},
    }
    text = json.dumps(jsonable(out), indent=1)
    if args.out is not None:
        args.out.write_text(text)
    print(json.dumps(jsonable({k: out[k] for k in ("scenario", "method", "baseline")}),
                     indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
