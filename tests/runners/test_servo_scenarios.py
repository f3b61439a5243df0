"""Quick-mode runs of the servo scenarios: the qualitative result of each, judged by ground truth.

Smaller memories and budgets than the shipped scenarios (``benchmarks/sweep_servo.py`` gives
the 20-seed numbers); the seeds are fixed, so each test is deterministic.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from uvsopt.runners.servo import run
from uvsopt.scenario import load_scenario

#: The judge's safety distance (docs/method.md) less three standard deviations of the tracker noise.
ZETA_TOL = 10.0 - 3 * 0.5


def run_quick(name: str, seed: int, tmp_path: Path, **overrides: Any) -> dict[str, Any]:
    cfg = load_scenario(name, overrides)
    metrics = run(cfg, seed=seed, out_dir=tmp_path, figures=False)
    return {metrics["variant"]: metrics, **metrics.get("baselines", {})}


@pytest.mark.parametrize("seed", [0, 1])
def test_e8_irls_reaches_the_goal_where_lls_sticks(seed, tmp_path):
    m = run_quick("servo_outliers", seed, tmp_path,
                  **{"database.samples": 2500, "controller.max_steps": 250})
    irls, lls = m["gm+qp"], m["ls+qp"]
    assert irls["success"] and irls["final_image_error_px"] < 1.0
    assert irls["replaced_points"] > 0  # the outliers from step 60 were replaced
    assert not lls["success"] and lls["final_image_error_px"] > 5.0
    assert lls["status"] == "stalled"


@pytest.mark.parametrize("seed", [0, 2])
def test_fov_qp_keeps_the_margin_where_pinv_leaves_the_image(seed, tmp_path):
    m = run_quick("servo_fov", seed, tmp_path, **{"database.samples": 8000})
    qp, pinv = m["gm+qp"], m["gm+pinv"]
    assert pinv["min_fov_margin_px"] < 0.0 and pinv["fov_exit_steps"] > 0
    assert qp["min_fov_margin_px"] >= ZETA_TOL
    assert qp["success"] and qp["fov_exit_steps"] == 0


@pytest.mark.parametrize("seed", [0, 1])
def test_occlusion_qp_goes_around_where_pinv_occludes(seed, tmp_path):
    m = run_quick("servo_occlusion_local", seed, tmp_path, **{"database.samples": 2500})
    qp, pinv = m["gm+qp"], m["gm+pinv"]
    assert pinv["occluded_steps"] > 0 and pinv["min_occlusion_margin_px"] < 0.0
    assert qp["occluded_steps"] == 0 and qp["min_occlusion_margin_px"] >= ZETA_TOL
    assert qp["success"] and qp["qp_infeasible_steps"] == 0
    assert qp["joint_limit_violations"] == 0


def test_the_run_saves_the_controllers_per_step_log(tmp_path):
    out = tmp_path / "not" / "made"  # the run makes its folder
    run_quick("servo_occlusion_local", 0, out, **{"database.samples": 1500})
    with np.load(out / "trajectory.npz") as z:
        T = len(z["q"])
        for key in ("loop_q", "loop_error_px", "loop_replaced", "loop_min_fov_margin_px",
                    "loop_min_occlusion_margin_px", "loop_n_active", "loop_active",
                    "loop_qp_solve_time", "loop_step_time"):
            assert len(z[key]) == T, key
        # what the controller measured agrees with the judge's ground truth within noise
        measured = z["loop_min_occlusion_margin_px"][:-1]
        assert np.nanmax(np.abs(measured - _true_occlusion(z)[:-1])) < 5.0


def _true_occlusion(z: Any) -> np.ndarray:
    from uvsopt.constraints import polygon_signed_distance

    K, poses = z["K"], z["camera_pose"]
    tri = z["obstacle_points"][0]
    out = []
    for T, s in zip(poses, z["s_true"], strict=True):
        cam = (tri - T[:3, 3]) @ T[:3, :3]
        px = (cam @ K.T)[:, :2] / cam[:, 2:3]
        out.append(np.min(polygon_signed_distance(s.reshape(-1, 2), px).d))
    return np.array(out)


def test_an_experiment_key_the_servo_kind_would_ignore_is_refused(tmp_path):
    from uvsopt.errors import ScenarioError
    from uvsopt.run import run_scenario

    with pytest.raises(ScenarioError, match="experiment.trials"):
        run_scenario("broyden_wam4", out=tmp_path, overrides=["experiment.trials=3"])


def test_e8_through_pixels_irls_labels_the_look_alike_that_lls_takes(tmp_path):
    # the outliers are born in the images: from step 30 tag 1 reads its look-alike, 72 px off
    # (the shipped memory and renderer; a 60-step budget: the outliers start at step 30)
    m = run_quick("servo_outliers_pixels", 0, tmp_path,
                  **{"controller.max_steps": 60, "task.goal_frames": 2})
    irls, lls = m["gm+qp"], m["ls+qp"]
    for r in (irls, lls):
        assert r["image_outliers"] >= 25  # point 1 off in every step from 30 to the end
    # IRLS labels exactly the image-born outliers; LLS labels none of them
    assert irls["labelled_true_outliers"] == irls["image_outliers"]
    assert irls["label_precision"] == 1.0 and irls["label_recall"] == 1.0
    assert lls["labelled_true_outliers"] == 0
    with np.load(tmp_path / "trajectory.npz") as z:
        truth, labels = z["image_outlier"], z["loop_replaced"]
    n = min(len(truth), len(labels))
    assert truth[:30].sum() == 0 and truth[30:n, 1].all()  # only point 1, only from step 30
    assert np.array_equal(truth[:n] & labels[:n], truth[:n])
