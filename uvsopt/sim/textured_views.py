"""Textured views of the target planes for the ORB experiments (simulator side): the scene's
quads, where rays hit them, which points a camera sees, the rendered view, and a world whose
readings are rendered frames run through a decision-side tracker.

Two renderers draw the quads with the scenario's intrinsics: :class:`TexturedQuadsRenderer`
renders them in 3-D with MuJoCo offscreen (the exact intrinsics through ``sensorsize`` /
``focalpixel`` / ``principalpixel``, as :mod:`uvsopt.sim.renderer`), and falls back to
:func:`render_view`, plane homographies painted far to near with OpenCV, where no GL context
can be had (``backend`` says which one runs).
"""

from __future__ import annotations

import logging
import os
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, as_rng, check_choice
from uvsopt.errors import InputError, ScenarioError, UvsoptError
from uvsopt.sim.camera import CameraMount, PinholeCamera
from uvsopt.sim.render import RenderStyle, render_textured
from uvsopt.sim.robot import Robot
from uvsopt.sim.scene import Scene, points_in_polygon
from uvsopt.sim.world import Reading, World

Array = NDArray[np.float64]

logger = logging.getLogger(__name__)

__all__ = [
    "TexturedQuadsRenderer",
    "TrackedViewsWorld",
    "front_hits",
    "render_view_camera",
    "render_view",
    "scene_quads",
    "visible_point",
]


def scene_quads(world: World) -> list[Array]:
    """The target's points as textured quads (4 corners each: top-left, top-right,
    bottom-right, bottom-left of the texture)."""
    P = world.scene.target
    if len(P) % 4 or len(P) == 0:
        raise ScenarioError(
            f"with experiment.orb the target points are quad corners, four per textured "
            f"plane; got {len(P)} points"
        )
    return [P[i : i + 4] for i in range(0, len(P), 4)]


def front_hits(C: Array, rays: Array, quads: list[Array]) -> Array:
    """World points (n, 3) where rays (n, 3) from C first meet a quad (NaN: none)."""
    best = np.full(len(rays), np.inf)
    hits = np.full((len(rays), 3), np.nan)
    for Q in quads:
        n = np.cross(Q[1] - Q[0], Q[3] - Q[0])
        denom = rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((Q[0] - C) @ n) / denom
        X = C + t[:, None] * rays
        e1 = (Q[1] - Q[0]) / np.linalg.norm(Q[1] - Q[0])
        e2 = np.cross(n / np.linalg.norm(n), e1)
        poly = np.column_stack([(Q - Q[0]) @ e1, (Q - Q[0]) @ e2])
        pts = np.column_stack([(X - Q[0]) @ e1, (X - Q[0]) @ e2])
        ok = np.isfinite(t) & (t > 1e-9) & points_in_polygon(np.nan_to_num(pts), poly)
        nearer = ok & (t < best)
        best[nearer] = t[nearer]
        hits[nearer] = X[nearer]
    return hits


def visible_point(world: World, pose: Array, X: Array, quads: list[Array]) -> Array:
    """Pixels (n, 2) of world points X seen from ``pose``, NaN where hidden or outside."""
    C = pose[:3, 3]
    px = np.full((len(X), 2), np.nan)
    ok = np.isfinite(X).all(axis=1)
    front = front_hits(C, X[ok] - C, quads)
    proj = world.camera.project_world(X[ok], pose)
    with np.errstate(invalid="ignore"):
        seen = (np.linalg.norm(front - X[ok], axis=1) < 1e-6) & world.camera.in_image(proj)
    proj[~seen] = np.nan
    px[ok] = proj
    return px


def render_view(world: World, pose: Array, quads: list[Array], textures: list[Any]) -> Any:
    """The camera image of the textured quads, farther quads drawn first."""
    style = RenderStyle()
    size = world.camera.image_size
    depth = [float(np.mean(((Q - pose[:3, 3]) @ pose[:3, :3])[:, 2])) for Q in quads]
    image = None
    for i in np.argsort(depth)[::-1]:
        corners = world.camera.project_world(quads[i], pose)
        layer = render_textured(corners, size, texture=textures[i], style=style)
        if image is None:
            image = layer
            continue
        mask = np.zeros(image.shape[:2], np.uint8)
        cv2.fillConvexPoly(mask, np.round(corners).astype(np.int32), 1)
        image[mask > 0] = layer[mask > 0]
    return image


