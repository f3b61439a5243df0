"""UVSBiRRT and UVSRRT as OMPL planners (``ompl.base.Planner`` subclasses)."""

from __future__ import annotations

import logging

import numpy as np
import ompl.base as ob
from numpy.typing import NDArray

from uvsopt._validation import as_rng
from uvsopt.errors import InputError, InputTypeError, SolverError
from uvsopt.planning import ompl_adapter as oa
from uvsopt.planning.result import Plan, make_plan
from uvsopt.planning.search import SearchOutcome, search
from uvsopt.planning.settings import UVSPlannerSettings, check_settings
from uvsopt.planning.space import VisualMotorSpace

__all__ = ["UVSRRT", "UVSBiRRT"]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]


class UVSBiRRT(ob.Planner):
    """UVSBiRRT (Algorithm 5) as an OMPL planner over a joint-space ``RealVectorStateSpace``.

    Runs under ``og.SimpleSetup`` with a standard problem definition (one start state, a
    ``GoalState``), honours the ``PlannerTerminationCondition``, adds the path to the problem
    definition and reports both trees through :meth:`getPlannerData`. The full result, with the
    features and Jacobians of every waypoint, is :attr:`result` after :meth:`solve`.

    Parameters
    ----------
    si : ompl.base.SpaceInformation
        Of a ``RealVectorStateSpace`` with one dimension per joint.
    space : VisualMotorSpace
        Predictions and constraint checks (the databases, limits and image size).
    settings : UVSPlannerSettings, optional
        Search settings (the constraint margins of ``space`` are the ones checked).
    rng : Generator, int or None
        An int seed makes every :meth:`solve` repeat the same search.
    name : str, optional
        The OMPL planner name.

    Notes
    -----
    Call ``planner.getPlannerData(data)`` on the planner itself: ``SimpleSetup.getPlannerData``
    crashes with Python planners in OMPL 2.0.1 (see :mod:`uvsopt.planning.ompl_adapter`).
    """

    _bidirectional = True
    _default_name = "UVSBiRRT"

    def __init__(
        self,
        si: ob.SpaceInformation,
        space: VisualMotorSpace,
        settings: UVSPlannerSettings | None = None,
        *,
        rng: np.random.Generator | int | None = None,
        name: str | None = None,
    ) -> None:
        super().__init__(si, name or self._default_name)
        if not isinstance(space, VisualMotorSpace):
            raise InputTypeError(f"space must be a VisualMotorSpace, got {type(space).__name__}")
        if si.getStateDimension() != space.n_joints:
            raise InputError(
                f"si must have one dimension per joint ({space.n_joints}), got "
                f"{si.getStateDimension()}"
            )
        self.space = space
        self.settings = check_settings(settings)
        as_rng(rng)  # fail early on a bad rng
        self._rng = rng
        #: A goal tree grown before to the same goal, ``(q (n, N), parent (n,))``, the next
        #: :meth:`solve` starts from (what of it is still valid; bidirectional only), or None.
        self.goal_tree: tuple[Array, IntArray] | None = None
        self.result: Plan | None = None
        self._trees: list[tuple[Array, IntArray, int, str]] = []

    def _generator(self) -> np.random.Generator:
        if isinstance(self._rng, np.random.Generator):
            return self._rng
        return np.random.default_rng(self._rng)

    def solve(self, ptc: ob.PlannerTerminationCondition) -> ob.PlannerStatus:
        """Plan from the problem's start state to its goal state (called by SimpleSetup)."""
        self.result, self._trees = None, []
        N = self.space.n_joints
        pdef = self.getProblemDefinition()
        goal = pdef.getGoal()
        if not isinstance(goal, ob.GoalState):
            logger.error("%s needs a GoalState goal, got %s", self.getName(),
                         type(goal).__name__)
            return ob.PlannerStatus(ob.PlannerStatus.UNRECOGNIZED_GOAL_TYPE)
        q_goal = oa.state_values(goal.getState(), N)
        # nextStart() skips start states that fail the validity checker.
        st = self.getPlannerInputStates().nextStart()
        if st is None:
            out = SearchOutcome("invalid_start", [], [], 0, 0, 0.0, 0.0)
        else:
            out = search(self.space, oa.state_values(st, N), q_goal, self.settings,
                          self._generator(), ptc.eval, self._bidirectional,
                          goal_tree=self.goal_tree)
        self.result = make_plan(self.space, out, q_goal, self.getName())
        self._trees = [
            (t.q[: t.n].copy(), t.parent[: t.n].copy(), k + 1, role)
            for k, (t, role) in enumerate(out.trees)
        ]
        if out.status == "exact_solution":
            si = self.getSpaceInformation()
            try:
                pdef.addSolutionPath(oa.path_from_waypoints(si, self.result.q))
            except (RuntimeError, ValueError, TypeError) as e:
                raise SolverError(f"OMPL refused the solution path: {e}") from e
        logger.info("%s: %s after %d iterations, %.3f s, trees %s", self.getName(), out.status,
                    out.iterations, self.result.planning_time, self.result.tree_sizes)
        return ob.PlannerStatus(oa.OMPL_STATUS[out.status])

    def getPlannerData(self, data: ob.PlannerData) -> None:  # noqa: N802 (OMPL's name)
        """Add the trees of the last solve: vertices tagged 1 (start tree) and 2 (goal tree)."""
        oa.fill_planner_data(data, self.getSpaceInformation(), self._trees)

    def clear(self) -> None:
        """Forget the last search (trees and result)."""
        super().clear()
        self.result = None
        self._trees = []


class UVSRRT(UVSBiRRT):
    """Single-tree RRT with the same UVS extension and a goal bias (the comparison baseline).

    Same parameters as :class:`UVSBiRRT`; ``settings.goal_bias`` is the probability of walking
    toward the goal's image instead of a random free sample.
    """

    _bidirectional = False
    _default_name = "UVSRRT"
