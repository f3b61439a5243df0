"""Figures of a planning run: image-space trajectories with the plan, trees in joint space, errors.

- :func:`image_figure`: the executed target trajectory (ground truth) with the obstacle's image
  at the start, at the closest approach and at the end, the plan's predicted waypoint images and
  intermediate goals overlaid, and the direct servo's trajectories beside it (Figs. 7.15-7.16).
- :func:`tree_figure`: the planner's trees and the memory's occupied samples projected on two
  joint axes, with the path, the executed joints, the direct servo and the oracle's path
  (Fig. 7.17).
- :func:`error_figure`: RMS image error, occlusion margin and FOV margin per step, for the plan
  and the direct servo, with the safety distances (Fig. 7.18).

Same style as :mod:`uvsopt.viz.plots`; every figure is saved as PNG and SVG.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from uvsopt.viz.plots import COLOURS, STYLE, image_axes, save

__all__ = ["error_figure", "image_figure", "pick_axes", "tree_figure"]

Array = NDArray[np.float64]

_PALETTE = ["#ff7f0e", "#8c564b", "#e377c2", "#17becf", "#bcbd22"]


def _polygon(ax: plt.Axes, poly: Array, alpha: float, label: str | None) -> None:
    p = np.asarray(poly, float).reshape(-1, 2)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < 2:
        return
    closed = np.vstack([p, p[:1]]) if len(p) > 2 else p
    ax.plot(closed[:, 0], closed[:, 1], "-", color=COLOURS["obstacle"], lw=1.2,
            alpha=min(1.0, 3 * alpha), label=label)
    if len(p) > 2:
        ax.fill(p[:, 0], p[:, 1], color=COLOURS["obstacle"], alpha=alpha)


def image_figure(
    path: Path,
    s_exec: Array,
    s_goal: Array,
    image_size: Sequence[float],
    *,
    obstacles: Sequence[Array] = (),
    plan_s: Array | None = None,
    plan_obstacles: Sequence[Array] = (),
    goals: Array | None = None,
    direct: Mapping[str, Array] | None = None,
    zeta_fov: float | None = 10.0,
    title: str = "",
) -> list[Path]:
    """Image-space trajectories of target and obstacle with the plan overlaid.

    Parameters
    ----------
    path : Path
        Output path without suffix (PNG and SVG are written).
    s_exec : ndarray, shape (T, M)
        Executed target features (ground truth), one row per step.
    s_goal : ndarray, shape (M,)
    image_size : (width, height)
    obstacles : sequence of ndarray, each shape (T, 2V)
        Each obstacle's image per executed step (ground truth).
    plan_s : ndarray, shape (W, M), optional
        The plan's predicted target features.
    plan_obstacles : sequence of ndarray, each shape (W, 2V)
        The plan's predicted obstacle features (drawn at the waypoint of closest approach).
    goals : ndarray, shape (G, M), optional
        The intermediate goal images the servo followed.
    direct : mapping of str to ndarray (T_k, M), optional
        Trajectories of the direct (unplanned) servo runs.
    zeta_fov : float or None
        FOV safety distance drawn as a dashed frame.
    title : str
    """
    s_exec = np.asarray(s_exec, float)
    m = s_exec.shape[1] // 2
    with plt.rc_context(STYLE):
        n = 2 if direct else 1
        fig, axes = plt.subplots(1, n, figsize=(6.0 * n, 4.8), squeeze=False)
        a = axes[0, 0]
        image_axes(a, image_size, zeta_fov)
        for k, traj in enumerate(obstacles):
            traj = np.asarray(traj, float)
            # Start, end and the step where the obstacle came closest to the target centroid.
            d = np.linalg.norm(np.nanmean(traj.reshape(len(traj), -1, 2), axis=1)
                               - np.nanmean(s_exec.reshape(len(s_exec), -1, 2), axis=1), axis=1)
            near = int(np.nanargmin(d)) if np.isfinite(d).any() else 0
            for t, alpha, name in ((0, 0.08, "obstacle (start)"), (near, 0.2, "obstacle "
                                   "(closest)"), (len(traj) - 1, 0.12, "obstacle (end)")):
                _polygon(a, traj[t], alpha, name if k == 0 else None)
            centre = np.nanmean(traj.reshape(len(traj), -1, 2), axis=1)
            a.plot(centre[:, 0], centre[:, 1], ":", color=COLOURS["obstacle"], lw=1,
                   label="obstacle centre" if k == 0 else None)
        for i in range(m):
            a.plot(s_exec[:, 2 * i], s_exec[:, 2 * i + 1], "-", color=COLOURS["target"], lw=1.3,
                   label="executed (truth)" if i == 0 else None)
        if plan_s is not None and len(plan_s):
            for i in range(m):
                a.plot(plan_s[:, 2 * i], plan_s[:, 2 * i + 1], "--", color=COLOURS["plan"],
                       lw=1.2, label="plan (predicted)" if i == 0 else None)
        if goals is not None and len(goals):
            g = np.asarray(goals, float).reshape(-1, 2)
            a.plot(g[:, 0], g[:, 1], ".", color=COLOURS["plan"], ms=4,
                   label="intermediate goals")
        _ends(a, s_exec[0], s_goal)
        a.set_title("UVSBiRRT + QP servo")
        a.legend(loc="best", fontsize=7)
        if direct:
            b = axes[0, 1]
            image_axes(b, image_size, zeta_fov)
            for k, traj in enumerate(obstacles):
                _polygon(b, np.asarray(traj)[0], 0.12, "obstacle (start)" if k == 0 else None)
            for k, (name, traj) in enumerate(direct.items()):
                traj = np.asarray(traj, float)
                for i in range(m):
                    b.plot(traj[:, 2 * i], traj[:, 2 * i + 1], "-", color=_PALETTE[k % 5],
                           lw=1.2, label=name if i == 0 else None)
            _ends(b, s_exec[0], s_goal)
            b.set_title("direct servo (no plan)")
            b.legend(loc="best", fontsize=7)
        if plan_obstacles and plan_s is not None and len(plan_s):
            # Where the plan passes closest, what the memory predicted of the obstacle there.
            for k, po in enumerate(plan_obstacles):
                po = np.asarray(po, float)
                d = np.linalg.norm(np.nanmean(po.reshape(len(po), -1, 2), axis=1)
                                   - plan_s.reshape(len(plan_s), -1, 2).mean(axis=1), axis=1)
                if np.isfinite(d).any():
                    w = int(np.nanargmin(d))
                    p = po[w].reshape(-1, 2)
                    closed = np.vstack([p, p[:1]]) if len(p) > 2 else p
                    a.plot(closed[:, 0], closed[:, 1], "--", color=COLOURS["plan"], lw=0.8,
                           label="obstacle predicted there" if k == 0 else None)
            a.legend(loc="best", fontsize=7)
        if title:
            fig.suptitle(title)
        return save(fig, path)


def _ends(ax: plt.Axes, s_start: Array, s_goal: Array) -> None:
    first = np.asarray(s_start).reshape(-1, 2)
    g = np.asarray(s_goal).reshape(-1, 2)
    ax.plot(first[:, 0], first[:, 1], "o", mfc="none", mec=COLOURS["start"], ms=8, label="start")
    ax.plot(g[:, 0], g[:, 1], "*", color=COLOURS["goal"], ms=11, label="goal")


def pick_axes(q: Array) -> tuple[int, int]:
    """The two joints whose range along the joint path ``q`` (W, N) is largest, in order."""
    q = np.atleast_2d(np.asarray(q, float))
    if q.shape[1] < 2:
        return (0, 0)
    span = np.ptp(q, axis=0) if len(q) else np.zeros(q.shape[1])
    i, j = np.argsort(-span, kind="stable")[:2]
    return (int(min(i, j)), int(max(i, j)))


def tree_figure(
    path: Path,
    trees: Sequence[tuple[Array, Any]],
    plan_q: Array,
    sample_q: Array,
    occupied: Any,
    *,
    executed_q: Array | None = None,
    q_start: Array | None = None,
    q_goal: Array | None = None,
    q_goal_estimate: Array | None = None,
    direct_q: Mapping[str, Array] | None = None,
    oracle_q: Array | None = None,
    axes: tuple[int, int] | None = None,
    title: str = "",
) -> list[Path]:
    """The trees and the occupied space projected on two joint axes (Fig. 7.17).

    Parameters
    ----------
    path : Path
    trees : sequence of (ndarray (n, N), ndarray (n,) of int)
        Each tree's node joints and parent indices (-1 for the root), start tree first.
    plan_q : ndarray, shape (W, N)
    sample_q : ndarray, shape (P, N)
        The memory's stored joint vectors.
    occupied : ndarray of bool, shape (P,)
        The planner's occupied label of each stored sample.
    executed_q, q_start, q_goal, q_goal_estimate : ndarray, optional
        Executed joints (T, N), the start, the true goal and the estimated goal (N,).
    direct_q : mapping of str to ndarray (T_k, N), optional
    oracle_q : ndarray, shape (W_o, N), optional
        The oracle RRTConnect's path.
    axes : (int, int), optional
        The joints drawn (default: :func:`pick_axes` of the plan, else of the executed path).
    title : str
    """
    sample_q = np.asarray(sample_q, float)
    occupied = np.asarray(occupied, bool)
    plan_q = np.asarray(plan_q, float).reshape(-1, sample_q.shape[1])
    if axes is None:
        ref = plan_q if len(plan_q) > 1 else (np.asarray(executed_q, float)
                                              if executed_q is not None else sample_q)
        axes = pick_axes(ref)
    i, j = axes
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(8.4, 5.2))
        free = ~occupied
        ax.plot(sample_q[free, i], sample_q[free, j], ".", color="0.8", ms=2,
                label="free samples")
        ax.plot(sample_q[occupied, i], sample_q[occupied, j], ".", color=COLOURS["obstacle"],
                ms=2.5, alpha=0.5, label="occupied samples")
        for k, (tq, parent) in enumerate(trees):
            tq, parent = np.asarray(tq, float), np.asarray(parent)
            child = np.flatnonzero(parent >= 0)
            if child.size == 0:
                continue
            seg_x = np.stack([tq[parent[child], i], tq[child, i], np.full(child.size, np.nan)], 1)
            seg_y = np.stack([tq[parent[child], j], tq[child, j], np.full(child.size, np.nan)], 1)
            ax.plot(seg_x.ravel(), seg_y.ravel(), "-", color=("#1f77b4", "#2ca02c")[k % 2],
                    lw=0.6, alpha=0.7, label=("start tree", "goal tree")[k % 2])
        if len(plan_q):
            ax.plot(plan_q[:, i], plan_q[:, j], "-", color=COLOURS["plan"], lw=2.2,
                    label="planned path")
        if executed_q is not None:
            e = np.asarray(executed_q, float)
            ax.plot(e[:, i], e[:, j], "-", color="k", lw=1.0, label="executed")
        for k, (name, dq) in enumerate((direct_q or {}).items()):
            d = np.asarray(dq, float)
            ax.plot(d[:, i], d[:, j], "--", color=_PALETTE[k % 5], lw=1.2, label=name)
        if oracle_q is not None and len(oracle_q):
            o = np.asarray(oracle_q, float)
            ax.plot(o[:, i], o[:, j], "-.", color="#17becf", lw=1.2,
                    label="oracle RRTConnect")
        for q, marker, colour, name in ((q_start, "o", COLOURS["start"], "start"),
                                        (q_goal, "*", COLOURS["goal"], "goal (truth)"),
                                        (q_goal_estimate, "x", COLOURS["plan"],
                                         "goal (estimated)")):
            if q is not None:
                ax.plot(q[i], q[j], marker, color=colour, ms=11, label=name)
        # The memory's region is what the planner knows: the oracle's path may leave it.
        for k, setter in ((i, ax.set_xlim), (j, ax.set_ylim)):
            lo, hi = float(sample_q[:, k].min()), float(sample_q[:, k].max())
            pad = 0.08 * (hi - lo) + 1e-3
            setter(lo - pad, hi + pad)
        ax.set_xlabel(f"q{i + 1} [rad]")
        ax.set_ylabel(f"q{j + 1} [rad]")
        ax.set_title(f"trees and occupied space on joints {i + 1} and {j + 1}")
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7, markerscale=1.5)
        if title:
            fig.suptitle(title)
        return save(fig, path)


def error_figure(
    path: Path,
    error_px: Mapping[str, Array],
    occlusion_px: Mapping[str, Array],
    fov_px: Mapping[str, Array],
    *,
    segment: Array | None = None,
    zeta_fov: float = 10.0,
    zeta_vov: float = 10.0,
    tol_px: float | None = None,
    title: str = "",
) -> list[Path]:
    """RMS image error, occlusion margin and FOV margin per step (ground truth).

    Parameters
    ----------
    path : Path
    error_px, occlusion_px, fov_px : mapping of str to ndarray (T_k,)
        Per run, the RMS image error to the goal, the smallest occlusion margin and the
        smallest FOV margin at each step (px). The first run is the method's.
    segment : ndarray of int, shape (T,), optional
        The method's servo run per step: its boundaries (intermediate goals passed) and the
        start of the final servo are marked.
    zeta_fov, zeta_vov : float
        Safety distances drawn as dashed lines.
    tol_px : float, optional
        Convergence tolerance drawn on the error plot.
    title : str
    """
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 3, figsize=(15.0, 4.0))
        for k, (ax, data, ylabel, line) in enumerate((
            (axes[0], error_px, "RMS image error [px]", tol_px),
            (axes[1], occlusion_px, "smallest occlusion margin [px]", zeta_vov),
            (axes[2], fov_px, "smallest FOV margin [px]", zeta_fov),
        )):
            for c, (name, y) in enumerate(data.items()):
                y = np.asarray(y, float)
                style = "-" if c == 0 else "--"
                colour = COLOURS["target"] if c == 0 else _PALETTE[(c - 1) % 5]
                x = np.arange(len(y))
                if k == 0:
                    ax.semilogy(x, np.maximum(y, 1e-3), style, color=colour, label=name)
                else:
                    ax.plot(x, np.where(np.isfinite(y), y, np.nan), style, color=colour,
                            label=name)
            if line:
                ax.axhline(line, color="0.4", ls=":", lw=1.0,
                           label=("tolerance" if k == 0 else "safety distance")
                           + f" {line:g} px")
            if k == 1:
                ax.axhline(0.0, color=COLOURS["obstacle"], lw=0.8, label="occluded below")
            if segment is not None and len(segment) > 1:
                seg = np.asarray(segment)
                final = np.flatnonzero(seg == seg.max())
                if final.size and seg.max() > 0:
                    ax.axvline(final[0], color=COLOURS["plan"], lw=0.8, ls="--",
                               label="final servo starts")
            ax.set_xlabel("step")
            ax.set_ylabel(ylabel)
            ax.legend(loc="best", fontsize=7)
        axes[0].set_title("image error to the goal")
        axes[1].set_title("occlusion margin (truth)")
        axes[2].set_title("FOV margin (truth)")
        if title:
            fig.suptitle(title)
        return save(fig, path)
