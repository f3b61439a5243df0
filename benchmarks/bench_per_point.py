"""Time ``local_estimate_per_point`` against ``local_estimate`` on the same E5 queries.

    python benchmarks/bench_per_point.py [--radius 0.3] [--queries 100] [--rounds 5]
        [--model auto]

The queries and pools are those of E5 (``outlier_replacement``, seed 1000, K = 100, pool
10 K), clean readings. Each round times every query with both calls in turn (CPU time), so
both see the same machine load; the best round of each is kept. Reported: ms per query of
each, their ratio, the ratio on the queries with and without a widened point, and the share
of widened points.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from uvsopt.estimation import local_estimate, local_estimate_per_point, point_neighbourhoods
from uvsopt.runners.jacobian import draw_trials, experiment_settings
from uvsopt.scenario import load_scenario
from uvsopt.sim.explore import explore
from uvsopt.sim.setup import build_world

K = 100


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=0.3)
    ap.add_argument("--queries", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--model", default="auto")
    a = ap.parse_args()
    cfg = load_scenario("outlier_replacement", [f"experiment.trials={a.queries}",
                                                f"experiment.radius={a.radius}"])
    exp = experiment_settings(cfg)
    world, q0 = build_world(cfg)
    ex = explore(world, q0, exp["radius"], exp["samples"],
                 joint_noise=cfg["robot"]["joint_noise"], rng=np.random.default_rng([1000, 7]))
    db, _ = ex.databases()
    trials = draw_trials(world, db, q0, exp, K, 1000, False, pool=10 * K)
    widened = np.array([point_neighbourhoods(t.s_nb, K)[1].any() for t in trials])
    share = float(np.mean([point_neighbourhoods(t.s_nb, K)[1].mean() for t in trials]))
    best_shared = np.full(len(trials), np.inf)
    best_pp = np.full(len(trials), np.inf)
    for _ in range(a.rounds):
        for i, t in enumerate(trials):
            c0 = time.process_time()
            local_estimate(t.q, t.s, t.q_nb[:K], t.s_nb[:K], model=a.model)
            c1 = time.process_time()
            local_estimate_per_point(t.q, t.s, t.q_nb, t.s_nb, K, model=a.model)
            c2 = time.process_time()
            best_shared[i] = min(best_shared[i], c1 - c0)
            best_pp[i] = min(best_pp[i], c2 - c1)
    out = {
        "radius": a.radius, "queries": len(trials), "model": a.model,
        "queries_with_a_widened_point": int(widened.sum()),
        "widened_point_share": share,
        "shared_ms": 1e3 * best_shared.mean(), "per_point_ms": 1e3 * best_pp.mean(),
        "ratio": best_pp.sum() / best_shared.sum(),
        "ratio_widened": (best_pp[widened].sum() / best_shared[widened].sum()
                          if widened.any() else None),
        "ratio_not_widened": (best_pp[~widened].sum() / best_shared[~widened].sum()
                              if (~widened).any() else None),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
