"""MemorySource with the second-order neighbourhood model (``model="auto"``)."""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.control.sources import MemorySource
from uvsopt.errors import InputError
from uvsopt.memory import VisualMotorDatabase


def _curved_memories(seed=0, n=3000):
    """Target (8 features) and obstacle (6) memories of a map with strong second-order terms,
    spread wide enough that a first-order fit over K = 100 neighbours is biased."""
    rng = np.random.default_rng(seed)
    A, Ao = rng.normal(0, 300, (8, 3)), rng.normal(0, 300, (6, 3))
    H, Ho = rng.normal(0, 400, (8, 3, 3)), rng.normal(0, 400, (6, 3, 3))

    def f(Q, A, H):
        return 300 + Q @ A.T + 0.5 * np.einsum("pi,mij,pj->pm", Q, H, Q)

    Q = rng.uniform(-0.3, 0.3, (n, 3))
    target, obstacle = VisualMotorDatabase(3, 8), VisualMotorDatabase(3, 6)
    target.extend(Q, f(Q, A, H) + rng.normal(0, 0.5, (n, 8)))
    obstacle.extend(Q, f(Q, Ao, Ho) + rng.normal(0, 0.5, (n, 6)))
    return target, obstacle, (lambda q: f(q[None], A, H)[0]), (A, H)


def test_second_order_model_reaches_the_servo_estimate():
    target, obstacle, f, (A, H) = _curved_memories()
    q = np.array([0.1, -0.05, 0.08])
    J_true = A + 0.5 * np.einsum("mij,j->mi", H + H.transpose(0, 2, 1), q)
    s = f(q)
    errs = {}
    for model in ("linear", "auto"):
        src = MemorySource(target.copy(), [obstacle.copy()], k=100, grow=False, model=model,
                           curvature="none")
        est = src.estimate(q, s, (np.full(6, np.nan),))
        assert est.ok
        errs[model] = np.linalg.norm(est.J - J_true)
    assert errs["auto"] < 0.5 * errs["linear"]


def test_curvature_refit_reaches_the_servo_estimate():
    """``curvature="refit"`` (target and obstacle memories, one batched fit): far closer to the
    true Jacobian than the first-order fit alone (the default) on a curved memory."""
    target, obstacle, f, (A, H) = _curved_memories()
    q = np.array([0.1, -0.05, 0.08])
    J_true = A + 0.5 * np.einsum("mij,j->mi", H + H.transpose(0, 2, 1), q)
    errs = {}
    for curvature in ("none", "refit", None):
        kw = {} if curvature is None else {"curvature": curvature}
        src = MemorySource(target.copy(), [obstacle.copy()], k=100, grow=False, **kw)
        est = src.estimate(q, f(q), (np.full(6, np.nan),))
        assert est.ok
        errs[curvature] = np.linalg.norm(est.J - J_true)
    assert errs[None] == errs["none"]
    assert errs["refit"] < 0.5 * errs["none"]


def test_unknown_curvature_is_refused():
    target, obstacle, _, _ = _curved_memories(n=200)
    with pytest.raises(InputError, match="curvature"):
        MemorySource(target, [obstacle], curvature="cubic")


def test_unknown_model_is_refused():
    target, obstacle, _, _ = _curved_memories(n=200)
    with pytest.raises(InputError, match="model"):
        MemorySource(target, [obstacle], model="cubic")
