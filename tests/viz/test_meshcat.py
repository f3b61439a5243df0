"""The meshcat viewer without a browser: what it starts, what its pages hold, where it listens."""

from __future__ import annotations

import base64
import json
import os
import re
import threading
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import umsgpack
from hypothesis import given, settings
from hypothesis import strategies as st

from uvsopt.errors import InputError, InputTypeError
from uvsopt.runners.judge import save_trajectory
from uvsopt.scenario import load_scenario
from uvsopt.sim.camera import PinholeCamera
from uvsopt.sim.robot import Robot
from uvsopt.sim.scene import Obstacle, Scene, planar_points
from uvsopt.sim.setup import build_world
from uvsopt.sim.world import SimulatedSystem, World
from uvsopt.viz.meshcat import Viewer, _frame_indices
from uvsopt.viz.replay import record_scene, replay

ROOT = "/meshcat/uvsopt"
LOOPBACK = {"0100007F", "00000000000000000000000001000000"}  # /proc/net hex of 127.0.0.1, ::1


# --------------------------------------------------------------------------- helpers


def _listening() -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp*) of the TCP sockets this process listens on."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # 0A: LISTEN
                out.append(fields[1])
    return out


def _children() -> set[str]:
    pids: set[str] = set()
    for task in Path("/proc/self/task").iterdir():
        pids |= set((task / "children").read_text().split())
    return pids


def _commands(html: str) -> list[dict[str, Any]]:
    """The meshcat commands a static page replays, decoded."""
    m = re.search(r'<script id="uvsopt-commands" type="application/json">(.*?)</script>', html,
                  re.S)
    assert m is not None, "the page holds no command list"
    return [umsgpack.unpackb(base64.b64decode(c)) for c in json.loads(m.group(1))]


def _meta(html: str) -> dict[str, Any]:
    m = re.search(r'<script id="uvsopt-meta" type="application/json">(.*?)</script>', html, re.S)
    assert m is not None
    return json.loads(m.group(1))


def _transform(commands: list[dict[str, Any]], path: str) -> np.ndarray:
    found = [c for c in commands if c["type"] == "set_transform" and c["path"] == path]
    assert found, f"no transform for {path}"
    return np.array(found[-1]["matrix"], dtype=np.float64).reshape(4, 4).T


def _visible(commands: list[dict[str, Any]], path: str) -> bool:
    found = [c["value"] for c in commands if c["type"] == "set_property"
             and c["path"] == path and c["property"] == "visible"]
    assert found, f"no visibility for {path}"
    return bool(found[-1])


