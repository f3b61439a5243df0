"""The meshcat viewer: robot, camera frustum and image plane, scene, trees and paths.

:class:`Viewer` draws a simulated :class:`~uvsopt.sim.world.World` live (:meth:`Viewer.show`
after :meth:`Viewer.open`) or as a recorded animation (:meth:`Viewer.record`) that
:meth:`Viewer.static_html` packs into one self-contained page. :func:`record_scene` is what a
runner calls to write ``DIR/scene.html``; :func:`replay` plays a finished run's folder in the live
viewer (``uvsopt view DIR``).

What the scene holds (node paths under ``/meshcat/uvsopt``):

- ``robot``: Pinocchio's meshcat geometry of the arm. A robot whose visual meshes would make the
  page heavy (the UR5's are about 7 MB of COLLADA) is drawn with its collision meshes.
- ``world``: the target points and the obstacle polygons in 3-D.
- ``camera``: the camera frame and its viewing frustum from K and the image size, closed by the
  image plane, on which the current camera image is drawn as 3-D marks: the measured target
  points, their true projections, the goal image, replaced outlier points, the obstacle polygon
  and its tracked vertices, the image border and the FOV margin band. A run seen through
  pixels also shows its rendered camera frames on that plane (``camera/image/frame``), each
  from its step until the next one's.
- ``goal_camera``, ``trail``, ``plan``: the camera at the goal configuration, the path of the
  camera centre over the run, and end-effector paths and trees (planned path, RRT trees).

The viewer is sim-side code (it reads the world's ground truth); nothing that decides may import
it. It starts no server on import or in its constructor: the scene is kept in memory, and only
:meth:`Viewer.open` starts meshcat's server, on 127.0.0.1, in a thread of this process.
"""


from __future__ import annotations

import base64
import json
import logging
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pinocchio
from numpy.typing import NDArray

with warnings.catch_warnings():
    # meshcat's server imports pyzmq's deprecated tornado shim; nothing a user can act on.
    warnings.filterwarnings("ignore", message="zmq.eventloop.ioloop is deprecated",
                            category=DeprecationWarning)
    import meshcat
    import meshcat.animation as mcanim
    import meshcat.geometry as mg
    from meshcat.servers import zmqserver
    from pinocchio.visualize import MeshcatVisualizer

from uvsopt._validation import as_array, check_positive
from uvsopt.errors import InputError, InputTypeError, UvsoptError
from uvsopt.sim.world import World
from uvsopt.viz.meshcat_server import LocalServer, SceneWindow
from uvsopt.viz.plots import COLOURS

__all__ = ["Viewer"]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: Visual meshes above this many bytes on disk are replaced by the collision meshes.
MESH_BUDGET_BYTES = 2_000_000

_ROOT = "uvsopt"


def _hex(colour: str) -> int:
    return int(colour.lstrip("#"), 16)


# The figures' palette (uvsopt.viz.plots), so a point has one colour in every view.
_COLOUR = {
    "target": _hex(COLOURS["target"]),
    "goal": _hex(COLOURS["goal"]),
    "obstacle": _hex(COLOURS["obstacle"]),
    "replaced": _hex(COLOURS["replaced"]),
    "plan": _hex(COLOURS["plan"]),
    "true": 0xFFFFFF,
    "frustum": 0x17BECF,
    "band": 0xFFD700,
    "backdrop": 0x202020,
    "border": 0xFFFFFF,
}
_PATH_COLOURS = (_COLOUR["plan"], 0x17BECF, 0xBCBD22, 0x8C564B, 0xE377C2, 0x7F7F7F)
_TREE_COLOURS = (0x1F77B4, 0xFF7F0E, 0x2CA02C, 0x9467BD, 0x8C564B, 0x7F7F7F)

# Radii of the image-plane marks in pixels: nested so that coinciding marks stay readable.
_MARK_RADIUS_PX = {"true": 5.0, "measured": 10.0, "replaced": 13.0, "goal": 16.0, "obstacle": 9.0}
_EDGE_WIDTH_PX = 5.0
# Marks farther than this many image sizes off the image are not drawn (a point near the camera
# plane projects arbitrarily far away).
_FAR_OFF_IMAGE = 2.0

_LEGEND = (
    ("measured target points", "target"),
    ("true projections", "true"),
    ("goal image", "goal"),
    ("replaced outliers", "replaced"),
    ("obstacle", "obstacle"),
    ("FOV margin band", "band"),
    ("camera frustum, trail", "frustum"),
    ("paths", "plan"),
)



# --------------------------------------------------------------------------- geometry helpers


class _PlaneGeometry(mg.Geometry):
    """A flat rectangle of ``width`` x ``height`` (m) in its local x-y plane, centred on the
    origin, whose texture's top row is at local +y (three.js's PlaneGeometry)."""

    def __init__(self, width: float, height: float) -> None:
        super().__init__()
        self.width, self.height = float(width), float(height)

    def lower(self, object_data: Any) -> dict[str, Any]:
        return {"uuid": self.uuid, "type": "PlaneGeometry", "width": self.width,
                "height": self.height, "widthSegments": 1, "heightSegments": 1}


class _JpegImage(mg.Image):
    """An image texture's picture as JPEG bytes (a camera frame is a tenth of its PNG)."""

    def __init__(self, data: bytes) -> None:
        super().__init__()
        self.data = data

    def lower(self, object_data: Any) -> dict[str, Any]:
        return {"uuid": self.uuid,
                "url": "data:image/jpeg;base64," + base64.b64encode(self.data).decode("ascii")}


