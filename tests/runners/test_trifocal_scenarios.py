"""Quick-mode runs of the trifocal scenarios: the qualitative results, judged by ground truth.

Noise-free tracking, smaller explorations and budgets than the shipped scenarios; the seeds
are fixed, so each test is deterministic. The full numbers (0.5 px noise, several seeds) are
in docs/results.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

import uvsopt.runners
from uvsopt.errors import ScenarioError
from uvsopt.runners.trifocal_kind import run
from uvsopt.scenario import load_scenario
from uvsopt.sim.ibvs import interaction_matrix
from uvsopt.sim.poses import goal_pose, rotation_zyx

QUICK = {"tracker.noise_px": 0.0, "experiment.noise_free": False, "experiment.six_point": False}
KEYS = ("success", "final_position_error_m", "final_rotation_error_deg", "steps",
        "min_camera_target_distance_m")


@pytest.fixture(autouse=True)
def _registered(monkeypatch):
    # The kind is registered in uvsopt/runners/__init__.py; the fixture keeps these tests
    # independent of that line.
    monkeypatch.setitem(uvsopt.runners._REGISTRY, "trifocal", "trifocal:run")


def run_quick(name: str, tmp_path: Path, seed: int = 0, figures: bool = False,
              **overrides: Any) -> dict[str, Any]:
    cfg = load_scenario(name, {**QUICK, **overrides})
    return run(cfg, seed=seed, out_dir=tmp_path, figures=figures)


def test_t1_trifocal_converges_and_writes_the_figures(tmp_path):
    m = run_quick("trifocal_t1", tmp_path, figures=True,
                  **{"database.samples": 150, "controller.max_steps": 250})
    assert m["success"] and m["status"] == "converged"
    assert m["final_position_error_m"] < 1e-3 and m["final_rotation_error_deg"] < 0.1
    for key in KEYS:
        assert key in m and key in m["baselines"]["ibvs"] and key in m["baselines"]["uvs_points"]
    assert m["baselines"]["ibvs"]["success"]  # a 5-cm translation is easy for IBVS
    assert m["structure"] == "two_view" and m["n_points"] == 12
    for name in ("trifocal.png", "trifocal.svg", "retreat.png", "trajectory.npz", "scene.html"):
        assert (tmp_path / name).is_file(), name
    traj = np.load(tmp_path / "trajectory.npz")
    assert traj["tau"].shape == (m["steps"] + 1, m["n_features"])


def test_t5_trifocal_converges_where_ibvs_retreats(tmp_path):
    # Near the start the 170-degree roll is a second-order effect on the features, so the
    # servo wanders until the dither breaks the symmetry (40 to 330 steps over seeds 0-9,
    # noise-free); seed 5 commits early, which keeps this test short.
    m = run_quick("trifocal_t5", tmp_path, seed=5, **{"controller.max_steps": 400})
    assert m["success"], m
    assert m["final_position_error_m"] < 1e-3 and m["final_rotation_error_deg"] < 0.1
    ibvs = m["baselines"]["ibvs"]
    # The camera-retreat problem: IBVS backs away from the target (by tens of centimetres)
    # instead of advancing 50 cm, and does not reach the goal.
    assert not ibvs["success"]
    assert ibvs["retreat_m"] > 0.2
    assert ibvs["max_camera_target_distance_m"] > m["max_camera_target_distance_m"] + 0.2
    assert m["min_camera_target_distance_m"] < 0.4  # the trifocal servo advanced


def test_t3_with_beta_09_converges(tmp_path):
    # beta near 1 servoed mostly on J_d, the memory's estimate at its sample nearest the goal
    # image: an extrapolation until the robot nears the goal (when J_d counted everywhere, 7 of
    # 10 seeds converged without noise; seed 3 lost its features). J_d now counts only once
    # that sample is near the goal.
    m = run_quick("trifocal_t3_b09", tmp_path, seed=3, **{"controller.max_steps": 300})
    assert m["success"] and m["status"] == "converged", m
    assert m["final_position_error_m"] < 1e-3 and m["final_rotation_error_deg"] < 0.1
    assert m["beta"] == 0.9


def test_t4_reports_the_kept_tensor_elements(tmp_path):
    m = run_quick("trifocal_t4", tmp_path, **{"database.samples": 150,
                                              "controller.max_steps": 300})
    assert m["success"]
    # Exploration moves every joint, so no element stays zero over the memory (the source's
    # 23 features came from motions about and along the optical axis only; see
    # tests/trifocal/test_servo.py for that case).
    assert m["n_tensor_features"] == 27 and m["n_features"] == 28


def test_orb_static_estimate_transfers_true_correspondences(tmp_path):
    cfg = load_scenario("trifocal_orb", {"experiment.orb_features": 1500})
    m = run(cfg, seed=0, out_dir=tmp_path, figures=False)
    assert m["status"] == "ok" and m["success"]
    assert m["triplets"] > 100 and m["ransac_inliers"] >= 0.5 * m["triplets"]
    assert m["ransac_inlier_precision"] > 0.8
    assert m["transfer_error_median_px"] < 1.0
    # Without RANSAC the mismatches pull the estimate off.
    assert m["plain_transfer_error_median_px"] > 2 * m["transfer_error_median_px"]
    assert m["true_tensor_transfer_error_median_px"] < 1e-6
    assert (tmp_path / "orb_triplets.npz").is_file()


@pytest.mark.parametrize("override, match", [
    ({"experiment.bogus": 1.0}, "unknown experiment key"),
    ({"experiment.goal_translation_cm": [1.0, 2.0]}, "array of 3 numbers"),
    ({"experiment.beta": 1.5}, "beta must be in"),
    ({"experiment.goal_translation_cm": [0.0, 0.0, 300.0]}, "not reachable"),
    ({"experiment.goal_rotation_zyx_deg": [0.0, 60.0, 0.0]}, "goal image must show"),
])
def test_bad_experiments_name_the_problem(override, match, tmp_path):
    cfg = load_scenario("trifocal_t1", {**QUICK, **override})
    with pytest.raises(ScenarioError, match=match):
        run(cfg, seed=0, out_dir=tmp_path, figures=False)


def test_goal_pose_composes_in_the_start_camera_frame():
    start = np.eye(4)
    start[:3, :3] = rotation_zyx([90.0, 0.0, 0.0])  # camera x axis along world y
    start[:3, 3] = [1.0, 2.0, 3.0]
    goal = goal_pose(start, [0.0, 0.0, 0.0], [10.0, 0.0, 0.0])
    np.testing.assert_allclose(goal[:3, 3], [1.0, 2.1, 3.0], atol=1e-12)
    R = rotation_zyx([30.0, 20.0, 10.0])
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    # Intrinsic z-y-x: the first angle is about the optical axis.
    np.testing.assert_allclose(rotation_zyx([30.0, 0.0, 0.0]),
                               [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_interaction_matrix_matches_the_projection_of_a_moving_camera():
    # Known answer (docs/method.md section 1): xdot = L v for a camera twist v = [v; w].
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-0.3, 0.3, (5, 2)), rng.uniform(0.8, 1.5, 5)])
    x = P[:, :2] / P[:, 2:]
    v = rng.normal(size=6) * 1e-6
    # Points in the moved camera frame: p' = p - (v_lin + w x p) dt for a unit dt.
    moved = P - v[:3] - np.cross(v[3:], P)
    xdot = moved[:, :2] / moved[:, 2:] - x
    np.testing.assert_allclose(interaction_matrix(x, P[:, 2]) @ v, xdot.ravel(), rtol=1e-4,
                               atol=1e-12)
