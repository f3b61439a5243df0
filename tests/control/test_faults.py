"""Fault tests of the closed loop on the simulated WAM: tracker faults and an unreachable goal.

The world is the ``servo_occlusion_local`` scenario's (four target points, a tracked triangle)
with a small memory. A wrapper between the simulated system and the loop injects the faults;
the loop sees only readings. Each test checks that the loop does not crash, never commands a
joint step outside the limits, and ends with a status that says what happened.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from uvsopt.control.loop import (
    STATUSES,
    LoopResult,
    LoopSettings,
    MemorySource,
    pinv_law,
    qp_law,
    run_servo,
)
from uvsopt.control.qp import QPServo
from uvsopt.runners.variants import build_memory, qp_settings
from uvsopt.scenario import load_scenario
from uvsopt.sim.setup import build_world, random_goal
from uvsopt.sim.world import SimulatedSystem


@pytest.fixture(scope="module")
def setup() -> dict[str, Any]:
    cfg = load_scenario("servo_occlusion_local", {"database.samples": 1500})
    world, q0 = build_world(cfg)
    rng = np.random.default_rng(11)
    target_db, obstacle_dbs, _ = build_memory(cfg, world, q0, rng, progress=False)
    q_goal = random_goal(world, q0, rng, (50.0, 80.0), 40.0, occlusion_margin_px=20.0)
    return {"cfg": cfg, "world": world, "q0": q0, "dbs": (target_db, obstacle_dbs),
            "q_goal": q_goal}


class FaultyTracker:
    """The simulated arm and camera, with a fault applied to the target readings at step t."""

    def __init__(self, system: SimulatedSystem, fault: Any) -> None:
        self.system, self.fault, self.t = system, fault, 0

    def read_joints(self) -> np.ndarray:
        return self.system.read_joints()

    def command(self, dq: np.ndarray) -> None:
        self.system.command(dq)
        self.t += 1

    def read_features(self) -> np.ndarray:
        return self.fault(self.t, self.system.read_features())

    def read_obstacle_features(self) -> tuple[np.ndarray, ...]:
        return self.system.read_obstacle_features()


def servo(setup: dict[str, Any], fault: Any = None, *, q_goal: np.ndarray | None = None,
          s_goal: np.ndarray | None = None, law: str = "qp", q0: np.ndarray | None = None,
          max_steps: int = 150, q_limits: tuple[np.ndarray, np.ndarray] | None = None,
          ) -> tuple[LoopResult, SimulatedSystem]:
    world, cfg = setup["world"], setup["cfg"]
    q_goal = setup["q_goal"] if q_goal is None else q_goal
    s_goal = world.true_features(q_goal) if s_goal is None else s_goal
    system = SimulatedSystem(world, setup["q0"] if q0 is None else q0,
                             rng=np.random.default_rng(3))
    camera = FaultyTracker(system, fault or (lambda t, s: s))
    target_db, obstacle_dbs = setup["dbs"]
    source = MemorySource(target_db.copy(), [db.copy() for db in obstacle_dbs], k=100)
    if law == "qp":
        qp = QPServo(world.n_joints, world.n_features, world.robot.lower, world.robot.upper,
                     world.camera.image_size, obstacle_sizes=world.obstacle_sizes,
                     settings=qp_settings(cfg["controller"]))
        step_law = qp_law(qp)
    else:
        step_law = pinv_law(0.6, max_step=0.1)
    res = run_servo(camera, camera, s_goal, source, step_law,
                    LoopSettings(max_steps=max_steps, tol_px=1.2, settle_steps=5,
                                 stall_steps=40),
                    q_limits=q_limits or (world.robot.lower, world.robot.upper))
    return res, system


def final_true_error(system: SimulatedSystem, s_goal: np.ndarray) -> float:
    d = (system.log[-1].s_true - s_goal).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


def check_safe(res: LoopResult, system: SimulatedSystem) -> None:
    assert res.status in STATUSES and res.reason
    assert not any(r.commanded_outside_limits for r in system.log)
    lo, hi = system.world.robot.lower, system.world.robot.upper
    q = np.array([r.q for r in system.log])
    assert np.all(q >= lo) and np.all(q <= hi)


def test_nominal_servo_converges(setup):
    res, system = servo(setup)
    check_safe(res, system)
    assert res.status == "converged"
    assert final_true_error(system, setup["world"].true_features(setup["q_goal"])) < 1.0


def test_tracker_dropping_30_percent_of_points_at_random(setup):
    rng = np.random.default_rng(7)

    def drop(t: int, s: np.ndarray) -> np.ndarray:
        lost = rng.random(len(s) // 2) < 0.3
        return np.where(np.repeat(lost, 2), np.nan, s)

    res, system = servo(setup, drop)
    check_safe(res, system)
    measured = np.array([r.s for r in system.log])
    seen = np.isnan(res.s[:, 0::2]).mean()
    assert 0.2 < seen < 0.4  # the fault really dropped about 30 % of the points
    assert np.isfinite(res.s_used).all()  # every lost point was replaced from memory
    assert np.isfinite(measured).all()  # (the simulator itself tracked them all)
    # A dropout of a point inside an obstacle's safety band cannot be told from its going
    # behind the obstacle: the run then says it converged after a probable violation.
    zeta = setup["cfg"]["controller"]["zeta_vov"]
    assert res.status in ("converged", "converged_after_violation")
    assert (res.status == "converged") == (not res.constraint_events)
    assert all(e["margin_px"] < zeta and e["constraint"].startswith("vov")
               for e in res.constraint_events)
    assert final_true_error(system, setup["world"].true_features(setup["q_goal"])) < 1.5


def test_a_point_frozen_at_a_wrong_place_for_20_steps(setup):
    frozen: dict[str, np.ndarray] = {}

    def freeze(t: int, s: np.ndarray) -> np.ndarray:
        if 5 <= t < 25:
            frozen.setdefault("p", s[0:2] + np.array([30.0, -20.0]))
            s = s.copy()
            s[0:2] = frozen["p"]
        return s

    res, system = servo(setup, freeze)
    check_safe(res, system)
    assert res.replaced[8:25, 0].mean() > 0.8  # labelled an outlier while frozen
    assert res.status == "converged"
    assert final_true_error(system, setup["world"].true_features(setup["q_goal"])) < 1.0


def test_a_sudden_100_px_offset_of_one_point(setup):
    def offset(t: int, s: np.ndarray) -> np.ndarray:
        if t >= 10:
            s = s.copy()
            s[6] += 100.0  # point 4 mis-tracked from step 10 on
        return s

    res, system = servo(setup, offset)
    check_safe(res, system)
    assert res.replaced[12:, 3].mean() > 0.9
    assert np.abs(res.s_used[12:, 6] - np.array([r.s_true[6] for r in system.log[12:]])).max() < 10
    assert res.status == "converged"
    assert final_true_error(system, setup["world"].true_features(setup["q_goal"])) < 1.0


def test_a_goal_inside_the_obstacles_shadow_is_blocked_without_occlusion(setup):
    world, q0 = setup["world"], setup["q0"]
    rng = np.random.default_rng(1)
    # A goal configuration whose image has a target point behind the triangle: the image is
    # taught as if the triangle were transparent (true projections), so it is a valid image
    # that no safe motion reaches.
    while True:
        q_goal = q0 + rng.uniform(-0.15, 0.15, 4)
        gt = world.ground_truth(q_goal)
        if gt.occluded.sum() == 1 and gt.fov_margin_px.min() > 40:
            break
    res, system = servo(setup, q_goal=q_goal, max_steps=200)
    check_safe(res, system)
    assert res.status == "blocked"
    assert "binding" in res.reason
    assert not any(r.occluded.any() for r in system.log)  # ground truth: never occluded
    assert final_true_error(system, world.true_features(q_goal)) > 5.0


def test_a_goal_beyond_the_joint_limits_never_commands_outside_them(setup):
    # The driver's limits here are a box 0.03 rad around the start: the goal lies outside it,
    # and the pseudo-inverse law (which knows nothing of limits) drives straight at it.
    q0 = setup["q0"]
    lo, hi = q0 - 0.03, q0 + 0.03
    res, system = servo(setup, law="pinv", q_limits=(lo, hi), max_steps=120)
    check_safe(res, system)
    q = np.array([r.q for r in system.log])
    assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
    assert np.abs(setup["q_goal"] - q0).max() > 0.03  # the goal really is outside the box
    assert any(i.get("clipped") for i in res.info)
    assert res.status in ("stalled", "blocked")
