"""Quick-mode runs of the re-planning scenarios, judged by ground truth (fixed seed).

``benchmarks/sweep_replan.py`` gives the 20-seed acceptance numbers; here one short run checks
what the runner and the follower report: the obstacle is in no memory, appears at its step,
is detected from the readings at that step and explored with the stated budget, and the
margins after it appeared are counted from the system's ground truth.
"""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.errors import ScenarioError
from uvsopt.planning.replan import REPLAN_STATUSES
from uvsopt.runners.replanning import experiment_settings, run
from uvsopt.scenario import load_scenario

QUICK = {"database.samples": 1500, "controller.max_steps": 40, "experiment.segment_steps": 10,
         "experiment.max_replans": 1, "experiment.replan_time_limit": 0.5,
         "experiment.time_limit": 5.0}


def test_replan_obstacle_appears_quick(tmp_path):
    cfg = load_scenario("replan_obstacle_appears", QUICK)
    m = run(cfg, seed=0, out_dir=tmp_path, figures=False)
    assert m["planning_solved"]
    assert m["replan_status"] in REPLAN_STATUSES
    assert m["obstacle_appear_step"] == 20
    # Placed whole at step 20: its vertices are all tracked in that reading, and the first
    # estimate needs the 2N = 8 exploratory steps (nothing else moved the arm meanwhile).
    assert m["detected_step"] == 20 and m["obstacle_in_view_step"] == 20
    assert m["exploration_steps"] == 8 and 20 < m["model_ready_step"] <= 28
    assert m["replans"] <= 1 and len(m["replan_time_s"]) == m["replans"]
    for key in ("occluded_steps_after_view", "occlusion_violation_steps_after_view",
                "min_occlusion_margin_after_view_px"):
        assert key in m
    base = m["baselines"]["baseline"]
    assert base["replans"] == 0 and base["replan_status"] in ("kept_plan", "not_needed")
    with np.load(tmp_path / "trajectory.npz") as z:
        obs = z["dynamic_obstacle0"]
        assert np.isnan(obs[:20]).all() and np.isfinite(obs[20]).all()
        assert len(obs) == len(z["q"])


def test_a_replanning_scenario_needs_a_dynamic_obstacle():
    cfg = load_scenario("occlusion_demo", {"kind": "replanning"})
    with pytest.raises(ScenarioError, match="appear_step"):
        run(cfg, seed=0, out_dir=None, figures=False)  # type: ignore[arg-type]


def test_experiment_keys_are_checked():
    cfg = load_scenario("replan_obstacle_appears", {"experiment.trust_radius": 0.0})
    with pytest.raises(ScenarioError, match="trust_radius"):
        experiment_settings(cfg)


def test_the_obstacle_model_key_is_checked_and_chooses_the_model():
    from uvsopt.runners.replanning import replan_settings

    cfg = load_scenario("replan_obstacle_appears", {"experiment.obstacle_model": "affine"})
    with pytest.raises(ScenarioError, match="obstacle_model"):
        experiment_settings(cfg)
    for name, projective in (("linear", False), ("projective", True)):
        exp = experiment_settings(load_scenario(
            "replan_obstacle_appears", {"experiment.obstacle_model": name}))
        assert replan_settings(exp, replan=True, velocity=True).projective is projective


def test_replan_obstacle_appears_quick_with_the_projective_model(tmp_path):
    cfg = load_scenario("replan_obstacle_appears",
                        {**QUICK, "experiment.obstacle_model": "projective",
                         "experiment.baseline": False})
    m = run(cfg, seed=0, out_dir=tmp_path, figures=False)
    assert m["planning_solved"]
    # The same exploration, then a first estimate (the structure fixed from the memory).
    assert m["exploration_steps"] == 8 and 20 < m["model_ready_step"] <= 28
    assert m["replan_status"] in REPLAN_STATUSES and m["replans"] <= 1