def _clips(commands: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    anims = [c for c in commands if c["type"] == "set_animation"]
    assert len(anims) == 1
    return {a["path"]: a["clip"] for a in anims[0]["animations"]}


def _track(clip: dict[str, Any], name: str) -> tuple[np.ndarray, np.ndarray]:
    (track,) = [t for t in clip["tracks"] if t["name"] == f".{name}"]
    times = np.array([k["time"] for k in track["keys"]], dtype=np.float64)
    return times, np.array([k["value"] for k in track["keys"]], dtype=np.float64)


@pytest.fixture(scope="module")
def world_q0() -> tuple[World, np.ndarray]:
    # The demo scenario with a triangular obstacle between the camera and the target, and a
    # camera whose fx, fy and principal point all differ, so that no mix-up goes unseen.
    cfg = load_scenario("broyden_wam4", {
        "camera.fx": 520.0, "camera.fy": 610.0, "camera.cx": 300.0, "camera.cy": 250.0,
        "obstacles": [{
            "shape": "triangle", "size": 0.06, "frame": "start_camera",
            "center": [0.03, 0.0, 0.3], "normal": [0.0, 0.0, -1.0], "tracked": [0, 1, 2],
        }],
    })
    return build_world(cfg)


def _log(world: World, q0: np.ndarray, steps: int) -> list[Any]:
    system = SimulatedSystem(world, q0, rng=np.random.default_rng(0))
    for t in range(steps - 1):
        system.command(0.004 * np.array([1.0, -0.5, 0.3, 0.8]) * np.cos(0.2 * t))
    return system.log


# --------------------------------------------------------------------------- no server unasked


def test_constructing_and_recording_start_no_server(world_q0: tuple[World, np.ndarray]) -> None:
    world, q0 = world_q0
    before = (_listening(), _children(), threading.active_count())
    viewer = Viewer(world)
    assert (_listening(), _children(), threading.active_count()) == before
    viewer.show(q0, s=world.true_features(q0))
    viewer.record(_log(world, q0, 5), s_goal=world.true_features(q0))
    assert "MeshCat.Viewer" in viewer.static_html()
    assert (_listening(), _children(), threading.active_count()) == before
    assert viewer.url is None


def test_record_scene_writes_a_self_contained_page(
    world_q0: tuple[World, np.ndarray], tmp_path: Path
) -> None:
    world, q0 = world_q0
    before = (_listening(), _children(), threading.active_count())
    log = _log(world, q0, 6)
    out = record_scene(tmp_path / "run" / "scene.html", world, log,
                       s_goal=world.true_features(q0), q_goal=q0)
    assert out == tmp_path / "run" / "scene.html" and out.is_file()
    assert (_listening(), _children(), threading.active_count()) == before
    html = out.read_text()
    assert "<script src" not in html and "<link" not in html
    # The viewer's JavaScript is inlined; it names URLs only as XML namespaces.
    assert set(re.findall(r"https?://[^\s\"'<>]+", html)) <= {"http://www.w3.org/1999/xhtml"}
    paths = {c["path"] for c in _commands(html) if c["type"] == "set_object"}
    robot = [p for p in paths if p.startswith(f"{ROOT}/robot/visuals/")]
    assert world.robot.visual_model is not None
    assert len(robot) == len(world.robot.visual_model.geometryObjects)
    for part in ("camera/frustum", "camera/image/backdrop", "camera/image/fov_band",
                 "camera/image/border", "goal_camera/frustum", "trail",
                 "world/obstacles/o0/face", "world/target/p3"):
        assert f"{ROOT}/{part}" in paths, part


# --------------------------------------------------------------------------- the animation


def test_animation_replays_the_logged_camera_poses(world_q0: tuple[World, np.ndarray]) -> None:
    world, q0 = world_q0
    log = _log(world, q0, 7)
    viewer = Viewer(world)
    viewer.record(log, s_goal=world.true_features(q0), fps=12.0)
    html = viewer.static_html()
    clip = _clips(_commands(html))[f"{ROOT}/camera"]
    assert clip["fps"] == 12.0
    times, positions = _track(clip, "position")
    np.testing.assert_array_equal(times, np.arange(7))
    expected = np.array([r.camera_pose[:3, 3] for r in log])
    np.testing.assert_allclose(positions, expected, atol=1e-6)  # float32 on the page
    _, quats = _track(clip, "quaternion")
    for (x, y, z, w), r in zip(quats, log, strict=True):
        # R of the unit quaternion (w, x, y, z) is the logged camera orientation.
        R = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
        np.testing.assert_allclose(R, r.camera_pose[:3, :3], atol=1e-5)
    meta = _meta(html)
    assert meta["n_frames"] == 7 and meta["frame_steps"] == list(range(7))


def test_long_runs_are_subsampled_keeping_first_and_last(
    world_q0: tuple[World, np.ndarray]
) -> None:
    world, q0 = world_q0
    log = _log(world, q0, 40)
    viewer = Viewer(world)
    viewer.record(log, s_goal=world.true_features(q0), max_frames=9)
    commands = _commands(viewer.static_html())
    steps = _meta(viewer.static_html())["frame_steps"]
    assert len(steps) == 9 and steps[0] == 0 and steps[-1] == 39
    _, positions = _track(_clips(commands)[f"{ROOT}/camera"], "position")
    expected = np.array([log[i].camera_pose[:3, 3] for i in steps])
    np.testing.assert_allclose(positions, expected, atol=1e-6)


def test_a_point_lost_midway_is_hidden_in_those_frames(world_q0: tuple[World, np.ndarray]) -> None:
    world, q0 = world_q0
    log = _log(world, q0, 5)
    for r in log[2:4]:
        r.s = r.s.copy()
        r.s[2:4] = np.nan  # point 1 untracked in steps 2 and 3
    viewer = Viewer(world)
    viewer.record(log, s_goal=world.true_features(q0))
    clips = _clips(_commands(viewer.static_html()))
    _, shown = _track(clips[f"{ROOT}/camera/image/measured/p1"], "visible")
    np.testing.assert_array_equal(shown, [1, 1, 0, 0, 1])
    # While hidden it waits where it reappears, never sweeping through a made-up place.
    _, at = _track(clips[f"{ROOT}/camera/image/measured/p1"], "position")
    np.testing.assert_array_equal(at[2], at[4])
    np.testing.assert_array_equal(at[3], at[4])
    assert not np.allclose(at[1], at[4])
    assert f"{ROOT}/camera/image/measured/p0" not in clips or not any(
        t["name"] == ".visible" for t in clips[f"{ROOT}/camera/image/measured/p0"]["tracks"]
    )


def test_paths_and_trees_are_drawn_as_lines(world_q0: tuple[World, np.ndarray]) -> None:
    world, q0 = world_q0
    path = np.array([[0.1, 0.0, 0.5], [0.2, 0.1, 0.6], [0.3, 0.1, 0.6]])
    tree = np.array([[[0.0, 0.0, 0.5], [0.1, 0.0, 0.5]], [[0.1, 0.0, 0.5], [0.1, 0.2, 0.5]]])
    viewer = Viewer(world)
    viewer.record(_log(world, q0, 3), s_goal=world.true_features(q0),
                  paths={"planned path": path}, trees={"goal/tree": tree})
    commands = _commands(viewer.static_html())
    objects = {c["path"]: c["object"] for c in commands if c["type"] == "set_object"}
    line = objects[f"{ROOT}/plan/paths/planned path"]
    assert line["object"]["type"] == "Line"
    vertices = line["geometries"][0]["data"]["attributes"]["position"]["array"].data
    np.testing.assert_allclose(np.frombuffer(vertices, np.float32).reshape(-1, 3), path,
                               atol=1e-7)
    segs = objects[f"{ROOT}/plan/trees/goal_tree"]
    assert segs["object"]["type"] == "LineSegments"
    vertices = segs["geometries"][0]["data"]["attributes"]["position"]["array"].data
    np.testing.assert_allclose(np.frombuffer(vertices, np.float32).reshape(-1, 3),
                               tree.reshape(-1, 3), atol=1e-7)


# --------------------------------------------------------------------------- the image plane


def test_image_marks_sit_where_the_pinhole_model_puts_them(
    world_q0: tuple[World, np.ndarray]
) -> None:
    world, q0 = world_q0
    cam = world.camera
    # Principal point, one focal length right and down, a corner, and an untracked point.
    s = np.array([cam.cx, cam.cy, cam.cx + cam.fx, cam.cy + cam.fy, 0.0, 0.0, np.nan, np.nan])
    viewer = Viewer(world)
    viewer.show(q0, s=s)
    html = viewer.static_html()
    d = _meta(html)["image_depth_m"]
    commands = _commands(html)
    expected = [[0.0, 0.0, d], [d, d, d], [-cam.cx / cam.fx * d, -cam.cy / cam.fy * d, d]]
    for i, p in enumerate(expected):
        path = f"{ROOT}/camera/image/measured/p{i}"
        np.testing.assert_allclose(_transform(commands, path)[:3, 3], p, atol=1e-6)
        assert _visible(commands, path)
    assert not _visible(commands, f"{ROOT}/camera/image/measured/p3")
    # Not given, not drawn.
    assert not _visible(commands, f"{ROOT}/camera/image/goal/p0")
    np.testing.assert_allclose(_transform(commands, f"{ROOT}/camera"), world.camera_pose(q0),
                               atol=1e-6)


def test_obstacle_edges_are_the_polygon_seen_through_the_camera(
    world_q0: tuple[World, np.ndarray]
) -> None:
    world, q0 = world_q0
    viewer = Viewer(world)
    viewer.show(q0)
    html = viewer.static_html()
    commands = _commands(html)
    T = world.camera_pose(q0)
    X = (world.scene.obstacles[0].polygon - T[:3, 3]) @ T[:3, :3]  # vertices, camera frame
    d = _meta(html)["image_depth_m"]
    for j in range(3):
        E = _transform(commands, f"{ROOT}/camera/image/obstacle/o0/e{j}")
        # A unit box along x, stretched and turned: its ends are E (-/+ 0.5, 0, 0).
        ends = (E[:3, 3] - 0.5 * E[:3, 0], E[:3, 3] + 0.5 * E[:3, 0])
        for end, vertex in zip(ends, (X[j], X[(j + 1) % 3]), strict=True):
            # Each end is where the vertex's ray crosses the image plane.
            np.testing.assert_allclose(np.cross(end / end[2], vertex / vertex[2]), 0, atol=1e-6)
            assert end[2] == pytest.approx(d, rel=0.01)


def test_replaced_points_and_obstacle_features_get_their_own_marks(
    world_q0: tuple[World, np.ndarray]
) -> None:
    world, q0 = world_q0
    cam = world.camera
    replaced = np.full(world.n_features, np.nan)
    replaced[4:6] = [cam.cx, cam.cy]
    s_obstacles = [np.array([cam.cx, cam.cy, np.nan, np.nan, cam.cx, cam.cy])]
    viewer = Viewer(world)
    viewer.show(q0, replaced=replaced, s_obstacles=s_obstacles)
    html = viewer.static_html()
    commands = _commands(html)
    d = _meta(html)["image_depth_m"]
    assert [_visible(commands, f"{ROOT}/camera/image/replaced/p{i}") for i in range(4)] == [
        False, False, True, False]
    np.testing.assert_allclose(
        _transform(commands, f"{ROOT}/camera/image/replaced/p2")[:3, 3], [0, 0, d], atol=1e-6)
    assert [_visible(commands, f"{ROOT}/camera/image/obstacle_features/o0/p{j}")
            for j in range(3)] == [True, False, True]


@settings(max_examples=40, deadline=None)
@given(n_steps=st.integers(1, 2000), max_frames=st.integers(1, 400))
def test_frame_indices_spread_over_the_run(n_steps: int, max_frames: int) -> None:
    idx = _frame_indices(n_steps, max_frames)
    assert len(idx) == min(n_steps, max_frames)
    assert np.all(np.diff(idx) > 0) and idx[0] == 0
    if max_frames > 1:
        assert idx[-1] == n_steps - 1
        # evenly spread: no gap more than one step wider than the mean gap
        assert np.diff(idx).max(initial=0) <= (n_steps - 1) / max(len(idx) - 1, 1) + 1


# --------------------------------------------------------------------------- lean pages


def test_ur5_is_drawn_with_its_light_collision_meshes() -> None:
    robot = Robot.load("ur5")
    q0 = robot.neutral()
    pose = robot.frame_pose(q0, "camera_link")
    target = planar_points("square", pose[:3, :3] @ [0, 0, 0.5] + pose[:3, 3],
                           pose[:3, :3] @ [0, 0, -1.0], 0.1)
    world = World(robot, PinholeCamera(), Scene(target))
    html = Viewer(world).static_html()
    assert _meta(html)["geometry"] == "collision"
    assert len(html) < 3_000_000, f"the UR5 page is {len(html) / 1e6:.1f} MB"
    # Its STL files have zero facet normals: they must reach the page as bare triangles, whose
    # normals the browser computes, not as the files (which it would light black).
    geometries = [g for c in _commands(html) if c["type"] == "set_object"
                  and c["path"].startswith(f"{ROOT}/robot/visuals/")
                  for g in c["object"]["geometries"]]
    assert len(geometries) == 8
    meshes = [g for g in geometries if g["type"] != "BoxGeometry"]
    assert len(meshes) == 7
    assert all(g["type"] == "BufferGeometry" and "index" in g["data"] for g in meshes)


# --------------------------------------------------------------------------- the live server


def test_open_serves_on_loopback_only_and_close_stops_it(
    world_q0: tuple[World, np.ndarray]
) -> None:
    world, q0 = world_q0
    before_listening, before_threads = set(_listening()), threading.active_count()
    viewer = Viewer(world)
    viewer.show(q0)
    url = viewer.open()
    try:
        assert viewer.open() == url  # idempotent
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+/static/", url)
        new = set(_listening()) - before_listening
        assert len(new) == 2, "a websocket/HTTP port and a ZMQ port"
        assert {a.split(":")[0] for a in new} <= LOOPBACK, new
        with urllib.request.urlopen(url, timeout=10) as reply:
            assert reply.status == 200 and b"MeshCat" in reply.read()
        viewer.show(q0 + 0.1)  # live commands get an answer from the server
    finally:
        viewer.close()
    assert set(_listening()) == before_listening
    assert threading.active_count() == before_threads
    with pytest.raises(urllib.error.URLError):
        urllib.request.urlopen(url, timeout=5)
    viewer.close()  # closing twice is harmless


def test_replay_serves_a_finished_run(tmp_path: Path) -> None:
    # A run folder as `uvsopt run` leaves it: the validated scenario and the trajectory.
    cfg = load_scenario("broyden_wam4")
    world, q0 = build_world(cfg)
    log = _log(world, q0, 6)
    (tmp_path / "scenario.json").write_text(json.dumps(cfg))
    save_trajectory(tmp_path / "trajectory.npz", world, log, s_goal=world.true_features(q0),
                    q_goal=q0)
    viewer = replay(tmp_path, block=False)
    try:
        assert viewer.url is not None
        with urllib.request.urlopen(viewer.url, timeout=10) as reply:
            assert reply.status == 200
        html = viewer.static_html()
        assert _meta(html)["n_frames"] == 6
        _, positions = _track(_clips(_commands(html))[f"{ROOT}/camera"], "position")
        np.testing.assert_allclose(positions, [r.camera_pose[:3, 3] for r in log], atol=1e-6)
    finally:
        viewer.close()


def test_replay_needs_a_run_folder(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"run_dir .*lacks \['scenario.json', 'trajectory.npz'\]"):
        replay(tmp_path, block=False)


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (lambda v, w, q: Viewer("world"),  # type: ignore[arg-type]
         InputTypeError, r"world must be a uvsopt"),
        (lambda v, w, q: Viewer(w, zmq_url=6000),  # type: ignore[arg-type]
         InputTypeError, r"zmq_url must be a str"),
        (lambda v, w, q: Viewer(w, fov_margin_px=-1.0), InputError, r"fov_margin_px must be >= 0"),
        (lambda v, w, q: v.show(q[:2]), InputError, r"q must have shape \(4,\), got shape \(2,\)"),
        (lambda v, w, q: v.show(q, s=np.zeros(6)), InputError, r"s must have shape \(8,\)"),
        (lambda v, w, q: v.show(q, s_obstacles=[np.zeros(6), np.zeros(6)]), InputError,
         r"s_obstacles must hold one array per obstacle \(1\), got 2"),
        (lambda v, w, q: v.show(q, s_obstacles=[np.zeros(4)]), InputError,
         r"s_obstacles\[0\] must have shape \(6,\)"),
        (lambda v, w, q: v.record([], s_goal=np.zeros(8)), InputTypeError, r"non-empty sequence"),
        (lambda v, w, q: v.record([q], s_goal=np.zeros(8)), InputTypeError,
         r"log items must have q, s, s_true and camera_pose"),
        (lambda v, w, q: v.record(_log(w, q, 2), s_goal=np.zeros(3)), InputError,
         r"s_goal must have shape \(8,\)"),
        (lambda v, w, q: v.record(_log(w, q, 2), s_goal=np.zeros(8), fps=0), InputError,
         r"fps must be > 0"),
        (lambda v, w, q: v.record(_log(w, q, 2), s_goal=np.zeros(8), paths={"p": np.zeros(3)}),
         InputError, r"paths\['p'\] must have shape \(any, 3\)"),
        (lambda v, w, q: v.record(_log(w, q, 2), s_goal=np.zeros(8), replaced=np.zeros((5, 8))),
         InputError, r"replaced must have shape \(2, 8\)"),
        (lambda v, w, q: v.save_html(3), InputTypeError, r"path must be a str or path-like"),
    ],
)
def test_bad_input_names_the_argument(
    world_q0: tuple[World, np.ndarray], call: Any, error: type, match: str
) -> None:
    world, q0 = world_q0
    with pytest.raises(error, match=match):
        call(Viewer(world), world, q0)


