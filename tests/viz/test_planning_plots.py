"""The planning figures: axes chosen from the path, files written, degenerate inputs drawn."""

from __future__ import annotations

import numpy as np

from uvsopt.viz.planning_plots import error_figure, image_figure, pick_axes, tree_figure


def test_pick_axes_takes_the_two_joints_the_path_moves_most():
    q = np.array([[0.0, 0.0, 0.0, 0.0], [0.1, -0.5, 0.3, 0.05]])
    assert pick_axes(q) == (1, 2)
    assert pick_axes(np.zeros((3, 1))) == (0, 0)


def test_figures_are_written_as_png_and_svg(tmp_path):
    rng = np.random.default_rng(0)
    s = 300 + np.cumsum(rng.normal(0, 2, (20, 8)), axis=0)
    tri = np.tile([300.0, 100.0, 380.0, 100.0, 340.0, 40.0], (20, 1))
    out = image_figure(tmp_path / "img", s, s[-1], (640, 480), obstacles=[tri], plan_s=s[::4],
                       plan_obstacles=[tri[::4]], goals=s[::5], direct={"direct": s[::-1]})
    assert {p.suffix for p in out} == {".png", ".svg"} and all(p.stat().st_size for p in out)
    q = rng.uniform(-1, 1, (50, 3))
    trees = [(q[:10], np.r_[-1, np.arange(9)]), (q[10:12], np.array([-1, 0]))]
    out = tree_figure(tmp_path / "trees", trees, q[:5], q, q[:, 0] > 0, executed_q=q[:7],
                      q_start=q[0], q_goal=q[4], q_goal_estimate=q[4] + 0.01,
                      direct_q={"direct": q[:3]}, oracle_q=q[20:23])
    assert all(p.exists() for p in out)
    # No plan (an empty path, a root-only tree) still draws.
    assert tree_figure(tmp_path / "empty", [(q[:1], np.array([-1]))], np.empty((0, 3)), q,
                       np.zeros(50, bool))
    e = np.geomspace(100, 0.1, 20)
    out = error_figure(tmp_path / "err", {"plan": e, "direct": e[:10]},
                       {"plan": np.full(20, 30.0), "direct": np.r_[30.0, -5.0, np.inf]},
                       {"plan": np.full(20, 50.0)}, segment=np.r_[np.zeros(10), np.ones(10)])
    assert all(p.exists() for p in out)
