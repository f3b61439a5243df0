"""Servo and plan-and-servo under camera latency and joint lag: latency-aware against blind.

    python benchmarks/sweep_timing.py [--scenarios servo_outliers servo_fov occlusion_demo]
                                      [--seeds 20] [--first-seed 1000] [--latency 2]
                                      [--lag 0.05] [--jobs 1] [--out timing.json]

Each scenario runs on every seed with ``timing.latency_frames`` and ``timing.joint_lag_s`` set,
once with the latency-aware controller (``timing.latency_aware=true``, the default) and once
latency-blind (``false``), on the same world, goal, memory and noise. Only the reported
method runs (the servo scenarios' first variant; a planning scenario's plan-and-servo without
its direct-servo and planner baselines). Per (scenario, controller) the table gives the seeds,
``success`` (the judge's: converged, true final error, no contact, no margin below
zeta - 3 sigma), ``margin_viol`` (seeds with a step whose true margin is below that bound),
the statuses, the median steps, stale and held steps (summed) and watchdog trips.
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

SCENARIOS = ("servo_outliers", "servo_fov", "occlusion_demo")
CONTROLLERS = {"latency-aware": "true", "latency-blind": "false"}


def overrides(scenario: str, latency: int, lag: float, aware: str) -> list[str]:
    """The ``--set`` overrides of one run."""
    out = [f"timing.latency_frames={latency}", f"timing.joint_lag_s={lag}",
           f"timing.latency_aware={aware}"]
    cfg = load_scenario(scenario)
    if cfg["kind"] == "planning":
        out += ["experiment.direct_variants=[]", "experiment.baselines=[]"]
    elif cfg["controller"]["variants"]:
        out.append(f'controller.variants=["{cfg["controller"]["variants"][0]}"]')
    return out


def run_one(scenario: str, sets: Sequence[str], seed: int) -> dict[str, Any]:
    """The reported method's metrics of one seed."""
    from uvsopt.runners import RUNNERS

    cfg = load_scenario(scenario, list(sets))
    with tempfile.TemporaryDirectory() as tmp, one_blas_thread():
        m = RUNNERS[cfg["kind"]](cfg, seed=seed, out_dir=Path(tmp), figures=False)
    return {k: v for k, v in m.items() if k != "baselines"}


def table(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts per (scenario, controller) of one sweep's runs."""
    ms = [r["metrics"] for r in runs]
    trips: dict[str, int] = {}
    for m in ms:
        for k, n in (m.get("watchdog_trips") or {}).items():
            trips[k] = trips.get(k, 0) + n
    return {
        "seeds": len(ms),
        "success": sum(bool(m["success"]) for m in ms),
        "margin_viol": sum(m["margin_violation_steps"] > 0 for m in ms),
        "occluded": sum(m.get("occluded_steps", 0) > 0 for m in ms),
        "median_steps": float(np.median([m["steps"] for m in ms])),
        "stale_steps": int(sum(m["timing"]["stale_steps"] for m in ms)),
        "held_steps": int(sum(m["timing"]["held_steps"] for m in ms)),
        "watchdog_trips": int(sum(trips.values())),
        "statuses": {s: sum(m["status"] == s for m in ms)
                     for s in sorted({m["status"] for m in ms})},
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=1000)
    p.add_argument("--latency", type=int, default=2, help="timing.latency_frames")
    p.add_argument("--lag", type=float, default=0.05, help="timing.joint_lag_s (s)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (1: in this process)")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    jobs = [(sc, name, overrides(sc, args.latency, args.lag, aware), s)
            for sc in args.scenarios for name, aware in CONTROLLERS.items() for s in seeds]
    t0 = time.perf_counter()
    results: list[dict[str, Any]] = []
    if args.jobs == 1:
        for sc, name, sets, s in jobs:
            results.append({"scenario": sc, "controller": name, "seed": s,
                            "metrics": run_one(sc, sets, s)})
    else:
        with concurrent.futures.ProcessPoolExecutor(args.jobs) as pool:
            futures = {pool.submit(run_one, sc, sets, s): (sc, name, s)
                       for sc, name, sets, s in jobs}
            for f in concurrent.futures.as_completed(futures):
                sc, name, s = futures[f]
                results.append({"scenario": sc, "controller": name, "seed": s,
                                "metrics": f.result()})
    wall = time.perf_counter() - t0
    results.sort(key=lambda r: (args.scenarios.index(r["scenario"]), r["controller"], r["seed"]))
    rows = {sc: {name: table([r for r in results if r["scenario"] == sc
                              and r["controller"] == name]) for name in CONTROLLERS}
            for sc in args.scenarios}
    print(f"latency {args.latency} frames, joint lag {args.lag} s, seeds {seeds[0]}..{seeds[-1]}"
          f", {wall:.0f} s")
    for sc, by in rows.items():
        for name, r in by.items():
            stat = ", ".join(f"{k} {n}" for k, n in r["statuses"].items())
            print(f"{sc:16s} {name:14s} success {r['success']:2d}/{r['seeds']}  margin_viol "
                  f"{r['margin_viol']}  steps {r['median_steps']:.0f}  stale {r['stale_steps']}"
                  f"  held {r['held_steps']}  trips {r['watchdog_trips']}  ({stat})")
    if args.out is not None:
        args.out.write_text(json.dumps(jsonable({
            "latency_frames": args.latency, "joint_lag_s": args.lag, "seeds": seeds,
            "wall_time_s": wall, "table": rows,
            "per_seed": [{"scenario": r["scenario"], "controller": r["controller"],
                          "seed": r["seed"], **{k: r["metrics"].get(k) for k in (
                              "success", "status", "steps", "margin_violation_steps",
                              "min_fov_margin_px", "min_occlusion_margin_px",
                              "final_image_error_px", "timing", "watchdog_trips")}}
                         for r in results],
        }), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
