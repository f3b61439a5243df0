"""Speed of one closed-loop servo step, measured as the scenarios run it (the bar: 2 ms).

    python benchmarks/bench_loop.py [--quick] [--seeds N] [--first-seed S] [--out bench_loop.json]
        [--baseline CHECKOUT]

The step is timed where the scenarios time it: ``run_servo`` measures each step (estimate,
law, guard and bookkeeping) in wall and CPU seconds, and the runners report the median of a
run's steps as ``median_step_time_ms`` / ``median_step_cpu_time_ms``. This script runs the
scenarios' own runners, unchanged, on ``--seeds`` seeds:

- ``servo_outliers`` (E8): a 5,000-sample memory that grows, 30 % of the frames with a lost
  point (read as zeros) from step 60 -- the labelling and replacement path --, GM-IRLS + QP;
- ``occlusion_demo`` (the flagship): the UVSBiRRT plan followed by the QP servo with the
  triangle's occlusion constraints, its own memory estimated in the same batch as the
  target's (the direct-servo and planner baselines are switched off: they do not run in the
  method's loop).

Measurements, each as a ratio against a baseline timed in the same run on the same readings:

- ``loop_step <scenario>``: the median over the runs of their median step (what the scenario
  reports), wall clock, and ``loop_step_cpu <scenario>`` in the loop thread's CPU time (what a
  loaded machine does not inflate); ``loop_step`` is the larger of the two scenarios' wall
  medians (the bar's subject; ``benchmarks/compare_speed.py`` reads it);
- ``loop_step_pooled servo_outliers``: the median of all steps of all runs of the same code
  driven here step by step, with the step law recorded (a check that this script measures what
  the runner reports), against ``loop_step servo_outliers``;
- ``memory_estimate``: the memory source's estimate alone, ``qp_step``: the whole
  ``QPServo.step``, on the recorded readings; the rest of the step is the loop's own work;
- baseline ``lls_pinv_step``: the bare numpy/scipy UVS step on the same readings --
  ``cKDTree`` query of the same K, one least-squares affine fit on the neighbours with every
  point tracked (no labelling), ``-lambda pinv(J) e``.

``--baseline CHECKOUT`` (e.g. ``git worktree add /tmp/old <commit>``) times the scenario runs of
that checkout's code beside this one's: every seed's run in a fresh interpreter of each, the two
alternating seed by seed so that both see the same machine load (``loop_step_cpu <scenario>
vs baseline``: the median over the runs of their median CPU step, against the baseline's, and
the median of the per-seed ratios in the JSON). Both must have the same runners; a change that
alters the trajectories shows as different step counts (reported).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from uvsopt.control.loop import MemorySource, run_servo
from uvsopt.control.qp import QPServo
from uvsopt.runners import planning as planning_runner
from uvsopt.runners import servo as servo_runner
from uvsopt.runners.variants import build_memory, controller_for, qp_settings
from uvsopt.scenario import load_scenario
from uvsopt.sim.setup import build_world, goal_image, task_goal
from uvsopt.sim.world import SimulatedSystem

#: scenario -> (runner, overrides that only switch off what is not the method's loop)
SCENARIOS: dict[str, tuple[Any, dict[str, Any]]] = {
    "servo_outliers": (servo_runner, {"controller.variants": ["gm+qp"]}),
    "occlusion_demo": (planning_runner, {"experiment.baselines": [],
                                         "experiment.direct_variants": []}),
}


class Recorder:
    """Wraps a law: records every step's inputs."""

    def __init__(self, law: Any) -> None:
        self.law, self.steps = law, []

    def __call__(self, q: np.ndarray, s: np.ndarray, s_goal: np.ndarray, est: Any) -> Any:
        dq, info = self.law(q, s, s_goal, est)
        self.steps.append((q.copy(), s.copy(), s_goal, est))
        return dq, info


def scenario_runs(name: str, seeds: list[int]) -> dict[str, list[float]]:
    """Each seed's run of the scenario's runner: its reported median step, wall and CPU (s)."""
    runner, overrides = SCENARIOS[name]
    wall, cpu = [], []
    for seed in seeds:
        cfg = load_scenario(name, overrides)
        with tempfile.TemporaryDirectory() as tmp:
            m = runner.run(cfg, seed=seed, out_dir=Path(tmp), figures=False)
        if m.get("median_step_time_ms") is None:
            continue  # no servo step ran (no plan): nothing to time
        wall.append(m["median_step_time_ms"] * 1e-3)
        cpu.append(m["median_step_cpu_time_ms"] * 1e-3)
    return {"wall": wall, "cpu": cpu}


