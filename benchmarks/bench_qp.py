"""Speed of the QP servo step per CasADi plugin, against the unconstrained pseudo-inverse law.

    python benchmarks/bench_qp.py [--quick] [--out bench_qp.json]

The problem is the constrained servo's: N = 4 joints, M = 8 (four target points), one triangle
obstacle, so the QP has 4 + 20 variables and 20 soft image constraints. The step sequence is
recorded once by servoing (qpOASES) a smooth, mildly nonlinear visual-motor map from starts near the
image border and the obstacle toward goals beyond them, so that dampers engage and bind in many
steps; every plugin then re-solves the same sequence in the same order (warm starts included).

For each plugin it reports, as ratios against the numpy law ``dq = -lam pinv(J) e`` timed on the
same steps in the same run:

- ``qp_solve_<plugin>``: the median wall time of the solver call alone (``solve_time``; the bar
  is 0.2 ms);
- ``qp_step_<plugin>``: the median wall time of a whole ``QPServo.step`` (input checks, margins
  and gradients, assembly, solve, result);
- ``qp_loop_step_<plugin>``: the same step by the unchecked path the closed loop uses
  (``qp_law``: its inputs are the loop's own arrays);
- ``qp_robust_loop_step_qpoases``: the loop's step with robust dampers (``prediction_tol_px``
  > 0: N more variables and 2N more rows), every damper tightened by 20 px/rad.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from typing import Any

import numpy as np

from uvsopt.control.qp import SOLVERS, QPServo, QPSettings
from uvsopt.errors import SolverError

N, M = 4, 8
SIZE = (640.0, 480.0)
LOWER, UPPER = np.full(N, -2.0), np.full(N, 2.0)
TRIANGLE = np.array([365.0, 140.0, 400.0, 160.0, 345.0, 190.0])
LAM = QPSettings().lam


class SmoothMap:
    """``s(q) = s0 + J0 q + 30 sin(K q)`` (px): a known Jacobian that changes along the path."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.J0 = rng.normal(0.0, 80.0, (M, N))
        self.J0[:, 0] += np.tile([220.0, 0.0], M // 2)
        self.J0[:, 1] += np.tile([0.0, 220.0], M // 2)
        self.K = rng.normal(0.0, 0.5, (M, N))
        self.J_o = rng.normal(0.0, 60.0, (TRIANGLE.size, N))

    def s(self, s0: np.ndarray, q: np.ndarray) -> np.ndarray:
        return s0 + self.J0 @ q + 30.0 * np.sin(self.K @ q)

    def J(self, q: np.ndarray) -> np.ndarray:
        return self.J0 + 30.0 * np.cos(self.K @ q)[:, None] * self.K


def record_steps(n_episodes: int, steps: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    """Servo episodes with qpOASES; return every step's inputs."""
    vmap = SmoothMap(rng)
    servo = QPServo(N, M, LOWER, UPPER, SIZE, obstacle_sizes=(3,))
    problems = []
    for _ in range(n_episodes):
        s0 = np.array([35.0, 100.0, 300.0, 250.0, 320.0, 440.0, 420.0, 110.0])
        s0 = s0 + rng.normal(0.0, 5.0, M)
        s_goal = s0 + np.tile(rng.uniform([-90.0, 30.0], [-40.0, 90.0]), M // 2)
        q = np.zeros(N)
        for _ in range(steps):
            args = {
                "q": q.copy(), "s": vmap.s(s0, q), "s_goal": s_goal, "J": vmap.J(q),
                "s_obstacles": [TRIANGLE + vmap.J_o @ q], "J_obstacles": [vmap.J_o],
            }
            res = servo.step(args["q"], args["s"], args["s_goal"], args["J"],
                             s_obstacles=args["s_obstacles"], J_obstacles=args["J_obstacles"])
            args["n_active"] = int(res.active.sum())
            problems.append(args)
            q = q + res.dq
    return problems


def time_solver(solver: str, problems: list[dict[str, Any]], repeat: int,
                robust: bool = False) -> dict[str, Any]:
    settings = QPSettings(solver=solver, prediction_tol_px=3.0 if robust else 0.0)
    servo = QPServo(N, M, LOWER, UPPER, SIZE, obstacle_sizes=(3,), settings=settings)
    loop_servo = QPServo(N, M, LOWER, UPPER, SIZE, obstacle_sizes=(3,), settings=settings)
    r = np.full(len(servo.constraint_names), 20.0) if robust else None
    solve, step, loop, statuses = [], [], [], {}
    for _ in range(repeat):
        for p in problems:
            t0 = time.perf_counter()
            res = servo.step(p["q"], p["s"], p["s_goal"], p["J"],
                             s_obstacles=p["s_obstacles"], J_obstacles=p["J_obstacles"],
                             gradient_error=r)
            step.append(time.perf_counter() - t0)
            solve.append(res.solve_time)
            statuses[res.status] = statuses.get(res.status, 0) + 1
            t0 = time.perf_counter()
            loop_servo.step_unchecked(p["q"], p["s"], p["s_goal"], p["J"], p["s_obstacles"],
                                     p["J_obstacles"], r)
            loop.append(time.perf_counter() - t0)
    return {"solve": float(np.median(solve)), "step": float(np.median(step)),
            "loop_step": float(np.median(loop)),
            "p95_solve": float(np.percentile(solve, 95)), "statuses": statuses,
            "build": servo.build_time}


def time_pinv_law(problems: list[dict[str, Any]], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        for p in problems:
            t0 = time.perf_counter()
            dq = -LAM * np.linalg.pinv(p["J"]) @ (p["s"] - p["s_goal"])
            times.append(time.perf_counter() - t0)
    assert dq.shape == (N,)
    return float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer episodes and repeats")
    parser.add_argument("--out", help="write the results as JSON to this file")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(2010)
    n_episodes, repeat = (3, 2) if args.quick else (10, 5)
    problems = record_steps(n_episodes, 100, rng)
    engaged_share = float(np.mean([p["n_active"] > 0 for p in problems]))

    baseline = time_pinv_law(problems, repeat)
    results, extra = [], {}
    for solver in SOLVERS:
        try:
            t = time_solver(solver, problems, repeat)
        except SolverError as e:
            extra[solver] = f"not available: {e}"
            continue
        extra[solver] = {"statuses": t["statuses"], "p95_solve_s": t["p95_solve"],
                         "build_time_s": t["build"]}
        for kind in ("solve", "step", "loop_step"):
            results.append({
                "name": f"qp_{kind}_{solver}", "value": t[kind], "unit": "s",
                "baseline": "numpy_pinv_law", "baseline_value": baseline,
                "ratio": t[kind] / baseline,
            })
    t = time_solver("qpoases", problems, repeat, robust=True)
    extra["qpoases_robust"] = {"statuses": t["statuses"]}
    for kind in ("solve", "loop_step"):
        results.append({
            "name": f"qp_robust_{kind}_qpoases", "value": t[kind], "unit": "s",
            "baseline": "numpy_pinv_law", "baseline_value": baseline,
            "ratio": t[kind] / baseline,
        })

    print(f"{len(problems)} steps, {engaged_share:.0%} with a binding image constraint")
    print(f"{'measurement':<28} {'value':>10} {'baseline':>10} {'ratio':>7}")
    for r in results:
        print(f"{r['name']:<28} {r['value'] * 1e3:>7.3f} ms {r['baseline_value'] * 1e3:>7.3f} ms "
              f"{r['ratio']:>7.1f}")
    if args.out:
        meta = {"machine": platform.platform(), "python": platform.python_version(),
                "n_steps": len(problems), "repeat": repeat,
                "share_of_steps_with_binding_constraint": engaged_share, "solvers": extra}
        with open(args.out, "w") as fh:
            json.dump({"results": results, "meta": meta}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
