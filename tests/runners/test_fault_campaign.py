"""The fault campaign: each fault does exactly what it says, and the quick campaign has zero
crashes, zero commanded steps outside the joint limits and zero unreported violations."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uvsopt.control.loop import STATUSES
from uvsopt.errors import ScenarioError
from uvsopt.runners import _REGISTRY
from uvsopt.runners.faults import (
    DEFAULTS,
    build_task,
    experiment_settings,
    run,
    run_faulty,
    verdict,
)
from uvsopt.scenario import load_scenario
from uvsopt.sim.faults import FAULT_KINDS, Fault, FaultySystem, corrupt_memory, parse_fault


@pytest.fixture
def campaign_kind(monkeypatch: pytest.MonkeyPatch) -> None:
    # Until the registry lists the campaign, load its scenario file through a patched registry.
    monkeypatch.setitem(_REGISTRY, "fault_campaign", "faults:run")


class StubSystem:
    """Readings that are a known function of the frame: point i at (100 i + t, 50 i - t)."""

    def __init__(self, m: int = 4, vertices: int = 3) -> None:
        self.world = SimpleNamespace(n_features=2 * m)
        self.m, self.vertices, self.t = m, vertices, 0

    def _s(self, n: int, shift: float) -> np.ndarray:
        i = np.arange(n, dtype=float)
        return np.column_stack([100 * i + self.t + shift, 50 * i - self.t + shift]).ravel()

    @property
    def last_reading(self) -> SimpleNamespace:
        return SimpleNamespace(s_true=self._s(self.m, 0.0))

    def read_joints(self) -> np.ndarray:
        return np.full(3, 0.5)

    def command(self, dq: np.ndarray) -> None:
        self.t += 1

    def read_features(self) -> np.ndarray:
        return self._s(self.m, 0.0)

    def read_obstacle_features(self) -> tuple[np.ndarray, ...]:
        return (self._s(self.vertices, 7.0),)


def frames(fault: str, n: int, **kw: Any) -> tuple[FaultySystem, list[np.ndarray],
                                                    list[np.ndarray], list[np.ndarray]]:
    """(system, corrupted target readings, obstacle readings, clean readings) of n frames."""
    stub = StubSystem()
    fs = FaultySystem(stub, parse_fault(fault), rng=0, **kw)
    s, so, clean = [], [], []
    for _ in range(n):
        s.append(fs.read_features())
        so.append(fs.read_obstacle_features()[0])
        clean.append(stub.read_features())
        fs.command(np.zeros(3))
    return fs, s, so, clean


# --- the faults, one by one, with known answers ------------------------------------------


def test_no_fault_is_transparent():
    fs, s, so, clean = frames("none", 6)
    assert all(np.array_equal(a, b) for a, b in zip(s, clean, strict=True))
    assert fs.faulted_frames == 0
    assert np.array_equal(fs.read_joints(), np.full(3, 0.5))


def test_burst_loses_every_point_for_exactly_n_frames_from_the_start():
    fs, s, so, clean = frames("burst=3", 8, start=2)
    lost = [bool(np.isnan(x).all()) for x in s]
    assert lost == [False, False, True, True, True, False, False, False]
    assert [bool(np.isnan(x).all()) for x in so] == lost  # the obstacle vertices too
    assert all(np.array_equal(s[t], clean[t]) for t in (0, 1, 5, 6, 7))
    assert fs.faulted_frames == 3


def test_burst_spares_the_obstacle_when_told():
    _, s, so, _ = frames("burst=3", 6, start=1, obstacles_too=False)
    assert np.isnan(s[2]).all() and np.isfinite(so[2]).all()


def test_offset_moves_one_point_by_exactly_offset_px():
    _, s, _, clean = frames("offset=4", 8, start=2, offset_px=100.0)
    for t in range(8):
        d = np.linalg.norm((s[t] - clean[t]).reshape(-1, 2), axis=1)
        if 2 <= t < 6:
            assert np.count_nonzero(d) == 1 and d.max() == pytest.approx(100.0)
        else:
            assert not d.any()


def test_frozen_point_stays_put_at_frozen_px_from_its_true_place_at_the_start():
    _, s, _, clean = frames("frozen=5", 9, start=2, frozen_px=30.0)
    moved = [np.flatnonzero(np.linalg.norm((s[t] - clean[t]).reshape(-1, 2), axis=1))
             for t in range(9)]
    (p,) = moved[2]
    stuck = s[2][2 * p:2 * p + 2]
    assert np.linalg.norm(stuck - clean[2][2 * p:2 * p + 2]) == pytest.approx(30.0)
    for t in range(2, 7):
        assert np.array_equal(s[t][2 * p:2 * p + 2], stuck)  # frozen while the truth moves
        assert list(moved[t]) == [p]
    assert all(len(moved[t]) == 0 for t in (0, 1, 7, 8))


def test_swap_slides_point_2_onto_point_1():
    _, s, _, clean = frames("swap=2", 5, start=1)
    assert np.array_equal(s[1][2:4], clean[1][0:2])
    assert np.array_equal(s[1][[0, 1, 4, 5, 6, 7]], clean[1][[0, 1, 4, 5, 6, 7]])
    assert np.array_equal(s[3], clean[3])


def test_exchange_swaps_two_points_readings():
    _, s, _, clean = frames("exchange=2", 4, start=1)
    a, b = s[1].reshape(-1, 2), clean[1].reshape(-1, 2)
    changed = np.flatnonzero((a != b).any(axis=1))
    assert len(changed) == 2
    i, j = changed
    assert np.array_equal(a[i], b[j]) and np.array_equal(a[j], b[i])


def test_joint_noise_has_the_stated_standard_deviation():
    fs = FaultySystem(StubSystem(), parse_fault("joint_noise=0.005"), rng=1)
    q = np.array([fs.read_joints() for _ in range(4000)])
    assert np.std(q - 0.5) == pytest.approx(0.005, rel=0.05)
    assert np.abs(np.mean(q - 0.5)) < 0.0005


@settings(max_examples=30, deadline=None)
@given(rate=st.floats(0.0, 1.0), seed=st.integers(0, 2**32 - 1))
def test_dropout_only_loses_whole_points_and_one_frame_reads_the_same(rate, seed):
    stub = StubSystem()
    fs = FaultySystem(stub, Fault("dropout", rate), rng=seed)
    for _ in range(5):
        s, again = fs.read_features(), fs.read_features()
        assert np.array_equal(s, again, equal_nan=True)
        clean = stub.read_features()
        pts, ref = s.reshape(-1, 2), clean.reshape(-1, 2)
        nan = np.isnan(pts)
        assert np.array_equal(nan[:, 0], nan[:, 1])  # a point is lost with both coordinates
        assert np.array_equal(pts[~nan[:, 0]], ref[~nan[:, 0]])  # the rest untouched
        fs.command(np.zeros(3))


def test_dropout_rate_is_the_fraction_of_points_lost():
    _, s, so, _ = frames("dropout=0.3", 500)
    lost = np.mean([np.isnan(x[0::2]).mean() for x in s])
    # 2,000 Bernoulli(0.3) draws: 4 standard deviations is 0.041.
    assert abs(lost - 0.3) < 0.041
    assert abs(np.mean([np.isnan(x[0::2]).mean() for x in so]) - 0.3) < 0.05


# --- fault specs and settings -------------------------------------------------------------


@pytest.mark.parametrize("text, fault", [
    ("none", Fault("none")), ("dropout=0", Fault("none")), ("dropout=0.5", Fault("dropout", 0.5)),
    ("burst=20", Fault("burst", 20.0)), ("database=0.4", Fault("database", 0.4)),
    ("joint_noise=0.001", Fault("joint_noise", 0.001)), ("shadow_goal", Fault("shadow_goal")),
])
def test_parse_fault(text, fault):
    assert parse_fault(text) == fault
    assert parse_fault(parse_fault(text).name) == fault  # the name is a spec again


@pytest.mark.parametrize("text, match", [
    ("blackout=3", "kind must be one of"), ("dropout=1.5", r"in \[0, 1\]"),
    ("burst=2.5", "whole number"), ("burst", "needs a number"), ("none=1", "takes no value"),
    ("database=x", "needs a number"), ("offset=-1", "whole number"),
])
def test_parse_fault_names_the_bad_entry(text, match):
    with pytest.raises(ScenarioError, match=match) as e:
        parse_fault(text)
    assert repr(text) in str(e.value)


@pytest.mark.parametrize("experiment, match", [
    ({"seed": 3}, "unknown scenario key 'experiment.seed'"),
    ({"seeds": 0}, "seeds must be >= 1"),
    ({"seeds": "3"}, "experiment.seeds must be int"),
    ({"faults": ["none", "dropout=0"]}, "distinct"),
    ({"faults": [3]}, "array of strings"),
    ({"variants": ["gm+lqr"]}, "experiment.variants"),
    ({"quick_memory_fraction": 0.0}, r"in \(0, 1\]"),
    ({"fault_start": 40}, "fault_start <= fault_start_max"),
])
def test_bad_experiment_settings_are_refused_by_name(experiment, match):
    with pytest.raises(ScenarioError, match=match):
        experiment_settings({"experiment": experiment})


def test_every_fault_kind_is_in_the_shipped_campaign(campaign_kind):
    cfg = load_scenario("fault_campaign")
    exp = experiment_settings(cfg)
    kinds = {parse_fault(f).kind for f in exp["faults"] + exp["pixel_faults"]}
    assert kinds == set(FAULT_KINDS)
    assert exp["faults"] == [parse_fault(f).name for f in DEFAULTS["faults"]]
    assert exp["pixel_faults"] == [parse_fault(f).name for f in DEFAULTS["pixel_faults"]]
    # the image faults are the pixel runs' (a scenario that does not see pixels skips them)
    assert all(parse_fault(f).on_image or f == "none" for f in exp["pixel_faults"])
    assert not any(parse_fault(f).on_image for f in exp["faults"])


# --- the memory fault and the verdict -----------------------------------------------------


def test_corrupt_memory_changes_exactly_the_fraction_of_samples_and_keeps_q():
    from uvsopt.memory import VisualMotorDatabase

    rng = np.random.default_rng(0)
    Q = rng.uniform(-1, 1, (200, 3))
    S = Q @ rng.normal(size=(3, 8)) * 100
    db = VisualMotorDatabase(3, 8)
    db.extend(Q, S)
    bad = corrupt_memory(db, 0.4, np.random.default_rng(1))
    assert np.array_equal(bad.q, db.q)
    changed = ~np.all(np.isclose(bad.s, db.s), axis=1)  # NaN (lost) compares unequal too
    assert changed.sum() == 80
    assert np.array_equal(db.s, S)  # the original memory is untouched


def _row(**kw: Any) -> dict[str, Any]:
    base = {"scenario": "sc", "fault": "none", "variant": "gm+qp", "seed_index": 0,
            "status": "converged", "joint_limit_violations": 0, "occluded_steps": 0,
            "fov_exit_steps": 0, "final_image_error_px": 0.5, "measured_points_at_the_end": 40,
            "margin_violation_steps": 0, "margin_bound_px": 8.5}
    return base | kw


def test_verdict_flags_exactly_the_broken_goals():
    rows = [
        _row(),                                                    # fine
        _row(status="blocked", occluded_steps=0, final_image_error_px=40.0),  # honest failure
        _row(occluded_steps=3),                                    # QP success with occlusion
        _row(variant="gm+pinv", occluded_steps=3),                 # baseline: not asked to keep it
        _row(fov_exit_steps=1, seed_index=4),                      # QP success leaving the image
        _row(final_image_error_px=9.0),                            # success far from the goal
        _row(status="stalled", joint_limit_violations=2),          # commanded outside the limits
        _row(status="crash", crash="ValueError: boom"),
        _row(status="wandering"),
        _row(margin_violation_steps=2, seed_index=7),              # QP success inside the margin
        _row(variant="gm+pinv", margin_violation_steps=5),         # baseline: promised no margin
    ]
    bad = verdict(rows, honest_tol_px=3.0)
    flagged = [(b["variant"], b["seed_index"], b["status"]) for b in bad]
    assert flagged == [("gm+qp", 0, "converged"), ("gm+qp", 4, "converged"),
                       ("gm+qp", 0, "converged"), ("gm+qp", 0, "stalled"),
                       ("gm+qp", 0, "crash"), ("gm+qp", 0, "wandering"),
                       ("gm+qp", 7, "converged")]
    assert "occluded" in bad[0]["violations"][0] and "9.0 px" in bad[2]["violations"][0]
    assert "boom" in bad[4]["violations"][0]
    assert "below 8.5 px" in bad[6]["violations"][0]


# --- the runs -----------------------------------------------------------------------------


def test_the_no_fault_run_is_the_servo_runners_run(tmp_path):
    from uvsopt.runners.servo import run as run_servo_scenario

    cfg = load_scenario("servo_occlusion_local", {"database.samples": 1200,
                                                  "controller.max_steps": 60,
                                                  "task.goal_frames": 2})
    seed = 2**100 + 5  # the campaign's seeds are 128-bit
    servo = run_servo_scenario(cfg, seed=seed, out_dir=tmp_path, figures=False)
    task = build_task(cfg, seed)
    exp = experiment_settings({"experiment": {}})
    for variant, expected in [("gm+qp", servo), ("gm+pinv", servo["baselines"]["gm+pinv"])]:
        mine = run_faulty(task, variant, Fault("none"), exp)
        for key in ("status", "steps", "final_image_error_px", "occluded_steps",
                    "min_fov_margin_px", "joint_limit_violations", "replaced_points"):
            assert mine[key] == expected[key], (variant, key)
        assert mine["faulted_frames"] == 0


def test_timing_faults_parse_to_their_timing_settings():
    assert parse_fault("latency=2").timing == {"latency_frames": 2}
    assert parse_fault("joint_lag=0.05").timing == {"joint_lag_s": 0.05}
    assert parse_fault("frame_drop=0.2").timing == {"drop_rate": 0.2}
    assert parse_fault("jitter=0.005").timing == {"jitter_s": 0.005}
    assert parse_fault("dropout=0.1").timing == {} and not parse_fault("latency=1").on_readings
    for bad in ("latency=1.5", "frame_drop=1", "joint_lag=-0.1"):
        with pytest.raises(ScenarioError):
            parse_fault(bad)


def test_a_timing_fault_runs_the_loop_in_time():
    cfg = load_scenario("servo_occlusion_local", {"database.samples": 1200,
                                                  "controller.max_steps": 60,
                                                  "task.goal_frames": 2})
    task = build_task(cfg, 3)
    exp = experiment_settings({"experiment": {}})
    late = run_faulty(task, "gm+qp", parse_fault("latency=2"), exp)
    none = run_faulty(task, "gm+qp", Fault("none"), exp)
    assert late["stale_steps"] == late["steps"]  # every reading but frame 0 is late
    assert late["faulted_frames"] == late["steps"] and "stale_steps" not in none
    assert late["watchdog_trips"] == {}
    assert late["steps"] != none["steps"]  # the late camera changed the run


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(_REGISTRY, "fault_campaign", "faults:run")
        cfg = load_scenario("fault_campaign", ["experiment.seeds=1", "experiment.quick=true"])
    out = tmp_path_factory.mktemp("fault_campaign")
    return run(cfg, seed=0, out_dir=out), out


def test_quick_campaign_has_zero_crashes_and_zero_unreported_violations(quick):
    metrics, _ = quick
    s = metrics["summary"]
    assert s["crashes"] == 0, [r["crash_messages"] for r in metrics["table"] if r["crashes"]]
    assert s["joint_limit_steps"] == 0
    assert s["violations_in_reported_successes"] == 0
    assert s["false_successes"] == 0
    assert s["unreported_violations"] == 0 and metrics["violations"] == []
    assert all(r["status"] in STATUSES and r["stop_reason"] for r in metrics["runs"])


def test_quick_campaign_covers_every_scenario_fault_and_variant(quick):
    metrics, out = quick
    exp = metrics["settings"]
    keys = {(r["scenario"], r["fault"], r["variant"]) for r in metrics["table"]}
    n_variants = {"servo_outliers": 2, "servo_fov": 2, "servo_occlusion_local": 2}
    skipped = {(r["scenario"], r["fault"]) for r in metrics["not_applicable"]}
    # The shadow goal needs an obstacle: only servo_occlusion_local has one.
    assert skipped == {("servo_outliers", "shadow_goal"), ("servo_fov", "shadow_goal")}
    # Through pixels (quick mode): servo_pixels, one variant, the quick pixel faults, one seed.
    assert exp["pixel_scenarios"] == ["servo_pixels"] and exp["pixel_faults"] == [
        "none", "cover=30"]
    pixel_keys = {k for k in keys if k[0] == "servo_pixels"}
    assert pixel_keys == {("servo_pixels", f, "gm+qp") for f in exp["pixel_faults"]}
    assert len(keys) == (sum(n * len(exp["faults"]) for n in n_variants.values()) - 2 * 2
                         + len(pixel_keys))
    assert metrics["summary"]["runs"] == len(metrics["runs"]) == len(keys)
    # Every fault on the readings really hit them.
    for r in metrics["runs"]:
        if parse_fault(r["fault"]).on_readings or parse_fault(r["fault"]).on_image:
            assert r["faulted_frames"] > 0, (r["scenario"], r["fault"], r["variant"])
        # the pixel runs count what the image did and what the estimator labelled
        assert ("image_outliers" in r) == (r["scenario"] == "servo_pixels")
    assert (out / "fault_campaign.png").stat().st_size > 10_000
    assert (out / "fault_campaign.md").read_text().count("\n") == len(keys) + 2


def test_quick_campaign_statuses_say_what_happened(quick):
    metrics, _ = quick
    runs = {(r["scenario"], r["fault"], r["variant"]): r for r in metrics["runs"]}
    # The nominal run of the method succeeds in every scenario.
    for sc in ("servo_outliers", "servo_fov", "servo_occlusion_local"):
        assert runs[(sc, "none", "gm+qp")]["success"], sc
    # A goal that cannot be reached unoccluded: the QP never occludes and does not claim
    # success; the unconstrained baseline occludes.
    shadow = runs[("servo_occlusion_local", "shadow_goal", "gm+qp")]
    assert shadow["status"] in ("blocked", "stalled", "infeasible", "max_steps")
    assert shadow["occluded_steps"] == 0 and not shadow["success"]
    assert runs[("servo_occlusion_local", "shadow_goal", "gm+pinv")]["occluded_steps"] > 0
    # Lost for good: whatever the memory predicts, no run claims success (in quick mode's 150
    # steps a run may still be moving on predictions when the budget ends).
    lost = {r["status"] for k, r in runs.items() if k[1] == "burst=400"}
    assert "lost_features" in lost and lost <= {"lost_features", "max_steps"}
    # LLS cannot cope with the E8 outliers whatever the fault (docs/method.md section 7, E8).
    assert not any(r["success"] for k, r in runs.items() if k[0] == "servo_outliers"
                   and k[2] == "ls+qp")


# --- what the campaign found in the loop: no success claimed on memory predictions alone ----


class BlindAfter:
    """s = A q + b, every point lost (NaN) in frames [start, stop): a linear arm and camera."""

    def __init__(self, A: np.ndarray, b: np.ndarray, start: int, stop: int) -> None:
        self.A, self.b, self.q, self.t = A, b, np.zeros(A.shape[1]), 0
        self.start, self.stop = start, stop

    def read_joints(self) -> np.ndarray:
        return self.q.copy()

    def command(self, dq: np.ndarray) -> None:
        self.q = self.q + dq
        self.t += 1

    def read_features(self) -> np.ndarray:
        s = self.A @ self.q + self.b
        return np.full_like(s, np.nan) if self.start <= self.t < self.stop else s


def _linear_servo(start: int, stop: int) -> tuple[Any, Any]:
    from uvsopt.control.loop import LoopSettings, MemorySource, pinv_law, run_servo
    from uvsopt.memory import VisualMotorDatabase

    rng = np.random.default_rng(4)
    A, b = rng.normal(0, 300, (8, 4)), rng.uniform(150, 450, 8)
    Q = rng.uniform(-0.2, 0.2, (400, 4))
    db = VisualMotorDatabase(4, 8)
    db.extend(Q, Q @ A.T + b)
    system = BlindAfter(A, b, start, stop)
    source = MemorySource(db, k=50, grow=True)
    s_goal = A @ np.array([0.08, -0.05, 0.04, 0.06]) + b
    res = run_servo(system, system, s_goal, source, pinv_law(0.5, max_step=None),
                    LoopSettings(max_steps=200, tol_px=0.5, settle_steps=3, stall_steps=30,
                                 lost_patience=10))
    return res, db


def test_a_servo_that_never_sees_the_target_again_is_lost_not_converged():
    # On an exact linear map the memory's predictions are exact, so the blind servo does reach
    # the goal; it must still not claim so: nothing it measured says it did.
    res, db = _linear_servo(start=2, stop=10**6)
    assert res.status == "lost_features"
    assert "no target point measured" in res.reason
    assert res.error_px[-1] < 0.5  # the predictions were at the goal ...
    assert np.isnan(res.s[2:]).all()  # ... while every reading from frame 2 on was empty
    assert len(db) == 400 + 2  # only the two measured readings were stored


def test_a_burst_is_ridden_out_and_convergence_needs_measured_points():
    res, db = _linear_servo(start=2, stop=12)
    assert res.status == "converged"
    # The first 12 frames cannot all settle (10 of them are blind): at least 3 measured ones
    # after the burst make up the settled row.
    assert res.steps >= 12 + 3 - 1
    assert np.isfinite(res.s[-3:]).all()
    assert len(db) == 400 + res.steps + 1 - 10  # every reading stored except the blind ones


def test_a_fully_seen_servo_converges_as_before():
    res, db = _linear_servo(start=0, stop=0)
    assert res.status == "converged" and len(db) == 400 + res.steps + 1
