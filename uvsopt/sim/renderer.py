"""The eye-in-hand camera's image of the scene: a 3-D renderer (MuJoCo) and its OpenCV fallback.

:class:`PixelScene` is what the camera can see -- the target plate with one AprilTag per target
point, distractor tags, a textured background wall and the obstacles as solid geometry -- built
from a :class:`~uvsopt.sim.scene.Scene` by :func:`pixel_scene`. A renderer draws it from a camera
pose that Pinocchio computed; it never moves anything itself.

- :class:`MujocoRenderer` renders offscreen on the CPU (``MUJOCO_GL=egl`` with Mesa's llvmpipe,
  or ``osmesa``): lit 3-D geometry, mip-mapped textures, a metric depth image. The camera's
  intrinsics are exact through MuJoCo's ``sensorsize``/``focalpixel``/``principalpixel``: the
  principal point is an offset from the sensor centre, ``(W/2 - 0.5 - cx, H/2 - 0.5 - cy)`` in
  OpenCV's convention (pixel (row i, column j) centred at (u, v) = (j, i)); OpenCV's camera axes
  (x right, y down, z forward) are GL's with y and z flipped.
- :class:`OpenCVRenderer` paints the same scene by plane homographies
  (:func:`uvsopt.sim.render.draw_textured_quad`), unlit and without depth; it runs where no GL
  context can be had, and it is the exactness oracle of the 3-D renderer.

:func:`make_renderer` picks the first that works and says which one runs.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_choice, check_positive
from uvsopt.errors import InputError, UvsoptError
from uvsopt.sim.camera import PinholeCamera
from uvsopt.sim.markers import TAG_CELLS, TagPlacement, place_tags, plate_axes, tag_bitmap
from uvsopt.sim.render import RenderStyle, draw_obstacles, draw_textured_quad, make_texture

__all__ = [
    "Frame",
    "PixelScene",
    "pixel_scene",
    "Renderer",
    "MujocoRenderer",
    "OpenCVRenderer",
    "make_renderer",
    "RENDERERS",
]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]
Image = NDArray[np.uint8]

#: Renderer names a scenario may ask for; "auto" tries MuJoCo, then OpenCV.
RENDERERS = ("auto", "mujoco", "opencv")
# Texels per tag cell: a 64-texel tag, mip-mapped down when it is smaller on screen.
_CELL_TEXELS = 8
# The plate sits this far behind the tags (along the away normal), so the two never z-fight.
_PLATE_GAP = 5e-4
# Obstacles are prisms this thick (metres), centred on their polygon's plane.
_OBSTACLE_THICKNESS = 2e-3
# A two-vertex obstacle (a bar seen edge-on, a cable) is a capsule of this radius.
_BAR_RADIUS = 3e-3
# A tag on an obstacle sits this far in front of the obstacle's surface (no z-fighting).
_TAG_LIFT = 5e-4


@dataclass(frozen=True)
class Frame:
    """One rendered camera frame.

    Attributes
    ----------
    image : ndarray (H, W, 3) uint8
        BGR colour image.
    depth : ndarray (H, W) float32 or None
        Metric depth along the optical axis (z of the camera frame); None when not rendered.
    backend : str
        "mujoco" or "opencv".
    """

    image: Image
    depth: NDArray[np.float32] | None
    backend: str


@dataclass(frozen=True)
class PixelScene:
    """Everything the camera can see, in world coordinates.

    Attributes
    ----------
    tags : tuple of TagPlacement
        The target's tags (tag i on target point i), then any distractor tags.
    plate : ndarray (4, 3)
        Corners of the white plate behind the tags (top-left, top-right, bottom-right,
        bottom-left as the tags are read).
    background : ndarray (4, 3)
        Corners of the textured wall behind the plate, same order.
    background_texture : ndarray (h, w, 3) uint8
    obstacles : tuple of ndarray (V, 3)
        Obstacle polygons (V >= 3) or bars (V == 2).
    obstacle_colour : (int, int, int)
        (B, G, R).
    obstacle_tags : tuple of TagPlacement
        Tags centred on the tracked vertices of the first ``n_tagged_obstacles`` obstacles, in
        each one's plane, facing the viewpoint; those obstacles are drawn just behind their
        plane.
    n_tagged_obstacles : int
    viewpoint : ndarray (3,)
        The point the scene is seen from (which side tags face).
    """

    tags: tuple[TagPlacement, ...]
    plate: Array
    background: Array
    background_texture: Image
    obstacles: tuple[Array, ...] = ()
    obstacle_colour: tuple[int, int, int] = (60, 60, 200)
    n_target_tags: int = field(default=0)
    obstacle_tags: tuple[TagPlacement, ...] = ()
    n_tagged_obstacles: int = 0
    viewpoint: Array = field(default_factory=lambda: np.zeros(3))


def pixel_scene(
    target: Array,
    obstacles: tuple[Array, ...],
    viewpoint: Array,
    *,
    tag_size: float = 0.0,
    distractors: tuple[Array, ...] = (),
    distractor_ids: tuple[int, ...] = (),
    seed: int = 0,
    obstacle_tag_size: float = 0.0,
    obstacle_tracked: tuple[tuple[int, ...], ...] = (),
) -> PixelScene:
    """The scene a camera renders: tags on the target points, plate, wall and obstacles.

    Parameters
    ----------
    target : array (m, 3)
        Target points (world); tag i is centred on point i and carries code i.
    obstacles : tuple of arrays (V, 3)
        Obstacle polygons (world).
    viewpoint : array (3,)
        A camera centre the target is seen from (which side the tags face).
    tag_size : float
        Tag side in metres; 0: half the smallest distance between two target points.
    distractors : tuple of arrays (3,)
        Centres of extra tags in the target's plane (an image-born outlier source).
    distractor_ids : tuple of int
        Their codes (a repeated target code is a true look-alike).
    seed : int
        Seed of the background's texture.
    obstacle_tag_size : float
        Side (m) of a tag centred on each tracked vertex of the first ``len(obstacle_tracked)``
        obstacles; 0: none. Codes follow the largest code used by the target and distractors.
    obstacle_tracked : tuple of tuple of int
        Per obstacle, the indices of its tracked vertices.
    """
    P = as_array(target, "target", (None, 3))
    check_positive(obstacle_tag_size, "obstacle_tag_size", allow_zero=True)
    tags = place_tags(P, viewpoint, tag_size)
    if len(distractors) != len(distractor_ids):
        raise InputError(
            f"distractor_ids must give one code per distractor ({len(distractors)}), got "
            f"{len(distractor_ids)}"
        )
    x_axis, y_axis, away = plate_axes(P, viewpoint)
    size = tags[0].size
    extra = tuple(
        TagPlacement(int(i), as_array(c, f"distractors[{k}]", (3,)), x_axis, y_axis, size)
        for k, (c, i) in enumerate(zip(distractors, distractor_ids, strict=True))
    )
    centres = np.array([t.center for t in tags + extra])
    origin = P.mean(axis=0)
    xy = np.stack([(centres - origin) @ x_axis, (centres - origin) @ y_axis], axis=1)
    pad = 0.5 * size + 0.25 * size
    lo, hi = xy.min(axis=0) - pad, xy.max(axis=0) + pad
    depth_off = float(np.max((centres - origin) @ away))

    def quad(lo2: Array, hi2: Array, behind: float) -> Array:
        corners = np.array([[lo2[0], lo2[1]], [hi2[0], lo2[1]], [hi2[0], hi2[1]], [lo2[0], hi2[1]]])
        base = origin + (depth_off + behind) * away
        return base + corners[:, :1] * x_axis + corners[:, 1:] * y_axis

    plate = quad(lo, hi, _PLATE_GAP)
    # the wall: 0.3 m behind the plate, wide enough to fill the view of a camera ~0.5 m away
    C = as_array(viewpoint, "viewpoint", (3,))
    reach = 1.5 * float(np.linalg.norm(C - origin)) + 0.6
    wall = quad(np.array([-reach, -reach]), np.array([reach, reach]), 0.3)
    texture = make_texture((512, 512), rng=np.random.default_rng([seed, 7]))
    obstacle_tags: list[TagPlacement] = []
    if obstacle_tag_size > 0:
        next_id = max(t.tag_id for t in tags + extra) + 1
        for k, tracked in enumerate(obstacle_tracked):
            O = as_array(obstacles[k], f"obstacles[{k}]", (None, 3))
            ox, oy, _ = plate_axes(O, C)
            # centred on the vertex, in the obstacle's plane (the renderer draws that obstacle
            # just behind its plane), so the tag's centre projects exactly where the vertex does
            for i in tracked:
                obstacle_tags.append(TagPlacement(next_id, O[i].copy(), ox, oy,
                                                  float(obstacle_tag_size)))
                next_id += 1
    return PixelScene(
        tags=tags + extra,
        plate=plate,
        background=wall,
        background_texture=texture,
        obstacles=tuple(as_array(o, f"obstacles[{i}]", (None, 3)) for i, o in enumerate(obstacles)),
        n_target_tags=len(tags),
        obstacle_tags=tuple(obstacle_tags),
        n_tagged_obstacles=len(obstacle_tracked) if obstacle_tags else 0,
        viewpoint=C.copy(),
    )


class Renderer(Protocol):
    """Draws the scene from a camera pose."""

    backend: str

    def render(self, world_from_camera: Array, *, depth: bool = False) -> Frame: ...

    def close(self) -> None: ...


# --------------------------------------------------------------------------- MuJoCo


def _quat_of(R: Array) -> Array:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3)."""
    import mujoco

    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, float).ravel())
    return q


