"""Figures in one consistent style: image-space trajectories, error curves, box plots.

Every figure is titled, labelled with units, and saved as PNG and SVG.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

Array = NDArray[np.float64]

STYLE = {
    "figure.dpi": 110,
    "savefig.dpi": 150,
    "font.size": 10,
    "axes.titlesize": 11,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.frameon": False,
}
COLOURS = {
    "target": "#1f77b4",
    "goal": "#2ca02c",
    "start": "#7f7f7f",
    "obstacle": "#d62728",
    "plan": "#9467bd",
    "replaced": "#ff7f0e",
    "baseline": "#8c564b",
}


def save(fig: plt.Figure, path: Path) -> list[Path]:
    """Save a figure as PNG and SVG next to each other; return both paths."""
    path = Path(path)
    out = [path.with_suffix(".png"), path.with_suffix(".svg")]
    fig.tight_layout()
    for p in out:
        fig.savefig(p)
    plt.close(fig)
    return out


def _image_axes(ax: plt.Axes, image_size: Sequence[int], margin: float | None) -> None:
    w, h = image_size
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_aspect("equal")
    ax.add_patch(plt.Rectangle((0, 0), w, h, fill=False, lw=1.5, ec="k"))
    if margin:
        ax.add_patch(
            plt.Rectangle((margin, margin), w - 2 * margin, h - 2 * margin, fill=False,
                          lw=0.8, ec="0.5", ls="--", label=f"FOV margin {margin:g} px")
        )
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")


def image_trajectories(
    ax: plt.Axes,
    s_traj: Array,
    s_goal: Array,
    image_size: Sequence[int],
    *,
    obstacles: Sequence[Array] = (),
    plan: Array | None = None,
    fov_margin: float | None = 10.0,
    label: str = "target points",
    colour: str | None = None,
) -> None:
    """Draw target point trajectories (T, M) with start, goal and obstacle polygons."""
    _image_axes(ax, image_size, fov_margin)
    colour = colour or COLOURS["target"]
    m = s_traj.shape[1] // 2
    for i in range(m):
        ax.plot(s_traj[:, 2 * i], s_traj[:, 2 * i + 1], "-", color=colour, lw=1.2,
                label=label if i == 0 else None)
    first = s_traj[0].reshape(-1, 2)
    g = np.asarray(s_goal).reshape(-1, 2)
    ax.plot(first[:, 0], first[:, 1], "o", mfc="none", mec=COLOURS["start"], ms=8, label="start")
    ax.plot(g[:, 0], g[:, 1], "*", color=COLOURS["goal"], ms=11, label="goal")
    for k, poly in enumerate(obstacles):
        p = np.asarray(poly).reshape(-1, 2)
        closed = np.vstack([p, p[:1]]) if len(p) > 2 else p
        ax.plot(closed[:, 0], closed[:, 1], "-", color=COLOURS["obstacle"], lw=1.5,
                label="obstacle" if k == 0 else None)
        if len(p) > 2:
            ax.fill(p[:, 0], p[:, 1], color=COLOURS["obstacle"], alpha=0.15)
    if plan is not None:
        for i in range(m):
            ax.plot(plan[:, 2 * i], plan[:, 2 * i + 1], ":", color=COLOURS["plan"], lw=1.5,
                    label="plan" if i == 0 else None)
    ax.legend(loc="best", fontsize=8)


def servo_figure(
    path: Path,
    s_traj: Array,
    s_goal: Array,
    error_px: Mapping[str, Array],
    image_size: Sequence[int],
    *,
    title: str,
    obstacles: Sequence[Array] = (),
    tol_px: float | None = None,
    extra_trajectories: Mapping[str, Array] | None = None,
    position_error_m: Mapping[str, Array] | None = None,
    zeta_fov: float | None = 10.0,
) -> list[Path]:
    """The servo run figure: image-space trajectories, image error and camera position error.

    ``s_traj`` (T, M) is the reported method's true feature trajectory; ``extra_trajectories``
    are baselines' (drawn dashed in their own colours).
    """
    n = 3 if position_error_m else 2
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, n, figsize=(5.5 * n, 4.2))
        a, b = axes[0], axes[1]
        image_trajectories(a, s_traj, s_goal, image_size, obstacles=obstacles,
                           fov_margin=zeta_fov, label=next(iter(error_px), "target points"))
        palette = ["#ff7f0e", "#8c564b", "#e377c2", "#17becf"]
        for k, (name, traj) in enumerate((extra_trajectories or {}).items()):
            for i in range(traj.shape[1] // 2):
                a.plot(traj[:, 2 * i], traj[:, 2 * i + 1], "--", color=palette[k % 4], lw=1,
                       label=name if i == 0 else None)
        if extra_trajectories:
            a.legend(loc="best", fontsize=8)
        a.set_title("image-space trajectories (ground truth)")
        for name, e in error_px.items():
            b.semilogy(np.arange(len(e)), e, label=name)
        if tol_px:
            b.axhline(tol_px, color="0.5", ls="--", lw=0.8, label=f"tolerance {tol_px:g} px")
        b.set_xlabel("step")
        b.set_ylabel("RMS image error [px]")
        b.set_title("image error per step")
        b.legend()
        if position_error_m:
            c = axes[2]
            for name, e in position_error_m.items():
                c.plot(np.arange(len(e)), 100 * np.asarray(e), label=name)
            c.set_xlabel("step")
            c.set_ylabel("camera position error [cm]")
            c.set_title("end-effector (camera) error, ground truth")
            c.legend()
        fig.suptitle(title)
        return save(fig, path)
