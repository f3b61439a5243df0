"""Figures of the three-view (trifocal) servo runs, in the shared style of :mod:`plots`.

:func:`trifocal_figure` draws the source's four panels (camera path in 3-D with the start and
goal cameras, image trajectories, normalised tensor-feature error, joint values);
:func:`retreat_figure` the camera's distance to the target over time for several controllers
(the camera-retreat problem of image-based servoing).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from uvsopt.viz.plots import COLOURS, STYLE, image_trajectories, save  # noqa: E402

Array = NDArray[np.float64]

_PALETTE = ["#1f77b4", "#d62728", "#8c564b", "#9467bd", "#17becf"]


def _camera_glyph(ax: plt.Axes, pose: Array, size: float, colour: str, label: str) -> None:
    """A small pyramid for a camera pose (4, 4): centre, then the image corners at ``size``."""
    R, C = pose[:3, :3], pose[:3, 3]
    corners = np.array([[-1, -0.75, 1.5], [1, -0.75, 1.5], [1, 0.75, 1.5], [-1, 0.75, 1.5]])
    P = C + (size * corners) @ R.T
    for p in P:
        ax.plot(*np.column_stack([C, p]), color=colour, lw=1)
    loop = np.vstack([P, P[:1]])
    ax.plot(loop[:, 0], loop[:, 1], loop[:, 2], color=colour, lw=1.5, label=label)


def trifocal_figure(
    path: Path,
    camera_paths: Mapping[str, Array],
    start_pose: Array,
    goal_pose: Array,
    target: Array,
    s_traj: Array,
    s_goal: Array,
    image_size: Sequence[int],
    tensor_error: Array,
    joints: Array,
    *,
    title: str,
) -> list[Path]:
    """The four panels of a trifocal servo run.

    Parameters
    ----------
    path : Path
        Output path without suffix (PNG and SVG are written).
    camera_paths : mapping of str to ndarray, shape (T, 3)
        Camera centres per step (world, m) of each controller; the first is the trifocal servo.
    start_pose, goal_pose : ndarray, shape (4, 4)
        World-from-camera poses of the start and goal cameras.
    target : ndarray, shape (m, 3)
        The target points (world, m).
    s_traj : ndarray, shape (T, M)
        True image trajectory of the trifocal servo (px).
    s_goal : ndarray, shape (M,)
        The goal image (px).
    image_size : (int, int)
    tensor_error : ndarray, shape (T,)
        Normalised tensor-feature error ``||tau - tau_d|| / ||tau_0 - tau_d||``.
    joints : ndarray, shape (T, N)
        Joint readings (rad).
    title : str
    """
    with plt.rc_context(STYLE):
        fig = plt.figure(figsize=(13, 9.5))
        ax = fig.add_subplot(2, 2, 1, projection="3d")
        scale = 0.25 * float(np.linalg.norm(goal_pose[:3, 3] - start_pose[:3, 3]) + 0.1)
        ax.scatter(*target.T, color=COLOURS["target"], s=12, label="target points")
        for k, (name, P) in enumerate(camera_paths.items()):
            P = np.asarray(P)
            ax.plot(P[:, 0], P[:, 1], P[:, 2], "-" if k == 0 else "--",
                    color=_PALETTE[k % len(_PALETTE)], lw=1.6 if k == 0 else 1.1, label=name)
        _camera_glyph(ax, start_pose, 0.5 * scale, COLOURS["start"], "start camera")
        _camera_glyph(ax, goal_pose, 0.5 * scale, COLOURS["goal"], "goal camera")
        pts = np.vstack([target, *[np.asarray(P) for P in camera_paths.values()]])
        pts = pts[np.isfinite(pts).all(axis=1)]
        centre, half = pts.mean(axis=0), 0.55 * float(np.ptp(pts, axis=0).max())
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title("camera path (ground truth)")
        ax.legend(loc="upper left", fontsize=7)

        b = fig.add_subplot(2, 2, 2)
        image_trajectories(b, s_traj, s_goal, image_size, fov_margin=None,
                           label=next(iter(camera_paths), "trifocal"))
        b.set_title("image trajectories (ground truth)")

        c = fig.add_subplot(2, 2, 3)
        e = np.asarray(tensor_error, float)
        c.semilogy(np.arange(len(e)), np.where(e > 0, e, np.nan), color=_PALETTE[0])
        c.set_xlabel("step")
        c.set_ylabel(r"$\|\tau - \tau_d\| \,/\, \|\tau_0 - \tau_d\|$")
        c.set_title("normalised tensor-feature error")

        d = fig.add_subplot(2, 2, 4)
        q = np.asarray(joints, float)
        for j in range(q.shape[1]):
            d.plot(np.arange(len(q)), q[:, j], label=f"q{j + 1}")
        d.set_xlabel("step")
        d.set_ylabel("joint value [rad]")
        d.set_title("joint values")
        d.legend(fontsize=8, ncol=2)
        fig.suptitle(title)
        return save(fig, path)


def retreat_figure(
    path: Path,
    distances: Mapping[str, Array],
    start_distance: float,
    goal_distance: float,
    *,
    title: str,
) -> list[Path]:
    """Camera-to-target distance per step of several controllers (camera retreat).

    Parameters
    ----------
    path : Path
        Output path without suffix.
    distances : mapping of str to ndarray, shape (T,)
        Distance (m) from the camera centre to the target's centroid, per step.
    start_distance, goal_distance : float
        The distances at the start and goal cameras (m), drawn as reference lines.
    title : str
    """
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(7.5, 4.5))
        for k, (name, d) in enumerate(distances.items()):
            d = np.asarray(d, float)
            ax.plot(np.arange(len(d)), 100 * d, color=_PALETTE[k % len(_PALETTE)], label=name,
                    lw=1.6 if k == 0 else 1.2)
        ax.axhline(100 * start_distance, color=COLOURS["start"], ls=":", lw=1,
                   label="start distance")
        ax.axhline(100 * goal_distance, color=COLOURS["goal"], ls="--", lw=1,
                   label="goal distance")
        ax.set_xlabel("step")
        ax.set_ylabel("camera to target centroid [cm]")
        ax.set_title(title)
        ax.legend(fontsize=8)
        return save(fig, path)


def orb_figure(
    path: Path,
    images: Sequence[NDArray[np.uint8]],
    triplets: Sequence[Array],
    inliers: NDArray[np.bool_],
    correct: NDArray[np.bool_],
    transfer_error: Array,
    plain_transfer_error: Array,
    *,
    title: str,
) -> list[Path]:
    """The three rendered views with their ORB triplets, and the transfer errors.

    Parameters
    ----------
    path : Path
        Output path without suffix.
    images : three ndarray, shape (H, W, 3), uint8 (BGR)
    triplets : three ndarray, shape (n, 2)
        Pixels of the n triplets in each view.
    inliers, correct : ndarray of bool, shape (n,)
        RANSAC's inliers, and the triplets that are true correspondences (ground truth).
    transfer_error, plain_transfer_error : ndarray, shape (p,)
        Transfer errors (px) of true correspondences with the RANSAC and the plain estimate.
    title : str
    """
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
        names = ("start", "intermediate", "goal")
        for ax, im, x, name in zip(axes.flat[:3], images, triplets, names, strict=True):
            ax.imshow(im[:, :, ::-1])
            ax.plot(x[~inliers, 0], x[~inliers, 1], "x", color="#d62728", ms=3,
                    label="rejected")
            ax.plot(x[inliers, 0], x[inliers, 1], ".", color="#2ca02c", ms=3,
                    label="RANSAC inliers")
            wrong = inliers & ~correct
            ax.plot(x[wrong, 0], x[wrong, 1], "o", mfc="none", color="#ff7f0e", ms=6,
                    label="inlier, not a true match")
            ax.set_title(f"{name} view")
            ax.axis("off")
        axes.flat[0].legend(fontsize=7, loc="lower left")
        h = axes.flat[3]
        for e, label, colour in ((transfer_error, "RANSAC", "#2ca02c"),
                                 (plain_transfer_error, "all triplets", "#d62728")):
            e = np.asarray(e, float)
            e = e[np.isfinite(e)]
            if len(e):
                h.hist(np.log10(np.maximum(e, 1e-3)), bins=40, alpha=0.6, color=colour,
                       label=f"{label}: median {np.median(e):.2f} px")
        h.set_xlabel("log10 transfer error of true correspondences [px]")
        h.set_ylabel("points")
        h.set_title("point transfer, views 1 and 2 -> 3")
        h.legend(fontsize=8)
        fig.suptitle(title)
        return save(fig, path)