#: JPEG quality of the camera frames drawn on the image plane.
FRAME_JPEG_QUALITY = 85


def _translation(p: Array) -> Array:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _segment_pose(p0: Array, p1: Array) -> Array:
    """Pose of a unit box along x, centred at 0, stretched to span the segment p0 -> p1."""
    v = p1 - p0
    length = float(np.linalg.norm(v))
    T = _translation(0.5 * (p0 + p1))
    if length < 1e-12:
        T[:3, :3] = np.diag([1e-9, 1.0, 1.0])
        return T
    x = v / length
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    T[:3, :3] = np.column_stack([x, y, np.cross(x, y)]) @ np.diag([length, 1.0, 1.0])
    return T


def _quaternion_xyzw(R: Array) -> Array:
    """Unit quaternion [x, y, z, w] (three.js order) of a rotation matrix."""
    w, x, y, z = meshcat.transformations.quaternion_from_matrix(R)
    return np.array([x, y, z, w])


def _frame_indices(n_steps: int, max_frames: int) -> NDArray[np.int64]:
    """Indices of the steps drawn as frames: evenly spread, always the first and the last."""
    n = min(n_steps, max_frames)
    if n <= 1:
        return np.zeros(min(n_steps, 1), dtype=np.int64)
    return np.unique(np.round(np.linspace(0, n_steps - 1, n)).astype(np.int64))


def _points(P: Array) -> NDArray[np.float32]:
    """meshcat's vertex layout: float32 (3, n)."""
    return np.ascontiguousarray(np.asarray(P, dtype=np.float32).T)


def _safe_name(name: str) -> str:
    return name.replace("/", "_") or "_"


def _mesh_bytes(geometry: pinocchio.GeometryModel) -> int:
    return sum(
        os.path.getsize(g.meshPath) for g in geometry.geometryObjects
        if g.meshPath and os.path.isfile(g.meshPath)
    )


def _rgb(rgba: Any) -> int:
    r, g, b = (int(round(255 * float(c))) for c in list(rgba)[:3])
    return (r << 16) | (g << 8) | b


def _stl_triangles(geometry_object: Any) -> mg.TriangularMeshGeometry | None:
    """The triangles of an STL mesh as loaded by Pinocchio, or None for anything else.

    STL files often carry zero facet normals (the UR5's collision meshes do), which the
    browser would light black; as bare triangles it computes the normals itself. The
    vertices are already scaled by the mesh scale.
    """
    mesh = geometry_object.geometry
    if not (geometry_object.meshPath.lower().endswith(".stl") and hasattr(mesh, "tri_indices")):
        return None
    faces = [[tri[i] for i in range(3)] for tri in map(mesh.tri_indices, range(mesh.num_tris))]
    if not faces:
        return None
    return mg.TriangularMeshGeometry(np.asarray(mesh.vertices()), np.asarray(faces))


def _display_geometry(robot: Any) -> tuple[pinocchio.GeometryModel, str]:
    """The robot's geometry to draw: the visual model unless its meshes are heavy."""
    visual, collision = robot.visual_model, robot.collision_model
    if visual is None and collision is None:
        raise InputError(f"world.robot ({robot.name}) has no visual or collision geometry")
    if visual is None:
        return collision, "collision"
    size = _mesh_bytes(visual)
    if size > MESH_BUDGET_BYTES and collision is not None and _mesh_bytes(collision) < size:
        logger.info(
            "%s: visual meshes are %.1f MB; drawing the collision meshes (%.1f MB) instead",
            robot.name, size / 1e6, _mesh_bytes(collision) / 1e6,
        )
        return collision, "collision"
    return visual, "visual"


# --------------------------------------------------------------------------- the viewer


@dataclass(frozen=True)
class _Layout:
    """The scene's fixed dimensions and robot nodes, chosen once from a reference pose."""

    depth: float                  # metres from the camera centre to the drawn image plane
    point_radius: float           # metres, the 3-D target points
    robot_paths: tuple[str, ...]  # node of each geometry object, relative to the root


@dataclass
class _Track:
    poses: list[Array] = field(default_factory=list)
    visible: list[bool] = field(default_factory=list)


