"""Prediction error of a new obstacle's image: the projective transfer beside the linear model.

    python benchmarks/bench_obstacle_prediction.py [SCENARIO] [--seeds 5] [--first-seed 0]
        [--walk 0] [--out result.json]

Per seed, the scenario's world and memory are built as the re-planning runner builds them; the
obstacle with no memory stands where its table puts it (in view at the start). The decision
side's readings (tracker noise of the scenario) are the start, the exploratory motion (each
joint ``+delta`` and back) and ``--walk`` further steps of 0.01 rad along a random direction;
both models (:class:`uvsopt.planning.obstacle_model.ObstacleModel`, with the runner's settings,
and :class:`uvsopt.planning.projective_model.ProjectiveObstacleModel`) learn from them. Their
predictions of the obstacle's vertices at joints 0.05-0.3 rad from the last reading (random
directions, within the memory) are compared with the simulator's true projections (ground
truth is used here only, to judge). ``projective_true_known`` is the projective model given the
simulator's images of the known points instead of the memory's: what the transfer does when
the memory's error is left out; ``memory_target`` and ``memory_known_obstacles`` are the
memory's own errors there (largest over the target's points, over the known obstacles'
vertices; not predicted: a vertex the memory predicts nothing for). Printed: per distance,
the median and 90th percentile over seeds and directions of the largest vertex error (px),
and how many states were not predicted (for the projective model: the memory's images of
fewer than 6 known points there).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from uvsopt.planning.camera_field import CameraFieldSettings
from uvsopt.planning.obstacle_model import ObstacleModel, ObstacleModelSettings
from uvsopt.planning.projective_model import (
    FieldObstacleModel,
    ProjectiveObstacleModel,
    memory_known_points,
)
from uvsopt.planning.replan import ReplanSettings
from uvsopt.projective import project
from uvsopt.runners.replanning import (
    changing_world,
    experiment_settings,
    planning_problem,
)
from uvsopt.runners.variants import build_memory
from uvsopt.scenario import load_scenario

DISTANCES = (0.05, 0.1, 0.2, 0.3)


def run_seed(scenario: str, seed: int, walk: int, directions: int = 20,
             field: CameraFieldSettings | None = None) -> dict[str, list]:
    cfg = load_scenario(scenario)
    exp = experiment_settings(cfg)
    rng = np.random.default_rng(seed)
    full_world, q0, motions, world, dyn_idx = changing_world(cfg)
    k_new = dyn_idx[0]
    target_db, obstacle_dbs, _ = build_memory(cfg, world, q0, rng, False)
    settings, problem, space = planning_problem(cfg, exp, world, target_db, obstacle_dbs)
    noise = float(cfg["tracker"]["noise_px"])
    N = len(q0)
    ms = ObstacleModelSettings(k=exp["model_k"], delta=exp["explore_delta"], velocity=False,
                               trust_radius=exp["trust_radius"])
    V = len(full_world.scene.obstacles[k_new].tracked)
    linear = ObstacleModel(N, V, ms)
    kb, views = memory_known_points(space.predictor, ReplanSettings().structure_samples)
    proj = ProjectiveObstacleModel(N, V, kb, views, ms)
    pred = space.predictor
    camfield = FieldObstacleModel(N, V, kb, views, pred.q,
                                  pred.readings.reshape(pred.n_samples, -1, 2), ms, field)

    def true_known(Q: np.ndarray) -> np.ndarray:
        """The simulator's images of the known points (judging only: the memory's error
        left out)."""
        out = []
        for q in np.atleast_2d(Q):
            obs = full_world.true_obstacle_features(q)
            out.append(np.concatenate([full_world.true_features(q), *(
                o for i, o in enumerate(obs) if i != k_new)]).reshape(-1, 2))
        return np.array(out)

    near = space.predictor.q[space.predictor.nearest_samples(q0, 400)][::10]
    exact = ProjectiveObstacleModel(N, V, true_known, lambda q: true_known(near), ms)
    steps = [np.zeros(N)]
    for j in range(N):
        e = np.zeros(N)
        e[j] = exp["explore_delta"]
        steps += [e, -e]
    u = rng.normal(size=N)
    u /= np.linalg.norm(u)
    steps += [0.01 * u] * walk
    q = q0.copy()
    noisy = np.random.default_rng([seed, 7])
    for t, dq in enumerate(steps):
        q = q + dq
        obs = full_world.true_obstacle_features(q)
        s_new = obs[k_new] + noisy.normal(0, noise, obs[k_new].shape)
        known = np.concatenate([full_world.true_features(q), *(
            o for i, o in enumerate(obs) if i != k_new)])
        known = known + noisy.normal(0, noise, known.shape)
        linear.observe(t, q, s_new)
        proj.observe(t, q, s_new, known=known)
        exact.observe(t, q, s_new, known=known)
        camfield.observe(t, q, s_new, known=known)
    names = ("linear", "projective", "camera_field", "projective_true_known", "memory_target",
             "memory_known_obstacles", "field_known_points")
    out: dict[str, list] = {f"{m}_{d}": [] for m in names for d in DISTANCES}
    if not (linear.ready and proj.ready and camfield.ready):
        return out
    t_now = len(steps) - 1
    for d in DISTANCES:
        for _ in range(directions):
            w = rng.normal(size=N)
            qq = q + d * w / np.linalg.norm(w)
            if not space.predictor.predict(qq).ok:
                continue
            truth = full_world.true_obstacle_features(qq)[k_new]
            # The memory's own error at qq: the target's points, the known obstacles' vertices.
            e_known = np.linalg.norm(kb(qq[None])[0] - true_known(qq)[0], axis=1)
            m = len(full_world.true_features(qq)) // 2
            out[f"memory_target_{d}"].append(float(np.nanmax(e_known[:m])))
            out[f"memory_known_obstacles_{d}"].append(
                float(np.max(e_known[m:])) if np.isfinite(e_known[m:]).all() else np.nan)
            # The interpolated camera's own error: its images of the known points.
            Pf = camfield.cameras(qq[None])[0]
            yk = project(Pf, camfield.X_known) * camfield.scale + camfield.centre
            out[f"field_known_points_{d}"].append(
                float(np.linalg.norm(yk - true_known(qq)[0], axis=1).max()))
            for name, model in (("linear", linear), ("projective", proj),
                                ("camera_field", camfield), ("projective_true_known", exact)):
                p = model.predict_at(qq, t_now, clip=False)
                err = np.linalg.norm((p - truth).reshape(-1, 2), axis=1).max()
                out[f"{name}_{d}"].append(float(err))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", default="replan_obstacle_appears")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--walk", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--field-k", type=int, default=CameraFieldSettings.k)
    p.add_argument("--field-degree", type=int, default=CameraFieldSettings.degree)
    p.add_argument("--field-gap", type=float, default=CameraFieldSettings.min_gap)
    args = p.parse_args()
    allr: dict[str, list] = {}
    for s in range(args.first_seed, args.first_seed + args.seeds):
        r = run_seed(args.scenario, s, args.walk,
                     field=CameraFieldSettings(k=args.field_k, degree=args.field_degree,
                                              min_gap=args.field_gap))
        for k, v in r.items():
            allr.setdefault(k, []).extend(v)
    summary = {}
    for k, v in allr.items():
        a = np.asarray(v, float)
        ok = a[np.isfinite(a)]
        summary[k] = {"n": len(v), "not_predicted": int(len(a) - len(ok)),
                      "median_px": float(np.median(ok)) if len(ok) else None,
                      "p90_px": float(np.percentile(ok, 90)) if len(ok) else None}
        if len(ok):
            print(f"{k:28s} n={len(v):4d} (not predicted {len(a) - len(ok)}) median "
                  f"{summary[k]['median_px']:.2f} px, 90% {summary[k]['p90_px']:.2f} px")
    if args.out is not None:
        args.out.write_text(json.dumps({"scenario": args.scenario, "seeds": args.seeds,
                                        "first_seed": args.first_seed, "walk": args.walk,
                                        "summary": summary}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
