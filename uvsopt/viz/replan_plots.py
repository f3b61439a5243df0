"""The figure of a re-planning run: image trajectories while an obstacle appears."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["replan_figure"]

Array = NDArray[np.float64]


def _polygon(ax: object, s: Array, **kw: object) -> None:
    uv = np.asarray(s, float).reshape(-1, 2)
    if not np.isfinite(uv).all():
        return
    closed = np.vstack([uv, uv[:1]])
    ax.plot(closed[:, 0], closed[:, 1], **kw)  # type: ignore[attr-defined]


def _panel(ax: object, s_exec: Array, s_goal: Array, dynamic: Sequence[Array],
           static: Sequence[Array], marks: Sequence[int], zeta_vov: float, title: str) -> None:
    T = len(s_exec)
    for so in static:
        _polygon(ax, so[0], color="tab:red", alpha=0.35, lw=1.0)
        _polygon(ax, so[-1], color="tab:red", alpha=0.8, lw=1.0)
    for d in dynamic:
        seen = np.flatnonzero(np.isfinite(d).all(axis=1))
        if seen.size:
            picks = np.unique(np.linspace(seen[0], seen[-1], 6).astype(int))
            for j, t in enumerate(picks):
                _polygon(ax, d[t], color="tab:purple", alpha=0.25 + 0.75 * j / max(len(picks) - 1,
                                                                                   1), lw=1.2)
                c = np.nanmean(d[t].reshape(-1, 2), axis=0)
                ax.annotate(f"t={t}", c, fontsize=7, color="tab:purple")  # type: ignore
    pts = s_exec.reshape(T, -1, 2)
    for i in range(pts.shape[1]):
        ax.plot(pts[:, i, 0], pts[:, i, 1], color="tab:blue", lw=1.2,  # type: ignore
                label="executed (truth)" if i == 0 else None)
        ax.plot(*pts[0, i], "o", mfc="none", color="grey")  # type: ignore[attr-defined]
        ax.plot(*s_goal.reshape(-1, 2)[i], "*", color="tab:green", ms=10)  # type: ignore
        for t in marks:
            if 0 <= t < T:
                ax.plot(*pts[t, i], "x", color="black", ms=6)  # type: ignore[attr-defined]
    ax.set_title(f"{title} (obstacle: purple, by step; zeta_vov {zeta_vov:g} px)",  # type: ignore
                 fontsize=9)


def replan_figure(path: Path, s_exec: Array, s_goal: Array, image_size: Sequence[float], *,
                  dynamic: Sequence[Array], static: Sequence[Array] = (),
                  plans: Sequence[Array] = (), replan_steps: Sequence[int] = (),
                  baseline: Array | None = None,
                  baseline_dynamic: Sequence[Array] | None = None,
                  zeta_vov: float = 10.0, title: str = "") -> list[Path]:
    """Target trajectories (truth) with the appearing obstacle drawn at several steps.

    Parameters
    ----------
    path : Path
        Output path without suffix (PNG and SVG are written).
    s_exec : ndarray, shape (T, M)
        The method's executed target features (ground truth).
    s_goal : ndarray, shape (M,)
    image_size : (width, height)
    dynamic : sequence of ndarray, each shape (T, 2V)
        Each new obstacle's true image per step (NaN before it appears).
    static : sequence of ndarray, each shape (T, 2V)
        The obstacles with a memory.
    plans : sequence of ndarray, each shape (W, M)
        Every plan's predicted target features (the first, then each re-plan).
    replan_steps : sequence of int
        Steps at which a new plan was made (marked x).
    baseline, baseline_dynamic : optional
        The baseline's trajectory and obstacle images, drawn in a second panel.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = 1 if baseline is None else 2
    fig, axes = plt.subplots(1, n, figsize=(7.5 * n, 6.0), squeeze=False)
    ax = axes[0, 0]
    for k, p in enumerate(plans):
        pts = np.asarray(p).reshape(len(p), -1, 2)
        for i in range(pts.shape[1]):
            ax.plot(pts[:, i, 0], pts[:, i, 1], "--", lw=0.9,
                    color="tab:orange" if k else "tab:gray",
                    label=(("re-plan" if k else "first plan") if i == 0 and k <= 1 else None))
    _panel(ax, s_exec, s_goal, dynamic, static, replan_steps, zeta_vov, "re-planning + QP")
    if baseline is not None:
        _panel(axes[0, 1], baseline, s_goal, baseline_dynamic or (), static, (), zeta_vov,
               "baseline")
    w, h = image_size
    for a in axes[0]:
        a.plot([0, w, w, 0, 0], [0, 0, h, h, 0], color="black", lw=0.8)
        a.set_xlim(-20, w + 20)
        a.set_ylim(h + 20, -20)
        a.set_aspect("equal")
        a.set_xlabel("u [px]")
        a.set_ylabel("v [px]")
    axes[0, 0].legend(loc="lower left", fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = []
    for suffix in (".png", ".svg"):
        p = Path(path).with_suffix(suffix)
        fig.savefig(p, dpi=110)
        out.append(p)
    plt.close(fig)
    return out
