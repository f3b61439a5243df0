"""Camera poses of the simulated arm: rotations, goal poses, the camera Jacobian and inverse
kinematics (simulator side: the trifocal scenarios place their goal camera with them)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt.sim.world import World

Array = NDArray[np.float64]

__all__ = ["camera_jacobian", "goal_pose", "inverse_kinematics", "log_rotation", "rotation_zyx"]


def rotation_zyx(angles_deg: Any) -> Array:
    """``Rz(z) Ry(y) Rx(x)`` (3, 3) of intrinsic Z-Y-X Euler angles [z, y, x] in degrees."""
    z, y, x = np.radians(np.asarray(angles_deg, float))
    cz, sz, cy, sy, cx, sx = np.cos(z), np.sin(z), np.cos(y), np.sin(y), np.cos(x), np.sin(x)
    Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    return Rz @ Ry @ Rx


def goal_pose(start_pose: Array, rotation_zyx_deg: Any, translation_cm: Any) -> Array:
    """World-from-camera pose (4, 4) of the goal camera displaced from the start camera."""
    D = np.eye(4)
    D[:3, :3] = rotation_zyx(rotation_zyx_deg)
    D[:3, 3] = 0.01 * np.asarray(translation_cm, float)
    return start_pose @ D


def camera_jacobian(world: World, q: Array) -> Array:
    """The camera's body twist Jacobian (6, N), ``[v; w]`` in the camera's axes (sim side)."""
    J_link = world.robot.frame_jacobian(q, world.mount.link)
    T = world.mount.link_from_camera
    R, p = T[:3, :3], T[:3, 3]
    S = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R.T
    Ad[:3, 3:] = -R.T @ S
    Ad[3:, 3:] = R.T
    return Ad @ J_link


def log_rotation(R: Array) -> Array:
    """Rotation vector (3,) of a rotation matrix (angle in [0, pi])."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(c))
    if theta < 1e-12:
        return np.zeros(3)
    if np.pi - theta < 1e-6:
        B = (R + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(B)))
        axis = B[:, i] / np.sqrt(B[i, i])
        return theta * axis
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return theta / (2.0 * np.sin(theta)) * w


def inverse_kinematics(
    world: World, pose: Array, q0: Array, *, max_iter: int = 300, tol: float = 1e-10
) -> tuple[Array, float]:
    """Joint angles whose camera pose is ``pose``: damped Newton from ``q0`` (sim side).

    Returns the configuration and the final pose error (position m + rotation rad).
    """
    q = np.asarray(q0, float).copy()
    err = np.inf
    for _ in range(max_iter):
        T = world.camera_pose(q)
        R = T[:3, :3]
        e = np.concatenate([R.T @ (pose[:3, 3] - T[:3, 3]), log_rotation(R.T @ pose[:3, :3])])
        err = float(np.linalg.norm(e))
        if err < tol:
            break
        J = camera_jacobian(world, q)
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(6), e)
        peak = float(np.max(np.abs(dq)))
        if peak > 0.2:
            dq *= 0.2 / peak
        q = q + dq
    return q, err
