"""The result of a visual-motor plan: waypoints the servo can follow without new estimation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvsopt.planning.goal import GoalEstimate
from uvsopt.planning.goal_side import GoalSide
from uvsopt.planning.search import SearchOutcome
from uvsopt.planning.space import VisualMotorSpace

__all__ = ["Plan", "make_plan"]

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class Plan:
    """A visual-motor plan: waypoints the servo can follow without new estimation.

    Attributes
    ----------
    status : str
        One of ``PLAN_STATUSES``: ``"exact_solution"``, ``"timeout"``, ``"failure"``,
        ``"invalid_start"``, ``"invalid_goal"``.
    q : ndarray, shape (W, N)
        Joint waypoints from start to goal (empty without a solution).
    s : ndarray, shape (W, M)
        Predicted target features at each waypoint.
    J : ndarray, shape (W, M, N)
        Target Jacobian at each waypoint.
    s_obstacles : tuple of ndarray, each shape (W, M_k)
        Predicted features of each obstacle (NaN where out of view, see :class:`Prediction`).
    J_obstacles : tuple of ndarray, each shape (W, M_k, N)
    q_goal : ndarray, shape (N,), or None
        The goal joint vector planned to (estimated or given).
    planning_time : float
        Seconds of search and shortcutting.
    search_time, shortcut_time : float
        The two parts of ``planning_time``.
    iterations : int
        Iterations of the search loop.
    tree_sizes : tuple of int
        Nodes of the start tree and of the goal tree (0 for the single-tree planner).
    raw_waypoints : int
        Waypoints before shortcutting.
    trees : tuple of (ndarray (n, N), ndarray (n,) of int)
        Each tree's node joint vectors and parent indices (-1 for the root), start tree first.
    planner : str
        ``"UVSBiRRT"`` or ``"UVSRRT"``.
    goal : GoalEstimate or None
        The goal-state estimate when :func:`plan` estimated ``q_goal``.
    total_time : float
        Seconds of the whole call (goal estimation, setup and planning) for :func:`plan`;
        ``planning_time`` for a bare planner run.
    goal_side : GoalSide or None
        When the goal was predicted just inside a margin, the goal-side state the plan ends
        at instead (:func:`uvsopt.planning.goal_side.goal_side_state`); the servo makes the
        final approach onto the goal image.
    """

    status: str
    q: Array
    s: Array
    J: Array
    s_obstacles: tuple[Array, ...]
    J_obstacles: tuple[Array, ...]
    q_goal: Array | None
    planning_time: float
    search_time: float
    shortcut_time: float
    iterations: int
    tree_sizes: tuple[int, int]
    raw_waypoints: int
    trees: tuple[tuple[Array, IntArray], ...]
    planner: str
    goal: GoalEstimate | None = None
    total_time: float = 0.0
    goal_side: GoalSide | None = None

    @property
    def solved(self) -> bool:
        """Whether a path was found."""
        return self.status == "exact_solution"

    @property
    def n_waypoints(self) -> int:
        """W."""
        return int(self.q.shape[0])


def make_plan(
    space: VisualMotorSpace, out: SearchOutcome, q_goal: Array | None, planner: str
) -> Plan:
    """The :class:`Plan` of a search outcome: waypoint arrays split into target and obstacles."""
    pred = space.predictor
    N = pred.n_joints
    M_all = pred.n_features + sum(pred.obstacle_widths)
    if out.path:
        q = np.array([st.q for st in out.path])
        f = np.array([st.f for st in out.path])
        J = np.array([st.J for st in out.path])
    else:
        q, f, J = np.empty((0, N)), np.empty((0, M_all)), np.empty((0, M_all, N))
    s, s_obs = pred.split(f)
    Jt = np.swapaxes(J, 1, 2)
    Js, J_obs = pred.split(Jt)
    sizes = [t.n for t, _ in out.trees] + [0, 0]
    return Plan(
        status=out.status,
        q=q,
        s=s,
        J=np.swapaxes(Js, 1, 2).copy(),
        s_obstacles=s_obs,
        J_obstacles=tuple(np.swapaxes(x, 1, 2).copy() for x in J_obs),
        q_goal=None if q_goal is None else np.array(q_goal, dtype=np.float64),
        planning_time=out.search_time + out.shortcut_time,
        search_time=out.search_time,
        shortcut_time=out.shortcut_time,
        iterations=out.iterations,
        tree_sizes=(int(sizes[0]), int(sizes[1])),
        raw_waypoints=out.raw_waypoints,
        trees=tuple((t.q[: t.n].copy(), t.parent[: t.n].copy()) for t, _ in out.trees),
        planner=planner,
        total_time=out.search_time + out.shortcut_time,
    )

