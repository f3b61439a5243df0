"""Speed of one closed-loop servo step with a 5,000-sample memory (the bar: 2 ms).

    python benchmarks/bench_loop.py [--quick] [--out bench_loop.json]

The system is the ``servo_occlusion_local`` scenario's: the 4-DOF WAM, four target points and a
tracked triangle (three vertices, its own memory), explored for 5,000 samples. Episodes of that
scenario (seeded goals) are servoed with the QP step; every step does all the method's work:
neighbour search, point-wise GM-IRLS on the target and on the obstacle (one batch), labelling
and replacement of outlier points, and the QP.

Measurements (medians over all steps of all episodes, seconds), each as a ratio against a
baseline timed in the same run on the same readings:

- ``loop_step``: a whole step as ``run_servo`` times it (estimate, law, guard), memory
  growing as in the scenario; baseline ``lls_pinv_step``: the bare numpy/scipy UVS step on the
  same readings -- ``cKDTree`` query of the same K, one least-squares affine fit of the target
  on the neighbours with every point tracked (LLS, no labelling), ``-lambda pinv(J) e``;
- ``memory_estimate``: the source's estimate alone (target and obstacle), against the same
  baseline; ``memory_estimate_separate``: the same with one fit per memory (what the batched
  fit saves), against ``memory_estimate``;
- ``qp_solve``: the CasADi solver call alone, and ``qp_step``: the whole ``QPServo.step``,
  against numpy's pinv law on the same step (``numpy_pinv_law``).

The bars: ``loop_step`` <= 2 ms, ``qp_solve`` <= 0.2 ms.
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
from uvsopt.runners.variants import build_memory, qp_settings
from uvsopt.scenario import load_scenario
from uvsopt.sim.setup import build_world, task_goal
from uvsopt.sim.world import SimulatedSystem

SCENARIO = "servo_occlusion_local"


class Recorder:
    """Wraps a law: records every step's inputs and the QP's solve time."""

    def __init__(self, law: Any) -> None:
        self.law, self.steps, self.solve = law, [], []

    def __call__(self, q: np.ndarray, s: np.ndarray, s_goal: np.ndarray, est: Any) -> Any:
        dq, info = self.law(q, s, s_goal, est)
        self.steps.append((q.copy(), s.copy(), s_goal, est))
        if info.qp_solve_time is not None:
            self.solve.append(info.qp_solve_time)
        return dq, info


def episodes(n: int, samples: int) -> dict[str, Any]:
    """Servo ``n`` seeded episodes; return step times, QP solve times and the readings."""
    cfg = load_scenario(SCENARIO, {"database.samples": samples})
    world, q0 = build_world(cfg)
    ctl, task = cfg["controller"], cfg["task"]
    rng = np.random.default_rng(4)
    target_db, obstacle_dbs, _ = build_memory(cfg, world, q0, rng, progress=False)
    step_times, solve, readings = [], [], []
    for seed in range(n):
        g_rng = np.random.default_rng(seed)
        q_goal = task_goal(world, q0, task, g_rng)
        s_goal = world.read(q_goal, g_rng, outliers=False).s
        system = SimulatedSystem(world, q0, rng=np.random.default_rng([seed, 1]))
        source = MemorySource(target_db.copy(), [db.copy() for db in obstacle_dbs],
                              k=ctl["k"], estimator="gm", grow=True)
        servo = QPServo(world.n_joints, world.n_features, world.robot.lower, world.robot.upper,
                        world.camera.image_size, obstacle_sizes=world.obstacle_sizes,
                        settings=qp_settings(ctl))
        law = Recorder(qp_law(servo))
        res = run_servo(system, system, s_goal, source, law,
                        LoopSettings(max_steps=ctl["max_steps"], tol_px=ctl["tol_px"],
                                     settle_steps=ctl["settle_steps"]),
                        q_limits=(world.robot.lower, world.robot.upper))
        step_times.extend(res.step_time[:-1])  # the last entry only checks convergence
        solve.extend(law.solve)
        # The obstacle reading of each step, as the memory passed it on (inliers unchanged).
        readings.extend((q, s, sg, est.s_obstacles) for q, s, sg, est in law.steps)
    return {"cfg": cfg, "world": world, "target_db": target_db, "obstacle_dbs": obstacle_dbs,
            "step": np.array(step_times), "solve": np.array(solve), "readings": readings}


def time_estimates(data: dict[str, Any], repeat: int, batched: bool) -> np.ndarray:
    """Median-able times of the memory estimate alone on the recorded readings."""
    ctl = data["cfg"]["controller"]
    times = []
    for _ in range(repeat):
        source = MemorySource(data["target_db"].copy(), [db.copy() for db in data["obstacle_dbs"]],
                              k=ctl["k"], estimator="gm", grow=False)
        if not batched:
            source._aligned = False  # force one fit per memory
        for q, s, _, so in data["readings"]:
            t0 = time.perf_counter()
            source.estimate(q, s, so)
            times.append(time.perf_counter() - t0)
    return np.array(times)


def time_baseline(data: dict[str, Any], repeat: int) -> np.ndarray:
    """The bare UVS step: kd-tree query, one LLS affine fit, pinv law."""
    ctl = data["cfg"]["controller"]
    db = data["target_db"]
    Q, S = np.array(db.q), np.array(db.s)
    tree = cKDTree(Q)
    k, lam = ctl["k"], ctl["gain"]
    times = []
    for _ in range(repeat):
        for q, s, s_goal, _ in data["readings"]:
            t0 = time.perf_counter()
            _, idx = tree.query(q, k)
            Y = S[idx]
            rows = np.isfinite(Y).all(axis=1)  # samples with an untracked point are dropped
            X = np.hstack([Q[idx[rows]] - q, np.ones((int(rows.sum()), 1))])
            coef = np.linalg.lstsq(X, Y[rows], rcond=None)[0]
            J = coef[:-1].T
            dq = -lam * np.linalg.pinv(J) @ (s - s_goal)
            times.append(time.perf_counter() - t0)
    assert dq.shape == q.shape
    return np.array(times)


def time_qp(data: dict[str, Any], repeat: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """QP step and solve times, and numpy's pinv law, on estimates of the recorded readings."""
    ctl, world = data["cfg"]["controller"], data["world"]
    source = MemorySource(data["target_db"].copy(), [db.copy() for db in data["obstacle_dbs"]],
                          k=ctl["k"], estimator="gm", grow=False)
    problems = [(q, s, sg, source.estimate(q, s, so)) for q, s, sg, so in data["readings"]]
    servo = QPServo(world.n_joints, world.n_features, world.robot.lower, world.robot.upper,
                    world.camera.image_size, obstacle_sizes=world.obstacle_sizes,
                    settings=qp_settings(ctl))
    step, solve, pinv = [], [], []
    for _ in range(repeat):
        for q, _s, sg, est in problems:
            t0 = time.perf_counter()
            res = servo.step(q, est.s, sg, est.J, s_obstacles=list(est.s_obstacles),
                             J_obstacles=list(est.J_obstacles))
            step.append(time.perf_counter() - t0)
            solve.append(res.solve_time)
            t0 = time.perf_counter()
            dq = -ctl["gain"] * np.linalg.pinv(est.J) @ (est.s - sg)
            pinv.append(time.perf_counter() - t0)
    assert dq.shape == q.shape
    return np.array(step), np.array(solve), np.array(pinv)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer episodes and repeats")
    parser.add_argument("--out", help="write the results as JSON to this file")
    args = parser.parse_args(argv)
    n_episodes, repeat = (2, 1) if args.quick else (6, 3)
    data = episodes(n_episodes, 5000)
    base = float(np.median(time_baseline(data, repeat)))
    est_batched = float(np.median(time_estimates(data, repeat, batched=True)))
    est_separate = float(np.median(time_estimates(data, repeat, batched=False)))
    qp_step, qp_solve, pinv = (float(np.median(x)) for x in time_qp(data, repeat))
    loop_step = float(np.median(data["step"]))
    loop_solve = float(np.median(data["solve"]))

    def row(name: str, value: float, baseline: str, baseline_value: float) -> dict[str, Any]:
        return {"name": name, "value": value, "unit": "s", "baseline": baseline,
                "baseline_value": baseline_value, "ratio": value / baseline_value}

    results = [
        row("loop_step", loop_step, "lls_pinv_step", base),
        row("memory_estimate", est_batched, "lls_pinv_step", base),
        row("memory_estimate_separate", est_separate, "memory_estimate", est_batched),
        row("qp_step", qp_step, "numpy_pinv_law", pinv),
        row("qp_solve", qp_solve, "numpy_pinv_law", pinv),
        row("qp_solve_in_loop", loop_solve, "numpy_pinv_law", pinv),
    ]
    rest = loop_step - est_batched - qp_step
    print(f"{len(data['step'])} loop steps in {n_episodes} episodes, 5,000-sample memory, "
          f"K = {data['cfg']['controller']['k']}")
    print(f"{'measurement':<26} {'value':>10} {'baseline':>22} {'ratio':>7}")
    for r in results:
        print(f"{r['name']:<26} {r['value'] * 1e3:>7.3f} ms {r['baseline']:>15} "
              f"{r['baseline_value'] * 1e3:.3f} ms {r['ratio']:>6.1f}")
    print(f"loop step = estimate {est_batched * 1e3:.3f} + QP step {qp_step * 1e3:.3f} + rest "
          f"{rest * 1e3:.3f} ms (memory growth, law wrapper, guard, bookkeeping, and the cache "
          f"misses of running between simulator steps; replayed alone, bookkeeping and "
          f"wrapper are ~0.05 ms)")
    if args.out:
        meta = {"machine": platform.platform(), "python": platform.python_version(),
                "n_loop_steps": len(data["step"]), "episodes": n_episodes, "repeat": repeat,
                "p95_loop_step_s": float(np.percentile(data["step"], 95)),
                "rest_of_loop_step_s": rest}
        with open(args.out, "w") as fh:
            json.dump({"results": results, "meta": meta}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