def _fmt(x: Any) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.ravel(x))


def _plane_xml(k: int, Q: Array) -> str:
    """A MuJoCo plane geom on quad k (4, 3), texture row 0 along the quad's first edge."""
    import mujoco

    ex, ey = Q[1] - Q[0], Q[3] - Q[0]
    hx, hy = 0.5 * np.linalg.norm(ex), 0.5 * np.linalg.norm(ey)
    ex, ey = ex / (2 * hx), ey / (2 * hy)
    R = np.stack([ex, -ey, np.cross(ex, -ey)], axis=1)  # a plane faces its local +z
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R).ravel())
    return (f'<geom name="quad{k}" type="plane" size="{hx:.9g} {hy:.9g} 0.001" '
            f'pos="{_fmt(Q.mean(axis=0))}" quat="{_fmt(quat)}" material="quad{k}" '
            f'contype="0" conaffinity="0"/>')


class TexturedQuadsRenderer:
    """The camera's image of textured quads: MuJoCo offscreen, or OpenCV homographies.

    Parameters
    ----------
    camera : PinholeCamera
        Intrinsics and image size, reproduced exactly.
    quads : list of ndarray (4, 3)
        World corners (texture top-left, top-right, bottom-right, bottom-left), each quad
        facing the camera with its corners clockwise as seen.
    textures : list of ndarray (h, w, 3) uint8
        One BGR texture per quad.
    backend : {"auto", "mujoco", "opencv"}
        "auto": MuJoCo when a GL context can be had, else OpenCV (logged).

    Attributes
    ----------
    backend : str
        The renderer that runs.
    """

    def __init__(self, camera: PinholeCamera, quads: list[Array], textures: list[Any],
                 backend: str = "auto") -> None:
        check_choice(backend, "backend", ("auto", "mujoco", "opencv"))
        if len(quads) != len(textures) or not quads:
            raise InputError(f"quads and textures must be non-empty and as many, got "
                             f"{len(quads)} and {len(textures)}")
        self.camera = camera
        self.quads = [as_array(Q, f"quads[{k}]", (4, 3)) for k, Q in enumerate(quads)]
        self.textures = textures
        self._renderer: Any = None
        self.backend = "opencv"
        if backend in ("auto", "mujoco"):
            try:
                self._mujoco_init()
                self.backend = "mujoco"
            except UvsoptError as e:
                if backend == "mujoco":
                    raise
                logger.warning("3-D renderer unavailable, textured views by OpenCV: %s", e)
        logger.info("textured views rendered by %s", self.backend)

    def _mujoco_init(self) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        try:
            import mujoco
        except ImportError as e:
            raise UvsoptError(f"MuJoCo is not installed ({e}); pip install mujoco") from e
        cam = self.camera
        W, H = cam.width, cam.height
        assets, geoms = [], []
        for k, (Q, tex) in enumerate(zip(self.quads, self.textures, strict=True)):
            th, tw = tex.shape[:2]
            assets.append(
                f'<texture name="quad{k}" type="2d" builtin="flat" width="{tw}" height="{th}" '
                f'rgb1="1 1 1"/><material name="quad{k}" texture="quad{k}" texrepeat="1 1" '
                f'texuniform="false" specular="0" shininess="0" reflectance="0"/>')
            geoms.append(_plane_xml(k, Q))
        xml = f"""<mujoco model="textured_views">
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{W}" offheight="{H}"/>
    <headlight ambient="0.7 0.7 0.7" diffuse="0.3 0.3 0.3" specular="0 0 0"/>
    <map znear="0.005" zfar="100"/>
  </visual>
  <asset>{"".join(assets)}</asset>
  <worldbody>
    {"".join(geoms)}
    <camera name="eye" mode="fixed" pos="0 0 0" sensorsize="{W} {H}"
            focalpixel="{cam.fx:.9g} {cam.fy:.9g}"
            principalpixel="{W / 2 - 0.5 - cam.cx:.9g} {H / 2 - 0.5 - cam.cy:.9g}"
            resolution="{W} {H}"/>
  </worldbody>
</mujoco>"""
        try:
            model = mujoco.MjModel.from_xml_string(xml)
            for k, tex in enumerate(self.textures):
                t = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, f"quad{k}")
                h, w = int(model.tex_height[t]), int(model.tex_width[t])
                nc = int(model.tex_nchannel[t])
                px = np.ascontiguousarray(np.asarray(tex, np.uint8)[:, :, 2::-1])
                if nc == 4:
                    px = np.concatenate([px, np.full((h, w, 1), 255, np.uint8)], axis=2)
                adr = int(model.tex_adr[t])
                model.tex_data[adr : adr + h * w * nc] = px.ravel()
            data = mujoco.MjData(model)
            mujoco.mj_forward(model, data)
            self._renderer = mujoco.Renderer(model, H, W)
        except Exception as e:  # MuJoCo raises FatalError or GL errors of several types
            raise UvsoptError(f"MuJoCo could not render offscreen with MUJOCO_GL="
                              f"{os.environ['MUJOCO_GL']!r}: {e}") from e
        self._data = data
        self._cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "eye")

    def render(self, world_from_camera: Array) -> NDArray[np.uint8]:
        """The BGR image (H, W, 3) seen from ``world_from_camera`` (4, 4)."""
        T = as_array(world_from_camera, "world_from_camera", (4, 4))
        if self._renderer is None:
            return np.asarray(render_view_camera(self.camera, T, self.quads, self.textures))
        self._data.cam_xpos[self._cam] = T[:3, 3]
        # OpenCV's camera (x right, y down, z forward) is GL's with y and z flipped
        self._data.cam_xmat[self._cam] = (T[:3, :3] * np.array([1.0, -1.0, -1.0])).ravel()
        self._renderer.update_scene(self._data, camera=self._cam)
        return np.ascontiguousarray(self._renderer.render()[..., ::-1])

    def close(self) -> None:
        """Free the GL context."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class TrackedViewsWorld(World):
    """A world whose readings are rendered textured views run through a tracker.

    ``read(q)`` renders the frame at q and hands it to ``tracker.track`` (the decision side's
    front end, e.g. :class:`uvsopt.vision.orb_tracker.OrbTrifocalTracker`); nothing is
    projected or injected into s. The scene's target points are the judge's: the true surface
    points of the tracked features, for ``s_true``, the FOV margins and the transfer error.
    Each read appends the tracker's ``last`` statistics (when it has them) to ``track_log``.
    """

    def __init__(self, robot: Robot, camera: PinholeCamera, scene: Scene, *,
                 renderer: TexturedQuadsRenderer, tracker_front_end: Any,
                 mount: CameraMount | None = None, outlier_px: float = 3.0) -> None:
        super().__init__(robot, camera, scene, mount=mount)
        self.renderer = renderer
        self.front_end = tracker_front_end
        self.outlier_px = float(outlier_px)
        self.track_log: list[Any] = []
        self.n_reads = 0

    def read(self, q: Array, rng: np.random.Generator | int | None = None, *,
             outliers: bool = True) -> Reading:
        """Render the frame at ``q`` and track it (``rng``, ``outliers``: unused)."""
        as_rng(rng)
        gt = self.ground_truth(q)
        image = self.renderer.render(gt.camera_pose)
        s = np.asarray(self.front_end.track(image), float)
        if s.shape != gt.s_true.shape:
            raise InputError(f"the tracker must report {len(gt.s_true)} features, got "
                             f"{s.shape}")
        err = np.linalg.norm((s - gt.s_true).reshape(-1, 2), axis=1)
        with np.errstate(invalid="ignore"):
            outlier = err > self.outlier_px
        self.n_reads += 1
        self.track_log.append(getattr(self.front_end, "last", None))
        return Reading(s=s, s_obstacles=(), s_true=gt.s_true, outlier=outlier)


def render_view_camera(camera: PinholeCamera, pose: Array, quads: list[Array],
                       textures: list[Any]) -> Any:
    """:func:`render_view` for a camera alone (no world): the OpenCV textured view."""
    style = RenderStyle()
    size = camera.image_size
    depth = [float(np.mean(((Q - pose[:3, 3]) @ pose[:3, :3])[:, 2])) for Q in quads]
    image = np.zeros((size[1], size[0], 3), np.uint8)
    for i in np.argsort(depth)[::-1]:
        corners = camera.project_world(quads[i], pose)
        if not np.isfinite(corners).all():
            continue
        layer = render_textured(corners, size, texture=textures[i], style=style)
        mask = np.zeros(image.shape[:2], np.uint8)
        cv2.fillConvexPoly(mask, np.round(corners).astype(np.int32), 1)
        image[mask > 0] = layer[mask > 0]
    return image
