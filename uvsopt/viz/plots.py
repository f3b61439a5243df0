"""Figures in one consistent style: image-space trajectories, error curves, box plots.

Every figure is titled, labelled with units, and saved as PNG and SVG.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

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


def image_axes(ax: plt.Axes, image_size: Sequence[int], margin: float | None) -> None:
    """Axes in image pixels (v down), the image border drawn, and the FOV margin band."""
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
    image_axes(ax, image_size, fov_margin)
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
    obstacle_trajectories: Sequence[Array] = (),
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
        # The obstacle moves in the image too: its polygon every few steps, faint, and at the
        # end, dashed (the solid one is the start).
        for traj in obstacle_trajectories:
            T = len(traj)
            for i in sorted(set(np.linspace(0, T - 1, 7).astype(int).tolist()))[1:]:
                p = np.asarray(traj[i]).reshape(-1, 2)
                closed = np.vstack([p, p[:1]]) if len(p) > 2 else p
                ax_style = {"ls": "--", "lw": 1.2, "alpha": 0.9} if i == T - 1 else {
                    "ls": "-", "lw": 0.6, "alpha": 0.35}
                a.plot(closed[:, 0], closed[:, 1], color=COLOURS["obstacle"], **ax_style)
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


_EST_COLOURS = {"gm": "#1f77b4", "ls": "#d62728", "bw": "#2ca02c", "huber": "#9467bd",
                "cauchy": "#ff7f0e", "l1": "#8c564b"}
_EST_LABELS = {"gm": "IRLS-GM", "ls": "LLS", "bw": "IRLS-BW", "huber": "IRLS-Huber",
               "cauchy": "IRLS-Cauchy", "l1": "IRLS-L1"}


def error_vs_figure(
    path: Path, grid: Mapping[str, dict], axis: str, values: Sequence[float],
    types: Sequence[str], estimators: Sequence[str], *, fixed: float, title: str,
) -> list[Path]:
    """Normalized Jacobian error (median and quartiles) vs K or vs outlier fraction, per type.

    ``grid`` keys are "estimator|k|type|fraction" (see uvsopt.runners.jacobian).
    """
    with plt.rc_context(STYLE):
        n = len(types) + 1
        fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.8))
        panels = [("clean", "no outliers: relative error vs true J", "relative_error_true")] + [
            (t, f"{t} outliers", "normalized_error_orth") for t in types]
        for ax, (kind, label, metric) in zip(axes, panels, strict=True):
            for est in estimators:
                xs, med, lo, hi = [], [], [], []
                for v in values:
                    k, f = (v, fixed) if axis == "k" else (fixed, v)
                    key = f"{est}|{int(k)}|{'clean' if (kind == 'clean' or f == 0) else kind}|" \
                          f"{0 if (kind == 'clean' or f == 0) else f:g}"
                    if key not in grid or grid[key][metric]["median"] is None:
                        continue
                    g = grid[key][metric]
                    xs.append(100 * v if axis == "fraction" else v)
                    med.append(g["median"])
                    lo.append(g["q25"])
                    hi.append(g["q75"])
                c = _EST_COLOURS.get(est)
                ax.plot(xs, med, "o-", color=c, label=_EST_LABELS.get(est, est), ms=4)
                ax.fill_between(xs, lo, hi, color=c, alpha=0.15)
            ax.set_xlabel("K (neighbours)" if axis == "k" else "outliers [%]")
            ax.set_ylabel("relative error" if metric == "relative_error_true"
                          else "normalized error (vs J_R)")
            if metric != "relative_error_true":
                ax.set_yscale("log")
                ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
            ax.set_title(label)
            ax.legend()
        fig.suptitle(title)
        return save(fig, path)


def estimator_boxes(
    path: Path, grid: Mapping[str, dict], types: Sequence[str], fractions: Sequence[float],
    estimators: Sequence[str], k: int, *, title: str,
    peers: Mapping[str, dict] | None = None,
    metric: str = "normalized_error_orth",
) -> list[Path]:
    """Box-like summaries (median, quartiles) of the normalized error per estimator and peer.

    ``metric`` is "normalized_error_orth" (against the orthogonal-motion reference, as the
    source) or "normalized_error_true" (against the simulator's true Jacobian).
    """
    peer_names = sorted({v["peer"] for v in (peers or {}).values()})
    entries = list(estimators) + peer_names
    table = dict(grid) | dict(peers or {})
    peer_colours = ["#7f7f7f", "#bcbd22", "#17becf", "#e377c2", "#aec7e8"]
    colours = {**_EST_COLOURS, **{p: peer_colours[i % 5] for i, p in enumerate(peer_names)}}
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, len(types), figsize=(6.5 * len(types), 4.2), squeeze=False)
        width = 0.8 / max(len(entries), 1)
        for ax, kind in zip(axes[0], types, strict=True):
            for j, est in enumerate(entries):
                for i, f in enumerate(fractions):
                    g = table.get(f"{est}|{k}|{kind}|{f:g}")
                    if not g or not g.get(metric) or g[metric]["median"] is None:
                        continue
                    s = g[metric]
                    x = i + (j - (len(entries) - 1) / 2) * width
                    ax.bar(x, s["q75"] - s["q25"], width * 0.9, bottom=s["q25"],
                           color=colours.get(est), alpha=0.35,
                           label=_EST_LABELS.get(est, est) if i == 0 else None)
                    ax.plot([x - width * 0.45, x + width * 0.45], [s["median"]] * 2,
                            color=colours.get(est), lw=2)
            ax.set_xticks(range(len(fractions)), [f"{100 * f:.0f} %" for f in fractions])
            ax.set_yscale("log")
            ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
            ax.set_xlabel("outliers")
            ref = "J_R" if metric.endswith("orth") else "true J"
            ax.set_ylabel(f"normalized error vs {ref} (median, quartiles)")
            ax.set_title(f"{kind} outliers, K = {k}")
            ax.legend(fontsize=8)
        fig.suptitle(title)
        return save(fig, path)


def timing_figure(path: Path, timing: Mapping[str, Any], ks: Sequence[int],
                  estimators: Sequence[str], *, title: str) -> list[Path]:
    """Time per estimate and IRLS iterations vs K."""
    with plt.rc_context(STYLE):
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
        for est in estimators:
            t = [timing[f"{est}|{k}"]["time_ms"] for k in ks]
            c = _EST_COLOURS.get(est)
            a.plot(ks, [x["median"] for x in t], "o-", color=c, label=_EST_LABELS.get(est, est))
            a.fill_between(ks, [x["q25"] for x in t], [x["q75"] for x in t], color=c, alpha=0.2)
            it = [timing[f"{est}|{k}"]["iterations"]["median"] for k in ks]
            b.plot(ks, it, "o-", color=c, label=_EST_LABELS.get(est, est))
        a.axhspan(10, 25, color="0.85", label="source: 10-25 ms at K = 100")
        a.set_yscale("log")
        a.set_xlabel("K (neighbours)")
        a.set_ylabel("time per estimate [ms]")
        a.set_title("time per estimate (K+1 point-wise fit + replacement)")
        a.legend()
        b.set_xlabel("K (neighbours)")
        b.set_ylabel("IRLS iterations (median)")
        b.set_title("iterations")
        b.legend()
        fig.suptitle(title)
        return save(fig, path)


def replacement_figure(path: Path, rep: Mapping[str, Any], types: Sequence[str],
                       fractions: Sequence[float], estimator: str, replacements: Sequence[str],
                       *, title: str) -> list[Path]:
    """Detection rate, false positives, replacement error and Jacobian error per type and %."""
    metrics = [("detection_rate", "detection rate", False),
               ("false_positive_rate", "false positive rate", False),
               ("replacement_error_px", "replacement error [px]", True),
               ("normalized_error_orth", "normalized Jacobian error", True)]
    type_colours = {"lost": "#2ca02c", "offset": "#1f77b4", "swap": "#d62728"}
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 4, figsize=(17, 3.8))
        width = 0.8 / max(len(types), 1)
        for ax, (key, label, logy) in zip(axes, metrics, strict=True):
            for j, kind in enumerate(types):
                for i, f in enumerate(fractions):
                    repl = replacements[0]
                    g = rep.get(f"{estimator}|{repl}|{kind}|{f:g}")
                    if not g or g[key]["median"] is None:
                        continue
                    s = g[key]
                    x = i + (j - (len(types) - 1) / 2) * width
                    ax.bar(x, max(s["q75"] - s["q25"], 1e-3), width * 0.9, bottom=s["q25"],
                           color=type_colours.get(kind), alpha=0.35,
                           label=kind if i == 0 else None)
                    ax.plot([x - width * 0.45, x + width * 0.45], [s["median"]] * 2,
                            color=type_colours.get(kind), lw=2)
                    ax.plot(x, s["mean"], "k.", ms=4)
            ax.set_xticks(range(len(fractions)), [f"{100 * f:.0f} %" for f in fractions])
            if logy:
                ax.set_yscale("log")
            elif key == "detection_rate":
                ax.set_ylim(0.0, 1.05)
            else:
                ax.set_ylim(0.0, max(0.05, ax.get_ylim()[1]))
            ax.set_xlabel("outliers")
            ax.set_ylabel(label)
            ax.set_title(label)
            ax.legend(fontsize=8)
        fig.suptitle(f"{title} ({_EST_LABELS.get(estimator, estimator)}, "
                     f"{replacements[0]} replacement; bar = quartiles, line = median, "
                     f"dot = mean)")
        return save(fig, path)
