"""``success`` means the method claimed it and the ground truth agrees.

The quick run of every shipped scenario is checked with :func:`claim_problems` in
tests/test_determinism.py (it already makes those runs); here the judge itself is checked
on known answers, and the runners' source on never writing ``success`` as a constant.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import uvsopt.runners
from uvsopt.runners.judge import CONVERGED, ZETA_PX, claim_problems, margin_metrics

RUNNERS_DIR = Path(uvsopt.runners.__file__).parent


def _constant_successes(tree: ast.AST) -> list[int]:
    """Lines where ``success`` gets a literal: ``{"success": True}``, ``m["success"] = True``,
    ``success = True`` or ``dict(success=True)``."""
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for k, v in zip(node.keys, node.values, strict=True):
                if isinstance(k, ast.Constant) and k.value == "success" and isinstance(
                        v, ast.Constant):
                    lines.append(node.lineno)
        elif isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant):
            for t in node.targets:
                name = (t.slice.value if isinstance(t, ast.Subscript)
                        and isinstance(t.slice, ast.Constant) else getattr(t, "id", None))
                if name == "success":
                    lines.append(node.lineno)
        elif isinstance(node, ast.keyword) and node.arg == "success" and isinstance(
                node.value, ast.Constant):
            lines.append(node.value.lineno)
    return sorted(lines)


def test_the_detector_finds_every_form_of_a_constant_success():
    src = ('a = {"success": True}\nm["success"] = False\nsuccess = True\nf(success=True)\n'
           'ok = {"success": bool(x)}\n')
    assert _constant_successes(ast.parse(src)) == [1, 2, 3, 4]


@pytest.mark.parametrize("path", sorted(RUNNERS_DIR.glob("*.py")), ids=lambda p: p.name)
def test_no_runner_writes_success_as_a_constant(path):
    lines = _constant_successes(ast.parse(path.read_text()))
    assert not lines, f"{path.name}: success written as a constant at lines {lines}"


@pytest.mark.parametrize(("metrics", "n"), [
    ({"success": True, "status": "converged"}, 0),
    ({"success": False, "status": "max_steps"}, 0),
    ({"success": True, "status": "max_steps"}, 1),
    ({"success": True, "status": "converged_after_violation"}, 1),
    ({"success": 1, "status": "converged"}, 1),
    ({"baselines": {"a": {"success": True, "status": "stalled"}}}, 1),
    ({"runs": [{"success": True, "status": "lost_features"}, {"success": None}]}, 2),
    ({"success": True}, 0),  # no status in the table (a Jacobian experiment's bars)
])
def test_claim_problems_flags_exactly_the_dishonest_claims(metrics, n):
    assert len(claim_problems(metrics)) == n


def test_only_converged_claims_success():
    assert CONVERGED == ("converged",)


@dataclass
class _Step:
    fov_margin_px: np.ndarray
    occlusion_margin_px: float


def test_margin_violations_count_steps_below_zeta_less_three_sigma():
    # Bound at 10 - 3 * 0.5 = 8.5 px; the start row (index 0) is not a step.
    fov = [0.0, 20.0, 8.6, 8.4, 30.0, 12.0]
    occ = [-5.0, np.inf, 9.0, 30.0, 8.0, 8.0]
    log = [_Step(np.array([f, 50.0]), o) for f, o in zip(fov, occ, strict=True)]
    m = margin_metrics(log, noise_px=0.5)
    assert ZETA_PX == 10.0 and m["margin_bound_px"] == 8.5
    assert m["fov_margin_violation_steps"] == 1       # 8.4
    assert m["occlusion_margin_violation_steps"] == 2  # the two 8.0
    assert m["margin_violation_steps"] == 3
