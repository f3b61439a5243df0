"""The camera perturbation of a scenario (sim side): bounds, determinism, the scene kept."""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.errors import ScenarioError
from uvsopt.scenario import load_scenario
from uvsopt.sim.camera import rpy_matrix
from uvsopt.sim.setup import build_world, perturbed_camera

PERTURB = ["camera.perturb_focal=0.25", "camera.perturb_center_px=15.0",
           "camera.perturb_mount_rad=0.1"]


def test_no_perturbation_is_the_nominal_camera():
    c = load_scenario("planning_wam4")["camera"]
    cam, mount, info = perturbed_camera(c, 7)
    assert info == {}
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (c["fx"], c["fy"], c["cx"], c["cy"])
    assert mount.rpy == tuple(c["mount_rpy"])


def test_perturbations_stay_in_their_bounds_and_repeat_per_seed():
    c = load_scenario("planning_wam4", PERTURB)["camera"]
    angles, fxs = [], []
    for seed in range(40):
        cam, mount, info = perturbed_camera(c, seed)
        assert abs(cam.fx / c["fx"] - 1) <= 0.25 and abs(cam.fy / c["fy"] - 1) <= 0.25
        assert abs(cam.cx - c["cx"]) <= 15 and abs(cam.cy - c["cy"]) <= 15
        # The mount's rotation from the nominal one is the angle drawn, at most 0.1 rad.
        R = rpy_matrix(np.array(c["mount_rpy"])).T @ rpy_matrix(np.array(mount.rpy))
        angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
        assert angle == pytest.approx(info["mount_rotation_rad"], abs=1e-9) and angle <= 0.1
        again = perturbed_camera(c, seed)
        assert (again[0], again[1]) == (cam, mount)
        angles.append(angle)
        fxs.append(cam.fx)
        assert perturbed_camera(c, seed, draw=1)[0] != cam
    # Spread over the ranges, not stuck at one end.
    assert max(angles) > 0.07 and min(angles) < 0.03
    assert max(fxs) > c["fx"] * 1.15 and min(fxs) < c["fx"] * 0.85


def test_the_scene_is_placed_with_the_nominal_camera():
    cfg0 = load_scenario("planning_wam4")
    cfg = load_scenario("planning_wam4", PERTURB)
    w0, q0 = build_world(cfg0, 3)
    w, q = build_world(cfg, 3)
    np.testing.assert_array_equal(q0, q)
    np.testing.assert_array_equal(w.scene.target, w0.scene.target)
    for o, o0 in zip(w.scene.obstacles, w0.scene.obstacles, strict=True):
        np.testing.assert_array_equal(o.polygon, o0.polygon)
    # The image differs: the camera does.
    assert np.abs(w.true_features(q) - w0.true_features(q)).max() > 1.0


@pytest.mark.parametrize("key", ["camera.perturb_focal=0.95", "camera.perturb_mount_rad=-0.1"])
def test_bad_perturbations_name_the_key(key):
    c = load_scenario("planning_wam4", [key])["camera"]
    with pytest.raises(ScenarioError, match="camera.perturb_"):
        perturbed_camera(c, 0)
