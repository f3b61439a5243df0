"""Cost growth of the closed-loop servo step with the number of features M and joints N.

    python benchmarks/bench_loop_scaling.py [--quick] [--out bench_loop_scaling.json]

For M = 8, 16, 32 target features (4, 8, 16 points) and N = 4, 6, 7 joints, a smooth synthetic
visual-motor map (no simulator: the cost of a step does not depend on where the readings come
from) gives a 5,000-sample target memory and a tracked triangle's memory (6 features), explored
within +-0.2 rad with 0.5 px noise. Seeded episodes are servoed with ``run_servo``,
``MemorySource`` (K = 100, point-wise GM-IRLS on target and obstacle in one batch, replacement)
and the QP law, exactly as in the scenarios; a step is timed as ``run_servo`` times it.

Each size reports two ratios, both timed in the same run:

- ``loop_step M=.. N=..`` against the bare numpy/scipy UVS step on the same readings and the
  same memory (``cKDTree`` query, one LLS affine fit, ``-lambda pinv(J) e``), the baseline of
  ``bench_loop.py``;
- ``loop_step growth M=.. N=..`` against the loop step at M = 8, N = 4: how the cost grows.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from uvsopt.control.loop import LoopSettings, MemorySource, qp_law, run_servo
from uvsopt.control.qp import QPServo
from uvsopt.memory import VisualMotorDatabase

SIZES_M = (8, 16, 32)
SIZES_N = (4, 6, 7)
SAMPLES, K, RADIUS, NOISE_PX = 5000, 100, 0.2, 0.5
IMAGE = (640.0, 480.0)


class SmoothMap:
    """``s(q) = c + A q + B sin(2 q)`` px, for the points of a target or an obstacle."""

    def __init__(self, n_features: int, n_joints: int, rng: np.random.Generator,
                 box: tuple[float, float, float, float]) -> None:
        pts = n_features // 2
        u = rng.uniform(box[0], box[1], pts)
        v = rng.uniform(box[2], box[3], pts)
        self.c = np.column_stack([u, v]).ravel()
        self.A = rng.normal(0.0, 120.0 / np.sqrt(n_joints), (n_features, n_joints))
        self.B = rng.normal(0.0, 15.0 / np.sqrt(n_joints), (n_features, n_joints))

    def __call__(self, Q: np.ndarray) -> np.ndarray:
        Q = np.atleast_2d(Q)
        return self.c + Q @ self.A.T + np.sin(2.0 * Q) @ self.B.T


class Arm:
    """The arm and camera protocols over the two maps, with tracker noise."""

    def __init__(self, target: SmoothMap, obstacle: SmoothMap, q: np.ndarray,
                 rng: np.random.Generator) -> None:
        self.target, self.obstacle, self.q, self.rng = target, obstacle, q.copy(), rng

    def read_joints(self) -> np.ndarray:
        return self.q.copy()

    def command(self, dq: np.ndarray) -> None:
        self.q = self.q + dq

    def read_features(self) -> np.ndarray:
        s = self.target(self.q)[0]
        return s + self.rng.normal(0.0, NOISE_PX, s.shape)

    def read_obstacle_features(self) -> tuple[np.ndarray, ...]:
        so = self.obstacle(self.q)[0]
        return (so + self.rng.normal(0.0, NOISE_PX, so.shape),)


class Recorder:
    """Wraps a law and keeps each step's (q, s, s_goal) for the baseline."""

    def __init__(self, law: Any) -> None:
        self.law, self.steps = law, []

    def __call__(self, q: np.ndarray, s: np.ndarray, s_goal: np.ndarray, est: Any) -> Any:
        self.steps.append((q.copy(), s.copy(), s_goal))
        return self.law(q, s, s_goal, est)


