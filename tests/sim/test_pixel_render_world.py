"""Tests of the world through pixels (uvsopt.sim.pixels): readings born in rendered frames."""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.errors import InputError, ScenarioError
from uvsopt.scenario import load_scenario
from uvsopt.sim.pixels import PixelWorld
from uvsopt.sim.setup import build_world
from uvsopt.sim.world import SimulatedSystem
from uvsopt.vision import AprilTagTracker, VideoCamera


@pytest.fixture(scope="module")
def world_q0():
    world, q0 = build_world(load_scenario("video_replay"))
    print(f"renderer: {world.renderer.backend}")
    return world, q0


def test_pixels_enabled_builds_a_pixel_world_and_off_does_not():
    plain, _ = build_world(load_scenario("video_replay", ["pixels.enabled=false"]))
    assert not isinstance(plain, PixelWorld)


def test_a_reading_is_the_tracked_frame_within_a_third_of_a_pixel(world_q0):
    world, q0 = world_q0
    reading = world.read(q0)
    assert np.isfinite(reading.s).all()
    np.testing.assert_allclose(reading.s, world.true_features(q0), atol=0.35)
    assert not reading.outlier.any()


def test_outliers_are_counted_from_the_image_not_injected(world_q0):
    world, q0 = world_q0
    system = SimulatedSystem(world, q0, rng=0)
    for _ in range(5):
        system.command(np.array([0.004, -0.003, 0.002, 0.003]))
    m = world.report(system.log)
    assert m["image_outliers"] == 0 and m["image_lost_points"] == 0
    assert m["pixel_error_max_px"] < 0.5
    # a point that reads 10 px off is an image-born outlier of the report
    system.log[-1].s[0] += 10.0
    assert world.report(system.log)["image_outliers"] == 1


def test_recorded_frames_replay_to_the_live_features(world_q0, tmp_path):
    world, q0 = world_q0
    path = tmp_path / "run.avi"
    world.start_recording({path: "FFV1"})
    system = SimulatedSystem(world, q0, rng=0)
    for _ in range(4):
        system.command(np.array([0.003, 0.002, -0.002, 0.001]))
    live = world.stop_recording()
    assert live.shape == (5, world.n_features)
    with VideoCamera(path, AprilTagTracker(world.vision.tag_ids, world.vision.settings)) as cam:
        replay = np.array([cam.read_features() for _ in range(5)])
    np.testing.assert_allclose(replay, live, atol=0.01)


def test_contact_sheet_is_written(world_q0, tmp_path):
    world, q0 = world_q0
    system = SimulatedSystem(world, q0, rng=0)
    system.command(np.zeros(4))
    asked = []
    m = world.report(system.log, tmp_path, s_goal=world.true_features(q0),
                     predict=lambda q: asked.append(q) or world.true_features(q))
    assert (tmp_path / m["contact_sheet"]).stat().st_size > 10_000
    assert len(asked) == len(system.log)  # one prediction per frame of the sheet


@pytest.mark.parametrize(
    ("override", "error", "match"),
    [
        (["pixels.renderer=\"vulkan\""], InputError, "pixels.renderer"),
        (["pixels.distractors=[[0.0, 0.0]]", "pixels.distractor_ids=[0]"], ScenarioError,
         "distractors"),
        (["pixels.distractors=[[0.0, 0.0, 0.5]]"], ScenarioError, "distractor_ids"),
    ],
)
def test_bad_pixel_settings_name_the_key(override, error, match):
    with pytest.raises(error, match=match):
        build_world(load_scenario("video_replay", override))


def test_an_unknown_fourcc_names_the_codec(world_q0, tmp_path):
    world, _ = world_q0
    with pytest.raises(InputError, match="fourcc"):
        world.start_recording({tmp_path / "x.avi": "FFV"})


def test_a_cover_known_to_no_model_hides_a_tag_but_is_not_an_occlusion():
    # a 4 cm board 0.3 m from the start camera, in front of the first target point's tag
    world, q0 = build_world(load_scenario("video_replay", [
        "pixels.cover=[[-0.056, 0.016, 0.3], [-0.016, 0.016, 0.3], [-0.016, 0.056, 0.3], "
        "[-0.056, 0.056, 0.3]]",
    ]))
    reading = world.read(q0)
    assert np.isnan(reading.s[:2]).all() and np.isfinite(reading.s[2:]).all()
    assert not world.ground_truth(q0).occluded.any()


