"""A goal predicted just inside a margin: plan to the nearest goal-side state predicted safe.

The goal image is given; the memory predicts the obstacle's image at the estimated goal joints,
and that prediction errs by a few pixels. A goal whose predicted occlusion or FOV margin falls
short of its safety distance by less than that error may well be safe, and the planner would
refuse it (``invalid_goal``) although nothing measured says it is unsafe. :func:`goal_side_state`
finds, for such a goal, the state nearest to it (in joints) that the planner's check finds
free: the plan ends there, and the QP servo -- which keeps every margin on the measured
features -- makes the final approach onto the goal image itself. A goal predicted deeper inside
a margin (or one the memory cannot predict) stays an invalid goal.

The candidates are the goal's nearest stored samples labelled free; on the straight segment
from each toward the goal, the free states nearest to the goal that are joined to the sample
by free states are kept, and the nearest of all is the goal-side state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import check_positive
from uvsopt.planning.space import StateCheck, VisualMotorSpace

__all__ = ["GOAL_TOLERANCE_PX", "GoalSide", "goal_side_state"]

Array = NDArray[np.float64]

#: A goal predicted at most this many pixels inside a safety distance is approached from the
#: goal side: the worst one-step prediction error of the memories (the 4 px by which the
#: shipped QP scenarios grow the source's safety distances).
GOAL_TOLERANCE_PX = 4.0
# Stored samples nearest to the goal tried as the start of a goal-side segment, and the
# points checked along each segment.
_CANDIDATES = 32
_SEGMENT_POINTS = 24


@dataclass(frozen=True)
class GoalSide:
    """The goal-side state planned to instead of a goal predicted inside a margin.

    Attributes
    ----------
    q : ndarray, shape (N,)
        Its joints (the plan's last waypoint).
    distance : float
        Joint distance (radians, Euclidean) from the goal joints.
    reason : str
        Why the goal itself was refused (``"vov"`` or ``"fov"``, see :class:`StateCheck`).
    shortfall_px : float
        How far (pixels) the goal's predicted margin falls short of its safety distance.
    """

    q: Array
    distance: float
    reason: str
    shortfall_px: float


def _shortfall(space: VisualMotorSpace, check: StateCheck) -> float:
    """Pixels by which a check's margins fall short of the safety distances (0 when free,
    infinity when the shortfall is not a FOV or occlusion margin)."""
    if check.valid:
        return 0.0
    v = check.violations
    if check.reason not in ("fov", "vov") or v is None or v.jlim:
        return float("inf")
    return max(0.0, space.zeta_fov - v.min_fov_margin, space.zeta_vov - v.min_vov_margin)


def goal_side_state(
    space: VisualMotorSpace,
    q_goal: Array,
    s_goal: Array,
    tolerance_px: float = GOAL_TOLERANCE_PX,
) -> GoalSide | None:
    """The free state nearest to a goal predicted at most ``tolerance_px`` inside a margin.

    Parameters
    ----------
    space : VisualMotorSpace
    q_goal : ndarray, shape (N,)
        The goal joints (estimated from the goal image, or given).
    s_goal : ndarray, shape (M,)
        The goal image (NaN for an untracked point).
    tolerance_px : float
        Largest shortfall of the goal's predicted FOV or occlusion margin (both the goal
        image's against the obstacles predicted at ``q_goal`` and the prediction at
        ``q_goal``) that is approached from the goal side.

    Returns
    -------
    GoalSide or None
        None when the goal is predicted free (nothing to do), deeper inside a margin, beyond
        the memory, or when no free goal-side state is found.
    """
    check_positive(tolerance_px, "tolerance_px", allow_zero=True)
    q_goal = np.asarray(q_goal, dtype=np.float64)
    image, state = space.check_image(s_goal, q_goal), space.check(q_goal)
    if image.valid and state.valid:
        return None
    shortfall = max(_shortfall(space, image), _shortfall(space, state))
    if not shortfall <= tolerance_px:
        return None
    reason = image.reason if not image.valid else state.reason
    pred = space.predictor
    idx = pred.nearest_samples(q_goal, _CANDIDATES)
    idx = idx[~space.occupied(idx)]
    if idx.size == 0:
        return None
    # Along each segment from the goal (t = 0) to a free sample (t = 1): the free points
    # joined to the sample by free points; the one nearest to the goal over all segments.
    t = np.linspace(0.0, 1.0, _SEGMENT_POINTS + 1)[1:]
    starts = pred.q[idx]
    q = q_goal + t[None, :, None] * (starts - q_goal)[:, None, :]  # (C, T, N)
    flat = q.reshape(-1, q.shape[-1])
    f, _, ok = pred.predict_batch_unchecked(flat)
    free = np.zeros(flat.shape[0], dtype=bool)
    free[ok] = space.free_batch(flat[ok], f[ok])
    free = free.reshape(q.shape[:2])
    # joined[c, k]: every point from k to the sample is free.
    joined = np.flip(np.logical_and.accumulate(np.flip(free, axis=1), axis=1), axis=1)
    best: tuple[float, Array] | None = None
    for c in range(len(idx)):
        ks = np.flatnonzero(joined[c])
        if ks.size == 0:
            continue
        cand = q[c, ks[0]]
        d = float(np.linalg.norm(cand - q_goal))
        if best is None or d < best[0]:
            best = (d, cand)
    if best is None or space.state(best[1]) is None:
        return None
    return GoalSide(q=best[1].copy(), distance=best[0], reason=reason, shortfall_px=shortfall)