class Viewer:
    """A meshcat view of a simulated world: live (:meth:`show`) or recorded (:meth:`record`).

    Constructing a viewer starts nothing; the scene is built in memory on first use. Call
    :meth:`open` to start (or connect to) a meshcat server and watch in a browser; without it,
    :meth:`static_html` still packs what was drawn into a self-contained page.

    Parameters
    ----------
    world : World
        The simulated world (robot, camera, scene) to draw.
    zmq_url : str, optional
        A running meshcat server to draw into (e.g. ``"tcp://127.0.0.1:6000"`` from
        ``meshcat-server``), which outlives this process. Default: :meth:`open` starts one on
        127.0.0.1 in this process.
    fov_margin_px : float
        Width of the FOV margin band drawn inside the image border (zeta_fov, pixels).

    Examples
    --------
    >>> from uvsopt.scenario import load_scenario
    >>> from uvsopt.sim.setup import build_world
    >>> world, q0 = build_world(load_scenario("broyden_wam4"))
    >>> viewer = Viewer(world)
    >>> viewer.show(q0, s=world.true_features(q0))
    >>> "MeshCat.Viewer" in viewer.static_html()
    True
    """

    def __init__(
        self, world: World, *, zmq_url: str | None = None, fov_margin_px: float = 10.0
    ) -> None:
        if not isinstance(world, World):
            raise InputTypeError(
                f"world must be a uvsopt.sim.world.World, got {type(world).__name__}"
            )
        if zmq_url is not None and not isinstance(zmq_url, str):
            raise InputTypeError(
                f"zmq_url must be a str like 'tcp://127.0.0.1:6000' or None, got "
                f"{type(zmq_url).__name__}"
            )
        check_positive(fov_margin_px, "fov_margin_px", allow_zero=True)
        self.world = world
        self.zmq_url = zmq_url
        self.fov_margin_px = float(fov_margin_px)
        self._window = SceneWindow()
        self._server: LocalServer | None = None
        self._url: str | None = None
        self._layout: _Layout | None = None
        self._meta: dict[str, Any] = {}
        self._visible: dict[str, bool] = {}
        self._vis: Any = None
        self._geometry: pinocchio.GeometryModel | None = None
        self._robot_model_data: tuple[Any, Any] = (None, None)
        self._view: dict[str, list[float]] = {}
        self._scale: list[Array] = []

    # ------------------------------------------------------------------ server

    @property
    def url(self) -> str | None:
        """The web URL of the live viewer, or None before :meth:`open`."""
        return self._url

    def open(self) -> str:
        """Start a meshcat server on 127.0.0.1 (or connect to ``zmq_url``); return its web URL.

        What was drawn before is sent to the server, so a browser that connects sees it.
        """
        if self._window.connected:
            assert self._url is not None
            return self._url
        zmq_url = self.zmq_url
        if zmq_url is None:
            self._server = LocalServer()
            self._server.start()
            zmq_url = self._server.zmq_url
            assert zmq_url is not None
        try:
            self._url = self._window.connect(zmq_url)
        except UvsoptError:
            self.close()
            raise
        logger.info("meshcat viewer at %s", self._url)
        return self._url

    def close(self) -> None:
        """Disconnect and stop the server this viewer started; the scene stays in memory."""
        self._window.disconnect()
        if self._server is not None:
            self._server.stop()
            self._server = None
        self._url = None

    def __enter__(self) -> Viewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ drawing

    def show(
        self,
        q: Any,
        *,
        s: Any = None,
        s_goal: Any = None,
        s_obstacles: Sequence[Any] = (),
        replaced: Any = None,
    ) -> None:
        """Draw the world at one instant: robot, camera and the camera image.

        Parameters
        ----------
        q : array_like, shape (N,)
            Joint angles (rad).
        s : array_like, shape (M,), optional
            Measured target features (px), NaN for untracked points. Not drawn when None.
        s_goal : array_like, shape (M,), optional
            The goal image (px). Not drawn when None.
        s_obstacles : sequence of array_like, each shape (2 V_k,)
            Measured features of each obstacle's tracked vertices (px); empty: not drawn.
        replaced : array_like, shape (M,), optional
            Features that outlier replacement put in place of measured points (px), NaN for
            points that were not replaced, e.g.
            ``np.where(np.repeat(est.outlier_points, 2), est.s, np.nan)``.
        """
        q = as_array(q, "q", (self.world.n_joints,))
        M = self.world.n_features
        s = None if s is None else as_array(s, "s", (M,), allow_nan=True)
        s_goal = None if s_goal is None else as_array(s_goal, "s_goal", (M,), allow_nan=True)
        replaced = None if replaced is None else as_array(
            replaced, "replaced", (M,), allow_nan=True
        )
        obstacle_s = self._check_obstacle_features(s_obstacles)
        T_cam = self.world.camera_pose(q)
        self._ensure_scene(q, T_cam)
        state = self._state(q, T_cam, self.world.true_features(q), s, s_goal, replaced, obstacle_s)
        for path, (T, visible) in state.items():
            node = self._vis[f"{_ROOT}/{path}"]
            # Move before showing, so that a mark never flashes where it last was.
            if visible:
                node.set_transform(T)
            if self._visible.get(path) != visible:
                node.set_property("visible", visible)
                self._visible[path] = visible

    def record(
        self,
        log: Sequence[Any],
        *,
        s_goal: Any,
        q_goal: Any = None,
        paths: Mapping[str, Any] | None = None,
        trees: Mapping[str, Any] | None = None,
        replaced: Any = None,
        images: Mapping[int, Any] | None = None,
        fps: float = 30.0,
        max_frames: int = 300,
    ) -> None:
        """Record a run as a meshcat animation (one frame per step, at most ``max_frames``).

        Parameters
        ----------
        log : sequence of StepRecord
            The simulated system's step log (``SimulatedSystem.log``): each record's ``q``
            (N,), ``s`` (M,), ``s_true`` (M,) and ``camera_pose`` (4, 4) are drawn.
        s_goal : array_like, shape (M,)
            The goal image (px).
        q_goal : array_like, shape (N,), optional
            The goal configuration: its camera is drawn in the goal colour.
        paths : mapping of str to array_like (T, 3), optional
            End-effector or camera paths in the world (m), e.g. ``{"planned path": P}``.
        trees : mapping of str to array_like (E, 2, 3), optional
            Trees as segments in the world (m), e.g. ``{"start tree": edges}``.
        replaced : array_like, shape (T, M), optional
            Per step, the replaced outlier features (px), NaN where nothing was replaced.
        images : mapping of int to ndarray (h, w, 3) or (h, w) uint8, optional
            Camera frames (BGR or grey, any size) by step index: each is drawn on the image
            plane from its step until the next frame's step (a run through pixels passes its
            rendered frames; :func:`~uvsopt.viz.replay.record_scene` does so by itself).
        fps : float
            Frames per second of the animation.
        max_frames : int
            Steps beyond this are subsampled evenly (first and last kept).
        """
        if isinstance(log, (str, bytes)) or not isinstance(log, Sequence) or len(log) == 0:
            raise InputTypeError(
                f"log must be a non-empty sequence of step records (SimulatedSystem.log), got "
                f"{type(log).__name__}: {log!r:.60}"
            )
        missing = [a for a in ("q", "s", "s_true", "camera_pose") if not hasattr(log[0], a)]
        if missing:
            raise InputTypeError(
                f"log items must have q, s, s_true and camera_pose (StepRecord); "
                f"{type(log[0]).__name__} lacks {missing}"
            )
        n, M = self.world.n_joints, self.world.n_features
        self.record_arrays(
            q=as_array([r.q for r in log], "log[].q", (None, n)),
            s=as_array([r.s for r in log], "log[].s", (None, M), allow_nan=True),
            s_true=as_array([r.s_true for r in log], "log[].s_true", (None, M), allow_nan=True),
            camera_pose=as_array([r.camera_pose for r in log], "log[].camera_pose", (None, 4, 4)),
            s_goal=s_goal, q_goal=q_goal, paths=paths, trees=trees, replaced=replaced,
            images=images, fps=fps, max_frames=max_frames,
        )

    def static_html(self) -> str:
        """A self-contained HTML page of the scene and its animation (needs no server)."""
        if self._layout is None:
            q = self.world.robot.neutral()
            self._ensure_scene(q, self.world.camera_pose(q))
        commands = [base64.b64encode(packed).decode("ascii")
                    for _, _, packed in self._window.commands()]
        viewer_js = (Path(zmqserver.VIEWER_ROOT) / "main.min.js").read_text(encoding="utf-8")
        meta = dict(self._meta, n_commands=len(commands))
        return _PAGE.format(
            title=f"uvsopt: {self.world.robot.name}",
            viewer_js=viewer_js,
            commands=_script_json(commands),
            meta=_script_json(meta),
            legend="".join(
                f'<div><span style="background:#{_COLOUR[key]:06x}"></span>{label}</div>'
                for label, key in _LEGEND
            ),
        )

    def save_html(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`static_html` to ``path`` (folders created); return the path."""
        if not isinstance(path, (str, os.PathLike)):
            raise InputTypeError(f"path must be a str or path-like, got {type(path).__name__}")
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(self.static_html(), encoding="utf-8")
        return out

    # ------------------------------------------------------------------ internals

    def _check_obstacle_features(self, s_obstacles: Sequence[Any]) -> tuple[Array, ...] | None:
        sizes = self.world.obstacle_sizes
        if isinstance(s_obstacles, (str, bytes)) or not isinstance(s_obstacles, Sequence):
            raise InputTypeError(
                f"s_obstacles must be a sequence of arrays, got {type(s_obstacles).__name__}"
            )
        if len(s_obstacles) == 0:
            return None
        if len(s_obstacles) != len(sizes):
            raise InputError(
                f"s_obstacles must hold one array per obstacle ({len(sizes)}), got "
                f"{len(s_obstacles)}"
            )
        return tuple(
            as_array(so, f"s_obstacles[{k}]", (2 * v,), allow_nan=True)
            for k, (so, v) in enumerate(zip(s_obstacles, sizes, strict=True))
        )

    def record_arrays(
        self, *, q: Array, s: Array, s_true: Array, camera_pose: Array, s_goal: Any,
        q_goal: Any, paths: Mapping[str, Any] | None, trees: Mapping[str, Any] | None,
        replaced: Any, fps: float, max_frames: int, images: Mapping[int, Any] | None = None,
    ) -> None:
        """:meth:`record` from recorded arrays (q (T, N), s and s_true (T, M), camera_pose
        (T, 4, 4)) instead of a run's log: what a replay of a saved run draws."""
        n_steps, M = len(q), self.world.n_features
        if not (len(s) == len(s_true) == len(camera_pose) == n_steps):
            raise InputError(
                f"the log's q, s, s_true and camera_pose must have one row per step; got "
                f"{len(q)}, {len(s)}, {len(s_true)}, {len(camera_pose)}"
            )
        s_goal = as_array(s_goal, "s_goal", (M,), allow_nan=True)
        if q_goal is not None:
            q_goal = as_array(q_goal, "q_goal", (self.world.n_joints,))
        if replaced is not None:
            replaced = as_array(replaced, "replaced", (n_steps, M), allow_nan=True)
        paths = _check_named(paths, "paths", (None, 3), min_rows=2)
        trees = _check_named(trees, "trees", (None, 2, 3), min_rows=0)
        check_positive(fps, "fps")
        check_positive(max_frames, "max_frames", integer=True)
        frame_images = _check_images(images, n_steps)

        self._ensure_scene(q[0], camera_pose[0])
        frames = _frame_indices(n_steps, int(max_frames))
        tracks: dict[str, _Track] = {}
        for i in frames:
            state = self._state(
                q[i], camera_pose[i], s_true[i], s[i], s_goal,
                None if replaced is None else replaced[i], None,
            )
            for path, (T, visible) in state.items():
                track = tracks.setdefault(path, _Track())
                track.poses.append(T)
                track.visible.append(visible)
        tracks.update(self._draw_images(frame_images, frames))
        self._draw_static_extras(camera_pose[frames, :3, 3], q_goal, paths, trees)
        self._vis.set_animation(self._animation(tracks, float(fps)), play=True, repetitions=1)
        self._meta.update(
            n_steps=int(n_steps), n_frames=len(frames), fps=float(fps),
            frame_steps=frames.tolist(), paths=sorted(paths), trees=sorted(trees),
            image_steps=sorted(frame_images),
        )

    def _draw_images(
        self, images: Mapping[int, NDArray[np.uint8]], frames: NDArray[np.int64]
    ) -> dict[str, _Track]:
        """Textured planes of the camera frames; each shown from its step to the next one's."""
        self._node("camera/image/frame").delete()
        if not images:
            return {}
        cam = self.world.camera
        # The plane spans the image on the drawn image plane, just in front of the backdrop;
        # turning it half a turn about x puts the texture's top row at image v = 0.
        corner0, corner1 = self._plane(np.array([[0.0, 0.0], [cam.width, cam.height]]),
                                       offset=0.003)
        width, height = corner1[:2] - corner0[:2]
        pose = np.diag([1.0, -1.0, -1.0, 1.0])
        pose[:3, 3] = 0.5 * (corner0 + corner1)
        steps = sorted(images)
        ends = steps[1:] + [np.iinfo(np.int64).max]
        out: dict[str, _Track] = {}
        for k, (step, end) in enumerate(zip(steps, ends, strict=True)):
            ok, jpeg = cv2.imencode(".jpg", images[step],
                                    [int(cv2.IMWRITE_JPEG_QUALITY), FRAME_JPEG_QUALITY])
            if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
                raise UvsoptError(f"images[{step}]: OpenCV could not encode it as JPEG")
            path = f"camera/image/frame/f{k}"
            self._node(path).set_object(
                _PlaneGeometry(width, height),
                mg.MeshBasicMaterial(map=mg.ImageTexture(image=_JpegImage(jpeg.tobytes()))),
            )
            out[path] = _Track(poses=[pose] * len(frames),
                                visible=[bool(step <= i < end) for i in frames])
        return out

    def _animation(self, tracks: Mapping[str, _Track], fps: float) -> mcanim.Animation:
        anim = mcanim.Animation(default_framerate=fps)
        for path, track in tracks.items():
            node = self._vis[f"{_ROOT}/{path}"]
            visible = track.visible
            # A hidden mark holds the pose it is shown at next (after its last showing: the
            # last), so that interpolation never sweeps it through the junk pose of a lost point.
            poses = list(track.poses)
            shown = [k for k, v in enumerate(visible) if v]
            if shown:
                nxt = shown[-1]
                for k in reversed(range(len(poses))):
                    nxt = k if visible[k] else nxt
                    poses[k] = track.poses[nxt]
            node.set_transform(poses[0])
            node.set_property("visible", bool(visible[0]))
            self._visible[path] = bool(visible[0])
            frames = list(range(len(poses)))
            clip_tracks: dict[str, mcanim.AnimationTrack] = {}
            P = np.array(poses)
            if not np.allclose(P, P[0], atol=1e-7):
                scale = np.linalg.norm(P[:, :3, :3], axis=1)
                quats = [_quaternion_xyzw(T[:3, :3] / sc) for T, sc in zip(P, scale, strict=True)]
                for k in range(1, len(quats)):
                    if np.dot(quats[k], quats[k - 1]) < 0:
                        quats[k] = -quats[k]
                clip_tracks["position"] = mcanim.AnimationTrack(
                    "position", "vector3", frames, [p.tolist() for p in P[:, :3, 3]]
                )
                clip_tracks["quaternion"] = mcanim.AnimationTrack(
                    "quaternion", "quaternion", frames, [qt.tolist() for qt in quats]
                )
                if not np.allclose(scale, scale[0], atol=1e-9):
                    clip_tracks["scale"] = mcanim.AnimationTrack(
                        "scale", "vector3", frames, [sc.tolist() for sc in scale]
                    )
            if any(v != visible[0] for v in visible):
                clip_tracks["visible"] = mcanim.AnimationTrack(
                    "visible", "boolean", frames, [bool(v) for v in visible]
                )
            if clip_tracks:
                anim.clips[node.path] = mcanim.AnimationClip(tracks=clip_tracks, fps=fps)
        return anim

    def _ensure_scene(self, q_ref: Array, reference_pose: Array) -> None:
        """Build the static scene once, sized from a reference configuration and camera pose."""
        if self._layout is not None:
            return
        world, cam = self.world, self.world.camera
        self._vis = meshcat.Visualizer(window=self._window)
        geometry, source = _display_geometry(world.robot)
        robot_viz = MeshcatVisualizer(world.robot.model, None, geometry)
        robot_viz.initViewer(viewer=self._vis[_ROOT])
        robot_viz.loadViewerModel(rootNodeName="robot")
        self._geometry = geometry
        self._robot_model_data = (world.robot.model.createData(), geometry.createData())
        robot_paths = tuple(
            robot_viz.getViewerNodeName(g, pinocchio.GeometryType.VISUAL)
            for g in geometry.geometryObjects
        )
        baked = []
        for g, path in zip(geometry.geometryObjects, robot_paths, strict=True):
            mesh = _stl_triangles(g)
            if mesh is not None:
                self._vis[f"{_ROOT}/{path}"].set_object(
                    mesh, mg.MeshLambertMaterial(color=_rgb(g.meshColor))
                )
            baked.append(mesh is not None)
        self._scale = [np.ones(3) if b else np.asarray(g.meshScale, dtype=np.float64)
                       for g, b in zip(geometry.geometryObjects, baked, strict=True)]

        target = world.scene.target
        R, C = reference_pose[:3, :3], reference_pose[:3, 3]
        z = ((target - C) @ R)[:, 2]
        z = z[np.isfinite(z) & (z > 0)]
        depth = float(np.clip(0.45 * np.median(z), 0.03, 0.3)) if len(z) else 0.1
        extent = float(np.max(np.ptp(target, axis=0))) if len(target) > 1 else 0.1
        self._layout = _Layout(
            depth=depth, point_radius=float(np.clip(0.06 * extent, 0.003, 0.02)),
            robot_paths=robot_paths,
        )
        self._draw_world()
        self._draw_camera("camera", _COLOUR["frustum"], image=True)
        self._draw_marks()
        self._aim_view(q_ref, reference_pose)
        self._meta = {
            "view": self._view,
            "robot": world.robot.name,
            "geometry": source,
            "image_depth_m": depth,
            "image_size": [cam.width, cam.height],
            "n_points": world.scene.n_points,
            "n_obstacles": len(world.scene.obstacles),
        }

    def _node(self, path: str) -> Any:
        return self._vis[f"{_ROOT}/{path}"]

    def _draw_world(self) -> None:
        scene, r = self.world.scene, self._layout.point_radius  # type: ignore[union-attr]
        for i, p in enumerate(scene.target):
            node = self._node(f"world/target/p{i}")
            node.set_object(mg.Sphere(r), mg.MeshLambertMaterial(color=_COLOUR["target"]))
            node.set_transform(_translation(p))
        if scene.n_points >= 2:
            self._node("world/target/outline").set_object(mg.LineLoop(
                mg.PointsGeometry(_points(scene.target)),
                mg.LineBasicMaterial(color=_COLOUR["target"]),
            ))
        for k, obs in enumerate(scene.obstacles):
            P = obs.polygon
            base = f"world/obstacles/o{k}"
            if len(P) >= 3:
                faces = np.array([[0, i, i + 1] for i in range(1, len(P) - 1)])
                self._node(f"{base}/face").set_object(
                    mg.TriangularMeshGeometry(P, faces),
                    mg.MeshLambertMaterial(color=_COLOUR["obstacle"], opacity=0.55),
                )
                self._node(f"{base}/edges").set_object(mg.LineLoop(
                    mg.PointsGeometry(_points(P)), mg.LineBasicMaterial(color=_COLOUR["obstacle"])
                ))
            else:
                node = self._node(f"{base}/edges")
                node.set_object(mg.Box([1.0, r, r]),
                                mg.MeshLambertMaterial(color=_COLOUR["obstacle"]))
                node.set_transform(_segment_pose(P[0], P[1]))

    def _plane(self, px: Array, offset: float = 0.0) -> Array:
        """Camera-frame points (n, 3) on the drawn image plane of pixels (n, 2)."""
        cam, d = self.world.camera, self._layout.depth * (1.0 + offset)  # type: ignore[union-attr]
        px = np.atleast_2d(px)
        return np.column_stack(
            [(px[:, 0] - cam.cx) / cam.fx * d, (px[:, 1] - cam.cy) / cam.fy * d,
             np.full(len(px), d)]
        )

    def _px_to_m(self, px: float) -> float:
        return px * self._layout.depth / self.world.camera.fx  # type: ignore[union-attr]

    def _draw_camera(self, name: str, colour: int, *, image: bool) -> None:
        cam = self.world.camera
        W, H = cam.width, cam.height
        corners_px = np.array([[0.0, 0.0], [W, 0.0], [W, H], [0.0, H]])
        corners = self._plane(corners_px)
        scale = 0.5 * self._layout.depth  # type: ignore[union-attr]
        self._node(f"{name}/axes").set_object(mg.triad(scale))
        rays = np.concatenate([[np.zeros(3), c] for c in corners])
        self._node(f"{name}/frustum").set_object(mg.LineSegments(
            mg.PointsGeometry(_points(rays)), mg.LineBasicMaterial(color=colour)
        ))
        self._node(f"{name}/image/border").set_object(mg.LineLoop(
            mg.PointsGeometry(_points(corners)), mg.LineBasicMaterial(color=colour)
        ))
        if not image:
            return
        back = self._plane(corners_px, offset=0.004)
        self._node(f"{name}/image/backdrop").set_object(
            mg.TriangularMeshGeometry(back, [[0, 1, 2], [0, 2, 3]]),
            mg.MeshBasicMaterial(color=_COLOUR["backdrop"], opacity=0.6),
        )
        m = min(self.fov_margin_px, 0.5 * min(W, H))
        if m > 0:
            inner_px = np.array([[m, m], [W - m, m], [W - m, H - m], [m, H - m]])
            ring = np.vstack([self._plane(corners_px, 0.002), self._plane(inner_px, 0.002)])
            faces = [f for i in range(4) for f in ([i, (i + 1) % 4, 4 + (i + 1) % 4],
                                                   [i, 4 + (i + 1) % 4, 4 + i])]
            self._node(f"{name}/image/fov_band").set_object(
                mg.TriangularMeshGeometry(ring, faces),
                mg.MeshBasicMaterial(color=_COLOUR["band"], opacity=0.45),
            )

    def _mark_groups(self) -> dict[str, tuple[int, float, float]]:
        """Image-plane mark groups: path -> (colour, radius in px, opacity)."""
        m = self.world.scene.n_points
        groups: dict[str, tuple[int, float, float]] = {}
        for kind, colour, opacity in (
            ("goal", _COLOUR["goal"], 0.5), ("true", _COLOUR["true"], 1.0),
            ("measured", _COLOUR["target"], 1.0), ("replaced", _COLOUR["replaced"], 1.0),
        ):
            for i in range(m):
                groups[f"camera/image/{kind}/p{i}"] = (colour, _MARK_RADIUS_PX[kind], opacity)
        for k, v in enumerate(self.world.obstacle_sizes):
            for j in range(v):
                groups[f"camera/image/obstacle_features/o{k}/p{j}"] = (
                    _COLOUR["obstacle"], _MARK_RADIUS_PX["obstacle"], 1.0
                )
        return groups

    def _draw_marks(self) -> None:
        for path, (colour, radius_px, opacity) in self._mark_groups().items():
            node = self._node(path)
            node.set_object(mg.Sphere(self._px_to_m(radius_px)),
                            mg.MeshBasicMaterial(color=colour, opacity=opacity))
            node.set_property("visible", False)
            self._visible[path] = False
        w = self._px_to_m(_EDGE_WIDTH_PX)
        for k, obs in enumerate(self.world.scene.obstacles):
            for j in range(len(obs.polygon) if len(obs.polygon) >= 3 else 1):
                node = self._node(f"camera/image/obstacle/o{k}/e{j}")
                node.set_object(mg.Box([1.0, w, w]),
                                mg.MeshBasicMaterial(color=_COLOUR["obstacle"]))
                node.set_property("visible", False)
                self._visible[f"camera/image/obstacle/o{k}/e{j}"] = False

    def _aim_view(self, q_ref: Array, reference_pose: Array) -> None:
        """Point meshcat's orbit camera at the camera and its target, from beside and above.

        The arm, the frustum with its image plane and the target are in view, the image plane
        at an angle that still reads.
        """
        robot = self.world.robot
        frames = np.array([robot.frame_pose(q_ref, f)[:3, 3] for f in robot.frame_names()])
        P = np.vstack([self.world.scene.target, reference_pose[None, :3, 3], frames,
                       *(o.polygon for o in self.world.scene.obstacles)])
        lo, hi = P.min(axis=0), P.max(axis=0)
        centre, radius = 0.5 * (lo + hi), max(0.5 * float(np.linalg.norm(hi - lo)), 0.3)
        axis = reference_pose[:3, 2]
        back = -np.array([axis[0], axis[1], 0.0])
        back = back / np.linalg.norm(back) if np.linalg.norm(back) > 1e-6 else np.array([1.0, 0, 0])
        side = np.cross([0.0, 0.0, 1.0], back)
        direction = 0.25 * back + side + np.array([0.0, 0.0, 0.8])
        offset = direction / np.linalg.norm(direction) * 1.8 * radius
        # Lean towards the camera and what it looks at: that is where a servo is debugged.
        focus = 0.5 * (reference_pose[:3, 3] + self.world.scene.target.mean(axis=0))
        centre = 0.3 * centre + 0.7 * focus
        eye = centre + offset
        # three.js coordinates of meshcat's scene, which is y-up: world (x, y, z) is (x, z, -y).
        self._view = {
            "target": [float(centre[0]), float(centre[2]), float(-centre[1])],
            "position": [float(eye[0]), float(eye[2]), float(-eye[1])],
        }
        # meshcat's orbit controls always look at the origin (the robot base) in the live
        # viewer; the static page turns them to the target (see _PAGE).
        self._vis["/Cameras/default/rotated/<object>"].set_property(
            "position", self._view["position"]
        )

    def _state(
        self, q: Array, T_cam: Array, s_true: Array, s: Array | None, s_goal: Array | None,
        replaced: Array | None, s_obstacles: tuple[Array, ...] | None,
    ) -> dict[str, tuple[Array, bool]]:
        """Pose (4, 4) and visibility of every moving node at one instant."""
        layout, world = self._layout, self.world
        assert layout is not None and self._geometry is not None
        state: dict[str, tuple[Array, bool]] = {}
        model = world.robot.model
        data, gdata = self._robot_model_data
        pinocchio.forwardKinematics(model, data, q)
        pinocchio.updateGeometryPlacements(model, data, self._geometry, gdata)
        for i, (scale, path) in enumerate(zip(self._scale, layout.robot_paths, strict=True)):
            T = np.array(gdata.oMg[i].homogeneous)
            T[:3, :3] = T[:3, :3] @ np.diag(scale)
            state[path] = (T, True)
        state["camera"] = (np.asarray(T_cam, dtype=np.float64), True)

        m = world.scene.n_points
        for kind, feats in (("goal", s_goal), ("true", s_true), ("measured", s),
                            ("replaced", replaced)):
            px = np.full((m, 2), np.nan) if feats is None else feats.reshape(-1, 2)
            self._mark_state(state, f"camera/image/{kind}", px)
        for k, v in enumerate(world.obstacle_sizes):
            px = np.full((v, 2), np.nan) if s_obstacles is None else s_obstacles[k].reshape(-1, 2)
            self._mark_state(state, f"camera/image/obstacle_features/o{k}", px)

        cam = world.camera
        for k, obs in enumerate(world.scene.obstacles):
            px = cam.project_world(obs.polygon, T_cam)
            n_edges = len(px) if len(px) >= 3 else 1
            ok = self._drawable(px)
            edge_all = bool(np.all(ok))
            pts = self._plane(np.where(ok[:, None], px, 0.0), offset=-0.002)
            for j in range(n_edges):
                a, b = pts[j], pts[(j + 1) % len(pts)]
                state[f"camera/image/obstacle/o{k}/e{j}"] = (_segment_pose(a, b), edge_all)
        return state

    def _drawable(self, px: Array) -> NDArray[np.bool_]:
        cam = self.world.camera
        u, v = px[:, 0], px[:, 1]
        far_u, far_v = _FAR_OFF_IMAGE * cam.width, _FAR_OFF_IMAGE * cam.height
        with np.errstate(invalid="ignore"):
            return (np.isfinite(u) & np.isfinite(v) & (u > -far_u) & (u < cam.width + far_u)
                    & (v > -far_v) & (v < cam.height + far_v))

    def _mark_state(self, state: dict[str, tuple[Array, bool]], base: str, px: Array) -> None:
        ok = self._drawable(px)
        pts = self._plane(np.where(ok[:, None], px, 0.0))
        for i in range(len(px)):
            state[f"{base}/p{i}"] = (_translation(pts[i]), bool(ok[i]))

    def _draw_static_extras(
        self, trail: Array, q_goal: Array | None, paths: Mapping[str, Array],
        trees: Mapping[str, Array],
    ) -> None:
        for group in ("trail", "goal_camera", "plan"):
            self._node(group).delete()
        if len(trail) >= 2:
            self._node("trail").set_object(mg.Line(
                mg.PointsGeometry(_points(trail)), mg.LineBasicMaterial(color=_COLOUR["frustum"])
            ))
        if q_goal is not None:
            self._draw_camera("goal_camera", _COLOUR["goal"], image=False)
            self._node("goal_camera").set_transform(self.world.camera_pose(q_goal))
        for i, (name, P) in enumerate(paths.items()):
            self._node(f"plan/paths/{_safe_name(name)}").set_object(mg.Line(
                mg.PointsGeometry(_points(P)),
                mg.LineBasicMaterial(color=_PATH_COLOURS[i % len(_PATH_COLOURS)]),
            ))
        for i, (name, E) in enumerate(trees.items()):
            if len(E) == 0:
                continue
            self._node(f"plan/trees/{_safe_name(name)}").set_object(mg.LineSegments(
                mg.PointsGeometry(_points(E.reshape(-1, 3))),
                mg.LineBasicMaterial(color=_TREE_COLOURS[i % len(_TREE_COLOURS)]),
            ))


def _check_named(
    items: Mapping[str, Any] | None, name: str, shape: tuple[int | None, ...], min_rows: int
) -> dict[str, Array]:
    if items is None:
        return {}
    if not isinstance(items, Mapping):
        raise InputTypeError(
            f"{name} must be a mapping of name to array, got {type(items).__name__}"
        )
    out: dict[str, Array] = {}
    for key, value in items.items():
        if not isinstance(key, str):
            raise InputTypeError(f"{name} keys must be str, got {key!r}")
        if min_rows == 0 and np.size(value) == 0:
            value = np.zeros((0, *shape[1:]))
        arr = as_array(value, f"{name}[{key!r}]", shape)
        if len(arr) < min_rows:
            raise InputError(f"{name}[{key!r}] needs at least {min_rows} rows, got {len(arr)}")
        out[key] = arr
    return out


def _check_images(images: Mapping[int, Any] | None, n_steps: int) -> dict[int, NDArray[np.uint8]]:
    if images is None:
        return {}
    if not isinstance(images, Mapping):
        raise InputTypeError(
            f"images must be a mapping of step index to uint8 image, got {type(images).__name__}"
        )
    out: dict[int, NDArray[np.uint8]] = {}
    for step, image in images.items():
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)):
            raise InputTypeError(f"images keys must be step indices (int), got {step!r}")
        if not 0 <= int(step) < n_steps:
            raise InputError(
                f"images keys must be step indices in [0, {n_steps - 1}], got {int(step)}"
            )
        arr = np.asarray(image)
        if arr.dtype != np.uint8 or not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)):
            raise InputTypeError(
                f"images[{int(step)}] must be a uint8 array (h, w, 3) or (h, w), got "
                f"{arr.dtype} {arr.shape}"
            )
        out[int(step)] = arr
    return out


