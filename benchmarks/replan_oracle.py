"""Diagnostic: the re-planning follower with the new obstacle predicted by the simulator's truth.

    python benchmarks/replan_oracle.py SCENARIO [--seeds 8] [--first-seed 0]
        [--trust 0.2] [--set key=value ...] [--out oracle.json]

Not the method (which sees readings only): the follower's model of the obstacle with no memory
is replaced by its true projection at any joints (``--trust``: only within that joint distance
of the model's last fit, beyond it free, as the method's models; ``inf``: everywhere). The QP
keeps the linear model's Jacobian. What it tells: how far the runs are limited by the
prediction of the new obstacle, and by the reach of its checks, rather than by the planner and
the follower. Each seed runs the method only (``experiment.baseline=false``), judged as
``sweep_replan.py`` judges.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

import uvsopt.planning.replan as replan_module
import uvsopt.runners.replanning as runner
from uvsopt.errors import ScenarioError
from uvsopt.planning.obstacle_model import ObstacleModel
from uvsopt.run import jsonable
from uvsopt.scenario import load_scenario
from uvsopt.sweep import one_blas_thread

_SYSTEM: list[Any] = []
_TRUST = [np.inf]


class _RecordedSystem(runner.ChangingSystem):
    """The simulated system, remembered so that the oracle can project the placed obstacle."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        _SYSTEM[:] = [self]


class TruthModel(ObstacleModel):
    """The linear model, its predictions replaced by the true projection (sim side)."""

    def predict_at(self, q: np.ndarray, t: int, *, clip: bool = True) -> np.ndarray:
        if not self.ready or self.q_ref is None:
            return np.full(2 * self.n_vertices, np.nan)
        q = np.asarray(q, float)
        if clip and float(np.linalg.norm(q - self.q_ref)) > _TRUST[0]:
            return np.full(2 * self.n_vertices, np.nan)
        system = _SYSTEM[0]
        world, obstacle = system.world, system.dynamic_obstacles[0]
        T = world.camera_pose(q)
        cam = (obstacle.polygon[list(obstacle.tracked)] - T[:3, 3]) @ T[:3, :3]
        return world.camera.project(cam).ravel()

    def free(self, q: np.ndarray, s_target: np.ndarray, zeta: float, *,
             swept: bool = True) -> bool:
        return ObstacleModel.free(self, q, s_target, zeta, swept=swept)

    def free_batch(self, q: np.ndarray, s_target: np.ndarray, zeta: Any) -> np.ndarray:
        z = np.broadcast_to(np.asarray(zeta, float), (len(q),))
        return np.array([self.free(q[b], s_target[b], float(z[b])) for b in range(len(q))],
                        dtype=bool)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--trust", type=float, default=np.inf)
    p.add_argument("--set", action="append", default=[], dest="overrides")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    if args.trust != np.inf and args.trust <= 0:
        raise SystemExit(f"--trust must be > 0, got {args.trust}")
    _TRUST[0] = args.trust
    runner.ChangingSystem = _RecordedSystem          # type: ignore[misc]
    replan_module.ObstacleModel = TruthModel         # type: ignore[misc]
    overrides = ["experiment.baseline=false", "experiment.obstacle_model=linear",
                 *args.overrides]
    per_seed = {}
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        cfg = load_scenario(args.scenario, overrides)
        with tempfile.TemporaryDirectory() as tmp, one_blas_thread():
            try:
                m = runner.run(cfg, seed=seed, out_dir=Path(tmp), figures=False)
            except ScenarioError as err:
                raise SystemExit(f"{args.scenario}: {err}") from None
        per_seed[seed] = m
        print(f"seed {seed}: {m['status']} success={m['success']} replans={m['replans']}",
              flush=True)
    out = {"scenario": args.scenario, "trust": args.trust, "overrides": overrides,
           "success": sum(bool(m["success"]) for m in per_seed.values()),
           "seeds": list(per_seed), "per_seed": per_seed}
    text = json.dumps(jsonable(out), indent=1)
    if args.out:
        args.out.write_text(text)
    print(json.dumps({k: v for k, v in jsonable(out).items() if k != "per_seed"}, indent=1))


if __name__ == "__main__":
    main()
