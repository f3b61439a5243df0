"""Sweep of the three-view (trifocal) scenarios over N seeds: the servo and its baselines.

    python benchmarks/sweep_trifocal.py SCENARIO [SCENARIO ...] [--seeds 10] [--first-seed 0]
        [--jobs 2] [--set key=value ...] [--no-baselines] [--out sweep.json]

Each seed runs the trifocal runner once without figures (the trifocal servo with tracker noise
and, where the scenario asks, noise-free, and the baselines). Per scenario and controller the
table counts:

- ``converged``: the servo's own status ``converged`` and the ground truth agrees (``success``:
  final pose within the bars, no target point out of the image on the way);
- ``at_budget``: the step budget ran out with the final pose within the bars
  (``within_bars_at_budget``): not a success, counted apart;
- ``failed``: every other run;
- the median final position / rotation error and steps, and the seeds with a step whose true
  FOV margin fell below 10 px - 3 tracker sigma (``margin_viol``; not required: the trifocal
  servo keeps no image margin);
- for the servo through ORB matches (``experiment.orb_servo``): the medians over seeds of the
  per-run median matches, inliers and transfer error against the truth, the largest transfer
  error, and the reported points of genuine task points more than 3 px from the truth.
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


def run_seed(scenario: str, overrides: Sequence[str], seed: int,
             baselines: bool = True) -> dict[str, Any]:
    """The metrics of one seed: ``{controller: metrics}`` (``trifocal`` first)."""
    from uvsopt.runners.trifocal_kind import run

    cfg = load_scenario(scenario, list(overrides))
    with tempfile.TemporaryDirectory() as tmp, one_blas_thread():
        m = run(cfg, seed=seed, out_dir=Path(tmp), figures=False, baselines=baselines)
    keep = {k: v for k, v in m.items() if k not in ("baselines", "noise_free")}
    out = {"trifocal": keep}
    if "noise_free" in m:
        out["trifocal, noise-free"] = m["noise_free"]
    out.update(m.get("baselines", {}))
    return out


def table(per_seed: dict[int, dict[str, dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Counts and medians per controller (see the module docstring)."""
    rows: dict[str, dict[str, Any]] = {}
    names = list(dict.fromkeys(k for res in per_seed.values() for k in res))
    for name in names:
        ms = [res[name] for res in per_seed.values() if name in res]
        conv = sum(bool(m["success"]) for m in ms)
        budget = sum(bool(m["within_bars_at_budget"]) for m in ms)
        rows[name] = {
            "seeds": len(ms),
            "converged": conv,
            "at_budget": budget,
            "failed": len(ms) - conv - budget,
            "within_bars": sum(bool(m["within_bars"]) for m in ms),
            "margin_viol": sum(m["margin_violation_steps"] > 0 for m in ms),
            "fov_exit": sum(m["fov_exit_steps"] > 0 for m in ms),
            "median_position_error_mm": float(np.median([m["final_position_error_m"]
                                                         for m in ms]) * 1e3),
            "median_rotation_error_deg": float(np.median([m["final_rotation_error_deg"]
                                                          for m in ms])),
            "median_steps": float(np.median([m["steps"] for m in ms])),
            "max_retreat_m": float(max(m["retreat_m"] for m in ms)),
            "statuses": {s: sum(m["status"] == s for m in ms)
                         for s in sorted({m["status"] for m in ms})},
        }
        if all("inliers_median" in m for m in ms):  # through ORB matches (orb_servo)
            def med(key: str, ms: list[dict[str, Any]] = ms) -> float | None:
                xs = [m[key] for m in ms if m.get(key) is not None]
                return float(np.median(xs)) if xs else None

            rows[name].update({
                "renderer": sorted({m["renderer"] for m in ms}),
                "median_task_points_genuine": med("task_points_genuine"),
                "median_task_points": med("task_points"),
                "median_matches": med("matches_median"),
                "median_inliers": med("inliers_median"),
                "min_inliers": float(min(m["inliers_min"] for m in ms)),
                "median_transfer_error_px": med("transfer_error_median_px"),
                "max_transfer_error_px": max((m["transfer_error_max_px"] for m in ms
                                              if m["transfer_error_max_px"] is not None),
                                             default=None),
                "median_tracked_error_px": med("tracked_error_median_px"),
                "genuine_outliers": int(sum(m["image_outliers_genuine"] for m in ms)),
                "median_frames": med("frames_rendered"),
            })
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenarios", nargs="+")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=2, help="worker processes (1: in this process)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--no-baselines", action="store_true",
                   help="the trifocal servo only (noisy and, where asked, noise-free)")
    args = p.parse_args(argv)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    report: dict[str, Any] = {"overrides": args.set, "seeds": seeds, "scenarios": {}}
    for name in args.scenarios:
        cfg = load_scenario(name, args.set)  # fail fast on a bad scenario or override
        t0 = time.perf_counter()
        per_seed: dict[int, dict[str, Any]] = {}
        if args.jobs == 1:
            for s in seeds:
                per_seed[s] = run_seed(name, args.set, s, not args.no_baselines)
        else:
            with concurrent.futures.ProcessPoolExecutor(args.jobs) as pool:
                futures = {pool.submit(run_seed, name, args.set, s, not args.no_baselines): s
                           for s in seeds}
                for f in concurrent.futures.as_completed(futures):
                    per_seed[futures[f]] = f.result()
        per_seed = dict(sorted(per_seed.items()))
        rows = table(per_seed)
        wall = time.perf_counter() - t0
        print(f"{cfg['name']}: seeds {seeds[0]}..{seeds[-1]}, {wall:.0f} s")
        for ctl, r in rows.items():
            print(f"  {ctl:<24} converged {r['converged']}/{r['seeds']}, at budget within the "
                  f"bars {r['at_budget']}, failed {r['failed']}; median "
                  f"{r['median_position_error_mm']:.2f} mm / "
                  f"{r['median_rotation_error_deg']:.3f} deg, {r['median_steps']:.0f} steps")
        report["scenarios"][cfg["name"]] = {"wall_time_s": wall, "table": rows,
                                            "per_seed": per_seed}
    if args.out is not None:
        args.out.write_text(json.dumps(jsonable(report), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
