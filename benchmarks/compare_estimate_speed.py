"""Time ``local_estimate`` (one query) and ``local_estimate_batch`` of two checkouts in one run.

    git worktree add /tmp/old <commit>
    python benchmarks/compare_estimate_speed.py /tmp/old [--new .] [--also /tmp/mid]
        [--queries 50] [--rounds 5] [--refit]

The neighbourhoods are those of E5 (``outlier_replacement``, ±0.1 rad, K = 100, seed 1000),
built once with the new checkout's simulator. Then each checkout's ``uvsopt.estimation`` is
imported in turn (the other one's modules dropped) and timed, alternating round by round so both
see the same machine load; CPU time, the best round of each. Reported: ms per query and queries
per second of the batch, for the old checkout's default, the new one's default and the new one
with ``model="auto"`` (and with ``--refit``, ``curvature="refit"``, the servo memory's default),
and the ratios to the old default. ``--also`` adds further checkouts
(e.g. an intermediate commit), each timed with ``model="auto"``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def _drop_uvsopt() -> None:
    for name in [n for n in sys.modules if n == "uvsopt" or n.startswith("uvsopt.")]:
        del sys.modules[name]


def _load(root: Path) -> Any:
    _drop_uvsopt()
    sys.path.insert(0, str(root))
    try:
        return importlib.import_module("uvsopt.estimation.outliers")
    finally:
        sys.path.pop(0)


def neighbourhoods(root: Path, n: int) -> list[tuple[np.ndarray, ...]]:
    """(q, s, q_nb, s_nb) of ``n`` E5 queries, as plain arrays."""
    _drop_uvsopt()
    sys.path.insert(0, str(root))
    try:
        from uvsopt.runners.jacobian import draw_trials, experiment_settings
        from uvsopt.scenario import load_scenario
        from uvsopt.sim.explore import explore
        from uvsopt.sim.setup import build_world

        cfg = load_scenario("outlier_replacement", [f"experiment.trials={n}"])
        exp = experiment_settings(cfg)
        world, q0 = build_world(cfg)
        ex = explore(world, q0, exp["radius"], exp["samples"],
                     joint_noise=cfg["robot"]["joint_noise"], rng=np.random.default_rng([1000, 7]))
        db, _ = ex.databases()
        trials = draw_trials(world, db, q0, exp, 100, 1000, False)
        return [(t.q, t.s, t.q_nb[:100], t.s_nb[:100]) for t in trials]
    finally:
        sys.path.pop(0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old", type=Path)
    p.add_argument("--new", type=Path, default=Path(__file__).resolve().parent.parent)
    p.add_argument("--queries", type=int, default=50)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--also", type=Path, action="append", default=[],
                   help="another checkout to time with model='auto' (repeatable)")
    p.add_argument("--refit", action="store_true",
                   help="also time the new checkout with curvature='refit'")
    args = p.parse_args(argv)
    nbs = neighbourhoods(args.new, args.queries)
    mods = {"old": _load(args.old), "new": _load(args.new)}
    cases = {"old default": ("old", {}), "new default": ("new", {}),
             "new model=auto": ("new", {"model": "auto"})}
    if args.refit:  # the servo's memory default: the first-order fit with the curvature refit
        cases["new curvature=refit"] = ("new", {"curvature": "refit"})
    for i, root in enumerate(args.also):
        mods[f"also{i}"] = _load(root)
        cases[f"{root.name} model=auto"] = (f"also{i}", {"model": "auto"})
    reps = 20
    Q = np.array([n[0] for n in nbs] * reps)
    S = np.array([n[1] for n in nbs] * reps)
    Qn = np.array([n[2] for n in nbs] * reps)
    Sn = np.array([n[3] for n in nbs] * reps)
    one: dict[str, list[float]] = {k: [] for k in cases}
    batch: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.rounds):
        for name, (which, kw) in cases.items():
            mod = mods[which]
            t0 = time.process_time()
            for q, s, q_nb, s_nb in nbs:
                mod.local_estimate(q, s, q_nb, s_nb, **kw)
            one[name].append((time.process_time() - t0) / len(nbs))
            t0 = time.process_time()
            mod.local_estimate_batch(Q, S, Qn, Sn, **kw)
            batch[name].append((time.process_time() - t0) / len(Q))
    base1, baseb = min(one["old default"]), min(batch["old default"])
    for name in cases:
        t1, tb = min(one[name]), min(batch[name])
        print(f"{name:22s} single {t1 * 1e3:.3f} ms ({t1 / base1:.2f} x)   "
              f"batch {1 / tb:,.0f} queries/s ({tb / baseb:.2f} x the time)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