def test_contact_sheet_draws_the_predicted_points_where_they_are_predicted():
    from uvsopt.sim.pixels import contact_sheet

    class F:  # one frame of the sheet: a black image, tracked, true and predicted points
        index = 0
        image = np.zeros((240, 320, 3), np.uint8)
        s = np.array([100.0, 100.0])
        s_true = np.array([100.0, 100.0])
        s_pred = np.array([300.0, 200.0])  # half-size sheet: drawn at (150, 100)

    sheet = contact_sheet([F()])
    yellow = np.all(sheet == (0, 220, 255), axis=2)
    rows, cols = np.nonzero(yellow)
    assert rows.size > 0
    assert np.all(np.abs(cols - 150) <= 6) and np.all(np.abs(rows - 100) <= 6)
    F.s_pred = None
    assert not np.all(contact_sheet([F()]) == (0, 220, 255), axis=2).any()


@pytest.mark.parametrize("scenario", ["occlusion_demo_pixels", "occlusion_demo_ur5_pixels"])
def test_the_flagships_through_pixels_track_every_tag_at_the_start(scenario):
    world, q0 = build_world(load_scenario(scenario))
    assert isinstance(world, PixelWorld)
    print(f"{scenario}: renderer {world.renderer.backend}")
    reading = world.read(q0)
    np.testing.assert_allclose(reading.s, world.true_features(q0), atol=0.35)
    # the triangle is in view and is read (its vertices carry no markers: projection + noise)
    for so, true in zip(reading.s_obstacles, world.true_obstacle_features(q0), strict=True):
        np.testing.assert_allclose(so, true, atol=5 * world.tracker.settings.noise_px)


@pytest.mark.parametrize("renderer", ["mujoco", "opencv"])
def test_obstacle_vertices_are_read_from_their_tags_in_the_image(renderer):
    world, q0 = build_world(load_scenario("occlusion_demo_pixels", [
        "pixels.obstacle_tag_size=0.012", f'pixels.renderer="{renderer}"',
    ]))
    print(f"renderer asked {renderer}, running {world.renderer.backend}")
    scene = world.pixel_scene
    # one tag per tracked vertex, centred on it, with codes no target or distractor tag has
    (obstacle,) = world.scene.obstacles
    np.testing.assert_allclose([t.center for t in scene.obstacle_tags], obstacle.tracked_points)
    ids = [t.tag_id for t in scene.obstacle_tags]
    assert not set(ids) & {t.tag_id for t in scene.tags} and len(set(ids)) == len(ids)
    assert world.obstacle_vision is not None
    # no noise is drawn for them: the readings are the tracked tag centres, sub-pixel exact
    reading = world.read(q0)
    (so,) = reading.s_obstacles
    (true,) = world.true_obstacle_features(q0)
    assert np.isfinite(so).all()
    np.testing.assert_allclose(so, true, atol=0.35)
    # the target is still read as before
    np.testing.assert_allclose(reading.s, world.true_features(q0), atol=0.35)
    # a vertex whose tag leaves the image is not read (NaN), the others still are
    world.obstacle_vision.reset()
    rng = np.random.default_rng(1)
    for _ in range(200):
        q = q0 + rng.uniform(-0.15, 0.15, len(q0))
        true = world.true_obstacle_features(q)[0].reshape(-1, 2)
        inside = world.camera.in_image(true, margin=40.0)
        if inside.any() and not world.camera.in_image(true, margin=-40.0).all():
            break
    world.obstacle_vision.reset()
    (so,) = world.read(q).s_obstacles
    so = so.reshape(-1, 2)
    far_out = ~world.camera.in_image(true, margin=-40.0)
    assert np.isnan(so[far_out]).all()
    np.testing.assert_allclose(so[inside], true[inside], atol=0.35)
    # the report counts every vertex read so far against the vertices' true projections
    system = SimulatedSystem(world, q0, rng=0)  # its first reading is a third frame
    m = world.report(system.log)
    assert m["obstacle_vertex_reads"] == 9 and m["obstacle_pixel_error_max_px"] < 0.35


def test_without_obstacle_tags_the_vertices_are_their_projections_plus_noise():
    world, q0 = build_world(load_scenario("occlusion_demo_pixels"))
    assert world.obstacle_vision is None and world.pixel_scene.obstacle_tags == ()
    a = world.read(q0, rng=5).s_obstacles[0]
    b = world.read(q0, rng=5).s_obstacles[0]
    np.testing.assert_array_equal(a, b)  # the same noise draw: not from an image
    assert "obstacle_vertex_reads" not in world.report(SimulatedSystem(world, q0, rng=0).log)
