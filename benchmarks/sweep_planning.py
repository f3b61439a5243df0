"""Acceptance sweep of a planning scenario over N seeds: UVSBiRRT + QP and its peers.

    python benchmarks/sweep_planning.py SCENARIO [--seeds 50] [--first-seed 0] [--jobs 2]
        [--outliers 0.2] [--set key=value ...] [--out sweep.json] [--per-seed]

Each seed runs the planning runner once without figures: a random start/goal pair whose
straight image path covers a target point, the direct servo baselines, UVSBiRRT + QP, and the
planner comparisons (single-tree UVSRRT, oracle RRTConnect), all judged by ground truth.
``--outliers F`` runs the same seeds a second time with a fraction F of the database samples
corrupted (types 1-3, docs/method.md section 4) and reports both.

The table (one block per database condition):

- ``planning``: seeds whose plan was found; ``time`` the median planning time (s: goal
  estimation, robust estimates of the samples the search touched, search and shortcuts);
- ``success``: plan found, the servo's own status ``converged``, goal image reached (< 1 px
  RMS, truth) with no occluded step, no step whose true FOV or occlusion margin is below
  10 px - 3 tracker sigma (``margin_violation_steps``), no joint-limit violation;
- ``occluded``, ``margin_violation``, ``jlim``, ``rms>=1``: seeds failing each criterion
  (``fov_below``: seeds whose true FOV margin went below zeta_fov - 2 px);
- ``goals_drawn`` and the refusals per goal filter (``refused_goals_obstacle_view``,
  ``refused_goals_oracle``): ``--set experiment.solvable_goals=false`` turns the oracle filter
  off (every drawn goal with the obstacle in view is run and counted);
- ``guard_clipped_steps``: steps whose requested step the loop's guard clipped to the limits;
- ``goal_err``: median over seeds of the goal-state estimate error, per joint (deg);
- the direct servo baselines: seeds where they occluded the target, and where they succeeded;
- the planner comparisons: solved seeds and median planning time.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import sys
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
    """The metrics of one seed (baselines included)."""
    from uvsopt.runners.planning import run

    cfg = load_scenario(scenario, list(overrides))
    with tempfile.TemporaryDirectory() as tmp, one_blas_thread():
        return run(cfg, seed=seed, out_dir=Path(tmp), figures=False)


def _median(xs: Sequence[float]) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.median(xs)) if xs else None


def summary(per_seed: dict[int, dict[str, Any]], zeta_fov: float) -> dict[str, Any]:
    """Acceptance counts and medians over seeds (see the module docstring)."""
    ms = [per_seed[s] for s in sorted(per_seed)]
    n = len(ms)
    errs = [m["goal_estimate_error_per_joint_deg"] for m in ms
            if m.get("goal_estimate_error_per_joint_deg") is not None]
    out: dict[str, Any] = {
        "seeds": n,
        "planning_solved": sum(bool(m["planning_solved"]) for m in ms),
        "median_planning_time_s": _median([m["planning_time_s"] for m in ms]),
        "max_planning_time_s": float(max(m["planning_time_s"] for m in ms)),
        "success": sum(bool(m["success"]) for m in ms),
        "occluded": sum(m["occluded_steps"] > 0 for m in ms),
        "fov_below": sum(m["min_fov_margin_px"] < zeta_fov - 2.0 for m in ms),
        "margin_violation": sum(m["margin_violation_steps"] > 0 for m in ms),
        "margin_violation_steps": sum(m["margin_violation_steps"] for m in ms),
        "guard_clipped_steps": sum(m["guard_clipped_steps"] for m in ms),
        "goals_drawn": sum(1 + m["refused_goals"] for m in ms),
        "refused_goals_obstacle_view": sum(m["refused_goals_obstacle_view"] for m in ms),
        "refused_goals_oracle": sum(m["refused_goals_oracle"] for m in ms),
        "jlim": sum(m["joint_limit_violations"] > 0 for m in ms),
        "rms_ge_1": sum(not m["final_image_error_px"] < 1.0 for m in ms),
        "min_fov_margin_px": float(min(m["min_fov_margin_px"] for m in ms)),
        "min_occlusion_margin_px": min(
            (m["min_occlusion_margin_px"] for m in ms if m["min_occlusion_margin_px"] is not None),
            default=None,
        ),
        "median_final_rms_px": _median([m["final_image_error_px"] for m in ms]),
        "median_steps": _median([m["steps"] for m in ms]),
        "median_tree_nodes": _median([m["tree_nodes"] for m in ms]),
        "median_waypoints": _median([m["waypoints"] for m in ms]),
        "goal_error_median_per_joint_deg": (np.median(np.array(errs), axis=0).tolist()
                                            if errs else None),
        "goal_error_median_max_joint_deg": _median([float(np.max(e)) for e in errs]),
        "statuses": _counts(m["status"] for m in ms),
        "planning_statuses": _counts(m["planning_status"] for m in ms),
        # Starts predicted inside a margin: how the recovery ended, and what it took.
        "recovery_statuses": _counts(m.get("recovery_status", "not_needed") for m in ms),
        "median_recovery_steps": _median([m["recovery_steps"] for m in ms
                                          if m.get("recovery_status") == "recovered"]),
        "median_recovery_motion_rad": _median([m["recovery_motion_rad"] for m in ms
                                               if m.get("recovery_status") == "recovered"]),
        "recovery_final_predicted_min_occlusion_margin_px": [
            m.get("recovery_final_predicted_min_occlusion_margin_px") for m in ms
            if m.get("recovery_status") == "recovered"],
        "camera_perturbation_redraws": sum(m.get("camera_perturbation_redraws", 0)
                                           for m in ms),
        "baselines": {},
    }
    names = list(ms[0].get("baselines", {}))
    for name in names:
        bs = [m["baselines"][name] for m in ms]
        if name.startswith("direct"):
            out["baselines"][name] = {
                "occluded": sum(b["occluded_steps"] > 0 for b in bs),
                "success": sum(bool(b["success"]) for b in bs),
                "statuses": _counts(b["status"] for b in bs),
            }
        else:
            solved = [bool(b.get("solved", b.get("planning_solved"))) for b in bs]
            out["baselines"][name] = {
                "solved": sum(solved),
                "median_planning_time_s": _median([b["planning_time_s"] for b in bs]),
                "median_time_solved_s": _median([b["planning_time_s"]
                                                 for b, ok in zip(bs, solved, strict=True)
                                                 if ok]),
                "path_truly_occluded": sum((b.get("path_true_occluded_states") or 0) > 0
                                           for b in bs),
            }
    out["uvsbirrt_path_truly_occluded"] = sum((m.get("path_true_occluded_states") or 0) > 0
                                              for m in ms)
    return out


def _counts(items: Any) -> dict[str, int]:
    out: dict[str, int] = {}
    for x in items:
        out[str(x)] = out.get(str(x), 0) + 1
    return dict(sorted(out.items()))


def format_summary(label: str, s: dict[str, Any]) -> str:
    n = s["seeds"]

    def f(x: Any, nd: int = 2) -> str:
        return "-" if x is None else f"{x:.{nd}f}"

    lines = [
        f"{label}: {n} seeds",
        f"  UVSBiRRT + QP  planning {s['planning_solved']}/{n}, median time "
        f"{f(s['median_planning_time_s'])} s (max {f(s['max_planning_time_s'])} s), "
        f"tree nodes {f(s['median_tree_nodes'], 0)}, waypoints {f(s['median_waypoints'], 0)}",
        f"                 success {s['success']}/{n}; failing: occluded {s['occluded']}, "
        f"margin < bound {s['margin_violation']}, jlim {s['jlim']}, rms >= 1 px "
        f"{s['rms_ge_1']}; guard-clipped steps {s['guard_clipped_steps']}; goals drawn "
        f"{s['goals_drawn']}, refused (obstacle view / oracle) "
        f"{s['refused_goals_obstacle_view']} / {s['refused_goals_oracle']}; "
        f"min fov {f(s['min_fov_margin_px'], 1)} px, min occlusion "
        f"{f(s['min_occlusion_margin_px'], 1)} px, median final rms "
        f"{f(s['median_final_rms_px'], 2)} px, median steps {f(s['median_steps'], 0)}",
        "                 goal estimate error, median per joint "
        + ("-" if s["goal_error_median_per_joint_deg"] is None else
           "[" + ", ".join(f"{x:.2f}" for x in s["goal_error_median_per_joint_deg"]) + "] deg")
        + f"; statuses {s['statuses']}; planning {s['planning_statuses']}",
        f"                 planned path truly occluded (dense check) in "
        f"{s['uvsbirrt_path_truly_occluded']} seeds",
    ]
    for name, b in s["baselines"].items():
        if "occluded" in b:
            lines.append(f"  {name:<14} occluded the target {b['occluded']}/{n}, success "
                         f"{b['success']}/{n}, statuses {b['statuses']}")
        else:
            lines.append(f"  {name:<14} solved {b['solved']}/{n}, median time "
                         f"{f(b['median_planning_time_s'])} s (solved only "
                         f"{f(b['median_time_solved_s'])} s), path truly occluded "
                         f"{b['path_truly_occluded']}")
    return "\n".join(lines)


def sweep(scenario: str, overrides: Sequence[str], seeds: Sequence[int],
          jobs: int, partial: Path | None = None) -> dict[int, dict[str, Any]]:
    """Every seed's metrics; with ``partial``, the seeds done so far are written there as each
    one ends (a sweep of minutes-long runs that is cut short keeps what it finished)."""
    per_seed: dict[int, dict[str, Any]] = {}

    def done(seed: int, m: dict[str, Any]) -> None:
        per_seed[seed] = m
        print(f"  done seed {seed}: {m['status']} (success {m['success']})", file=sys.stderr,
              flush=True)
        if partial is not None:
            partial.write_text(json.dumps(jsonable(dict(sorted(per_seed.items()))), indent=1))

    if jobs == 1:
        for s in seeds:
            done(s, run_seed(scenario, overrides, s))
    else:
        with concurrent.futures.ProcessPoolExecutor(jobs) as pool:
            futures = {pool.submit(run_seed, scenario, list(overrides), s): s for s in seeds}
            for fut in concurrent.futures.as_completed(futures):
                done(futures[fut], fut.result())
    return dict(sorted(per_seed.items()))


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario")
    p.add_argument("--seeds", type=int, default=50)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=2, help="worker processes (1: in this process)")
    p.add_argument("--outliers", type=float, default=None, metavar="F",
                   help="also run the same seeds with this fraction of outliers (types 1-3)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--per-seed", action="store_true", help="also print one line per seed")
    args = p.parse_args(argv)
    cfg = load_scenario(args.scenario, args.set)  # fail fast on a bad scenario or override
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    conditions = {"database as in the scenario": list(args.set)}
    if args.outliers is not None:
        conditions[f"{args.outliers:.0%} outliers (lost, offset, swap)"] = [
            *args.set, f"database.outlier_fraction={args.outliers}",
            'database.outlier_types=["lost","offset","swap"]',
        ]
    report: dict[str, Any] = {"scenario": cfg["name"], "overrides": args.set, "seeds": seeds,
                              "conditions": {}}
    for label, overrides in conditions.items():
        t0 = time.perf_counter()
        partial = (None if args.out is None
                   else args.out.with_name(args.out.stem + ".partial.json"))
        per_seed = sweep(args.scenario, overrides, seeds, args.jobs, partial)
        wall = time.perf_counter() - t0
        s = summary(per_seed, cfg["controller"]["zeta_fov"])
        print(format_summary(f"{cfg['name']}, {label} ({wall:.0f} s)", s))
        if args.per_seed:
            for seed, m in per_seed.items():
                b = m["baselines"]
                print(f"  seed {seed:3d}  {m['status']:<10} plan {m['planning_status']:<15} "
                      f"{m['planning_time_s']:.2f} s  rms {m['final_image_error_px']:.2f}  "
                      f"fov {m['min_fov_margin_px']:.1f}  occ "
                      f"{m['min_occlusion_margin_px'] or 0:.1f} ({m['occluded_steps']})  goal "
                      f"{m.get('goal_estimate_error_deg') or 0:.1f} deg | "
                      + " | ".join(f"{k}: {v.get('status', v.get('planning_status'))}"
                                   for k, v in b.items()))
        report["conditions"][label] = {"overrides": overrides, "wall_time_s": wall,
                                       "summary": s, "per_seed": per_seed}
    if args.out is not None:
        args.out.write_text(json.dumps(jsonable(report), indent=2) + "\n")
        args.out.with_name(args.out.stem + ".partial.json").unlink(missing_ok=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
