"""The simulated pinhole camera: intrinsics, mount on a robot link, projection, visibility.

Only the simulator knows these numbers; the controller never sees them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive

Array = NDArray[np.float64]


def rpy_matrix(rpy: Array) -> Array:
    """Rotation matrix of roll-pitch-yaw angles (URDF: R = Rz(yaw) Ry(pitch) Rx(roll))."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def transform(xyz: Array, rpy: Array) -> Array:
    """Homogeneous 4x4 transform from a translation and roll-pitch-yaw angles."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = xyz
    return T


@dataclass(frozen=True)
class PinholeCamera:
    """A pinhole camera: focal lengths and principal point in pixels, image size.

    The optical axis is +z of the camera frame, x to the right, y down, as in OpenCV.
    """

    fx: float = 600.0
    fy: float = 600.0
    cx: float = 320.0
    cy: float = 240.0
    width: int = 640
    height: int = 480

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            check_positive(getattr(self, name), f"camera.{name}")
        for name in ("width", "height"):
            check_positive(getattr(self, name), f"camera.{name}", integer=True)
        for name in ("cx", "cy"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise TypeError(f"camera.{name} must be a finite number, got {v!r}")

    @property
    def K(self) -> Array:
        """The intrinsic matrix (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return (self.width, self.height)

    def project(self, points_cam: Array) -> Array:
        """Pixel coordinates (n, 2) of points (n, 3) given in the camera frame.

        Points at or behind the camera centre (z <= 0) project to NaN.
        """
        P = as_array(points_cam, "points_cam", (None, 3))
        z = P[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * P[:, 0] / z + self.cx
            v = self.fy * P[:, 1] / z + self.cy
        px = np.stack([u, v], axis=1)
        px[z <= 1e-9] = np.nan
        return px

    def project_world(self, points_world: Array, world_from_camera: Array) -> Array:
        """Pixel coordinates (n, 2) of world points (n, 3) seen from a camera pose (4, 4)."""
        Pw = as_array(points_world, "points_world", (None, 3))
        T = as_array(world_from_camera, "world_from_camera", (4, 4))
        R, t = T[:3, :3], T[:3, 3]
        return self.project((Pw - t) @ R)

    def in_image(self, px: Array, margin: float = 0.0) -> NDArray[np.bool_]:
        """Whether each pixel (n, 2) lies inside the image shrunk by ``margin`` pixels."""
        px = as_array(px, "px", (None, 2), allow_nan=True)
        u, v = px[:, 0], px[:, 1]
        with np.errstate(invalid="ignore"):
            return (
                (u >= margin) & (u <= self.width - margin) & (v >= margin)
                & (v <= self.height - margin)
            )

    def fov_margin(self, px: Array) -> Array:
        """Distance (n,) in pixels of each point to the nearest image border; negative outside."""
        px = as_array(px, "px", (None, 2), allow_nan=True)
        u, v = px[:, 0], px[:, 1]
        return np.minimum.reduce([u, self.width - u, v, self.height - v])


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits: a robot frame and the camera's pose relative to it (eye-in-hand)."""

    link: str = "camera_link"
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def link_from_camera(self) -> Array:
        """The 4x4 transform from the camera frame to the mount link's frame."""
        return transform(np.asarray(self.xyz, float), np.asarray(self.rpy, float))