def _fmt(x: Any) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.ravel(x))


def _quad_geom(name: str, corners: Array, material: str) -> str:
    """A MuJoCo plane geom covering the quad (4, 3), its texture upright as seen from the front."""
    x_axis = corners[1] - corners[0]
    y_axis = corners[3] - corners[0]
    hx, hy = 0.5 * np.linalg.norm(x_axis), 0.5 * np.linalg.norm(y_axis)
    x_axis, y_axis = x_axis / (2 * hx), y_axis / (2 * hy)
    # plane geoms face their local +z: towards the camera, i.e. -away = y x x
    R = np.stack([x_axis, -y_axis, np.cross(x_axis, -y_axis)], axis=1)
    centre = corners.mean(axis=0)
    return (
        f'<geom name="{name}" type="plane" size="{hx:.9g} {hy:.9g} 0.001" pos="{_fmt(centre)}" '
        f'quat="{_fmt(_quat_of(R))}" material="{material}" contype="0" conaffinity="0"/>'
    )


def _obstacle_xml(i: int, P: Array, rgba: str, away: Array | None = None) -> tuple[str, str]:
    """(asset, geom) XML of obstacle i: a thin prism on its polygon, or a capsule for a bar.

    With ``away`` (the unit normal pointing away from the viewer) the prism lies just behind
    the polygon's plane instead of across it, so that tags on its vertices can sit exactly in
    that plane.
    """
    if len(P) == 2 and away is not None:
        P = P + (_BAR_RADIUS + _TAG_LIFT) * away
    if len(P) == 2:
        return "", (
            f'<geom name="obstacle{i}" type="capsule" fromto="{_fmt(P[0])} {_fmt(P[1])}" '
            f'size="{_BAR_RADIUS}" rgba="{rgba}" contype="0" conaffinity="0"/>'
        )
    n = np.cross(P[1] - P[0], P[2] - P[0])
    n = n / np.linalg.norm(n) * (0.5 * _OBSTACLE_THICKNESS)
    verts = np.vstack([P + n, P - n])
    if away is not None:
        verts = np.vstack([P + _TAG_LIFT * away, P + (_TAG_LIFT + _OBSTACLE_THICKNESS) * away])
    asset = f'<mesh name="obstacle{i}_mesh" vertex="{_fmt(verts)}"/>'
    geom = (
        f'<geom name="obstacle{i}" type="mesh" mesh="obstacle{i}_mesh" rgba="{rgba}" '
        f'contype="0" conaffinity="0"/>'
    )
    return asset, geom


