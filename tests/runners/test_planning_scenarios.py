"""Quick-mode runs of the planning scenarios (E9, E10, the occlusion demo), judged by ground truth.

Fixed seeds, so each test is deterministic; ``benchmarks/sweep_planning.py`` gives the 50-seed
acceptance numbers. Every run plans from the scenario's memory and follows the plan with the QP
servo; the metrics come from the simulator's ground truth.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from uvsopt.errors import ScenarioError
from uvsopt.run import run_scenario
from uvsopt.runners.planning import experiment_settings, planner_settings, run
from uvsopt.scenario import load_scenario

#: A bar on the executed trajectory's true FOV margin: zeta_fov - 2 px.
FOV_TOL = 10.0 - 2.0

PLANNING_KEYS = ("planning_status", "planning_time_s", "tree_nodes", "waypoints",
                 "goal_estimate_error_deg", "direct_servo_occluded")


def run_quick(name: str, seed: int, tmp_path: Path, **overrides: Any) -> dict[str, Any]:
    cfg = load_scenario(name, overrides)
    return run(cfg, seed=seed, out_dir=tmp_path, figures=False)


def assert_method_succeeded(m: dict[str, Any]) -> None:
    assert m["planning_status"] == "exact_solution" and m["waypoints"] >= 2
    assert m["success"] and m["status"] == "converged"
    assert m["occluded_steps"] == 0 and m["min_occlusion_margin_px"] > 0.0
    assert m["min_fov_margin_px"] >= FOV_TOL and m["fov_exit_steps"] == 0
    assert m["joint_limit_violations"] == 0
    assert m["final_image_error_px"] < 1.0
    assert m["goal_estimate_error_deg"] < 5.0  # the source's robot figure, per joint
    assert m["path_true_occluded_states"] == 0  # the plan itself, densely checked


def test_e9_wam4_goes_round_where_the_direct_servo_covers_the_target(tmp_path):
    m = run_quick("planning_wam4", 0, tmp_path)
    for key in PLANNING_KEYS:
        assert key in m, key
    assert_method_succeeded(m)
    pinv = m["baselines"]["direct gm+pinv"]
    assert pinv["occluded_steps"] > 0 and pinv["min_occlusion_margin_px"] < 0.0
    assert isinstance(m["direct_servo_occluded"], bool)
    assert m["goal_recovery_status"] == "not_run"  # off by default
    # The comparisons ran on the same problem and report success and time.
    oracle, single = m["baselines"]["oracle rrtconnect"], m["baselines"]["uvsrrt"]
    assert oracle["solved"] and oracle["planning_time_s"] > 0
    assert oracle["path_true_occluded_states"] == 0  # it asked the simulator
    assert {"planning_status", "planning_time_s", "tree_nodes"} <= set(single)
    # The execution log on disk: the plan, the intermediate goals and a segment per step.
    with np.load(tmp_path / "trajectory.npz") as z:
        assert z["plan_q"].shape == (m["waypoints"], 4)
        assert len(z["segment"]) == len(z["q"]) == m["steps"] + 1
        assert z["intermediate_goals"].shape == (m["intermediate_goals"], 8)


def test_e9_wam3_with_the_third_joint_locked(tmp_path):
    m = run_quick("planning_wam3", 1, tmp_path, **{"experiment.baselines": []})
    assert_method_succeeded(m)
    assert len(m["goal_estimate_error_per_joint_deg"]) == 3
    # With three joints the QP cannot slide past the triangle: both direct servos fail.
    assert m["baselines"]["direct gm+pinv"]["occluded_steps"] > 0
    assert not m["direct_servo_success"] and m["direct_servo_status"] == "blocked"


def test_e10_line_obstacle_keeps_every_point_below_the_line(tmp_path):
    m = run_quick("planning_line_obstacle", 0, tmp_path,
                  **{"experiment.baselines": [], "experiment.direct_variants": []})
    assert_method_succeeded(m)
    assert m["database_samples"] == 2500
    assert m["direct_servo_occluded"] is None  # no direct baseline asked for


def test_outliers_in_a_fifth_of_the_memory(tmp_path):
    m = run_quick("planning_wam4", 1, tmp_path, **{
        "database.outlier_fraction": 0.2, "database.outlier_types": ["lost", "offset", "swap"],
        "experiment.baselines": [], "experiment.direct_variants": [],
    })
    assert m["database_outlier_fraction"] == 0.2
    assert_method_succeeded(m)


def test_the_demo_writes_its_figures_scene_and_metrics(tmp_path):
    out = run_scenario("occlusion_demo", seed=0, out=tmp_path,
                       overrides=["experiment.baselines=[]"])
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["success"] and m["occluded_steps"] == 0
    assert m["database_outlier_fraction"] == 0.15
    # The direct pseudo-inverse servo covers the target on the demo's default seed; whatever the
    # direct QP servo does (it may slide round locally), it never covers it.
    assert m["baselines"]["direct gm+pinv"]["occluded_steps"] > 0
    assert m["baselines"]["direct gm+qp"]["occluded_steps"] == 0
    names = {p.name for p in out.files}
    for stem in ("planning_image", "planning_trees", "planning_errors"):
        assert {f"{stem}.png", f"{stem}.svg"} <= names
    assert {"scene.html", "trajectory.npz", "metrics.json", "scenario.json"} <= names
    html = (tmp_path / "scene.html").read_text()
    assert "planned path" in html and "start tree" in html


def test_a_given_goal_is_used_as_is(tmp_path):
    cfg = load_scenario("occlusion_demo", {"experiment.baselines": [],
                                           "experiment.direct_variants": []})
    m = run(cfg, seed=0, out_dir=tmp_path, figures=False)
    with np.load(tmp_path / "trajectory.npz") as z:
        np.testing.assert_allclose(z["q_goal"], cfg["task"]["goal"])
    assert m["refused_goals"] == 0


def test_refused_goals_are_counted_per_filter(monkeypatch):
    # Each filter's refusals are counted apart and sum to the total. The oracle is replaced by
    # one that refuses the first two goals it is asked about (the oracle itself is tested with
    # the planner); the obstacle filter is the real one, so the goal returned is the third
    # drawn goal whose image shows the obstacle, and the draws skipped before it are the
    # obstacle filter's refusals. With the oracle filter off it refuses nothing.
    import uvsopt.runners.planning as planning
    from uvsopt.sim.setup import build_world, task_goal

    asked: list[int] = []

    def oracle(*args, seed, **kw):
        asked.append(seed)
        return {"solved": len(asked) > 2}

    monkeypatch.setattr(planning, "rrtconnect_in_box", oracle)
    cfg = load_scenario("planning_wam4")
    world, q0 = build_world(cfg)
    for solvable, oracle_refusals, kept in ((False, 0, 1), (True, 2, 3)):
        asked.clear()
        exp = experiment_settings(load_scenario("planning_wam4",
                                                {"experiment.solvable_goals": solvable}))
        q_goal, r = planning.draw_goal(cfg, exp, world, q0, np.random.default_rng(7))
        assert r["refused_goals_oracle"] == oracle_refusals and len(asked) == oracle_refusals + (
            1 if solvable else 0)
        assert r["refused_goals"] == r["refused_goals_obstacle_view"] + oracle_refusals
        rng = np.random.default_rng(7)
        draws = [task_goal(world, q0, cfg["task"], rng) for _ in range(r["refused_goals"] + 1)]
        in_view = [planning._obstacles_in_view(world, q) for q in draws]
        assert sum(in_view) == kept and in_view[-1]
        assert len(in_view) - sum(in_view) == r["refused_goals_obstacle_view"]
        np.testing.assert_array_equal(draws[-1], q_goal)


@pytest.mark.parametrize(
    ("experiment", "match"),
    [
        ({"spacing": 10.0}, "unknown scenario key 'experiment.spacing'"),
        ({"spacing_px": "wide"}, "experiment.spacing_px must be of type float"),
        ({"baselines": ["prm"]}, "experiment.baselines entries must be in"),
        ({"baselines": [1]}, "experiment.baselines must be of type list"),
        ({"direct_variants": ["gm+mpc"]}, "controller.variants entries"),
        ({"algorithm": "prm"}, "experiment.algorithm"),
        ({"tree_axes": [0, 1, 2]}, "experiment.tree_axes must name two joints"),
        ({"time_limit": 0.0}, "experiment.time_limit must be > 0"),
        ({"known_goal": 1}, "experiment.known_goal must be of type bool"),
        ({"recover_goal": "yes"}, "experiment.recover_goal must be of type bool"),
        ({"goal_restarts": -1}, "experiment.goal_restarts must be >= 0"),
        ({"goal_restarts": 1.5}, "experiment.goal_restarts must be of type int"),
    ],
)
def test_bad_experiment_settings_name_the_key(experiment, match):
    cfg = load_scenario("planning_wam4")
    cfg["experiment"] = experiment
    with pytest.raises(ScenarioError, match=match):
        experiment_settings(cfg)


def test_experiment_defaults_are_the_planner_settings_of_the_runner():
    exp = experiment_settings(load_scenario("planning_wam4"))
    assert exp["direct_variants"] == ["gm+qp", "gm+pinv"]
    assert exp["baselines"] == ["rrtconnect", "uvsrrt"]
    assert exp["solvable_goals"] and exp["goal_obstacle_in_view"]
    assert exp["tree_axes"] == []
    assert exp["recover_start"] and not exp["recover_goal"]


@pytest.mark.parametrize("scenario", ["occlusion_demo_pixels", "occlusion_demo_ur5_pixels"])
def test_the_pixel_flagships_recover_goal_estimates(scenario):
    assert experiment_settings(load_scenario(scenario))["recover_goal"]


def test_goal_restarts_reach_the_goal_estimate_and_are_off_by_default():
    for name, want in (("planning_wam4", 0), ("occlusion_demo_pixels", 0),
                       ("occlusion_demo_ur5_pixels", 3)):
        cfg = load_scenario(name)
        assert planner_settings(cfg, experiment_settings(cfg)).goal.restarts == want
    cfg = load_scenario("planning_wam4", ["experiment.goal_restarts=5"])
    assert planner_settings(cfg, experiment_settings(cfg)).goal.restarts == 5
