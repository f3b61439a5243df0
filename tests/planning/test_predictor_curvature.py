"""The planner's predictor with the curvature refit of its per-sample fits.

On the planner tests' synthetic world (curved: a rotation with joint 2, products and squares of
the joints) and a sparse memory, whose K = 100 neighbourhoods span a curved part of the map,
the refit's predictions and Jacobians are closer to the truth than the first-order ones; the
truth is the world's own map, which the predictor never sees.
"""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.memory import VisualMotorDatabase
from uvsopt.planning import FeaturePredictor, GoalSettings, UVSPlannerSettings


def _memory(target_features, n: int, seed: int) -> VisualMotorDatabase:
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-1.0, 1.0, (n, 3))
    db = VisualMotorDatabase(3, 8)
    db.extend(Q, target_features(Q) + rng.normal(0.0, 0.3, (n, 8)))
    return db


def _true_jacobian(target_features, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    E = np.eye(3) * h
    return np.stack([(target_features(q + e) - target_features(q - e)) / (2 * h) for e in E],
                    axis=1)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_refit_predicts_a_curved_map_better(seed, world):
    target_features = world.target_features
    # K = 100 of 150 samples: neighbourhoods over most of the map
    db = _memory(target_features, 150, seed)
    rng = np.random.default_rng(10 + seed)
    Q = rng.uniform(-0.7, 0.7, (60, 3))
    errs, jerrs = {}, {}
    for curvature in ("none", "refit"):
        pred = FeaturePredictor(db, k=100, curvature=curvature)
        preds = [pred.predict(q) for q in Q]
        assert all(p.ok for p in preds)
        errs[curvature] = np.median([np.abs(p.s - target_features(q))
                                     for p, q in zip(preds, Q, strict=True)])
        jerrs[curvature] = np.median([np.linalg.norm(p.J - _true_jacobian(target_features, q))
                                      / np.linalg.norm(_true_jacobian(target_features, q))
                                      for p, q in zip(preds, Q, strict=True)])
    assert errs["refit"] < 0.85 * errs["none"], errs
    assert jerrs["refit"] < 0.7 * jerrs["none"], jerrs


def test_bad_curvature_is_refused(world):
    db = _memory(world.target_features, 50, 0)
    with pytest.raises(InputError, match="curvature"):
        FeaturePredictor(db, curvature="quadratic")
    with pytest.raises(InputError, match="curvature"):
        UVSPlannerSettings(curvature="second")
    with pytest.raises(InputError, match="curvature"):
        GoalSettings(curvature="")
