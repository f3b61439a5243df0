"""Quick mode of the trifocal servo through ORB matches (``trifocal_orb_servo``): the servo,
fed only the features an ORB tracker finds in rendered frames, brings the camera towards the
goal, judged by the ground-truth pose.

The OpenCV textured-views renderer draws the frames here (no GL context needed, the same
images everywhere); the shipped scenario renders with MuJoCo where it can.
"""

from __future__ import annotations

import numpy as np
import pytest

import uvsopt.runners
from uvsopt.errors import ScenarioError
from uvsopt.runners.trifocal_kind import run
from uvsopt.scenario import load_scenario

QUICK = {"experiment.orb_renderer": "opencv", "database.samples": 80,
         "controller.max_steps": 60, "experiment.orb_max_points": 40}
START_ERROR_M = float(np.linalg.norm([0.054, 0.054, 0.054]))  # T1's goal displacement


@pytest.fixture(autouse=True)
def _registered(monkeypatch):
    monkeypatch.setitem(uvsopt.runners._REGISTRY, "trifocal", "trifocal:run")


def test_orb_servo_reduces_the_true_pose_error(tmp_path):
    cfg = load_scenario("trifocal_orb_servo", QUICK)
    m = run(cfg, seed=0, out_dir=tmp_path, figures=True)
    assert m["controller"] == "trifocal_orb" and m["renderer"] == "opencv"
    # within 60 steps from 80 explored frames the true camera position error falls at least
    # tenfold (T1 starts 9.4 cm from its goal)
    assert m["final_position_error_m"] < 0.1 * START_ERROR_M, m
    assert m["fov_exit_steps"] == 0
    # the tracker kept most of its points, and what it reported was (nearly) all true
    assert m["task_points_genuine"] >= 0.9 * m["task_points"]
    assert m["inliers_min"] >= 0.5 * m["task_points"]
    assert m["transfer_error_median_px"] < 1.5
    traj = np.load(tmp_path / "trajectory.npz")
    for key in ("orb_matches", "orb_inliers", "orb_transfer_median_px"):
        assert traj[key].shape == (m["steps"] + 1,), key
    assert (tmp_path / "orb_frames.png").is_file()


def test_orb_servo_bad_settings_name_the_key(tmp_path):
    cfg = load_scenario("trifocal_orb_servo", {"experiment.orb_min_inliers": 3})
    with pytest.raises(ScenarioError, match="min_inliers"):
        run(cfg, seed=0, out_dir=tmp_path, figures=False)
    with pytest.raises(ScenarioError, match="orb_renderer"):
        load_scenario_and_run({"experiment.orb_renderer": "pov"}, tmp_path)


def load_scenario_and_run(overrides, tmp_path):
    return run(load_scenario("trifocal_orb_servo", overrides), seed=0, out_dir=tmp_path,
               figures=False)
