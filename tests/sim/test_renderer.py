"""Tests of the eye-in-hand camera renderers (uvsopt.sim.renderer): MuJoCo and its fallback.

Known answers: a tag rendered at a known pose and detected must land on the projection of its
true corners (the renderer's intrinsics and the detector's pixel convention are both exact);
depth must be the pose's z; the OpenCV renderer is the oracle of the 3-D one.
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.sim.camera import PinholeCamera, rpy_matrix
from uvsopt.sim.markers import place_tags, tag_bitmap
from uvsopt.sim.renderer import (
    MujocoRenderer,
    OpenCVRenderer,
    make_renderer,
    pixel_scene,
)
from uvsopt.vision import detect_tag_list

#: The asymmetric intrinsics of the exactness acceptance test.
CAMERA = PinholeCamera(fx=612.0, fy=598.0, cx=318.3, cy=243.7, width=640, height=480)
TAG = 0.06  # side of the test tag, metres


def single_tag_scene():
    """A tag centred on the world origin in the z = 0 plane, seen from +z.

    The plate needs three points; the other two tags are 1 m away, out of every view here.
    """
    target, viewpoint, _ = _tag_args()
    return pixel_scene(target, (), viewpoint, tag_size=TAG)


def random_poses(n: int, seed: int) -> list[np.ndarray]:
    """Camera poses (4, 4) that see the origin's tag whole: 0.3-0.9 m away, tilted <= 40 deg."""
    rng = np.random.default_rng(seed)
    poses = []
    while len(poses) < n:
        dist = rng.uniform(0.3, 0.9)
        tilt = np.deg2rad(rng.uniform(0.0, 40.0))
        az = rng.uniform(-np.pi, np.pi)
        centre = dist * np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az),
                                  np.cos(tilt)])
        z = -centre / dist
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        R0 = np.stack([x, np.cross(z, x), z], axis=1)
        T = np.eye(4)
        T[:3, :3] = R0 @ rpy_matrix(np.array([*rng.uniform(-0.1, 0.1, 2), rng.uniform(-3, 3)]))
        T[:3, 3] = centre
        px = CAMERA.project_world(place_tags(*_tag_args())[0].corners, T)
        if CAMERA.in_image(px, margin=10.0).all():
            poses.append(T)
    return poses


def _tag_args():
    return (np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
            np.array([0.0, 0.0, 1.0]), TAG)


def corner_errors(renderer, poses, detector="auto") -> np.ndarray:
    """Distance (px) of each detected corner of tag 0 to the projection of its true corner."""
    tag = renderer.scene.tags[0]
    errors = []
    for T in poses:
        found = [d for d in detect_tag_list(renderer.render(T).image, detector=detector)
                 if d.tag_id == tag.tag_id]
        assert len(found) == 1, "the tag must be detected at every pose"
        true = CAMERA.project_world(tag.corners, T)
        errors.append(np.linalg.norm(found[0].corners - true, axis=1))
    return np.concatenate(errors)


@pytest.fixture(scope="module")
def renderer_3d():
    r = make_renderer(CAMERA, single_tag_scene())
    if r.backend != "mujoco":
        warnings.warn("no GL context here: the 3-D renderer fell back to OpenCV", stacklevel=1)
    print(f"renderer under test: {r.backend}")
    yield r
    r.close()


@pytest.mark.parametrize("which", ["3-D", "opencv"])
def test_tag_corners_at_random_poses_land_on_their_projection(which, renderer_3d):
    """Quick mode: 50 poses (benchmarks/bench_pixels.py measures the acceptance's 100)."""
    renderer = renderer_3d if which == "3-D" else OpenCVRenderer(CAMERA, single_tag_scene())
    err = corner_errors(renderer, random_poses(50, seed=14))
    print(f"{renderer.backend}: median {np.median(err):.3f} px, max {err.max():.3f} px")
    assert np.median(err) <= 0.15
    assert err.max() <= 0.5


def test_principal_point_offset_has_the_sign_that_moves_the_image():
    """Shifting cx by +20 px moves every detected corner by +20 px in u (and cy in v)."""
    scene = single_tag_scene()
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down -z at the tag
    T[:3, 3] = [0.0, 0.0, 0.5]
    base = make_renderer(CAMERA, scene)
    shifted_cam = PinholeCamera(612.0, 598.0, 338.3, 233.7, 640, 480)
    shifted = make_renderer(shifted_cam, scene)
    c0 = detect_tag_list(base.render(T).image)[0].corners
    c1 = detect_tag_list(shifted.render(T).image)[0].corners
    np.testing.assert_allclose(c1 - c0, np.tile([20.0, -10.0], (4, 1)), atol=0.1)