def _framed_tag(tag_id: int) -> Image:
    """The tag's bitmap inside a one-cell white frame (10 x 10 cells).

    The black square's outline then lies inside the texture, where it is filtered to sub-pixel
    accuracy, instead of on the quad's edge, which GL rasterises without anti-aliasing.
    """
    bitmap = tag_bitmap(tag_id, _CELL_TEXELS)
    return np.pad(bitmap, _CELL_TEXELS, constant_values=255)


def _framed_corners(tag: TagPlacement) -> Array:
    """World corners (4, 3) of the framed tag: one cell wider on every side."""
    grow = (TAG_CELLS + 2) / TAG_CELLS
    return tag.center + grow * (tag.corners - tag.center)


class MujocoRenderer:
    """The camera's image rendered offscreen by MuJoCo (lit, textured, with metric depth).

    Parameters
    ----------
    camera : PinholeCamera
        Intrinsics and image size; reproduced exactly.
    scene : PixelScene
        What to draw.

    Raises
    ------
    UvsoptError
        When MuJoCo or a GL context is not available (the message says why).
    """

    backend = "mujoco"

    def __init__(self, camera: PinholeCamera, scene: PixelScene) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        try:
            import mujoco
        except ImportError as e:
            raise UvsoptError(f"MuJoCo is not installed ({e}); pip install mujoco") from e
        self.camera = camera
        self.scene = scene
        W, H = camera.width, camera.height
        assets, geoms = [], []
        all_tags = scene.tags + scene.obstacle_tags
        for k, tag in enumerate(all_tags):
            side = _framed_tag(tag.tag_id).shape[0]
            assets.append(
                f'<texture name="tag{k}" type="2d" builtin="flat" width="{side}" '
                f'height="{side}" rgb1="1 1 1"/>'
                f'<material name="tag{k}" texture="tag{k}" texrepeat="1 1" texuniform="false" '
                f'specular="0" shininess="0" reflectance="0"/>'
            )
            geoms.append(_quad_geom(f"tag{k}", _framed_corners(tag), f"tag{k}"))
        th, tw = scene.background_texture.shape[:2]
        assets.append(
            f'<texture name="wall" type="2d" builtin="flat" width="{tw}" height="{th}" '
            f'rgb1="1 1 1"/><material name="wall" texture="wall" texrepeat="4 4" '
            f'texuniform="false" specular="0" shininess="0" reflectance="0"/>'
            '<material name="plate" rgba="1 1 1 1" specular="0" shininess="0" reflectance="0"/>'
        )
        geoms.append(_quad_geom("plate", scene.plate, "plate"))
        geoms.append(_quad_geom("wall", scene.background, "wall"))
        b, g, r = scene.obstacle_colour
        rgba = f"{r / 255:.4f} {g / 255:.4f} {b / 255:.4f} 1"
        tagged = scene.n_tagged_obstacles
        for i, P in enumerate(scene.obstacles):
            away = None
            if i < tagged:
                away = plate_axes(P, scene.viewpoint)[2]
            a, geom = _obstacle_xml(i, P, rgba, away)
            assets.append(a)
            geoms.append(geom)
        ppx = W / 2 - 0.5 - camera.cx
        ppy = H / 2 - 0.5 - camera.cy
        xml = f"""<mujoco model="uvsopt_camera">
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{W}" offheight="{H}"/>
    <headlight ambient="0.55 0.55 0.55" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <map znear="0.005" zfar="100"/>
  </visual>
  <statistic extent="1" center="0 0 0"/>
  <asset>{"".join(assets)}</asset>
  <worldbody>
    <light directional="true" pos="0 0 3" dir="0.2 0.3 -1" diffuse="0.15 0.15 0.15"
           specular="0 0 0" castshadow="false"/>
    {"".join(geoms)}
    <camera name="eye" mode="fixed" pos="0 0 0" sensorsize="{W} {H}"
            focalpixel="{camera.fx:.9g} {camera.fy:.9g}" principalpixel="{ppx:.9g} {ppy:.9g}"
            resolution="{W} {H}"/>
  </worldbody>
</mujoco>"""
        try:
            model = mujoco.MjModel.from_xml_string(xml)
            for k, tag in enumerate(all_tags):
                self._set_texture(model, f"tag{k}", _framed_tag(tag.tag_id))
            self._set_texture(model, "wall", scene.background_texture[..., ::-1])
            data = mujoco.MjData(model)
            mujoco.mj_forward(model, data)
            self._renderer = mujoco.Renderer(model, H, W)
        except Exception as e:  # MuJoCo raises FatalError or GL errors of several types
            raise UvsoptError(
                f"MuJoCo could not render offscreen with MUJOCO_GL={os.environ['MUJOCO_GL']!r}: "
                f"{e}"
            ) from e
        self._mujoco = mujoco
        self._model = model
        self._data = data
        self._cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "eye")

    @staticmethod
    def _set_texture(model: Any, name: str, rgb: Image) -> None:
        """Write an image (h, w[, 3]) into a texture, row 0 at the top of the quad as seen."""
        import mujoco

        k = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, name)
        h, w = int(model.tex_height[k]), int(model.tex_width[k])
        nc = int(model.tex_nchannel[k])
        img = rgb if rgb.ndim == 3 else np.repeat(rgb[..., None], 3, axis=2)
        if img.shape[:2] != (h, w):
            raise InputError(f"texture {name} must be {w}x{h}, got {img.shape[1]}x{img.shape[0]}")
        px = np.ascontiguousarray(img[:, :, :3])
        if nc == 4:
            px = np.concatenate([px, np.full((h, w, 1), 255, np.uint8)], axis=2)
        adr = int(model.tex_adr[k])
        model.tex_data[adr : adr + h * w * nc] = px.ravel()

    def render(self, world_from_camera: Array, *, depth: bool = False) -> Frame:
        """The frame (BGR image, optional depth) seen from ``world_from_camera`` (4, 4)."""
        T = as_array(world_from_camera, "world_from_camera", (4, 4))
        self._data.cam_xpos[self._cam] = T[:3, 3]
        # OpenCV's camera (x right, y down, z forward) is GL's with y and z flipped
        self._data.cam_xmat[self._cam] = (T[:3, :3] * np.array([1.0, -1.0, -1.0])).ravel()
        r = self._renderer
        r.update_scene(self._data, camera=self._cam)
        rgb = r.render()
        image = np.ascontiguousarray(rgb[..., ::-1])
        z = None
        if depth:
            r.enable_depth_rendering()
            try:
                r.update_scene(self._data, camera=self._cam)
                z = np.asarray(r.render(), np.float32)
            finally:
                r.disable_depth_rendering()
        return Frame(image=image, depth=z, backend=self.backend)

    def close(self) -> None:
        """Free the GL context."""
        self._renderer.close()