def _script_json(value: Any) -> str:
    # "</" would end the <script> element that holds the JSON.
    return json.dumps(value, separators=(",", ":")).replace("</", "<\\/")


_PAGE = """<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#uvsopt-legend {{ position: absolute; left: 8px; bottom: 8px; padding: 6px 8px;
  font: 12px sans-serif; color: #fff; background: rgba(0, 0, 0, 0.55); border-radius: 4px; }}
#uvsopt-legend span {{ display: inline-block; width: 10px; height: 10px; margin-right: 6px; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="uvsopt-legend"><b>{title}</b>{legend}</div>
<script>
{viewer_js}
</script>
<script id="uvsopt-commands" type="application/json">{commands}</script>
<script id="uvsopt-meta" type="application/json">{meta}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
(function () {{
  var commands = JSON.parse(document.getElementById("uvsopt-commands").textContent);
  for (var k = 0; k < commands.length; k++) {{
    var text = atob(commands[k]);
    var bytes = new Uint8Array(text.length);
    for (var i = 0; i < text.length; i++) bytes[i] = text.charCodeAt(i);
    viewer.handle_command_bytearray(bytes);
  }}
  var meta = JSON.parse(document.getElementById("uvsopt-meta").textContent);
  if (meta.view) {{
    viewer.controls.target.fromArray(meta.view.target);
    viewer.camera.position.fromArray(meta.view.position);
    viewer.controls.update();
    viewer.set_dirty();
  }}
  window.uvsopt = {{ready: true, meta: meta}};
}})();
</script>
</body>
</html>
"""


# --------------------------------------------------------------------------- one-call helpers


def __getattr__(name: str) -> Any:
    # Deprecated aliases: record_scene and replay live in uvsopt.viz.replay, which imports this
    # module (a module-level import here would be a cycle).
    if name in ("record_scene", "replay"):
        warnings.warn(f"uvsopt.viz.meshcat.{name} moved to uvsopt.viz.replay.{name}",
                      DeprecationWarning, stacklevel=2)
        from uvsopt.viz import replay as module

        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