def _worker(name: str, seed: int) -> None:
    """One seed's run in this interpreter (whichever checkout it imports), as JSON on stdout."""
    runner, overrides = SCENARIOS[name]
    cfg = load_scenario(name, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        m = runner.run(cfg, seed=seed, out_dir=Path(tmp), figures=False)
    print(json.dumps({k: m.get(k) for k in ("median_step_time_ms", "median_step_cpu_time_ms",
                                            "steps", "status", "success")}))


def _run_in(checkout: Path | None, name: str, seed: int) -> dict[str, Any]:
    """:func:`_worker` in a fresh interpreter importing ``checkout`` (None: this one)."""
    env = dict(os.environ)
    root = checkout if checkout is not None else Path(__file__).resolve().parent.parent
    env["PYTHONPATH"] = str(root)
    out = subprocess.run([sys.executable, __file__, "--worker", name, str(seed)], env=env,
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def baseline_runs(checkout: Path, seeds: list[int]) -> dict[str, Any]:
    """Each scenario's runs in ``checkout`` and in this checkout, alternating seed by seed."""
    out: dict[str, Any] = {}
    for name in SCENARIOS:
        rows = []
        for seed in seeds:
            base, new = _run_in(checkout, name, seed), _run_in(None, name, seed)
            rows.append({"seed": seed, "baseline": base, "new": new})
        out[name] = rows
    return out


def driven_runs(seeds: list[int]) -> dict[str, Any]:
    """``servo_outliers`` driven as its runner drives it, the law recorded: steps and readings."""
    steps, readings = [], []
    cfg = load_scenario("servo_outliers", SCENARIOS["servo_outliers"][1])
    for seed in seeds:
        # The servo runner's own sequence of draws: world, goal, goal image, memory, system.
        rng = np.random.default_rng(seed)
        world, q0 = build_world(cfg)
        q_goal = task_goal(world, q0, cfg["task"], rng)
        s_goal = goal_image(world, q_goal, cfg["task"], rng)
        target_db, obstacle_dbs, _ = build_memory(cfg, world, q0, rng, progress=False)
        system = SimulatedSystem(world, q0, rng=np.random.default_rng([seed, 1]),
                                 joint_noise=cfg["robot"]["joint_noise"],
                                 outlier_start_step=cfg["tracker"]["outlier_start_step"])
        source, law, settings, _ = controller_for(cfg, world, system, "gm+qp",
                                                  (target_db, obstacle_dbs))
        rec = Recorder(law)
        res = run_servo(system, system, s_goal, source, rec, settings,
                        q_limits=(world.robot.lower, world.robot.upper))
        steps.extend(res.step_time)
        readings.extend(rec.steps)
    return {"cfg": cfg, "world": world, "target_db": target_db, "obstacle_dbs": obstacle_dbs,
            "step": np.array(steps), "readings": readings}


def time_estimates(data: dict[str, Any], repeat: int) -> np.ndarray:
    """Times of the memory estimate alone on the recorded readings (no growth)."""
    ctl = data["cfg"]["controller"]
    times = []
    for _ in range(repeat):
        source = MemorySource(data["target_db"].copy(), [db.copy() for db in data["obstacle_dbs"]],
                              k=ctl["k"], estimator="gm", grow=False)
        for q, s, _, est in data["readings"]:
            t0 = time.perf_counter()
            source.estimate(q, s, est.s_obstacles)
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
            e = np.nan_to_num(s - s_goal)
            dq = -lam * np.linalg.pinv(J) @ e
            times.append(time.perf_counter() - t0)
    assert dq.shape == q.shape
    return np.array(times)


def time_qp(data: dict[str, Any], repeat: int) -> np.ndarray:
    """Whole ``QPServo.step`` times on the recorded estimates."""
    ctl, world = data["cfg"]["controller"], data["world"]
    servo = QPServo(world.n_joints, world.n_features, world.robot.lower, world.robot.upper,
                    world.camera.image_size, obstacle_sizes=world.obstacle_sizes,
                    settings=qp_settings(ctl))
    step = []
    for _ in range(repeat):
        for q, _s, sg, est in data["readings"]:
            t0 = time.perf_counter()
            servo.step(q, est.s, sg, est.J, s_obstacles=list(est.s_obstacles),
                       J_obstacles=list(est.J_obstacles))
            step.append(time.perf_counter() - t0)
    return np.array(step)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one seed, one repeat")
    parser.add_argument("--seeds", type=int, default=None, help="runs per scenario (default 6)")
    parser.add_argument("--first-seed", type=int, default=1000)
    parser.add_argument("--out", help="write the results as JSON to this file")
    parser.add_argument("--baseline", type=Path, default=None,
                        help="another checkout whose scenario runs are timed beside these")
    parser.add_argument("--worker", nargs=2, metavar=("SCENARIO", "SEED"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        _worker(args.worker[0], int(args.worker[1]))
        return 0
    n = args.seeds or (1 if args.quick else 6)
    repeat = 1 if args.quick else 3
    seeds = list(range(args.first_seed, args.first_seed + n))
    if args.baseline is not None:
        return compare_to(args.baseline, seeds, args.out)

    runs = {name: scenario_runs(name, seeds) for name in SCENARIOS}
    data = driven_runs(seeds)
    base = float(np.median(time_baseline(data, repeat)))
    est = float(np.median(time_estimates(data, repeat)))
    qp_step = float(np.median(time_qp(data, repeat)))
    pooled = float(np.median(data["step"]))
    medians = {name: (float(np.median(r["wall"])), float(np.median(r["cpu"])))
               for name, r in runs.items()}
    loop_step = max(w for w, _ in medians.values())

    def row(name: str, value: float, baseline: str, baseline_value: float) -> dict[str, Any]:
        return {"name": name, "value": value, "unit": "s", "baseline": baseline,
                "baseline_value": baseline_value, "ratio": value / baseline_value}

    results = [row("loop_step", loop_step, "lls_pinv_step", base)]
    for name, (w, c) in medians.items():
        results += [row(f"loop_step {name}", w, "lls_pinv_step", base),
                    row(f"loop_step_cpu {name}", c, "lls_pinv_step", base)]
    results += [
        row("loop_step_pooled servo_outliers", pooled, "loop_step servo_outliers",
            medians["servo_outliers"][0]),
        row("memory_estimate", est, "lls_pinv_step", base),
        row("qp_step", qp_step, "lls_pinv_step", base),
    ]
    print(f"{len(seeds)} runs per scenario (seeds {seeds[0]}..{seeds[-1]}), "
          f"{len(data['step'])} driven steps")
    print(f"{'measurement':<34} {'value':>10} {'baseline':>26} {'ratio':>7}")
    for r in results:
        print(f"{r['name']:<34} {r['value'] * 1e3:>7.3f} ms {r['baseline']:>19} "
              f"{r['baseline_value'] * 1e3:.3f} ms {r['ratio']:>6.2f}")
    rest = pooled - est - qp_step
    print(f"servo_outliers step = estimate {est * 1e3:.3f} + QP step {qp_step * 1e3:.3f} + "
          f"rest {rest * 1e3:.3f} ms (memory growth, law wrapper, guard, bookkeeping)")
    if args.out:
        meta = {"machine": platform.platform(), "python": platform.python_version(),
                "seeds": seeds, "repeat": repeat, "n_driven_steps": len(data["step"]),
                "per_run_median_step_s": runs,
                "p90_driven_step_s": float(np.percentile(data["step"], 90)),
                "rest_of_loop_step_s": rest}
        with open(args.out, "w") as fh:
            json.dump({"results": results, "meta": meta}, fh, indent=2)
    return 0


def compare_to(checkout: Path, seeds: list[int], out: str | None) -> int:
    """``--baseline``: this checkout's scenario runs against ``checkout``'s, seed by seed."""
    runs = baseline_runs(checkout, seeds)
    results = []
    print(f"{len(seeds)} runs per scenario (seeds {seeds[0]}..{seeds[-1]}), each in a fresh "
          f"interpreter, alternating with the baseline {checkout}")
    print(f"{'measurement':<44} {'value':>10} {'baseline':>10} {'ratio':>6} {'per-seed':>9}")
    for name, rows in runs.items():
        rows = [r for r in rows if r["new"]["median_step_cpu_time_ms"] is not None
                and r["baseline"]["median_step_cpu_time_ms"] is not None]
        same = sum(r["new"]["steps"] == r["baseline"]["steps"] for r in rows)
        for key, label in (("median_step_cpu_time_ms", "loop_step_cpu"),
                           ("median_step_time_ms", "loop_step")):
            new = np.array([r["new"][key] for r in rows]) * 1e-3
            old = np.array([r["baseline"][key] for r in rows]) * 1e-3
            v, b = float(np.median(new)), float(np.median(old))
            results.append({"name": f"{label} {name} vs baseline", "value": v, "unit": "s",
                            "baseline": str(checkout), "baseline_value": b, "ratio": v / b,
                            "median_per_seed_ratio": float(np.median(new / old))})
            print(f"{results[-1]['name']:<44} {v * 1e3:>7.3f} ms {b * 1e3:>7.3f} ms "
                  f"{v / b:>6.3f} {results[-1]['median_per_seed_ratio']:>9.3f}")
        print(f"  {name}: {len(rows)} runs, {same} with the baseline's step count")
    if out:
        meta = {"machine": platform.platform(), "python": platform.python_version(),
                "seeds": seeds, "baseline": str(checkout), "runs": runs}
        with open(out, "w") as fh:
            json.dump({"results": results, "meta": meta}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