# --------------------------------------------------------------------------- OpenCV


_NEAR = 1e-3  # metres: the fallback's near plane


def _clip_near(P: Array, near: float = _NEAR) -> Array:
    """The part (V', 3) of a camera-frame polygon (V, 3) with z >= near (Sutherland-Hodgman)."""
    inside = P[:, 2] >= near
    if inside.all():
        return P
    out: list[Array] = []
    for i in range(len(P)):
        cur, prev = P[i], P[i - 1]
        if inside[i] != inside[i - 1]:
            t = (near - prev[2]) / (cur[2] - prev[2])
            out.append(prev + t * (cur - prev))
        if inside[i]:
            out.append(cur)
    return np.array(out).reshape(-1, 3)


class OpenCVRenderer:
    """The scene painted by plane homographies with OpenCV: unlit, no depth, no GL needed.

    Draws, far to near: the wall, the plate, the tags, then the obstacles (closer than the
    target in every scenario). Each plane is clipped at the camera's near plane first, so a
    quad partly behind the camera still shows its front part.
    """

    backend = "opencv"

    def __init__(self, camera: PinholeCamera, scene: PixelScene) -> None:
        self.camera = camera
        self.scene = scene
        self._tag_images = [tag_bitmap(t.tag_id, _CELL_TEXELS) for t in scene.tags]
        self._obstacle_tag_images = [_framed_tag(t.tag_id) for t in scene.obstacle_tags]
        self._wall = np.tile(scene.background_texture, (4, 4, 1))

    def _polygon(self, img: Image, Pc: Array, colour: tuple[int, int, int]) -> bool:
        """Paint a flat camera-frame polygon (V, 3); False when nothing of it is in front."""
        front = _clip_near(Pc)
        if len(front) < 2 or (len(front) < 3 and len(Pc) >= 3):
            return False
        draw_obstacles(img, [self.camera.project(front)], RenderStyle(obstacle_colour=colour))
        return True

    def _textured(self, img: Image, Pc: Array, texture: Image) -> Image:
        """Paint a textured camera-frame quad (4, 3), corners in texture order."""
        if (Pc[:, 2] >= _NEAR).all():
            return draw_textured_quad(img, self.camera.project(Pc), texture)
        # part of the quad is behind the camera: warp by the plane's homography, then keep
        # what lies inside the projection of its front part
        mask = np.zeros_like(img)
        if not self._polygon(mask, Pc, (255, 255, 255)):
            return img
        th, tw = texture.shape[:2]
        E1, E3 = Pc[1] - Pc[0], Pc[3] - Pc[0]
        S = np.array([[1.0 / tw, 0.0, 0.5 / tw], [0.0, 1.0 / th, 0.5 / th], [0.0, 0.0, 1.0]])
        H = self.camera.K @ np.stack([E1, E3, Pc[0]], axis=1) @ S
        h, w = img.shape[:2]
        warped = cv2.warpPerspective(texture, H, (w, h), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE)
        a = mask[..., :1].astype(np.float64) / 255.0
        return np.rint(img * (1.0 - a) + warped * a).astype(np.uint8)

    def render(self, world_from_camera: Array, *, depth: bool = False) -> Frame:
        """The frame seen from ``world_from_camera`` (4, 4); ``depth`` is not available (None)."""
        T = as_array(world_from_camera, "world_from_camera", (4, 4))
        R, t = T[:3, :3], T[:3, 3]
        cam = self.camera
        img = np.full((cam.height, cam.width, 3), 90, np.uint8)
        img = self._textured(img, (self.scene.background - t) @ R, self._wall)
        # a flat polygon's edges are exact at any magnification; a warped texture's are not
        self._polygon(img, (self.scene.plate - t) @ R, (255, 255, 255))
        for tag, bitmap in zip(self.scene.tags, self._tag_images, strict=True):
            Pc = (tag.corners - t) @ R
            if (Pc[:, 2] >= _NEAR).all():
                img = draw_textured_quad(img, cam.project(Pc), bitmap)
        for P in self.scene.obstacles:
            self._polygon(img, (P - t) @ R, self.scene.obstacle_colour)
        # a tag on an obstacle has no white plate behind it: it carries its own white frame
        for tag, framed in zip(self.scene.obstacle_tags, self._obstacle_tag_images, strict=True):
            Pc = (_framed_corners(tag) - t) @ R
            if (Pc[:, 2] >= _NEAR).all():
                img = draw_textured_quad(img, cam.project(Pc), framed)
        return Frame(image=img, depth=None, backend=self.backend)

    def close(self) -> None:
        """Nothing to free."""


def make_renderer(camera: PinholeCamera, scene: PixelScene, backend: str = "auto") -> Renderer:
    """The renderer asked for; "auto": MuJoCo when a GL context can be had, else OpenCV.

    Logs (INFO) which renderer runs, and (WARNING) why MuJoCo could not when it falls back.
    """
    check_choice(backend, "backend", RENDERERS)
    if backend in ("auto", "mujoco"):
        try:
            renderer: Renderer = MujocoRenderer(camera, scene)
        except UvsoptError as e:
            if backend == "mujoco":
                raise
            logger.warning("3-D renderer unavailable, falling back to OpenCV: %s", e)
        else:
            logger.info("camera frames rendered by MuJoCo (MUJOCO_GL=%s)",
                        os.environ.get("MUJOCO_GL"))
            return renderer
    logger.info("camera frames rendered by OpenCV (plane homographies, no GL)")
    return OpenCVRenderer(camera, scene)