def measure(M: int, N: int, episodes: int, steps: int, seed: int) -> dict[str, Any]:
    """Loop step times and the baseline's on the same readings, for one (M, N)."""
    rng = np.random.default_rng([seed, M, N])
    # The target fills the image's middle; the triangle sits in a corner, away from it (the
    # cost, not the avoidance, is measured: its rows are in every QP all the same).
    target = SmoothMap(M, N, rng, (200.0, 440.0, 150.0, 330.0))
    obstacle = SmoothMap(6, N, rng, (40.0, 90.0, 30.0, 70.0))
    Q = rng.uniform(-RADIUS, RADIUS, (SAMPLES, N))
    db_t, db_o = VisualMotorDatabase(N, M), VisualMotorDatabase(N, 6)
    db_t.extend(Q, target(Q) + rng.normal(0.0, NOISE_PX, (SAMPLES, M)))
    db_o.extend(Q, obstacle(Q) + rng.normal(0.0, NOISE_PX, (SAMPLES, 6)))
    lower, upper = np.full(N, -np.pi), np.full(N, np.pi)
    step_times, readings = [], []
    for e in range(episodes):
        q0 = rng.uniform(-0.05, 0.05, N)
        q_goal = rng.uniform(-0.1, 0.1, N)
        arm = Arm(target, obstacle, q0, np.random.default_rng([seed, M, N, e]))
        servo = QPServo(N, M, lower, upper, IMAGE, obstacle_sizes=[3])
        law = Recorder(qp_law(servo))
        source = MemorySource(db_t.copy(), [db_o.copy()], k=K, estimator="gm", grow=True)
        res = run_servo(arm, arm, target(q_goal)[0], source, law,
                        LoopSettings(max_steps=steps, tol_px=0.5, settle_steps=steps),
                        q_limits=(lower, upper))
        step_times.extend(res.step_time[:-1])  # the last entry only checks convergence
        readings.extend(law.steps)
    return {"step": np.array(step_times), "baseline": baseline(db_t, readings)}


def baseline(db: VisualMotorDatabase, readings: list[tuple[Any, ...]]) -> np.ndarray:
    """The bare UVS step on the recorded readings: kd-tree query, one LLS fit, pinv law."""
    Q, S = np.array(db.q), np.array(db.s)
    tree = cKDTree(Q)
    times = []
    for q, s, s_goal in readings:
        t0 = time.perf_counter()
        _, idx = tree.query(q, K)
        X = np.hstack([Q[idx] - q, np.ones((K, 1))])
        coef = np.linalg.lstsq(X, S[idx], rcond=None)[0]
        dq = -0.3 * np.linalg.pinv(coef[:-1].T) @ (s - s_goal)
        times.append(time.perf_counter() - t0)
    assert dq.shape == q.shape
    return np.array(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one short episode per size")
    parser.add_argument("--out", help="write the results as JSON to this file")
    args = parser.parse_args(argv)
    episodes, steps = (1, 25) if args.quick else (3, 60)
    table: dict[tuple[int, int], dict[str, float]] = {}
    for N in SIZES_N:
        for M in SIZES_M:
            data = measure(M, N, episodes, steps, seed=7)
            table[M, N] = {"step": float(np.median(data["step"])),
                           "baseline": float(np.median(data["baseline"])),
                           "n": int(len(data["step"]))}
    ref = table[SIZES_M[0], SIZES_N[0]]["step"]
    results = []
    for (M, N), t in table.items():
        results.append({"name": f"loop_step M={M} N={N}", "value": t["step"], "unit": "s",
                        "baseline": "lls_pinv_step", "baseline_value": t["baseline"],
                        "ratio": t["step"] / t["baseline"]})
    for (M, N), t in table.items():
        results.append({"name": f"loop_step growth M={M} N={N}", "value": t["step"], "unit": "s",
                        "baseline": f"loop_step M={SIZES_M[0]} N={SIZES_N[0]}",
                        "baseline_value": ref, "ratio": t["step"] / ref})
    print(f"loop step median (ms), 5,000-sample memories, K = {K}, target + 3-vertex obstacle")
    print(f"{'':>8}" + "".join(f"{f'M = {M}':>20}" for M in SIZES_M))
    for N in SIZES_N:
        cells = [f"{table[M, N]['step'] * 1e3:7.3f} ({table[M, N]['step'] / ref:4.2f}x)"
                 for M in SIZES_M]
        print(f"{f'N = {N}':>8}" + "".join(f"{c:>20}" for c in cells))
    print("(growth against M = 8, N = 4; the bare LLS + pinv step at the same sizes: "
          + ", ".join(f"{table[M, N]['baseline'] * 1e3:.3f}" for N in SIZES_N for M in SIZES_M)
          + " ms)")
    if args.out:
        meta = {"machine": platform.platform(), "python": platform.python_version(),
                "episodes": episodes, "steps": steps,
                "loop_steps": {f"M={M} N={N}": t["n"] for (M, N), t in table.items()}}
        with open(args.out, "w") as fh:
            json.dump({"results": results, "meta": meta}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
