"""Quick-mode runs of the re-planning scenarios, judged by ground truth (fixed seed).

``benchmarks/sweep_replan.py`` gives the 20-seed acceptance numbers; here one short run checks
what the runner and the follower report: the obstacle is in no memory, appears at its step,
is detected from the readings at that step and explored with the stated budget, and the
margins after it appeared are counted from the system's ground truth.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from uvsopt.errors import ScenarioError
from uvsopt.planning.replan import REPLAN_STATUSES
from uvsopt.runners.replanning import experiment_settings, run
from uvsopt.scenario import load_scenario

QUICK = {"database.samples": 1500, "controller.max_steps": 40, "experiment.segment_steps": 10,
         "experiment.max_replans": 1, "experiment.replan_time_limit": 0.5,
         "experiment.repair_time_limit": 0.2, "experiment.stall_replans": 1,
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
    # One re-plan of the monitor's and one after a stall (the quick mode's budgets).
    triggers = m["replan_triggers"]
    assert triggers.count("monitor") <= 1 and triggers.count("stall") <= 1
    assert len(triggers) == m["replans"] == len(m["replan_time_s"])
    # The goal's true margin at the end: the square stays where it was placed, and its
    # placement kept the start and the goal this clear at least.
    assert m["goal_true_margin_at_end_px"] >= m["placed_clearance_px"] - 1e-9
    assert (m["blocked_claim_true"] is None) == (m["status"] != "blocked_by_new_obstacle")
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
    assert m["replan_status"] in REPLAN_STATUSES
    assert m["replan_triggers"].count("monitor") <= 1


def _placement_inputs():
    from uvsopt.runners.replanning import changing_world, start_rotation

    cfg = load_scenario("replan_obstacle_appears")
    full, q0, _, world, dyn_idx = changing_world(cfg)
    q_goal = np.asarray(cfg["task"]["goal"], float)
    plan_q = q0 + np.linspace(0.0, 1.0, 40)[:, None] * (q_goal - q0)
    return (world, full.scene.obstacles[dyn_idx[0]], 0.25, plan_q, 0.5, q0, q_goal,
            start_rotation(cfg, world))


def test_placement_with_a_feasibility_test_takes_the_first_candidate_that_passes():
    from uvsopt.runners.replanning import place_on_plan

    # 15 px: this straight joint path leaves about 20 px at best.
    args = _placement_inputs()
    place = functools.partial(place_on_plan, clearance_px=15.0)
    plain, info = place(*args)
    assert info["placed_feasible"] is None and info["placement_checks"] == 0
    # A test that passes everything keeps the placement made without one.
    same, info_ok = place(*args, feasible=lambda o: True)
    assert np.array_equal(same.polygon, plain.polygon)
    assert info_ok["placed_feasible"] is True and info_ok["placement_checks"] == 1
    # Refusing the first candidate: the next one tried is kept, and it is elsewhere.
    seen = []

    def second(o):
        seen.append(o.polygon.copy())
        return len(seen) >= 2

    other, info2 = place(*args, feasible=second)
    assert info2["placed_feasible"] is True and info2["placement_checks"] == 2
    assert np.array_equal(seen[0], plain.polygon) and np.array_equal(other.polygon, seen[1])
    assert not np.allclose(other.polygon, plain.polygon)
    assert info2["placed_clearance_px"] >= 15.0
    # Refusing every candidate: at most max_checks tested, the untested choice kept.
    calls = []
    kept, info3 = place(*args, feasible=lambda o: calls.append(1) is None and False,
                                max_checks=3)
    assert len(calls) == 3 == info3["placement_checks"] and info3["placed_feasible"] is False
    assert np.array_equal(kept.polygon, plain.polygon)
    # No candidate leaves the clearance: the placement kept is the one tested.
    tested = []
    far, info4 = place_on_plan(*args, clearance_px=1e3,
                               feasible=lambda o: tested.append(o.polygon.copy()) is None)
    assert info4["placement_checks"] == 1 and info4["placed_feasible"] is True
    assert len(tested) == 1 and np.array_equal(tested[0], far.polygon)
    assert info4["placed_clearance_px"] < 1e3
    # ... and when it fails, the others are tried clearest first, down to min_clearance_px.
    clears = []

    def third(o):
        w = args[0].with_obstacles((o,))
        clears.append(min(w.ground_truth(args[5]).occlusion_margin_px,
                          w.ground_truth(args[6]).occlusion_margin_px))
        return len(clears) >= 3

    near, info5 = place_on_plan(*args, clearance_px=1e3, min_clearance_px=5.0, feasible=third)
    assert info5["placed_feasible"] is True and info5["placement_checks"] == 3
    assert clears == sorted(clears, reverse=True) and min(clears) >= 5.0
    assert info5["placed_clearance_px"] == pytest.approx(clears[-1])
    # None leaves min_clearance_px: only the kept one is tested.
    none, info6 = place_on_plan(*args, clearance_px=1e3, min_clearance_px=1e3,
                                feasible=lambda o: False)
    assert info6["placement_checks"] == 1 and info6["placed_feasible"] is False
    assert np.array_equal(none.polygon, far.polygon)


def test_placement_oracle_key_is_checked():
    cfg = load_scenario("replan_obstacle_appears", {"experiment.placement_oracle_s": -1.0})
    with pytest.raises(ScenarioError, match="placement_oracle_s"):
        experiment_settings(cfg)
    cfg = load_scenario("replan_obstacle_appears", {"experiment.placement_oracle_checks": -1})
    with pytest.raises(ScenarioError, match="placement_oracle_checks"):
        experiment_settings(cfg)


def test_the_ground_truth_search_ends_on_its_check_budget():
    # Seed 3 finds the way in some hundreds of checks (1 s or so); a budget of 200 ends the
    # search first, long before its 60 s, the same way twice; a budget above its need changes
    # nothing.
    from uvsopt.runners.planning import explored_box, rrtconnect_in_box
    from uvsopt.runners.replanning import changing_world

    cfg = load_scenario("replan_obstacle_appears")
    full, q0, _, _, _ = changing_world(cfg)
    lo, hi = explored_box(cfg, full, q0)
    goal = np.asarray(cfg["task"]["goal"], float)

    def search(checks):
        return rrtconnect_in_box(full, q0, goal, lo, hi, 10.0, 14.0, 0.05, 60.0, 0.01,
                                 simplify=False, seed=3, max_checks=checks)

    free = search(0)
    assert free["solved"] and free["validity_checks"] > 300
    a, b = search(200), search(200)
    assert not a["solved"] and a["planning_time_s"] < 30.0
    assert 200 <= a["validity_checks"] < 260 and a["validity_checks"] == b["validity_checks"]
    c = search(free["validity_checks"] + 1)
    assert c["solved"] and c["validity_checks"] == free["validity_checks"]


def test_stall_replans_are_their_own_budget(tmp_path):
    # The monitor's re-plans off: every re-plan is one after a servo ended off the plan (the
    # quick mode's 10-step segments end so), within its budget, and none without one.
    over = {**QUICK, "experiment.max_replans": 0, "experiment.baseline": False,
            "controller.max_steps": 80}
    cfg = load_scenario("replan_obstacle_appears", {**over, "experiment.stall_replans": 2})
    m = run(cfg, seed=0, out_dir=tmp_path, figures=False)
    assert 1 <= m["replans"] <= 2
    assert m["replan_triggers"] == ["stall"] * m["replans"]
    cfg = load_scenario("replan_obstacle_appears", {**over, "experiment.stall_replans": 0})
    m = run(cfg, seed=0, out_dir=tmp_path, figures=False)
    assert m["replans"] == 0 and m["replan_triggers"] == []


def test_the_memory_box_bounds_the_followers_joints(tmp_path, monkeypatch):
    # With experiment.memory_box = 0 the QP's joint bounds are the target memory's samples'
    # range (cut to the limits), and every executed joint stays inside it, shrunk by the joint
    # margin, but for the arm's joint noise.
    import uvsopt.planning.replan as replan

    boxes = []

    def recorded(problem, widen):
        lo, hi = servo_box(problem, widen)
        q = problem.target_db.q
        boxes.append((widen, lo, hi, q.min(axis=0), q.max(axis=0), problem.joint_margin))
        return lo, hi

    servo_box = replan.servo_box
    monkeypatch.setattr(replan, "servo_box", recorded)
    cfg = load_scenario("replan_obstacle_appears", {**QUICK, "experiment.memory_box": 0.0,
                                                    "experiment.baseline": False})
    run(cfg, seed=0, out_dir=tmp_path, figures=False)
    assert len(boxes) == 1
    widen, lo, hi, q_min, q_max, margin = boxes[0]
    assert widen == 0.0
    assert np.allclose(lo, np.maximum(q_min, cfg_limits(cfg)[0]))
    assert np.allclose(hi, np.minimum(q_max, cfg_limits(cfg)[1]))
    with np.load(tmp_path / "trajectory.npz") as z:
        q = z["q"]
    noise = 3.0 * cfg["robot"]["joint_noise"] + 1e-9
    assert (q >= lo + margin - noise).all() and (q <= hi - margin + noise).all()
    # The settings refuse a negative widening; the scenario key's negative value turns it off.
    from uvsopt.errors import InputError
    with pytest.raises(InputError, match="memory_box"):
        replan.ReplanSettings(memory_box=-0.1)


def cfg_limits(cfg):
    from uvsopt.runners.replanning import changing_world

    full, *_ = changing_world(cfg)
    return full.robot.lower, full.robot.upper
