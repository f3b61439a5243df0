"""Acceptance sweep of a servo scenario: every controller variant over N seeds.

    python benchmarks/sweep_servo.py SCENARIO [--seeds 20] [--first-seed 0] [--jobs 2]
                                     [--set key=value ...] [--out sweep.json]

Each seed runs the scenario's runner once (every variant on the same world, goal, memory and
noise, judged by ground truth) without figures. The table gives, per variant:

- ``success``: the loop's own status ``converged``, final true RMS image error < 1 px, no
  contact (occlusion, FOV exit, joint limit) and, for a QP variant, no step whose true margin
  is below 10 px - 3 tracker sigma (:func:`uvsopt.runners.judge.judge_servo`);
- ``margin_viol``: seeds with a step whose true FOV or occlusion margin is below that bound;
- ``guard_clip``: steps (summed over seeds) whose requested step the loop's guard clipped to
  the joint limits;
- ``reached``: final true RMS image error < 1 px (whatever happened on the way);
- ``fov_viol``: seeds where a true point left the image (min FOV margin < 0);
- ``below_zeta``: seeds where the true FOV margin went below ``zeta - 3 noise`` (``--zeta``,
  10 px by default: the source's safety distance, docs/method.md, whatever the controller's
  own setting);
- ``occluded``: seeds with a truly occluded target point (occluded_steps > 0);
- ``occ_below``: seeds whose true occlusion margin went below ``zeta - 3 noise``;
- ``min_fov`` / ``min_occ``: the smallest true margins over all seeds (px);
- ``soft``: QP steps that needed slack, summed over seeds; median steps and step time;
- ``events``: seeds in which the QP law recorded a constraint event (a target point lost
  where the image motion puts it across a limit).

``--out`` writes the per-seed metrics and the table as JSON. Step times of a parallel sweep
are inflated by the workers sharing the cores (``--jobs 1``, or ``bench_loop.py``, for timing).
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
    """All variants of one seed: ``{variant: metrics}`` (first the reported method)."""
    from uvsopt.runners.servo import run

    cfg = load_scenario(scenario, list(overrides))
    with tempfile.TemporaryDirectory() as tmp, one_blas_thread():
        metrics = run(cfg, seed=seed, out_dir=Path(tmp), figures=False)
    out = {metrics["variant"]: {k: v for k, v in metrics.items() if k != "baselines"}}
    out.update(metrics.get("baselines", {}))
    return out


def table(per_seed: dict[int, dict[str, dict[str, Any]]], zeta_fov: float, zeta_vov: float,
          noise: float) -> dict[str, dict[str, Any]]:
    """Acceptance counts per variant (see the module docstring)."""
    variants = next(iter(per_seed.values())).keys()
    rows: dict[str, dict[str, Any]] = {}
    for v in variants:
        ms = [per_seed[s][v] for s in sorted(per_seed)]
        occ = [m["min_occlusion_margin_px"] for m in ms if m["min_occlusion_margin_px"] is not None]
        rows[v] = {
            "seeds": len(ms),
            "success": sum(bool(m["success"]) for m in ms),
            "reached": sum(m["final_image_error_px"] < 1.0 for m in ms),
            "fov_viol": sum(m["min_fov_margin_px"] < 0 for m in ms),
            "below_zeta": sum(m["min_fov_margin_px"] < zeta_fov - 3 * noise for m in ms),
            "occluded": sum(m["occluded_steps"] > 0 for m in ms),
            "occ_below": sum(x < zeta_vov - 3 * noise for x in occ),
            "min_fov": float(min(m["min_fov_margin_px"] for m in ms)),
            "min_occ": float(min(occ)) if occ else None,
            "soft": int(sum(m["qp_infeasible_steps"] for m in ms)),
            "events": sum(m.get("constraint_events", 0) > 0 for m in ms),
            "margin_viol": sum(m["margin_violation_steps"] > 0 for m in ms),
            "margin_violation_steps": int(sum(m["margin_violation_steps"] for m in ms)),
            "guard_clip": int(sum(m["guard_clipped_steps"] for m in ms)),
            "median_steps": float(np.median([m["steps"] for m in ms])),
            "median_step_ms": float(np.median([m["median_step_time_ms"] for m in ms])),
            "statuses": {s: sum(m["status"] == s for m in ms)
                         for s in sorted({m["status"] for m in ms})},
        }
    return rows


def format_table(rows: dict[str, dict[str, Any]]) -> str:
    cols = ["seeds", "success", "reached", "fov_viol", "below_zeta", "occluded", "occ_below",
            "margin_viol", "guard_clip", "min_fov", "min_occ", "soft", "events", "median_steps",
            "median_step_ms"]
    width = max(len(v) for v in rows) + 2
    w = {c: max(8, len(c) + 1) for c in cols}
    lines = ["variant".ljust(width) + "".join(f"{c:>{w[c]}}" for c in cols) + "  statuses"]
    for v, r in rows.items():
        cells = []
        for c in cols:
            x = r[c]
            cells.append(f"{'-':>{w[c]}}" if x is None else f"{x:>{w[c]}.1f}"
                         if isinstance(x, float) else f"{x:>{w[c]}}")
        stat = ", ".join(f"{k} {n}" for k, n in r["statuses"].items())
        lines.append(v.ljust(width) + "".join(cells) + "  " + stat)
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=2, help="worker processes (1: in this process)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--per-seed", action="store_true", help="also print one line per seed")
    p.add_argument("--zeta", type=float, default=10.0,
                   help="the safety distance the judge checks (px; the source: 10)")
    args = p.parse_args(argv)
    cfg = load_scenario(args.scenario, args.set)  # fail fast on a bad scenario or override
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    t0 = time.perf_counter()
    per_seed: dict[int, dict[str, dict[str, Any]]] = {}
    if args.jobs == 1:
        for s in seeds:
            per_seed[s] = run_seed(args.scenario, args.set, s)
    else:
        with concurrent.futures.ProcessPoolExecutor(args.jobs) as pool:
            futures = {pool.submit(run_seed, args.scenario, args.set, s): s for s in seeds}
            for f in concurrent.futures.as_completed(futures):
                per_seed[futures[f]] = f.result()
    wall = time.perf_counter() - t0
    per_seed = dict(sorted(per_seed.items()))
    rows = table(per_seed, args.zeta, args.zeta, cfg["tracker"]["noise_px"])
    print(f"{cfg['name']}: seeds {seeds[0]}..{seeds[-1]}, {wall:.1f} s"
          + (f", overrides {args.set}" if args.set else ""))
    print(format_table(rows))
    if args.per_seed:
        for s, res in per_seed.items():
            cells = [f"{v}: {m['status']} err {m['final_image_error_px']:.2f} fov "
                     f"{m['min_fov_margin_px']:.1f} occ {m['min_occlusion_margin_px'] or 0:.1f} "
                     f"({m['occluded_steps']})" for v, m in res.items()]
            print(f"  seed {s:3d}  " + " | ".join(cells))
    if args.out is not None:
        args.out.write_text(json.dumps(jsonable({
            "scenario": cfg["name"], "overrides": args.set, "seeds": seeds, "wall_time_s": wall,
            "table": rows, "per_seed": per_seed,
        }), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
