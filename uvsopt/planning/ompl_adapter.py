"""OMPL glue for the visual-motor planners: joint-space states, validity checking, planner data.

Everything that touches the OMPL 2 Python bindings (nanobind) lives here, so the planner's
mathematics reads as numpy and OMPL errors are re-raised as :class:`uvsopt.errors.SolverError`.

Traps of the OMPL 2.0.1 wheel, each checked on it and worked around here:

- ``ProblemDefinition.getStartState(i)`` hands ownership of the start state to its Python
  wrapper, which frees it when collected; the problem definition frees it again later and the
  interpreter crashes. Start states are read through ``Planner.getPlannerInputStates()``.
- States from ``SpaceInformation.allocState()`` are owned by their Python wrapper and freed
  with it: never call ``freeState`` on them (double free).
- ``PlannerData`` vertices point at states they do not own; ``decoupleFromPlanner()`` copies
  them so the data outlives the temporaries created to fill it.
- A Python override of ``Planner.getPlannerData`` works when Python calls it, but the C++
  trampoline (used by ``SimpleSetup.getPlannerData`` and ``tools.Benchmark``) tries to copy the
  non-copyable ``PlannerData`` and aborts the interpreter: call ``planner.getPlannerData(data)``
  on the planner itself.
- ``tools.Benchmark`` segfaults with any Python planner (it runs ``solve`` on another thread);
  compare planners with repeated ``SimpleSetup.solve`` runs instead.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import ompl.base as ob
import ompl.geometric as og
import ompl.util as ou
from numpy.typing import NDArray

from uvsopt.errors import SolverError

__all__ = [
    "OMPL_STATUS",
    "fill_planner_data",
    "joint_state_space",
    "new_state",
    "path_from_waypoints",
    "quiet",
    "state_values",
    "validity_checker",
]

Array = NDArray[np.float64]

#: uvsopt plan status -> OMPL planner status. "failure" (the iteration budget ran out without
#: a path) has no exact OMPL counterpart: ABORT says "stopped without a solution", where
#: INFEASIBLE would claim a proof that no path exists.
OMPL_STATUS: dict[str, Any] = {
    "exact_solution": ob.PlannerStatus.EXACT_SOLUTION,
    "timeout": ob.PlannerStatus.TIMEOUT,
    "failure": ob.PlannerStatus.ABORT,
    "invalid_start": ob.PlannerStatus.INVALID_START,
    "invalid_goal": ob.PlannerStatus.INVALID_GOAL,
}


def quiet() -> None:
    """Silence OMPL's Info and Debug lines (warnings and errors still show)."""
    ou.setLogLevel(ou.LogLevel.LOG_WARN)


def joint_state_space(q_lower: Array, q_upper: Array) -> ob.RealVectorStateSpace:
    """A ``RealVectorStateSpace`` over the joints, bounded by the joint limits (radians)."""
    n = int(q_lower.shape[0])
    try:
        space = ob.RealVectorStateSpace(n)
        bounds = ob.RealVectorBounds(n)
        for j in range(n):
            bounds.setLow(j, float(q_lower[j]))
            bounds.setHigh(j, float(q_upper[j]))
        space.setBounds(bounds)
    except (RuntimeError, ValueError, TypeError) as e:
        raise SolverError(f"OMPL could not build the joint state space: {e}") from e
    return space


def state_values(state: Any, n: int) -> Array:
    """The joint vector (n,) held by an OMPL ``RealVectorStateType``."""
    return np.array([state[j] for j in range(n)], dtype=np.float64)


def new_state(si: ob.SpaceInformation, q: Array) -> Any:
    """A state of ``si`` holding ``q``; owned by the returned wrapper (do not free it)."""
    state = si.allocState()
    for j, value in enumerate(q):
        state[j] = float(value)
    return state


def validity_checker(is_valid: Callable[[Array], bool], n: int) -> Callable[[Any], bool]:
    """Wrap ``is_valid(q)`` as a callable OMPL accepts for ``setStateValidityChecker``."""

    def check(state: Any) -> bool:
        return bool(is_valid(state_values(state, n)))

    return check


def path_from_waypoints(si: ob.SpaceInformation, q: Array) -> og.PathGeometric:
    """An ``og.PathGeometric`` through the joint waypoints ``q`` (W, N); states are copied."""
    path = og.PathGeometric(si)
    for row in q:
        path.append(new_state(si, row))
    return path


def fill_planner_data(
    data: ob.PlannerData,
    si: ob.SpaceInformation,
    trees: Sequence[tuple[Array, NDArray[np.intp], int, str]],
) -> None:
    """Add the vertices and edges of search trees to an ``ob.PlannerData``.

    Parameters
    ----------
    data : ompl.base.PlannerData
        Filled in place, then decoupled so it owns copies of its states.
    si : ompl.base.SpaceInformation
    trees : sequence of (q, parent, tag, role)
        ``q`` (n, N) the nodes' joint vectors, ``parent`` (n,) the index of each node's parent
        (-1 for the root), ``tag`` the vertex tag, ``role`` ``"start"`` or ``"goal"`` (which
        kind of vertex the root is). Edges point from parent to child.
    """
    keep = []
    for q, parent, tag, role in trees:
        index = np.empty(q.shape[0], dtype=np.intp)
        for i, row in enumerate(q):
            state = new_state(si, row)
            keep.append(state)
            vertex = ob.PlannerDataVertex(state, int(tag))
            if parent[i] < 0:
                index[i] = data.addStartVertex(vertex) if role == "start" else (
                    data.addGoalVertex(vertex)
                )
            else:
                index[i] = data.addVertex(vertex)
        for i in range(q.shape[0]):
            if parent[i] >= 0:
                data.addEdge(int(index[parent[i]]), int(index[i]))
    # The vertices point at the states in `keep`, which die with this frame.
    data.decoupleFromPlanner()
