"""Speed of the visual-motor database against bare scipy kd-trees.

For P stored samples (4 joints, 8 features, q uniform in the WAM's joint limits or along a
random exploration walk) it measures, as ratios against a baseline timed in the same run:

- a K=100 query through ``VisualMotorDatabase.neighbours`` against ``cKDTree.query`` on a tree
  over the same samples, with the brute-force buffer empty and with it full (the worst case);
- adding 10,000 new samples one ``add`` at a time (repeat checks and tree rebuilds included)
  against one ``cKDTree`` build of the final set;
- afterwards, the neighbours of random queries against a brute-force search (must all match).

Usage: ``python benchmarks/bench_memory.py [--quick] [--out results.json]``
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from uvsopt.memory import VisualMotorDatabase

N_JOINTS, N_FEATURES, K = 4, 8, 100
N_INSERT = 10_000
N_QUERIES = 1_000
N_CHECKS = 200
# Joint limits of the 4-DOF Barrett WAM (DESIGN.md), the range the exploration covers.
LOWER = np.array([-2.6, -2.0, -2.8, -0.9])
UPPER = np.array([2.6, 2.0, 2.8, 3.1])


def uniform_samples(n: int, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(LOWER, UPPER, (n, N_JOINTS))


def walk_samples(n: int, rng: np.random.Generator, step: float = 0.02) -> np.ndarray:
    """Readings along straight moves between random joint targets, as exploration records."""
    parts, q, total = [], rng.uniform(LOWER, UPPER), 0
    while total < n:
        target = rng.uniform(LOWER, UPPER)
        m = max(2, int(np.linalg.norm(target - q) / step))
        t = np.linspace(0.0, 1.0, m, endpoint=False)[:, None]
        parts.append(q + t * (target - q) + rng.normal(0.0, 1e-4, (m, N_JOINTS)))
        total += m
        q = target
    return np.concatenate(parts)[:n]


def features(Q: np.ndarray) -> np.ndarray:
    # Any smooth map will do: the database never looks at s when it searches.
    return 320.0 + 100.0 * np.sin(
        Q @ np.arange(1.0, 1.0 + N_JOINTS * N_FEATURES).reshape(N_JOINTS, N_FEATURES) / 10.0
    )


def best_time(fn: Callable[[], Any], repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def time_queries(db: VisualMotorDatabase, queries: np.ndarray, repeat: int) -> tuple[float, float]:
    """Per-query seconds for db.neighbours and for a bare cKDTree on the same samples."""
    bare = cKDTree(np.array(db.q))

    def ours() -> None:
        for q in queries:
            db.neighbours(q, K)

    def theirs() -> None:
        for q in queries:
            bare.query(q, k=K)

    t_ours, t_bare = np.inf, np.inf
    for _ in range(repeat):  # interleaved, so drifts in machine load hit both alike
        t_ours = min(t_ours, best_time(ours, 1))
        t_bare = min(t_bare, best_time(theirs, 1))
    return t_ours / len(queries), t_bare / len(queries)


def brute_force_mismatches(db: VisualMotorDatabase, queries: np.ndarray) -> int:
    Q = np.asarray(db.q)
    bad = 0
    for q in queries:
        idx, dist = db.neighbours(q, K)
        ref = np.sqrt(((Q - q) ** 2).sum(axis=1))
        want = np.argsort(ref)[:K]
        if set(idx.tolist()) != set(want.tolist()) or not np.allclose(
            dist, ref[want], rtol=0, atol=1e-12
        ):
            bad += 1
    return bad


def result(name: str, value: float, unit: str, baseline: str, baseline_value: float) -> dict:
    return {
        "name": name,
        "value": value,
        "unit": unit,
        "baseline": baseline,
        "baseline_value": baseline_value,
        "ratio": value / baseline_value if baseline_value else None,
    }


def bench_size(
    p: int, data: str, rng: np.random.Generator, repeat: int, buffer_size: int | None = None
) -> list[dict]:
    draw = uniform_samples if data == "uniform" else walk_samples
    Q = draw(p + N_INSERT, rng)
    S = features(Q)
    queries = draw(N_QUERIES, rng) + rng.normal(0.0, 0.01, (N_QUERIES, N_JOINTS))
    tag = f"P={p:.0e}".replace("e+0", "e") + f",{data}"
    kw = {} if buffer_size is None else {"buffer_size": buffer_size}
    out = []

    db = VisualMotorDatabase(N_JOINTS, N_FEATURES, **kw)
    db.extend(Q[:p], S[:p])
    t_ours, t_bare = time_queries(db, queries, repeat)
    out.append(result(f"query K=100, buffer empty ({tag})", t_ours, "s", "cKDTree.query", t_bare))

    # Worst case for a query: the buffer holds buffer_size samples, one short of a rebuild.
    full = db.copy()
    extra = draw(full.buffer_size, rng)
    for q in extra:
        full.add(q, features(q[None])[0])
    t_ours, t_bare = time_queries(full, queries, repeat)
    out.append(result(f"query K=100, buffer full ({tag})", t_ours, "s", "cKDTree.query", t_bare))

    t0 = time.perf_counter()
    accepted = sum(db.add(q, s) for q, s in zip(Q[p:], S[p:], strict=True))
    t_insert = time.perf_counter() - t0
    final = np.array(db.q)
    t_build = best_time(lambda: cKDTree(final), max(repeat, 3))
    out.append(
        result(
            f"add {N_INSERT} one by one ({tag}, {accepted} accepted)",
            t_insert,
            "s",
            "cKDTree build of the final set",
            t_build,
        )
    )
    bad = brute_force_mismatches(db, draw(N_CHECKS, rng))
    out.append(
        result(
            f"neighbours differing from brute force after the adds ({tag})",
            float(bad),
            "queries",
            "queries checked",
            float(N_CHECKS),
        )
    )
    return out


def _shown(value: float, r: dict) -> str:
    if r["unit"] != "s":
        return f"{value:>12g}"
    scale, unit = (1e6, "us") if r["baseline_value"] < 1e-3 else (1e3, "ms")
    return f"{value * scale:>9.1f} {unit}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="P = 5e3 and 1e5 only")
    parser.add_argument("--out", help="write the results as JSON to this file")
    args = parser.parse_args(argv)
    sizes = [5_000, 100_000] if args.quick else [5_000, 100_000, 1_000_000]
    repeat = 3 if args.quick else 5
    rng = np.random.default_rng(2012)
    results = []
    for p in sizes:
        for data in ("uniform", "walk"):
            results.extend(bench_size(p, data, rng, repeat))
    print(f"{'measurement':<68} {'value':>12} {'baseline':>12} {'ratio':>7}")
    for r in results:
        print(
            f"{r['name']:<68} {_shown(r['value'], r)} {_shown(r['baseline_value'], r)} "
            f"{r['ratio']:>7.2f}"
        )
    if args.out:
        meta = {
            "machine": platform.platform(),
            "python": platform.python_version(),
            "buffer_size": VisualMotorDatabase(N_JOINTS, N_FEATURES).buffer_size,
        }
        with open(args.out, "w") as fh:
            json.dump({"results": results, "meta": meta}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
