"""Textured views of the target plane for the ORB experiment: the scene's quads, where rays hit
them, which points a camera sees, and the rendered view (simulator side)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt.errors import ScenarioError
from uvsopt.sim.render import RenderStyle, render_textured
from uvsopt.sim.scene import points_in_polygon
from uvsopt.sim.world import World

Array = NDArray[np.float64]

__all__ = ["front_hits", "render_view", "scene_quads", "visible_point"]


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