def test_depth_is_the_distance_along_the_optical_axis(renderer_3d):
    if not isinstance(renderer_3d, MujocoRenderer):
        why = "no GL context: the OpenCV fallback renders no depth"
        if os.environ.get("CI") == "true":  # .ci/run installs the EGL driver: GL must be there
            pytest.fail(why)
        pytest.skip(why)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [0.0, 0.0, 0.5]
    frame = renderer_3d.render(T, depth=True)
    assert frame.depth is not None and frame.depth.shape == (480, 640)
    # the tag at the principal point is 0.5 m away; the wall 0.3 m behind the plate
    assert frame.depth[244, 318] == pytest.approx(0.5, abs=1e-3)
    assert frame.depth[5, 5] > 0.75


def test_3d_and_opencv_images_agree_where_the_tag_is(renderer_3d):
    """The fallback is the oracle: the tag's black cells sit on the same pixels."""
    T = random_poses(1, seed=3)[0]
    a = renderer_3d.render(T).image.astype(int).mean(axis=2)
    b = OpenCVRenderer(CAMERA, single_tag_scene()).render(T).image.astype(int).mean(axis=2)
    px = CAMERA.project_world(single_tag_scene().tags[0].corners, T)
    lo, hi = np.floor(px.min(axis=0)).astype(int), np.ceil(px.max(axis=0)).astype(int)
    dark_a = a[lo[1]:hi[1], lo[0]:hi[0]] < 60
    dark_b = b[lo[1]:hi[1], lo[0]:hi[0]] < 60
    assert (dark_a == dark_b).mean() > 0.95


def test_tag_bitmap_is_the_family_code_with_a_black_border():
    bits = tag_bitmap(0, cell_px=1)
    assert bits.shape == (8, 8)
    assert (bits[0] == 0).all() and (bits[:, 0] == 0).all() and (bits[-1] == 0).all()
    assert 0 < (bits[1:-1, 1:-1] == 255).sum() < 36
    assert not (tag_bitmap(0, 1) == tag_bitmap(1, 1)).all()


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: tag_bitmap(587), "tag_id"),
        (lambda: make_renderer(CAMERA, single_tag_scene(), backend="vulkan"), "backend"),
        (lambda: pixel_scene(np.zeros((1, 3)), (), np.ones(3)), "at least 2"),
        (lambda: pixel_scene(_tag_args()[0], (), np.ones(3), distractors=(np.zeros(3),)),
         "distractor_ids"),
    ],
)
def test_bad_input_names_the_argument(call, match):
    with pytest.raises(InputError, match=match):
        call()


@pytest.mark.parametrize("name", ["occlusion_demo_pixels", "occlusion_demo_ur5_pixels"])
def test_the_arm_never_enters_its_own_eye_in_hand_view(name: str) -> None:
    """The renderer draws no robot links; this holds because in the pixel scenarios no link
    is ever in the camera's view: points filling each link's bounding box, at the start and at
    200 configurations within +-0.3 rad of it (wider than the memory's box), all project
    outside the image or lie behind the camera. A scene change that breaks this fails here."""
    import pinocchio

    from uvsopt.scenario import load_scenario
    from uvsopt.sim.setup import build_world

    world, q0 = build_world(load_scenario(name, {"pixels.enabled": False}))
    robot, cam = world.robot, world.camera
    geometry = robot.collision_model
    data, gdata = robot.model.createData(), geometry.createData()
    rng = np.random.default_rng(3)
    boxes = []
    for g in geometry.geometryObjects:
        g.geometry.computeLocalAABB()
        lo, hi = np.array(g.geometry.aabb_local.min_), np.array(g.geometry.aabb_local.max_)
        assert np.all(np.isfinite(lo)) and np.all(hi > lo), g.name
        boxes.append(lo + (hi - lo) * rng.random((400, 3)))
    assert len(boxes) >= 5
    for k in range(201):
        q = q0 if k == 0 else q0 + rng.uniform(-0.3, 0.3, len(q0))
        pinocchio.forwardKinematics(robot.model, data, q)
        pinocchio.updateGeometryPlacements(robot.model, data, geometry, gdata)
        T = world.camera_pose(q)
        for M, V in zip(gdata.oMg, boxes, strict=True):
            Pc = (V @ M.rotation.T + M.translation - T[:3, 3]) @ T[:3, :3]
            front = Pc[:, 2] > 1e-3
            if front.any():
                assert not cam.in_image(cam.project(Pc[front])).any(), (k, q)