def test_obstacle_with_two_vertices_is_a_bar(world_q0: tuple[World, np.ndarray]) -> None:
    world, q0 = world_q0
    edge = Obstacle(world.scene.obstacles[0].polygon[:2], (0, 1))
    line_world = World(world.robot, world.camera, Scene(world.scene.target, (edge,)),
                       mount=world.mount)
    viewer = Viewer(line_world)
    viewer.show(q0)
    commands = _commands(viewer.static_html())
    bar = _transform(commands, f"{ROOT}/world/obstacles/o0/edges")
    np.testing.assert_allclose(bar[:3, 3], edge.polygon.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(bar[:3, 0]),
                               np.linalg.norm(edge.polygon[1] - edge.polygon[0]), atol=1e-6)
    assert f"{ROOT}/camera/image/obstacle/o0/e0" in {c["path"] for c in commands}


# --------------------------------------------------------------------------- camera frames


def _object(commands: list[dict[str, Any]], path: str) -> dict[str, Any]:
    found = [c["object"] for c in commands if c["type"] == "set_object" and c["path"] == path]
    assert found, f"no object at {path}"
    return found[-1]


def test_camera_frames_are_textures_on_the_image_plane(world_q0: tuple[World, np.ndarray]) -> None:
    world, q0 = world_q0
    cam = world.camera
    log = _log(world, q0, 6)
    red = np.zeros((240, 320, 3), np.uint8)
    red[:, :, 2] = 200
    red[:40, :60] = 255  # a white top-left corner: which way up the texture goes
    green = np.zeros((120, 160, 3), np.uint8)
    green[:, :, 1] = 180
    viewer = Viewer(world)
    viewer.record(log, s_goal=world.true_features(q0), images={0: red, 3: green})
    html = viewer.static_html()
    commands, clips = _commands(html), _clips(_commands(html))
    assert _meta(html)["image_steps"] == [0, 3]

    for k, (image, shown) in enumerate(((red, [1, 1, 1, 0, 0, 0]), (green, [0, 0, 0, 1, 1, 1]))):
        path = f"{ROOT}/camera/image/frame/f{k}"
        obj = _object(commands, path)
        (geometry,) = obj["geometries"]
        assert geometry["type"] == "PlaneGeometry"
        # The plane spans the image: W / fx and H / fy times its depth.
        T = _transform(commands, path)
        depth = T[2, 3]
        assert geometry["width"] == pytest.approx(cam.width / cam.fx * depth, rel=1e-6)
        assert geometry["height"] == pytest.approx(cam.height / cam.fy * depth, rel=1e-6)
        # The texture is the frame (JPEG, so within a few grey levels).
        url = obj["images"][0]["url"]
        assert url.startswith("data:image/jpeg;base64,")
        import cv2

        back = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8),
                            cv2.IMREAD_COLOR)
        assert back.shape == image.shape
        assert np.abs(back.astype(int) - image.astype(int)).mean() < 3.0
        _, visible = _track(clips[path], "visible")
        np.testing.assert_array_equal(visible, shown)

    # Texture coordinates: the plane's local (-w/2, +h/2) corner (the frame's top-left texel)
    # lies on the ray of pixel (0, 0), and (+w/2, -h/2) on that of pixel (W, H).
    geometry = _object(commands, f"{ROOT}/camera/image/frame/f0")["geometries"][0]
    T = _transform(commands, f"{ROOT}/camera/image/frame/f0")
    w, h = geometry["width"], geometry["height"]
    corners = (((-w / 2, h / 2), (0.0, 0.0)), ((w / 2, -h / 2), (cam.width, cam.height)))
    for local, (u, v) in corners:
        X = T @ np.array([local[0], local[1], 0.0, 1.0])
        np.testing.assert_allclose(X[:2] / X[2], [(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy],
                                   atol=1e-6)


def test_frames_need_step_indices_and_uint8_images(world_q0: tuple[World, np.ndarray]) -> None:
    world, q0 = world_q0
    log = _log(world, q0, 3)
    ok = np.zeros((10, 10, 3), np.uint8)
    for images, error, words in (
        ({5: ok}, InputError, "[0, 2]"),
        ({"0": ok}, InputTypeError, "step indices"),
        ({0: ok.astype(float)}, InputTypeError, "uint8"),
        ({0: ok[:, :, :2]}, InputTypeError, "(h, w, 3)"),
        ([ok], InputTypeError, "mapping"),
    ):
        with pytest.raises(error, match=re.escape(words)):
            Viewer(world).record(log, s_goal=world.true_features(q0), images=images)


def test_record_scene_shows_the_frames_of_a_world_seen_through_pixels(tmp_path: Path) -> None:
    from uvsopt.viz.replay import camera_images

    world, q0 = build_world(load_scenario("video_replay"))
    assert camera_images(build_world(load_scenario("broyden_wam4"))[0], [np.eye(4)], 5) == {}
    system = SimulatedSystem(world, q0, rng=np.random.default_rng(0))
    for _ in range(6):
        system.command(np.full(world.n_joints, 0.01))
    page = record_scene(tmp_path / "scene.html", world, system.log,
                        s_goal=world.true_features(q0), n_images=3)
    html = page.read_text()
    assert _meta(html)["image_steps"] == [0, 3, 6]
    commands = _commands(html)
    url = _object(commands, f"{ROOT}/camera/image/frame/f2")["images"][0]["url"]
    import cv2

    shown = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8),
                         cv2.IMREAD_COLOR)
    # The last texture is the frame rendered at the last logged camera pose, half size: nearer
    # it than to the first frame's (JPEG blurs the textured background; compare smoothed).
    def smooth_half(pose: np.ndarray) -> np.ndarray:
        frame = world.renderer.render(pose).image
        half = cv2.resize(frame, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        return cv2.GaussianBlur(half, (5, 5), 0).astype(int)

    last, first = smooth_half(system.log[-1].camera_pose), smooth_half(system.log[0].camera_pose)
    seen = cv2.GaussianBlur(shown, (5, 5), 0).astype(int)
    assert seen.shape == last.shape
    assert last.std() > 10, "the rendered frame should show the scene, not a flat colour"
    err_last, err_first = np.abs(seen - last).mean(), np.abs(seen - first).mean()
    assert err_last < 6.0 and err_last < 0.1 * err_first, (err_last, err_first)
